//! Forward passes and the loss: `BCE(q, success) + CE(progress) + BCE(a, valid)` on the last
//! prompt token, plus the weighted auxiliary loss on the pooled video states.

use super::*;

/// Loss of one batch, with its parts as numbers.
#[derive(Debug)]
pub struct BatchLoss {
    /// What is minimised: the last-token loss plus the weighted auxiliary video loss.
    pub total: Tensor,
    /// The last-token loss (what serving reads) and its three terms.
    pub main: f64,
    pub success: f64,
    pub progress: f64,
    pub validity: f64,
    /// The auxiliary video loss (0 when its weight is 0).
    pub aux: f64,
}

impl EvaluatorTrainer {
    /// Final hidden states (B, D) of the clips' last prompt tokens.
    pub fn hidden(&self, prompts: &[ProcessedPrompt], track: bool) -> Result<Tensor> {
        let model = self.model(track)?;
        Ok(batch_last_hidden(&model, &self.processor, prompts, true)?.to_dtype(DType::F32)?)
    }

    /// q, p, a of the clips by the training forward (`track`: through the variables and the
    /// differentiable ops) with the tensor heads.
    pub fn head_outputs(
        &self,
        prompts: &[ProcessedPrompt],
        track: bool,
    ) -> Result<Vec<HeadOutputs>> {
        let logits = self.heads.logits(&self.hidden(prompts, track)?)?;
        let q: Vec<f32> = candle_nn::ops::sigmoid(&logits.success)?.to_vec1()?;
        let a: Vec<f32> = candle_nn::ops::sigmoid(&logits.validity)?.to_vec1()?;
        let probs: Vec<Vec<f32>> =
            candle_nn::ops::softmax(&logits.progress, D::Minus1)?.to_vec2()?;
        Ok(q.iter()
            .zip(&a)
            .zip(&probs)
            .map(|((&q, &a), pr)| {
                let level: f64 = pr
                    .iter()
                    .enumerate()
                    .map(|(k, &x)| k as f64 * f64::from(x))
                    .sum();
                HeadOutputs {
                    q: f64::from(q),
                    p: level / (PROGRESS_LEVELS - 1) as f64,
                    a: f64::from(a),
                }
            })
            .collect())
    }

    /// The last-token loss of a batch through the training forward.
    pub fn loss(&self, clips: &[Clip]) -> Result<BatchLoss> {
        self.loss_with_aux(clips, 0.0)
    }

    /// The loss of a batch with the auxiliary video loss weighted by `aux_weight`.
    pub fn loss_with_aux(&self, clips: &[Clip], aux_weight: f64) -> Result<BatchLoss> {
        if clips.is_empty() {
            return Err(config_err("batch", "no clips"));
        }
        let prompts: Vec<ProcessedPrompt> = clips.iter().map(|c| c.prompt.clone()).collect();
        let (last, video) = self.states(&prompts, aux_weight > 0.0)?;
        let (main, success, progress, validity) = self.head_loss(&last, clips)?;
        let scalar = |t: &Tensor| -> Result<f64> { Ok(f64::from(t.to_scalar::<f32>()?)) };
        let main_value = scalar(&main)?;
        let (total, aux) = match video {
            Some(v) => {
                let (aux, ..) = self.head_loss(&v, clips)?;
                ((&main + aux.affine(aux_weight, 0.0)?)?, scalar(&aux)?)
            }
            None => (main, 0.0),
        };
        Ok(BatchLoss {
            total,
            main: main_value,
            success,
            progress,
            validity,
            aux,
        })
    }

