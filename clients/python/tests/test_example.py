"""The example policy runner: its toy policy, and its loop against the real server."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np

from conftest import free_port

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
    assert done.returncode == 3
    assert done.stdout.count("UNAVAILABLE") == 2
    assert "UNAVAILABLE for 2 consecutive steps" in done.stderr
