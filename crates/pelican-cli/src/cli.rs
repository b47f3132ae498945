//! Command-line definition.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};

#[derive(Debug, Parser)]
#[command(
    name = "pelican",
    version,
    about = "Imagination-based action selection and policy evaluation for robot learning"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Serve the gRPC API (pelican.v1) until SIGINT or SIGTERM.
    Serve(ServeArgs),
    /// Work on evaluation runs of a shared store (`--store postgres://...`): claim items under
    /// a lease, imagine and judge them with this process's models, write each result once; and
    /// serve the gRPC API on --addr (coordinators send interactive calls here with `pelican
    /// serve --workers`). SIGTERM drains: no new claims, items in flight finish.
    Worker(WorkerArgs),
    /// Ranking statistics between estimated and reference success rates of policies.
    Rank(RankArgs),
    /// Calibration of success scores against binary labels.
    Calibrate(CalibrateArgs),
    /// Forward kinematics of a URDF: every link pose in the URDF root frame.
    Fk(FkArgs),
    /// Pinhole (+ Brown-Conrady) projection of 3-D points into a camera.
    Project(ProjectArgs),
    /// Render the skeleton action video of a trajectory to PNG frames and a GIF.
    Render(RenderArgs),
    /// World-model rollouts of candidate trajectories from one frame, to PNG frames and a GIF.
    Rollout(RolloutArgs),
    /// Train models.
    #[command(subcommand)]
    Train(TrainCommand),
    /// The built-in reference world: generate episode datasets, measure policies.
    #[command(subcommand)]
    Sim(SimCommand),
    /// LeRobot datasets (v2.x, v3.0): import one through its mapping file (docs/lerobot.md).
    #[command(subcommand)]
    Lerobot(LerobotCommand),
    /// The main job on the embedded default: start the server on the demo models (or use
    /// --server), act as a policy runner against the built-in reference world, and write the
    /// policy-evaluation, action-selection and test-time-scaling tables to --out.
    Demo(DemoArgs),
    /// Policy improvement in imagination (report Sec. 4.8): a small frame-reading policy,
    /// cloned from a weak demo checkpoint, improved inside the world model by Iter-SFT and by
    /// GRPO on three rewards (terminal estimate, dense evaluator reward, the simulator's true
    /// outcome), each judged by the simulator on held-out seeds; writes reports/improve.
    Improve(ImproveArgs),
    /// World-model rollouts of a simulator episode folder's own actions, written as an episode
    /// folder of generated videos with the simulator's labels (the evaluator's LoRA data).
    Imagine(ImagineArgs),
    /// Run the Qwen3-VL evaluator directly.
    #[command(subcommand)]
    Evaluator(EvaluatorCommand),
    /// Run an evaluation suite (report Sec. 4.6): imagine every policy's trajectories on the
    /// suite's initial conditions, judge them, rank the policies, check the gates and write the
    /// report. Exit 0 when every gate passes, 1 when a gate fails, 2 on error.
    Eval(EvalArgs),
    /// Regenerate a stored evaluation run's report from the run store.
    Report(ReportArgs),
}

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Suite file (TOML; relative dataset paths resolve against its folder). Optional with
    /// --resume, which then uses the stored suite.
    #[arg(long, required_unless_present = "resume")]
    pub suite: Option<PathBuf>,
    /// Run on this server (StartEvaluation + WatchEvaluation, e.g. http://127.0.0.1:50051)
    /// instead of in-process. The suite is sent as written, so its dataset paths must be
    /// relative to the server's suite root (`pelican serve --suite-root`, default its data
    /// dir); the server refuses absolute paths and `..`.
    #[arg(long, value_name = "ADDR")]
    pub server: Option<String>,
    /// Folder of the run store (`runs.sqlite`) for in-process runs.
    #[arg(long, default_value = "data", env = "PELICAN_DATA_DIR")]
    pub data_dir: PathBuf,
    /// Report folder (report.json, report.md, report.html, manifest.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Resume this run: its stored results are kept, the rest is done.
    #[arg(long, value_name = "RUN_ID")]
    pub resume: Option<String>,
    /// World-model checkpoint folder (default: the demo models' world_model/).
    #[arg(long, conflicts_with = "server")]
    pub world_model: Option<PathBuf>,
    /// Evaluator checkpoint folder (default: the demo models' evaluator/).
    #[arg(long, conflicts_with = "server")]
    pub evaluator: Option<PathBuf>,
    /// PEFT LoRA adapter folder merged into the evaluator.
    #[arg(long, requires = "evaluator")]
    pub evaluator_adapter: Option<PathBuf>,
    /// Folder with `heads.safetensors` + `heads.json` (default: the adapter, else the model).
    #[arg(long, requires = "evaluator")]
    pub evaluator_heads: Option<PathBuf>,
    /// Demo models folder that fills every model flag not given (default: models/demo).
    #[arg(long, env = "PELICAN_MODELS", conflicts_with = "server")]
    pub models: Option<PathBuf>,
    /// Use only the model flags given.
    #[arg(long, conflicts_with = "models")]
    pub no_default_models: bool,
    /// Robot registry folder (default: ./robots, else this source tree's).
    #[arg(long, env = "PELICAN_ROBOTS")]
    pub robots: Option<PathBuf>,
    /// Items judged at once (in-process).
    #[arg(long, default_value_t = 2)]
    pub concurrency: usize,
    /// Fail the run (keeping its results) when it takes longer than this many seconds.
    #[arg(long, value_name = "SECONDS")]
    pub timeout: Option<f64>,
    /// Device and precision of the in-process model backends (with --server, the server's own
    /// `--device` / `--dtype` apply).
    #[command(flatten)]
    pub backend: BackendArgs,
}

