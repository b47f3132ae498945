"""Plain dataclasses for the server's answers, built from the response messages.

Absent optional messages become ``None``: a correlation the server leaves out is undefined
(constant input), never 0 (docs/ARCHITECTURE.md "Contracts"), and scores of a candidate that did not
finish within the budget are ``None``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Optional

import numpy as np

from pelican_client.images import images_from_proto
from pelican_client.inputs import CameraSpec, camera_from_proto
from pelican_client.v1 import (
    common_pb2,
    embodiments_pb2,
    evaluation_pb2,
    evaluator_pb2,
    rollouts_pb2,
    selection_pb2,
)

# --- shared -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Interval:
    lower: float
    upper: float


@dataclass(frozen=True)
class ModelVersion:
    """A loaded checkpoint: component ("world_model", "evaluator", "tokenizer"), name, sha256."""

    component: str
    name: str
    sha256: str


@dataclass(frozen=True)
class StageTimings:
    """Milliseconds per stage; stages that did not run are 0."""

    render_ms: float
    encode_ms: float
    rollout_ms: float
    decode_ms: float
    score_ms: float
    queue_ms: float
    total_ms: float


@dataclass(frozen=True)
class Scores:
    """Evaluator outputs (report Sec. 4.1).

    u = a * (q + lambda * (1 - q) * p); success = q >= tau_succ.
    """

    q: float
    p: float
    a: float
    u: float
    success: bool


def _optional(message, field: str):
    return getattr(message, field) if message.HasField(field) else None


def interval_from_proto(message: Optional[common_pb2.Interval]) -> Optional[Interval]:
    return None if message is None else Interval(message.lower, message.upper)


def model_from_proto(message: common_pb2.ModelVersion) -> ModelVersion:
    return ModelVersion(message.component, message.name, message.sha256)


def timings_from_proto(message: common_pb2.StageTimings) -> StageTimings:
    return StageTimings(
        render_ms=message.render_ms,
        encode_ms=message.encode_ms,
        rollout_ms=message.rollout_ms,
        decode_ms=message.decode_ms,
        score_ms=message.score_ms,
        queue_ms=message.queue_ms,
        total_ms=message.total_ms,
    )


def scores_from_proto(message: common_pb2.Scores) -> Scores:
    return Scores(q=message.q, p=message.p, a=message.a, u=message.u, success=message.success)


# --- ranking (evaluation.proto) -----------------------------------------------------------


@dataclass(frozen=True)
class Correlation:
    """A coefficient with its two-sided p-value (scipy.stats conventions)."""

    value: float
    p_value: float


@dataclass(frozen=True)
class MetricInterval:
    """Bootstrap interval of one metric over the resamples in which it was defined."""

    interval: Interval
    defined_resamples: int


@dataclass(frozen=True)
class RankingIntervals:
    """Paired-bootstrap intervals; a metric is None when undefined in every resample."""

    pearson: Optional[MetricInterval]
    spearman: Optional[MetricInterval]
    kendall: Optional[MetricInterval]
    mmrv: Optional[MetricInterval]
    mae_pp: Optional[MetricInterval]
    resamples: int
    confidence: float


@dataclass(frozen=True)
class RankingMetrics:
    """How well estimated success rates order the policies like the reference (Sec. 4.6)."""

    pearson: Optional[Correlation]
    spearman: Optional[Correlation]
    kendall: Optional[Correlation]
    mmrv: float
    mae_pp: float
    intervals: Optional[RankingIntervals]


@dataclass(frozen=True)
class PolicyRanking:
    """One policy: rates, 1-based ranks (1 = best, ties averaged), Wilson interval if binary."""

    name: str
    estimated_success_rate: float
    reference_success_rate: float
    estimated_rank: float
    reference_rank: float
    estimated_wilson: Optional[Interval]


@dataclass(frozen=True)
class RankingResult:
    metrics: RankingMetrics
    policies: list[PolicyRanking]

    @property
    def pearson(self) -> Optional[Correlation]:
        return self.metrics.pearson

    @property
    def spearman(self) -> Optional[Correlation]:
        return self.metrics.spearman

    @property
    def kendall(self) -> Optional[Correlation]:
        return self.metrics.kendall

    @property
    def mmrv(self) -> float:
        return self.metrics.mmrv

    @property
    def mae_pp(self) -> float:
        return self.metrics.mae_pp

    @property
    def intervals(self) -> Optional[RankingIntervals]:
        return self.metrics.intervals


def _correlation(message: Optional[evaluation_pb2.Correlation]) -> Optional[Correlation]:
    return None if message is None else Correlation(message.value, message.p_value)


def _metric_interval(message: Optional[evaluation_pb2.MetricInterval]) -> Optional[MetricInterval]:
    if message is None:
        return None
    return MetricInterval(
        interval=Interval(message.interval.lower, message.interval.upper),
        defined_resamples=message.defined_resamples,
    )


def intervals_from_proto(
    message: Optional[evaluation_pb2.RankingIntervals],
) -> Optional[RankingIntervals]:
    if message is None:
        return None
    return RankingIntervals(
        pearson=_metric_interval(_optional(message, "pearson")),
        spearman=_metric_interval(_optional(message, "spearman")),
        kendall=_metric_interval(_optional(message, "kendall")),
        mmrv=_metric_interval(_optional(message, "mmrv")),
        mae_pp=_metric_interval(_optional(message, "mae_pp")),
        resamples=message.resamples,
        confidence=message.confidence,
    )


def metrics_from_proto(message: evaluation_pb2.RankingMetrics) -> RankingMetrics:
    return RankingMetrics(
        pearson=_correlation(_optional(message, "pearson")),
        spearman=_correlation(_optional(message, "spearman")),
        kendall=_correlation(_optional(message, "kendall")),
        mmrv=message.mmrv,
        mae_pp=message.mae_pp,
        intervals=intervals_from_proto(_optional(message, "intervals")),
    )


def policy_from_proto(message: evaluation_pb2.PolicyRanking) -> PolicyRanking:
    return PolicyRanking(
        name=message.name,
        estimated_success_rate=message.estimated_success_rate,
        reference_success_rate=message.reference_success_rate,
        estimated_rank=message.estimated_rank,
        reference_rank=message.reference_rank,
        estimated_wilson=interval_from_proto(_optional(message, "estimated_wilson")),
    )


def ranking_from_proto(message: evaluation_pb2.RankPoliciesResponse) -> RankingResult:
    return RankingResult(
        metrics=metrics_from_proto(message.metrics),
        policies=[policy_from_proto(p) for p in message.policies],
    )


# --- evaluation runs (evaluation.proto) ---------------------------------------------------


class RunState(enum.Enum):
    UNSPECIFIED = evaluation_pb2.RUN_STATE_UNSPECIFIED
    PENDING = evaluation_pb2.RUN_STATE_PENDING
    RUNNING = evaluation_pb2.RUN_STATE_RUNNING
    SUCCEEDED = evaluation_pb2.RUN_STATE_SUCCEEDED
    FAILED = evaluation_pb2.RUN_STATE_FAILED
    CANCELLED = evaluation_pb2.RUN_STATE_CANCELLED

    @property
    def finished(self) -> bool:
        return self in (RunState.SUCCEEDED, RunState.FAILED, RunState.CANCELLED)


@dataclass(frozen=True)
class GateResult:
    name: str
    passed: bool
    detail: str


@dataclass(frozen=True)
class PairwiseStrength:
    """One policy of the Bradley-Terry ranking: log-strength (the policies' sum to 0), its
    standard error and Wald interval, its rank (1 = strongest) and the ranks the intervals
    allow."""

    name: str
    log_strength: float
    standard_error: float
    interval: Optional[Interval]
    rank: int
    best_rank: int
    worst_rank: int


@dataclass(frozen=True)
class PairwiseRanking:
    """The Bradley-Terry ranking from pairwise judgements on q, beside the success-rate ranking.

    ``not_rankable`` is the reason (naming the policies) when no finite estimate exists; the
    fitted fields are then empty."""

    tie_margin: float
    confidence: float
    judgements: int
    decisive: int
    ties: int
    not_rankable: str
    davidson: bool
    tie_parameter: Optional[float]
    log_likelihood: float
    policies: list[PairwiseStrength]
    kendall_estimated: Optional[Correlation]
    kendall_reference: Optional[Correlation]


def pairwise_from_proto(message: evaluation_pb2.PairwiseRanking) -> PairwiseRanking:
    return PairwiseRanking(
        tie_margin=message.tie_margin,
        confidence=message.confidence,
        judgements=message.judgements,
        decisive=message.decisive,
        ties=message.ties,
        not_rankable=message.not_rankable,
        davidson=message.davidson,
        tie_parameter=message.tie_parameter if message.davidson else None,
        log_likelihood=message.log_likelihood,
        policies=[
            PairwiseStrength(
                name=p.name,
                log_strength=p.log_strength,
                standard_error=p.standard_error,
                interval=interval_from_proto(_optional(p, "interval")),
                rank=p.rank,
                best_rank=p.best_rank,
                worst_rank=p.worst_rank,
            )
            for p in message.policies
        ],
        kendall_estimated=_correlation(_optional(message, "kendall_estimated")),
        kendall_reference=_correlation(_optional(message, "kendall_reference")),
    )


@dataclass(frozen=True)
class EvaluationRun:
    run_id: str
    suite_name: str
    suite_sha256: str
    state: RunState
    completed: int
    total: int
    policies: list[PolicyRanking]
    metrics: Optional[RankingMetrics]
    ranking_unresolved: bool
    gates: list[GateResult]
    error: str
    models: list[ModelVersion]
    # Present once every item has finished and the suite has at least two policies.
    pairwise: Optional[PairwiseRanking] = None


def run_from_proto(message: evaluation_pb2.EvaluationRun) -> EvaluationRun:
    metrics = _optional(message, "metrics")
    pairwise = _optional(message, "pairwise")
    return EvaluationRun(
        run_id=message.run_id,
        suite_name=message.suite_name,
        suite_sha256=message.suite_sha256,
        state=RunState(message.state),
        completed=message.completed,
        total=message.total,
        policies=[policy_from_proto(p) for p in message.policies],
        metrics=None if metrics is None else metrics_from_proto(metrics),
        ranking_unresolved=message.ranking_unresolved,
        gates=[GateResult(g.name, g.passed, g.detail) for g in message.gates],
        error=message.error,
        models=[model_from_proto(m) for m in message.models],
        pairwise=None if pairwise is None else pairwise_from_proto(pairwise),
    )


# --- evaluator and selection --------------------------------------------------------------


@dataclass(frozen=True)
class ScoreResult:
    """Scores per input video (input order) and the lambda / tau_succ actually used."""

    scores: list[Scores]
    lambda_: float
    tau_succ: float
    model: Optional[ModelVersion]
    timings: StageTimings


def score_from_proto(message: evaluator_pb2.ScoreRolloutsResponse) -> ScoreResult:
    model = _optional(message, "model")
    return ScoreResult(
        scores=[scores_from_proto(s) for s in message.scores],
        lambda_=getattr(message, "lambda"),
        tau_succ=message.tau_succ,
        model=None if model is None else model_from_proto(model),
        timings=timings_from_proto(message.timings),
    )


@dataclass(frozen=True)
class CandidateResult:
    """One candidate chunk; ``scores`` is None when the budget ran out before it finished."""

    index: int
    finished: bool
    scores: Optional[Scores]
    predicted_frames: list[np.ndarray]


@dataclass(frozen=True)
class SelectionResult:
    chosen_index: int
    candidates: list[CandidateResult]
    finished_candidates: int
    timings: StageTimings
    from_cache: bool
    models: list[ModelVersion]


def selection_from_proto(message: selection_pb2.SelectActionResponse) -> SelectionResult:
    return SelectionResult(
        chosen_index=message.chosen_index,
        candidates=[
            CandidateResult(
                index=c.index,
                finished=c.finished,
                scores=scores_from_proto(c.scores) if c.HasField("scores") else None,
                predicted_frames=images_from_proto(c.predicted_frames),
            )
            for c in message.candidates
        ],
        finished_candidates=message.finished_candidates,
        timings=timings_from_proto(message.timings),
        from_cache=message.from_cache,
        models=[model_from_proto(m) for m in message.models],
    )


@dataclass(frozen=True)
class RolloutCandidate:
    """Predicted frames of one candidate, frame-aligned with its action rows."""

    candidate_index: int
    frames: list[np.ndarray]
    timings: StageTimings
    models: list[ModelVersion]


def rollout_from_proto(message: rollouts_pb2.RolloutCandidate) -> RolloutCandidate:
    return RolloutCandidate(
        candidate_index=message.candidate_index,
        frames=images_from_proto(message.frames),
        timings=timings_from_proto(message.timings),
        models=[model_from_proto(m) for m in message.models],
    )


# --- embodiments --------------------------------------------------------------------------


class Side(enum.Enum):
    UNSPECIFIED = embodiments_pb2.SIDE_UNSPECIFIED
    LEFT = embodiments_pb2.SIDE_LEFT
    RIGHT = embodiments_pb2.SIDE_RIGHT


@dataclass(frozen=True)
class RobotSummary:
    name: str
    description: str
    sides: list[Side]
    actuated_joints: int


@dataclass(frozen=True)
class JointDescription:
    name: str
    kind: str
    lower: float
    upper: float
    unlimited: bool
    max_velocity: float
    unified_slot: int


@dataclass(frozen=True)
class GripperRange:
    side: Side
    closed: float
    open: float


@dataclass(frozen=True)
class RobotDescription:
    name: str
    description: str
    sides: list[Side]
    joints: list[JointDescription]
    unified_slot_mask: list[bool]
    grippers: list[GripperRange]
    default_cameras: dict[str, CameraSpec]
    root_link: str


@dataclass(frozen=True)
class RenderedVideo:
    """Skeleton action video (Sec. 3.2): one frame per row, points behind the camera per row."""

    frames: list[np.ndarray]
    points_behind_camera: list[int]


def robot_summary_from_proto(message: embodiments_pb2.RobotSummary) -> RobotSummary:
    return RobotSummary(
        name=message.name,
        description=message.description,
        sides=[Side(s) for s in message.sides],
        actuated_joints=message.actuated_joints,
    )


def robot_from_proto(message: embodiments_pb2.RobotDescription) -> RobotDescription:
    return RobotDescription(
        name=message.name,
        description=message.description,
        sides=[Side(s) for s in message.sides],
        joints=[
            JointDescription(
                name=j.name,
                kind=j.kind,
                lower=j.lower,
                upper=j.upper,
                unlimited=j.unlimited,
                max_velocity=j.max_velocity,
                unified_slot=j.unified_slot,
            )
            for j in message.joints
        ],
        unified_slot_mask=list(message.unified_slot_mask),
        grippers=[GripperRange(Side(g.side), g.closed, g.open) for g in message.grippers],
        default_cameras={c.name: camera_from_proto(c.camera) for c in message.default_cameras},
        root_link=message.root_link,
    )


def rendered_from_proto(message: embodiments_pb2.RenderActionVideoResponse) -> RenderedVideo:
    return RenderedVideo(
        frames=images_from_proto(message.frames),
        points_behind_camera=list(message.points_behind_camera),
    )
