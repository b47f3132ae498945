//! All files of a report into one folder:
//!
//! ```text
//! OUT/
//!   report.json      the Report (tables, figures as data, and its `data` value)
//!   report.md        Markdown; figures link figures/figure_NN.svg
//!   report.html      self-contained page (inline SVG, images as data URIs)
//!   figures/         one SVG per figure, in document order
//!   manifest.json    provenance + SHA-256 of every file above (written last)
//! ```
//!
//! Each file is written to a temporary name and renamed into place, so a reader (or a killed
//! writer) never leaves a half-written report file behind.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use crate::document::{Block, Figure, Report};
use crate::error::ReportError;
use crate::manifest::{FileEntry, Manifest};

/// Where [`write_report`] put things.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WrittenReport {
    pub json: PathBuf,
    pub markdown: PathBuf,
    pub html: PathBuf,
    pub manifest: PathBuf,
    pub figures: Vec<PathBuf>,
}

/// Renders `report` into `dir` (created if missing) and writes `manifest` with the hashes of
/// every file written. Image blocks must name files that already exist in `dir`.
pub fn write_report(
    dir: &Path,
    report: &Report,
    manifest: &Manifest,
) -> Result<WrittenReport, ReportError> {
    std::fs::create_dir_all(dir).map_err(ReportError::io(dir))?;
    let mut entries = Vec::new();

    let figures: Vec<&Figure> = report
        .sections
        .iter()
        .flat_map(|s| &s.blocks)
        .filter_map(|b| match b {
            Block::Figure(f) => Some(f),
            Block::Text(_) | Block::Table(_) | Block::Image(_) => None,
        })
        .collect();
    let mut figure_files = Vec::with_capacity(figures.len());
    let mut figure_paths = Vec::with_capacity(figures.len());
    if !figures.is_empty() {
        let figures_dir = dir.join("figures");
        std::fs::create_dir_all(&figures_dir).map_err(ReportError::io(&figures_dir))?;
        for (i, figure) in figures.iter().enumerate() {
            let relative = format!("figures/figure_{:02}.svg", i + 1);
            let path = dir.join(&relative);
            entries.push(write_atomic(
                &path,
                &relative,
                crate::svg::render(figure).as_bytes(),
            )?);
            figure_files.push(relative);
            figure_paths.push(path);
        }
    }

    let json = dir.join("report.json");
    let text = serde_json::to_string_pretty(report).map_err(|e| ReportError::Encode {
        path: json.clone(),
        reason: e.to_string(),
    })?;
    entries.push(write_atomic(&json, "report.json", text.as_bytes())?);

    let markdown = dir.join("report.md");
    let md = crate::markdown::render(report, &figure_files);
    entries.push(write_atomic(&markdown, "report.md", md.as_bytes())?);

    let html = dir.join("report.html");
    let page = crate::html::render(report, &|file| read_inside(dir, file));
    entries.push(write_atomic(&html, "report.html", page.as_bytes())?);

    for block in report.sections.iter().flat_map(|s| &s.blocks) {
        if let Block::Image(image) = block
            && let Some(bytes) = read_inside(dir, &image.file)
        {
            entries.push(entry(&image.file, &bytes));
        }
    }

    let manifest_path = dir.join("manifest.json");
    let mut manifest = manifest.clone();
    manifest.files = entries;
    let text = serde_json::to_string_pretty(&manifest).map_err(|e| ReportError::Encode {
        path: manifest_path.clone(),
        reason: e.to_string(),
    })?;
    write_atomic(&manifest_path, "manifest.json", text.as_bytes())?;
    Ok(WrittenReport {
        json,
        markdown,
        html,
        manifest: manifest_path,
        figures: figure_paths,
    })
}

/// Bytes of `file` under `dir`, refusing paths that leave it (absolute or with `..`).
fn read_inside(dir: &Path, file: &str) -> Option<Vec<u8>> {
    let relative = Path::new(file);
    let escapes = relative.is_absolute()
        || relative
            .components()
            .any(|c| !matches!(c, std::path::Component::Normal(_)));
    if escapes {
        return None;
    }
    std::fs::read(dir.join(relative)).ok()
}

fn entry(relative: &str, bytes: &[u8]) -> FileEntry {
    FileEntry {
        path: relative.to_string(),
        bytes: bytes.len() as u64,
        sha256: hex::encode(Sha256::digest(bytes)),
    }
}

fn write_atomic(path: &Path, relative: &str, bytes: &[u8]) -> Result<FileEntry, ReportError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp"));
    std::fs::write(&tmp, bytes).map_err(ReportError::io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(ReportError::io(path))?;
    Ok(entry(relative, bytes))
}