#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// The run to report.
    pub run_id: String,
    /// Folder of the run store (`runs.sqlite`).
    #[arg(long, default_value = "data", env = "PELICAN_DATA_DIR")]
    pub data_dir: PathBuf,
    /// Report folder.
    #[arg(long)]
    pub out: PathBuf,
}

#[derive(Debug, clap::Args)]
pub struct ImagineArgs {
    /// Simulator episode folder (`pelican sim generate`).
    #[arg(long)]
    pub episodes: PathBuf,
    /// World-model checkpoint folder.
    #[arg(long)]
    pub world_model: PathBuf,
    /// Output folder: an episode folder, or with `--format lerobot` a LeRobot dataset.
    #[arg(long)]
    pub out: PathBuf,
    /// How the rollouts are written.
    #[command(flatten)]
    pub output: DatasetOutputArgs,
    /// Imagine only the first N episodes.
    #[arg(long)]
    pub limit: Option<usize>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Evaluator model folder: each imagined rollout is also scored (q, p, a, u), the scores
    /// kept in the manifest's `evaluator_scores` and, with `--format lerobot`, as the episode
    /// fields `evaluator.q`, `evaluator.p`, `evaluator.a`, `evaluator.u`.
    #[arg(long)]
    pub evaluator: Option<PathBuf>,
    /// PEFT LoRA adapter folder of --evaluator.
    #[arg(long, requires = "evaluator")]
    pub evaluator_adapter: Option<PathBuf>,
    /// Folder with `heads.safetensors` + `heads.json` of --evaluator (default: the adapter,
    /// else the model folder).
    #[arg(long, requires = "evaluator")]
    pub evaluator_heads: Option<PathBuf>,
    /// Device and precision of the model backends.
    #[command(flatten)]
    pub backend: BackendArgs,
}

#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Use a running server (e.g. http://127.0.0.1:50051) instead of starting one in-process.
    #[arg(long)]
    pub server: Option<String>,
    /// Demo models folder for the in-process server (default: models/demo).
    #[arg(long, conflicts_with = "server")]
    pub models: Option<PathBuf>,
    /// Sub-folder of the models folder served as the world model (default `world_model`, the
    /// embedded default; `world_model_dit` for the report's latent DiT kept beside it).
    #[arg(long, default_value = "world_model")]
    pub world_model: String,
    /// Folders of other `pelican demo` runs (their report.json) at the same sizes and seed,
    /// e.g. on another world-model backbone: their figures are shown beside this run's in a
    /// side-by-side section.
    #[arg(long)]
    pub compare: Vec<PathBuf>,
    /// Output folder of report.md, report.json and the rollout GIFs.
    #[arg(long, default_value = "reports/demo")]
    pub out: PathBuf,
    /// Reference-world task.
    #[arg(long, default_value = "pick_place")]
    pub task: String,
    /// Test conditions per checkpoint for policy evaluation.
    #[arg(long, default_value_t = 30)]
    pub conditions: usize,
    /// Test states for action selection.
    #[arg(long, default_value_t = 30)]
    pub states: usize,
    /// Candidates per state (M).
    #[arg(long, default_value_t = 10)]
    pub pool: usize,
    /// The report's sizes: 100 conditions per checkpoint and 100 selection states.
    #[arg(long)]
    pub full: bool,
    /// Seed of the run: picks the test conditions and selection states (seed 0: the first of
    /// the test split; each other seed its own set of 1,000 seeds on), the request seeds and
    /// the bootstrap.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Device and precision of the in-process server's model backends (with --server, the
    /// server's own `--device` / `--dtype` apply).
    #[command(flatten)]
    pub backend: BackendArgs,
}

