"""Structured errors: every failure a user, client or arm controller can cause has a code and facts.

One value, ``Failure(code, message, stage, segment, facts)``, says what went wrong; every error the
product raises (``AdlMotionError`` and its kinds) carries one, and ``to_dict`` is its one wire form
(docs/API.md, docs/PROTOCOL.md "Errors"): ``{"ok": false, "error": {"code", "message", "detail"?,
"segment"?}}``. ``stage`` (which planning stage failed, ``PlanStatus``) is for the caller in
Python; the wire carries the code, the facts and the segment only.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any


class ErrorCode(StrEnum):
    """Every code an error may carry. A ``StrEnum``: it compares equal to, and serializes as, its
    snake_case value, which is the stable wire code."""

    ERROR = "error"
    # a request, argument or file that does not follow the contract
    INVALID_INPUT = "invalid_input"
    INVALID_ARGUMENTS = "invalid_arguments"
    INVALID_REQUEST = "invalid_request"
    INVALID_JSON = "invalid_json"
    REQUEST_TOO_LARGE = "request_too_large"
    INVALID_KEY = "invalid_key"
    INVALID_ENDPOINT = "invalid_endpoint"
    INVALID_SCENE = "invalid_scene"
    UNKNOWN_SCENE = "unknown_scene"
    SCENE_PATH_REFUSED = "scene_path_refused"
    INVALID_GOAL_FILE = "invalid_goal_file"
    INVALID_MOUNT = "invalid_mount"
    INVALID_TASK = "invalid_task"
    UNKNOWN_ADL = "unknown_adl"
    UNKNOWN_PLAN = "unknown_plan"
    STANDOFF_OUT_OF_RANGE = "standoff_out_of_range"  # a bite presentation's settings (ADL feed)
    HOLD_OUT_OF_RANGE = "hold_out_of_range"
    PRESENTATION_UNUSED = "presentation_unused"
    # a well-formed request that cannot be served: the planner's reasons
    INFEASIBLE = "infeasible"
    UNREACHABLE = "unreachable"
    START_IN_COLLISION = "start_in_collision"
    NO_PATH = "no_path"
    CARTESIAN_DISCONTINUITY = "cartesian_discontinuity"
    ORIENTATION_CONSTRAINT = "orientation_constraint"
    GRASP_CONSTRAINT = "grasp_constraint"  # the hand leaves the handle it holds (planner/constrained_path.py)
    ZERO_LENGTH_PATH = "zero_length_path"
    PARAMETERIZATION_FAILED = "parameterization_failed"
    SETPOINT_GENERATION_FAILED = "setpoint_generation_failed"
    PAYLOAD_LIMIT = "payload_limit"
    # ... and the verifier's (planner/verification.py REASONS)
    INCONSISTENT_STREAM = "inconsistent_stream"
    JOINT_LIMITS = "joint_limits"
    VELOCITY_LIMIT = "velocity_limit"
    ACCELERATION_LIMIT = "acceleration_limit"
    JERK_LIMIT = "jerk_limit"
    TORQUE_LIMIT = "torque_limit"
    COLLISION = "collision"
    SPEED_LIMIT = "speed_limit"
    GOAL_NOT_REACHED = "goal_not_reached"
    # the service and the arm
    BUSY = "busy"
    SHUTTING_DOWN = "shutting_down"
    WORKER_CRASHED = "worker_crashed"
    WORKER_TIMEOUT = "worker_timeout"
    PLANNER_UNAVAILABLE = "planner_unavailable"
    STREAMER_UNAVAILABLE = "streamer_unavailable"
    ZENOH_OPEN_FAILED = "zenoh_open_failed"
    EXECUTING = "executing"
    INVALID_PLAN = "invalid_plan"
    ARM_ABSENT = "arm_absent"
    ARM_AMBIGUOUS = "arm_ambiguous"
    ARM_STATE_INVALID = "arm_state_invalid"
    ARM_STATE_STALE = "arm_state_stale"
    ARM_FAULT = "arm_fault"
    ARM_MOVING = "arm_moving"
    ARM_NOT_IN_FAULT = "arm_not_in_fault"  # a clear-fault request to an arm without a fault
    START_MISMATCH = "start_mismatch"
    CONNECTION_UNVERIFIED = "connection_unverified"
    ALREADY_AT_REST = "already_at_rest"
    # feasibility batches on a cluster
    SCHEDULER_UNREACHABLE = "scheduler_unreachable"
    NO_DASK_WORKERS = "no_dask_workers"
    # clients
    SERVICE_UNAVAILABLE = "service_unavailable"
    TIMEOUT = "timeout"
    REPLY_ERROR = "reply_error"
    INVALID_REPLY = "invalid_reply"
    PORT_IN_USE = "port_in_use"
    CHILD_EXITED = "child_exited"
    INTERRUPTED = "interrupted"
    INTERNAL_ERROR = "internal_error"
    # the assistive page (clients/ui)
    FORBIDDEN = "forbidden"
    FORBIDDEN_ORIGIN = "forbidden_origin"
    NOT_READY = "not_ready"


_CODES = {c.value: c for c in ErrorCode}


def error_code(code: str) -> ErrorCode | str:
    """``code`` as its ErrorCode. A code this version does not know (another service's, a newer
    one's) stays the string it is: reporting an error must never itself fail. The product's own
    codes are all known (tests/test_error_codes.py reads them from the source)."""
    return code if isinstance(code, ErrorCode) else _CODES.get(str(code), str(code))


class Stage(StrEnum):
    """The planning stage a failure happened in (``Failure.stage``)."""

    IK = "ik"  # goal resolution: every IK solution of the goal, filtered and ranked
    PATH = "path"  # OMPL or the Cartesian path
    TIMING = "timing"  # TOPP-RA under the limits, and ruckig's 250 Hz following
    VERIFY = "verify"  # the check of every setpoint


class PlanStatus(StrEnum):
    """How a plan ended (``PlanResult.status``): success, or the stage that failed."""

    SUCCESS = "success"
    GOAL_FAILED = "goal_failed"
    PATH_FAILED = "path_failed"
    TIMING_FAILED = "timing_failed"
    VERIFICATION_FAILED = "verification_failed"
    FAILED = "failed"  # before or outside the stages (the request, the scene)

    @classmethod
    def of(cls, failure: "Failure") -> "PlanStatus":
        """The status of a plan that failed with ``failure``: its stage's."""
        return {Stage.IK: cls.GOAL_FAILED, Stage.PATH: cls.PATH_FAILED, Stage.TIMING: cls.TIMING_FAILED,
                Stage.VERIFY: cls.VERIFICATION_FAILED}.get(failure.stage, cls.FAILED)


@dataclass(frozen=True)
class Failure:
    """What went wrong: ``code``, a ``message`` naming the problem and the fix, the pipeline
    ``stage`` and task ``segment`` (label) where it happened when known, and structured ``facts``
    (the wire's ``detail``: field, joint, bodies, limits...)."""

    code: ErrorCode | str
    message: str
    stage: Stage | None = None
    segment: str | None = None
    facts: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "code", error_code(self.code))

    def at(self, *, stage: str | None = None, segment: str | None = None) -> "Failure":
        """This failure placed at ``stage`` / ``segment`` (a new value; what is already known stays)."""
        return replace(self, stage=self.stage if self.stage is not None else stage,
                       segment=self.segment if self.segment is not None else segment)

    def to_dict(self) -> dict[str, Any]:
        err: dict[str, Any] = {"code": str(self.code), "message": self.message}
        if self.facts:
            err["detail"] = self.facts
        if self.segment is not None:
            err["segment"] = self.segment
        return {"ok": False, "error": err}


