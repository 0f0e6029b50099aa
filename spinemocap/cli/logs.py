"""Logging for the CLI: ``-v/--verbose`` and ``--log-file`` set up Python logging for the package.

The package logs under the ``spinemocap`` logger (``logging.getLogger(__name__)`` in each module)
and never configures logging itself; only the CLI does, here. Levels on stderr: WARNING by
default, INFO with ``-v``, DEBUG with ``-vv``. ``--log-file FILE`` gets everything from DEBUG up,
with timestamps, whatever ``-v`` says. What the package logs: docs/cli.md#logging.
"""

from __future__ import annotations

import logging
from pathlib import Path

from spinemocap.errors import OutputError

LOGGER = "spinemocap"
_HANDLER_MARK = "_spinemocap_cli"


def _level(verbose: int) -> int:
    return logging.WARNING if verbose <= 0 else logging.INFO if verbose == 1 else logging.DEBUG


def setup_logging(verbose: int = 0, log_file: Path | None = None) -> None:
    """(Re)configure the ``spinemocap`` logger; handlers of an earlier call in this process go first."""
    logger = logging.getLogger(LOGGER)
    for handler in list(logger.handlers):
        if getattr(handler, _HANDLER_MARK, False):
            logger.removeHandler(handler)
            handler.close()
    console = logging.StreamHandler()  # stderr, looked up at each record (test runners swap it)
    console.setLevel(_level(verbose))
    console.setFormatter(logging.Formatter("%(levelname)s: %(message)s" if verbose else "warning: %(message)s"))
    setattr(console, _HANDLER_MARK, True)
    logger.addHandler(console)
    level = _level(verbose)
    if log_file is not None:
        if log_file.is_dir():
            raise OutputError("--log-file is a folder", path=log_file)
        try:
            handler: logging.Handler = logging.FileHandler(log_file, encoding="utf-8")
        except OSError as exc:
            raise OutputError(f"--log-file: cannot open it ({exc.strerror})", path=log_file) from None
        handler.setLevel(logging.DEBUG)
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        setattr(handler, _HANDLER_MARK, True)
        logger.addHandler(handler)
        level = logging.DEBUG
    logger.setLevel(level)
    logger.propagate = False
