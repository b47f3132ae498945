"""Request messages from numpy arrays and typed inputs; no network here.

Kept apart from the transport so that every conversion can be tested without a server, and so
that a caller who wants the raw stubs can still build requests the same way the client does.
"""

from __future__ import annotations

import functools
import warnings
from typing import Any, Callable, Literal, Optional, Sequence, TypeVar

import numpy as np

from pelican_client.images import ImageEncoding, image_to_proto, video_to_proto
from pelican_client.inputs import (
    ActionLayoutName,
    Bootstrap,
    CameraSpec,
    Checklist,
    Rule,
    camera_to_proto,
    checklist_to_proto,
    real_array,
    rule_to_proto,
    trajectory_to_proto,
)
from pelican_client.v1 import (
    common_pb2,
    embodiments_pb2,
    evaluation_pb2,
    evaluator_pb2,
    imagination_pb2,
    rollouts_pb2,
    selection_pb2,
)

__all__ = [
    "FrameFormat",
    "frame_format_to_proto",
    "rank_request",
    "session_open",
    "score_request",
    "select_request",
    "rollouts_request",
    "render_request",
    "start_evaluation_request",
]

#: How frames produced by the server come back: raw RGB8 (default, nothing to decode) or PNG.
FrameFormat = Literal["raw", "png"]

_FRAME_FORMATS = {
    "raw": common_pb2.IMAGE_FORMAT_RAW_RGB8,
    "png": common_pb2.IMAGE_FORMAT_PNG,
}


_F = TypeVar("_F", bound=Callable[..., Any])


def _renamed_keyword(old: str, new: str) -> Callable[[_F], _F]:
    """Accepts the keyword argument ``old`` as a deprecated alias of ``new``, with a
    :class:`DeprecationWarning`: the keyword was renamed to follow a proto field's new name."""

    def decorate(function: _F) -> _F:
        @functools.wraps(function)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            if old in kwargs:
                name = function.__qualname__
                if new in kwargs:
                    raise TypeError(f"{name}() got both {new!r} and its deprecated alias {old!r}")
                warnings.warn(
                    f"{name}(): the keyword {old!r} is deprecated, use {new!r} (the request "
                    f"field's name)",
                    DeprecationWarning,
                    stacklevel=2,
                )
                kwargs[new] = kwargs.pop(old)
            return function(*args, **kwargs)

        return wrapper  # type: ignore[return-value]

    return decorate


def frame_format_to_proto(frame_format: FrameFormat) -> int:
    try:
        return _FRAME_FORMATS[frame_format]
    except (KeyError, TypeError):
        raise ValueError(f"frame_format must be 'raw' or 'png', got {frame_format!r}") from None


