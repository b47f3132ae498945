//! Per-layer key/value cache of the causal student (report Sec. 3.4, notes Sec. 3).
//!
//! Each attention layer keeps the keys (after RoPE) and values of committed chunks, one latent
//! frame per chunk. A committed chunk is written once, from the pass over its clean latent at
//! `sigma = 0`; denoising passes of the current chunk read the cache but do not write it. A
//! rolling window keeps the first `sink_frames` frames (the conditioning frame) plus the most
//! recent `window_frames` frames; RoPE positions are absolute, so eviction is a plain drop.

use candle_core::Tensor;

use super::error::Result;

/// Rolling-window policy: keep `sink_frames` oldest frames and the newest `window_frames`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Window {
    pub sink_frames: usize,
    pub window_frames: usize,
}

/// Keys and values of one attention layer, `[B, H, frames * tokens_per_frame, hd]`.
#[derive(Clone, Debug, Default)]
pub struct LayerKv {
    k: Option<Tensor>,
    v: Option<Tensor>,
    frames: usize,
}

impl LayerKv {
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// The cached keys and values, if any chunk has been committed.
    pub fn get(&self) -> Option<(&Tensor, &Tensor)> {
        match (&self.k, &self.v) {
            (Some(k), Some(v)) => Some((k, v)),
            _ => None,
        }
    }

    /// Append one committed chunk (`frames` latent frames) and apply the window.
    pub fn append(
        &mut self,
        k: &Tensor,
        v: &Tensor,
        frames: usize,
        window: Option<Window>,
    ) -> Result<()> {
        let (k, v) = (k.detach(), v.detach());
        let tokens = k.dim(2)? / frames.max(1);
        let (mut k_all, mut v_all) = match (&self.k, &self.v) {
            (Some(ck), Some(cv)) => (Tensor::cat(&[ck, &k], 2)?, Tensor::cat(&[cv, &v], 2)?),
            _ => (k, v),
        };
        self.frames += frames;
        if let Some(w) = window {
            let keep = w.sink_frames + w.window_frames;
            if self.frames > keep {
                let drop = self.frames - keep;
                let sink = w.sink_frames * tokens;
                let tail_start = (w.sink_frames + drop) * tokens;
                let tail_len = k_all.dim(2)? - tail_start;
                let cut = |t: &Tensor| -> Result<Tensor> {
                    let tail = t.narrow(2, tail_start, tail_len)?;
                    Ok(if sink > 0 {
                        Tensor::cat(&[&t.narrow(2, 0, sink)?, &tail], 2)?
                    } else {
                        tail
                    })
                };
                k_all = cut(&k_all)?;
                v_all = cut(&v_all)?;
                self.frames = keep;
            }
        }
        self.k = Some(k_all);
        self.v = Some(v_all);
        Ok(())
    }

    /// Repeat the batch dimension `n` times (share one prefilled context across candidates).
    pub fn repeat_batch(&self, n: usize) -> Result<Self> {
        let rep = |t: &Option<Tensor>| -> Result<Option<Tensor>> {
            Ok(match t {
                Some(t) => {
                    let dims = t.dims();
                    if dims[0] != 1 {
                        return Err(super::error::input_err(
                            "kv_cache",
                            "repeat_batch needs batch 1",
                        ));
                    }
                    Some(
                        t.broadcast_as((n, dims[1], dims[2], dims[3]))?
                            .contiguous()?,
                    )
                }
                None => None,
            })
        };
        Ok(Self {
            k: rep(&self.k)?,
            v: rep(&self.v)?,
            frames: self.frames,
        })
    }
}

/// The caches of all attention layers of the model: main blocks first, then Context Blocks.
#[derive(Clone, Debug)]
pub struct KvCache {
    pub layers: Vec<LayerKv>,
    pub window: Option<Window>,
}

impl KvCache {
    pub fn new(num_layers: usize, window: Option<Window>) -> Self {
        Self {
            layers: vec![LayerKv::default(); num_layers],
            window,
        }
    }

    /// Committed frames (all layers agree).
    pub fn frames(&self) -> usize {
        self.layers.first().map(|l| l.frames()).unwrap_or(0)
    }

    pub fn repeat_batch(&self, n: usize) -> Result<Self> {
        Ok(Self {
            layers: self
                .layers
                .iter()
                .map(|l| l.repeat_batch(n))
                .collect::<Result<Vec<_>>>()?,
            window: self.window,
        })
    }
}
