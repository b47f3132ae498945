//! Best-of-N action selection (report Sec. 4.7): imagine every candidate chunk with the world
//! model, score the predicted videos with the evaluator, and choose by the utility
//! u = a (q + lambda (1 - q) p) with argmax (the report's rule), softmax sampling or top-k.
//!
//! Repeats are answered from a content-addressed cache: the key hashes the first frame, the
//! candidates (after interpolation), instruction, checklist, robot, camera, utility settings,
//! seed and every model version, so a changed model can never serve a stale answer.

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use sha2::{Digest, Sha256};

use crate::error::EngineError;
use crate::imagination::{AnytimeBudget, Imagination, JudgeRequest, Judged, ValidJudgeSettings};
use crate::validation::{FieldPath, ValidationError, check_count, check_in_range};
use crate::world_model::ValidGenerateRollouts;

/// Largest softmax temperature accepted (utilities lie in [0, 1]; beyond this the rule is a
/// uniform draw and the caller most likely made a unit mistake).
pub const MAX_TEMPERATURE: f64 = 100.0;
/// Smallest positive softmax temperature (below it exp(u / T) overflows in f64).
pub const MIN_TEMPERATURE: f64 = 1e-3;
/// Longest anytime budget.
pub const MAX_BUDGET_MS: u32 = 600_000;

/// How the chosen candidate is picked from the scored ones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SelectionRule {
    /// The highest utility; ties go to the lowest index.
    Argmax,
    /// A draw with probability proportional to exp(u / temperature), seeded by the request.
    Softmax { temperature: f64 },
    /// A uniform draw among the k highest utilities, seeded by the request.
    TopK { k: usize },
}

/// A selection request whose every limit holds.
#[derive(Debug, Clone)]
pub struct ValidSelectAction {
    rollouts: ValidGenerateRollouts,
    settings: ValidJudgeSettings,
    rule: SelectionRule,
    budget: Option<Duration>,
}

impl ValidSelectAction {
    /// `interpolate_to` 0 keeps the candidates' rows; `budget_ms` 0 waits for every candidate.
    pub fn new(
        rollouts: ValidGenerateRollouts,
        settings: ValidJudgeSettings,
        rule: SelectionRule,
        budget_ms: u32,
        interpolate_to: u32,
    ) -> Result<Self, EngineError> {
        let rollouts = match interpolate_to {
            0 => rollouts,
            rows => rollouts.resample(rows as usize)?,
        };
        let rule = match rule {
            SelectionRule::Argmax => SelectionRule::Argmax,
            SelectionRule::Softmax { temperature } => SelectionRule::Softmax {
                temperature: check_in_range(
                    &FieldPath::root("rule")
                        .field("softmax")
                        .field("temperature"),
                    temperature,
                    MIN_TEMPERATURE,
                    MAX_TEMPERATURE,
                )?,
            },
            SelectionRule::TopK { k } => {
                check_count(
                    &FieldPath::root("rule").field("top_k").field("k"),
                    k,
                    1,
                    rollouts.num_candidates(),
                )?;
                SelectionRule::TopK { k }
            }
        };
        if budget_ms > MAX_BUDGET_MS {
            return Err(ValidationError::new(
                "budget_ms",
                format!("must be at most {MAX_BUDGET_MS}, got {budget_ms}"),
            )
            .into());
        }
        let budget = (budget_ms > 0).then(|| Duration::from_millis(budget_ms.into()));
        Ok(Self {
            rollouts,
            settings,
            rule,
            budget,
        })
    }

    pub fn num_candidates(&self) -> usize {
        self.rollouts.num_candidates()
    }

    fn cache_key(&self, imagination: &Imagination) -> [u8; 32] {
        let mut hasher = Sha256::new();
        hasher.update(b"pelican.selection.v1");
        self.rollouts.fingerprint(&mut hasher);
        let checklist = self.settings.checklist();
        for list in [&checklist.success, &checklist.failure] {
            hasher.update((list.len() as u64).to_le_bytes());
            for item in list {
                hasher.update((item.len() as u64).to_le_bytes());
                hasher.update(item.as_bytes());
            }
        }
        for value in [self.settings.lambda(), self.settings.tau_succ()] {
            match value {
                Some(v) => {
                    hasher.update([1]);
                    hasher.update(v.to_bits().to_le_bytes());
                }
                None => hasher.update([0]),
            }
        }
        for model in imagination.models() {
            hasher.update(model.component.as_bytes());
            hasher.update(model.sha256.as_bytes());
        }
        hasher.finalize().into()
    }
}

