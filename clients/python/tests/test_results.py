"""Response message -> dataclass conversions for the answers this server build cannot give yet
(selection, scores, runs, robots): absent fields become None, frames become arrays."""

from __future__ import annotations

import numpy as np

from pelican_client import RegistryCamera, RunState
from pelican_client import results
from pelican_client.images import image_to_proto
from pelican_client.v1 import (
    common_pb2,
    embodiments_pb2,
    evaluation_pb2,
    evaluator_pb2,
    selection_pb2,
)


def test_selection_marks_unfinished_candidates_and_decodes_frames():
    frame = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    message = selection_pb2.SelectActionResponse(
        chosen_index=1,
        candidates=[
            selection_pb2.CandidateResult(index=0, finished=False),
            selection_pb2.CandidateResult(
                index=1,
                finished=True,
                scores=common_pb2.Scores(q=0.9, p=0.5, a=0.8, u=0.76, success=True),
                predicted_frames=[image_to_proto("f", frame)] * 2,
            ),
        ],
        finished_candidates=1,
        timings=common_pb2.StageTimings(rollout_ms=12.5, total_ms=20.0),
        from_cache=True,
        models=[common_pb2.ModelVersion(component="evaluator", name="demo", sha256="ab")],
    )
    result = results.selection_from_proto(message)
    assert result.chosen_index == 1 and result.finished_candidates == 1 and result.from_cache
    assert result.candidates[0].scores is None and result.candidates[0].predicted_frames == []
    assert result.candidates[1].scores == results.Scores(q=0.9, p=0.5, a=0.8, u=0.76, success=True)
    assert len(result.candidates[1].predicted_frames) == 2
    np.testing.assert_array_equal(result.candidates[1].predicted_frames[1], frame)
    assert result.timings.rollout_ms == 12.5 and result.timings.encode_ms == 0.0
    assert result.models == [results.ModelVersion("evaluator", "demo", "ab")]


def test_scores_carry_the_lambda_used():
    message = evaluator_pb2.ScoreRolloutsResponse(
        scores=[common_pb2.Scores(q=0.2, p=0.75, a=1.0, u=0.5, success=False)], tau_succ=0.5
    )
    setattr(message, "lambda", 0.5)
    result = results.score_from_proto(message)
    assert result.lambda_ == 0.5 and result.tau_succ == 0.5 and result.model is None
    assert result.scores[0].p == 0.75 and not result.scores[0].success


def test_run_without_references_has_no_metrics():
    message = evaluation_pb2.EvaluationRun(
        run_id="r1",
        state=evaluation_pb2.RUN_STATE_RUNNING,
        completed=3,
        total=10,
        policies=[evaluation_pb2.PolicyRanking(name="a", estimated_success_rate=0.5)],
        gates=[evaluation_pb2.GateResult(name="spearman", passed=False, detail="0.2 < 0.5")],
    )
    run = results.run_from_proto(message)
    assert run.state is RunState.RUNNING and not run.state.finished
    assert (run.completed, run.total) == (3, 10)
    assert run.metrics is None
    assert run.policies[0].estimated_wilson is None
    assert run.gates == [results.GateResult("spearman", False, "0.2 < 0.5")]
    assert RunState.CANCELLED.finished


def test_run_pairwise_ranking_and_not_rankable():
    ranked = evaluation_pb2.EvaluationRun(
        run_id="r1",
        pairwise=evaluation_pb2.PairwiseRanking(
            tie_margin=0.05,
            confidence=0.95,
            judgements=3,
            decisive=2,
            ties=1,
            davidson=True,
            tie_parameter=0.5,
            policies=[
                evaluation_pb2.PairwiseStrength(
                    name="a",
                    log_strength=0.4,
                    standard_error=0.2,
                    interval=common_pb2.Interval(lower=0.0, upper=0.8),
                    rank=1,
                    best_rank=1,
                    worst_rank=2,
                )
            ],
            kendall_estimated=evaluation_pb2.Correlation(value=1.0, p_value=0.3),
        ),
    )
    pairwise = results.run_from_proto(ranked).pairwise
    assert pairwise is not None and pairwise.not_rankable == ""
    assert (pairwise.tie_parameter, pairwise.ties) == (0.5, 1)
    assert pairwise.policies[0].interval == results.Interval(0.0, 0.8)
    assert pairwise.kendall_estimated == results.Correlation(1.0, 0.3)
    assert pairwise.kendall_reference is None
    degenerate = evaluation_pb2.EvaluationRun(
        pairwise=evaluation_pb2.PairwiseRanking(not_rankable="a never loses to b")
    )
    pairwise = results.run_from_proto(degenerate).pairwise
    assert pairwise.not_rankable == "a never loses to b" and pairwise.policies == []
    assert pairwise.tie_parameter is None
    assert results.run_from_proto(evaluation_pb2.EvaluationRun()).pairwise is None


def test_absent_correlation_and_interval_are_none():
    message = evaluation_pb2.RankPoliciesResponse(
        metrics=evaluation_pb2.RankingMetrics(
            spearman=evaluation_pb2.Correlation(value=0.0, p_value=1.0),
            mmrv=0.1,
            intervals=evaluation_pb2.RankingIntervals(
                mmrv=evaluation_pb2.MetricInterval(
                    interval=common_pb2.Interval(lower=0.0, upper=0.2), defined_resamples=50
                ),
                resamples=50,
                confidence=0.95,
            ),
        )
    )
    result = results.ranking_from_proto(message)
    assert result.pearson is None and result.kendall is None
    # A present correlation of exactly 0 stays a value: absence, not zero, means undefined.
    assert result.spearman == results.Correlation(0.0, 1.0)
    assert result.intervals.pearson is None
    assert result.intervals.mmrv == results.MetricInterval(results.Interval(0.0, 0.2), 50)


def test_robot_description_with_registry_camera():
    message = embodiments_pb2.RobotDescription(
        name="franka_panda",
        sides=[embodiments_pb2.SIDE_LEFT],
        joints=[
            embodiments_pb2.JointDescription(name="j1", kind="revolute", lower=-2.9, upper=2.9)
        ],
        unified_slot_mask=[True] * 8 + [False] * 20,
        grippers=[
            embodiments_pb2.GripperRange(side=embodiments_pb2.SIDE_LEFT, closed=0.0, open=0.04)
        ],
        default_cameras=[
            embodiments_pb2.NamedCamera(
                name="front", camera=common_pb2.Camera(registry_name="front")
            )
        ],
        root_link="panda_link0",
    )
    robot = results.robot_from_proto(message)
    assert robot.sides == [results.Side.LEFT]
    assert robot.joints[0].lower == -2.9 and robot.joints[0].kind == "revolute"
    assert sum(robot.unified_slot_mask) == 8
    assert robot.grippers == [results.GripperRange(results.Side.LEFT, 0.0, 0.04)]
    assert robot.default_cameras == {"front": RegistryCamera("front")}
