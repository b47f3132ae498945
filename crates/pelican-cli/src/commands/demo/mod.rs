//! `pelican demo`: the main job on the embedded default. Starts the server on the demo models
//! in-process (or uses `--server ADDR`), then acts as a policy runner over gRPC against the
//! built-in reference world, and writes what it measured to `reports/demo/`:
//! - policy evaluation of the five demo checkpoints (report Sec. 4.6's table),
//! - evaluator validation and world-model fidelity on the same clips,
//! - Best-of-N action selection (Sec. 4.7's table) and test-time scaling against M.
//!
//! Module map: [`world`] (the reference world as the demo uses it), [`policy_eval`],
//! [`selection`], [`tables`] (statistics and Markdown), [`diagnostics`] (where the outcome is
//! lost, the action control), [`compare`] (other runs' figures side by side, `--compare`),
//! [`wire`] (message conversions).

mod compare;
mod diagnostics;
mod policy_eval;
mod selection;
mod tables;
mod wire;
mod world;

use std::path::{Path, PathBuf};

use pelican_proto::v1;
use serde::Serialize;
use tonic::transport::Channel;

use crate::cli::DemoArgs;
use crate::error::CliError;

/// The evaluator's four numbers and its decision, as the report stores them.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ScoreRow {
    pub q: f64,
    pub p: f64,
    pub a: f64,
    pub u: f64,
    pub success: bool,
}

impl From<&v1::Scores> for ScoreRow {
    fn from(s: &v1::Scores) -> Self {
        Self {
            q: s.q,
            p: s.p,
            a: s.a,
            u: s.u,
            success: s.success,
        }
    }
}

/// One client per service the demo calls.
pub struct Clients {
    rollouts: v1::rollouts_client::RolloutsClient<Channel>,
    evaluator: v1::evaluator_client::EvaluatorClient<Channel>,
    selection: v1::selection_client::SelectionClient<Channel>,
    evaluation: v1::evaluation_client::EvaluationClient<Channel>,
}

impl Clients {
    fn new(channel: Channel) -> Self {
        // Frames of 17 x 64 x 64 for 10 candidates fit easily; leave room for larger runs.
        let limit = 256 << 20;
        Self {
            rollouts: v1::rollouts_client::RolloutsClient::new(channel.clone())
                .max_decoding_message_size(limit)
                .max_encoding_message_size(limit),
            evaluator: v1::evaluator_client::EvaluatorClient::new(channel.clone())
                .max_decoding_message_size(limit)
                .max_encoding_message_size(limit),
            selection: v1::selection_client::SelectionClient::new(channel.clone())
                .max_decoding_message_size(limit)
                .max_encoding_message_size(limit),
            evaluation: v1::evaluation_client::EvaluationClient::new(channel),
        }
    }
}

/// Sizes of one demo run.
#[derive(Debug, Clone, Serialize)]
struct Sizes {
    conditions: usize,
    states: usize,
    pool: usize,
    scaling: Vec<usize>,
    seed: u64,
}

impl Sizes {
    fn of(args: &DemoArgs) -> Self {
        // --full: the report's sizes (100 conditions per policy, 100 selection states).
        let (conditions, states) = if args.full {
            (100, 100)
        } else {
            (args.conditions, args.states)
        };
        Self {
            conditions,
            states,
            pool: args.pool,
            scaling: [1, 2, 4, 8, args.pool]
                .into_iter()
                .filter(|&m| m <= args.pool)
                .collect::<std::collections::BTreeSet<_>>()
                .into_iter()
                .collect(),
            seed: args.seed,
        }
    }
}

#[derive(Serialize)]
struct Report<'a> {
    sizes: &'a Sizes,
    task: &'a str,
    instruction: &'a str,
    models: Vec<(String, String, String)>,
    policy_evaluation: &'a tables::PolicyTable,
    evaluator_validation: &'a [tables::ValidationRow],
    world_model_fidelity: &'a policy_eval::Fidelity,
    action_selection: &'a [tables::SelectionRow],
    test_time_scaling: &'a [tables::ScalingRow],
    diagnostics: &'a diagnostics::Diagnostics,
    policy_records: &'a [policy_eval::ConditionOutcome],
    selection_records: &'a [selection::SelectionState],
}

pub fn run(args: DemoArgs) -> Result<(), CliError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(CliError::Runtime)?;
    runtime.block_on(run_async(args))
}