/// Shared stage timings of one selection.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SelectionTimings {
    pub queue: Duration,
    pub render: Duration,
    pub encode: Duration,
    pub rollout: Duration,
    pub decode: Duration,
    pub score: Duration,
    pub total: Duration,
}

/// The answer to one selection.
#[derive(Debug, Clone)]
pub struct Selection {
    /// Index into the request's candidates.
    pub chosen: usize,
    pub judged: Arc<Judged>,
    pub from_cache: bool,
    pub timings: SelectionTimings,
}

impl Selection {
    /// How many candidates were rolled out and scored (fewer than requested when an anytime
    /// budget cut the work short).
    pub fn finished(&self) -> usize {
        self.judged.candidates.len()
    }
}

/// Applies `rule` to the finished candidates' utilities; `seed` drives the random rules.
pub fn choose(judged: &Judged, rule: SelectionRule, seed: u64) -> Result<usize, EngineError> {
    let scored: Vec<(usize, f64)> = judged
        .candidates
        .iter()
        .map(|c| (c.index, c.score.u))
        .collect();
    if scored.is_empty() {
        return Err(EngineError::Internal(
            "no candidate finished to choose from".into(),
        ));
    }
    let by_utility = || {
        let mut order = scored.clone();
        // Descending utility, ties by ascending index; NaN utilities sort last.
        order.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
        order
    };
    let draw = unit_draw(seed);
    Ok(match rule {
        SelectionRule::Argmax => by_utility()[0].0,
        SelectionRule::TopK { k } => {
            let order = by_utility();
            let k = k.min(order.len());
            order[((draw * k as f64) as usize).min(k - 1)].0
        }
        SelectionRule::Softmax { temperature } => {
            let max = scored.iter().map(|c| c.1).fold(f64::NEG_INFINITY, f64::max);
            let weights: Vec<f64> = scored
                .iter()
                .map(|c| ((c.1 - max) / temperature).exp())
                .collect();
            let total: f64 = weights.iter().sum();
            let mut target = draw * total;
            let mut pick = scored[scored.len() - 1].0;
            for (c, w) in scored.iter().zip(&weights) {
                if target < *w {
                    pick = c.0;
                    break;
                }
                target -= w;
            }
            pick
        }
    })
}

/// A uniform number in [0, 1) derived from the request seed (SHA-256, so it does not depend on
/// any random-number crate's stream).
fn unit_draw(seed: u64) -> f64 {
    let digest = Sha256::new()
        .chain_update(b"pelican.selection.draw")
        .chain_update(seed.to_le_bytes())
        .finalize();
    let mut bytes = [0u8; 8];
    bytes.copy_from_slice(&digest[..8]);
    (u64::from_le_bytes(bytes) >> 11) as f64 / (1u64 << 53) as f64
}

/// Bounded least-recently-used cache of complete judgements.
#[derive(Debug)]
pub struct SelectionCache {
    inner: Mutex<CacheInner>,
    max_entries: usize,
    max_bytes: usize,
}

#[derive(Debug, Default)]
struct CacheInner {
    entries: HashMap<[u8; 32], (Arc<Judged>, usize)>,
    order: VecDeque<[u8; 32]>,
    bytes: usize,
}

impl SelectionCache {
    /// A cache that holds at most `max_entries` judgements and `max_bytes` of predicted frames.
    pub fn new(max_entries: usize, max_bytes: usize) -> Self {
        Self {
            inner: Mutex::new(CacheInner::default()),
            max_entries,
            max_bytes,
        }
    }

