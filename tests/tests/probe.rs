//! The hostile-client probe as a test suite: every case of `docs/probe.md`, run against a real
//! server process on the embedded demo models (`src/bin/probe_server.rs`) with its memory
//! watched through `/proc/PID/status`.
//!
//! Each case is one call with an expected outcome: OK, or a status code and the words its
//! message must contain (the field and the limit). After the sweep the server must still
//! answer, no call may have ended INTERNAL or UNKNOWN, and the process's peak resident memory
//! (VmHWM) must stay under its stated bound: the models' resident size plus the memory
//! budget it was started with plus a margin for what the budget does not count (decoded
//! requests, response buffers).
//!
//! Besides the table, two behaviours need more than one call: anytime budgets (SelectAction
//! answers by `budget_ms` plus the stated margin, for M up to the limit) and concurrent
//! big requests (admitted against the memory budget, the rest refused RESOURCE_EXHAUSTED).

use std::io::{BufRead, BufReader, Cursor};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use futures::StreamExt;
use pelican_embodiment::registry::bundled_robots_dir;
use pelican_engine::embodiment::Embodiments;
use pelican_proto::v1;
use pelican_proto::v1::embodiments_client::EmbodimentsClient;
use pelican_proto::v1::evaluation_client::EvaluationClient;
use pelican_proto::v1::evaluator_client::EvaluatorClient;
use pelican_proto::v1::rollouts_client::RolloutsClient;
use pelican_proto::v1::selection_client::SelectionClient;
use pelican_tests::fixtures::{SIZE, initial_frame, small_camera};
use tonic::Code;
use tonic::transport::Channel;

/// The memory budget the probe server runs with (`--memory-budget`).
const BUDGET_BYTES: u64 = 256 << 20;
/// What the budget does not count, on top of the idle server's resident size: decoded request
/// messages (up to the 64 MiB message limit, held once as bytes and once decoded), response
/// buffers and allocator slack.
const UNBUDGETED_MARGIN_BYTES: u64 = 384 << 20;
/// The demo world model's only task.
const TASK: &str = "put the red cube on the plate";
/// Rows per candidate (the current configuration and 8 more).
const ROWS: usize = 9;
/// How late an anytime answer may come after `budget_ms` plus the server's margin (50 ms,
/// `pelican_engine::imagination::BUDGET_MARGIN`) and still count: the response trip and
/// scheduling on a loaded 2-core machine.
const ANYTIME_SLACK: Duration = Duration::from_millis(400);

// ---------------------------------------------------------------------------------------------
// The server process and its memory.

struct ProbeServer {
    child: Child,
    addr: String,
    pid: u32,
    _dir: tempfile::TempDir,
}

impl ProbeServer {
    fn start() -> Self {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("data/runs_here")).unwrap();
        std::fs::create_dir_all(dir.path().join("suites")).unwrap();
        let mut child = Command::new(env!("CARGO_BIN_EXE_probe_server"))
            .args(["--memory-budget", &BUDGET_BYTES.to_string(), "--data-dir"])
            .arg(dir.path())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start probe_server");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .expect("read the server's address");
        let ready: serde_json::Value = serde_json::from_str(&line)
            .unwrap_or_else(|e| panic!("probe_server printed no address ({e}): {line:?}"));
        Self {
            addr: ready["addr"].as_str().unwrap().to_string(),
            pid: ready["pid"].as_u64().unwrap() as u32,
            child,
            _dir: dir,
        }
    }

    fn alive(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }
}

impl Drop for ProbeServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A `/proc/PID/status` field in bytes (`VmRSS`, `VmHWM`).
fn proc_status_bytes(pid: u32, field: &str) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with(field))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Samples the server's resident memory every 10 ms; `peak` is the largest sample since the
/// last `reset`.
struct MemoryWatch {
    peak: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    pid: u32,
}

impl MemoryWatch {
    fn start(pid: u32) -> Self {
        let peak = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (peak, stop) = (peak.clone(), stop.clone());
            std::thread::spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    if let Some(rss) = proc_status_bytes(pid, "VmRSS:") {
                        peak.fetch_max(rss, Ordering::Relaxed);
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
            })
        };
        Self {
            peak,
            stop,
            thread: Some(thread),
            pid,
        }
    }

    fn reset(&self) {
        self.peak.store(
            proc_status_bytes(self.pid, "VmRSS:").unwrap_or(0),
            Ordering::Relaxed,
        );
    }

    fn peak(&self) -> u64 {
        self.peak.load(Ordering::Relaxed)
    }
}