#[derive(Debug, clap::Args)]
pub struct ImproveArgs {
    /// Demo models folder: its world model and evaluator (default: models/demo).
    #[arg(long)]
    pub models: Option<PathBuf>,
    /// Output folder of report.md, report.json, the learning curves and the policies.
    #[arg(long, default_value = "reports/improve")]
    pub out: PathBuf,
    /// The demo checkpoint the initial policy clones (the weak starting point).
    #[arg(long, default_value = "ckpt_1")]
    pub weak: String,
    /// Episodes of the weak checkpoint (train split) the initial policy is cloned from.
    #[arg(long, default_value_t = 2000)]
    pub demonstrations: usize,
    /// Gradient steps of behaviour cloning.
    #[arg(long, default_value_t = 1500)]
    pub clone_steps: usize,
    /// Start from this saved policy (e.g. an earlier run's policies/initial) instead of
    /// cloning one.
    #[arg(long)]
    pub initial: Option<PathBuf>,
    /// Improvement iterations per method.
    #[arg(long, default_value_t = 30)]
    pub iterations: usize,
    /// Start states per iteration (GRPO groups), each from its own train-split seed.
    #[arg(long, default_value_t = 8)]
    pub groups: usize,
    /// Rollouts per start state (the group size K).
    #[arg(long, default_value_t = 8)]
    pub group_size: usize,
    /// Gradient steps per iteration over the iteration's rollouts.
    #[arg(long, default_value_t = 4)]
    pub epochs: usize,
    /// Learning rate of the improvement updates.
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Let the improvement updates move the convolutional trunk too (default: only the heads
    /// and the exploration spread learn; the trunk keeps what cloning taught).
    #[arg(long)]
    pub train_trunk: bool,
    /// Validation-split episodes measured after each iteration (the learning curves).
    #[arg(long, default_value_t = 100)]
    pub curve_episodes: usize,
    /// Held-out test-split episodes of the final comparison.
    #[arg(long, default_value_t = 500)]
    pub test_episodes: usize,
    /// Methods to run (default: all): iter_sft, grpo_terminal, grpo_dense, grpo_oracle.
    #[arg(long, value_delimiter = ',')]
    pub methods: Vec<String>,
    /// Seed of the run: start states, exploration noise, initial weights, bootstrap.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub backend: BackendArgs,
}

#[derive(Debug, Subcommand)]
pub enum SimCommand {
    /// Write an episode dataset (the format of `pelican_data::episodes`) of a reference-world task.
    Generate(SimGenerateArgs),
    /// True success rate of every built-in policy on a seed split, as JSON.
    Policies(SimPoliciesArgs),
}

#[derive(Debug, clap::Args)]
pub struct SimGenerateArgs {
    /// Task: pick_place, lift, stack or bimanual_lift.
    #[arg(long, default_value = "pick_place")]
    pub task: String,
    /// Number of episodes.
    #[arg(long)]
    pub episodes: usize,
    /// Seed split: train, validation or test.
    #[arg(long, default_value = "train")]
    pub split: String,
    /// Index within the split of the first episode's seed.
    #[arg(long, default_value_t = 0)]
    pub seed_offset: u64,
    /// Output folder (must not hold a dataset yet).
    #[arg(long)]
    pub out: PathBuf,
    /// How the episodes are written.
    #[command(flatten)]
    pub output: DatasetOutputArgs,
    /// One policy (ckpt_1..ckpt_5, candidate_sampler, near_miss) or `all` (round-robin mix).
    #[arg(long, default_value = "all")]
    pub policy: String,
    /// Frame width (default: the camera's, 64).
    #[arg(long)]
    pub width: Option<u32>,
    /// Frame height (default: the camera's, 64).
    #[arg(long)]
    pub height: Option<u32>,
}

#[derive(Debug, Subcommand)]
pub enum LerobotCommand {
    /// A LeRobot dataset as an episodes-v1 folder through its mapping file: clips of 17
    /// frames for training, or with --whole-episodes one clip per episode spread over the
    /// whole episode, for an evaluation suite's `episodes` (first frame, instruction, the
    /// recorded trajectory, and the dataset's success label as the reference; a suite's
    /// `lerobot = { dir, mapping }` reads the same without the import). Seeds are the
    /// episodes' recorded `seed` field where there is one, else a hash of each clip's first
    /// frame and action, so policies share conditions only where their data does.
    Import(LerobotImportArgs),
}

#[derive(Debug, clap::Args)]
pub struct LerobotImportArgs {
    /// The LeRobot dataset folder (meta/info.json, data/, videos/).
    #[arg(long, value_name = "DIR")]
    pub lerobot: PathBuf,
    /// Its mapping TOML: a registry `robot` or a `urdf` given with the dataset, columns,
    /// joint order, units, unified slots, camera, instruction and success source.
    #[arg(long, value_name = "FILE")]
    pub mapping: PathBuf,
    /// Output episodes-v1 folder (must not hold a dataset yet).
    #[arg(long)]
    pub out: PathBuf,
    /// Frame size, WIDTHxHEIGHT (the model's input).
    #[arg(long, value_name = "WxH", default_value = "64x64", value_parser = parse_size)]
    pub size: (u32, u32),
    /// Rows between clip frames (default: the dataset's fps / 4, the reference world's rate).
    #[arg(long, conflicts_with = "whole_episodes")]
    pub stride: Option<usize>,
    /// One clip per episode over the whole episode (evaluation suites).
    #[arg(long)]
    pub whole_episodes: bool,
    /// Robot registry folder (default: robots/ here, else the bundled one).
    #[arg(long)]
    pub robots: Option<PathBuf>,
}

/// `--lerobot DIR --mapping FILE` of the training commands.
#[derive(Debug, Clone, clap::Args)]
pub struct LeRobotInputArgs {
    /// A LeRobot dataset folder (meta/info.json, data/, videos/); repeat for several. Imported
    /// once into `<out>/lerobot/lerobot-<i>/` (an episodes-v1 folder: clips of 17 frames every
    /// fps/4 rows, frames at --lerobot-size, skeleton action videos through the mapped camera)
    /// and reused by a rerun.
    #[arg(long = "lerobot", value_name = "DIR", requires = "mapping")]
    pub lerobot: Vec<PathBuf>,
    /// The mapping TOML of each --lerobot dataset (one for all, or one each, in order): a
    /// registry `robot` or a `urdf` given with the dataset, columns, joint order, units,
    /// unified slots, camera, instruction and success source.
    #[arg(long, value_name = "FILE")]
    pub mapping: Vec<PathBuf>,
    /// Frame size of imported LeRobot clips, WIDTHxHEIGHT (the model's input).
    #[arg(long, value_name = "WxH", default_value = "64x64", value_parser = parse_size)]
    pub lerobot_size: (u32, u32),
}

/// `64x64` -> (64, 64); both sides even, 8..=1024.
pub fn parse_size(text: &str) -> Result<(u32, u32), String> {
    let (w, h) = text
        .split_once('x')
        .ok_or_else(|| format!("`{text}` is not WIDTHxHEIGHT"))?;
    let side = |s: &str| -> Result<u32, String> {
        let v: u32 = s
            .trim()
            .parse()
            .map_err(|_| format!("`{s}` in `{text}` is not a whole number"))?;
        if !(8..=1024).contains(&v) || !v.is_multiple_of(2) {
            return Err(format!(
                "`{v}` in `{text}` must be even and within 8..=1024"
            ));
        }
        Ok(v)
    };
    Ok((side(w)?, side(h)?))
}

/// `--format` / `--video-codec` of the commands that write episode datasets.
#[derive(Debug, Clone, Copy, clap::Args)]
pub struct DatasetOutputArgs {
    /// `episodes`: pelican's episodes-v1 folder. `lerobot`: a LeRobot v3.0 dataset (parquet
    /// rows, MP4 videos, meta/) that lerobot's LeRobotDataset loads: columns `action` (the
    /// 28-d unified rows, slot names as element names), `observation.joints`,
    /// `next.success`, `next.done`, videos `observation.images.<camera>` and
    /// `pelican.action_video`, episode fields success/progress/valid/policy/seed
    /// (docs/lerobot.md). Written atomically: nothing is left at --out on failure.
    #[arg(long, value_enum, default_value_t = DatasetFormat::Episodes)]
    pub format: DatasetFormat,
    /// Video codec of `--format lerobot`: `h264` (libx264) or `av1` (libaom; LeRobot records
    /// AV1).
    #[arg(long, value_enum, default_value_t = VideoCodecArg::H264)]
    pub video_codec: VideoCodecArg,
}

/// Dataset formats pelican writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DatasetFormat {
    /// pelican's episodes-v1.
    Episodes,
    /// LeRobot v3.0.
    Lerobot,
}

