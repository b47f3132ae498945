"""The example policy runner: its toy policy, and its loop against the real server."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from conftest import ServerProcess, free_port

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "policy_runner.py"


def load_example():
    spec = importlib.util.spec_from_file_location("policy_runner", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(EXAMPLE), *args], capture_output=True, text=True, timeout=120
    )


def test_policy_chunks_start_at_the_current_state():
    runner = load_example()
    state = np.zeros(28)
    state[7] = 1.0
    policy = runner.GaussianPolicy(
        goal=np.ones(28), rows=6, step_size=0.25, noise=0.02, rng=np.random.default_rng(4)
    )
    chunks = policy.sample(state, 5)
    assert len(chunks) == 5
    for chunk in chunks:
        assert chunk.shape == (6, 28)
        np.testing.assert_array_equal(chunk[0], state)
        assert np.all((chunk[:, 7] >= 0) & (chunk[:, 7] <= 1))
        np.testing.assert_array_equal(chunk[:, 8:], 0.0)  # unused slots stay 0
    assert not np.allclose(chunks[0], chunks[1])  # samples differ


def test_default_camera_is_a_proper_rigid_transform():
    camera = load_example().default_camera(160, 120)
    rotation = camera.t_cam[:3, :3]
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    assert abs(np.linalg.det(rotation) - 1.0) < 1e-12  # not a reflection
    # The robot base (world origin) lies 1.2 m in front of the camera, below the optical axis.
    origin = camera.t_cam @ np.array([0.0, 0.0, 0.0, 1.0])
    assert origin[2] == 1.2 and origin[1] > 0


def test_runner_falls_back_when_the_server_cannot_select(server):
    # The test server runs without model backends: selection is not loaded.
    done = run("--addr", server.target, "--steps", "3", "--candidates", "4")
    assert done.returncode == 0, done.stderr
    assert "cannot select actions (UNAVAILABLE)" in done.stdout
    assert "Best-of-N selection engine is not loaded" in done.stdout
    assert done.stdout.count("cannot select actions") == 1  # said once, not every step
    assert "done: 3 steps, 0 selected by the server, 3 policy fallbacks" in done.stdout


def test_runner_can_require_selection(server):
    done = run("--addr", server.target, "--require-selection")
    assert done.returncode == 2
    assert "cannot select actions (UNAVAILABLE)" in done.stderr


def test_runner_gives_up_on_an_unavailable_server():
    done = run(
        "--addr",
        f"127.0.0.1:{free_port()}",
        "--steps",
        "5",
        "--max-unavailable",
        "2",
        "--timeout",
        "3",
    )
    # The runner asks the server about the robot before its first step.
    assert done.returncode == 3
    assert "UNAVAILABLE" in done.stderr
    assert "is `pelican serve --addr" in done.stderr
    assert "Traceback" not in done.stderr


def test_policy_stays_within_the_limits_the_server_reports():
    from types import SimpleNamespace

    runner = load_example()
    # A Panda-like arm on the left side: joint 4 (slot 3) must stay below 0 (the zeros the old
    # toy policy sent were outside it); a gripper in URDF metres; the right side unused.
    bounds = [(-2.9, 2.9), (-1.76, 1.76), (-2.9, 2.9), (-3.07, -0.07), (-2.9, 2.9),
              (-0.02, 3.75), (-2.9, 2.9)]
    joints = [
        SimpleNamespace(unified_slot=i, lower=lo, upper=hi, unlimited=False)
        for i, (lo, hi) in enumerate(bounds)
    ]
    joints.append(SimpleNamespace(unified_slot=7, lower=0.0, upper=0.04, unlimited=False))
    mask = [i < 8 for i in range(28)]
    limits = runner.Limits.of_robot(SimpleNamespace(joints=joints, unified_slot_mask=mask))
    state = limits.start()
    assert -3.07 < state[3] < -0.07 and state[7] == 1.0
    policy = runner.GaussianPolicy(
        goal=limits.goal(np.random.default_rng(1)), rows=9, step_size=0.25, noise=0.5,
        rng=np.random.default_rng(2), limits=limits,
    )
    for _ in range(20):
        for chunk in policy.sample(state, 8):
            np.testing.assert_array_equal(chunk[0], state)
            assert np.all(chunk >= limits.lower) and np.all(chunk <= limits.upper)
            np.testing.assert_array_equal(chunk[:, 8:], 0.0)
        state = chunk[-1]


@pytest.mark.skipif(
    not os.environ.get("PELICAN_DEMO_MODELS"),
    reason="set PELICAN_DEMO_MODELS=1 to run the example against `pelican serve` on models/demo "
    "(.ci/run does)",
)
def test_runner_selects_on_the_demo_models():
    # `pelican serve` with no model flags: the embedded default (models/demo).
    demo = ServerProcess(
        "--data-dir", tempfile.mkdtemp(prefix="pelican-demo-"), start_timeout_s=300.0
    ).start()
    try:
        done = subprocess.run(
            [sys.executable, str(EXAMPLE), "--addr", demo.target, "--require-selection",
             "--steps", "3", "--candidates", "4", "--timeout", "300"],
            capture_output=True, text=True, timeout=900,
        )
        assert done.returncode == 0, done.stdout + done.stderr + demo.log_text()
        assert "robot franka_panda: 7 arm joints, 1 gripper(s)" in done.stdout
        assert "done: 3 steps, 3 selected by the server, 0 policy fallbacks" in done.stdout
        assert "Traceback" not in done.stderr
        print(done.stdout)
    finally:
        demo.stop()
