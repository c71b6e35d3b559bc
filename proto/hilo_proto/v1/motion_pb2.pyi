from hilo_proto.v1 import header_pb2 as _header_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class VelocityCommand(_message.Message):
    __slots__ = ("header", "v", "w", "mode")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    V_FIELD_NUMBER: _ClassVar[int]
    W_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    v: float
    w: float
    mode: str
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., v: _Optional[float] = ..., w: _Optional[float] = ..., mode: _Optional[str] = ...) -> None: ...

class Odometry(_message.Message):
    __slots__ = ("header", "x", "y", "theta", "v", "w", "left_wheel_velocity", "right_wheel_velocity", "armed", "stale_command")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    THETA_FIELD_NUMBER: _ClassVar[int]
    V_FIELD_NUMBER: _ClassVar[int]
    W_FIELD_NUMBER: _ClassVar[int]
    LEFT_WHEEL_VELOCITY_FIELD_NUMBER: _ClassVar[int]
    RIGHT_WHEEL_VELOCITY_FIELD_NUMBER: _ClassVar[int]
    ARMED_FIELD_NUMBER: _ClassVar[int]
    STALE_COMMAND_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    x: float
    y: float
    theta: float
    v: float
    w: float
    left_wheel_velocity: float
    right_wheel_velocity: float
    armed: bool
    stale_command: bool
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., x: _Optional[float] = ..., y: _Optional[float] = ..., theta: _Optional[float] = ..., v: _Optional[float] = ..., w: _Optional[float] = ..., left_wheel_velocity: _Optional[float] = ..., right_wheel_velocity: _Optional[float] = ..., armed: _Optional[bool] = ..., stale_command: _Optional[bool] = ...) -> None: ...

class Rollouts(_message.Message):
    __slots__ = ("header", "n_samples", "horizon", "sampled_xy", "costs", "chosen_index", "goal_xy", "tick_ms", "executed_xy", "executed_cost")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    N_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    HORIZON_FIELD_NUMBER: _ClassVar[int]
    SAMPLED_XY_FIELD_NUMBER: _ClassVar[int]
    COSTS_FIELD_NUMBER: _ClassVar[int]
    CHOSEN_INDEX_FIELD_NUMBER: _ClassVar[int]
    GOAL_XY_FIELD_NUMBER: _ClassVar[int]
    TICK_MS_FIELD_NUMBER: _ClassVar[int]
    EXECUTED_XY_FIELD_NUMBER: _ClassVar[int]
    EXECUTED_COST_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    n_samples: int
    horizon: int
    sampled_xy: _containers.RepeatedScalarFieldContainer[float]
    costs: _containers.RepeatedScalarFieldContainer[float]
    chosen_index: int
    goal_xy: _containers.RepeatedScalarFieldContainer[float]
    tick_ms: float
    executed_xy: _containers.RepeatedScalarFieldContainer[float]
    executed_cost: float
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., n_samples: _Optional[int] = ..., horizon: _Optional[int] = ..., sampled_xy: _Optional[_Iterable[float]] = ..., costs: _Optional[_Iterable[float]] = ..., chosen_index: _Optional[int] = ..., goal_xy: _Optional[_Iterable[float]] = ..., tick_ms: _Optional[float] = ..., executed_xy: _Optional[_Iterable[float]] = ..., executed_cost: _Optional[float] = ...) -> None: ...

class Transition(_message.Message):
    __slots__ = ("header", "robot", "robot_state", "human_forecast", "action", "next_state", "cost", "policy_version")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    ROBOT_STATE_FIELD_NUMBER: _ClassVar[int]
    HUMAN_FORECAST_FIELD_NUMBER: _ClassVar[int]
    ACTION_FIELD_NUMBER: _ClassVar[int]
    NEXT_STATE_FIELD_NUMBER: _ClassVar[int]
    COST_FIELD_NUMBER: _ClassVar[int]
    POLICY_VERSION_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    robot: str
    robot_state: _containers.RepeatedScalarFieldContainer[float]
    human_forecast: _containers.RepeatedScalarFieldContainer[float]
    action: _containers.RepeatedScalarFieldContainer[float]
    next_state: _containers.RepeatedScalarFieldContainer[float]
    cost: float
    policy_version: str
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., robot: _Optional[str] = ..., robot_state: _Optional[_Iterable[float]] = ..., human_forecast: _Optional[_Iterable[float]] = ..., action: _Optional[_Iterable[float]] = ..., next_state: _Optional[_Iterable[float]] = ..., cost: _Optional[float] = ..., policy_version: _Optional[str] = ...) -> None: ...
