"""The project's error types and their documented exit codes.

Every error a user can cause by their input is a :class:`SpinemocapError`; the CLI prints
it as one line on stderr and exits with its ``exit_code``. Anything else is a bug.

======================  =========  =====================================================
error                   exit code  raised for
======================  =========  =====================================================
``UsageError``          2          bad command-line options or option values
``InputError``          3          a file that exists but is wrong (generic)
``CalibrationError``    4          calibration files
``LayoutError``         5          tape layout files and layout parameters
``ConfigError``         6          config files
``SessionError``        7          session folders: cameras, videos, frame counts
``PluginError``         8          unknown, duplicate or unavailable plugins
``SolverError``         9          an LP backend that cannot run a problem
``RenderError``         10         no OpenGL/EGL context for synthetic captures
``TrackFileError``      11         track files and ground-truth files
``ExportError``         12         exporters (C3D, TRC, OpenSim)
``OutputError``         13         output paths that cannot be written (checked before work)
``Interrupted``         130        Ctrl-C (SIGINT); a track run can be resumed
======================  =========  =====================================================
"""

from __future__ import annotations

from pathlib import Path


class SpinemocapError(Exception):
    """Base of all errors caused by user input; carries the CLI exit code."""

    exit_code: int = 1

    def __init__(self, message: str, *, path: str | Path | None = None) -> None:
        self.path = None if path is None else Path(path)
        self.message = message
        super().__init__(f"{path}: {message}" if path is not None else message)


class UsageError(SpinemocapError):
    exit_code = 2


class InputError(SpinemocapError):
    exit_code = 3


class CalibrationError(InputError):
    exit_code = 4


class LayoutError(InputError):
    exit_code = 5


class ConfigError(InputError):
    exit_code = 6


class SessionError(InputError):
    exit_code = 7


class PluginError(SpinemocapError):
    exit_code = 8


class SolverError(SpinemocapError):
    exit_code = 9


class RenderError(SpinemocapError):
    exit_code = 10


class TrackFileError(InputError):
    exit_code = 11


class ExportError(SpinemocapError):
    exit_code = 12


class OutputError(SpinemocapError):
    """An output path that cannot be written: a folder where a file goes, under a file, read-only, …"""

    exit_code = 13


class Interrupted(SpinemocapError):
    """The user pressed Ctrl-C; the message says what was kept and how to go on."""

    exit_code = 130


class UserInterrupt(BaseException):
    """Ctrl-C as the CLI raises it (its SIGINT handler): a ``BaseException`` that is not a
    ``KeyboardInterrupt``, so no ``except Exception`` swallows it and click does not turn it into
    "Aborted!" with exit code 1. :func:`spinemocap.cli.main.run` maps it to :class:`Interrupted`."""


EXIT_CODES: dict[str, int] = {
    cls.__name__: cls.exit_code
    for cls in (
        UsageError,
        InputError,
        CalibrationError,
        LayoutError,
        ConfigError,
        SessionError,
        PluginError,
        SolverError,
        RenderError,
        TrackFileError,
        ExportError,
        OutputError,
        Interrupted,
    )
}
