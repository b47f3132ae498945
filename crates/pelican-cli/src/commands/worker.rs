//! `pelican worker`: the claim loop on a shared store beside the gRPC API, both stopped by one
//! SIGINT/SIGTERM (docs/ARCHITECTURE.md, "Runs at scale").

use std::sync::Arc;

use pelican_engine::imagination::Imagination;
use pelican_engine::run_store::{PostgresStore, StoreLocation};
use pelican_engine::runs::ModelJudge;
use pelican_engine::runs::worker::{WorkerConfig, default_worker_id, run_worker};
use tokio::sync::watch;

use super::serve;
use crate::cli::WorkerArgs;
use crate::error::CliError;

pub fn run(args: WorkerArgs) -> Result<(), CliError> {
    let serve_args = &args.serve;
    serve::init_logging(serve_args.log_format);
    let tls = serve::tls_config(serve_args)?;
    let location = serve::check_store(serve_args)?;
    let StoreLocation::Postgres(url) = &location else {
        return Err(CliError::Input {
            path: "--store".into(),
            reason: "pelican worker claims items of a shared store: give --store \
                     postgres://USER@HOST:PORT/DB (or PELICAN_STORE)"
                .into(),
        });
    };
    let queue = Arc::new(PostgresStore::connect(url)?);
    let backends = serve::load_backends(serve_args)?;
    let missing = |what: &str, flag: &str| CliError::Input {
        path: flag.into(),
        reason: format!(
            "a worker imagines and judges items, so it needs {what} (give {flag}, or leave the \
             default models on)"
        ),
    };
    let world_model = backends
        .world_model
        .clone()
        .ok_or_else(|| missing("a world model", "--world-model"))?;
    let evaluator = backends
        .evaluator
        .clone()
        .ok_or_else(|| missing("an evaluator", "--evaluator"))?;
    let embodiments = backends
        .embodiments
        .clone()
        .ok_or_else(|| missing("a robot registry", "--robots"))?;
    let judge = Arc::new(ModelJudge::new(
        Imagination::new(world_model, evaluator),
        embodiments.clone(),
    ));
    let config = WorkerConfig {
        worker_id: args.worker_id.clone().unwrap_or_else(default_worker_id),
        lease: args.lease,
        poll_interval: args.poll_interval,
        concurrency: usize::from(args.concurrency),
        drain_timeout: args.drain_timeout,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(CliError::Runtime)?;
    runtime.block_on(async move {
        let listener = serve::bind(serve_args.addr).await?;
        let server_config = serve::server_config(serve_args, tls, location.clone())?;
        // One signal stops both halves: the claim loop drains, the server finishes its calls.
        let (stop_tx, stop_rx) = watch::channel(false);
        tokio::spawn(async move {
            pelican_server::shutdown::signal().await;
            let _ = stop_tx.send(true);
        });
        let stopped = |mut rx: watch::Receiver<bool>| async move {
            let _ = rx.wait_for(|stop| *stop).await;
        };
        let server =
            pelican_server::serve(server_config, backends, listener, stopped(stop_rx.clone()));
        let claims = run_worker(queue, judge, embodiments, config, stopped(stop_rx));
        let (served, worked) = tokio::join!(server, claims);
        served?;
        worked?;
        Ok(())
    })
}
