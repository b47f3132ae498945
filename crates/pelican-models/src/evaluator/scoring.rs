//! Scoring pipeline of the VLM evaluator (report Sec. 4.1): 16 frames sampled uniformly with
//! both endpoints, a prompt made of the instruction, the success / failure checklist and the
//! video, a batched forward pass in which the text prefix shared by the batch runs once, and
//! the three heads on the last prompt token.

use std::path::Path;

use candle_core::{DType, Device, IndexOp, Tensor};
use serde::{Deserialize, Serialize};

use super::error::EvaluatorError;
use super::heads::{EvaluatorHeads, HeadOutputs, Score, ScoreOverrides, UtilityConfig};
use super::image_ops::RgbFrame;
use super::lora::{LoraAdapter, LoraReport};
use super::model::{ModelInputs, Qwen3VlModel};
use super::processor::{Content, Message, Part, ProcessedPrompt, Qwen3VlProcessor, VideoClip};

/// Success and failure criteria shown to the evaluator (the one type shared with the
/// datasets and the engine).
pub use pelican_data::Checklist;

/// Evaluator settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvaluatorConfig {
    /// lambda and tau_succ (overridable per request).
    pub utility: UtilityConfig,
    /// Frames sampled from every video (16 in the report).
    pub num_frames: usize,
    /// Frame rate of the input videos, used for the prompt's timestamps.
    pub video_fps: f64,
    /// Most videos run through the model at once.
    pub max_batch: usize,
}

impl Default for EvaluatorConfig {
    fn default() -> Self {
        Self {
            utility: UtilityConfig::default(),
            num_frames: 16,
            video_fps: 2.0,
            max_batch: 8,
        }
    }
}

/// `np.linspace(0, total - 1, count).round()`: `count` indices spread uniformly over `total`
/// frames, first and last included (ties round to even, as numpy does).
pub fn sample_indices(total: usize, count: usize) -> Result<Vec<usize>, EvaluatorError> {
    if total == 0 || count == 0 {
        return Err(EvaluatorError::input(
            "frames",
            format!("cannot sample {count} frames from a video of {total}"),
        ));
    }
    if count == 1 {
        return Ok(vec![0]);
    }
    let last = (total - 1) as f64;
    let step = last / (count - 1) as f64;
    Ok((0..count)
        .map(|i| {
            let x = if i == count - 1 {
                last
            } else {
                i as f64 * step
            };
            let f = x.floor();
            let d = x - f;
            let r = if d > 0.5 || (d == 0.5 && (f as i64) % 2 != 0) {
                f + 1.0
            } else {
                f
            };
            r as usize
        })
        .collect())
}

/// The prompt text: instruction, then the checklist (mirrors the fixture script's
/// `scoring_prompt`). The video follows the text so that the text is a prefix shared by all
/// candidates of a batch.
pub fn prompt_text(instruction: &str, checklist: &Checklist) -> String {
    let mut t = format!("Instruction: {instruction}\nSuccess checklist:\n");
    for c in &checklist.success {
        t.push_str(&format!("- {c}\n"));
    }
    t.push_str("Failure checklist:\n");
    for c in &checklist.failure {
        t.push_str(&format!("- {c}\n"));
    }
    t.push_str("Judge the video.");
    t
}

/// The evaluator: model (with merged adapter), processor, heads and settings.
#[derive(Debug)]
pub struct Evaluator {
    model: Qwen3VlModel,
    processor: Qwen3VlProcessor,
    heads: EvaluatorHeads,
    config: EvaluatorConfig,
    lora: Option<LoraReport>,
}

impl Evaluator {
    /// Loads the model folder, merges the adapter (if any) and reads the heads from `heads_dir`
    /// (by convention the adapter folder).
    pub fn load(
        model_dir: &Path,
        adapter_dir: Option<&Path>,
        heads_dir: &Path,
        config: EvaluatorConfig,
        dtype: DType,
        device: &Device,
    ) -> Result<Self, EvaluatorError> {
        let adapter = adapter_dir.map(LoraAdapter::load).transpose()?;
        let (model, lora) = Qwen3VlModel::load(model_dir, adapter.as_ref(), dtype, device)?;
        let processor = Qwen3VlProcessor::load(model_dir)?;
        let heads = EvaluatorHeads::load(heads_dir)?;
        Self::from_parts(model, processor, heads, config, lora)
    }

