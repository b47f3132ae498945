"""Typed request inputs (cameras, checklists, selection rules, action chunks) and their messages.

Each helper checks the structure that only the caller can get wrong in Python (array shapes,
dtypes, finite values, the 28 columns of the unified layout) and raises ValueError naming the
argument. Numeric limits that the server documents (joint limits, row counts, image sizes) are
left to the server, which answers INVALID_ARGUMENT naming the field and the limit.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Optional, Sequence, Union

import numpy as np

from pelican_client.v1 import common_pb2, evaluation_pb2, selection_pb2

__all__ = [
    "UNIFIED_WIDTH",
    "ActionLayoutName",
    "Camera",
    "RegistryCamera",
    "CameraSpec",
    "Checklist",
    "Bootstrap",
    "Softmax",
    "TopK",
    "Rule",
    "camera_to_proto",
    "checklist_to_proto",
    "rule_to_proto",
    "trajectory_to_proto",
    "layout_to_proto",
]

#: Columns of the unified action layout of report Sec. 3.2 (two sides of arm 7 + gripper 1 +
#: hand 6).
UNIFIED_WIDTH = 28

ActionLayoutName = Literal["unified", "urdf"]

_LAYOUTS = {
    "unified": common_pb2.ACTION_LAYOUT_UNIFIED_28,
    "urdf": common_pb2.ACTION_LAYOUT_URDF_JOINT_ORDER,
}

_REAL_KINDS = "iuf"  # signed and unsigned integers, floats; not bool, complex or objects


def real_array(name: str, values: object, ndim: int) -> np.ndarray:
    """``values`` as a finite float64 array with ``ndim`` dimensions, or ValueError."""
    try:
        array = np.asarray(values) if not isinstance(values, np.ndarray) else values
    except ValueError:  # ragged nested sequences
        raise ValueError(
            f"{name} must be a rectangular array with {ndim} dimension(s); rows differ in length"
        ) from None
    if array.dtype.kind not in _REAL_KINDS:
        raise ValueError(f"{name} must hold real numbers (int or float), got dtype {array.dtype}")
    if array.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimension(s), got shape {array.shape}")
    array = array.astype(np.float64, copy=False)
    bad = np.argwhere(~np.isfinite(array))
    if bad.size:
        where = tuple(int(i) for i in bad[0])
        raise ValueError(f"{name} must be finite, got {array[where]} at index {list(where)}")
    return array


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated pinhole camera (OpenCV convention: x right, y down, z forward).

    ``t_cam`` is the 4x4 transform from the robot's reference (URDF root) frame to the camera
    frame; ``distortion`` is Brown-Conrady ``[k1, k2, p1, p2, k3]`` or empty for none.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    t_cam: np.ndarray
    distortion: Sequence[float] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not isinstance(value, (int, float, np.integer, np.floating)) or not np.isfinite(
                value
            ):
                raise ValueError(f"camera.{name} must be a finite number, got {value!r}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
                raise ValueError(f"camera.{name} must be a positive integer, got {value!r}")
        t_cam = real_array("camera.t_cam", self.t_cam, 2)
        if t_cam.shape != (4, 4):
            raise ValueError(f"camera.t_cam must have shape (4, 4), got {t_cam.shape}")
        object.__setattr__(self, "t_cam", t_cam)
        distortion = real_array("camera.distortion", np.asarray(self.distortion, dtype=float), 1)
        if distortion.size not in (0, 5):
            raise ValueError(
                "camera.distortion must be empty or [k1, k2, p1, p2, k3] (5 values), "
                f"got {distortion.size} values"
            )
        object.__setattr__(self, "distortion", tuple(float(v) for v in distortion))

    def __eq__(self, other: object) -> bool:
        # Field-wise, with the transform compared by value (a generated __eq__ would compare
        # numpy arrays with `==`, whose truth value is ambiguous).
        if not isinstance(other, Camera):
            return NotImplemented
        return (self.fx, self.fy, self.cx, self.cy, self.width, self.height, self.distortion) == (
            other.fx,
            other.fy,
            other.cx,
            other.cy,
            other.width,
            other.height,
            other.distortion,
        ) and np.array_equal(self.t_cam, other.t_cam)

    __hash__ = None  # mutable array inside


@dataclass(frozen=True)
class RegistryCamera:
    """One of the robot's default cameras, by its registry name (see ``describe_robot``)."""

    name: str


CameraSpec = Union[Camera, RegistryCamera, str]


def camera_to_proto(camera: CameraSpec) -> common_pb2.Camera:
    """A ``Camera`` message; a plain string is a registry camera name."""
    if isinstance(camera, str):
        camera = RegistryCamera(camera)
    if isinstance(camera, RegistryCamera):
        if not camera.name:
            raise ValueError("camera registry name must not be empty")
        return common_pb2.Camera(registry_name=camera.name)
    if isinstance(camera, Camera):
        return common_pb2.Camera(
            intrinsics=common_pb2.CameraIntrinsics(
                fx=float(camera.fx),
                fy=float(camera.fy),
                cx=float(camera.cx),
                cy=float(camera.cy),
                width=int(camera.width),
                height=int(camera.height),
            ),
            t_cam=camera.t_cam.ravel().tolist(),
            distortion=list(camera.distortion),
        )
    raise TypeError(
        f"camera must be a Camera, a RegistryCamera or a registry name, got {type(camera).__name__}"
    )


