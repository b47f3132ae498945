//! Provenance of the committed demo report: `reports/demo/manifest.json` names the checkpoint
//! folders it used and the SHA-256 of each of their files, and those must be the files
//! committed under `models/demo/`. The hashes are computed here from whatever is committed, so
//! the test holds for any future models as long as the report is regenerated on them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use pelican_engine::model_version::{ModelVersion, file_hashes};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Files tracked by git under `dir` (repository-relative), or `None` outside a git checkout.
fn tracked(dir: &str) -> Option<Vec<String>> {
    let out = Command::new("git")
        .arg("-C")
        .arg(repo())
        .args(["ls-files", "-z", "--", dir])
        .output()
        .ok()?;
    out.status.success().then(|| {
        String::from_utf8_lossy(&out.stdout)
            .split('\0')
            .filter(|s| !s.is_empty())
            .map(str::to_string)
            .collect()
    })
}

/// Compares the manifest's models with the files on disk; returns every difference.
fn provenance_differences(manifest: &serde_json::Value) -> Vec<String> {
    let mut problems = Vec::new();
    let Some(models_dir) = manifest["settings"]["models_dir"].as_str() else {
        return vec!["manifest.settings.models_dir is missing (the models folder used)".into()];
    };
    let base = repo().join(models_dir);
    let tracked = tracked(models_dir);
    let models = manifest["models"].as_array().cloned().unwrap_or_default();
    if models.is_empty() {
        problems.push("manifest.models is empty".into());
    }
    for model in &models {
        let component = model["component"].as_str().unwrap_or("?");
        let folders: Vec<PathBuf> = model["folders"]
            .as_array()
            .map(|f| {
                f.iter()
                    .filter_map(|v| v.as_str())
                    .map(|p| base.join(p))
                    .collect()
            })
            .unwrap_or_default();
        if folders.is_empty() {
            problems.push(format!("{component}: the manifest names no folders"));
            continue;
        }
        let refs: Vec<&Path> = folders.iter().map(PathBuf::as_path).collect();
        let mut on_disk = match file_hashes(&base, &refs) {
            Ok(files) => files,
            Err(e) => {
                problems.push(format!("{component}: {e}"));
                continue;
            }
        };
        if let Some(tracked) = &tracked {
            // Only what is committed (training state beside the checkpoint is ignored by git).
            on_disk.retain(|f| tracked.contains(&format!("{models_dir}/{}", f.path)));
        }
        let committed: BTreeMap<&str, &str> = on_disk
            .iter()
            .map(|f| (f.path.as_str(), f.sha256.as_str()))
            .collect();
        let named: BTreeMap<&str, &str> = model["files"]
            .as_array()
            .map(|files| {
                files
                    .iter()
                    .map(|f| {
                        (
                            f["path"].as_str().unwrap_or(""),
                            f["sha256"].as_str().unwrap_or(""),
                        )
                    })
                    .collect()
            })
            .unwrap_or_default();
        for (path, sha) in &committed {
            match named.get(path) {
                None => problems.push(format!("{component}: {path} is not in the manifest")),
                Some(named) if named != sha => problems.push(format!(
                    "{component}: {path} is {sha} in models/, {named} in the manifest"
                )),
                Some(_) => {}
            }
        }
        for path in named.keys() {
            if !committed.contains_key(path) {
                problems.push(format!(
                    "{component}: the manifest names {path}, not committed"
                ));
            }
        }
        // The version the server reported covers the same bytes.
        match ModelVersion::of_dirs(component, &refs) {
            Ok(version) if Some(version.sha256.as_str()) != model["sha256"].as_str() => {
                problems.push(format!(
                    "{component}: the committed folders hash to {}, the manifest names {}",
                    version.sha256, model["sha256"]
                ));
            }
            Ok(_) => {}
            Err(e) => problems.push(format!("{component}: {e}")),
        }
    }
    problems
}

/// The rule, on the committed reports: regenerate `reports/demo` (`cargo run --release -p
/// pelican-cli -- demo` from the repository root) and `reports/demo_dit` (the same with
/// `--world-model world_model_dit --out reports/demo_dit`) whenever `models/demo` changes.
#[test]
fn committed_demo_reports_name_the_committed_model_files() {
    for report in ["reports/demo", "reports/demo_dit"] {
        let path = repo().join(report).join("manifest.json");
        let manifest: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let problems = provenance_differences(&manifest);
        assert!(
            problems.is_empty(),
            "{report}/manifest.json does not match models/demo (regenerate the report):\n{}",
            problems.join("\n")
        );
    }
}

/// The check itself, on a manifest built here from the committed models (runs everywhere).
#[test]
fn provenance_check_accepts_matching_hashes_and_names_a_changed_file() {
    let models_dir = "models/demo";
    let base = repo().join(models_dir);
    let folder = "evaluator";
    let dirs = [base.join(folder)];
    let refs: Vec<&Path> = dirs.iter().map(PathBuf::as_path).collect();
    let version = ModelVersion::of_dirs("evaluator", &refs).unwrap();
    let files = file_hashes(&base, &refs).unwrap();
    let mut manifest = serde_json::json!({
        "settings": { "models_dir": models_dir },
        "models": [{
            "component": "evaluator",
            "name": "evaluator",
            "sha256": version.sha256,
            "folders": [folder],
            "files": files,
        }],
    });
    assert_eq!(provenance_differences(&manifest), Vec::<String>::new());
    // A stale report: one file's hash and the version differ.
    manifest["models"][0]["files"][0]["sha256"] = "00".repeat(32).into();
    manifest["models"][0]["sha256"] = "b9c7ff95c3aa".into();
    let problems = provenance_differences(&manifest);
    assert_eq!(problems.len(), 2, "{problems:#?}");
    assert!(
        problems[1].contains("the committed folders hash to"),
        "{problems:#?}"
    );
}
