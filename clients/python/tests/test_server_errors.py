"""Status codes as the client raises them: UNAVAILABLE naming the missing component, NOT_FOUND
for unknown runs, health, deadlines, an unreachable server, and RESOURCE_EXHAUSTED with its
retry-after hint."""

from __future__ import annotations

from concurrent import futures

import grpc
import numpy as np
import pytest

from conftest import ServerProcess, free_port
from pelican_client import (
    SERVICES,
    Bootstrap,
    Camera,
    Checklist,
    DeadlineExceeded,
    InvalidArgument,
    NotFound,
    PelicanClient,
    ResourceExhausted,
    ServingStatus,
    Unavailable,
)
from pelican_client.v1 import selection_pb2_grpc

CAMERA = Camera(fx=200.0, fy=200.0, cx=32.0, cy=24.0, width=64, height=48, t_cam=np.eye(4))
FIRST_FRAME = np.zeros((48, 64, 3), dtype=np.uint8)
CHUNKS = [np.zeros((5, 28)), np.full((5, 28), 0.01)]


def test_health_reports_loaded_components(client):
    statuses = client.health()
    assert statuses[""] == ServingStatus.SERVING
    # The server loads the project's robot registry by default; no model backends are given.
    serving = {"pelican.v1.Evaluation", "pelican.v1.Embodiments"}
    for service in SERVICES:
        expected = ServingStatus.SERVING if service in serving else ServingStatus.NOT_SERVING
        assert statuses[service] == expected, service
    assert client.health(["pelican.v1.NoSuchService"]) == {
        "pelican.v1.NoSuchService": ServingStatus.SERVICE_UNKNOWN
    }


def test_start_evaluation_without_models_is_unavailable(client):
    # Runs imagine every policy's trajectories: this server has no world model (nor evaluator).
    with pytest.raises(Unavailable) as caught:
        client.start_evaluation(suite_name="demo")
    assert caught.value.code == grpc.StatusCode.UNAVAILABLE
    assert caught.value.method == "pelican.v1.Evaluation/StartEvaluation"
    assert "world model backend is not loaded" in caught.value.message
    assert "--world-model" in caught.value.message
    # A malformed run id is refused before anything else, naming the field.
    with pytest.raises(InvalidArgument) as caught:
        client.start_evaluation(suite_toml="name = 'x'", resume_run_id="no/such run")
    assert caught.value.code == grpc.StatusCode.INVALID_ARGUMENT
    assert "`resume_run_id`" in caught.value.message


@pytest.mark.parametrize(
    "call, method",
    [
        (lambda c: list(c.watch_evaluation("run-1")), "pelican.v1.Evaluation/WatchEvaluation"),
        (lambda c: c.get_evaluation("run-1"), "pelican.v1.Evaluation/GetEvaluation"),
        (lambda c: c.cancel_evaluation("run-1"), "pelican.v1.Evaluation/CancelEvaluation"),
    ],
)
def test_unknown_runs_are_not_found(client, call, method):
    with pytest.raises(NotFound) as caught:
        call(client)
    assert caught.value.code == grpc.StatusCode.NOT_FOUND
    assert caught.value.method == method
    assert "run `run-1` not found" in caught.value.message


def test_run_ids_are_checked(client):
    with pytest.raises(InvalidArgument) as caught:
        client.get_evaluation("")
    assert "`run_id`: is required" in caught.value.message


def test_robot_registry_is_served(client):
    robots = {r.name: r for r in client.list_robots()}
    assert {"franka_panda", "ur5e", "kuka_iiwa14", "sawyer", "piper_bimanual"} <= set(robots)
    assert len(robots["piper_bimanual"].sides) == 2
    panda = client.describe_robot("franka_panda")
    assert len(panda.unified_slot_mask) == 28
    assert [i for i, used in enumerate(panda.unified_slot_mask) if used] == list(range(8))
    assert panda.joints[3].name == "panda_joint4"


def test_score_rollouts_without_evaluator_is_unavailable(client):
    # The evaluator backend exists but this server was started without `--evaluator DIR`.
    with pytest.raises(Unavailable) as caught:
        client.score_rollouts(
            [np.zeros((4, 8, 8, 3), np.uint8)], "stack the cube", Checklist(["cube on cube"])
        )
    assert caught.value.code == grpc.StatusCode.UNAVAILABLE
    assert caught.value.method == "pelican.v1.Evaluator/ScoreRollouts"
    assert "evaluator backend is not loaded" in caught.value.message
    assert "--evaluator" in caught.value.message


def test_generate_rollouts_without_world_model_is_unavailable(client):
    with pytest.raises(Unavailable) as caught:
        list(
            client.generate_rollouts(FIRST_FRAME, "stack the cube", "franka_panda", CAMERA, CHUNKS)
        )
    assert caught.value.code == grpc.StatusCode.UNAVAILABLE
    assert caught.value.method == "pelican.v1.Rollouts/GenerateRollouts"
    assert "world model backend is not loaded" in caught.value.message
    assert "--world-model" in caught.value.message


