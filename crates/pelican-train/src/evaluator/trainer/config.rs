//! What a run trains: the stage, its settings (checked, and compared when a run resumes) and
//! the state file of a resumable run.

use super::*;

/// Which part of the recipe runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EvaluatorStage {
    /// Base model and heads from scratch.
    Full,
    /// LoRA adapter on a frozen base, plus the heads.
    Lora,
}

impl EvaluatorStage {
    pub fn name(self) -> &'static str {
        match self {
            Self::Full => "full",
            Self::Lora => "lora",
        }
    }
}

/// Settings of one training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvaluatorTrainConfig {
    pub stage: EvaluatorStage,
    /// Total optimisation steps (raising it and rerunning continues the run).
    pub steps: u64,
    /// Clips per step.
    pub batch_size: usize,
    pub seed: u64,
    pub optimizer: ScheduleConfig,
    /// Fraction of training clips replaced by a corrupted (valid = 0) version. Measured on the
    /// reference world: at 0.25 a from-scratch run on 2,400 episodes stayed at the success
    /// prior for 500 steps, at 0 the same run learnt (AUROC 0.993 at 600 steps); the demo
    /// recipe therefore trains stage full without corruptions (its validity head then only
    /// sees valid clips).
    pub invalid_rate: f64,
    /// Without validation datasets: every `round(1 / val_fraction)`-th episode of each
    /// training set is held out (sets of 5 episodes or more).
    pub val_fraction: f64,
    /// Write a resumable checkpoint every this many steps (0: only at the end).
    pub checkpoint_every: u64,
    /// LoRA rank and alpha (stage `lora`; merge scale alpha / r).
    pub lora_rank: usize,
    pub lora_alpha: f64,
    /// Weight of the auxiliary video loss at step 1, decaying linearly to 0 at the last step:
    /// the heads are also applied to the mean final state of the video tokens of each clip's
    /// last temporal patch (the end state decides success and progress). It gives the vision
    /// tower a direct gradient from the labels (through the last prompt token alone it arrives
    /// only once that token has learnt to attend to the right video tokens, which from scratch
    /// takes far longer than a CPU run lasts). Training-only: serving reads the last token.
    pub aux_video_weight: f64,
    /// Size of the from-scratch model (stage `full`).
    pub model: ModelSpec,
}

impl Default for EvaluatorTrainConfig {
    fn default() -> Self {
        Self {
            stage: EvaluatorStage::Full,
            steps: 600,
            batch_size: 8,
            seed: 0,
            optimizer: ScheduleConfig::default(),
            invalid_rate: 0.25,
            val_fraction: 0.1,
            checkpoint_every: 50,
            lora_rank: 8,
            lora_alpha: 16.0,
            aux_video_weight: 1.0,
            model: ModelSpec::default(),
        }
    }
}

impl EvaluatorTrainConfig {
    pub fn validate(&self) -> Result<()> {
        if self.batch_size == 0 {
            return Err(config_err("batch_size", "must be at least 1"));
        }
        let o = &self.optimizer;
        if !(o.lr.is_finite() && o.lr > 0.0) {
            return Err(config_err("lr", format!("{} must be positive", o.lr)));
        }
        for (field, v) in [
            ("invalid_rate", self.invalid_rate),
            ("val_fraction", self.val_fraction),
            ("optimizer.warmup_fraction", o.warmup_fraction),
            ("optimizer.min_lr_ratio", o.min_lr_ratio),
            ("aux_video_weight", self.aux_video_weight.min(1.0)),
        ] {
            if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
                return Err(config_err(field, format!("{v} must lie in [0, 1]")));
            }
        }
        if !(o.weight_decay.is_finite() && o.weight_decay >= 0.0 && o.max_grad_norm >= 0.0) {
            return Err(config_err(
                "optimizer",
                "weight_decay and max_grad_norm must be non-negative",
            ));
        }
        Ok(())
    }

    /// Whether a run with `self` may continue one that was started with `other`: everything
    /// but the step count and the checkpoint interval must agree.
    pub(super) fn resumable_from(&self, other: &Self) -> std::result::Result<(), String> {
        let mut a = self.clone();
        a.steps = other.steps;
        a.checkpoint_every = other.checkpoint_every;
        if a == *other {
            return Ok(());
        }
        let ja = serde_json::to_value(&a).unwrap_or_default();
        let jb = serde_json::to_value(other).unwrap_or_default();
        let differing: Vec<String> = match (ja.as_object(), jb.as_object()) {
            (Some(x), Some(y)) => x
                .iter()
                .filter(|(k, v)| y.get(*k) != Some(*v))
                .map(|(k, _)| k.clone())
                .collect(),
            _ => Vec::new(),
        };
        Err(differing.join(", "))
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub(super) struct TrainState {
    pub(super) step: u64,
    pub(super) config: EvaluatorTrainConfig,
    /// The base folder of a LoRA run (for people; not checked).
    pub(super) base: Option<PathBuf>,
}
