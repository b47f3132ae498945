//! `pelican report RUN_ID --data-dir DIR --out DIR`: regenerates a stored run's report from the
//! run store (its suite text and every stored result), with the same numbers `pelican eval`
//! wrote; works for finished, cancelled, failed and interrupted runs alike.

use pelican_engine::EngineError;
use pelican_engine::run_store::{DATABASE_FILE, SqliteStore};
use pelican_engine::runs::manager::{check_run_id, stored_summary};

use crate::cli::ReportArgs;
use crate::error::CliError;

pub fn run(args: ReportArgs) -> Result<(), CliError> {
    check_run_id("RUN_ID", &args.run_id)?;
    let database = args.data_dir.join(DATABASE_FILE);
    if !database.is_file() {
        return Err(CliError::Input {
            path: database,
            reason: "no run store here (pass the --data-dir that `pelican eval` used)".into(),
        });
    }
    let store = SqliteStore::open(&args.data_dir).map_err(EngineError::from)?;
    let (_, suite, summary) = stored_summary(&store, &args.run_id)?;
    let (report, manifest) = pelican_engine::runs::report::run_report(&summary, Some(&suite));
    let written = pelican_report::write_report(&args.out, &report, &manifest)?;
    println!(
        "{}",
        serde_json::json!({
            "run_id": summary.run_id,
            "state": summary.state.as_str(),
            "completed": summary.statistics.completed,
            "total": summary.statistics.total,
            "gates_passed": summary.statistics.gates_passed(),
            "report": written.html.display().to_string(),
        })
    );
    Ok(())
}