/// Video codecs of LeRobot exports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum VideoCodecArg {
    /// H.264 (libx264).
    H264,
    /// AV1 (libaom).
    Av1,
}

#[derive(Debug, clap::Args)]
pub struct SimPoliciesArgs {
    /// Task: pick_place, lift, stack or bimanual_lift.
    #[arg(long, default_value = "pick_place")]
    pub task: String,
    /// Episodes per policy.
    #[arg(long, default_value_t = 200)]
    pub episodes: usize,
    /// Seed split.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Index within the split of the first seed.
    #[arg(long, default_value_t = 0)]
    pub seed_offset: u64,
}

#[derive(Debug, Subcommand)]
pub enum EvaluatorCommand {
    /// Final hidden states and logits for transformers-named inputs (parity checks).
    Forward(EvaluatorForwardArgs),
    /// q, p, a, u and the success decision for one video given as a folder of frames.
    Score(EvaluatorScoreArgs),
}

#[derive(Debug, clap::Args)]
pub struct EvaluatorForwardArgs {
    /// Hugging Face Qwen3-VL folder.
    #[arg(long)]
    pub model: PathBuf,
    /// PEFT LoRA adapter folder, merged before the forward pass.
    #[arg(long)]
    pub adapter: Option<PathBuf>,
    /// safetensors with `input_ids` (i64 [1,S]) and optional `pixel_values` + `image_grid_thw`,
    /// `pixel_values_videos` + `video_grid_thw`.
    #[arg(long)]
    pub inputs: PathBuf,
    /// Output safetensors: `hidden` f32 [1,S,D] and `logits` f32 [1,S,V].
    #[arg(long)]
    pub out: PathBuf,
    /// Device and precision of the model backends.
    #[command(flatten)]
    pub backend: BackendArgs,
}

#[derive(Debug, clap::Args)]
pub struct EvaluatorScoreArgs {
    /// Hugging Face Qwen3-VL folder.
    #[arg(long)]
    pub model: PathBuf,
    /// PEFT LoRA adapter folder.
    #[arg(long)]
    pub adapter: Option<PathBuf>,
    /// Folder with `heads.safetensors` + `heads.json` (default: adapter, else model folder).
    #[arg(long)]
    pub heads: Option<PathBuf>,
    /// Folder of PNG/JPEG frames, in file-name order.
    #[arg(long)]
    pub frames: PathBuf,
    /// Task instruction.
    #[arg(long)]
    pub instruction: String,
    /// JSON checklist: {"success_criteria":[..],"failure_modes":[..]}.
    #[arg(long)]
    pub checklist: Option<PathBuf>,
    /// Progress weight of the utility (default: evaluator config).
    #[arg(long)]
    pub lambda: Option<f64>,
    /// Success threshold on q (default: evaluator config).
    #[arg(long)]
    pub tau_succ: Option<f64>,
    /// Device and precision of the model backends.
    #[command(flatten)]
    pub backend: BackendArgs,
}

