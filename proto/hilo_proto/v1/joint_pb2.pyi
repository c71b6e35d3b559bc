from hilo_proto.v1 import header_pb2 as _header_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class EmgHealth(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    EMG_HEALTH_UNKNOWN: _ClassVar[EmgHealth]
    EMG_HEALTH_OK: _ClassVar[EmgHealth]
    EMG_HEALTH_FLAT: _ClassVar[EmgHealth]
    EMG_HEALTH_SATURATED: _ClassVar[EmgHealth]
    EMG_HEALTH_NAN: _ClassVar[EmgHealth]
    EMG_HEALTH_DISCONNECTED: _ClassVar[EmgHealth]
    EMG_HEALTH_ARTEFACT: _ClassVar[EmgHealth]
    EMG_HEALTH_CALIBRATING: _ClassVar[EmgHealth]
EMG_HEALTH_UNKNOWN: EmgHealth
EMG_HEALTH_OK: EmgHealth
EMG_HEALTH_FLAT: EmgHealth
EMG_HEALTH_SATURATED: EmgHealth
EMG_HEALTH_NAN: EmgHealth
EMG_HEALTH_DISCONNECTED: EmgHealth
EMG_HEALTH_ARTEFACT: EmgHealth
EMG_HEALTH_CALIBRATING: EmgHealth

class EmgRawBlock(_message.Message):
    __slots__ = ("header", "sample_rate_hz", "channels", "samples")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    SAMPLE_RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    CHANNELS_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    sample_rate_hz: float
    channels: _containers.RepeatedScalarFieldContainer[str]
    samples: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., sample_rate_hz: _Optional[float] = ..., channels: _Optional[_Iterable[str]] = ..., samples: _Optional[_Iterable[float]] = ...) -> None: ...

class EmgEnvelope(_message.Message):
    __slots__ = ("header", "e_r", "e_l", "mvc_r_pct", "mvc_l_pct", "health")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    E_R_FIELD_NUMBER: _ClassVar[int]
    E_L_FIELD_NUMBER: _ClassVar[int]
    MVC_R_PCT_FIELD_NUMBER: _ClassVar[int]
    MVC_L_PCT_FIELD_NUMBER: _ClassVar[int]
    HEALTH_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    e_r: float
    e_l: float
    mvc_r_pct: float
    mvc_l_pct: float
    health: EmgHealth
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., e_r: _Optional[float] = ..., e_l: _Optional[float] = ..., mvc_r_pct: _Optional[float] = ..., mvc_l_pct: _Optional[float] = ..., health: _Optional[_Union[EmgHealth, str]] = ...) -> None: ...

class JointState(_message.Message):
    __slots__ = ("header", "theta", "theta_dot", "torque", "armed")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    THETA_FIELD_NUMBER: _ClassVar[int]
    THETA_DOT_FIELD_NUMBER: _ClassVar[int]
    TORQUE_FIELD_NUMBER: _ClassVar[int]
    ARMED_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    theta: float
    theta_dot: float
    torque: float
    armed: bool
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., theta: _Optional[float] = ..., theta_dot: _Optional[float] = ..., torque: _Optional[float] = ..., armed: _Optional[bool] = ...) -> None: ...

class TorqueCommand(_message.Message):
    __slots__ = ("header", "torque", "policy_version")
    HEADER_FIELD_NUMBER: _ClassVar[int]
    TORQUE_FIELD_NUMBER: _ClassVar[int]
    POLICY_VERSION_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    torque: float
    policy_version: str
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., torque: _Optional[float] = ..., policy_version: _Optional[str] = ...) -> None: ...
