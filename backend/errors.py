"""One exception root for Vergence. Messages say what was expected and what to do next."""


class VergenceError(Exception):
    """Base of every error Vergence raises on purpose."""


class InputDataError(VergenceError):
    """A file or request did not have the expected shape or content."""


class CalibrationError(VergenceError):
    """A calibration could not be fitted, loaded or used."""


class DeviceError(VergenceError):
    """A device could not be opened, read or commanded."""


class SafetyRefusal(VergenceError):
    """A command was refused by the safety supervisor (the reason is the message)."""


class NotFoundError(VergenceError):
    """A stored object (participant, calibration, ...) does not exist."""


class ConflictError(VergenceError):
    """The request conflicts with the current state (e.g. a calibration is already running)."""
