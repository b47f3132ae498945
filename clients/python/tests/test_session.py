"""Imagination sessions: the request builder, the ``Session`` helper against a real server (no
models: UNAVAILABLE; the embedded default models: frames, scores, the continuation rule, a
rollout of the concatenated chunks) and the closed-loop example."""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from conftest import ServerProcess
from pelican_client import (
    Checklist,
    InvalidArgument,
    PelicanClient,
    Unavailable,
)
from pelican_client import request_builders as build

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
sys.path.insert(0, str(EXAMPLES))
from policy_runner import Limits, default_camera, synthetic_frame  # noqa: E402

INSTRUCTION = "put the red cube on the plate"  # the demo world model's one task
ROBOT = "franka_panda"


def test_the_open_message_carries_every_field():
    camera = default_camera(64, 64)
    message = build.session_open(
        np.zeros((64, 64, 3), np.uint8),
        INSTRUCTION,
        ROBOT,
        camera,
        seed=7,
        max_frames=40,
        score_each_chunk=True,
        checklist=Checklist(["the cube is on the plate"]),
        lambda_=0.3,
        gamma=0.9,
        beta=2.0,
        frame_format="png",
    )
    assert (message.seed, message.max_frames, message.score_each_chunk) == (7, 40, True)
    assert message.initial_frame.raw.width == 64 and message.camera.intrinsics.width == 64
    assert list(message.checklist.success_criteria) == ["the cube is on the plate"]
    assert getattr(message, "lambda") == pytest.approx(0.3)
    assert message.HasField("gamma") and message.gamma == pytest.approx(0.9)
    assert message.beta == pytest.approx(2.0)
    assert not message.HasField("tau_succ")  # absent: the evaluator's own value
    with pytest.raises(ValueError, match="max_frames"):
        build.session_open(np.zeros((64, 64, 3), np.uint8), INSTRUCTION, ROBOT, camera,
                           max_frames=-1)


def test_a_server_without_a_world_model_answers_unavailable(client):
    with pytest.raises(Unavailable, match="--world-model"):
        client.session(synthetic_frame(default_camera(64, 64), 0), INSTRUCTION, ROBOT,
                       default_camera(64, 64))


@pytest.fixture(scope="module")
def demo():
    """`pelican serve` on the embedded default models (models/demo: a 64 x 64 pixel world
    model and a small evaluator)."""
    process = ServerProcess(
        "--data-dir", tempfile.mkdtemp(prefix="pelican-session-"), start_timeout_s=300.0
    ).start()
    yield process
    assert process.stop() == 0, process.log_text()


@pytest.fixture()
def demo_client(demo):
    with PelicanClient(demo.target, timeout=120.0, stream_timeout=300.0) as c:
        yield c


def panda_limits(client: PelicanClient) -> Limits:
    return Limits.of_robot(client.describe_robot(ROBOT))


def chunks_of(limits: Limits, rows: list[int]) -> tuple[list[np.ndarray], np.ndarray]:
    """Chunks of the given row counts along one smooth path, each starting at the last row of
    the one before, and the path itself (their concatenation)."""
    start = limits.start()
    total = 1 + sum(r - 1 for r in rows)
    path = np.repeat(start[None, :], total, axis=0)
    path[:, limits.arm] += np.linspace(0.0, 0.3, total)[:, None]
    path = np.vstack([path[:1], limits.clip(path[1:])])
    chunks, at = [], 0
    for r in rows:
        chunks.append(path[at : at + r])
        at += r - 1
    return chunks, path


def test_a_session_imagines_each_chunk_and_equals_one_rollout(demo_client):
    camera = default_camera(64, 64)
    frame = synthetic_frame(camera, 0)
    limits = panda_limits(demo_client)
    chunks, path = chunks_of(limits, [4, 3, 5])
    with demo_client.session(frame, INSTRUCTION, ROBOT, camera, seed=1) as session:
        assert session.limits.max_frames == 512 and session.limits.memory_bytes > 0
        steps = [session.step(chunk, score=(i == 2)) for i, chunk in enumerate(chunks)]
        np.testing.assert_array_equal(session.state, chunks[-1][-1])
    assert [len(s.frames) for s in steps] == [3, 2, 4]
    assert [s.first_frame_index for s in steps] == [1, 4, 6]
    assert all(f.shape == (64, 64, 3) and f.dtype == np.uint8 for s in steps for f in s.frames)
    assert steps[0].scores is None and steps[1].scores is None
    scored = steps[2].scores
    assert scored.prefix_frames == 10 and scored.scored_prefixes == 1
    for value in (scored.scores.p, scored.scores.a, scored.scores.q):
        assert 0.0 <= value <= 1.0
    # One prefix: R = a_1 p_1 + a_1 q (gamma = beta = 1).
    expected = scored.scores.a * scored.scores.p + scored.scores.a * scored.scores.q
    assert scored.dense_reward == pytest.approx(expected, abs=1e-12)
    # The session's frames are one rollout of the concatenated chunks.
    (rollout,) = list(demo_client.generate_rollouts(frame, INSTRUCTION, ROBOT, camera, [path],
                                                    seed=1))
    imagined = [f for s in steps for f in s.frames]
    assert len(rollout.frames) == len(imagined) + 1
    for a, b in zip(rollout.frames[1:], imagined):
        np.testing.assert_array_equal(a, b)


def test_a_chunk_must_start_where_the_last_ended(demo_client):
    camera = default_camera(64, 64)
    limits = panda_limits(demo_client)
    chunks, _ = chunks_of(limits, [3, 3])
    with demo_client.session(synthetic_frame(camera, 0), INSTRUCTION, ROBOT, camera) as session:
        session.step(chunks[0])
        bad = chunks[1].copy()
        bad[0, limits.arm[0]] += 0.1
        with pytest.raises(InvalidArgument, match="row 0 must equal"):
            session.step(bad)
    # The session ended with the error; a new one opens at once.
    with demo_client.session(synthetic_frame(camera, 0), INSTRUCTION, ROBOT, camera) as session:
        session.step(chunks[0])


def test_an_exception_inside_the_block_cancels_the_session(demo_client):
    camera = default_camera(64, 64)
    with pytest.raises(KeyError):
        with demo_client.session(synthetic_frame(camera, 0), INSTRUCTION, ROBOT, camera):
            raise KeyError("the policy crashed")
    with demo_client.session(synthetic_frame(camera, 0), INSTRUCTION, ROBOT, camera) as session:
        assert session.close() is not None
        assert session.close() is None  # closing twice is harmless


def test_the_closed_loop_example_runs_on_the_demo_models(demo):
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / "closed_loop.py"), "--addr", demo.target,
         "--chunks", "4", "--chunk-rows", "4"],
        capture_output=True, text=True, timeout=600,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.count("imagined frames") == 4
    assert "R=" in done.stdout
    assert "done: 4 chunks, 13 frames imagined, dense reward" in done.stdout


def test_the_closed_loop_example_says_when_sessions_cannot_run(server):
    done = subprocess.run(
        [sys.executable, str(EXAMPLES / "closed_loop.py"), "--addr", server.target],
        capture_output=True, text=True, timeout=120,
    )
    # The test server has no models: the robot registry is not loaded either.
    assert done.returncode in (3, 5), done.stdout + done.stderr
    assert "Traceback" not in done.stderr
