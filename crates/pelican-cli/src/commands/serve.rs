//! `pelican serve`.

use pelican_engine::evaluator::{EvaluatorHandle, EvaluatorPaths, EvaluatorQueueConfig};
use pelican_engine::run_store::{PostgresStore, StoreLocation};
use pelican_engine::world_model::{WorldModelHandle, WorldModelQueueConfig};
use pelican_server::{Backends, ServerConfig};

use crate::cli::{LogFormat, ServeArgs};
use crate::error::CliError;

pub fn run(args: ServeArgs) -> Result<(), CliError> {
    init_logging(args.log_format);
    // TLS files and the run store first: a bad path or an unreachable database should fail
    // before minutes of model loading.
    let tls = tls_config(&args)?;
    let store = check_store(&args)?;
    let backends = load_backends(&args)?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(CliError::Runtime)?;
    runtime.block_on(async move {
        let listener = bind(args.addr).await?;
        let config = server_config(&args, tls, store)?;
        pelican_server::serve(
            config,
            backends,
            listener,
            pelican_server::shutdown::signal(),
        )
        .await?;
        Ok(())
    })
}

pub(super) async fn bind(addr: std::net::SocketAddr) -> Result<tokio::net::TcpListener, CliError> {
    tokio::net::TcpListener::bind(addr)
        .await
        .map_err(|source| CliError::Bind { addr, source })
}

/// The server settings of `serve` (and of `worker`, which serves the same API).
pub(super) fn server_config(
    args: &ServeArgs,
    tls: Option<pelican_server::tls::TlsConfig>,
    store: StoreLocation,
) -> Result<ServerConfig, CliError> {
    Ok(ServerConfig {
        max_message_bytes: args.max_message_bytes,
        metrics_addr: args.metrics_addr,
        auth_tokens: auth_tokens(args)?,
        tls,
        runs: pelican_engine::runs::RunManagerConfig {
            data_dir: args.data_dir.clone(),
            suites_dir: args.suites.clone(),
            suite_root: args.suite_root.clone(),
            store: Some(store),
            ..pelican_engine::runs::RunManagerConfig::default()
        },
        sessions: pelican_engine::session::SessionConfig {
            open: pelican_engine::session::OpenSessions::new(usize_of(args.max_sessions)),
            max_chunks: usize_of(args.session_max_chunks),
            max_frames: usize_of(args.session_max_frames),
            idle: args.session_idle,
        },
        workers: args.workers.clone(),
    })
}

/// A flag value clap bounded far below `usize::MAX`.
fn usize_of(value: u64) -> usize {
    usize::try_from(value).unwrap_or(usize::MAX)
}

/// `--store` parsed and, for a shared store, connected once (the schema created or migrated;
/// an unreachable database or a newer schema is an error now, not at the first run).
pub(super) fn check_store(args: &ServeArgs) -> Result<StoreLocation, CliError> {
    let location = StoreLocation::parse(args.store.as_deref(), &args.data_dir)?;
    if let StoreLocation::Postgres(url) = &location {
        let store = PostgresStore::connect(url)?;
        tracing::info!(
            store = %location.describe(),
            schema_version = store.schema_version()?,
            "evaluation runs on the shared store"
        );
    }
    Ok(location)
}

/// Bearer tokens from `--auth-tokens-file` and `PELICAN_AUTH_TOKENS` (comma-separated), merged.
fn auth_tokens(args: &ServeArgs) -> Result<pelican_server::auth::Tokens, CliError> {
    let list = std::env::var("PELICAN_AUTH_TOKENS").ok();
    pelican_server::auth::Tokens::from_sources(args.auth_tokens_file.as_deref(), list.as_deref())
        .map_err(|e| CliError::Auth(e.to_string()))
}

/// `--tls-cert`, `--tls-key` and `--tls-client-ca`, read and checked.
pub(super) fn tls_config(
    args: &ServeArgs,
) -> Result<Option<pelican_server::tls::TlsConfig>, CliError> {
    let (Some(cert_chain), Some(key)) = (&args.tls_cert, &args.tls_key) else {
        return Ok(None);
    };
    let files = pelican_server::tls::TlsFiles {
        cert_chain: cert_chain.clone(),
        key: key.clone(),
        client_ca: args.tls_client_ca.clone(),
    };
    let tls =
        pelican_server::tls::TlsConfig::load(&files).map_err(pelican_server::ServerError::from)?;
    Ok(Some(tls))
}

