//! Conversions between proto messages and engine types. Each proto message is destructured
//! exhaustively (`let v1::X { a, b } = x;`), so adding a field to the API fails to compile here
//! until the conversion decides what to do with it.

use pelican_engine::ValidationError;
use pelican_engine::ranking::{
    BootstrapInput, PolicyInput, PolicyRank, RankingReport, ValidRankPolicies,
};
use pelican_proto::v1;
use pelican_stats::{Correlation, Interval, MetricInterval, RankingIntervals, RankingMetrics};

/// A duration in milliseconds, as the API's timings carry it.
pub fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// `RankPoliciesRequest` -> the engine's validated request.
pub fn rank_request(
    request: v1::RankPoliciesRequest,
) -> Result<ValidRankPolicies, ValidationError> {
    let v1::RankPoliciesRequest {
        policies,
        bootstrap,
    } = request;
    let policies = policies
        .into_iter()
        .map(|p| {
            let v1::PolicyOutcomes {
                name,
                estimated_success_rate,
                reference_success_rate,
                estimated_outcomes,
                reference_outcomes,
            } = p;
            PolicyInput {
                name,
                estimated_success_rate,
                reference_success_rate,
                estimated_outcomes,
                reference_outcomes,
            }
        })
        .collect();
    let bootstrap = bootstrap.map(|b| {
        let v1::BootstrapOptions {
            resamples,
            confidence,
            seed,
        } = b;
        BootstrapInput {
            resamples,
            confidence,
            seed,
        }
    });
    ValidRankPolicies::new(policies, bootstrap)
}

/// The engine's ranking report -> `RankPoliciesResponse`.
pub fn rank_response(report: RankingReport) -> v1::RankPoliciesResponse {
    let RankingReport {
        metrics,
        intervals,
        bootstrap,
        policies,
    } = report;
    let mut metrics = ranking_metrics(metrics);
    metrics.intervals =
        intervals.map(|i| ranking_intervals(i, bootstrap.resamples, bootstrap.confidence));
    v1::RankPoliciesResponse {
        metrics: Some(metrics),
        policies: policies.into_iter().map(policy_ranking).collect(),
    }
}

pub fn ranking_metrics(metrics: RankingMetrics) -> v1::RankingMetrics {
    let RankingMetrics {
        pearson,
        spearman,
        kendall,
        mmrv,
        mae_pp,
    } = metrics;
    v1::RankingMetrics {
        pearson: pearson.map(correlation),
        spearman: spearman.map(correlation),
        kendall: kendall.map(correlation),
        mmrv,
        mae_pp,
        intervals: None,
    }
}

fn correlation(c: Correlation) -> v1::Correlation {
    let Correlation { value, p_value } = c;
    v1::Correlation { value, p_value }
}

pub fn interval(i: Interval) -> v1::Interval {
    let Interval { lower, upper } = i;
    v1::Interval { lower, upper }
}

fn metric_interval(m: MetricInterval) -> v1::MetricInterval {
    let MetricInterval {
        interval: value,
        defined_resamples,
    } = m;
    v1::MetricInterval {
        interval: value.map(interval),
        defined_resamples: defined_resamples as u32,
    }
}

fn ranking_intervals(
    i: RankingIntervals,
    resamples: usize,
    confidence: f64,
) -> v1::RankingIntervals {
    let RankingIntervals {
        pearson,
        spearman,
        kendall,
        mmrv,
        mae_pp,
    } = i;
    v1::RankingIntervals {
        pearson: Some(metric_interval(pearson)),
        spearman: Some(metric_interval(spearman)),
        kendall: Some(metric_interval(kendall)),
        mmrv: Some(metric_interval(mmrv)),
        mae_pp: Some(metric_interval(mae_pp)),
        resamples: resamples as u32,
        confidence,
    }
}

fn policy_ranking(p: PolicyRank) -> v1::PolicyRanking {
    let PolicyRank {
        name,
        estimated_success_rate,
        reference_success_rate,
        estimated_rank,
        reference_rank,
        estimated_wilson,
    } = p;
    v1::PolicyRanking {
        name,
        estimated_success_rate,
        reference_success_rate,
        estimated_rank,
        reference_rank,
        estimated_wilson: estimated_wilson.map(interval),
    }
}

/// Wire checklist -> the evaluator's checklist.
pub fn checklist(c: v1::Checklist) -> pelican_models::evaluator::Checklist {
    let v1::Checklist {
        success_criteria,
        failure_modes,
    } = c;
    pelican_models::evaluator::Checklist {
        success: success_criteria,
        failure: failure_modes,
    }
}

/// Evaluator score -> wire scores.
pub fn scores(s: &pelican_models::evaluator::Score) -> v1::Scores {
    let pelican_models::evaluator::Score { q, p, a, u, z } = *s;
    v1::Scores {
        q,
        p,
        a,
        u,
        success: z,
    }
}

