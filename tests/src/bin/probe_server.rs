//! `probe_server`: a real pelican server process on the embedded demo models, for the
//! hostile-client probe (`tests/tests/probe.rs`, cases listed in `docs/probe.md`).
//!
//! It loads the backends the way `pelican serve` does with no model flags (the demo evaluator,
//! the demo world model and the bundled robot registry, through the same
//! `EvaluatorHandle::load` / `WorldModelHandle::load` / `pelican_server::serve`), binds an
//! ephemeral loopback port, prints one JSON line `{"addr": "127.0.0.1:PORT", "pid": N}` on
//! stdout and serves until SIGTERM or Ctrl-C (graceful drain, as `pelican serve`). Its own
//! process, so the probe can watch its memory (`/proc/PID/status`) and see it survive each case.
//!
//! ```sh
//! cargo run -p pelican-tests --bin probe_server -- --memory-budget 268435456 --data-dir /tmp/d
//! ```
//! Flags: `--models DIR` (default: the repository's `models/demo`), `--memory-budget BYTES`
//! (default: a quarter of this machine's memory, as `pelican serve`), `--data-dir DIR`
//! (run store and inline-suite root; required).

use std::io::Write;
use std::path::{Path, PathBuf};

use pelican_embodiment::registry::bundled_robots_dir;
use pelican_engine::embodiment::Embodiments;
use pelican_engine::evaluator::{EvaluatorHandle, EvaluatorPaths, EvaluatorQueueConfig};
use pelican_engine::memory::MemoryBudget;
use pelican_engine::runs::RunManagerConfig;
use pelican_engine::world_model::{WorldModelHandle, WorldModelQueueConfig};
use pelican_server::{Backends, ServerConfig};

/// Command-line settings.
#[derive(Debug)]
struct Settings {
    models: PathBuf,
    memory_budget: Option<u64>,
    data_dir: PathBuf,
}

fn parse_args() -> Result<Settings, String> {
    let mut models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/demo");
    let mut memory_budget = None;
    let mut data_dir = None;
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        let value = args.next().ok_or_else(|| format!("{flag} needs a value"))?;
        match flag.as_str() {
            "--models" => models = PathBuf::from(value),
            "--memory-budget" => {
                memory_budget = Some(
                    value
                        .parse()
                        .map_err(|e| format!("--memory-budget {value}: {e}"))?,
                )
            }
            "--data-dir" => data_dir = Some(PathBuf::from(value)),
            other => return Err(format!("unknown flag {other}")),
        }
    }
    Ok(Settings {
        models,
        memory_budget,
        data_dir: data_dir.ok_or("--data-dir is required")?,
    })
}

fn backends(settings: &Settings) -> Result<Backends, String> {
    let evaluator = EvaluatorHandle::load(
        &EvaluatorPaths {
            model_dir: settings.models.join("evaluator"),
            adapter_dir: None,
            heads_dir: None,
        },
        &EvaluatorQueueConfig::default(),
    )
    .map_err(|e| format!("evaluator: {e}"))?;
    let memory = match settings.memory_budget {
        Some(bytes) => MemoryBudget::new(bytes),
        None => MemoryBudget::for_this_machine(),
    };
    let world_model = WorldModelHandle::load(
        &settings.models.join("world_model"),
        &WorldModelQueueConfig {
            memory: Some(memory),
            ..WorldModelQueueConfig::default()
        },
    )
    .map_err(|e| format!("world model: {e}"))?;
    let embodiments =
        Embodiments::load(&bundled_robots_dir()).map_err(|e| format!("robots: {e}"))?;
    Ok(Backends {
        evaluator: Some(evaluator),
        embodiments: Some(embodiments),
        world_model: Some(world_model),
    })
}

fn main() {
    let settings = match parse_args() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("probe_server: {e}");
            std::process::exit(2);
        }
    };
    let backends = match backends(&settings) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("probe_server: {e}");
            std::process::exit(1);
        }
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .expect("tokio runtime");
    let result = runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = listener.local_addr()?;
        let config = ServerConfig {
            runs: RunManagerConfig {
                data_dir: settings.data_dir.join("store"),
                suites_dir: settings.data_dir.join("suites"),
                suite_root: Some(settings.data_dir.join("data")),
                ..RunManagerConfig::default()
            },
            ..ServerConfig::default()
        };
        let mut out = std::io::stdout().lock();
        writeln!(
            out,
            "{}",
            serde_json::json!({"addr": addr.to_string(), "pid": std::process::id()})
        )?;
        out.flush()?;
        drop(out);
        pelican_server::serve(
            config,
            backends,
            listener,
            pelican_server::shutdown::signal(),
        )
        .await
        .map_err(std::io::Error::other)
    });
    if let Err(e) = result {
        eprintln!("probe_server: {e}");
        std::process::exit(1);
    }
}