async fn run_async(args: DemoArgs) -> Result<(), CliError> {
    let sizes = Sizes::of(&args);
    if sizes.pool == 0 || sizes.conditions == 0 || sizes.states == 0 {
        return Err(CliError::Input {
            path: PathBuf::from("--pool/--conditions/--states"),
            reason: "must all be at least 1".into(),
        });
    }
    let world = world::ReferenceWorld::new(&args.task, sizes.seed)?;
    let (channel, server) = match &args.server {
        Some(addr) => (connect(addr).await?, None),
        None => {
            let (addr, server) = start_server(
                args.models.as_deref(),
                &args.world_model,
                args.backend.config(),
            )
            .await?;
            (connect(&format!("http://{addr}")).await?, Some(server))
        }
    };
    let mut clients = Clients::new(channel);

    let policies = world.checkpoint_names();
    let steps = (sizes.conditions + sizes.states) as u64;
    let bar = indicatif::ProgressBar::new(steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} {msg} (eta {eta})",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message("policy evaluation");
    let heartbeat = crate::progress::heartbeat(&bar, "pelican demo");
    // The world model's own resolution, for the diagnostics' round-trip row (known when the
    // server runs in-process on a models folder).
    let round_trip = args
        .server
        .is_none()
        .then(|| super::demo_models::DemoModels::find(args.models.as_deref()))
        .flatten()
        .map(|m| m.with_world_model(&args.world_model))
        .and_then(|m| m.world_model_dir())
        .and_then(|dir| diagnostics::RoundTrip::of_world_model(&dir));
    let evaluation = policy_eval::run(
        &mut clients,
        &world,
        sizes.conditions,
        sizes.seed,
        round_trip.as_ref(),
        &bar,
    )
    .await?;
    bar.set_message("action selection");
    let selection_started = std::time::Instant::now();
    let (states, models) = selection::run(
        &mut clients,
        &world,
        sizes.states,
        sizes.pool,
        &sizes.scaling,
        sizes.seed,
        &bar,
    )
    .await?;
    let selection_seconds = selection_started.elapsed().as_secs_f64();
    let diagnostics = diagnostics::measure(&evaluation, &states, round_trip.as_ref());
    drop(heartbeat);
    bar.finish_and_clear();

    let policy_table = tables::policy_table(&policies, &evaluation, sizes.conditions)?;
    let validation = tables::validation_table(&evaluation)?;
    let (selection_rows, scaling_rows) = tables::selection_tables(&states, sizes.pool, sizes.seed)?;
    let intro = format!(
        "Written by `pelican demo` ({} {}) on the embedded default models against the built-in \
         reference world, task `{}` (\"{}\"), robot `{}`, camera `{}`. Every number below was \
         measured in this run; report.json holds them with the per-condition records (under \
         `data`). Sizes: {} conditions per checkpoint, {} selection states, pools of {}, seed \
         {}. Policy evaluation took {:.0} s, action selection {:.0} s. Models: {}.",
        env!("CARGO_PKG_NAME"),
        env!("CARGO_PKG_VERSION"),
        args.task,
        world.instruction(),
        world.robot_name(),
        world.camera_name(),
        sizes.conditions,
        sizes.states,
        sizes.pool,
        sizes.seed,
        evaluation.seconds,
        selection_seconds,
        models
            .iter()
            .map(|(c, n, h)| format!("{c} `{n}` sha256 {}", &h[..h.len().min(12)]))
            .collect::<Vec<_>>()
            .join(", ")
    );
    let data = Report {
        sizes: &sizes,
        task: &args.task,
        instruction: world.instruction(),
        models: models.clone(),
        policy_evaluation: &policy_table,
        evaluator_validation: &validation,
        world_model_fidelity: &evaluation.fidelity,
        action_selection: &selection_rows,
        test_time_scaling: &scaling_rows,
        diagnostics: &diagnostics,
        policy_records: &evaluation.outcomes,
        selection_records: &states,
    };
    let strips = write_strips(&args.out, &evaluation.strips)?;
    let mut document = tables::document(
        "pelican demo report",
        &intro,
        &tables::Tables {
            policy: &policy_table,
            validation: &validation,
            fidelity: &evaluation.fidelity,
            selection: &selection_rows,
            scaling: &scaling_rows,
            strips: &strips,
        },
    );
    document
        .sections
        .extend(diagnostics::sections(&diagnostics, &evaluation.fidelity));
    document.data = serde_json::to_value(&data).map_err(|e| CliError::Model(e.to_string()))?;
    if !args.compare.is_empty() {
        let others = args
            .compare
            .iter()
            .map(|dir| compare::load(dir))
            .collect::<Result<Vec<_>, _>>()?;
        document
            .sections
            .push(compare::section(&document.data, &others)?);
    }
    let mut manifest = pelican_report::Manifest::now();
    // With the server in-process, the demo knows the folders it loaded: name each file's hash.
    let local = args
        .server
        .is_none()
        .then(|| super::demo_models::DemoModels::find(args.models.as_deref()))
        .flatten()
        .map(|m| m.with_world_model(&args.world_model));
    manifest.models = models
        .iter()
        .map(|(component, name, sha256)| model_entry(local.as_ref(), component, name, sha256))
        .collect::<Result<_, _>>()?;
    if let Some(local) = &local {
        manifest.settings.insert(
            "models_dir".into(),
            relative_to_cwd(local.dir()).display().to_string().into(),
        );
    }
    manifest.seeds.insert("demo".into(), sizes.seed);
    manifest.settings.insert(
        "sizes".into(),
        serde_json::to_value(&sizes).map_err(|e| CliError::Model(e.to_string()))?,
    );
    manifest
        .settings
        .insert("task".into(), args.task.clone().into());
    let written = pelican_report::write_report(&args.out, &document, &manifest)
        .map_err(|e| CliError::Model(format!("writing the report: {e}")))?;
    if let Some((stop, handle)) = server {
        let _ = stop.send(());
        let _ = handle.await;
    }
    let md = std::fs::read_to_string(&written.markdown).map_err(|source| CliError::Read {
        path: written.markdown.clone(),
        source,
    })?;
    println!("{md}");
    eprintln!(
        "wrote {} and {}",
        written.markdown.display(),
        written.html.display()
    );
    Ok(())
}

