from pelican_client.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class GenerateRolloutsRequest(_message.Message):
    __slots__ = ("initial_frame", "instruction", "robot", "camera", "candidates", "seed", "frame_format", "sampling_steps")
    INITIAL_FRAME_FIELD_NUMBER: _ClassVar[int]
    INSTRUCTION_FIELD_NUMBER: _ClassVar[int]
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    FRAME_FORMAT_FIELD_NUMBER: _ClassVar[int]
    SAMPLING_STEPS_FIELD_NUMBER: _ClassVar[int]
    initial_frame: _common_pb2.Image
    instruction: str
    robot: str
    camera: _common_pb2.Camera
    candidates: _containers.RepeatedCompositeFieldContainer[_common_pb2.ActionTrajectory]
    seed: int
    frame_format: _common_pb2.ImageFormat
    sampling_steps: int
    def __init__(self, initial_frame: _Optional[_Union[_common_pb2.Image, _Mapping]] = ..., instruction: _Optional[str] = ..., robot: _Optional[str] = ..., camera: _Optional[_Union[_common_pb2.Camera, _Mapping]] = ..., candidates: _Optional[_Iterable[_Union[_common_pb2.ActionTrajectory, _Mapping]]] = ..., seed: _Optional[int] = ..., frame_format: _Optional[_Union[_common_pb2.ImageFormat, str]] = ..., sampling_steps: _Optional[int] = ...) -> None: ...

class RolloutCandidate(_message.Message):
    __slots__ = ("candidate_index", "frames", "timings", "models")
    CANDIDATE_INDEX_FIELD_NUMBER: _ClassVar[int]
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    TIMINGS_FIELD_NUMBER: _ClassVar[int]
    MODELS_FIELD_NUMBER: _ClassVar[int]
    candidate_index: int
    frames: _containers.RepeatedCompositeFieldContainer[_common_pb2.Image]
    timings: _common_pb2.StageTimings
    models: _containers.RepeatedCompositeFieldContainer[_common_pb2.ModelVersion]
    def __init__(self, candidate_index: _Optional[int] = ..., frames: _Optional[_Iterable[_Union[_common_pb2.Image, _Mapping]]] = ..., timings: _Optional[_Union[_common_pb2.StageTimings, _Mapping]] = ..., models: _Optional[_Iterable[_Union[_common_pb2.ModelVersion, _Mapping]]] = ...) -> None: ...