impl Drop for MemoryWatch {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn mib(bytes: u64) -> f64 {
    bytes as f64 / f64::from(1 << 20)
}

// ---------------------------------------------------------------------------------------------
// Requests.

struct Clients {
    select: SelectionClient<Channel>,
    rollouts: RolloutsClient<Channel>,
    evaluator: EvaluatorClient<Channel>,
    embodiments: EmbodimentsClient<Channel>,
    evaluation: EvaluationClient<Channel>,
}

impl Clients {
    async fn connect(addr: &str) -> Self {
        let channel = Channel::from_shared(format!("http://{addr}"))
            .unwrap()
            .connect()
            .await
            .expect("connect to probe_server");
        // The client itself may send and receive large messages: the server's limits are
        // what is probed.
        let big = 256 << 20;
        Self {
            select: SelectionClient::new(channel.clone())
                .max_encoding_message_size(big)
                .max_decoding_message_size(big),
            rollouts: RolloutsClient::new(channel.clone())
                .max_encoding_message_size(big)
                .max_decoding_message_size(big),
            evaluator: EvaluatorClient::new(channel.clone())
                .max_encoding_message_size(big)
                .max_decoding_message_size(big),
            embodiments: EmbodimentsClient::new(channel.clone())
                .max_encoding_message_size(big)
                .max_decoding_message_size(big),
            evaluation: EvaluationClient::new(channel)
                .max_encoding_message_size(big)
                .max_decoding_message_size(big),
        }
    }
}

/// A valid Panda chunk of [`ROWS`] rows in URDF joint order.
fn chunk(m: usize) -> v1::ActionTrajectory {
    chunk_of(m, ROWS)
}

/// A valid Panda chunk of `rows` rows in URDF joint order, inside every joint limit at any
/// length: candidate `m` swings joints 1 and 4 at its own rate.
fn chunk_of(m: usize, rows: usize) -> v1::ActionTrajectory {
    let values = (0..rows)
        .flat_map(|t| {
            let s = 0.3 * (t as f64 * 0.05 * (1 + m % 8) as f64).sin();
            [s, -0.3, 0.0, -2.0 + s, 0.0, 1.8, 0.8, 0.03]
        })
        .collect();
    v1::ActionTrajectory {
        layout: v1::ActionLayout::UrdfJointOrder as i32,
        row_width: 8,
        values,
        clamp_to_limits: false,
    }
}

fn png_frame(side: u32) -> v1::Image {
    let mut png = Vec::new();
    image::RgbImage::from_pixel(side, side, image::Rgb([90, 120, 150]))
        .write_to(&mut Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    v1::Image {
        data: Some(v1::image::Data::Encoded(png)),
    }
}

fn raw(width: u32, height: u32, bytes: usize) -> v1::Image {
    v1::Image {
        data: Some(v1::image::Data::Raw(v1::RawImage {
            width,
            height,
            rgb8: vec![100; bytes],
        })),
    }
}

/// `small_camera` scaled to `side` x `side` pixels.
fn camera_of_side(emb: &Embodiments, side: u32) -> v1::Camera {
    let mut camera = small_camera(emb);
    let k = f64::from(side) / f64::from(SIZE);
    let i = camera.intrinsics.as_mut().unwrap();
    (i.fx, i.fy, i.cx, i.cy) = (i.fx * k, i.fy * k, i.cx * k, i.cy * k);
    (i.width, i.height) = (side, side);
    camera
}

fn select(emb: &Embodiments, candidates: usize) -> v1::SelectActionRequest {
    v1::SelectActionRequest {
        initial_frame: Some(initial_frame(SIZE)),
        instruction: TASK.into(),
        checklist: None,
        robot: "franka_panda".into(),
        camera: Some(small_camera(emb)),
        candidates: (0..candidates).map(chunk).collect(),
        lambda: None,
        rule: None,
        budget_ms: 0,
        interpolate_to: 0,
        seed: 7,
        return_frames: false,
        frame_format: v1::ImageFormat::Unspecified as i32,
    }
}

fn rollouts(emb: &Embodiments, candidates: usize) -> v1::GenerateRolloutsRequest {
    v1::GenerateRolloutsRequest {
        initial_frame: Some(initial_frame(SIZE)),
        instruction: TASK.into(),
        robot: "franka_panda".into(),
        camera: Some(small_camera(emb)),
        candidates: (0..candidates).map(chunk).collect(),
        seed: 7,
        frame_format: v1::ImageFormat::RawRgb8 as i32,
        sampling_steps: 0,
    }
}

fn video(frames: usize, side: u32) -> v1::Video {
    v1::Video {
        frames: (0..frames).map(|_| initial_frame(side)).collect(),
        fps: 4.0,
    }
}

fn score(videos: Vec<v1::Video>) -> v1::ScoreRolloutsRequest {
    v1::ScoreRolloutsRequest {
        videos,
        instruction: TASK.into(),
        checklist: None,
        lambda: None,
        tau_succ: None,
    }
}

fn render(emb: &Embodiments) -> v1::RenderActionVideoRequest {
    v1::RenderActionVideoRequest {
        robot: "franka_panda".into(),
        camera: Some(small_camera(emb)),
        actions: Some(chunk(0)),
        frame_format: v1::ImageFormat::RawRgb8 as i32,
        overlay_background: None,
    }
}

fn policy(name: &str, est: f64, reference: f64) -> v1::PolicyOutcomes {
    v1::PolicyOutcomes {
        name: name.into(),
        estimated_success_rate: est,
        reference_success_rate: reference,
        estimated_outcomes: vec![],
        reference_outcomes: vec![],
    }
}

fn rank(policies: Vec<v1::PolicyOutcomes>) -> v1::RankPoliciesRequest {
    v1::RankPoliciesRequest {
        policies,
        bootstrap: None,
    }
}

fn inline_suite(episodes: &str) -> v1::StartEvaluationRequest {
    v1::StartEvaluationRequest {
        suite: Some(v1::start_evaluation_request::Suite::SuiteToml(format!(
            "name = \"probe\"\nrobot = \"franka_panda\"\nconditions = 2\nseed = 1\n\
             [[policies]]\nname = \"a\"\nepisodes = \"{episodes}\"\n\
             [[policies]]\nname = \"b\"\nepisodes = \"{episodes}\"\n"
        ))),
        resume_run_id: String::new(),
    }
}

fn toml_suite(text: &str) -> v1::StartEvaluationRequest {
    v1::StartEvaluationRequest {
        suite: Some(v1::start_evaluation_request::Suite::SuiteToml(text.into())),
        resume_run_id: String::new(),
    }
}

/// One call of the sweep.
enum Call {
    Select(Box<v1::SelectActionRequest>),
    Rollouts(Box<v1::GenerateRolloutsRequest>),
    Score(v1::ScoreRolloutsRequest),
    Render(Box<v1::RenderActionVideoRequest>),
    Describe(String),
    List,
    Rank(v1::RankPoliciesRequest),
    Start(v1::StartEvaluationRequest),
    Get(String),
    Watch(String),
    Cancel(String),
}

async fn run_call(c: &mut Clients, call: Call) -> Result<(), tonic::Status> {
    match call {
        Call::Select(r) => c.select.select_action(*r).await.map(drop),
        Call::Rollouts(r) => {
            let mut stream = c.rollouts.generate_rollouts(*r).await?.into_inner();
            while let Some(item) = stream.next().await {
                item?;
            }
            Ok(())
        }
        Call::Score(r) => c.evaluator.score_rollouts(r).await.map(drop),
        Call::Render(r) => c.embodiments.render_action_video(*r).await.map(drop),
        Call::Describe(robot) => c
            .embodiments
            .describe_robot(v1::DescribeRobotRequest { robot })
            .await
            .map(drop),
        Call::List => c
            .embodiments
            .list_robots(v1::ListRobotsRequest {})
            .await
            .map(drop),
        Call::Rank(r) => c.evaluation.rank_policies(r).await.map(drop),
        Call::Start(r) => c.evaluation.start_evaluation(r).await.map(drop),
        Call::Get(run_id) => c
            .evaluation
            .get_evaluation(v1::GetEvaluationRequest { run_id })
            .await
            .map(drop),
        Call::Watch(run_id) => {
            let mut stream = c
                .evaluation
                .watch_evaluation(v1::WatchEvaluationRequest { run_id })
                .await?
                .into_inner();
            while let Some(item) = stream.next().await {
                item?;
            }
            Ok(())
        }
        Call::Cancel(run_id) => c
            .evaluation
            .cancel_evaluation(v1::CancelEvaluationRequest { run_id })
            .await
            .map(drop),
    }
}

/// What a case must end with: OK, or `code` with a message containing every word.
struct Expect {
    code: Code,
    words: &'static [&'static str],
}

const OK: Expect = Expect {
    code: Code::Ok,
    words: &[],
};

fn invalid(words: &'static [&'static str]) -> Expect {
    Expect {
        code: Code::InvalidArgument,
        words,
    }
}

