"""One rooted exception tree for the whole package.

Every error this package raises on purpose is a ``ContinuumWrenchError``. Foreign errors
(numpy, tomllib, python-can, pyserial, mcap, ...) are converted at the boundary with
``raise ... from``. Errors that describe bad input also derive from ``ValueError`` so that
generic callers can catch them the usual way::

    ContinuumWrenchError
    ├── InputError (ValueError)            bad argument to a public function
    │   ├── ShapeError                     wrong array shape / length
    │   ├── NonFiniteError                 NaN or inf where a number is required
    │   ├── OutOfRangeError                a finite value outside configured limits
    │   ├── UnknownTopicError              a topic the recorder's topic table does not know
    │   ├── BadRecordError                 a record lacking a key or with a wrong value
    │   ├── DataFileError                  a data table (CSV) with a missing column or bad cell
    │   └── UnreachableError               a task-space target the robot cannot reach
    ├── ConfigError (ValueError)           a configuration / calibration / scenario file
    │   ├── UnknownKeyError                a key the schema does not know
    │   ├── MissingKeyError                a required key is absent
    │   ├── BadValueError                  wrong type, unit or value for a known key
    │   ├── KeyFileError                   a pre-shared key file: missing, malformed or too open
    │   └── CalibrationMismatchError       a calibration fitted for another robot or board
    ├── EstimationError                    the estimator cannot produce a wrench
    ├── ConvergenceError                   a numerical solver (the Cosserat plant) did not converge
    ├── ProtocolError                      a frame or datagram that does not decode
    │   ├── FramingError                   serial framing (COBS) damaged
    │   ├── ChecksumError                  CRC mismatch
    │   └── AuthenticationError            a datagram whose HMAC tag does not verify
    ├── LinkBudgetError (ValueError)       configuration exceeds the link capacity
    ├── CommandError (ValueError)          an actuator command rejected by the limits
    ├── BackendError                       a device backend cannot do what was asked
    │   ├── BackendUnavailableError        unknown URL scheme or hardware not present
    │   ├── BackendStateError              call not allowed in the current lifecycle state
    │   ├── DeviceFaultError               the device reported a fault (latched)
    │   ├── HeartbeatTimeoutError          a peer's heartbeat or sample stream went silent
    │   └── DisconnectedError              the link went away
    ├── RecordingError                     a log file cannot be written or read
    │   ├── LogFormatError (ValueError)    malformed / truncated / wrong-schema log file
    │   ├── RecordingStoppedError          recording stopped for good (disk full, write error)
    │   └── ChildSinkError                 a sink in a child process died or stopped answering
    ├── SafetyError                        the supervisor refused or faulted
    │   └── MotionAbortedError             a started motion stopped by a hold or a fault
    └── DependencyMissingError (ImportError)  an optional part is not installed
"""

from __future__ import annotations

__all__ = [
    "AuthenticationError",
    "BackendError",
    "BackendStateError",
    "BackendUnavailableError",
    "BadRecordError",
    "BadValueError",
    "CalibrationMismatchError",
    "ChecksumError",
    "ChildSinkError",
    "CommandError",
    "ConfigError",
    "ContinuumWrenchError",
    "ConvergenceError",
    "DataFileError",
    "DependencyMissingError",
    "DeviceFaultError",
    "DisconnectedError",
    "EstimationError",
    "FramingError",
    "HeartbeatTimeoutError",
    "InputError",
    "KeyFileError",
    "LinkBudgetError",
    "LogFormatError",
    "MissingKeyError",
    "MotionAbortedError",
    "NonFiniteError",
    "OutOfRangeError",
    "ProtocolError",
    "RecordingError",
    "RecordingStoppedError",
    "SafetyError",
    "ShapeError",
    "UnknownKeyError",
    "UnknownTopicError",
    "UnreachableError",
    "require",
    "unreadable",
]


class ContinuumWrenchError(Exception):
    """Root of every error raised on purpose by continuum_wrench."""


class InputError(ContinuumWrenchError, ValueError):
    """A bad argument to a public function."""


class ShapeError(InputError):
    """An array argument has the wrong shape or length."""


class NonFiniteError(InputError):
    """NaN or inf where a finite number is required."""


class OutOfRangeError(InputError):
    """A finite value outside the configured limits."""