#[derive(Debug, clap::Args)]
#[command(args_override_self = true)]
pub struct ServeArgs {
    /// TOML file of serve settings; its keys are these flags' long names (`addr`,
    /// `world_model`, `no_default_models = true`, ...); flags given here override it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:50051", env = "PELICAN_ADDR")]
    pub addr: SocketAddr,
    /// Address of the Prometheus metrics endpoint (HTTP); omitted = no metrics endpoint.
    #[arg(long, env = "PELICAN_METRICS_ADDR")]
    pub metrics_addr: Option<SocketAddr>,
    /// Largest gRPC message accepted or sent, in bytes.
    #[arg(long, default_value_t = pelican_server::config::DEFAULT_MAX_MESSAGE_BYTES)]
    pub max_message_bytes: usize,
    /// Log format on stderr.
    #[arg(long, value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
    /// Evaluator checkpoint: a Hugging Face Qwen3-VL folder (with `heads.*` unless given
    /// elsewhere, and an optional `evaluator.json`).
    #[arg(long)]
    pub evaluator: Option<PathBuf>,
    /// PEFT LoRA adapter folder merged into the evaluator at load time.
    #[arg(long, requires = "evaluator")]
    pub evaluator_adapter: Option<PathBuf>,
    /// Folder with `heads.safetensors` + `heads.json` (default: the adapter folder, else the
    /// model folder).
    #[arg(long, requires = "evaluator")]
    pub evaluator_heads: Option<PathBuf>,
    /// Most ScoreRollouts requests admitted at once; more get RESOURCE_EXHAUSTED.
    #[arg(long, default_value_t = 32)]
    pub evaluator_queue: usize,
    /// Most videos per evaluator forward batch.
    #[arg(long, default_value_t = 8)]
    pub evaluator_batch: usize,
    /// File of bearer tokens (one per line, `#` comments) every call except health checks must
    /// present as `authorization: Bearer <token>`; more come from `PELICAN_AUTH_TOKENS`
    /// (comma-separated). None configured = no authentication.
    #[arg(long)]
    pub auth_tokens_file: Option<PathBuf>,
    /// Serve TLS with this PEM certificate chain (leaf first); needs --tls-key.
    #[arg(long, value_name = "FILE", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of the --tls-cert leaf (PKCS#8, PKCS#1 or SEC1).
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// PEM CA certificates of client certificates: with it, every client must present a
    /// certificate signed by one of them (mutual TLS).
    #[arg(long, value_name = "FILE", requires = "tls_cert")]
    pub tls_client_ca: Option<PathBuf>,
    /// Robot registry folder (one sub-folder per robot with `robot.toml` and its URDF).
    /// Default: `./robots` when it exists, else the registry of this source tree.
    #[arg(long, env = "PELICAN_ROBOTS")]
    pub robots: Option<PathBuf>,
    /// World-model checkpoint folder (config.json, safetensors, tasks.json and a tokenizer/
    /// sub-folder); serves Rollouts.
    #[arg(long)]
    pub world_model: Option<PathBuf>,
    /// Most GenerateRollouts requests admitted (queued or running); more get
    /// RESOURCE_EXHAUSTED.
    #[arg(long, default_value_t = 8)]
    pub world_model_queue: usize,
    /// Most candidates per world-model network batch.
    #[arg(long, default_value_t = 8)]
    pub world_model_batch: usize,
    /// Memory all rollout requests may hold together (e.g. `6GiB`, `512MiB`; default: a
    /// quarter of this machine's memory). Each request's working memory is computed from its
    /// shapes (candidates x frames x camera pixels) before any work: one that can never fit
    /// gets INVALID_ARGUMENT naming the fields and this budget, one that does not fit now
    /// RESOURCE_EXHAUSTED with a retry hint.
    #[arg(long, env = "PELICAN_MEMORY_BUDGET", value_parser = pelican_engine::memory::parse_size)]
    pub memory_budget: Option<u64>,
    /// Device and precision of the model backends.
    #[command(flatten)]
    pub backend: BackendArgs,
    /// Folder of the embedded default models (`world_model/`, `evaluator/`, optional
    /// `evaluator_lora/`), loaded for every model flag not given. Default: `./models/demo` when
    /// it exists, else the demo models of this source tree.
    #[arg(long, env = "PELICAN_MODELS")]
    pub models: Option<PathBuf>,
    /// Load no default models: only what --evaluator / --world-model name.
    #[arg(long, conflicts_with = "models")]
    pub no_default_models: bool,
    /// Folder of the evaluation-run store (`runs.sqlite`, created on the first run).
    #[arg(long, default_value = "data", env = "PELICAN_DATA_DIR")]
    pub data_dir: PathBuf,
    /// Folder of named evaluation suites (`NAME.toml`, StartEvaluation's suite_name); their
    /// dataset paths resolve relative to the suite file.
    #[arg(long, default_value = "eval_suites")]
    pub suites: PathBuf,
    /// The one folder inline suites (StartEvaluation's suite_toml) may name datasets under:
    /// their `episodes` paths must be relative to it and stay inside it (absolute paths, `..`
    /// and symlinks out of it are refused with INVALID_ARGUMENT, one message whether or not
    /// the path exists). Default: --data-dir.
    #[arg(long, value_name = "DIR", env = "PELICAN_SUITE_ROOT")]
    pub suite_root: Option<PathBuf>,
    /// Where evaluation runs are stored. `postgres://USER[:PASSWORD]@HOST:PORT/DB`: a
    /// PostgreSQL database shared by several `pelican serve` coordinators and `pelican worker`
    /// processes; runs started here become work items that workers claim, and any coordinator
    /// answers GetEvaluation / WatchEvaluation / CancelEvaluation for any run (the schema is
    /// created or migrated on connect; a newer one is refused). `sqlite:DIR`, or not given:
    /// `--data-dir`'s `runs.sqlite`, runs executed in this process.
    #[arg(long, value_name = "URL", env = "PELICAN_STORE")]
    pub store: Option<String>,
    /// Send SelectAction and GenerateRollouts to these workers (`HOST:PORT,...`, each a `pelican
    /// worker --addr`) instead of this process's models: each call goes whole to one worker,
    /// chosen by power-of-two-choices on requests in flight; a worker leaves the rotation while
    /// its health check fails and returns when it passes; a call whose worker dies is sent once
    /// more to another. The client's deadline and cancellation reach the worker.
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "ADDR,...",
        env = "PELICAN_WORKERS"
    )]
    pub workers: Vec<String>,
    /// Imagination sessions (Imagination.Session) open at once on this server; one more gets
    /// RESOURCE_EXHAUSTED naming this limit.
    #[arg(long, default_value_t = pelican_engine::session::DEFAULT_MAX_OPEN as u64,
          value_parser = clap::value_parser!(u64).range(1..=65_536))]
    pub max_sessions: u64,
    /// Action chunks one imagination session may send; one more gets INVALID_ARGUMENT.
    #[arg(long, default_value_t = pelican_engine::session::DEFAULT_MAX_CHUNKS as u64,
          value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub session_max_chunks: u64,
    /// Frames one imagination session may reach, its first frame included (2 up to the
    /// evaluator's clip limit); a chunk that would pass it gets INVALID_ARGUMENT. Each session's
    /// working memory for this many frames is admitted against --memory-budget when it opens.
    #[arg(long, default_value_t = pelican_engine::session::MAX_SESSION_FRAMES as u64,
          value_parser = clap::value_parser!(u64)
              .range(2..=pelican_engine::session::MAX_SESSION_FRAMES as u64))]
    pub session_max_frames: u64,
    /// Longest wait for a session client's next message (e.g. `60s`); a session idle longer is
    /// closed with DEADLINE_EXCEEDED and its memory freed.
    #[arg(long, default_value = "60s", value_parser = parse_duration)]
    pub session_idle: std::time::Duration,
}