fn status(code: Code, words: &'static [&'static str]) -> Expect {
    Expect { code, words }
}

struct Case {
    name: &'static str,
    call: Call,
    expect: Expect,
}

fn case(name: &'static str, call: Call, expect: Expect) -> Case {
    Case { name, call, expect }
}

fn sel(r: v1::SelectActionRequest) -> Call {
    Call::Select(Box::new(r))
}

fn roll(r: v1::GenerateRolloutsRequest) -> Call {
    Call::Rollouts(Box::new(r))
}

/// Every case of the sweep, in the order of `docs/probe.md`.
fn cases(emb: &Embodiments) -> Vec<Case> {
    let s = || select(emb, 2);
    let g = || rollouts(emb, 1);
    let nan_chunk = {
        let mut c = chunk(0);
        c.values[3] = f64::NAN;
        c
    };
    let zeros = v1::ActionTrajectory {
        values: vec![0.0; 8 * ROWS],
        ..chunk(0)
    };
    let ragged = v1::ActionTrajectory {
        values: vec![0.1; 8 * ROWS + 3],
        ..chunk(0)
    };
    let long = v1::ActionTrajectory {
        values: (0..100_000)
            .flat_map(|_| chunk(0).values[..8].to_vec())
            .collect(),
        ..chunk(0)
    };
    let mut nan_camera = small_camera(emb);
    nan_camera.intrinsics.as_mut().unwrap().fx = f64::NAN;
    let mut short_pose = small_camera(emb);
    short_pose.t_cam.truncate(5);
    vec![
        // Selection.SelectAction
        case("select/valid", sel(s()), OK),
        case(
            "select/no_initial_frame",
            sel(v1::SelectActionRequest {
                initial_frame: None,
                ..s()
            }),
            invalid(&["initial_frame"]),
        ),
        case(
            "select/garbage_png",
            sel(v1::SelectActionRequest {
                initial_frame: Some(v1::Image {
                    data: Some(v1::image::Data::Encoded(b"\x89PNG not really".to_vec())),
                }),
                ..s()
            }),
            invalid(&["initial_frame"]),
        ),
        case(
            "select/raw_length_mismatch",
            sel(v1::SelectActionRequest {
                initial_frame: Some(raw(SIZE, SIZE, 100)),
                ..s()
            }),
            invalid(&["initial_frame"]),
        ),
        case(
            "select/raw_zero_width",
            sel(v1::SelectActionRequest {
                initial_frame: Some(raw(0, SIZE, 0)),
                ..s()
            }),
            invalid(&["initial_frame"]),
        ),
        case(
            "select/raw_huge_claimed",
            sel(v1::SelectActionRequest {
                initial_frame: Some(raw(100_000, 100_000, 30)),
                ..s()
            }),
            invalid(&["initial_frame"]),
        ),
        case(
            "select/frame_camera_size_mismatch",
            sel(v1::SelectActionRequest {
                initial_frame: Some(initial_frame(32)),
                ..s()
            }),
            invalid(&["initial_frame"]),
        ),
        case(
            "select/instruction_too_long",
            sel(v1::SelectActionRequest {
                instruction: "x".repeat(1 << 20),
                ..s()
            }),
            invalid(&["instruction"]),
        ),
        case(
            "select/unknown_robot",
            sel(v1::SelectActionRequest {
                robot: "no_such_robot".into(),
                ..s()
            }),
            status(Code::NotFound, &["no_such_robot"]),
        ),
        case(
            "select/no_candidates",
            sel(v1::SelectActionRequest {
                candidates: vec![],
                ..s()
            }),
            invalid(&["candidates"]),
        ),
        case(
            "select/too_many_candidates",
            sel(select(emb, 1000)),
            invalid(&["candidates", "32"]),
        ),
        case(
            "select/nan_action",
            sel(v1::SelectActionRequest {
                candidates: vec![nan_chunk.clone()],
                ..s()
            }),
            invalid(&["candidates"]),
        ),
        case(
            "select/ragged_rows",
            sel(v1::SelectActionRequest {
                candidates: vec![ragged.clone()],
                ..s()
            }),
            invalid(&["candidates[0].values", "rows of 8 values"]),
        ),
        case(
            "select/joint_outside_limit",
            sel(v1::SelectActionRequest {
                candidates: vec![zeros.clone()],
                ..s()
            }),
            invalid(&["franka_panda", "panda_joint4", "clamp_to_limits"]),
        ),
        case(
            "select/chunk_too_long",
            sel(v1::SelectActionRequest {
                candidates: vec![long.clone()],
                ..s()
            }),
            invalid(&["candidates"]),
        ),
        case(
            "select/lambda_nan",
            sel(v1::SelectActionRequest {
                lambda: Some(f64::NAN),
                ..s()
            }),
            invalid(&["lambda"]),
        ),
        case(
            "select/softmax_zero_temperature",
            sel(v1::SelectActionRequest {
                rule: Some(v1::SelectionRule {
                    rule: Some(v1::selection_rule::Rule::Softmax(v1::Softmax {
                        temperature: 0.0,
                    })),
                }),
                ..s()
            }),
            invalid(&["temperature"]),
        ),
        case(
            "select/top_k_above_candidates",
            sel(v1::SelectActionRequest {
                rule: Some(v1::SelectionRule {
                    rule: Some(v1::selection_rule::Rule::TopK(v1::TopK { k: 5 })),
                }),
                ..s()
            }),
            invalid(&["k"]),
        ),
        case(
            "select/unknown_frame_format",
            sel(v1::SelectActionRequest {
                frame_format: 99,
                return_frames: true,
                ..s()
            }),
            invalid(&["frame_format"]),
        ),
        case(
            "select/camera_nan_intrinsics",
            sel(v1::SelectActionRequest {
                camera: Some(nan_camera.clone()),
                ..s()
            }),
            invalid(&["fx"]),
        ),
        case(
            "select/camera_short_pose",
            sel(v1::SelectActionRequest {
                camera: Some(short_pose.clone()),
                ..s()
            }),
            invalid(&["camera", "T_cam", "16"]),
        ),
        case(
            "select/big_camera_png",
            sel(v1::SelectActionRequest {
                camera: Some(camera_of_side(emb, 1024)),
                initial_frame: Some(png_frame(1024)),
                ..select(emb, 1)
            }),
            invalid(&["initial_frame", "64x64"]),
        ),
        case(
            "select/interpolate_to_huge",
            sel(v1::SelectActionRequest {
                interpolate_to: 1_000_000,
                ..s()
            }),
            invalid(&["interpolate_to"]),
        ),
        case(
            "select/budget_above_limit",
            sel(v1::SelectActionRequest {
                budget_ms: 10_000_000,
                ..s()
            }),
            invalid(&["budget_ms"]),
        ),
        // Rollouts.GenerateRollouts
        case("rollouts/valid", roll(g()), OK),
        case(
            "rollouts/no_initial_frame",
            roll(v1::GenerateRolloutsRequest {
                initial_frame: None,
                ..g()
            }),
            invalid(&["initial_frame"]),
        ),
        case(
            "rollouts/big_camera_png",
            roll(v1::GenerateRolloutsRequest {
                camera: Some(camera_of_side(emb, 1024)),
                initial_frame: Some(png_frame(1024)),
                ..g()
            }),
            invalid(&["initial_frame", "64x64"]),
        ),
        case(
            "select/memory_beyond_budget",
            sel(v1::SelectActionRequest {
                candidates: (0..32).map(|m| chunk_of(m, 225)).collect(),
                ..s()
            }),
            invalid(&["candidates", "memory budget", "--memory-budget"]),
        ),
        case(
            "rollouts/memory_beyond_budget",
            roll(v1::GenerateRolloutsRequest {
                candidates: (0..32).map(|m| chunk_of(m, 225)).collect(),
                ..g()
            }),
            invalid(&["candidates", "memory budget", "--memory-budget"]),
        ),
        case(
            "rollouts/sampling_steps_above_limit",
            roll(v1::GenerateRolloutsRequest {
                sampling_steps: 1_000_000,
                ..g()
            }),
            invalid(&["sampling_steps", "200"]),
        ),
        case(
            "rollouts/too_many_candidates",
            roll(rollouts(emb, 33)),
            invalid(&["candidates", "32"]),
        ),
        case(
            "rollouts/unknown_instruction",
            roll(v1::GenerateRolloutsRequest {
                instruction: "juggle three cubes".into(),
                ..g()
            }),
            invalid(&["instruction"]),
        ),
        case(
            "rollouts/nan_action",
            roll(v1::GenerateRolloutsRequest {
                candidates: vec![nan_chunk],
                ..g()
            }),
            invalid(&["candidates"]),
        ),
        case(
            "rollouts/unknown_frame_format",
            roll(v1::GenerateRolloutsRequest {
                frame_format: 42,
                ..g()
            }),
            invalid(&["frame_format"]),
        ),
        // Evaluator.ScoreRollouts
        case("score/valid", Call::Score(score(vec![video(8, 64)])), OK),
        case(
            "score/no_videos",
            Call::Score(score(vec![])),
            invalid(&["videos"]),
        ),
        case(
            "score/empty_video",
            Call::Score(score(vec![video(0, 64)])),
            invalid(&["frames"]),
        ),
        case(
            "score/frames_of_different_sizes",
            Call::Score(score(vec![v1::Video {
                frames: vec![initial_frame(64), initial_frame(32)],
                fps: 4.0,
            }])),
            invalid(&["frames"]),
        ),
        case(
            "score/too_many_frames",
            Call::Score(score(vec![video(5000, 8)])),
            invalid(&["frames"]),
        ),
        case(
            "score/too_many_videos",
            Call::Score(score((0..1000).map(|_| video(2, 8)).collect())),
            invalid(&["videos"]),
        ),
        case(
            "score/raw_huge_claimed",
            Call::Score(score(vec![v1::Video {
                frames: vec![raw(60_000, 60_000, 12)],
                fps: 4.0,
            }])),
            invalid(&["frames"]),
        ),
        case(
            "score/fps_nan",
            Call::Score(score(vec![v1::Video {
                fps: f64::NAN,
                ..video(4, 64)
            }])),
            invalid(&["fps"]),
        ),
        case(
            "score/tau_succ_above_one",
            Call::Score(v1::ScoreRolloutsRequest {
                tau_succ: Some(1.5),
                ..score(vec![video(4, 64)])
            }),
            invalid(&["tau_succ"]),
        ),
        case(
            "score/lambda_negative",
            Call::Score(v1::ScoreRolloutsRequest {
                lambda: Some(-1.0),
                ..score(vec![video(4, 64)])
            }),
            invalid(&["lambda"]),
        ),
        // Embodiments
        case("embodiments/list", Call::List, OK),
        case(
            "embodiments/describe_unknown",
            Call::Describe("no_such_robot".into()),
            status(Code::NotFound, &["no_such_robot"]),
        ),
        case(
            "embodiments/describe_name_too_long",
            Call::Describe("r".repeat(10_000)),
            invalid(&["robot", "128"]),
        ),
        case("render/valid", Call::Render(Box::new(render(emb))), OK),
        case(
            "render/no_actions",
            Call::Render(Box::new(v1::RenderActionVideoRequest {
                actions: None,
                ..render(emb)
            })),
            invalid(&["actions"]),
        ),
        case(
            "render/huge_camera",
            Call::Render(Box::new(v1::RenderActionVideoRequest {
                camera: Some(camera_of_side(emb, 60_000)),
                ..render(emb)
            })),
            invalid(&["camera"]),
        ),
        case(
            "render/joint_outside_limit",
            Call::Render(Box::new(v1::RenderActionVideoRequest {
                actions: Some(zeros),
                ..render(emb)
            })),
            invalid(&["panda_joint4", "clamp_to_limits"]),
        ),
        case(
            "render/long_chunk",
            Call::Render(Box::new(v1::RenderActionVideoRequest {
                actions: Some(long),
                ..render(emb)
            })),
            invalid(&["actions"]),
        ),
        // Evaluation
        case(
            "rank/valid",
            Call::Rank(rank(vec![
                policy("a", 0.2, 0.3),
                policy("b", 0.5, 0.4),
                policy("c", 0.9, 0.8),
            ])),
            OK,
        ),
        case(
            "rank/one_policy",
            Call::Rank(rank(vec![policy("a", 0.2, 0.3)])),
            invalid(&["policies"]),
        ),
        case(
            "rank/rate_above_one",
            Call::Rank(rank(vec![policy("a", 1.2, 0.3), policy("b", 0.5, 0.4)])),
            invalid(&["estimated_success_rate"]),
        ),
        case(
            "rank/rate_nan",
            Call::Rank(rank(vec![
                policy("a", f64::NAN, 0.3),
                policy("b", 0.5, 0.4),
            ])),
            invalid(&["estimated_success_rate"]),
        ),
        case(
            "rank/duplicate_names",
            Call::Rank(rank(vec![policy("a", 0.2, 0.3), policy("a", 0.5, 0.4)])),
            invalid(&["name"]),
        ),
        case(
            "rank/bootstrap_resamples_above_limit",
            Call::Rank(v1::RankPoliciesRequest {
                bootstrap: Some(v1::BootstrapOptions {
                    resamples: 1_000_000_000,
                    confidence: 0.95,
                    seed: 1,
                }),
                ..rank(vec![policy("a", 0.2, 0.3), policy("b", 0.5, 0.4)])
            }),
            invalid(&["resamples"]),
        ),
        case(
            "rank/confidence_above_one",
            Call::Rank(v1::RankPoliciesRequest {
                bootstrap: Some(v1::BootstrapOptions {
                    resamples: 100,
                    confidence: 1.5,
                    seed: 1,
                }),
                ..rank(vec![policy("a", 0.2, 0.3), policy("b", 0.5, 0.4)])
            }),
            invalid(&["confidence"]),
        ),
        case(
            "start/malformed_toml",
            Call::Start(toml_suite("name = [unclosed")),
            invalid(&["suite"]),
        ),
        case(
            "start/no_suite",
            Call::Start(v1::StartEvaluationRequest {
                suite: None,
                resume_run_id: String::new(),
            }),
            invalid(&["suite"]),
        ),
        case(
            "start/unknown_suite_name",
            Call::Start(v1::StartEvaluationRequest {
                suite: Some(v1::start_evaluation_request::Suite::SuiteName(
                    "no_such_suite".into(),
                )),
                resume_run_id: String::new(),
            }),
            status(Code::NotFound, &["no_such_suite"]),
        ),
        case(
            "start/suite_name_with_path",
            Call::Start(v1::StartEvaluationRequest {
                suite: Some(v1::start_evaluation_request::Suite::SuiteName(
                    "../../etc/passwd".into(),
                )),
                resume_run_id: String::new(),
            }),
            invalid(&["suite_name"]),
        ),
        case(
            "start/absolute_path_existing",
            Call::Start(inline_suite("/etc")),
            invalid(&["suite root"]),
        ),
        case(
            "start/absolute_path_missing",
            Call::Start(inline_suite("/no/such/folder")),
            invalid(&["suite root"]),
        ),
        case(
            "start/dotdot_existing",
            Call::Start(inline_suite("../data")),
            invalid(&["suite root"]),
        ),
        case(
            "start/dotdot_missing",
            Call::Start(inline_suite("../../no/such/folder")),
            invalid(&["suite root"]),
        ),
        case(
            "start/unknown_resume_run",
            Call::Start(v1::StartEvaluationRequest {
                resume_run_id: "run-does-not-exist".into(),
                ..inline_suite("runs_here")
            }),
            status(Code::NotFound, &["run-does-not-exist"]),
        ),
        case(
            "get/unknown_run",
            Call::Get("run-does-not-exist".into()),
            status(Code::NotFound, &["run-does-not-exist"]),
        ),
        case(
            "get/empty_run_id",
            Call::Get(String::new()),
            invalid(&["run_id"]),
        ),
        case(
            "watch/unknown_run",
            Call::Watch("run-does-not-exist".into()),
            status(Code::NotFound, &["run-does-not-exist"]),
        ),
        case(
            "cancel/unknown_run",
            Call::Cancel("run-does-not-exist".into()),
            status(Code::NotFound, &["run-does-not-exist"]),
        ),
        case(
            "get/run_id_too_long",
            Call::Get("r".repeat(100_000)),
            invalid(&["run_id"]),
        ),
        // The transport's own limit.
        case(
            "transport/message_above_limit",
            Call::Score(score(vec![v1::Video {
                frames: vec![raw(4096, 4096, 80 << 20)],
                fps: 4.0,
            }])),
            status(Code::OutOfRange, &["message"]),
        ),
    ]
}

