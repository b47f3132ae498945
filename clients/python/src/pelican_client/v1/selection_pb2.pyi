from pelican_client.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class SelectActionRequest(_message.Message):
    __slots__ = ("initial_frame", "instruction", "checklist", "robot", "camera", "candidates", "rule", "budget_ms", "interpolate_to", "seed", "return_frames", "frame_format")
    INITIAL_FRAME_FIELD_NUMBER: _ClassVar[int]
    INSTRUCTION_FIELD_NUMBER: _ClassVar[int]
    CHECKLIST_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    LAMBDA_FIELD_NUMBER: _ClassVar[int]
    RULE_FIELD_NUMBER: _ClassVar[int]
    BUDGET_MS_FIELD_NUMBER: _ClassVar[int]
    INTERPOLATE_TO_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    RETURN_FRAMES_FIELD_NUMBER: _ClassVar[int]
    FRAME_FORMAT_FIELD_NUMBER: _ClassVar[int]
    initial_frame: _common_pb2.Image
    instruction: str
    checklist: _common_pb2.Checklist
    robot: str
    camera: _common_pb2.Camera
    candidates: _containers.RepeatedCompositeFieldContainer[_common_pb2.ActionTrajectory]
    rule: SelectionRule
    budget_ms: int
    interpolate_to: int
    seed: int
    return_frames: bool
    frame_format: _common_pb2.ImageFormat
    def __init__(self, initial_frame: _Optional[_Union[_common_pb2.Image, _Mapping]] = ..., instruction: _Optional[str] = ..., checklist: _Optional[_Union[_common_pb2.Checklist, _Mapping]] = ..., robot: _Optional[str] = ..., camera: _Optional[_Union[_common_pb2.Camera, _Mapping]] = ..., candidates: _Optional[_Iterable[_Union[_common_pb2.ActionTrajectory, _Mapping]]] = ..., rule: _Optional[_Union[SelectionRule, _Mapping]] = ..., budget_ms: _Optional[int] = ..., interpolate_to: _Optional[int] = ..., seed: _Optional[int] = ..., return_frames: _Optional[bool] = ..., frame_format: _Optional[_Union[_common_pb2.ImageFormat, str]] = ..., **kwargs) -> None: ...

class SelectionRule(_message.Message):
    __slots__ = ("argmax", "softmax", "top_k")
    ARGMAX_FIELD_NUMBER: _ClassVar[int]
    SOFTMAX_FIELD_NUMBER: _ClassVar[int]
    TOP_K_FIELD_NUMBER: _ClassVar[int]
    argmax: Argmax
    softmax: Softmax
    top_k: TopK
    def __init__(self, argmax: _Optional[_Union[Argmax, _Mapping]] = ..., softmax: _Optional[_Union[Softmax, _Mapping]] = ..., top_k: _Optional[_Union[TopK, _Mapping]] = ...) -> None: ...

class Argmax(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class Softmax(_message.Message):
    __slots__ = ("temperature",)
    TEMPERATURE_FIELD_NUMBER: _ClassVar[int]
    temperature: float
    def __init__(self, temperature: _Optional[float] = ...) -> None: ...

class TopK(_message.Message):
    __slots__ = ("k",)
    K_FIELD_NUMBER: _ClassVar[int]
    k: int
    def __init__(self, k: _Optional[int] = ...) -> None: ...

class SelectActionResponse(_message.Message):
    __slots__ = ("chosen_index", "candidates", "finished_candidates", "timings", "from_cache", "models")
    CHOSEN_INDEX_FIELD_NUMBER: _ClassVar[int]
    CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    FINISHED_CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_FIELD_NUMBER: _ClassVar[int]
    FROM_CACHE_FIELD_NUMBER: _ClassVar[int]
    MODELS_FIELD_NUMBER: _ClassVar[int]
    chosen_index: int
    candidates: _containers.RepeatedCompositeFieldContainer[CandidateResult]
    finished_candidates: int
    timings: _common_pb2.StageTimings
    from_cache: bool
    models: _containers.RepeatedCompositeFieldContainer[_common_pb2.ModelVersion]
    def __init__(self, chosen_index: _Optional[int] = ..., candidates: _Optional[_Iterable[_Union[CandidateResult, _Mapping]]] = ..., finished_candidates: _Optional[int] = ..., timings: _Optional[_Union[_common_pb2.StageTimings, _Mapping]] = ..., from_cache: _Optional[bool] = ..., models: _Optional[_Iterable[_Union[_common_pb2.ModelVersion, _Mapping]]] = ...) -> None: ...

class CandidateResult(_message.Message):
    __slots__ = ("index", "finished", "scores", "predicted_frames")
    INDEX_FIELD_NUMBER: _ClassVar[int]
    FINISHED_FIELD_NUMBER: _ClassVar[int]
    SCORES_FIELD_NUMBER: _ClassVar[int]
    PREDICTED_FRAMES_FIELD_NUMBER: _ClassVar[int]
    index: int
    finished: bool
    scores: _common_pb2.Scores
    predicted_frames: _containers.RepeatedCompositeFieldContainer[_common_pb2.Image]
    def __init__(self, index: _Optional[int] = ..., finished: _Optional[bool] = ..., scores: _Optional[_Union[_common_pb2.Scores, _Mapping]] = ..., predicted_frames: _Optional[_Iterable[_Union[_common_pb2.Image, _Mapping]]] = ...) -> None: ...