def _optional_fraction(name: str, value: Optional[float]) -> Optional[float]:
    """A finite float or None; the [0, 1] range itself is the server's to check."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number or None, got {type(value).__name__}")
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return float(value)


def _non_negative_int(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)


def _text(name: str, value: str) -> str:
    if not isinstance(value, str):
        raise TypeError(f"{name} must be a string, got {type(value).__name__}")
    return value


def _candidates(
    candidates: Sequence[object], layout: ActionLayoutName, clamp_to_limits: bool
) -> list[common_pb2.ActionTrajectory]:
    if isinstance(candidates, np.ndarray) and candidates.ndim == 2:
        raise ValueError(
            "candidates must be a list of [rows, width] arrays (one per candidate), got one 2-D "
            "array; wrap it in a list for a single candidate"
        )
    return [
        trajectory_to_proto(f"candidates[{i}]", c, layout, clamp_to_limits)
        for i, c in enumerate(candidates)
    ]


def _rates(name: str, values: object, count: Optional[int]) -> np.ndarray:
    rates = real_array(name, values, 1)
    if count is not None and rates.shape[0] != count:
        raise ValueError(f"{name} must have {count} entries (one per policy), got {rates.shape[0]}")
    return rates


def _outcomes(name: str, values: object, count: int) -> np.ndarray:
    outcomes = real_array(name, values, 2)
    if outcomes.shape[0] != count:
        raise ValueError(
            f"{name} must have one row per policy ({count}), got shape {outcomes.shape}"
        )
    return outcomes


def rank_request(
    estimated: Optional[object],
    reference: Optional[object],
    names: Optional[Sequence[str]] = None,
    estimated_outcomes: Optional[object] = None,
    reference_outcomes: Optional[object] = None,
    bootstrap: Optional[Bootstrap] = None,
) -> evaluation_pb2.RankPoliciesRequest:
    """``RankPoliciesRequest`` for K policies.

    ``estimated`` / ``reference``: K success rates (1-D). ``estimated_outcomes`` /
    ``reference_outcomes``: optional [K, conditions] per-condition outcomes, which replace the
    rates (the server uses their means) and enable the paired bootstrap; with them the rates may
    be None.
    """
    count: Optional[int] = None
    arrays: dict[str, Optional[np.ndarray]] = {}
    for name, rates, outcomes in (
        ("estimated", estimated, estimated_outcomes),
        ("reference", reference, reference_outcomes),
    ):
        if rates is None and outcomes is None:
            raise ValueError(f"give {name} (success rates) or {name}_outcomes (per condition)")
        if rates is not None:
            arrays[name] = _rates(name, rates, count)
            count = arrays[name].shape[0]
        else:
            arrays[name] = None
    for name, outcomes in (
        ("estimated_outcomes", estimated_outcomes),
        ("reference_outcomes", reference_outcomes),
    ):
        if outcomes is None:
            arrays[name] = None
            continue
        if count is None:
            arrays[name] = real_array(name, outcomes, 2)
            count = arrays[name].shape[0]
        else:
            arrays[name] = _outcomes(name, outcomes, count)
    assert count is not None
    if names is not None:
        if isinstance(names, str) or len(names) != count:
            raise ValueError(f"names must be a sequence of {count} strings (one per policy)")
        names = [_text(f"names[{i}]", n) for i, n in enumerate(names)]

    policies = []
    for i in range(count):
        policy = evaluation_pb2.PolicyOutcomes(name=names[i] if names is not None else "")
        for field in ("estimated", "reference"):
            rates = arrays[field]
            if rates is not None:
                setattr(policy, f"{field}_success_rate", float(rates[i]))
            outcomes = arrays[f"{field}_outcomes"]
            if outcomes is not None:
                getattr(policy, f"{field}_outcomes").extend(outcomes[i].tolist())
        policies.append(policy)
    request = evaluation_pb2.RankPoliciesRequest(policies=policies)
    if bootstrap is not None:
        if not isinstance(bootstrap, Bootstrap):
            raise TypeError(
                f"bootstrap must be a Bootstrap or None, got {type(bootstrap).__name__}"
            )
        request.bootstrap.CopyFrom(bootstrap.to_proto())
    return request


def score_request(
    videos: Sequence[object],
    instruction: str,
    checklist: Optional[Checklist] = None,
    lambda_: Optional[float] = None,
    tau_succ: Optional[float] = None,
    fps: float = 0.0,
    encoding: ImageEncoding = "raw",
) -> evaluator_pb2.ScoreRolloutsRequest:
    """``ScoreRolloutsRequest`` from videos, each a [T, H, W, 3] uint8 array."""
    if isinstance(videos, np.ndarray):
        raise ValueError(
            "videos must be a list of [T, H, W, 3] arrays (one per video), got one array; "
            "wrap it in a list for a single video"
        )
    request = evaluator_pb2.ScoreRolloutsRequest(
        videos=[video_to_proto(f"videos[{i}]", v, fps, encoding) for i, v in enumerate(videos)],
        instruction=_text("instruction", instruction),
    )
    checklist_message = checklist_to_proto(checklist)
    if checklist_message is not None:
        request.checklist.CopyFrom(checklist_message)
    lam = _optional_fraction("lambda_", lambda_)
    if lam is not None:
        setattr(request, "lambda", lam)
    tau = _optional_fraction("tau_succ", tau_succ)
    if tau is not None:
        request.tau_succ = tau
    return request


@_renamed_keyword("observation", "initial_frame")
def select_request(
    initial_frame: object,
    instruction: str,
    robot: str,
    camera: CameraSpec,
    candidates: Sequence[object],
    *,
    layout: ActionLayoutName = "unified",
    checklist: Optional[Checklist] = None,
    lambda_: Optional[float] = None,
    rule: Rule = "argmax",
    budget_ms: int = 0,
    interpolate_to: int = 0,
    seed: int = 0,
    return_frames: bool = False,
    frame_format: FrameFormat = "raw",
    clamp_to_limits: bool = False,
    encoding: ImageEncoding = "raw",
) -> selection_pb2.SelectActionRequest:
    """``SelectActionRequest``: the first frame [H, W, 3] uint8 (the current camera image),
    candidates [rows, width] each. ``observation=`` is a deprecated alias of ``initial_frame=``."""
    request = selection_pb2.SelectActionRequest(
        initial_frame=image_to_proto("initial_frame", initial_frame, encoding),
        instruction=_text("instruction", instruction),
        robot=_text("robot", robot),
        camera=camera_to_proto(camera),
        candidates=_candidates(candidates, layout, clamp_to_limits),
        rule=rule_to_proto(rule),
        budget_ms=_non_negative_int("budget_ms", budget_ms),
        interpolate_to=_non_negative_int("interpolate_to", interpolate_to),
        seed=_non_negative_int("seed", seed),
        return_frames=bool(return_frames),
        frame_format=frame_format_to_proto(frame_format),
    )
    checklist_message = checklist_to_proto(checklist)
    if checklist_message is not None:
        request.checklist.CopyFrom(checklist_message)
    lam = _optional_fraction("lambda_", lambda_)
    if lam is not None:
        setattr(request, "lambda", lam)
    return request


def rollouts_request(
    initial_frame: object,
    instruction: str,
    robot: str,
    camera: CameraSpec,
    candidates: Sequence[object],
    *,
    layout: ActionLayoutName = "unified",
    seed: int = 0,
    sampling_steps: int = 0,
    frame_format: FrameFormat = "raw",
    clamp_to_limits: bool = False,
    encoding: ImageEncoding = "raw",
) -> rollouts_pb2.GenerateRolloutsRequest:
    """``GenerateRolloutsRequest``: the conditioning frame and M candidate trajectories."""
    return rollouts_pb2.GenerateRolloutsRequest(
        initial_frame=image_to_proto("initial_frame", initial_frame, encoding),
        instruction=_text("instruction", instruction),
        robot=_text("robot", robot),
        camera=camera_to_proto(camera),
        candidates=_candidates(candidates, layout, clamp_to_limits),
        seed=_non_negative_int("seed", seed),
        frame_format=frame_format_to_proto(frame_format),
        sampling_steps=_non_negative_int("sampling_steps", sampling_steps),
    )


def session_open(
    initial_frame: object,
    instruction: str,
    robot: str,
    camera: CameraSpec,
    *,
    layout: ActionLayoutName = "unified",
    seed: int = 0,
    max_frames: int = 0,
    score_each_chunk: bool = False,
    checklist: Optional[Checklist] = None,
    lambda_: Optional[float] = None,
    tau_succ: Optional[float] = None,
    gamma: Optional[float] = None,
    beta: Optional[float] = None,
    frame_format: FrameFormat = "raw",
    encoding: ImageEncoding = "raw",
) -> imagination_pb2.SessionOpen:
    """``SessionOpen``: the first frame, instruction, robot and camera of a session (``layout``
    is the chunks' and is not sent)."""
    del layout
    message = imagination_pb2.SessionOpen(
        initial_frame=image_to_proto("initial_frame", initial_frame, encoding),
        instruction=_text("instruction", instruction),
        robot=_text("robot", robot),
        camera=camera_to_proto(camera),
        seed=_non_negative_int("seed", seed),
        frame_format=frame_format_to_proto(frame_format),
        max_frames=_non_negative_int("max_frames", max_frames),
        score_each_chunk=bool(score_each_chunk),
    )
    proto_checklist = checklist_to_proto(checklist)
    if proto_checklist is not None:
        message.checklist.CopyFrom(proto_checklist)
    for field, value in (
        ("lambda", lambda_),
        ("tau_succ", tau_succ),
        ("gamma", gamma),
        ("beta", beta),
    ):
        value = _optional_fraction(field, value)
        if value is not None:
            setattr(message, field, value)
    return message


def render_request(
    robot: str,
    camera: CameraSpec,
    actions: object,
    *,
    layout: ActionLayoutName = "unified",
    frame_format: FrameFormat = "raw",
    overlay_background: Optional[object] = None,
    clamp_to_limits: bool = False,
    encoding: ImageEncoding = "raw",
) -> embodiments_pb2.RenderActionVideoRequest:
    """``RenderActionVideoRequest`` for one [rows, width] trajectory."""
    request = embodiments_pb2.RenderActionVideoRequest(
        robot=_text("robot", robot),
        camera=camera_to_proto(camera),
        actions=trajectory_to_proto("actions", actions, layout, clamp_to_limits),
        frame_format=frame_format_to_proto(frame_format),
    )
    if overlay_background is not None:
        request.overlay_background.CopyFrom(
            image_to_proto("overlay_background", overlay_background, encoding)
        )
    return request


def start_evaluation_request(
    suite_name: Optional[str] = None,
    suite_toml: Optional[str] = None,
    resume_run_id: Optional[str] = None,
) -> evaluation_pb2.StartEvaluationRequest:
    """Exactly one of ``suite_name`` / ``suite_toml``; ``resume_run_id`` resumes that run."""
    if (suite_name is None) == (suite_toml is None):
        raise ValueError("give exactly one of suite_name and suite_toml")
    request = evaluation_pb2.StartEvaluationRequest()
    if suite_name is not None:
        request.suite_name = _text("suite_name", suite_name)
    else:
        request.suite_toml = _text("suite_toml", suite_toml)
    if resume_run_id is not None:
        request.resume_run_id = _text("resume_run_id", resume_run_id)
    return request
