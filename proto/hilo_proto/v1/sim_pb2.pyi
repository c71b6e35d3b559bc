from hilo_proto.v1 import header_pb2 as _header_pb2
from hilo_proto.v1 import human_pb2 as _human_pb2
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Pose2(_message.Message):
    __slots__ = ("x", "y", "theta")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    THETA_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    theta: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., theta: _Optional[float] = ...) -> None: ...

class SimTruth(_message.Message):
    __slots__ = ("header", "user_com", "left_leg", "right_leg", "robot", "reference_rollator", "reference_coupling", "stride_length", "gait_phase", "trajectory", "profile", "theta", "theta_dot", "target", "walk_ended")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    USER_COM_FIELD_NUMBER: _ClassVar[int]
    LEFT_LEG_FIELD_NUMBER: _ClassVar[int]
    RIGHT_LEG_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    REFERENCE_ROLLATOR_FIELD_NUMBER: _ClassVar[int]
    REFERENCE_COUPLING_FIELD_NUMBER: _ClassVar[int]
    STRIDE_LENGTH_FIELD_NUMBER: _ClassVar[int]
    GAIT_PHASE_FIELD_NUMBER: _ClassVar[int]
    TRAJECTORY_FIELD_NUMBER: _ClassVar[int]
    PROFILE_FIELD_NUMBER: _ClassVar[int]
    THETA_FIELD_NUMBER: _ClassVar[int]
    THETA_DOT_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    WALK_ENDED_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    user_com: _human_pb2.HumanCoM
    left_leg: _human_pb2.Point2
    right_leg: _human_pb2.Point2
    robot: Pose2
    reference_rollator: Pose2
    reference_coupling: _human_pb2.Coupling
    stride_length: float
    gait_phase: float
    trajectory: str
    profile: str
    theta: float
    theta_dot: float
    target: float
    walk_ended: bool
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., user_com: _Optional[_Union[_human_pb2.HumanCoM, _Mapping]] = ..., left_leg: _Optional[_Union[_human_pb2.Point2, _Mapping]] = ..., right_leg: _Optional[_Union[_human_pb2.Point2, _Mapping]] = ..., robot: _Optional[_Union[Pose2, _Mapping]] = ..., reference_rollator: _Optional[_Union[Pose2, _Mapping]] = ..., reference_coupling: _Optional[_Union[_human_pb2.Coupling, _Mapping]] = ..., stride_length: _Optional[float] = ..., gait_phase: _Optional[float] = ..., trajectory: _Optional[str] = ..., profile: _Optional[str] = ..., theta: _Optional[float] = ..., theta_dot: _Optional[float] = ..., target: _Optional[float] = ..., walk_ended: _Optional[bool] = ...) -> None: ...
