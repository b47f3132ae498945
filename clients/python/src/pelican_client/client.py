"""``PelicanClient``: the pelican.v1 API with numpy arrays in and dataclasses out.

Every call carries a deadline (the client's default ``timeout`` unless the call gives one), so a
policy runner never blocks on a stuck server, and every failure raises a
:class:`~pelican_client.errors.PelicanError` subclass with the status code and the server's
message.
"""

from __future__ import annotations

import enum
import math
import time
from typing import Callable, Iterator, Optional, Sequence, TypeVar

import grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

from pelican_client import request_builders as build
from pelican_client import results
from pelican_client.errors import DeadlineExceeded, NotFound, Unavailable, from_rpc_error
from pelican_client.images import ImageEncoding, check_rgb8
from pelican_client.inputs import ActionLayoutName, Bootstrap, CameraSpec, Checklist, Rule
from pelican_client.request_builders import FrameFormat, _renamed_keyword
from pelican_client.session import Session
from pelican_client.v1 import (
    embodiments_pb2,
    embodiments_pb2_grpc,
    evaluation_pb2,
    evaluation_pb2_grpc,
    evaluator_pb2_grpc,
    imagination_pb2_grpc,
    rollouts_pb2_grpc,
    selection_pb2_grpc,
)

__all__ = ["PelicanClient", "ServingStatus", "SERVICES", "DEFAULT_MAX_MESSAGE_BYTES"]

#: Fully qualified names of the pelican.v1 services, as grpc.health.v1 reports them.
SERVICES = (
    "pelican.v1.Embodiments",
    "pelican.v1.Rollouts",
    "pelican.v1.Evaluator",
    "pelican.v1.Selection",
    "pelican.v1.Evaluation",
    "pelican.v1.Imagination",
)

#: The server's default message limit (``pelican serve --max-message-bytes``); grpcio's own
#: default of 4 MiB would refuse a response with a few predicted videos.
DEFAULT_MAX_MESSAGE_BYTES = 64 * 1024 * 1024

T = TypeVar("T")


class ServingStatus(enum.Enum):
    """grpc.health.v1 status of one service; SERVICE_UNKNOWN when the server does not know it."""

    UNKNOWN = health_pb2.HealthCheckResponse.UNKNOWN
    SERVING = health_pb2.HealthCheckResponse.SERVING
    NOT_SERVING = health_pb2.HealthCheckResponse.NOT_SERVING
    SERVICE_UNKNOWN = health_pb2.HealthCheckResponse.SERVICE_UNKNOWN


def _check_timeout(name: str, seconds: float) -> float:
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)):
        raise TypeError(f"{name} must be a number of seconds, got {type(seconds).__name__}")
    if not math.isfinite(seconds) or seconds <= 0:
        raise ValueError(f"{name} must be a finite number of seconds > 0, got {seconds}")
    return float(seconds)