#[derive(Debug, clap::Args)]
pub struct WorkerArgs {
    /// The serve flags: models (--world-model, --evaluator, --models, ...), --device/--dtype,
    /// --robots, --addr of the gRPC API this worker serves, and --store, which a worker needs
    /// (postgres://...).
    #[command(flatten)]
    pub serve: ServeArgs,
    /// This worker's name in claims and results (default: host name and process id).
    #[arg(long, value_name = "NAME")]
    pub worker_id: Option<String>,
    /// Lease of a claimed item (e.g. `30s`, `500ms`): the worker renews it every third of it
    /// while it works; a worker that stops (killed, paused) loses its items to others once it
    /// expires. Longer than the longest stall a worker may have, shorter than the time you
    /// accept an item to wait after its worker died.
    #[arg(long, default_value = "30s", value_parser = parse_duration)]
    pub lease: std::time::Duration,
    /// Items judged at once.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u16).range(1..=64))]
    pub concurrency: u16,
    /// Wait between claims when there was nothing to claim.
    #[arg(long, default_value = "500ms", value_parser = parse_duration)]
    pub poll_interval: std::time::Duration,
    /// On SIGTERM, how long items in flight may take to finish before they are released.
    #[arg(long, default_value = "60s", value_parser = parse_duration)]
    pub drain_timeout: std::time::Duration,
}

/// `30s`, `500ms`, `2m`, `1h 5m` (humantime), or plain seconds (`2.5`).
pub fn parse_duration(text: &str) -> Result<std::time::Duration, String> {
    if let Ok(seconds) = text.trim().parse::<f64>() {
        if seconds.is_finite() && seconds > 0.0 {
            return Ok(std::time::Duration::from_secs_f64(seconds));
        }
        return Err(format!(
            "`{text}` must be a positive, finite number of seconds"
        ));
    }
    let duration = humantime::parse_duration(text.trim())
        .map_err(|e| format!("`{text}` is not a duration like 30s or 500ms: {e}"))?;
    if duration.is_zero() {
        return Err(format!("`{text}` must be longer than zero"));
    }
    Ok(duration)
}

/// `--device` / `--dtype`, one definition for every command that builds a model backend
/// (docs/ARCHITECTURE.md, "Backends"). Unset, a training config's `device` / `dtype` keys
/// apply, else `cpu` / `f32`.
#[derive(Debug, Clone, Copy, Default, clap::Args)]
pub struct BackendArgs {
    /// Device of the model backends: `cpu`, `cuda:N` or `metal` (the last two in a build with
    /// the `cuda` or `metal` feature). Default `cpu`.
    #[arg(long, value_name = "DEVICE", env = "PELICAN_DEVICE")]
    pub device: Option<pelican_engine::backend::DeviceSpec>,
    /// Precision of the model backends: `f32`, `bf16` or `f16` (the models run `f32`; the
    /// others are refused with the reason). Default `f32`.
    #[arg(long, value_name = "DTYPE", env = "PELICAN_DTYPE")]
    pub dtype: Option<pelican_engine::backend::DTypeSpec>,
}

