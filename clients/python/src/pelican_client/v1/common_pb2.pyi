from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class ImageFormat(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    IMAGE_FORMAT_UNSPECIFIED: _ClassVar[ImageFormat]
    IMAGE_FORMAT_PNG: _ClassVar[ImageFormat]
    IMAGE_FORMAT_RAW_RGB8: _ClassVar[ImageFormat]

class ActionLayout(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ACTION_LAYOUT_UNSPECIFIED: _ClassVar[ActionLayout]
    ACTION_LAYOUT_UNIFIED_28: _ClassVar[ActionLayout]
    ACTION_LAYOUT_URDF_JOINT_ORDER: _ClassVar[ActionLayout]
IMAGE_FORMAT_UNSPECIFIED: ImageFormat
IMAGE_FORMAT_PNG: ImageFormat
IMAGE_FORMAT_RAW_RGB8: ImageFormat
ACTION_LAYOUT_UNSPECIFIED: ActionLayout
ACTION_LAYOUT_UNIFIED_28: ActionLayout
ACTION_LAYOUT_URDF_JOINT_ORDER: ActionLayout

class Image(_message.Message):
    __slots__ = ("encoded", "raw")
    ENCODED_FIELD_NUMBER: _ClassVar[int]
    RAW_FIELD_NUMBER: _ClassVar[int]
    encoded: bytes
    raw: RawImage
    def __init__(self, encoded: _Optional[bytes] = ..., raw: _Optional[_Union[RawImage, _Mapping]] = ...) -> None: ...

class RawImage(_message.Message):
    __slots__ = ("width", "height", "rgb8")
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    RGB8_FIELD_NUMBER: _ClassVar[int]
    width: int
    height: int
    rgb8: bytes
    def __init__(self, width: _Optional[int] = ..., height: _Optional[int] = ..., rgb8: _Optional[bytes] = ...) -> None: ...

class Video(_message.Message):
    __slots__ = ("frames", "fps")
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    FPS_FIELD_NUMBER: _ClassVar[int]
    frames: _containers.RepeatedCompositeFieldContainer[Image]
    fps: float
    def __init__(self, frames: _Optional[_Iterable[_Union[Image, _Mapping]]] = ..., fps: _Optional[float] = ...) -> None: ...

class CameraIntrinsics(_message.Message):
    __slots__ = ("fx", "fy", "cx", "cy", "width", "height")
    FX_FIELD_NUMBER: _ClassVar[int]
    FY_FIELD_NUMBER: _ClassVar[int]
    CX_FIELD_NUMBER: _ClassVar[int]
    CY_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    def __init__(self, fx: _Optional[float] = ..., fy: _Optional[float] = ..., cx: _Optional[float] = ..., cy: _Optional[float] = ..., width: _Optional[int] = ..., height: _Optional[int] = ...) -> None: ...

class Camera(_message.Message):
    __slots__ = ("registry_name", "intrinsics", "t_cam", "distortion")
    REGISTRY_NAME_FIELD_NUMBER: _ClassVar[int]
    INTRINSICS_FIELD_NUMBER: _ClassVar[int]
    T_CAM_FIELD_NUMBER: _ClassVar[int]
    DISTORTION_FIELD_NUMBER: _ClassVar[int]
    registry_name: str
    intrinsics: CameraIntrinsics
    t_cam: _containers.RepeatedScalarFieldContainer[float]
    distortion: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, registry_name: _Optional[str] = ..., intrinsics: _Optional[_Union[CameraIntrinsics, _Mapping]] = ..., t_cam: _Optional[_Iterable[float]] = ..., distortion: _Optional[_Iterable[float]] = ...) -> None: ...

class ActionTrajectory(_message.Message):
    __slots__ = ("layout", "row_width", "values", "clamp_to_limits")
    LAYOUT_FIELD_NUMBER: _ClassVar[int]
    ROW_WIDTH_FIELD_NUMBER: _ClassVar[int]
    VALUES_FIELD_NUMBER: _ClassVar[int]
    CLAMP_TO_LIMITS_FIELD_NUMBER: _ClassVar[int]
    layout: ActionLayout
    row_width: int
    values: _containers.RepeatedScalarFieldContainer[float]
    clamp_to_limits: bool
    def __init__(self, layout: _Optional[_Union[ActionLayout, str]] = ..., row_width: _Optional[int] = ..., values: _Optional[_Iterable[float]] = ..., clamp_to_limits: _Optional[bool] = ...) -> None: ...

class Checklist(_message.Message):
    __slots__ = ("success_criteria", "failure_modes")
    SUCCESS_CRITERIA_FIELD_NUMBER: _ClassVar[int]
    FAILURE_MODES_FIELD_NUMBER: _ClassVar[int]
    success_criteria: _containers.RepeatedScalarFieldContainer[str]
    failure_modes: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, success_criteria: _Optional[_Iterable[str]] = ..., failure_modes: _Optional[_Iterable[str]] = ...) -> None: ...

class Scores(_message.Message):
    __slots__ = ("q", "p", "a", "u", "success")
    Q_FIELD_NUMBER: _ClassVar[int]
    P_FIELD_NUMBER: _ClassVar[int]
    A_FIELD_NUMBER: _ClassVar[int]
    U_FIELD_NUMBER: _ClassVar[int]
    SUCCESS_FIELD_NUMBER: _ClassVar[int]
    q: float
    p: float
    a: float
    u: float
    success: bool
    def __init__(self, q: _Optional[float] = ..., p: _Optional[float] = ..., a: _Optional[float] = ..., u: _Optional[float] = ..., success: _Optional[bool] = ...) -> None: ...

class StageTimings(_message.Message):
    __slots__ = ("render_ms", "encode_ms", "rollout_ms", "decode_ms", "score_ms", "queue_ms", "total_ms")
    RENDER_MS_FIELD_NUMBER: _ClassVar[int]
    ENCODE_MS_FIELD_NUMBER: _ClassVar[int]
    ROLLOUT_MS_FIELD_NUMBER: _ClassVar[int]
    DECODE_MS_FIELD_NUMBER: _ClassVar[int]
    SCORE_MS_FIELD_NUMBER: _ClassVar[int]
    QUEUE_MS_FIELD_NUMBER: _ClassVar[int]
    TOTAL_MS_FIELD_NUMBER: _ClassVar[int]
    render_ms: float
    encode_ms: float
    rollout_ms: float
    decode_ms: float
    score_ms: float
    queue_ms: float
    total_ms: float
    def __init__(self, render_ms: _Optional[float] = ..., encode_ms: _Optional[float] = ..., rollout_ms: _Optional[float] = ..., decode_ms: _Optional[float] = ..., score_ms: _Optional[float] = ..., queue_ms: _Optional[float] = ..., total_ms: _Optional[float] = ...) -> None: ...

class ModelVersion(_message.Message):
    __slots__ = ("component", "name", "sha256")
    COMPONENT_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    SHA256_FIELD_NUMBER: _ClassVar[int]
    component: str
    name: str
    sha256: str
    def __init__(self, component: _Optional[str] = ..., name: _Optional[str] = ..., sha256: _Optional[str] = ...) -> None: ...

class Interval(_message.Message):
    __slots__ = ("lower", "upper")
    LOWER_FIELD_NUMBER: _ClassVar[int]
    UPPER_FIELD_NUMBER: _ClassVar[int]
    lower: float
    upper: float
    def __init__(self, lower: _Optional[float] = ..., upper: _Optional[float] = ...) -> None: ...
