from pelican_client.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ScoreRolloutsRequest(_message.Message):
    __slots__ = ("videos", "instruction", "checklist", "tau_succ")
    VIDEOS_FIELD_NUMBER: _ClassVar[int]
    INSTRUCTION_FIELD_NUMBER: _ClassVar[int]
    CHECKLIST_FIELD_NUMBER: _ClassVar[int]
    LAMBDA_FIELD_NUMBER: _ClassVar[int]
    TAU_SUCC_FIELD_NUMBER: _ClassVar[int]
    videos: _containers.RepeatedCompositeFieldContainer[_common_pb2.Video]
    instruction: str
    checklist: _common_pb2.Checklist
    tau_succ: float
    def __init__(self, videos: _Optional[_Iterable[_Union[_common_pb2.Video, _Mapping]]] = ..., instruction: _Optional[str] = ..., checklist: _Optional[_Union[_common_pb2.Checklist, _Mapping]] = ..., tau_succ: _Optional[float] = ..., **kwargs) -> None: ...

class ScoreRolloutsResponse(_message.Message):
    __slots__ = ("scores", "tau_succ", "model", "timings")
    SCORES_FIELD_NUMBER: _ClassVar[int]
    LAMBDA_FIELD_NUMBER: _ClassVar[int]
    TAU_SUCC_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_FIELD_NUMBER: _ClassVar[int]
    scores: _containers.RepeatedCompositeFieldContainer[_common_pb2.Scores]
    tau_succ: float
    model: _common_pb2.ModelVersion
    timings: _common_pb2.StageTimings
    def __init__(self, scores: _Optional[_Iterable[_Union[_common_pb2.Scores, _Mapping]]] = ..., tau_succ: _Optional[float] = ..., model: _Optional[_Union[_common_pb2.ModelVersion, _Mapping]] = ..., timings: _Optional[_Union[_common_pb2.StageTimings, _Mapping]] = ..., **kwargs) -> None: ...