impl BackendArgs {
    /// The flags (or their environment variables) over `file`'s keys, over `cpu` / `f32`.
    pub fn over(&self, file: &BackendArgs) -> pelican_engine::backend::BackendConfig {
        pelican_engine::backend::BackendConfig {
            device: self.device.or(file.device).unwrap_or_default(),
            dtype: self.dtype.or(file.dtype).unwrap_or_default(),
        }
    }

    /// The flags (or their environment variables), else `cpu` / `f32`.
    pub fn config(&self) -> pelican_engine::backend::BackendConfig {
        self.over(&BackendArgs::default())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LogFormat {
    Text,
    Json,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OutputFormat {
    Json,
    Table,
}

#[derive(Debug, clap::Args)]
pub struct RankArgs {
    /// Estimated success rates: a JSON array in policy order, or
    /// {"policies":[{"name":..,"success_rate":..}]}.
    #[arg(long)]
    pub estimate: PathBuf,
    /// Reference success rates, same shapes as --estimate.
    #[arg(long)]
    pub reference: PathBuf,
    /// Per-condition outcomes for paired-bootstrap intervals: a JSON array (policies) of arrays
    /// (conditions) of estimated outcomes in [0, 1], or {"estimate":[[..]],"reference":[[..]]}.
    #[arg(long)]
    pub outcomes: Option<PathBuf>,
    /// Bootstrap resamples.
    #[arg(long, default_value_t = 2000)]
    pub resamples: u32,
    /// Confidence level of the intervals.
    #[arg(long, default_value_t = 0.95)]
    pub confidence: f64,
    /// Bootstrap seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, value_enum, default_value_t = OutputFormat::Table)]
    pub format: OutputFormat,
}

#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Binary labels: a JSON array of true/false or 0/1.
    #[arg(long)]
    pub labels: PathBuf,
    /// Scores in [0, 1] (e.g. the evaluator's q): a JSON array, same length as --labels.
    #[arg(long)]
    pub scores: PathBuf,
    /// Decision threshold for accuracy, balanced accuracy and F1.
    #[arg(long, default_value_t = 0.5)]
    pub threshold: f64,
    #[arg(long, value_enum, default_value_t = OutputFormat::Table)]
    pub format: OutputFormat,
}

#[derive(Debug, clap::Args)]
pub struct FkArgs {
    /// URDF file (mesh references are ignored).
    #[arg(long)]
    pub urdf: PathBuf,
    /// JSON object: actuated joint name -> value (rad or m).
    #[arg(long)]
    pub joints: PathBuf,
    /// Clamp values outside the joint limits instead of rejecting them.
    #[arg(long)]
    pub clamp: bool,
    #[arg(long, value_enum, default_value_t = OutputFormat::Json)]
    pub format: OutputFormat,
}

#[derive(Debug, clap::Args)]
pub struct ProjectArgs {
    /// JSON camera: {"fx","fy","cx","cy","width","height","T_cam":[16 row-major],
    /// "distortion":[k1,k2,p1,p2,k3]?}.
    #[arg(long)]
    pub camera: PathBuf,
    /// JSON list of [x, y, z] points in the reference frame.
    #[arg(long)]
    pub points: PathBuf,
    #[arg(long, value_enum, default_value_t = OutputFormat::Json)]
    pub format: OutputFormat,
}

#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// Registry name of the robot.
    #[arg(long)]
    pub robot: String,
    /// JSON camera file, or the name of one of the robot's registry cameras.
    #[arg(long)]
    pub camera: String,
    /// JSON list of rows: 28 values (unified layout) or the robot's actuated joint count
    /// (URDF joint order).
    #[arg(long)]
    pub actions: PathBuf,
    /// Output folder for frame_NNNN.png and action_video.gif.
    #[arg(long)]
    pub out: PathBuf,
    /// Robot registry folder (default: ./robots, else this source tree's).
    #[arg(long, env = "PELICAN_ROBOTS")]
    pub robots: Option<PathBuf>,
    /// Frames per second of the GIF.
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// Clamp values outside the joint limits instead of rejecting them.
    #[arg(long)]
    pub clamp: bool,
}

#[derive(Debug, clap::Args)]
pub struct RolloutArgs {
    /// World-model checkpoint folder (config.json, safetensors, tasks.json, tokenizer/).
    #[arg(long)]
    pub model: PathBuf,
    /// The initial frame x_0 (PNG or JPEG), of the camera's size.
    #[arg(long)]
    pub frame: PathBuf,
    /// Task instruction: one of the checkpoint's `tasks.json` entries.
    #[arg(long)]
    pub instruction: String,
    /// Registry name of the robot.
    #[arg(long)]
    pub robot: String,
    /// JSON camera file, or the name of one of the robot's registry cameras.
    #[arg(long)]
    pub camera: String,
    /// JSON list of rows (one candidate) or list of candidates' lists of rows; rows of 28
    /// values are the unified layout, others the robot's URDF joint order; 1 + 4 k rows.
    #[arg(long)]
    pub actions: PathBuf,
    /// Output folder for frame_NNNN.png and rollout.gif (candidate_NN/ sub-folders when there
    /// are several candidates).
    #[arg(long)]
    pub out: PathBuf,
    /// Seed of the sampler's noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// 0: the causal student; otherwise Euler steps of the bidirectional model.
    #[arg(long, default_value_t = 0)]
    pub sampling_steps: u32,
    /// Robot registry folder (default: ./robots, else this source tree's).
    #[arg(long, env = "PELICAN_ROBOTS")]
    pub robots: Option<PathBuf>,
    /// Frames per second of the GIF.
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// Device and precision of the model backends.
    #[command(flatten)]
    pub backend: BackendArgs,
}

#[derive(Debug, Subcommand)]
pub enum TrainCommand {
    /// The world-model recipe (flow matching, teacher forcing, 4-step distillation) on
    /// pre-encoded latent clips; rerunning the same command resumes.
    WorldModel(TrainWorldModelArgs),
    /// The Qwen3-VL evaluator (report Sec. 4.1): stage full trains a small Qwen3-VL and its
    /// q / p / a heads from scratch on episode folders and writes a model folder; stage lora
    /// trains a PEFT LoRA adapter + heads on a frozen --base. Rerunning the same command
    /// resumes; a JSON summary with validation metrics is printed at the end.
    Evaluator(TrainEvaluatorArgs),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EvaluatorStageArg {
    /// Base model and heads from scratch (writes a servable model folder).
    Full,
    /// PEFT LoRA adapter + heads on a frozen --base (writes an adapter folder).
    Lora,
}

#[derive(Debug, clap::Args)]
pub struct TrainEvaluatorArgs {
    /// Episode folders (`pelican sim generate`, `pelican imagine`); repeat for
    /// several tasks.
    #[arg(long, required_unless_present = "lerobot")]
    pub data: Vec<PathBuf>,
    /// LeRobot datasets (v2.x or v3.0) to train on beside --data, each cut into clips and
    /// labelled through its --mapping (docs/lerobot.md).
    #[command(flatten)]
    pub lerobot: LeRobotInputArgs,
    /// Held-out episode folders for the final validation; without them every 10th training
    /// episode is held out.
    #[arg(long)]
    pub val_data: Vec<PathBuf>,
    /// Output folder: the model folder (stage full) or the adapter folder (stage lora), with
    /// the heads and the resumable training state.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value = "full")]
    pub stage: EvaluatorStageArg,
    /// The stage-full model folder the adapter is trained on (stage lora).
    #[arg(long, required_if_eq("stage", "lora"))]
    pub base: Option<PathBuf>,
    /// Optimisation steps (default 500 for full, 300 for lora).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Clips per step (default 8).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Peak learning rate (default 1e-3 for full, 2e-3 for lora).
    #[arg(long)]
    pub lr: Option<f64>,
    /// Seed of the initialisation, clip order and corruptions.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// JSON training settings (any fields of the trainer config, e.g. {"model": {..},
    /// "invalid_rate": 0.25}); the flags above override it. Its `device` / `dtype` keys
    /// (strings, as the flags) apply when the flags are not given.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Device and precision of the training (training runs in `f32`).
    #[command(flatten)]
    pub backend: BackendArgs,
}

#[derive(Debug, clap::Args)]
pub struct TrainWorldModelArgs {
    /// JSON training spec. The latent DiT: {"model": DitConfig, "stages": [TrainConfig, ..]};
    /// "model" may be {"preset": "cpu_small" | "tiny", ...keys to override}. The pixel-space
    /// backbone: {"model": {"backbone": "pixel_unet", ...PixelConfig keys over the CPU preset},
    /// "steps", "batch", "lr", ...PixelTrainConfig keys}, trained on --episodes.
    #[arg(long)]
    pub config: PathBuf,
    /// Latent clips (safetensors written by `LatentDataset::save`).
    #[arg(
        long,
        conflicts_with_all = ["episodes", "lerobot"],
        required_unless_present_any = ["episodes", "lerobot"]
    )]
    pub data: Option<PathBuf>,
    /// LeRobot datasets (v2.x or v3.0) to train on beside --episodes, each cut into clips of
    /// 17 frames and mapped through its --mapping (docs/lerobot.md).
    #[command(flatten)]
    pub lerobot: LeRobotInputArgs,
    /// Simulator episode folders (`pelican sim generate`): the tokenizer is fitted on them and
    /// every clip encoded once into `<out>/latents.safetensors`; each stage folder then holds
    /// the tokenizer and task table and can be served as it is.
    #[arg(long)]
    pub episodes: Vec<PathBuf>,
    /// Output folder: one checkpoint folder per stage (`<i>_<stage>/`).
    #[arg(long)]
    pub out: PathBuf,
    /// Pixel backbone only: start a new run from the weights of this serving checkpoint (same
    /// model config), with the config's own schedule and fresh optimiser moments — a
    /// fine-tuning stage. Ignored when --out already holds a run's state (it resumes).
    #[arg(long, value_name = "DIR")]
    pub init_from: Option<PathBuf>,
    /// Device and precision of the training (training runs in `f32`); the config's `device` /
    /// `dtype` keys (strings, as the flags) apply when the flags are not given.
    #[command(flatten)]
    pub backend: BackendArgs,
}