class AdlMotionError(Exception):
    """Base of every error the product reports; its ``failure`` is what the caller and the wire get."""

    code = ErrorCode.ERROR  # each kind's default; an instance's own is its failure's

    def __init__(self, message: str, code: str | None = None, **detail: Any):
        super().__init__(message)
        self._set(Failure(type(self).code if code is None else code, message, facts=detail))

    @classmethod
    def of(cls, failure: Failure) -> "AdlMotionError":
        """An error of this kind carrying ``failure`` (e.g. a caught one's failure placed at its segment)."""
        err = cls.__new__(cls)  # not cls(...): a kind may take other arguments (StartRefused's code first)
        Exception.__init__(err, failure.message)
        err._set(failure)
        return err

    def _set(self, failure: Failure) -> None:
        self.failure = failure
        self.code = failure.code

    @property
    def message(self) -> str:
        return self.failure.message

    @property
    def detail(self) -> dict[str, Any]:
        return self.failure.facts

    def to_dict(self) -> dict[str, Any]:
        return self.failure.to_dict()


class InvalidInput(AdlMotionError):
    """A request, argument or file that does not follow the contract."""

    code = ErrorCode.INVALID_INPUT


class SceneError(InvalidInput):
    code = ErrorCode.INVALID_SCENE


class Infeasible(AdlMotionError):
    """A well-formed request that cannot be served; ``code`` is a reason code (docs/PROTOCOL.md, "Errors")."""

    code = ErrorCode.INFEASIBLE


def error_dict(code: str, message: str, **detail: Any) -> dict[str, Any]:
    return Failure(code, message, facts=detail).to_dict()
