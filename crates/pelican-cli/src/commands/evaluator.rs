//! `pelican evaluator forward` and `pelican evaluator score`.

use std::path::{Path, PathBuf};

use pelican_engine::components::Component;
use pelican_engine::evaluator::{
    EvaluatorHandle, EvaluatorPaths, EvaluatorQueueConfig, ScoreInput, ValidScoreRollouts,
};
use pelican_models::evaluator::{Checklist, RgbFrame, forward_io};

use crate::cli::{EvaluatorCommand, EvaluatorForwardArgs, EvaluatorScoreArgs};
use crate::error::CliError;

pub fn run(command: EvaluatorCommand) -> Result<(), CliError> {
    match command {
        EvaluatorCommand::Forward(args) => forward(args),
        EvaluatorCommand::Score(args) => score(args),
    }
}

fn forward(args: EvaluatorForwardArgs) -> Result<(), CliError> {
    let (device, dtype) = args.backend.config().resolve(Component::Evaluator)?;
    let summary = forward_io::forward_files(
        &args.model,
        args.adapter.as_deref(),
        &args.inputs,
        &args.out,
        dtype,
        &device,
    )
    .map_err(|e| CliError::Model(e.to_string()))?;
    let patched = summary.lora.as_ref().map(|l| format!("{l:?}"));
    let value = serde_json::json!({
        "out": args.out.display().to_string(),
        "seq_len": summary.seq_len,
        "hidden_size": summary.hidden_size,
        "vocab_size": summary.vocab_size,
        "lora": patched,
    });
    println!(
        "{}",
        serde_json::to_string_pretty(&value).unwrap_or_default()
    );
    Ok(())
}

fn read_checklist(path: &Path) -> Result<Checklist, CliError> {
    let text = std::fs::read_to_string(path).map_err(|source| CliError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| CliError::Input {
        path: path.to_path_buf(),
        reason: format!(r#"expected {{"success_criteria":[..],"failure_modes":[..]}}: {e}"#),
    })
}

/// PNG / JPEG files of `dir` in file-name order, decoded to RGB8.
fn read_frames(dir: &Path) -> Result<Vec<RgbFrame>, CliError> {
    let read_err = |source| CliError::Read {
        path: dir.to_path_buf(),
        source,
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(read_err)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        })
        .collect();
    files.sort();
    files
        .iter()
        .map(|path| {
            let image = image::open(path).map_err(|e| CliError::Input {
                path: path.clone(),
                reason: format!("cannot decode image: {e}"),
            })?;
            let rgb = image.to_rgb8();
            let (w, h) = rgb.dimensions();
            RgbFrame::new(w as usize, h as usize, rgb.into_raw()).map_err(|e| CliError::Input {
                path: path.clone(),
                reason: e.to_string(),
            })
        })
        .collect()
}

fn score(args: EvaluatorScoreArgs) -> Result<(), CliError> {
    super::backend::check(&args.backend.config(), Component::Evaluator)?;
    let frames = read_frames(&args.frames)?;
    let checklist = args
        .checklist
        .as_deref()
        .map(read_checklist)
        .transpose()?
        .unwrap_or_default();
    let request = ValidScoreRollouts::new(ScoreInput {
        videos: vec![frames],
        instruction: args.instruction,
        checklist,
        lambda: args.lambda,
        tau_succ: args.tau_succ,
    })?;
    let handle = EvaluatorHandle::load(
        &EvaluatorPaths {
            model_dir: args.model,
            adapter_dir: args.adapter,
            heads_dir: args.heads,
        },
        &EvaluatorQueueConfig {
            capacity: 1,
            max_batch: 1,
            backend: args.backend.config(),
        },
    )?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(CliError::Runtime)?;
    let report = runtime.block_on(handle.score(request, None))?;
    let s = &report.scores[0];
    let value = serde_json::json!({
        "q": s.q, "p": s.p, "a": s.a, "u": s.u, "success": s.z,
        "lambda": report.lambda, "tau_succ": report.tau_succ,
        "model_sha256": report.model.sha256,
    });
    println!(
        "{}",
        serde_json::to_string_pretty(&value).unwrap_or_default()
    );
    Ok(())
}