class UnknownTopicError(InputError):
    """A topic that the recorder's topic table does not know."""


class BadRecordError(InputError):
    """A record that lacks a key of its topic or holds a wrong value."""


class DataFileError(InputError):
    """A data table (e.g. a bench ``results.csv``) with a missing column or a bad cell;
    the message names the row (line) and the column."""


class UnreachableError(InputError):
    """A task-space target (tip position and probe axis) outside the reachable workspace."""


class ConfigError(ContinuumWrenchError, ValueError):
    """A configuration, calibration or scenario file is wrong."""


class UnknownKeyError(ConfigError):
    """A key that the schema does not know."""


class MissingKeyError(ConfigError):
    """A required key is absent."""


class BadValueError(ConfigError):
    """A known key has the wrong type, unit or value."""


class KeyFileError(ConfigError):
    """A pre-shared key file that is missing, malformed, or readable by other users
    (the message names the file and the fix, ``chmod 600 FILE``)."""


class CalibrationMismatchError(ConfigError):
    """A calibration file whose ``[identity]`` names another robot (model digest) or another
    load-cell board (ID, counts per newton) than the one it is applied to; the message names
    both sides and the way to apply it anyway (``--force``). A refusal: exit status 2."""


class EstimationError(ContinuumWrenchError):
    """The estimator cannot produce a wrench for these inputs."""


class ConvergenceError(ContinuumWrenchError):
    """A numerical solver did not converge (e.g. the Cosserat plant's shooting method); no
    result is returned rather than a wrong one."""


class ProtocolError(ContinuumWrenchError):
    """A frame or datagram that does not decode to a valid message."""


class FramingError(ProtocolError):
    """Serial framing (COBS / delimiter) is damaged."""


class ChecksumError(ProtocolError):
    """The CRC of a frame does not match its contents."""


class AuthenticationError(ProtocolError):
    """A datagram whose HMAC-SHA256 tag does not verify with the pre-shared key."""


class LinkBudgetError(ContinuumWrenchError, ValueError):
    """A configuration needs more of a link's capacity than allowed."""


class CommandError(ContinuumWrenchError, ValueError):
    """An actuator command rejected by the command limits."""


class BackendError(ContinuumWrenchError):
    """A device backend cannot do what was asked."""


class BackendUnavailableError(BackendError):
    """Unknown backend URL scheme, or the hardware / driver is not present."""


class BackendStateError(BackendError):
    """The call is not allowed in the backend's current lifecycle state."""


class DeviceFaultError(BackendError):
    """A device reported a fault; it stays latched until an explicit reset."""


class HeartbeatTimeoutError(BackendError):
    """A peer's heartbeat or sample stream went silent for longer than allowed."""


class DisconnectedError(BackendError):
    """The link to the device went away."""


class RecordingError(ContinuumWrenchError):
    """A log file cannot be written or read."""


class LogFormatError(RecordingError, ValueError):
    """A malformed, truncated or wrong-schema log file."""


class RecordingStoppedError(RecordingError):
    """A recording stopped for good (full disk, write error); data written before stays
    readable. The service turns it into an event and holds motion."""


class ChildSinkError(RecordingError):
    """A sink running in a child process (the live view) died or stopped answering."""


class SafetyError(ContinuumWrenchError):
    """The safety supervisor refused a command or faulted."""


class MotionAbortedError(SafetyError):
    """A motion that had started was stopped by a hold or a fault (not a refusal)."""


class DependencyMissingError(ContinuumWrenchError, ImportError):
    """An optional dependency is not installed; the message names the fix."""


def require(module: str, extra: str) -> object:
    """Import an optional dependency or fail fast naming the install command."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - exercised only without the extra
        raise DependencyMissingError(
            f"{module!r} is not installed; install it with: pip install 'continuum-wrench[{extra}]'"
        ) from exc


def unreadable(exc: OSError, what: str, path: object) -> str:
    """What to say when the ``what`` file at ``path`` cannot be opened (``exc``): missing,
    a directory, or unreadable."""
    if isinstance(exc, FileNotFoundError):
        return f"{what} file not found: {path}"
    if isinstance(exc, IsADirectoryError):
        return f"{what} path is a directory, not a file: {path}"
    return f"{what} file {path} cannot be read: {exc}"