/// The outcome of one case, for the printed record.
struct Outcome {
    name: &'static str,
    code: Code,
    message: String,
    elapsed: Duration,
    peak_rss: u64,
    failure: Option<String>,
}

fn check(expect: &Expect, result: &Result<(), tonic::Status>) -> Option<String> {
    let (code, message) = match result {
        Ok(()) => (Code::Ok, String::new()),
        Err(s) => (s.code(), s.message().to_string()),
    };
    if code != expect.code {
        return Some(format!(
            "expected {:?}, got {code:?}: {message}",
            expect.code
        ));
    }
    let missing: Vec<_> = expect
        .words
        .iter()
        .filter(|w| !message.contains(*w))
        .collect();
    (!missing.is_empty()).then(|| format!("message lacks {missing:?}: {message}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_client_sweep_against_a_real_server_process() {
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let mut server = ProbeServer::start();
    let watch = MemoryWatch::start(server.pid);
    let mut clients = Clients::connect(&server.addr).await;
    // Warm the models once, so the idle resident size includes them.
    run_call(&mut clients, sel(select(&emb, 2)))
        .await
        .expect("a valid SelectAction");
    let idle = proc_status_bytes(server.pid, "VmRSS:").unwrap();
    let bound = idle + BUDGET_BYTES + UNBUDGETED_MARGIN_BYTES;

    let mut outcomes = Vec::new();
    for Case { name, call, expect } in cases(&emb) {
        watch.reset();
        let start = Instant::now();
        let result = run_call(&mut clients, call).await;
        let elapsed = start.elapsed();
        let failure = check(&expect, &result);
        let (code, message) = match &result {
            Ok(()) => (Code::Ok, String::new()),
            Err(s) => (s.code(), s.message().to_string()),
        };
        assert!(server.alive(), "the server died on {name}");
        outcomes.push(Outcome {
            name,
            code,
            message,
            elapsed,
            peak_rss: watch.peak(),
            failure,
        });
    }

    // The record: one line per case (name, code, time, peak memory, message).
    for o in &outcomes {
        println!(
            "{:<40} {:<18} {:>8.1} ms {:>8.1} MiB  {}",
            o.name,
            format!("{:?}", o.code),
            o.elapsed.as_secs_f64() * 1e3,
            mib(o.peak_rss),
            o.message.chars().take(160).collect::<String>()
        );
    }
    let failures: Vec<String> = outcomes
        .iter()
        .filter_map(|o| o.failure.as_ref().map(|f| format!("{}: {f}", o.name)))
        .collect();
    assert!(
        !outcomes
            .iter()
            .any(|o| matches!(o.code, Code::Internal | Code::Unknown)),
        "no case may end INTERNAL or UNKNOWN"
    );
    let hwm = proc_status_bytes(server.pid, "VmHWM:").unwrap();
    println!(
        "idle {:.1} MiB, peak {:.1} MiB, bound {:.1} MiB",
        mib(idle),
        mib(hwm),
        mib(bound)
    );
    assert!(
        failures.is_empty(),
        "{} cases failed:\n{}",
        failures.len(),
        failures.join("\n")
    );
    assert!(
        hwm <= bound,
        "peak {} MiB above the bound {} MiB",
        mib(hwm),
        mib(bound)
    );
    // Still serving after the sweep.
    run_call(&mut clients, Call::List).await.unwrap();
    drop(watch);
}

/// Anytime budgets (issue: `budget_ms = 1` answered after 2.1 s): for M up to the limit, the
/// answer comes by the budget plus the server's margin (plus [`ANYTIME_SLACK`] for the trip),
/// with the finished candidates counted, or DEADLINE_EXCEEDED naming the budget when none
/// finished. Prints the latencies measured.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn anytime_budgets_are_honoured_by_a_real_server_process() {
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let server = ProbeServer::start();
    let mut clients = Clients::connect(&server.addr).await;
    run_call(&mut clients, sel(select(&emb, 2)))
        .await
        .expect("a valid SelectAction");
    let margin = pelican_engine::imagination::BUDGET_MARGIN;
    let mut late = Vec::new();
    for m in [1usize, 10, 32] {
        for budget_ms in [1u32, 50, 200, 1000, 4000] {
            let request = v1::SelectActionRequest {
                budget_ms,
                // Long enough that the short budgets end before any candidate finishes.
                candidates: (0..m).map(|i| chunk_of(i, 17)).collect(),
                // Each call its own seed: a repeated request would be answered from the cache.
                seed: 1000 * m as u64 + u64::from(budget_ms),
                ..select(&emb, m)
            };
            let start = Instant::now();
            let result = clients.select.select_action(request).await;
            let elapsed = start.elapsed();
            let outcome = match &result {
                Ok(r) => {
                    let r = r.get_ref();
                    assert!(
                        (1..=m as u32).contains(&r.finished_candidates),
                        "M = {m}, budget {budget_ms} ms: {} finished",
                        r.finished_candidates
                    );
                    assert!(r.candidates[r.chosen_index as usize].finished);
                    format!("OK, {} of {m} finished", r.finished_candidates)
                }
                Err(s) => {
                    assert_eq!(s.code(), Code::DeadlineExceeded, "{s:?}");
                    assert!(s.message().contains("budget_ms"), "{s:?}");
                    "DEADLINE_EXCEEDED, none finished".to_string()
                }
            };
            println!(
                "M = {m:>2}, budget_ms = {budget_ms:>4}: answered in {:>7.1} ms ({outcome})",
                elapsed.as_secs_f64() * 1e3
            );
            let allowed = Duration::from_millis(u64::from(budget_ms)) + margin + ANYTIME_SLACK;
            if elapsed > allowed {
                late.push(format!("M = {m}, budget {budget_ms} ms: {elapsed:?}"));
            }
        }
    }
    assert!(
        late.is_empty(),
        "answers later than budget + margin: {late:?}"
    );
}

/// Concurrent requests that each fit the memory budget but not together: some are admitted,
/// the rest refused RESOURCE_EXHAUSTED with a retry hint, and the process's peak memory stays
/// within the budget's bound.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_big_requests_are_admitted_against_the_memory_budget() {
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let server = ProbeServer::start();
    let clients = Clients::connect(&server.addr).await;
    let mut warm = Clients::connect(&server.addr).await;
    run_call(&mut warm, sel(select(&emb, 2))).await.unwrap();
    let idle = proc_status_bytes(server.pid, "VmRSS:").unwrap();
    // 32 candidates x 17 frames of 64x64: about 156 MB each by the pixel model's memory
    // model, so one fits the 256 MiB budget at a time.
    let request = v1::GenerateRolloutsRequest {
        candidates: (0..32).map(|m| chunk_of(m, 17)).collect(),
        ..rollouts(&emb, 1)
    };
    let calls: Vec<_> = (0..4)
        .map(|_| {
            let mut client = clients.rollouts.clone();
            let request = request.clone();
            tokio::spawn(async move {
                let mut stream = client.generate_rollouts(request).await?.into_inner();
                let mut n = 0;
                while let Some(item) = stream.next().await {
                    item?;
                    n += 1;
                }
                Ok::<usize, tonic::Status>(n)
            })
        })
        .collect();
    let (mut ok, mut refused) = (0, 0);
    for call in calls {
        match call.await.unwrap() {
            Ok(n) => {
                assert_eq!(n, 32);
                ok += 1;
            }
            Err(s) => {
                assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}");
                assert!(s.message().contains("memory"), "{s:?}");
                assert!(s.metadata().get("retry-after").is_some(), "{s:?}");
                refused += 1;
            }
        }
    }
    let hwm = proc_status_bytes(server.pid, "VmHWM:").unwrap();
    println!(
        "admitted {ok}, refused {refused}; idle {:.1} MiB, peak {:.1} MiB",
        mib(idle),
        mib(hwm)
    );
    assert!(ok >= 1 && refused >= 1, "admitted {ok}, refused {refused}");
    assert!(hwm <= idle + BUDGET_BYTES + UNBUDGETED_MARGIN_BYTES);
}

/// `docs/probe.md` records every case of the sweep, so the next probe starts from it.
#[test]
fn docs_probe_lists_every_case() {
    let doc = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/probe.md"),
    )
    .expect("docs/probe.md");
    let emb = Embodiments::load(&bundled_robots_dir()).unwrap();
    let missing: Vec<_> = cases(&emb)
        .into_iter()
        .map(|c| c.name)
        .filter(|name| !doc.contains(&format!("`{name}`")))
        .collect();
    assert!(missing.is_empty(), "docs/probe.md lacks {missing:?}");
}