/// The manifest entry of one model the server reported; with the models folder at hand, its
/// folders and every file's SHA-256 (a reader checks the report against the files in git).
fn model_entry(
    local: Option<&super::demo_models::DemoModels>,
    component: &str,
    name: &str,
    sha256: &str,
) -> Result<pelican_report::ModelEntry, CliError> {
    let mut entry = pelican_report::ModelEntry {
        component: component.to_string(),
        name: name.to_string(),
        sha256: sha256.to_string(),
        folders: Vec::new(),
        files: Vec::new(),
    };
    let Some(local) = local else {
        return Ok(entry);
    };
    let Some((_, dirs)) = local
        .component_folders()
        .into_iter()
        .find(|(c, _)| *c == component)
    else {
        return Ok(entry);
    };
    let refs: Vec<&Path> = dirs.iter().map(PathBuf::as_path).collect();
    let files = pelican_engine::model_version::file_hashes(local.dir(), &refs)
        .map_err(|e| CliError::Model(format!("hashing the {component} files: {e}")))?;
    entry.folders = dirs
        .iter()
        .map(|d| {
            d.strip_prefix(local.dir())
                .unwrap_or(d)
                .to_string_lossy()
                .replace('\\', "/")
        })
        .collect();
    entry.files = files
        .into_iter()
        .map(|f| pelican_report::FileEntry {
            path: f.path,
            bytes: f.bytes,
            sha256: f.sha256,
        })
        .collect();
    Ok(entry)
}

/// `path` relative to the working directory when it lies under it (a report written from the
/// repository root names `models/demo`, not an absolute path of one machine).
fn relative_to_cwd(path: &Path) -> PathBuf {
    let absolute = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    std::env::current_dir()
        .ok()
        .and_then(|cwd| std::fs::canonicalize(cwd).ok())
        .and_then(|cwd| absolute.strip_prefix(cwd).ok().map(Path::to_path_buf))
        .unwrap_or(absolute)
}

/// GIF strips of predicted beside simulated frames; their paths relative to `out`.
fn write_strips(out: &Path, strips: &[policy_eval::Strip]) -> Result<Vec<String>, CliError> {
    let gifs = out.join("rollouts");
    std::fs::create_dir_all(&gifs).map_err(|source| CliError::Read {
        path: gifs.clone(),
        source,
    })?;
    strips
        .iter()
        .map(|strip| {
            let file = format!("rollouts/{}.gif", strip.name);
            let path = out.join(&file);
            pelican_report::write_gif_strip(&path, &strip.predicted, &strip.truth)
                .map_err(|e| CliError::Model(format!("{}: {e}", path.display())))?;
            Ok(file)
        })
        .collect()
}

async fn connect(addr: &str) -> Result<Channel, CliError> {
    let endpoint =
        tonic::transport::Endpoint::from_shared(addr.to_string()).map_err(|e| CliError::Input {
            path: PathBuf::from("--server"),
            reason: format!("{addr:?} is not a valid address: {e}"),
        })?;
    endpoint
        .connect()
        .await
        .map_err(|e| CliError::Model(format!("cannot reach {addr}: {e}")))
}

type ServerTask = (
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<Result<(), pelican_server::ServerError>>,
);

/// The server on the demo models, in-process on an ephemeral loopback port.
async fn start_server(
    models: Option<&Path>,
    world_model: &str,
    backend: pelican_engine::backend::BackendConfig,
) -> Result<(std::net::SocketAddr, ServerTask), CliError> {
    let demo =
        super::demo_models::DemoModels::find(models).map(|d| d.with_world_model(world_model));
    let backends = super::serve::default_backends(demo, models, backend)?;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .map_err(|source| CliError::Bind {
            addr: ([127, 0, 0, 1], 0).into(),
            source,
        })?;
    let addr = listener
        .local_addr()
        .map_err(|e| CliError::Model(e.to_string()))?;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let handle = tokio::spawn(pelican_server::serve(
        pelican_server::ServerConfig::default(),
        backends,
        listener,
        async move {
            let _ = stopped.await;
        },
    ));
    Ok((addr, (stop, handle)))
}
