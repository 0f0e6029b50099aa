"""The ``spinemocap`` command. Known errors → one line on stderr and their exit code.

Set ``SPINEMOCAP_DEBUG=1`` to see tracebacks. Exit codes: see :mod:`spinemocap.errors`.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

# OpenCV and its FFmpeg back end print their own warnings (e.g. "moov atom not found") before our
# one-line message; keep them quiet unless the user asked for them (read when cv2 is imported).
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
os.environ.setdefault("OPENCV_LOG_LEVEL", "OFF")
os.environ.setdefault("OPENCV_VIDEOIO_DEBUG", "0")

import typer

from spinemocap import __version__
from spinemocap.errors import Interrupted, SpinemocapError, UserInterrupt

app = typer.Typer(
    name="spinemocap",
    help="Spine motion capture with perforated kinesiology tape.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=True,
    rich_markup_mode=None,
)

# One module per command; each defines ``register(app)``.
COMMAND_MODULES: tuple[str, ...] = (
    "spinemocap.cli.plugins_cmd",
    "spinemocap.cli.layouts_cmd",
    "spinemocap.cli.detect_cmd",
    "spinemocap.cli.detector_cmd",
    "spinemocap.cli.track_cmd",
    "spinemocap.cli.methods_cmd",
    "spinemocap.cli.evaluate_cmd",
    "spinemocap.cli.annotate_cmd",
    "spinemocap.cli.inspect_cmd",
    "spinemocap.cli.demo_cmd",
    "spinemocap.cli.synth_cmd",
    "spinemocap.cli.compare_cmd",
    "spinemocap.cli.benchmark_cmd",
    "spinemocap.cli.export_cmd",
    "spinemocap.cli.calibrate_cmd",
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"spinemocap {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
    verbose: Annotated[int, typer.Option("--verbose", "-v", count=True,
                                         help="More messages on stderr: -v info, -vv debug.")] = 0,
    log_file: Annotated[Path | None, typer.Option(
        "--log-file", help="Also write every message (debug and up, with times) to this file.")] = None,
) -> None:
    """Spine motion capture with perforated kinesiology tape."""
    from spinemocap.cli.logs import setup_logging

    setup_logging(verbose, log_file)


for _module in COMMAND_MODULES:
    importlib.import_module(_module).register(app)
for _info in app.registered_commands:  # click would cut the listing's one-liners at ~45 columns
    if _info.short_help is None and _info.help is None and _info.callback is not None and _info.callback.__doc__:
        _info.short_help = _info.callback.__doc__.strip().split("\n\n")[0].replace("\n", " ")
for _group in app.registered_groups:  # the same for command groups (calibrate, annotate, benchmark, …)
    _typer_help = _group.typer_instance.info.help if _group.typer_instance is not None else None
    if not isinstance(_group.short_help, str) and isinstance(_typer_help, str):
        _group.short_help = _typer_help.strip().split("\n\n")[0].replace("\n", " ")


def fail(error: SpinemocapError) -> typer.Exit:
    """Print a known error as one line and return the Exit to raise."""
    typer.echo(f"error: {error}", err=True)
    return typer.Exit(code=error.exit_code)


def _one_line(error: BaseException) -> str:
    return " ".join(line.strip() for line in str(error).splitlines() if line.strip())


def run(argv: Sequence[str] | None = None) -> int:
    """Run the CLI on ``argv`` (default: ``sys.argv[1:]``) and return the exit code.

    Known errors print one line on stderr and return their ``exit_code``; with
    ``SPINEMOCAP_DEBUG=1`` they propagate with their traceback. Usage errors, ``--help`` and
    ``typer.Exit`` are handled by click (standalone mode), which exits; its code is returned.
    """
    previous = _install_sigint()
    try:
        app(args=None if argv is None else list(argv), prog_name="spinemocap")
    except SpinemocapError as error:
        if os.environ.get("SPINEMOCAP_DEBUG") == "1":
            raise
        typer.echo(f"error: {_one_line(error)}", err=True)
        return error.exit_code
    except (KeyboardInterrupt, UserInterrupt):
        if os.environ.get("SPINEMOCAP_DEBUG") == "1":
            raise
        typer.echo("error: interrupted", err=True)
        return Interrupted.exit_code
    except SystemExit as exit_:
        if exit_.code is None or isinstance(exit_.code, int):
            return exit_.code or 0
        typer.echo(str(exit_.code), err=True)
        return 1
    finally:
        _restore_sigint(previous)
    return 0


def _raise_interrupt(signum: int, frame: object) -> None:
    raise UserInterrupt()


def _install_sigint() -> object:
    """Route Ctrl-C to :class:`UserInterrupt` (main thread only; returns the previous handler)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None
    previous = signal.getsignal(signal.SIGINT)
    if previous is signal.default_int_handler:
        signal.signal(signal.SIGINT, _raise_interrupt)
        return previous
    return None


def _restore_sigint(previous: object) -> None:
    import signal

    if previous is not None:
        signal.signal(signal.SIGINT, previous)  # type: ignore[arg-type]


def main(argv: Sequence[str] | None = None) -> None:
    """The console script: :func:`run`, then exit with its code."""
    code = run(argv)
    if code:
        sys.exit(code)


if __name__ == "__main__":
    main()
