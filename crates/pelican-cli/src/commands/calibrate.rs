//! `pelican calibrate`: how well success scores separate successes from failures.

use crate::cli::{CalibrateArgs, OutputFormat};
use crate::error::CliError;
use crate::{input, output};

pub fn run(args: CalibrateArgs) -> Result<(), CliError> {
    let labels = input::read_labels(&args.labels)?;
    let scores = input::read_scores(&args.scores)?;
    if labels.len() != scores.len() {
        return Err(CliError::Input {
            path: args.scores.clone(),
            reason: format!(
                "has {} scores but {} has {} labels",
                scores.len(),
                args.labels.display(),
                labels.len()
            ),
        });
    }
    let report = pelican_stats::calibration(&labels, &scores, args.threshold)?;
    let text = match args.format {
        OutputFormat::Json => output::calibration_json(&report, args.threshold, labels.len()),
        OutputFormat::Table => output::calibration_table(&report, args.threshold, labels.len()),
    };
    println!("{text}");
    Ok(())
}
