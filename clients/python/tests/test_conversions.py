"""numpy -> message conversions without a server: byte layouts, shapes, dtypes and the errors
a caller sees for wrong input."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image as PilImage

from pelican_client import Bootstrap, Camera, Checklist, RegistryCamera, Softmax, TopK
from pelican_client import request_builders as build
from pelican_client.images import encode_png, image_from_proto, image_to_proto, video_to_proto
from pelican_client.inputs import camera_from_proto, camera_to_proto, trajectory_to_proto
from pelican_client.v1 import common_pb2


def rgb(height: int, width: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(height, width, 3), dtype=np.uint8)


def camera(**overrides) -> Camera:
    t_cam = np.arange(16, dtype=float).reshape(4, 4)
    t_cam[3] = [0, 0, 0, 1]
    values = dict(fx=300.0, fy=310.0, cx=160.0, cy=120.5, width=320, height=240, t_cam=t_cam)
    values.update(overrides)
    return Camera(**values)


# --- images -------------------------------------------------------------------------------


def test_raw_image_is_row_major_interleaved_rgb():
    image = rgb(3, 5)
    message = image_to_proto("observation", image)
    assert message.WhichOneof("data") == "raw"
    assert (message.raw.width, message.raw.height) == (5, 3)
    assert len(message.raw.rgb8) == 3 * 5 * 3
    # Pixel (y=2, x=4), channel G sits at ((y * width) + x) * 3 + 1.
    assert message.raw.rgb8[(2 * 5 + 4) * 3 + 1] == image[2, 4, 1]
    np.testing.assert_array_equal(image_from_proto(message), image)


def test_non_contiguous_views_are_sent_as_their_pixels():
    big = rgb(8, 10)
    view = big[::2, 1::3]  # strided view
    np.testing.assert_array_equal(image_from_proto(image_to_proto("x", view)), view)


def test_png_decodes_to_the_same_pixels_with_pillow():
    image = rgb(17, 23, seed=3)
    data = encode_png(image)
    with PilImage.open(io.BytesIO(data)) as decoded:
        assert decoded.mode == "RGB"
        assert decoded.size == (23, 17)
        np.testing.assert_array_equal(np.asarray(decoded), image)
    message = image_to_proto("observation", image, encoding="png")
    assert message.WhichOneof("data") == "encoded"
    np.testing.assert_array_equal(image_from_proto(message), image)


@pytest.mark.parametrize(
    "value, match",
    [
        (
            np.zeros((4, 4, 3), dtype=np.float32),
            "observation must have dtype uint8 \\(RGB8\\), got float32",
        ),
        (
            np.zeros((4, 4), dtype=np.uint8),
            "observation must have shape \\[H, W, 3\\] \\(RGB\\), got \\(4, 4\\)",
        ),
        (np.zeros((4, 4, 4), dtype=np.uint8), "got \\(4, 4, 4\\)"),
        (np.zeros((0, 4, 3), dtype=np.uint8), "at least 1x1"),
        ([[[0, 0, 0]]], "observation must be a numpy array of shape \\[H, W, 3\\], got a list"),
    ],
)
def test_bad_images_raise_value_error(value, match):
    with pytest.raises(ValueError, match=match):
        image_to_proto("observation", value)


def test_unknown_encoding_is_refused():
    with pytest.raises(ValueError, match="'raw' or 'png'"):
        image_to_proto("x", rgb(2, 2), encoding="jpeg")


def test_raw_image_with_wrong_byte_count_is_refused():
    message = common_pb2.Image(raw=common_pb2.RawImage(width=2, height=2, rgb8=b"\x00" * 11))
    with pytest.raises(ValueError, match="2x2 raw image with 11 bytes, expected 12"):
        image_from_proto(message)


def test_video_has_one_image_per_frame():
    video = np.stack([rgb(6, 4, seed=t) for t in range(3)])
    message = video_to_proto("videos[0]", video, fps=15.0)
    assert len(message.frames) == 3 and message.fps == 15.0
    for t in range(3):
        np.testing.assert_array_equal(image_from_proto(message.frames[t]), video[t])


@pytest.mark.parametrize(
    "value, match",
    [
        (np.zeros((2, 4, 4, 3), dtype=np.int16), "videos\\[0\\] must have dtype uint8"),
        (np.zeros((4, 4, 3), dtype=np.uint8), "videos\\[0\\] must have shape \\[T, H, W, 3\\]"),
        (np.zeros((0, 4, 4, 3), dtype=np.uint8), "at least one frame"),
    ],
)
def test_bad_videos_raise_value_error(value, match):
    with pytest.raises(ValueError, match=match):
        video_to_proto("videos[0]", value)


def test_score_request_takes_a_list_of_videos_and_optional_fields():
    videos = [np.zeros((2, 4, 4, 3), np.uint8), np.ones((3, 4, 4, 3), np.uint8)]
    request = build.score_request(
        videos, "open the drawer", Checklist(["drawer open"], ["arm hits"])
    )
    assert [len(v.frames) for v in request.videos] == [2, 3]
    assert list(request.checklist.success_criteria) == ["drawer open"]
    assert list(request.checklist.failure_modes) == ["arm hits"]
    assert not request.HasField("lambda") and not request.HasField("tau_succ")
    request = build.score_request(videos, "x", lambda_=0.0, tau_succ=0.5)
    assert request.HasField("lambda") and getattr(request, "lambda") == 0.0
    assert request.tau_succ == 0.5
    with pytest.raises(ValueError, match="wrap it in a list"):
        build.score_request(videos[0], "x")
    with pytest.raises(ValueError, match="lambda_ must be finite"):
        build.score_request(videos, "x", lambda_=float("nan"))


# --- cameras and trajectories -------------------------------------------------------------


def test_camera_transform_is_row_major():
    message = camera_to_proto(camera(distortion=[0.1, -0.05, 0.001, 0.002, 0.0]))
    k = message.intrinsics
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (300.0, 310.0, 160.0, 120.5, 320, 240)
    assert list(message.t_cam)[:4] == [0.0, 1.0, 2.0, 3.0]  # first row
    assert list(message.t_cam)[4] == 4.0
    assert list(message.distortion) == [0.1, -0.05, 0.001, 0.002, 0.0]
    assert not message.registry_name
    back = camera_from_proto(message)
    np.testing.assert_array_equal(back.t_cam, camera().t_cam)
    assert back == camera(distortion=[0.1, -0.05, 0.001, 0.002, 0.0])
    assert back != camera()


def test_registry_camera_by_name():
    assert camera_to_proto("front").registry_name == "front"
    message = camera_to_proto(RegistryCamera("wrist"))
    assert message.registry_name == "wrist" and not message.HasField("intrinsics")
    assert camera_from_proto(message) == RegistryCamera("wrist")


@pytest.mark.parametrize(
    "overrides, match",
    [
        (dict(t_cam=np.eye(3)), "camera.t_cam must have shape \\(4, 4\\), got \\(3, 3\\)"),
        (dict(t_cam=np.eye(4).ravel()), "camera.t_cam must have 2 dimension"),
        (dict(t_cam=np.full((4, 4), np.nan)), "camera.t_cam must be finite"),
        (dict(distortion=[0.1, 0.2]), "empty or \\[k1, k2, p1, p2, k3\\] \\(5 values\\), got 2"),
        (dict(width=0), "camera.width must be a positive integer"),
        (dict(height=2.5), "camera.height must be a positive integer"),
        (dict(fx=float("inf")), "camera.fx must be a finite number"),
    ],
)
def test_bad_cameras_raise_value_error(overrides, match):
    with pytest.raises(ValueError, match=match):
        camera(**overrides)


def test_trajectory_rows_are_row_major_float64():
    rows = np.arange(3 * 28, dtype=np.float32).reshape(3, 28) / 100
    message = trajectory_to_proto("candidates[0]", rows)
    assert message.layout == common_pb2.ACTION_LAYOUT_UNIFIED_28
    assert message.row_width == 28 and len(message.values) == 84
    assert message.values[28] == pytest.approx(float(rows[1, 0]))
    assert not message.clamp_to_limits
    urdf = trajectory_to_proto(
        "actions", np.zeros((2, 7), dtype=np.int64), "urdf", clamp_to_limits=True
    )
    assert urdf.layout == common_pb2.ACTION_LAYOUT_URDF_JOINT_ORDER
    assert urdf.row_width == 7 and urdf.clamp_to_limits


@pytest.mark.parametrize(
    "rows, layout, match",
    [
        (
            np.zeros((3, 14)),
            "unified",
            "candidates\\[0\\] must have 28 columns in the unified layout, got 14",
        ),
        (
            np.zeros(28),
            "unified",
            "candidates\\[0\\] must have 2 dimension\\(s\\), got shape \\(28,\\)",
        ),
        (np.zeros((0, 7)), "urdf", "at least one row"),
        (
            np.zeros((2, 28), dtype=bool),
            "unified",
            "must hold real numbers \\(int or float\\), got dtype bool",
        ),
        (np.zeros((2, 28), dtype=complex), "unified", "got dtype complex128"),
        (
            np.array([[0.0] * 27 + [np.inf]]),
            "unified",
            "must be finite, got inf at index \\[0, 27\\]",
        ),
        (np.zeros((2, 28)), "joints", "layout must be 'unified' or 'urdf', got 'joints'"),
    ],
)
def test_bad_trajectories_raise_value_error(rows, layout, match):
    with pytest.raises(ValueError, match=match):
        trajectory_to_proto("candidates[0]", rows, layout)


def test_select_request_carries_every_option():
    chunks = [np.zeros((4, 28)), np.full((4, 28), 0.1)]
    request = build.select_request(
        rgb(240, 320),
        "stack the cube",
        "franka_panda",
        camera(),
        chunks,
        checklist=Checklist(["red cube on blue cube"]),
        lambda_=0.3,
        rule=TopK(2),
        budget_ms=150,
        interpolate_to=21,
        seed=9,
        return_frames=True,
        frame_format="png",
    )
    assert request.initial_frame.raw.width == 320
    assert len(request.candidates) == 2 and request.candidates[1].values[0] == pytest.approx(0.1)
    assert request.rule.WhichOneof("rule") == "top_k" and request.rule.top_k.k == 2
    assert getattr(request, "lambda") == pytest.approx(0.3)
    assert (request.budget_ms, request.interpolate_to, request.seed) == (150, 21, 9)
    assert request.return_frames and request.frame_format == common_pb2.IMAGE_FORMAT_PNG
    default = build.select_request(rgb(2, 2), "x", "r", "cam", chunks)
    assert default.rule.WhichOneof("rule") == "argmax"
    assert not default.HasField("lambda") and not default.HasField("checklist")
    assert default.frame_format == common_pb2.IMAGE_FORMAT_RAW_RGB8
    soft = build.select_request(rgb(2, 2), "x", "r", "cam", chunks, rule=Softmax(0.5))
    assert soft.rule.softmax.temperature == 0.5


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(candidates=np.zeros((4, 28))), ValueError, "list of \\[rows, width\\] arrays"),
        (
            dict(rule="best"),
            ValueError,
            "rule must be 'argmax', Softmax\\(temperature\\) or TopK\\(k\\)",
        ),
        (dict(rule=TopK(0)), ValueError, "TopK.k must be a positive integer"),
        (dict(budget_ms=-1), ValueError, "budget_ms must be a non-negative integer"),
        (dict(frame_format="gif"), ValueError, "frame_format must be 'raw' or 'png'"),
        (
            dict(camera=42),
            TypeError,
            "camera must be a Camera, a RegistryCamera or a registry name",
        ),
        (dict(checklist=["a"]), TypeError, "checklist must be a Checklist or None"),
        (
            dict(initial_frame=np.zeros((2, 2, 3), np.float64)),
            ValueError,
            "initial_frame must have dtype uint8",
        ),
    ],
)
def test_select_request_errors(kwargs, error, match):
    args = dict(
        initial_frame=rgb(2, 2),
        instruction="x",
        robot="r",
        camera="cam",
        candidates=[np.zeros((2, 28))],
    )
    args.update(kwargs)
    with pytest.raises(error, match=match):
        build.select_request(**args)


def test_select_request_observation_is_a_deprecated_alias_of_initial_frame():
    chunks = [np.zeros((2, 28))]
    with pytest.warns(DeprecationWarning, match="'observation' is deprecated, use 'initial_frame'"):
        old = build.select_request(
            observation=rgb(2, 3), instruction="x", robot="r", camera="cam", candidates=chunks
        )
    new = build.select_request(
        initial_frame=rgb(2, 3), instruction="x", robot="r", camera="cam", candidates=chunks
    )
    assert old == new and new.initial_frame.raw.width == 3
    with pytest.raises(TypeError, match="both 'initial_frame' and its deprecated alias"):
        build.select_request(
            initial_frame=rgb(2, 2),
            observation=rgb(2, 2),
            instruction="x",
            robot="r",
            camera="cam",
            candidates=chunks,
        )


def test_rollouts_and_render_requests_name_the_first_frame_and_frame_format_as_selection():
    # One name for one concept across the API: `initial_frame` and `frame_format`.
    chunks = [np.zeros((2, 28))]
    rollouts = build.rollouts_request(rgb(2, 3), "x", "r", "cam", chunks, frame_format="png")
    assert rollouts.initial_frame.raw.width == 3
    assert rollouts.frame_format == common_pb2.IMAGE_FORMAT_PNG
    select = build.select_request(rgb(2, 3), "x", "r", "cam", chunks, frame_format="png")
    assert select.initial_frame == rollouts.initial_frame
    assert select.frame_format == rollouts.frame_format
    render = build.render_request("r", "cam", np.zeros((2, 28)), frame_format="png")
    assert render.frame_format == common_pb2.IMAGE_FORMAT_PNG
    assert build.render_request("r", "cam", np.zeros((2, 28))).frame_format == (
        common_pb2.IMAGE_FORMAT_RAW_RGB8
    )


# --- ranking ------------------------------------------------------------------------------


def test_rank_request_from_rates_and_outcomes():
    request = build.rank_request(
        np.array([0.2, 0.7]),
        [0.3, 0.6],
        names=["a", "b"],
        estimated_outcomes=np.array([[0, 1, 0], [1, 1, 0]]),
        bootstrap=Bootstrap(100, 0.8, 5),
    )
    assert [p.name for p in request.policies] == ["a", "b"]
    assert request.policies[1].estimated_success_rate == 0.7
    assert list(request.policies[1].estimated_outcomes) == [1.0, 1.0, 0.0]
    assert list(request.policies[0].reference_outcomes) == []
    assert (request.bootstrap.resamples, request.bootstrap.confidence, request.bootstrap.seed) == (
        100,
        0.8,
        5,
    )
    only_outcomes = build.rank_request(
        None, None, estimated_outcomes=[[1, 0]] * 3, reference_outcomes=[[0, 0]] * 3
    )
    assert len(only_outcomes.policies) == 3
    assert not build.rank_request([0.1, 0.2], [0.3, 0.4]).HasField("bootstrap")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (
            dict(estimated=[0.1, 0.2], reference=[0.1, 0.2, 0.3]),
            "reference must have 2 entries \\(one per policy\\), got 3",
        ),
        (dict(estimated=[[0.1, 0.2]], reference=[0.1]), "estimated must have 1 dimension"),
        (
            dict(estimated=None, reference=[0.1, 0.2]),
            "give estimated \\(success rates\\) or estimated_outcomes",
        ),
        (
            dict(estimated=[0.1, 0.2], reference=[0.1, 0.2], estimated_outcomes=[[1, 0]] * 3),
            "estimated_outcomes must have one row per policy \\(2\\)",
        ),
        (
            dict(estimated=[0.1, 0.2], reference=[0.1, 0.2], names=["a"]),
            "names must be a sequence of 2 strings",
        ),
        (
            dict(estimated=[0.1, float("nan")], reference=[0.1, 0.2]),
            "estimated must be finite, got nan at index \\[1\\]",
        ),
        (dict(estimated=["a", "b"], reference=[0.1, 0.2]), "estimated must hold real numbers"),
        (
            dict(estimated=None, reference=[0.1, 0.2], estimated_outcomes=[[1, 0], [1]]),
            "estimated_outcomes must be a rectangular array with 2 dimension",
        ),
        (
            dict(estimated=[0.1, 0.2], reference=[0.1, 0.2], bootstrap=Bootstrap(resamples=-1)),
            "bootstrap.resamples must be a non-negative integer",
        ),
    ],
)
def test_rank_request_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        build.rank_request(**kwargs)


def test_start_evaluation_needs_exactly_one_suite():
    assert build.start_evaluation_request(suite_name="demo").WhichOneof("suite") == "suite_name"
    request = build.start_evaluation_request(suite_toml="name = 'x'", resume_run_id="r1")
    assert request.WhichOneof("suite") == "suite_toml" and request.resume_run_id == "r1"
    with pytest.raises(ValueError, match="exactly one of suite_name and suite_toml"):
        build.start_evaluation_request()
    with pytest.raises(ValueError, match="exactly one"):
        build.start_evaluation_request(suite_name="a", suite_toml="b")
