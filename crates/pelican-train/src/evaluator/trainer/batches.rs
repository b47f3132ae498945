//! The training pool and the deterministic clip order: clip `k` of a run is fixed by the
//! seed and `k` alone, so a run split into invocations sees the clips an unbroken run sees.

use super::*;

/// One training or validation clip, ready for the model.
#[derive(Debug, Clone)]
pub struct Clip {
    pub prompt: ProcessedPrompt,
    /// Labels of the source episode, with `valid` false for a corrupted clip.
    pub labels: EpisodeLabels,
    /// How the clip was corrupted, if it was.
    pub corruption: Option<Corruption>,
}

/// The episodes a run trains and validates on.
#[derive(Debug)]
pub(super) struct Pool {
    pub(super) sets: Vec<EpisodeSet>,
    /// (set, episode) pairs.
    pub(super) train: Vec<(usize, usize)>,
    pub(super) val: Vec<(usize, usize)>,
}

impl Pool {
    pub(super) fn new(
        train_sets: Vec<EpisodeSet>,
        val_sets: Vec<EpisodeSet>,
        val_fraction: f64,
    ) -> Self {
        let mut train = Vec::new();
        let mut val = Vec::new();
        let hold_out = val_sets.is_empty() && val_fraction > 0.0;
        let every = (1.0 / val_fraction.max(1e-9)).round().max(2.0) as usize;
        for (s, set) in train_sets.iter().enumerate() {
            for e in 0..set.len() {
                if hold_out && set.len() >= 5 && e % every == every - 1 {
                    val.push((s, e));
                } else {
                    train.push((s, e));
                }
            }
        }
        let offset = train_sets.len();
        for (s, set) in val_sets.iter().enumerate() {
            val.extend((0..set.len()).map(|e| (offset + s, e)));
        }
        let mut sets = train_sets;
        sets.extend(val_sets);
        Self { sets, train, val }
    }
}

pub(super) fn seeded(seed: u64, stream: u64, index: u64) -> ChaCha8Rng {
    let mix = stream
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(index.wrapping_mul(0xA076_1D64_78BD_642F));
    ChaCha8Rng::seed_from_u64(seed ^ mix)
}

pub(super) const STREAM_EPOCH: u64 = 1;
pub(super) const STREAM_CLIP: u64 = 2;
pub(super) const STREAM_VAL: u64 = 3;

impl EvaluatorTrainer {
    /// Epoch `epoch`'s permutation of the training episodes.
    pub(super) fn epoch_order(&self, epoch: u64) -> Vec<usize> {
        let n = self.pool.train.len();
        let mut order: Vec<usize> = (0..n).collect();
        let mut rng = seeded(self.cfg.seed, STREAM_EPOCH, epoch);
        for i in (1..n).rev() {
            let j = rng.random_range(0..=i);
            order.swap(i, j);
        }
        order
    }

    /// The clips of (1-based) step `step`.
    pub fn batch(&self, step: u64) -> Result<Vec<Clip>> {
        let n = self.pool.train.len() as u64;
        let bs = self.cfg.batch_size as u64;
        let mut clips = Vec::with_capacity(self.cfg.batch_size);
        let mut order: Option<(u64, Vec<usize>)> = None;
        for i in 0..bs {
            let k = (step.saturating_sub(1)) * bs + i;
            let epoch = k / n;
            if order.as_ref().is_none_or(|(e, _)| *e != epoch) {
                order = Some((epoch, self.epoch_order(epoch)));
            }
            let pos = order.as_ref().map_or(0, |(_, o)| o[(k % n) as usize]);
            let (s, e) = self.pool.train[pos];
            let mut rng = seeded(self.cfg.seed, STREAM_CLIP, k);
            let corrupted = rng.random::<f64>() < self.cfg.invalid_rate;
            let kind = Corruption::ALL[rng.random_range(0..Corruption::ALL.len())];
            let partner = self.splice_partner(s, e, &mut rng);
            clips.push(self.clip(s, e, corrupted.then_some(kind), partner, &mut rng)?);
        }
        Ok(clips)
    }

    /// Another episode of the same set, if the set has one.
    pub(super) fn splice_partner(&self, s: usize, e: usize, rng: &mut ChaCha8Rng) -> Option<usize> {
        let n = self.pool.sets[s].len();
        (n > 1).then(|| (e + 1 + rng.random_range(0..n - 1)) % n)
    }

    pub(super) fn clip(
        &self,
        s: usize,
        e: usize,
        corruption: Option<Corruption>,
        partner: Option<usize>,
        rng: &mut ChaCha8Rng,
    ) -> Result<Clip> {
        let set = &self.pool.sets[s];
        let mut frames = set.frames_of(e);
        let mut labels = set.labels(e);
        if let Some(kind) = corruption {
            let other = partner.map(|p| set.frames_of(p));
            frames = corrupt(&frames, other.as_deref(), kind, rng);
            labels.valid = false;
        }
        Ok(Clip {
            prompt: self.prompt(set, &frames)?,
            labels,
            corruption,
        })
    }
}