def test_select_action_without_models_is_unavailable(client):
    with pytest.raises(Unavailable) as caught:
        client.select_action(FIRST_FRAME, "stack the cube", "franka_panda", CAMERA, CHUNKS)
    assert caught.value.code == grpc.StatusCode.UNAVAILABLE
    assert caught.value.method == "pelican.v1.Selection/SelectAction"
    assert "Best-of-N selection engine is not loaded" in caught.value.message
    assert "--world-model" in caught.value.message and "--evaluator" in caught.value.message


def test_select_action_keeps_the_deprecated_observation_keyword(client):
    # The request field is `initial_frame` (it was `observation`); the old keyword still works.
    with pytest.warns(DeprecationWarning, match="'observation' is deprecated, use 'initial_frame'"):
        with pytest.raises(Unavailable):
            client.select_action(
                observation=FIRST_FRAME,
                instruction="stack the cube",
                robot="franka_panda",
                camera=CAMERA,
                candidates=CHUNKS,
            )
    with pytest.raises(TypeError, match="both 'initial_frame' and its deprecated alias"):
        client.select_action(
            initial_frame=FIRST_FRAME,
            observation=FIRST_FRAME,
            instruction="stack the cube",
            robot="franka_panda",
            camera=CAMERA,
            candidates=CHUNKS,
        )


def test_deadline_exceeded(client):
    # A bootstrap of 2000 resamples over 4 policies x 1000 conditions takes the server well over
    # a millisecond (grpcio rounds tiny deadlines up to about that), so the deadline passes first.
    outcomes = np.ones((4, 1000))
    outcomes[:, ::3] = 0.0
    outcomes[1, ::5] = 0.0
    with pytest.raises(DeadlineExceeded) as caught:
        client.rank_policies(
            None,
            [0.1, 0.2, 0.3, 0.4],
            estimated_outcomes=outcomes,
            bootstrap=Bootstrap(resamples=2000),
            timeout=1e-3,
        )
    assert caught.value.code == grpc.StatusCode.DEADLINE_EXCEEDED
    assert caught.value.method == "pelican.v1.Evaluation/RankPolicies"


def test_timeouts_must_be_positive(client):
    with pytest.raises(ValueError, match="timeout must be a finite number of seconds > 0"):
        client.rank_policies([0.1, 0.2], [0.3, 0.2], timeout=0)
    with pytest.raises(ValueError, match="timeout"):
        PelicanClient("127.0.0.1:1", timeout=float("inf"))


def test_unreachable_server_is_unavailable():
    with PelicanClient(f"127.0.0.1:{free_port()}", timeout=5.0) as client:
        with pytest.raises(Unavailable) as caught:
            client.rank_policies([0.1, 0.2], [0.3, 0.2])
        assert caught.value.code == grpc.StatusCode.UNAVAILABLE
        assert client.wait_until_serving(timeout=0.3) is False


class _FullQueueSelection(selection_pb2_grpc.SelectionServicer):
    """Answers like the pelican server does when its selection queue is full (status.rs):
    RESOURCE_EXHAUSTED with a `retry-after` trailer in whole seconds. The real server only says
    this under load, which a test cannot produce on demand with the backends of this build."""

    def SelectAction(self, request, context):
        context.set_trailing_metadata((("retry-after", "2"),))
        context.abort(
            grpc.StatusCode.RESOURCE_EXHAUSTED,
            "selection queue is at capacity (8); retry in 1500 ms",
        )


def test_resource_exhausted_carries_retry_after():
    grpc_server = grpc.server(futures.ThreadPoolExecutor(max_workers=1))
    selection_pb2_grpc.add_SelectionServicer_to_server(_FullQueueSelection(), grpc_server)
    port = grpc_server.add_insecure_port("127.0.0.1:0")
    grpc_server.start()
    try:
        with PelicanClient(f"127.0.0.1:{port}", timeout=5.0) as client:
            with pytest.raises(ResourceExhausted) as caught:
                client.select_action(FIRST_FRAME, "stack", "franka_panda", CAMERA, CHUNKS)
    finally:
        grpc_server.stop(grace=None)
    assert caught.value.retry_after_s == 2.0
    assert "at capacity" in caught.value.message


def test_sigterm_stops_the_server_with_exit_code_0():
    process = ServerProcess().start()
    with PelicanClient(process.target, timeout=10.0) as client:
        assert client.rank_policies([0.2, 0.8], [0.1, 0.9]).spearman is not None
    assert process.stop() == 0
    assert "SIGTERM" in process.log_text()


def test_reflection_lists_the_services(server):
    """grpc.reflection.v1 is served: a raw ListServices call (no reflection package needed)."""
    channel = grpc.insecure_channel(server.target)
    try:
        call = channel.stream_stream(
            "/grpc.reflection.v1.ServerReflection/ServerReflectionInfo",
            request_serializer=lambda b: b,
            response_deserializer=lambda b: b,
        )
        # ServerReflectionRequest { list_services = 7: "" } encoded by hand: tag 7, length 0.
        responses = list(call(iter([b"\x3a\x00"]), timeout=5.0))
    finally:
        channel.close()
    assert len(responses) == 1
    body = responses[0]
    for service in SERVICES:
        assert service.encode() in body, service
    assert b"grpc.health.v1.Health" in body