    /// Last-token final states (B, D) by the training forward and, with `pooled`, the mean
    /// final state of the video tokens of each clip's last temporal patch (B, D). The
    /// last-token rows are the values [`batch_last_hidden`] picks from the same forward.
    pub(super) fn states(
        &self,
        prompts: &[ProcessedPrompt],
        pooled: bool,
    ) -> Result<(Tensor, Option<Tensor>)> {
        let model = self.model(true)?;
        let (hidden, offset) = batch_hidden(&model, &self.processor, prompts, true)?;
        let hidden = hidden.to_dtype(DType::F32)?;
        let (b, s, d) = hidden.dims3()?;
        let flat = hidden.reshape((b * s, d))?;
        let dev = flat.device();
        let last: Vec<u32> = prompts
            .iter()
            .enumerate()
            .map(|(i, p)| (i * s + p.input_ids.len() - 1 - offset) as u32)
            .collect();
        let last = flat.index_select(&Tensor::from_vec(last, b, dev)?, 0)?;
        if !pooled {
            return Ok((last, None));
        }
        let video = self.model_cfg.video_token_id;
        let start = self.model_cfg.vision_start_token_id;
        let mut w = vec![0f32; b * b * s];
        for (i, p) in prompts.iter().enumerate() {
            // The video tokens of the last temporal patch: after the last vision_start.
            let from = p
                .input_ids
                .iter()
                .rposition(|&t| t == start)
                .map_or(offset, |k| k.max(offset));
            let pos: Vec<usize> = p
                .input_ids
                .iter()
                .enumerate()
                .skip(from)
                .filter(|(_, t)| **t == video)
                .map(|(j, _)| j - offset)
                .collect();
            for &j in &pos {
                w[i * b * s + i * s + j] = 1.0 / pos.len() as f32;
            }
        }
        let pooled = Tensor::from_vec(w, (b, b * s), dev)?.matmul(&flat)?;
        Ok((last, Some(pooled)))
    }

    /// `BCE(q, success) + CE(progress) + BCE(a, valid)` of the heads on `hidden` (B, D), the
    /// first two over real clips only; returns the sum and the three terms.
    pub(super) fn head_loss(
        &self,
        hidden: &Tensor,
        clips: &[Clip],
    ) -> Result<(Tensor, f64, f64, f64)> {
        let logits = self.heads.logits(hidden)?;
        let dev = hidden.device();
        let b = clips.len();
        let vec = |f: &dyn Fn(&Clip) -> f32| -> Result<Tensor> {
            Ok(Tensor::from_vec(
                clips.iter().map(f).collect::<Vec<f32>>(),
                b,
                dev,
            )?)
        };
        let real = vec(&|c| if c.corruption.is_none() { 1.0 } else { 0.0 })?;
        let success = vec(&|c| f32::from(u8::from(c.labels.success)))?;
        let valid = vec(&|c| f32::from(u8::from(c.labels.valid)))?;
        let mut onehot = vec![0f32; b * PROGRESS_LEVELS];
        for (i, c) in clips.iter().enumerate() {
            onehot[i * PROGRESS_LEVELS + usize::from(c.labels.progress)] = 1.0;
        }
        let onehot = Tensor::from_vec(onehot, (b, PROGRESS_LEVELS), dev)?;
        let n_real = clips
            .iter()
            .filter(|c| c.corruption.is_none())
            .count()
            .max(1) as f64;
        let l_success = (bce_with_logits(&logits.success, &success)? * &real)?
            .sum_all()?
            .affine(1.0 / n_real, 0.0)?;
        let log_p = candle_nn::ops::log_softmax(&logits.progress, D::Minus1)?;
        let ce = (onehot * log_p)?.sum(D::Minus1)?.neg()?;
        let l_progress = (ce * &real)?.sum_all()?.affine(1.0 / n_real, 0.0)?;
        let l_validity = bce_with_logits(&logits.validity, &valid)?.mean_all()?;
        let total = ((&l_success + &l_progress)? + &l_validity)?;
        let scalar = |t: &Tensor| -> Result<f64> { Ok(f64::from(t.to_scalar::<f32>()?)) };
        Ok((
            total,
            scalar(&l_success)?,
            scalar(&l_progress)?,
            scalar(&l_validity)?,
        ))
    }
}

/// Numerically stable `BCE(sigmoid(x), y)` per element:
/// `max(x, 0) - x y + log(1 + exp(-|x|))`.
pub fn bce_with_logits(x: &Tensor, y: &Tensor) -> Result<Tensor> {
    let soft = ((x.abs()?.neg()?.exp()? + 1.0)?).log()?;
    Ok(((x.relu()? - (x * y)?)? + soft)?)
}