    /// Assembles an evaluator from loaded parts, checking that they fit together.
    pub fn from_parts(
        model: Qwen3VlModel,
        processor: Qwen3VlProcessor,
        heads: EvaluatorHeads,
        config: EvaluatorConfig,
        lora: Option<LoraReport>,
    ) -> Result<Self, EvaluatorError> {
        if heads.hidden_size() != model.config().text.hidden_size {
            return Err(EvaluatorError::Config {
                field: "heads.json: hidden_size".into(),
                reason: format!(
                    "{} differs from the model's {}",
                    heads.hidden_size(),
                    model.config().text.hidden_size
                ),
            });
        }
        if config.num_frames == 0
            || config.max_batch == 0
            || config.video_fps.is_nan()
            || config.video_fps <= 0.0
        {
            return Err(EvaluatorError::Config {
                field: "evaluator config".into(),
                reason: "num_frames, max_batch and video_fps must be positive".into(),
            });
        }
        config.utility.with(&ScoreOverrides::default())?;
        Ok(Self {
            model,
            processor,
            heads,
            config,
            lora,
        })
    }

    pub fn config(&self) -> &EvaluatorConfig {
        &self.config
    }

    /// Modules patched by the adapter.
    pub fn lora_report(&self) -> Option<&LoraReport> {
        self.lora.as_ref()
    }

    pub fn model(&self) -> &Qwen3VlModel {
        &self.model
    }

    pub fn processor(&self) -> &Qwen3VlProcessor {
        &self.processor
    }

    /// Processes one video's prompt (frame sampling included).
    pub fn prompt(
        &self,
        frames: &[RgbFrame],
        instruction: &str,
        checklist: &Checklist,
    ) -> Result<ProcessedPrompt, EvaluatorError> {
        build_prompt(
            &self.processor,
            &self.config,
            frames,
            instruction,
            checklist,
        )
    }

    /// Final hidden state of the last prompt token of every video, (videos, hidden) in f32.
    /// `share_prefix` runs the text prefix common to a batch once.
    pub fn last_hidden(
        &self,
        videos: &[Vec<RgbFrame>],
        instruction: &str,
        checklist: &Checklist,
        share_prefix: bool,
    ) -> Result<Tensor, EvaluatorError> {
        if videos.is_empty() {
            return Err(EvaluatorError::input("videos", "no videos to score"));
        }
        let prompts = videos
            .iter()
            .map(|v| self.prompt(v, instruction, checklist))
            .collect::<Result<Vec<_>, _>>()?;
        let mut out = Vec::with_capacity(prompts.len());
        for batch in prompts.chunks(self.config.max_batch) {
            out.push(batch_last_hidden(
                &self.model,
                &self.processor,
                batch,
                share_prefix,
            )?);
        }
        Ok(Tensor::cat(&out, 0)?.to_dtype(DType::F32)?)
    }

    /// Scores every video: q, p, a from the heads, u and z from the utility settings with
    /// `overrides` applied.
    pub fn score(
        &self,
        videos: &[Vec<RgbFrame>],
        instruction: &str,
        checklist: &Checklist,
        overrides: &ScoreOverrides,
    ) -> Result<Vec<Score>, EvaluatorError> {
        let utility = self.config.utility.with(overrides)?;
        let hidden = self.last_hidden(videos, instruction, checklist, true)?;
        let rows: Vec<Vec<f32>> = hidden.to_vec2()?;
        rows.iter()
            .map(|h| Ok(utility.score(self.heads.apply(h)?)))
            .collect()
    }

    /// Head outputs of one final hidden state (exposed for calibration tooling).
    pub fn heads(&self, hidden: &[f32]) -> Result<HeadOutputs, EvaluatorError> {
        self.heads.apply(hidden)
    }
}

/// The processed prompt of one video exactly as the evaluator scores it: `num_frames` frames
/// sampled uniformly (both endpoints), [`prompt_text`] then the video in one user turn, the chat
/// template with the generation prompt. Training builds its samples with this same function so
/// that training and serving see one input format.
pub fn build_prompt(
    processor: &Qwen3VlProcessor,
    config: &EvaluatorConfig,
    frames: &[RgbFrame],
    instruction: &str,
    checklist: &Checklist,
) -> Result<ProcessedPrompt, EvaluatorError> {
    let indices = sample_indices(frames.len(), config.num_frames)?;
    let clip = VideoClip {
        frames: indices.iter().map(|&i| frames[i].clone()).collect(),
        frame_indices: indices,
        fps: config.video_fps,
    };
    let msg = Message {
        role: "user".into(),
        content: Content::Parts(vec![
            Part::Text(prompt_text(instruction, checklist)),
            Part::Video(clip),
        ]),
    };
    processor.process(&[msg])
}