    fn get(&self, key: &[u8; 32]) -> Option<Arc<Judged>> {
        let mut inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        let hit = inner.entries.get(key).map(|(j, _)| j.clone())?;
        if let Some(pos) = inner.order.iter().position(|k| k == key) {
            inner.order.remove(pos);
        }
        inner.order.push_back(*key);
        Some(hit)
    }

    fn insert(&self, key: [u8; 32], judged: Arc<Judged>) {
        let size: usize = judged
            .candidates
            .iter()
            .flat_map(|c| c.frames.iter())
            .map(|f| f.as_raw().len())
            .sum();
        if self.max_entries == 0 || size > self.max_bytes {
            return;
        }
        let mut inner = self.inner.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((_, old)) = inner.entries.remove(&key) {
            inner.bytes -= old;
            inner.order.retain(|k| *k != key);
        }
        while inner.entries.len() >= self.max_entries || inner.bytes + size > self.max_bytes {
            let Some(oldest) = inner.order.pop_front() else {
                break;
            };
            if let Some((_, old)) = inner.entries.remove(&oldest) {
                inner.bytes -= old;
            }
        }
        inner.entries.insert(key, (judged, size));
        inner.order.push_back(key);
        inner.bytes += size;
    }

    /// Entries held now.
    pub fn len(&self) -> usize {
        self.inner
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .entries
            .len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl Default for SelectionCache {
    /// 64 judgements and 256 MiB of frames.
    fn default() -> Self {
        Self::new(64, 256 << 20)
    }
}

/// The Best-of-N selector. Cheap to clone.
#[derive(Debug, Clone)]
pub struct Selector {
    imagination: Imagination,
    cache: Arc<SelectionCache>,
}

impl Selector {
    pub fn new(imagination: Imagination, cache: Arc<SelectionCache>) -> Self {
        Self { imagination, cache }
    }

    pub fn imagination(&self) -> &Imagination {
        &self.imagination
    }

    /// Imagines, scores and chooses. Stops at `deadline`; with a budget, counted from
    /// `received` (when the call arrived, so decoding and validation are inside it), answers
    /// by then with the candidates that finished.
    pub async fn select(
        &self,
        request: ValidSelectAction,
        deadline: Option<Instant>,
        received: Instant,
    ) -> Result<Selection, EngineError> {
        let started = received;
        let key = request.cache_key(&self.imagination);
        let seed = request.rollouts.seed();
        if let Some(judged) = self.cache.get(&key) {
            metrics::counter!("pelican_selection_cache_hits_total").increment(1);
            let chosen = choose(&judged, request.rule, seed)?;
            return Ok(Selection {
                chosen,
                judged,
                from_cache: true,
                timings: SelectionTimings {
                    total: started.elapsed(),
                    ..SelectionTimings::default()
                },
            });
        }
        let budget = request
            .budget
            .map(|length| AnytimeBudget { started, length });
        let judged = self
            .imagination
            .judge(
                JudgeRequest {
                    rollouts: request.rollouts,
                    settings: request.settings,
                    budget,
                },
                deadline,
            )
            .await?;
        let chosen = choose(&judged, request.rule, seed)?;
        let timings = stage_timings(&judged, started.elapsed());
        for (stage, took) in [
            ("render", timings.render),
            ("encode", timings.encode),
            ("rollout", timings.rollout),
            ("decode", timings.decode),
            ("score", timings.score),
            ("selection_total", timings.total),
        ] {
            metrics::histogram!("pelican_stage_seconds", "stage" => stage)
                .record(took.as_secs_f64());
        }
        let judged = Arc::new(judged);
        if judged.candidates.len() == judged.requested {
            self.cache.insert(key, judged.clone());
        }
        Ok(Selection {
            chosen,
            judged,
            from_cache: false,
            timings,
        })
    }
}

fn stage_timings(judged: &Judged, total: Duration) -> SelectionTimings {
    let first = judged.candidates.first().map(|c| c.timings);
    SelectionTimings {
        queue: first.map(|t| t.queued).unwrap_or_default(),
        render: first.map(|t| t.render).unwrap_or_default(),
        encode: first.map(|t| t.encode).unwrap_or_default(),
        rollout: judged
            .candidates
            .iter()
            .map(|c| c.timings.rollout)
            .max()
            .unwrap_or_default(),
        decode: judged.candidates.iter().map(|c| c.timings.decode).sum(),
        score: judged.scoring,
        total,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::imagination::JudgedCandidate;
    use crate::world_model::RolloutTimings;
    use pelican_models::evaluator::Score;

    fn judged(utilities: &[(usize, f64)]) -> Judged {
        Judged {
            candidates: utilities
                .iter()
                .map(|&(index, u)| JudgedCandidate {
                    index,
                    frames: vec![image::RgbImage::new(2, 2)],
                    score: Score {
                        q: u,
                        p: 0.0,
                        a: 1.0,
                        u,
                        z: u >= 0.5,
                    },
                    timings: RolloutTimings::default(),
                })
                .collect(),
            requested: utilities.len(),
            lambda: 0.5,
            tau_succ: 0.5,
            scoring: Duration::ZERO,
            models: Vec::new(),
        }
    }

    #[test]
    fn argmax_takes_the_highest_utility_and_the_lowest_index_on_ties() {
        let j = judged(&[(0, 0.2), (1, 0.9), (2, 0.9), (3, 0.1)]);
        assert_eq!(choose(&j, SelectionRule::Argmax, 7).unwrap(), 1);
        // Only finished candidates count: index 5 is the best of those that finished.
        let j = judged(&[(2, 0.3), (5, 0.8)]);
        assert_eq!(choose(&j, SelectionRule::Argmax, 0).unwrap(), 5);
    }

    #[test]
    fn top_k_draws_among_the_k_best_and_is_seeded() {
        let j = judged(&[(0, 0.1), (1, 0.9), (2, 0.8), (3, 0.2)]);
        let mut seen = std::collections::BTreeSet::new();
        for seed in 0..64 {
            let pick = choose(&j, SelectionRule::TopK { k: 2 }, seed).unwrap();
            assert!(pick == 1 || pick == 2, "picked {pick}");
            assert_eq!(
                pick,
                choose(&j, SelectionRule::TopK { k: 2 }, seed).unwrap()
            );
            seen.insert(pick);
        }
        assert_eq!(seen.len(), 2, "both of the top two are drawn over 64 seeds");
        assert_eq!(choose(&j, SelectionRule::TopK { k: 1 }, 3).unwrap(), 1);
    }

    #[test]
    fn softmax_frequencies_follow_the_utilities() {
        let j = judged(&[(0, 0.0), (1, 1.0)]);
        let rule = SelectionRule::Softmax { temperature: 0.5 };
        let n = 4000;
        let ones = (0..n)
            .filter(|&s| choose(&j, rule, s).unwrap() == 1)
            .count();
        // P(1) = e^2 / (1 + e^2) = 0.8808; 4000 draws give a standard error of 0.005.
        let p = ones as f64 / n as f64;
        assert!((p - 0.8808).abs() < 0.025, "p = {p}");
        // A cold softmax is argmax.
        let cold = SelectionRule::Softmax { temperature: 1e-3 };
        assert!((0..50).all(|s| choose(&j, cold, s).unwrap() == 1));
    }

    #[test]
    fn cache_evicts_the_least_recently_used_and_respects_the_byte_bound() {
        let cache = SelectionCache::new(2, 1 << 20);
        let (a, b, c) = ([1u8; 32], [2u8; 32], [3u8; 32]);
        cache.insert(a, Arc::new(judged(&[(0, 0.5)])));
        cache.insert(b, Arc::new(judged(&[(0, 0.6)])));
        assert!(cache.get(&a).is_some()); // a is now the most recent
        cache.insert(c, Arc::new(judged(&[(0, 0.7)])));
        assert!(cache.get(&a).is_some());
        assert!(cache.get(&b).is_none(), "b was the least recently used");
        assert_eq!(cache.len(), 2);
        // An entry larger than the whole byte budget is not kept.
        let tiny = SelectionCache::new(8, 10);
        tiny.insert(a, Arc::new(judged(&[(0, 0.5)])));
        assert!(tiny.is_empty());
    }
}