class PelicanClient:
    """A connection to one pelican server.

    ``timeout`` is the default deadline of unary calls in seconds and ``stream_timeout`` that of
    server streams (``watch_evaluation``, ``generate_rollouts``); each method also takes its own
    ``timeout``. ``image_encoding`` chooses how images are sent: ``"raw"`` RGB8 with an
    explicit shape (default) or ``"png"``. ``metadata`` is added to every call (e.g. an
    ``authorization`` header); ``credentials`` switches to TLS.

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        target: str = "127.0.0.1:50051",
        *,
        timeout: float = 30.0,
        stream_timeout: float = 3600.0,
        image_encoding: ImageEncoding = "raw",
        metadata: Sequence[tuple[str, str]] = (),
        credentials: Optional[grpc.ChannelCredentials] = None,
        max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
    ) -> None:
        self._timeout = _check_timeout("timeout", timeout)
        self._stream_timeout = _check_timeout("stream_timeout", stream_timeout)
        if image_encoding not in ("raw", "png"):
            raise ValueError(f"image_encoding must be 'raw' or 'png', got {image_encoding!r}")
        self._encoding: ImageEncoding = image_encoding
        self._metadata = tuple((str(k), str(v)) for k, v in metadata)
        options = [
            ("grpc.max_send_message_length", int(max_message_bytes)),
            ("grpc.max_receive_message_length", int(max_message_bytes)),
        ]
        if credentials is None:
            self._channel = grpc.insecure_channel(target, options=options)
        else:
            self._channel = grpc.secure_channel(target, credentials, options=options)
        self.target = target
        self._health = health_pb2_grpc.HealthStub(self._channel)
        self._embodiments = embodiments_pb2_grpc.EmbodimentsStub(self._channel)
        self._rollouts = rollouts_pb2_grpc.RolloutsStub(self._channel)
        self._evaluator = evaluator_pb2_grpc.EvaluatorStub(self._channel)
        self._selection = selection_pb2_grpc.SelectionStub(self._channel)
        self._evaluation = evaluation_pb2_grpc.EvaluationStub(self._channel)
        self._imagination = imagination_pb2_grpc.ImaginationStub(self._channel)

    # --- plumbing -------------------------------------------------------------------------

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> "PelicanClient":
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _builder_args(self, arguments: dict) -> dict:
        """A method's own arguments (its ``locals()`` on entry) for the request builder of the
        same signature, which takes the client's image encoding instead of the timeout."""
        arguments = {k: v for k, v in arguments.items() if k not in ("self", "timeout")}
        arguments["encoding"] = self._encoding
        return arguments

    def _deadline(self, timeout: Optional[float], default: float) -> float:
        return default if timeout is None else _check_timeout("timeout", timeout)

    def _unary(
        self,
        method: str,
        stub_call: Callable,
        request: object,
        timeout: Optional[float],
        convert: Callable[[object], T],
    ) -> T:
        deadline = self._deadline(timeout, self._timeout)
        started = time.monotonic()
        try:
            response = stub_call(request, timeout=deadline, metadata=self._metadata)
        except grpc.RpcError as error:
            passed = time.monotonic() - started >= deadline
            raise from_rpc_error(error, method, passed) from error
        return convert(response)

    def _stream(
        self,
        method: str,
        stub_call: Callable,
        request: object,
        timeout: Optional[float],
        convert: Callable[[object], T],
    ) -> Iterator[T]:
        deadline = self._deadline(timeout, self._stream_timeout)
        started = time.monotonic()
        call = stub_call(request, timeout=deadline, metadata=self._metadata)
        try:
            for message in call:
                yield convert(message)
        except grpc.RpcError as error:
            passed = time.monotonic() - started >= deadline
            raise from_rpc_error(error, method, passed) from error
        finally:
            # A caller that stops iterating early ends the stream on the server too.
            call.cancel()

    # --- health ---------------------------------------------------------------------------

    def health(
        self, services: Sequence[str] = ("", *SERVICES), timeout: Optional[float] = None
    ) -> dict[str, ServingStatus]:
        """grpc.health.v1 status per service ("" is the server as a whole)."""
        statuses = {}
        for service in services:
            try:
                statuses[service] = self._unary(
                    "grpc.health.v1.Health/Check",
                    self._health.Check,
                    health_pb2.HealthCheckRequest(service=service),
                    timeout,
                    lambda r: ServingStatus(r.status),
                )
            except NotFound:
                statuses[service] = ServingStatus.SERVICE_UNKNOWN
        return statuses

    def wait_until_serving(
        self, service: str = "", timeout: float = 10.0, poll_s: float = 0.05
    ) -> bool:
        """Polls health until ``service`` is SERVING; False if it is not within ``timeout`` s."""
        end = time.monotonic() + _check_timeout("timeout", timeout)
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return False
            try:
                if self.health([service], timeout=max(min(left, 1.0), 1e-3))[service] == (
                    ServingStatus.SERVING
                ):
                    return True
            except (Unavailable, DeadlineExceeded):
                pass  # not up yet: connection refused, or no answer within this poll
            time.sleep(min(poll_s, max(end - time.monotonic(), 0)))

    # --- Evaluation -----------------------------------------------------------------------

    def rank_policies(
        self,
        estimated: Optional[object],
        reference: Optional[object],
        names: Optional[Sequence[str]] = None,
        estimated_outcomes: Optional[object] = None,
        reference_outcomes: Optional[object] = None,
        bootstrap: Optional[Bootstrap] = None,
        *,
        timeout: Optional[float] = None,
    ) -> results.RankingResult:
        """Ranking statistics of estimated vs reference success rates (report Sec. 4.6).

        ``estimated`` and ``reference`` are K success rates; the optional ``*_outcomes`` are
        [K, conditions] arrays of per-condition outcomes that replace the rates and enable
        paired-bootstrap intervals (configured by ``bootstrap``). Correlations are None where
        undefined (constant input).
        """
        request = build.rank_request(
            estimated, reference, names, estimated_outcomes, reference_outcomes, bootstrap
        )
        return self._unary(
            "pelican.v1.Evaluation/RankPolicies",
            self._evaluation.RankPolicies,
            request,
            timeout,
            results.ranking_from_proto,
        )

    def start_evaluation(
        self,
        suite_name: Optional[str] = None,
        suite_toml: Optional[str] = None,
        resume_run_id: Optional[str] = None,
        *,
        timeout: Optional[float] = None,
    ) -> str:
        """Starts (or resumes) a suite run; returns its run id at once."""
        return self._unary(
            "pelican.v1.Evaluation/StartEvaluation",
            self._evaluation.StartEvaluation,
            build.start_evaluation_request(suite_name, suite_toml, resume_run_id),
            timeout,
            lambda r: r.run_id,
        )

    def get_evaluation(
        self, run_id: str, *, timeout: Optional[float] = None
    ) -> results.EvaluationRun:
        return self._unary(
            "pelican.v1.Evaluation/GetEvaluation",
            self._evaluation.GetEvaluation,
            evaluation_pb2.GetEvaluationRequest(run_id=run_id),
            timeout,
            results.run_from_proto,
        )

    def watch_evaluation(
        self, run_id: str, *, timeout: Optional[float] = None
    ) -> Iterator[results.EvaluationRun]:
        """The run's state after every finished rollout score, until the run ends."""
        return self._stream(
            "pelican.v1.Evaluation/WatchEvaluation",
            self._evaluation.WatchEvaluation,
            evaluation_pb2.WatchEvaluationRequest(run_id=run_id),
            timeout,
            results.run_from_proto,
        )

    def cancel_evaluation(
        self, run_id: str, *, timeout: Optional[float] = None
    ) -> results.EvaluationRun:
        return self._unary(
            "pelican.v1.Evaluation/CancelEvaluation",
            self._evaluation.CancelEvaluation,
            evaluation_pb2.CancelEvaluationRequest(run_id=run_id),
            timeout,
            results.run_from_proto,
        )

    # --- Evaluator ------------------------------------------------------------------------

    def score_rollouts(
        self,
        videos: Sequence[object],
        instruction: str,
        checklist: Optional[Checklist] = None,
        lambda_: Optional[float] = None,
        tau_succ: Optional[float] = None,
        *,
        fps: float = 0.0,
        timeout: Optional[float] = None,
    ) -> results.ScoreResult:
        """Evaluator scores q, p, a, u and success of each [T, H, W, 3] uint8 video (Sec. 4.1)."""
        request = build.score_request(
            videos, instruction, checklist, lambda_, tau_succ, fps, self._encoding
        )
        return self._unary(
            "pelican.v1.Evaluator/ScoreRollouts",
            self._evaluator.ScoreRollouts,
            request,
            timeout,
            results.score_from_proto,
        )

    # --- Selection ------------------------------------------------------------------------

    @_renamed_keyword("observation", "initial_frame")
    def select_action(
        self,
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
        timeout: Optional[float] = None,
    ) -> results.SelectionResult:
        """Best-of-N selection (Sec. 4.7): imagines each [rows, width] candidate chunk from the
        [H, W, 3] uint8 first frame (the current camera image), scores it and picks one by
        ``rule``. ``observation=`` is a deprecated alias of ``initial_frame=`` (the request
        field was renamed; it warns)."""
        request = build.select_request(**self._builder_args(locals()))
        return self._unary(
            "pelican.v1.Selection/SelectAction",
            self._selection.SelectAction,
            request,
            timeout,
            results.selection_from_proto,
        )

    # --- Rollouts -------------------------------------------------------------------------

    def generate_rollouts(
        self,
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
        timeout: Optional[float] = None,
    ) -> Iterator[results.RolloutCandidate]:
        """World-model rollouts of each candidate, yielded in completion order (Sec. 3)."""
        request = build.rollouts_request(**self._builder_args(locals()))
        return self._stream(
            "pelican.v1.Rollouts/GenerateRollouts",
            self._rollouts.GenerateRollouts,
            request,
            timeout,
            results.rollout_from_proto,
        )

    # --- Imagination ----------------------------------------------------------------------

    def session(
        self,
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
        timeout: Optional[float] = None,
    ) -> Session:
        """Opens an imagination session (Sec. 4.8) from the [H, W, 3] uint8 first frame: send
        chunks with :meth:`Session.step`, each answered with its imagined frames (and, when
        asked, the evaluator's p, a, q of the prefix and the dense reward so far). Use as a
        context manager. ``timeout`` (default ``stream_timeout``) covers the whole session;
        ``max_frames`` (0 = the server's limit) bounds the frames, the first included."""
        request = build.session_open(**self._builder_args(locals()))
        return Session(
            self._imagination.Session,
            request,
            check_rgb8("initial_frame", initial_frame),
            timeout=self._deadline(timeout, self._stream_timeout),
            metadata=self._metadata,
            layout=layout,
        )

    # --- Embodiments ----------------------------------------------------------------------

    def list_robots(self, *, timeout: Optional[float] = None) -> list[results.RobotSummary]:
        return self._unary(
            "pelican.v1.Embodiments/ListRobots",
            self._embodiments.ListRobots,
            embodiments_pb2.ListRobotsRequest(),
            timeout,
            lambda r: [results.robot_summary_from_proto(s) for s in r.robots],
        )

    def describe_robot(
        self, robot: str, *, timeout: Optional[float] = None
    ) -> results.RobotDescription:
        return self._unary(
            "pelican.v1.Embodiments/DescribeRobot",
            self._embodiments.DescribeRobot,
            embodiments_pb2.DescribeRobotRequest(robot=robot),
            timeout,
            lambda r: results.robot_from_proto(r.robot),
        )

    def render_action_video(
        self,
        robot: str,
        camera: CameraSpec,
        actions: object,
        *,
        layout: ActionLayoutName = "unified",
        frame_format: FrameFormat = "raw",
        overlay_background: Optional[object] = None,
        clamp_to_limits: bool = False,
        timeout: Optional[float] = None,
    ) -> results.RenderedVideo:
        """The skeleton action video of a [rows, width] trajectory (Sec. 3.2)."""
        request = build.render_request(**self._builder_args(locals()))
        return self._unary(
            "pelican.v1.Embodiments/RenderActionVideo",
            self._embodiments.RenderActionVideo,
            request,
            timeout,
            results.rendered_from_proto,
        )
