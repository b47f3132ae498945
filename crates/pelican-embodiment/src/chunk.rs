//! Chunk tools: resampling a policy's action chunk to the frame count the world model renders
//! (report Sec. 4.8: "each chunk is interpolated to 21 configurations, including the current
//! configuration at the conditioning frame") and the inputs of the action-value encoder
//! (report Sec. 3.3, docs/ARCHITECTURE.md "Contracts", action-value encoding: s = a_0, delta_t = (a_t - a_{t-1}) * eta,
//! deltas grouped in chunks of r_t).

use crate::error::{Result, invalid};
use crate::layout::{UNIFIED_DIM, UnifiedRow};

/// Frames per world-model clip in the report's policy-improvement loop (Sec. 4.8).
pub const REPORT_CLIP_FRAMES: usize = 21;
/// The tokenizer's temporal compression factor r_t.
pub const TEMPORAL_FACTOR: usize = 4;

fn check_rows<'a>(
    field: &'static str,
    rows: impl Iterator<Item = &'a [f64]>,
    width: usize,
) -> Result<()> {
    for (i, row) in rows.enumerate() {
        if row.len() != width {
            return Err(invalid(
                field,
                format!("row {i} has {} values, expected {width}", row.len()),
            ));
        }
        if let Some(c) = row.iter().position(|v| !v.is_finite()) {
            return Err(invalid(field, format!("row {i}, column {c} is not finite")));
        }
    }
    Ok(())
}

/// Resamples the polyline `[current, chunk_0, ..., chunk_{n-1}]` (knots equally spaced in time)
/// to `k` configurations by linear interpolation per dimension. The first output is `current`,
/// the last is the chunk's final configuration. Works on unified rows or URDF-order rows.
pub fn interpolate_chunk(
    current: &[f64],
    chunk: &[impl AsRef<[f64]>],
    k: usize,
) -> Result<Vec<Vec<f64>>> {
    if k < 2 {
        return Err(invalid(
            "k",
            format!("need at least 2 configurations, got {k}"),
        ));
    }
    if chunk.is_empty() {
        return Err(invalid("chunk", "the policy chunk is empty"));
    }
    let width = current.len();
    check_rows("current", std::iter::once(current), width)?;
    check_rows("chunk", chunk.iter().map(|r| r.as_ref()), width)?;
    let knot = |i: usize| -> &[f64] {
        if i == 0 {
            current
        } else {
            chunk[i - 1].as_ref()
        }
    };
    let segments = chunk.len();
    Ok((0..k)
        .map(|i| {
            let s = i as f64 * segments as f64 / (k - 1) as f64;
            let lo = (s.floor() as usize).min(segments - 1);
            let t = s - lo as f64;
            let (a, b) = (knot(lo), knot(lo + 1));
            a.iter().zip(b).map(|(x, y)| x + (y - x) * t).collect()
        })
        .collect())
}

/// Inputs of the action-value encoder for one clip.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionValueInputs {
    /// s = a_0 (28 values).
    pub state: UnifiedRow,
    /// ceil(T / r_t) chunks, each the concatenation of r_t scaled deltas (r_t * 28 values).
    pub delta_chunks: Vec<Vec<f64>>,
    /// How many zero delta vectors pad the final chunk (0 when r_t divides T).
    pub padded: usize,
}

impl ActionValueInputs {
    /// Number of action tokens T_a = 1 + ceil(T / r_t).
    pub fn tokens(&self) -> usize {
        1 + self.delta_chunks.len()
    }
}

/// Builds s = a_0 and delta_t = (a_t - a_{t-1}) * eta for t = 1..T, grouped into chunks of
/// `r_t`. When r_t does not divide T the final chunk is padded with zero deltas ("no motion");
/// this padding is an assumption documented in `reference/world-model-notes.md`, the report
/// only says the final chunk is padded.
pub fn action_value_inputs(
    rows: &[UnifiedRow],
    eta: &UnifiedRow,
    r_t: usize,
) -> Result<ActionValueInputs> {
    if r_t == 0 {
        return Err(invalid("r_t", "the temporal factor must be at least 1"));
    }
    let first = rows
        .first()
        .ok_or_else(|| invalid("rows", "need at least the conditioning frame"))?;
    check_rows("rows", rows.iter().map(|r| r.as_slice()), UNIFIED_DIM)?;
    check_rows("eta", std::iter::once(eta.as_slice()), UNIFIED_DIM)?;
    let deltas: Vec<[f64; UNIFIED_DIM]> = rows
        .windows(2)
        .map(|w| std::array::from_fn(|d| (w[1][d] - w[0][d]) * eta[d]))
        .collect();
    let n_chunks = deltas.len().div_ceil(r_t);
    let padded = n_chunks * r_t - deltas.len();
    let delta_chunks = (0..n_chunks)
        .map(|c| {
            let mut chunk = Vec::with_capacity(r_t * UNIFIED_DIM);
            for t in c * r_t..(c + 1) * r_t {
                match deltas.get(t) {
                    Some(d) => chunk.extend_from_slice(d),
                    None => chunk.extend(std::iter::repeat_n(0.0, UNIFIED_DIM)),
                }
            }
            chunk
        })
        .collect();
    Ok(ActionValueInputs {
        state: *first,
        delta_chunks,
        padded,
    })
}

/// A default eta: 1 / std of the per-dimension deltas over a set of clips (the suggestion of
/// `reference/world-model-notes.md`; the report does not give eta). Dimensions whose delta std
/// is below `min_std` (unused slots, constant joints) get eta = 1.
pub fn eta_from_delta_std(clips: &[Vec<UnifiedRow>], min_std: f64) -> Result<UnifiedRow> {
    if !(min_std.is_finite() && min_std > 0.0) {
        return Err(invalid(
            "min_std",
            format!("must be finite and > 0, got {min_std}"),
        ));
    }
    let mut sum = [0.0; UNIFIED_DIM];
    let mut sum_sq = [0.0; UNIFIED_DIM];
    let mut n = 0usize;
    for clip in clips {
        check_rows("clips", clip.iter().map(|r| r.as_slice()), UNIFIED_DIM)?;
        for w in clip.windows(2) {
            for d in 0..UNIFIED_DIM {
                let delta = w[1][d] - w[0][d];
                sum[d] += delta;
                sum_sq[d] += delta * delta;
            }
            n += 1;
        }
    }
    if n < 2 {
        return Err(invalid("clips", format!("need at least 2 deltas, got {n}")));
    }
    Ok(std::array::from_fn(|d| {
        let mean = sum[d] / n as f64;
        let var = (sum_sq[d] / n as f64 - mean * mean).max(0.0);
        let std = var.sqrt();
        if std < min_std { 1.0 } else { 1.0 / std }
    }))
}
