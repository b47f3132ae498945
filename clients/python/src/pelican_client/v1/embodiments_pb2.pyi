from pelican_client.v1 import common_pb2 as _common_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Side(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    SIDE_UNSPECIFIED: _ClassVar[Side]
    SIDE_LEFT: _ClassVar[Side]
    SIDE_RIGHT: _ClassVar[Side]
SIDE_UNSPECIFIED: Side
SIDE_LEFT: Side
SIDE_RIGHT: Side

class ListRobotsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListRobotsResponse(_message.Message):
    __slots__ = ("robots",)
    ROBOTS_FIELD_NUMBER: _ClassVar[int]
    robots: _containers.RepeatedCompositeFieldContainer[RobotSummary]
    def __init__(self, robots: _Optional[_Iterable[_Union[RobotSummary, _Mapping]]] = ...) -> None: ...

class RobotSummary(_message.Message):
    __slots__ = ("name", "description", "sides", "actuated_joints")
    NAME_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    SIDES_FIELD_NUMBER: _ClassVar[int]
    ACTUATED_JOINTS_FIELD_NUMBER: _ClassVar[int]
    name: str
    description: str
    sides: _containers.RepeatedScalarFieldContainer[Side]
    actuated_joints: int
    def __init__(self, name: _Optional[str] = ..., description: _Optional[str] = ..., sides: _Optional[_Iterable[_Union[Side, str]]] = ..., actuated_joints: _Optional[int] = ...) -> None: ...

class DescribeRobotRequest(_message.Message):
    __slots__ = ("robot",)
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    robot: str
    def __init__(self, robot: _Optional[str] = ...) -> None: ...

class DescribeRobotResponse(_message.Message):
    __slots__ = ("robot",)
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    robot: RobotDescription
    def __init__(self, robot: _Optional[_Union[RobotDescription, _Mapping]] = ...) -> None: ...

class RobotDescription(_message.Message):
    __slots__ = ("name", "description", "sides", "joints", "unified_slot_mask", "grippers", "default_cameras", "root_link")
    NAME_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    SIDES_FIELD_NUMBER: _ClassVar[int]
    JOINTS_FIELD_NUMBER: _ClassVar[int]
    UNIFIED_SLOT_MASK_FIELD_NUMBER: _ClassVar[int]
    GRIPPERS_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_CAMERAS_FIELD_NUMBER: _ClassVar[int]
    ROOT_LINK_FIELD_NUMBER: _ClassVar[int]
    name: str
    description: str
    sides: _containers.RepeatedScalarFieldContainer[Side]
    joints: _containers.RepeatedCompositeFieldContainer[JointDescription]
    unified_slot_mask: _containers.RepeatedScalarFieldContainer[bool]
    grippers: _containers.RepeatedCompositeFieldContainer[GripperRange]
    default_cameras: _containers.RepeatedCompositeFieldContainer[NamedCamera]
    root_link: str
    def __init__(self, name: _Optional[str] = ..., description: _Optional[str] = ..., sides: _Optional[_Iterable[_Union[Side, str]]] = ..., joints: _Optional[_Iterable[_Union[JointDescription, _Mapping]]] = ..., unified_slot_mask: _Optional[_Iterable[bool]] = ..., grippers: _Optional[_Iterable[_Union[GripperRange, _Mapping]]] = ..., default_cameras: _Optional[_Iterable[_Union[NamedCamera, _Mapping]]] = ..., root_link: _Optional[str] = ...) -> None: ...

class JointDescription(_message.Message):
    __slots__ = ("name", "kind", "lower", "upper", "unlimited", "max_velocity", "unified_slot")
    NAME_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    LOWER_FIELD_NUMBER: _ClassVar[int]
    UPPER_FIELD_NUMBER: _ClassVar[int]
    UNLIMITED_FIELD_NUMBER: _ClassVar[int]
    MAX_VELOCITY_FIELD_NUMBER: _ClassVar[int]
    UNIFIED_SLOT_FIELD_NUMBER: _ClassVar[int]
    name: str
    kind: str
    lower: float
    upper: float
    unlimited: bool
    max_velocity: float
    unified_slot: int
    def __init__(self, name: _Optional[str] = ..., kind: _Optional[str] = ..., lower: _Optional[float] = ..., upper: _Optional[float] = ..., unlimited: _Optional[bool] = ..., max_velocity: _Optional[float] = ..., unified_slot: _Optional[int] = ...) -> None: ...

class GripperRange(_message.Message):
    __slots__ = ("side", "closed", "open")
    SIDE_FIELD_NUMBER: _ClassVar[int]
    CLOSED_FIELD_NUMBER: _ClassVar[int]
    OPEN_FIELD_NUMBER: _ClassVar[int]
    side: Side
    closed: float
    open: float
    def __init__(self, side: _Optional[_Union[Side, str]] = ..., closed: _Optional[float] = ..., open: _Optional[float] = ...) -> None: ...

class NamedCamera(_message.Message):
    __slots__ = ("name", "camera")
    NAME_FIELD_NUMBER: _ClassVar[int]
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    name: str
    camera: _common_pb2.Camera
    def __init__(self, name: _Optional[str] = ..., camera: _Optional[_Union[_common_pb2.Camera, _Mapping]] = ...) -> None: ...

class RenderActionVideoRequest(_message.Message):
    __slots__ = ("robot", "camera", "actions", "frame_format", "overlay_background")
    ROBOT_FIELD_NUMBER: _ClassVar[int]
    CAMERA_FIELD_NUMBER: _ClassVar[int]
    ACTIONS_FIELD_NUMBER: _ClassVar[int]
    FRAME_FORMAT_FIELD_NUMBER: _ClassVar[int]
    OVERLAY_BACKGROUND_FIELD_NUMBER: _ClassVar[int]
    robot: str
    camera: _common_pb2.Camera
    actions: _common_pb2.ActionTrajectory
    frame_format: _common_pb2.ImageFormat
    overlay_background: _common_pb2.Image
    def __init__(self, robot: _Optional[str] = ..., camera: _Optional[_Union[_common_pb2.Camera, _Mapping]] = ..., actions: _Optional[_Union[_common_pb2.ActionTrajectory, _Mapping]] = ..., frame_format: _Optional[_Union[_common_pb2.ImageFormat, str]] = ..., overlay_background: _Optional[_Union[_common_pb2.Image, _Mapping]] = ...) -> None: ...

class RenderActionVideoResponse(_message.Message):
    __slots__ = ("frames", "points_behind_camera")
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    POINTS_BEHIND_CAMERA_FIELD_NUMBER: _ClassVar[int]
    frames: _containers.RepeatedCompositeFieldContainer[_common_pb2.Image]
    points_behind_camera: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, frames: _Optional[_Iterable[_Union[_common_pb2.Image, _Mapping]]] = ..., points_behind_camera: _Optional[_Iterable[int]] = ...) -> None: ...
