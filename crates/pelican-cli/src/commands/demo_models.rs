//! The embedded default: the demo checkpoints under `models/demo/` (trained on the reference
//! world by the commands in `models/demo/README.md`), found the way the robot registry is.

use std::path::{Path, PathBuf};

use pelican_engine::evaluator::EvaluatorPaths;

/// Sub-folders of the demo model folder.
pub const WORLD_MODEL: &str = "world_model";
pub const EVALUATOR: &str = "evaluator";
pub const EVALUATOR_LORA: &str = "evaluator_lora";

/// The demo models folder of this source tree.
pub fn bundled_models_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/demo")
}

#[derive(Debug, Clone)]
pub struct DemoModels {
    dir: PathBuf,
    /// Sub-folder served as the world model ([`WORLD_MODEL`] unless chosen otherwise).
    world_model: String,
}

impl DemoModels {
    /// `flag`, else `./models/demo` when it exists, else the source tree's; `None` (with a
    /// warning) when the folder does not exist, so a build without trained models still serves
    /// everything that needs none.
    pub fn find(flag: Option<&Path>) -> Option<Self> {
        let dir = match flag {
            Some(dir) => dir.to_path_buf(),
            None if Path::new("models/demo").is_dir() => PathBuf::from("models/demo"),
            None => bundled_models_dir(),
        };
        if dir.is_dir() {
            Some(Self {
                dir,
                world_model: WORLD_MODEL.to_string(),
            })
        } else {
            tracing::warn!(dir = %dir.display(), "no default models folder; serving without models");
            None
        }
    }

    /// The same folder with `name` served as the world model (e.g. `world_model_dit`).
    pub fn with_world_model(mut self, name: &str) -> Self {
        self.world_model = name.to_string();
        self
    }

    /// The models folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The folders of each component the server loads from here, as
    /// `pelican_engine::model_version::ModelVersion` hashes them: the world model (with its
    /// tokenizer inside), the tokenizer, and the evaluator with its adapter when present.
    pub fn component_folders(&self) -> Vec<(&'static str, Vec<PathBuf>)> {
        let mut out = Vec::new();
        if let Some(world_model) = self.world_model_dir() {
            // A latent model carries its tokenizer; a pixel-space model has none.
            let tokenizer = world_model.join("tokenizer");
            if tokenizer.is_dir() {
                out.push(("tokenizer", vec![tokenizer]));
            }
            out.push(("world_model", vec![world_model]));
        }
        if let Some(paths) = self.evaluator_paths() {
            let mut dirs = vec![paths.model_dir.clone()];
            dirs.extend(paths.adapter_dir.clone());
            dirs.extend(paths.heads_dir.clone());
            out.push(("evaluator", dirs));
        }
        out
    }

    /// The world-model checkpoint, when present.
    pub fn world_model_dir(&self) -> Option<PathBuf> {
        let dir = self.dir.join(&self.world_model);
        dir.join("config.json").exists().then_some(dir)
    }

    /// The evaluator with its LoRA adapter (whose folder holds the heads trained with it), when
    /// present.
    pub fn evaluator_paths(&self) -> Option<EvaluatorPaths> {
        let model_dir = self.dir.join(EVALUATOR);
        if !model_dir.join("config.json").exists() {
            return None;
        }
        let lora = self.dir.join(EVALUATOR_LORA);
        Some(EvaluatorPaths {
            model_dir,
            adapter_dir: lora.join("adapter_config.json").exists().then_some(lora),
            heads_dir: None,
        })
    }
}
