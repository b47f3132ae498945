from pelican_client.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class SessionRequest(_message.Message):
    __slots__ = ("open", "chunk", "close")
    OPEN_FIELD_NUMBER: _ClassVar[int]
    CHUNK_FIELD_NUMBER: _ClassVar[int]
    CLOSE_FIELD_NUMBER: _ClassVar[int]
    open: SessionOpen
    chunk: SessionChunk
    close: SessionClose
    def __init__(self, open: _Optional[_Union[SessionOpen, _Mapping]] = ..., chunk: _Optional[_Union[SessionChunk, _Mapping]] = ..., close: _Optional[_Union[SessionClose, _Mapping]] = ...) -> None: ...

class SessionOpen(_message.Message):
    __slots__ = ("initial_frame", "instruction", "robot", "camera", "seed", "frame_format", "max_frames", "score_each_chunk", "checklist", "tau_succ", "gamma", "beta")
    INITIAL_FRAME_FIELD_NUMBER: _ClassVar[int]
    INSTRUCTION_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    FRAME_FORMAT_FIELD_NUMBER: _ClassVar[int]
    MAX_FRAMES_FIELD_NUMBER: _ClassVar[int]
    SCORE_EACH_CHUNK_FIELD_NUMBER: _ClassVar[int]
    CHECKLIST_FIELD_NUMBER: _ClassVar[int]
    LAMBDA_FIELD_NUMBER: _ClassVar[int]
    TAU_SUCC_FIELD_NUMBER: _ClassVar[int]
    GAMMA_FIELD_NUMBER: _ClassVar[int]
    BETA_FIELD_NUMBER: _ClassVar[int]
    initial_frame: _common_pb2.Image
    instruction: str
    robot: str
    camera: _common_pb2.Camera
    seed: int
    frame_format: _common_pb2.ImageFormat
    max_frames: int
    score_each_chunk: bool
    checklist: _common_pb2.Checklist
    tau_succ: float
    gamma: float
    beta: float
    def __init__(self, initial_frame: _Optional[_Union[_common_pb2.Image, _Mapping]] = ..., instruction: _Optional[str] = ..., robot: _Optional[str] = ..., camera: _Optional[_Union[_common_pb2.Camera, _Mapping]] = ..., seed: _Optional[int] = ..., frame_format: _Optional[_Union[_common_pb2.ImageFormat, str]] = ..., max_frames: _Optional[int] = ..., score_each_chunk: _Optional[bool] = ..., checklist: _Optional[_Union[_common_pb2.Checklist, _Mapping]] = ..., tau_succ: _Optional[float] = ..., gamma: _Optional[float] = ..., beta: _Optional[float] = ..., **kwargs) -> None: ...

class SessionChunk(_message.Message):
    __slots__ = ("actions", "score")
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    actions: _common_pb2.ActionTrajectory
    score: bool
    def __init__(self, actions: _Optional[_Union[_common_pb2.ActionTrajectory, _Mapping]] = ..., score: _Optional[bool] = ...) -> None: ...

class SessionClose(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class SessionResponse(_message.Message):
    __slots__ = ("opened", "chunk", "closed")
    OPENED_FIELD_NUMBER: _ClassVar[int]
    CHUNK_FIELD_NUMBER: _ClassVar[int]
    CLOSED_FIELD_NUMBER: _ClassVar[int]
    opened: SessionOpened
    chunk: SessionChunkResult
    closed: SessionClosed
    def __init__(self, opened: _Optional[_Union[SessionOpened, _Mapping]] = ..., chunk: _Optional[_Union[SessionChunkResult, _Mapping]] = ..., closed: _Optional[_Union[SessionClosed, _Mapping]] = ...) -> None: ...

class SessionLimits(_message.Message):
    __slots__ = ("max_chunks", "max_frames", "max_rows_per_chunk", "idle_timeout_ms", "memory_bytes")
    MAX_CHUNKS_FIELD_NUMBER: _ClassVar[int]
    MAX_FRAMES_FIELD_NUMBER: _ClassVar[int]
    MAX_ROWS_PER_CHUNK_FIELD_NUMBER: _ClassVar[int]
    IDLE_TIMEOUT_MS_FIELD_NUMBER: _ClassVar[int]
    MEMORY_BYTES_FIELD_NUMBER: _ClassVar[int]
    max_chunks: int
    max_frames: int
    max_rows_per_chunk: int
    idle_timeout_ms: int
    memory_bytes: int
    def __init__(self, max_chunks: _Optional[int] = ..., max_frames: _Optional[int] = ..., max_rows_per_chunk: _Optional[int] = ..., idle_timeout_ms: _Optional[int] = ..., memory_bytes: _Optional[int] = ...) -> None: ...

class SessionOpened(_message.Message):
    __slots__ = ("limits", "models")
    LIMITS_FIELD_NUMBER: _ClassVar[int]
    MODELS_FIELD_NUMBER: _ClassVar[int]
    limits: SessionLimits
    models: _containers.RepeatedCompositeFieldContainer[_common_pb2.ModelVersion]
    def __init__(self, limits: _Optional[_Union[SessionLimits, _Mapping]] = ..., models: _Optional[_Iterable[_Union[_common_pb2.ModelVersion, _Mapping]]] = ...) -> None: ...

class SessionChunkResult(_message.Message):
    __slots__ = ("chunk_index", "frames", "first_frame_index", "scores", "timings")
    CHUNK_INDEX_FIELD_NUMBER: _ClassVar[int]
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    FIRST_FRAME_INDEX_FIELD_NUMBER: _ClassVar[int]
    SCORES_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_FIELD_NUMBER: _ClassVar[int]
    chunk_index: int
    frames: _containers.RepeatedCompositeFieldContainer[_common_pb2.Image]
    first_frame_index: int
    scores: SessionScores
    timings: _common_pb2.StageTimings
    def __init__(self, chunk_index: _Optional[int] = ..., frames: _Optional[_Iterable[_Union[_common_pb2.Image, _Mapping]]] = ..., first_frame_index: _Optional[int] = ..., scores: _Optional[_Union[SessionScores, _Mapping]] = ..., timings: _Optional[_Union[_common_pb2.StageTimings, _Mapping]] = ...) -> None: ...

class SessionScores(_message.Message):
    __slots__ = ("scores", "prefix_frames", "dense_reward", "scored_prefixes", "tau_succ")
    SCORES_FIELD_NUMBER: _ClassVar[int]
    PREFIX_FRAMES_FIELD_NUMBER: _ClassVar[int]
    DENSE_REWARD_FIELD_NUMBER: _ClassVar[int]
    SCORED_PREFIXES_FIELD_NUMBER: _ClassVar[int]
    LAMBDA_FIELD_NUMBER: _ClassVar[int]
    TAU_SUCC_FIELD_NUMBER: _ClassVar[int]
    scores: _common_pb2.Scores
    prefix_frames: int
    dense_reward: float
    scored_prefixes: int
    tau_succ: float
    def __init__(self, scores: _Optional[_Union[_common_pb2.Scores, _Mapping]] = ..., prefix_frames: _Optional[int] = ..., dense_reward: _Optional[float] = ..., scored_prefixes: _Optional[int] = ..., tau_succ: _Optional[float] = ..., **kwargs) -> None: ...

class SessionClosed(_message.Message):
    __slots__ = ("chunks", "frames")
    CHUNKS_FIELD_NUMBER: _ClassVar[int]
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    chunks: int
    frames: int
    def __init__(self, chunks: _Optional[int] = ..., frames: _Optional[int] = ...) -> None: ...
