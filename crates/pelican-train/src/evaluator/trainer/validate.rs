//! Held-out validation with the serving forward and heads.

use super::batches::{STREAM_VAL, seeded};
use super::*;

/// Held-out predictions and their simple metrics (the CLI adds AUROC and calibration).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ValidationReport {
    /// Real held-out episodes.
    pub episodes: usize,
    /// Real clips plus one corrupted clip per episode.
    pub clips: usize,
    /// Per real clip: success label and q.
    pub success_labels: Vec<bool>,
    pub q: Vec<f64>,
    /// Per real clip: progress level and p (expected level / 4).
    pub progress_labels: Vec<u8>,
    pub p: Vec<f64>,
    /// Per clip (real, then corrupted): validity label and a.
    pub valid_labels: Vec<bool>,
    pub a: Vec<f64>,
    /// Fraction of real clips with `q >= 0.5` equal to the label.
    pub success_accuracy: f64,
    /// Mean |4 p - level| over real clips, in levels.
    pub progress_mae_levels: f64,
    /// Fraction of clips with `a >= 0.5` equal to the label.
    pub validity_accuracy: f64,
}

impl EvaluatorTrainer {
    /// Scores the held-out episodes with the inference forward and the serving heads: each
    /// real clip, plus one corrupted clip per episode (kinds in turn) for the validity head.
    /// `None` without held-out episodes.
    pub fn validate(&self) -> Result<Option<ValidationReport>> {
        if self.pool.val.is_empty() {
            return Ok(None);
        }
        let mut clips = Vec::with_capacity(2 * self.pool.val.len());
        for &(s, e) in &self.pool.val {
            clips.push(self.clip(s, e, None, None, &mut seeded(0, STREAM_VAL, 0))?);
        }
        for (i, &(s, e)) in self.pool.val.iter().enumerate() {
            let mut rng = seeded(self.cfg.seed, STREAM_VAL, i as u64);
            let kind = Corruption::ALL[i % Corruption::ALL.len()];
            let partner = self.splice_partner(s, e, &mut rng);
            clips.push(self.clip(s, e, Some(kind), partner, &mut rng)?);
        }
        let model = self.model(false)?;
        let heads = self.heads.to_heads()?;
        let mut outputs = Vec::with_capacity(clips.len());
        for chunk in clips.chunks(self.cfg.batch_size) {
            let prompts: Vec<ProcessedPrompt> = chunk.iter().map(|c| c.prompt.clone()).collect();
            let hidden =
                batch_last_hidden(&model, &self.processor, &prompts, true)?.to_dtype(DType::F32)?;
            for row in hidden.to_vec2::<f32>()? {
                outputs.push(heads.apply(&row)?);
            }
        }
        let n = self.pool.val.len();
        let real = &outputs[..n];
        let labels: Vec<EpisodeLabels> = clips[..n].iter().map(|c| c.labels).collect();
        let success_labels: Vec<bool> = labels.iter().map(|l| l.success).collect();
        let q: Vec<f64> = real.iter().map(|o| o.q).collect();
        let progress_labels: Vec<u8> = labels.iter().map(|l| l.progress).collect();
        let p: Vec<f64> = real.iter().map(|o| o.p).collect();
        let valid_labels: Vec<bool> = clips.iter().map(|c| c.labels.valid).collect();
        let a: Vec<f64> = outputs.iter().map(|o| o.a).collect();
        let frac = |hits: usize, total: usize| hits as f64 / total.max(1) as f64;
        let success_accuracy = frac(
            q.iter()
                .zip(&success_labels)
                .filter(|(q, l)| (**q >= 0.5) == **l)
                .count(),
            n,
        );
        let progress_mae_levels = p
            .iter()
            .zip(&progress_labels)
            .map(|(p, l)| (p * (PROGRESS_LEVELS - 1) as f64 - f64::from(*l)).abs())
            .sum::<f64>()
            / n.max(1) as f64;
        let validity_accuracy = frac(
            a.iter()
                .zip(&valid_labels)
                .filter(|(a, l)| (**a >= 0.5) == **l)
                .count(),
            a.len(),
        );
        Ok(Some(ValidationReport {
            episodes: n,
            clips: clips.len(),
            success_labels,
            q,
            progress_labels,
            p,
            valid_labels,
            a,
            success_accuracy,
            progress_mae_levels,
            validity_accuracy,
        }))
    }
}
