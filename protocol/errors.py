"""The project's exception tree.

Every error flexmlfd raises on purpose derives from :class:`FlexmlfdError`, so a caller
can catch the project's errors without catching programming mistakes::

    FlexmlfdError
    ├── ProtocolError        a message or key on the wire is malformed (never fatal to a process)
    ├── ConfigError          a config object or scenario file has a bad field (names the field)
    ├── TransportError       the network layer (zenoh) failed; wraps the library's exception
    ├── WorldError           the simulator was asked something impossible
    │   ├── UnknownRobotError
    │   ├── UnknownActionError
    │   └── RobotBusyError
    ├── LearnerError         the learner was misused
    │   └── NotFittedError   asked to decide before it was fitted
    ├── StoreError           the robot's demonstration database failed
    └── raised above this layer, beside the code that raises them:
        HubConflictError     teacher_hub.node: another hub already serves the session
        RepairError          teacher_hub.repair: a listing or an edit could not be done
        TeacherFunctionError teacher_hub.function: a teacher function raised or misanswered
        RunFailedError       deploy.api: the run ended without the hub finishing
        WaitTimeout          deploy.api: Session.wait gave up (also a TimeoutError)
"""

from __future__ import annotations


class FlexmlfdError(Exception):
    """Base class of every error raised on purpose by flexmlfd."""


class ProtocolError(FlexmlfdError):
    """A payload or key expression does not follow the wire contract (docs/protocol.md)."""


class ConfigError(FlexmlfdError, ValueError):
    """A configuration value is invalid; the message names the field and the value."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.reason = message

    def __reduce__(self) -> tuple[type[ConfigError], tuple[str, str]]:
        # pickled across processes (a fit pool's parameter check): rebuilt from its fields
        return type(self), (self.field, self.reason)


class TransportError(FlexmlfdError):
    """The transport (zenoh) failed; the library's exception is chained as __cause__."""


class WorldError(FlexmlfdError):
    """The simulated world was asked to do something it cannot."""


class UnknownRobotError(WorldError, KeyError):
    """No robot with that id exists in this world."""


class UnknownActionError(WorldError, ValueError):
    """The action is not one this world can execute."""


class RobotBusyError(WorldError):
    """The robot is still executing its previous durative action."""


class LearnerError(FlexmlfdError):
    """The learner was used in a way its contract does not allow."""


class NotFittedError(LearnerError, AttributeError):
    """The learner was asked to decide before ``fit`` was called."""


class StoreError(FlexmlfdError):
    """The demonstration store (SQLite) failed."""
