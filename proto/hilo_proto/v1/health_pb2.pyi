from hilo_proto.v1 import header_pb2 as _header_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ServiceState(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    SERVICE_STATE_UNKNOWN: _ClassVar[ServiceState]
    SERVICE_STATE_STARTING: _ClassVar[ServiceState]
    SERVICE_STATE_OK: _ClassVar[ServiceState]
    SERVICE_STATE_DEGRADED: _ClassVar[ServiceState]
    SERVICE_STATE_STOPPING: _ClassVar[ServiceState]
    SERVICE_STATE_ERROR: _ClassVar[ServiceState]
SERVICE_STATE_UNKNOWN: ServiceState
SERVICE_STATE_STARTING: ServiceState
SERVICE_STATE_OK: ServiceState
SERVICE_STATE_DEGRADED: ServiceState
SERVICE_STATE_STOPPING: ServiceState
SERVICE_STATE_ERROR: ServiceState

class Health(_message.Message):
    __slots__ = ("header", "service", "state", "rate_in_hz", "rate_out_hz", "dropped", "received", "published", "last_error", "uptime_s", "detail", "pid")
    class RateInHzEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    class RateOutHzEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    class DroppedEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: int
        def __init__(self, key: _Optional[str] = ..., value: _Optional[int] = ...) -> None: ...
    HEADER_FIELD_NUMBER: _ClassVar[int]
    SERVICE_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    RATE_IN_HZ_FIELD_NUMBER: _ClassVar[int]
    RATE_OUT_HZ_FIELD_NUMBER: _ClassVar[int]
    DROPPED_FIELD_NUMBER: _ClassVar[int]
    RECEIVED_FIELD_NUMBER: _ClassVar[int]
    PUBLISHED_FIELD_NUMBER: _ClassVar[int]
    LAST_ERROR_FIELD_NUMBER: _ClassVar[int]
    UPTIME_S_FIELD_NUMBER: _ClassVar[int]
    DETAIL_FIELD_NUMBER: _ClassVar[int]
    PID_FIELD_NUMBER: _ClassVar[int]
    header: _header_pb2.Header
    service: str
    state: ServiceState
    rate_in_hz: _containers.ScalarMap[str, float]
    rate_out_hz: _containers.ScalarMap[str, float]
    dropped: _containers.ScalarMap[str, int]
    received: int
    published: int
    last_error: str
    uptime_s: float
    detail: str
    pid: int
    def __init__(self, header: _Optional[_Union[_header_pb2.Header, _Mapping]] = ..., service: _Optional[str] = ..., state: _Optional[_Union[ServiceState, str]] = ..., rate_in_hz: _Optional[_Mapping[str, float]] = ..., rate_out_hz: _Optional[_Mapping[str, float]] = ..., dropped: _Optional[_Mapping[str, int]] = ..., received: _Optional[int] = ..., published: _Optional[int] = ..., last_error: _Optional[str] = ..., uptime_s: _Optional[float] = ..., detail: _Optional[str] = ..., pid: _Optional[int] = ...) -> None: ...