/// The embedded default models with the bundled robot registry and default queue settings;
/// an error naming the folder and how to make it when a model is missing.
/// `demo` is the models folder found from `models` (possibly with another world model chosen).
pub fn default_backends(
    demo: Option<super::demo_models::DemoModels>,
    models: Option<&std::path::Path>,
    backend: pelican_engine::backend::BackendConfig,
) -> Result<Backends, CliError> {
    super::backend::check(&backend, pelican_engine::components::Component::WorldModel)?;
    let missing = |what: &str| CliError::Input {
        path: models
            .map(|p| p.to_path_buf())
            .unwrap_or_else(super::demo_models::bundled_models_dir),
        reason: format!(
            "holds no {what}; train the demo models with `bash models/demo/train.sh` or pass --server"
        ),
    };
    let demo = demo.ok_or_else(|| missing("demo models"))?;
    let evaluator = demo
        .evaluator_paths()
        .ok_or_else(|| missing("evaluator/"))?;
    let world_model = demo
        .world_model_dir()
        .ok_or_else(|| missing("world_model/"))?;
    Ok(Backends {
        evaluator: Some(EvaluatorHandle::load(
            &evaluator,
            &EvaluatorQueueConfig {
                backend,
                ..EvaluatorQueueConfig::default()
            },
        )?),
        embodiments: Some(pelican_engine::embodiment::Embodiments::load(
            &super::embodiment::robots_dir(None),
        )?),
        world_model: Some(WorldModelHandle::load(
            &world_model,
            &WorldModelQueueConfig {
                backend,
                ..WorldModelQueueConfig::default()
            },
        )?),
    })
}

/// Loads the model backends named on the command line; the embedded default models fill in
/// every model flag not given (unless `--no-default-models`).
pub(super) fn load_backends(args: &ServeArgs) -> Result<Backends, CliError> {
    super::backend::check(
        &backend_config(args),
        pelican_engine::components::Component::WorldModel,
    )?;
    let defaults = (!args.no_default_models)
        .then(|| super::demo_models::DemoModels::find(args.models.as_deref()))
        .flatten();
    let evaluator_paths = match (&args.evaluator, &defaults) {
        (Some(model_dir), _) => Some(EvaluatorPaths {
            model_dir: model_dir.clone(),
            adapter_dir: args.evaluator_adapter.clone(),
            heads_dir: args.evaluator_heads.clone(),
        }),
        (None, Some(demo)) => demo.evaluator_paths(),
        (None, None) => None,
    };
    let world_model_dir = match (&args.world_model, &defaults) {
        (Some(dir), _) => Some(dir.clone()),
        (None, Some(demo)) => demo.world_model_dir(),
        (None, None) => None,
    };
    let evaluator = match &evaluator_paths {
        Some(paths) => Some(EvaluatorHandle::load(
            paths,
            &EvaluatorQueueConfig {
                capacity: args.evaluator_queue,
                max_batch: args.evaluator_batch,
                backend: backend_config(args),
            },
        )?),
        None => None,
    };
    let robots = super::embodiment::robots_dir(args.robots.as_deref());
    let embodiments = Some(pelican_engine::embodiment::Embodiments::load(&robots)?);
    let world_model = match &world_model_dir {
        Some(dir) => Some(WorldModelHandle::load(
            dir,
            &WorldModelQueueConfig {
                capacity: args.world_model_queue,
                max_batch: args.world_model_batch,
                backend: backend_config(args),
                memory: Some(memory_budget(args)),
            },
        )?),
        None => None,
    };
    Ok(Backends {
        evaluator,
        embodiments,
        world_model,
    })
}

/// Logs go to stderr; `RUST_LOG` overrides the default `info` level.
pub(super) fn init_logging(format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    let result = match format {
        LogFormat::Text => builder.try_init(),
        LogFormat::Json => builder.json().try_init(),
    };
    if let Err(error) = result {
        eprintln!("logging already initialised: {error}");
    }
}

/// The device and dtype every backend of this server runs on.
fn backend_config(args: &ServeArgs) -> pelican_engine::backend::BackendConfig {
    args.backend.config()
}

/// The server-wide memory budget: `--memory-budget`, or a quarter of this machine's memory.
fn memory_budget(args: &ServeArgs) -> pelican_engine::memory::MemoryBudget {
    let budget = match args.memory_budget {
        Some(bytes) => pelican_engine::memory::MemoryBudget::new(bytes),
        None => pelican_engine::memory::MemoryBudget::for_this_machine(),
    };
    tracing::info!(
        memory_budget = %pelican_engine::memory::human(budget.bytes()),
        "rollout requests admitted against the memory budget"
    );
    budget
}
