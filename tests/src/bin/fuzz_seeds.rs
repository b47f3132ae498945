//! Writes valid requests of every RPC as seed inputs of the fuzz targets (`fuzz/corpus/<target>/
//! seed_*`): starting libFuzzer from well-formed wire messages lets it reach the validation
//! code behind decoding within seconds instead of first having to discover the message layout.
//!
//! Usage: `cargo run -p pelican-tests --bin fuzz_seeds -- fuzz/corpus`

use std::path::{Path, PathBuf};

use pelican_embodiment::registry::bundled_robots_dir;
use pelican_engine::embodiment::Embodiments;
use pelican_proto::v1;
use pelican_tests::fixtures::{panda_trajectory, small_camera};
use prost::Message;

/// Frames of the seeds are this many pixels a side: small enough that mutations stay cheap.
const SIDE: u32 = 8;

fn frame(side: u32, shade: u8) -> v1::Image {
    v1::Image {
        data: Some(v1::image::Data::Raw(v1::RawImage {
            width: side,
            height: side,
            rgb8: (0..side * side * 3)
                .map(|i| shade.wrapping_add(i as u8))
                .collect(),
        })),
    }
}

fn checklist() -> v1::Checklist {
    v1::Checklist {
        success_criteria: vec!["the cube rests on the plate".into()],
        failure_modes: vec!["the cube falls off the table".into()],
    }
}

fn camera(emb: &Embodiments) -> v1::Camera {
    let mut camera = small_camera(emb);
    if let Some(k) = camera.intrinsics.as_mut() {
        let scale = f64::from(SIDE) / f64::from(k.width);
        k.fx *= scale;
        k.fy *= scale;
        k.cx *= scale;
        k.cy *= scale;
        k.width = SIDE;
        k.height = SIDE;
    }
    camera
}

fn registry_camera() -> v1::Camera {
    v1::Camera {
        registry_name: "tabletop".into(),
        ..Default::default()
    }
}

fn select_action(emb: &Embodiments) -> Vec<Vec<u8>> {
    let base = v1::SelectActionRequest {
        initial_frame: Some(frame(SIDE, 0)),
        instruction: "put the red cube on the plate".into(),
        checklist: Some(checklist()),
        robot: "franka_panda".into(),
        camera: Some(camera(emb)),
        candidates: (0..3).map(|m| panda_trajectory(m, 3)).collect(),
        lambda: Some(0.5),
        seed: 7,
        ..Default::default()
    };
    let mut registry = base.clone();
    registry.camera = Some(registry_camera());
    registry.budget_ms = 250;
    let mut one = base.clone();
    one.candidates.truncate(1);
    one.lambda = None;
    vec![
        base.encode_to_vec(),
        registry.encode_to_vec(),
        one.encode_to_vec(),
    ]
}

fn generate_rollouts(emb: &Embodiments) -> Vec<Vec<u8>> {
    let base = v1::GenerateRolloutsRequest {
        initial_frame: Some(frame(SIDE, 3)),
        instruction: "lift the red cube".into(),
        robot: "franka_panda".into(),
        camera: Some(camera(emb)),
        candidates: (0..2).map(|m| panda_trajectory(m, 4)).collect(),
        seed: 1,
        frame_format: v1::ImageFormat::RawRgb8 as i32,
        sampling_steps: 0,
    };
    let mut png = base.clone();
    png.frame_format = v1::ImageFormat::Png as i32;
    png.camera = Some(registry_camera());
    png.sampling_steps = 4;
    vec![base.encode_to_vec(), png.encode_to_vec()]
}

fn score_rollouts() -> Vec<Vec<u8>> {
    let video = |shade: u8| v1::Video {
        frames: (0..4u8).map(|t| frame(SIDE, shade + t)).collect(),
        fps: 10.0,
    };
    let base = v1::ScoreRolloutsRequest {
        videos: vec![video(0), video(40)],
        instruction: "put the red cube on the plate".into(),
        checklist: Some(checklist()),
        lambda: Some(0.25),
        tau_succ: Some(0.5),
    };
    let bare = v1::ScoreRolloutsRequest {
        videos: vec![video(9)],
        instruction: "stack the cubes".into(),
        ..Default::default()
    };
    vec![base.encode_to_vec(), bare.encode_to_vec()]
}

fn rank_policies() -> Vec<Vec<u8>> {
    let rates = v1::RankPoliciesRequest {
        policies: (0..4)
            .map(|i| v1::PolicyOutcomes {
                name: format!("ckpt_{i}"),
                estimated_success_rate: 0.2 * f64::from(i) + 0.1,
                reference_success_rate: 0.2 * f64::from(i) + 0.05,
                ..Default::default()
            })
            .collect(),
        bootstrap: None,
    };
    let outcomes = v1::RankPoliciesRequest {
        policies: (0..3)
            .map(|i| v1::PolicyOutcomes {
                name: format!("policy_{i}"),
                estimated_outcomes: (0..6).map(|j| f64::from((i + j) % 2)).collect(),
                reference_outcomes: (0..6).map(|j| f64::from(u32::from(j < 2 + i))).collect(),
                ..Default::default()
            })
            .collect(),
        bootstrap: Some(v1::BootstrapOptions {
            resamples: 50,
            confidence: 0.9,
            seed: 3,
        }),
    };
    vec![rates.encode_to_vec(), outcomes.encode_to_vec()]
}

fn render_action_video() -> Vec<Vec<u8>> {
    let base = v1::RenderActionVideoRequest {
        robot: "franka_panda".into(),
        camera: Some(registry_camera()),
        actions: Some(panda_trajectory(0, 3)),
        ..Default::default()
    };
    vec![base.encode_to_vec()]
}