/// Final hidden state of the last prompt token of every prompt of one batch, (prompts, hidden)
/// in the model's dtype: rows padded on the right with `<|endoftext|>`, pixels concatenated,
/// and with `share_prefix` the text prefix common to all rows run once. Shared by
/// [`Evaluator`] and training, so a trained model is scored by the very forward it learnt with.
pub fn batch_last_hidden(
    model: &Qwen3VlModel,
    processor: &Qwen3VlProcessor,
    batch: &[ProcessedPrompt],
    share_prefix: bool,
) -> Result<Tensor, EvaluatorError> {
    let (hidden, offset) = batch_hidden(model, processor, batch, share_prefix)?;
    let rows = batch
        .iter()
        .enumerate()
        .map(|(b, p)| hidden.i((b, p.input_ids.len() - 1 - offset)))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Tensor::stack(&rows, 0)?)
}

/// The forward of [`batch_last_hidden`] before the last tokens are picked: final hidden states
/// (prompts, positions, hidden) of every position from `offset` on, where `offset` is the
/// length of the shared text prefix that ran once (0 without sharing).
pub fn batch_hidden(
    model: &Qwen3VlModel,
    processor: &Qwen3VlProcessor,
    batch: &[ProcessedPrompt],
    share_prefix: bool,
) -> Result<(Tensor, usize), EvaluatorError> {
    if batch.is_empty() {
        return Err(EvaluatorError::input("videos", "no prompts in the batch"));
    }
    let device = model.device();
    let lens: Vec<usize> = batch.iter().map(|p| p.input_ids.len()).collect();
    let max_len = lens.iter().copied().max().unwrap_or(0);
    let pad = processor.token_id("<|endoftext|>")?;
    let rows: Vec<Vec<u32>> = batch
        .iter()
        .map(|p| {
            let mut r = p.input_ids.clone();
            r.resize(max_len, pad);
            r
        })
        .collect();
    let cat_pixels =
        |get: &dyn Fn(&ProcessedPrompt) -> &Vec<f32>| -> Result<Option<Tensor>, EvaluatorError> {
            let all: Vec<f32> = batch.iter().flat_map(|p| get(p).iter().copied()).collect();
            if all.is_empty() {
                return Ok(None);
            }
            let d = batch[0].patch_dim;
            let n = all.len() / d;
            Ok(Some(Tensor::from_vec(all, (n, d), device)?))
        };
    let inputs = ModelInputs {
        input_ids: rows,
        pixel_values: cat_pixels(&|p| &p.pixel_values)?,
        image_grid_thw: batch
            .iter()
            .flat_map(|p| p.image_grid_thw.iter().copied())
            .collect(),
        pixel_values_videos: cat_pixels(&|p| &p.pixel_values_videos)?,
        video_grid_thw: batch
            .iter()
            .flat_map(|p| p.video_grid_thw.iter().copied())
            .collect(),
    };
    let prefix = if share_prefix && batch.len() > 1 {
        shared_text_prefix(
            &inputs.input_ids,
            model.config().image_token_id,
            model.config().video_token_id,
        )
    } else {
        0
    };
    let shortest = lens.iter().copied().min().unwrap_or(0);
    // every row's last prompt token must lie after the shared prefix
    Ok(if prefix > 0 && prefix < shortest {
        (model.forward_with_prefix(&inputs, prefix)?, prefix)
    } else {
        (model.forward(&inputs)?, 0)
    })
}

/// Length of the longest common prefix of all rows that holds no visual placeholder: it ends
/// at the first token where rows differ or where a row has an image / video token.
pub fn shared_text_prefix(rows: &[Vec<u32>], image_token_id: u32, video_token_id: u32) -> usize {
    let Some(first) = rows.first() else {
        return 0;
    };
    let mut n = 0;
    while n < first.len()
        && first[n] != image_token_id
        && first[n] != video_token_id
        && rows.iter().all(|r| r.get(n) == Some(&first[n]))
    {
        n += 1;
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sampling_includes_both_endpoints() {
        // numpy: np.linspace(0, 30, 16).round() = 0, 2, 4, ..., 30
        assert_eq!(
            sample_indices(31, 16).unwrap(),
            (0..31).step_by(2).collect::<Vec<_>>()
        );
        // np.linspace(0, 99, 16).round()
        assert_eq!(
            sample_indices(100, 16).unwrap(),
            vec![0, 7, 13, 20, 26, 33, 40, 46, 53, 59, 66, 73, 79, 86, 92, 99]
        );
        // fewer frames than samples repeats frames; ties go to even: linspace(0,4,16)
        assert_eq!(
            sample_indices(5, 16).unwrap(),
            vec![0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 4, 4]
        );
        assert!(sample_indices(0, 16).is_err());
    }

    #[test]
    fn shared_prefix_stops_at_the_first_visual_token() {
        let rows = vec![vec![1, 2, 3, 9, 9, 4], vec![1, 2, 3, 9, 9, 5]];
        assert_eq!(shared_text_prefix(&rows, 8, 9), 3);
        let rows = vec![vec![1, 2, 7], vec![1, 3, 7]];
        assert_eq!(shared_text_prefix(&rows, 8, 9), 1);
    }
}
