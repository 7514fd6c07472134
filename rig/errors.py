"""One exception tree for the rig."""


class RigError(Exception):
    """Base of every error the rig raises on purpose."""


class ScenarioError(RigError, ValueError):
    """A scenario file that cannot be run; the message names file, field and form."""


class FirmwareError(RigError):
    """The firmware misbehaved: did not build, start, answer or stay alive."""


class FirmwareBuildError(FirmwareError):
    """``make`` failed on the native firmware."""


class HandshakeError(FirmwareError):
    """HELLO/CONFIG did not complete (no answer, wrong version, rejected)."""


class FirmwareExited(FirmwareError):
    """The firmware process ended during the run."""

    def __init__(self, message: str, exit_code: int | None, tick: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code
        self.tick = tick


class FirmwareStalled(FirmwareError):
    """The firmware stopped answering (alive but silent)."""

    def __init__(self, message: str, tick: int) -> None:
        super().__init__(message)
        self.tick = tick