fn describe_robot() -> Vec<Vec<u8>> {
    ["franka_panda", "piper_bimanual", "ur5e", "../../etc/passwd"]
        .iter()
        .map(|robot| {
            v1::DescribeRobotRequest {
                robot: (*robot).into(),
            }
            .encode_to_vec()
        })
        .collect()
}

/// The evaluation-runs target reads a selector byte (0 start, 1 get, 2 watch, 3 cancel) and
/// then the message.
fn evaluation_runs(suites: &Path) -> Vec<Vec<u8>> {
    let tagged = |tag: u8, bytes: Vec<u8>| [vec![tag], bytes].concat();
    let mut seeds = Vec::new();
    let toml = std::fs::read_to_string(suites.join("demo_pick_place.toml"))
        .expect("eval_suites/demo_pick_place.toml is readable");
    seeds.push(tagged(
        0,
        v1::StartEvaluationRequest {
            suite: Some(v1::start_evaluation_request::Suite::SuiteToml(toml)),
            resume_run_id: String::new(),
        }
        .encode_to_vec(),
    ));
    seeds.push(tagged(
        0,
        v1::StartEvaluationRequest {
            suite: Some(v1::start_evaluation_request::Suite::SuiteName(
                "demo_pick_place".into(),
            )),
            resume_run_id: "run-0123456789abcdef".into(),
        }
        .encode_to_vec(),
    ));
    let id = "run-0123456789abcdef".to_string();
    seeds.push(tagged(
        1,
        v1::GetEvaluationRequest { run_id: id.clone() }.encode_to_vec(),
    ));
    seeds.push(tagged(
        2,
        v1::WatchEvaluationRequest { run_id: id.clone() }.encode_to_vec(),
    ));
    seeds.push(tagged(
        3,
        v1::CancelEvaluationRequest { run_id: id }.encode_to_vec(),
    ));
    seeds
}

fn urdf(robots: &Path) -> Vec<Vec<u8>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(robots)
        .expect("the robot registry folder is readable")
        .flatten()
        .flat_map(|entry| {
            std::fs::read_dir(entry.path())
                .into_iter()
                .flatten()
                .flatten()
        })
        .map(|entry| entry.path())
        .filter(|p| p.extension().is_some_and(|e| e == "urdf"))
        .collect();
    files.sort();
    files
        .iter()
        .map(|p| std::fs::read(p).expect("a registry URDF is readable"))
        .collect()
}

/// Whether a seed passes the server's validation, and the error when it does not: the seeds
/// are meant to be valid (except where a refusal is the point), so the output shows at a
/// glance that the fuzzer starts behind the validation, not in front of it.
fn validation(emb: &Embodiments, target: &str, seed: &[u8]) -> Result<(), String> {
    use pelican_server::{convert, services};
    let decode_err = |e: prost::DecodeError| e.to_string();
    match target {
        "select_action" => {
            let r = v1::SelectActionRequest::decode(seed).map_err(decode_err)?;
            services::selection::select_request(emb, r)
                .map(drop)
                .map_err(|e| e.to_string())
        }
        "generate_rollouts" => {
            let r = v1::GenerateRolloutsRequest::decode(seed).map_err(decode_err)?;
            services::rollouts::rollouts_request(emb, r)
                .map(drop)
                .map_err(|e| e.to_string())
        }
        "score_rollouts" => {
            let r = v1::ScoreRolloutsRequest::decode(seed).map_err(decode_err)?;
            services::evaluator::score_request(r)
                .map(drop)
                .map_err(|e| e.to_string())
        }
        "rank_policies" => {
            let r = v1::RankPoliciesRequest::decode(seed).map_err(decode_err)?;
            convert::rank_request(r)
                .map(drop)
                .map_err(|e| e.to_string())
        }
        "render_action_video" => {
            let r = v1::RenderActionVideoRequest::decode(seed).map_err(decode_err)?;
            services::embodiments::render_request(emb, r)
                .map(drop)
                .map_err(|e| e.to_string())
        }
        _ => Ok(()),
    }
}

fn write(
    emb: &Embodiments,
    corpus: &Path,
    target: &str,
    seeds: Vec<Vec<u8>>,
) -> std::io::Result<()> {
    let dir = corpus.join(target);
    std::fs::create_dir_all(&dir)?;
    for (i, seed) in seeds.iter().enumerate() {
        std::fs::write(dir.join(format!("seed_{i}")), seed)?;
        match validation(emb, target, seed) {
            Ok(()) => println!("{target}/seed_{i}: {} bytes, valid", seed.len()),
            Err(e) => println!("{target}/seed_{i}: {} bytes, refused: {e}", seed.len()),
        }
    }
    Ok(())
}

fn main() -> std::io::Result<()> {
    let corpus = PathBuf::from(
        std::env::args()
            .nth(1)
            .unwrap_or_else(|| "fuzz/corpus".into()),
    );
    let robots = bundled_robots_dir();
    let emb = Embodiments::load(&robots).expect("the bundled robot registry loads");
    let suites = robots
        .parent()
        .expect("the registry lies in the repository")
        .join("eval_suites");
    write(&emb, &corpus, "select_action", select_action(&emb))?;
    write(&emb, &corpus, "generate_rollouts", generate_rollouts(&emb))?;
    write(&emb, &corpus, "score_rollouts", score_rollouts())?;
    write(&emb, &corpus, "rank_policies", rank_policies())?;
    write(&emb, &corpus, "render_action_video", render_action_video())?;
    write(&emb, &corpus, "describe_robot", describe_robot())?;
    write(&emb, &corpus, "evaluation_runs", evaluation_runs(&suites))?;
    write(&emb, &corpus, "urdf", urdf(&robots))?;
    Ok(())
}