def camera_from_proto(camera: common_pb2.Camera) -> CameraSpec:
    if camera.registry_name:
        return RegistryCamera(camera.registry_name)
    k = camera.intrinsics
    return Camera(
        fx=k.fx,
        fy=k.fy,
        cx=k.cx,
        cy=k.cy,
        width=k.width,
        height=k.height,
        t_cam=np.asarray(camera.t_cam, dtype=np.float64).reshape(4, 4),
        distortion=tuple(camera.distortion),
    )


@dataclass(frozen=True)
class Checklist:
    """Success criteria and failure modes that condition the evaluator (report Sec. 4.1)."""

    success_criteria: Sequence[str] = ()
    failure_modes: Sequence[str] = ()


def checklist_to_proto(checklist: Optional[Checklist]) -> Optional[common_pb2.Checklist]:
    if checklist is None:
        return None
    if not isinstance(checklist, Checklist):
        raise TypeError(f"checklist must be a Checklist or None, got {type(checklist).__name__}")
    for kind in ("success_criteria", "failure_modes"):
        items = getattr(checklist, kind)
        if isinstance(items, str):
            raise TypeError(f"checklist.{kind} must be a sequence of strings, not one string")
        for i, item in enumerate(items):
            if not isinstance(item, str):
                raise TypeError(
                    f"checklist.{kind}[{i}] must be a string, got {type(item).__name__}"
                )
    return common_pb2.Checklist(
        success_criteria=list(checklist.success_criteria),
        failure_modes=list(checklist.failure_modes),
    )


@dataclass(frozen=True)
class Bootstrap:
    """Paired-bootstrap settings of ``rank_policies``; zeros select the server's defaults
    (2000 resamples, confidence 0.95). The same seed gives the same intervals."""

    resamples: int = 0
    confidence: float = 0.0
    seed: int = 0

    def to_proto(self) -> evaluation_pb2.BootstrapOptions:
        for name in ("resamples", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"bootstrap.{name} must be a non-negative integer, got {value!r}")
        if not isinstance(self.confidence, (int, float, np.floating)) or not np.isfinite(
            self.confidence
        ):
            raise ValueError(
                f"bootstrap.confidence must be a finite number, got {self.confidence!r}"
            )
        return evaluation_pb2.BootstrapOptions(
            resamples=int(self.resamples), confidence=float(self.confidence), seed=int(self.seed)
        )


@dataclass(frozen=True)
class Softmax:
    """Sample a candidate with probability proportional to exp(u / temperature)."""

    temperature: float


@dataclass(frozen=True)
class TopK:
    """Sample uniformly among the k highest utilities."""

    k: int


#: ``"argmax"`` (highest utility, ties to the lowest index), :class:`Softmax` or :class:`TopK`.
Rule = Union[Literal["argmax"], Softmax, TopK]


def rule_to_proto(rule: Rule) -> selection_pb2.SelectionRule:
    if rule == "argmax":
        return selection_pb2.SelectionRule(argmax=selection_pb2.Argmax())
    if isinstance(rule, Softmax):
        return selection_pb2.SelectionRule(
            softmax=selection_pb2.Softmax(temperature=float(rule.temperature))
        )
    if isinstance(rule, TopK):
        if isinstance(rule.k, bool) or not isinstance(rule.k, (int, np.integer)) or rule.k < 1:
            raise ValueError(f"rule TopK.k must be a positive integer, got {rule.k!r}")
        return selection_pb2.SelectionRule(top_k=selection_pb2.TopK(k=int(rule.k)))
    raise ValueError(f"rule must be 'argmax', Softmax(temperature) or TopK(k), got {rule!r}")


def layout_to_proto(layout: ActionLayoutName) -> int:
    try:
        return _LAYOUTS[layout]
    except (KeyError, TypeError):
        raise ValueError(f"layout must be 'unified' or 'urdf', got {layout!r}") from None


def trajectory_to_proto(
    name: str,
    rows: object,
    layout: ActionLayoutName = "unified",
    clamp_to_limits: bool = False,
) -> common_pb2.ActionTrajectory:
    """An ``ActionTrajectory`` from a [rows, width] array; row 0 is the current configuration.

    In the unified layout the width must be 28; in URDF joint order it is the robot's actuated
    joint count, which the server checks.
    """
    layout_value = layout_to_proto(layout)
    values = real_array(name, rows, 2)
    n_rows, width = values.shape
    if n_rows < 1 or width < 1:
        raise ValueError(f"{name} must have at least one row and one column, got {values.shape}")
    if layout == "unified" and width != UNIFIED_WIDTH:
        raise ValueError(
            f"{name} must have {UNIFIED_WIDTH} columns in the unified layout, got {width}"
        )
    return common_pb2.ActionTrajectory(
        layout=layout_value,
        row_width=width,
        values=values.ravel().tolist(),
        clamp_to_limits=bool(clamp_to_limits),
    )