pub fn model_version(m: &pelican_engine::model_version::ModelVersion) -> v1::ModelVersion {
    let pelican_engine::model_version::ModelVersion {
        component,
        name,
        sha256,
    } = m.clone();
    v1::ModelVersion {
        component,
        name,
        sha256,
    }
}

/// Registry side name ("left" / "right") -> wire side.
pub fn side(name: &str) -> v1::Side {
    match name {
        "left" => v1::Side::Left,
        "right" => v1::Side::Right,
        _ => v1::Side::Unspecified,
    }
}

/// Wire camera -> a registry name or a full specification (validated by the engine).
pub fn camera(
    field: &pelican_engine::validation::FieldPath,
    camera: v1::Camera,
) -> Result<pelican_engine::embodiment::CameraInput, pelican_engine::EngineError> {
    use pelican_engine::embodiment::CameraInput;
    let v1::Camera {
        registry_name,
        intrinsics,
        t_cam,
        distortion,
    } = camera;
    if !registry_name.is_empty() {
        if intrinsics.is_some() || !t_cam.is_empty() || !distortion.is_empty() {
            return Err(field
                .field("registry_name")
                .error("names a registry camera, so intrinsics, t_cam and distortion must be empty")
                .into());
        }
        return Ok(CameraInput::Registry(registry_name));
    }
    let Some(intrinsics) = intrinsics else {
        return Err(field
            .error("needs either `registry_name` or `intrinsics` + `t_cam`")
            .into());
    };
    let v1::CameraIntrinsics {
        fx,
        fy,
        cx,
        cy,
        width,
        height,
    } = intrinsics;
    Ok(CameraInput::Spec(pelican_embodiment::CameraSpec {
        fx,
        fy,
        cx,
        cy,
        width,
        height,
        t_cam,
        distortion: (!distortion.is_empty()).then_some(distortion),
    }))
}

/// Wire trajectory -> the engine's unchecked trajectory.
pub fn trajectory(t: v1::ActionTrajectory) -> pelican_engine::embodiment::TrajectoryInput {
    use pelican_engine::embodiment::{Layout, TrajectoryInput};
    let v1::ActionTrajectory {
        layout,
        row_width,
        values,
        clamp_to_limits,
    } = t;
    let layout = match v1::ActionLayout::try_from(layout) {
        Ok(v1::ActionLayout::Unified28) => Some(Layout::Unified),
        Ok(v1::ActionLayout::UrdfJointOrder) => Some(Layout::UrdfJointOrder),
        Ok(v1::ActionLayout::Unspecified) | Err(_) => None,
    };
    TrajectoryInput {
        layout,
        row_width: row_width as usize,
        values,
        clamp_to_limits,
    }
}

/// A registry robot -> its wire description.
pub fn robot_description(robot: &pelican_embodiment::Robot) -> v1::RobotDescription {
    let d = robot.describe();
    let entry = robot.entry();
    let joints = d
        .joints
        .iter()
        .map(|j| v1::JointDescription {
            name: j.name.clone(),
            kind: format!("{:?}", j.kind).to_lowercase(),
            lower: j.lower.unwrap_or(0.0),
            upper: j.upper.unwrap_or(0.0),
            unlimited: j.lower.is_none() && j.upper.is_none(),
            max_velocity: robot
                .model()
                .actuated_joints()
                .find(|k| k.name == j.name)
                .and_then(|k| k.max_velocity)
                .unwrap_or(0.0),
            unified_slot: j.slot as u32,
        })
        .collect();
    let grippers = entry
        .sides
        .iter()
        .filter_map(|s| {
            s.gripper.as_ref().map(|g| v1::GripperRange {
                side: side(s.side.name()) as i32,
                closed: g.closed,
                open: g.open,
            })
        })
        .collect();
    let default_cameras = robot
        .cameras()
        .iter()
        .map(|(name, camera)| {
            let spec: pelican_embodiment::CameraSpec = camera.clone().into();
            v1::NamedCamera {
                name: name.clone(),
                camera: Some(v1::Camera {
                    registry_name: String::new(),
                    intrinsics: Some(v1::CameraIntrinsics {
                        fx: spec.fx,
                        fy: spec.fy,
                        cx: spec.cx,
                        cy: spec.cy,
                        width: spec.width,
                        height: spec.height,
                    }),
                    t_cam: spec.t_cam,
                    distortion: spec.distortion.unwrap_or_default(),
                }),
            }
        })
        .collect();
    v1::RobotDescription {
        name: d.name,
        description: d.description,
        sides: d.sides.iter().map(|s| side(s) as i32).collect(),
        joints,
        unified_slot_mask: d.slot_mask,
        grippers,
        default_cameras,
        root_link: robot
            .model()
            .link_names()
            .get(robot.model().root_link())
            .cloned()
            .unwrap_or_default(),
    }
}
