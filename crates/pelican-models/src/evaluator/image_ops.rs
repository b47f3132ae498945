//! Pixel operations of the Qwen3-VL processors, reproduced bit for bit: `smart_resize` (image
//! and video variants), antialiased bicubic resampling of uint8 frames in the fixed-point form
//! torch uses on CPU (the PIL algorithm: separable, horizontal pass first, int16 weights), fused
//! rescale + normalise, and cutting into (channel, temporal, row, col) patches laid out in
//! merge blocks.

use super::error::EvaluatorError;

/// One RGB frame, 8 bits per channel, row-major `height x width x 3`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbFrame {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl RgbFrame {
    /// Wraps `data` (HWC, RGB), checking its length.
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Result<Self, EvaluatorError> {
        if width == 0 || height == 0 || data.len() != width * height * 3 {
            return Err(EvaluatorError::input(
                "frame",
                format!(
                    "{width} x {height} RGB needs {} bytes, got {}",
                    width * height * 3,
                    data.len()
                ),
            ));
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }
}

/// Python's `round()` (ties to even) of a non-negative ratio.
fn py_round(x: f64) -> usize {
    let f = x.floor();
    let d = x - f;
    let r = if d > 0.5 || (d == 0.5 && (f as i64) % 2 != 0) {
        f + 1.0
    } else {
        f
    };
    r.max(0.0) as usize
}

fn aspect_check(height: usize, width: usize) -> Result<(), EvaluatorError> {
    let (hi, lo) = (height.max(width) as f64, height.min(width) as f64);
    if hi / lo > 200.0 {
        return Err(EvaluatorError::input(
            "frame",
            format!("aspect ratio {} exceeds 200", hi / lo),
        ));
    }
    Ok(())
}

/// Qwen2-VL image `smart_resize`: dimensions divisible by `factor`, area within
/// [`min_pixels`, `max_pixels`], aspect ratio kept as closely as possible.
pub fn smart_resize_image(
    height: usize,
    width: usize,
    factor: usize,
    min_pixels: usize,
    max_pixels: usize,
) -> Result<(usize, usize), EvaluatorError> {
    aspect_check(height, width)?;
    let (h, w, f) = (height as f64, width as f64, factor as f64);
    let mut h_bar = py_round(h / f) * factor;
    let mut w_bar = py_round(w / f) * factor;
    if h_bar * w_bar > max_pixels {
        let beta = ((h * w) / max_pixels as f64).sqrt();
        h_bar = factor.max(((h / beta / f).floor() as usize) * factor);
        w_bar = factor.max(((w / beta / f).floor() as usize) * factor);
    } else if h_bar * w_bar < min_pixels {
        let beta = (min_pixels as f64 / (h * w)).sqrt();
        h_bar = ((h * beta / f).ceil() as usize) * factor;
        w_bar = ((w * beta / f).ceil() as usize) * factor;
    }
    Ok((h_bar, w_bar))
}

/// Qwen3-VL video `smart_resize`: like the image version with the frame count (rounded up to the
/// temporal patch) inside the pixel budget, and frames smaller than `factor` scaled up first.
pub fn smart_resize_video(
    num_frames: usize,
    height: usize,
    width: usize,
    temporal_factor: usize,
    factor: usize,
    min_pixels: usize,
    max_pixels: usize,
) -> Result<(usize, usize), EvaluatorError> {
    if num_frames < temporal_factor {
        return Err(EvaluatorError::input(
            "frames",
            format!(
                "{num_frames} frames; at least temporal_patch_size = {temporal_factor} are needed"
            ),
        ));
    }
    let (mut h, mut w) = (height as f64, width as f64);
    let f = factor as f64;
    if height < factor || width < factor {
        let scale = (f / h).max(f / w);
        h = (h * scale).trunc();
        w = (w * scale).trunc();
    }
    aspect_check(h as usize, w as usize)?;
    let mut h_bar = py_round(h / f) * factor;
    let mut w_bar = py_round(w / f) * factor;
    let t_bar = num_frames.div_ceil(temporal_factor) * temporal_factor;
    if t_bar * h_bar * w_bar > max_pixels {
        let beta = ((t_bar as f64 * h * w) / max_pixels as f64).sqrt();
        h_bar = factor.max(((h / beta / f).floor() as usize) * factor);
        w_bar = factor.max(((w / beta / f).floor() as usize) * factor);
    } else if t_bar * h_bar * w_bar < min_pixels {
        let beta = (min_pixels as f64 / (t_bar as f64 * h * w)).sqrt();
        h_bar = ((h * beta / f).ceil() as usize) * factor;
        w_bar = ((w * beta / f).ceil() as usize) * factor;
    }
    Ok((h_bar, w_bar))
}

/// Bicubic kernel with a = -0.5 (the antialiased variant's coefficient, as PIL).
fn bicubic(x: f64) -> f64 {
    let a = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        (((x - 5.0) * x + 8.0) * x - 4.0) * a
    } else {
        0.0
    }
}

/// Per output index: first input index and int16 fixed-point weights, plus the precision.
struct Taps {
    start: Vec<usize>,
    weights: Vec<Vec<i32>>,
    precision: u32,
}

fn taps(in_size: usize, out_size: usize) -> Taps {
    let scale = in_size as f64 / out_size as f64;
    let support = if scale >= 1.0 { 2.0 * scale } else { 2.0 };
    let invscale = if scale >= 1.0 { 1.0 / scale } else { 1.0 };
    let mut start = Vec::with_capacity(out_size);
    let mut float_w: Vec<Vec<f64>> = Vec::with_capacity(out_size);
    let mut max_w = 0.0f64;
    for i in 0..out_size {
        let center = scale * (i as f64 + 0.5);
        let xmin = ((center - support + 0.5).trunc() as i64).max(0) as usize;
        let xmax = ((center + support + 0.5).trunc() as i64).min(in_size as i64) as usize;
        let mut w: Vec<f64> = (xmin..xmax)
            .map(|j| bicubic((j as f64 - center + 0.5) * invscale))
            .collect();
        let total: f64 = w.iter().sum();
        if total != 0.0 {
            for x in &mut w {
                *x /= total;
            }
        }
        max_w = w.iter().copied().fold(max_w, f64::max);
        start.push(xmin);
        float_w.push(w);
    }
    let mut precision = 0u32;
    while precision < 22 {
        let next = (0.5 + max_w * f64::from(1u32 << (precision + 1))) as i64;
        if next >= 1 << 15 {
            break;
        }
        precision += 1;
    }
    let one = f64::from(1u32 << precision);
    let weights = float_w
        .into_iter()
        .map(|w| {
            w.into_iter()
                .map(|v| {
                    if v < 0.0 {
                        (-0.5 + v * one) as i32
                    } else {
                        (0.5 + v * one) as i32
                    }
                })
                .collect()
        })
        .collect();
    Taps {
        start,
        weights,
        precision,
    }
}

fn clip8(acc: i64, precision: u32) -> u8 {
    (acc >> precision).clamp(0, 255) as u8
}

/// One separable pass over an `h x w` RGB image: along rows (`horizontal`) to `out` columns,
/// or along columns to `out` rows.
fn resample_pass(data: &[u8], h: usize, w: usize, out: usize, horizontal: bool) -> Vec<u8> {
    let (n_in, lines) = if horizontal { (w, h) } else { (h, w) };
    let (oh, ow) = if horizontal { (h, out) } else { (out, w) };
    let src = |line: usize, k: usize| {
        if horizontal {
            line * w + k
        } else {
            k * w + line
        }
    };
    let dst = |line: usize, k: usize| {
        if horizontal {
            line * ow + k
        } else {
            k * ow + line
        }
    };
    let t = taps(n_in, out);
    let bias = 1i64 << (t.precision - 1);
    let mut res = vec![0u8; oh * ow * 3];
    for line in 0..lines {
        for (o, weights) in t.weights.iter().enumerate() {
            for c in 0..3 {
                let mut acc = bias;
                for (k, wt) in weights.iter().enumerate() {
                    acc += i64::from(*wt) * i64::from(data[src(line, t.start[o] + k) * 3 + c]);
                }
                res[dst(line, o) * 3 + c] = clip8(acc, t.precision);
            }
        }
    }
    res
}

/// Resizes an RGB frame with antialiased bicubic resampling (horizontal pass, then vertical),
/// as torch's uint8 `interpolate(mode="bicubic", antialias=True)`. Same size returns a copy.
pub fn resize_bicubic_aa(frame: &RgbFrame, out_h: usize, out_w: usize) -> RgbFrame {
    let (h, w) = (frame.height, frame.width);
    let mut data = frame.data.clone();
    if out_w != w {
        data = resample_pass(&data, h, w, out_w, true);
    }
    if out_h != h {
        data = resample_pass(&data, h, out_w, out_h, false);
    }
    RgbFrame {
        width: out_w,
        height: out_h,
        data,
    }
}

/// Rescale + normalise constants fused as transformers does: (x - mean / r) / (std / r) in f32.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Normalise {
    mean: [f32; 3],
    std: [f32; 3],
}

impl Normalise {
    pub fn new(
        do_rescale: bool,
        rescale_factor: f64,
        do_normalize: bool,
        mean: [f64; 3],
        std: [f64; 3],
    ) -> Self {
        let (m, s) = match (do_rescale, do_normalize) {
            (true, true) => (
                mean.map(|v| v * (1.0 / rescale_factor)),
                std.map(|v| v * (1.0 / rescale_factor)),
            ),
            (false, true) => (mean, std),
            (true, false) => ([0.0; 3], [1.0 / rescale_factor; 3]),
            (false, false) => ([0.0; 3], [1.0; 3]),
        };
        Self {
            mean: m.map(|v| v as f32),
            std: s.map(|v| v as f32),
        }
    }

    fn apply(&self, c: usize, v: u8) -> f32 {
        (f32::from(v) - self.mean[c]) / self.std[c]
    }
}

/// Cuts equally sized frames into patches of `3 * temporal * patch * patch` values in the order
/// (channel, temporal, row, col); patches run over (time group, block row, block col, row in
/// block, col in block). The last frame is repeated up to a multiple of `temporal`.
/// Returns the values and the grid (t, h, w) in patches.
pub fn patchify(
    frames: &[RgbFrame],
    norm: &Normalise,
    patch: usize,
    temporal: usize,
    merge: usize,
) -> Result<(Vec<f32>, [usize; 3]), EvaluatorError> {
    let first = frames
        .first()
        .ok_or_else(|| EvaluatorError::input("frames", "no frames"))?;
    let (h, w) = (first.height, first.width);
    if frames.iter().any(|f| f.height != h || f.width != w) {
        return Err(EvaluatorError::input(
            "frames",
            "frames of one video must share one size",
        ));
    }
    if !h.is_multiple_of(patch * merge) || !w.is_multiple_of(patch * merge) {
        return Err(EvaluatorError::input(
            "frames",
            format!(
                "{h} x {w} is not a multiple of patch * merge = {}",
                patch * merge
            ),
        ));
    }
    let gt = frames.len().div_ceil(temporal);
    let (gh, gw) = (h / patch, w / patch);
    let frame = |i: usize| &frames[i.min(frames.len() - 1)];
    let mut out = Vec::with_capacity(gt * gh * gw * 3 * temporal * patch * patch);
    for t in 0..gt {
        for bh in 0..gh / merge {
            for bw in 0..gw / merge {
                for mh in 0..merge {
                    for mw in 0..merge {
                        let (py, px) = ((bh * merge + mh) * patch, (bw * merge + mw) * patch);
                        for c in 0..3 {
                            for tp in 0..temporal {
                                let f = frame(t * temporal + tp);
                                for y in 0..patch {
                                    let row = (py + y) * w;
                                    for x in 0..patch {
                                        out.push(norm.apply(c, f.data[(row + px + x) * 3 + c]));
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    Ok((out, [gt, gh, gw]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn python_rounding_is_half_to_even() {
        assert_eq!(py_round(2.5), 2);
        assert_eq!(py_round(3.5), 4);
        assert_eq!(py_round(2.25), 2);
        assert_eq!(py_round(2.75), 3);
    }

    #[test]
    fn smart_resize_examples() {
        // 50 x 70 with factor 32 -> round to 64 x 64, inside [1024, 8192].
        assert_eq!(
            smart_resize_image(50, 70, 32, 1024, 8192).unwrap(),
            (64, 64)
        );
        // too large: scaled down below max_pixels.
        let (h, w) = smart_resize_image(480, 640, 32, 1024, 64 * 64 * 4).unwrap();
        assert!(
            h * w <= 64 * 64 * 4 && h % 32 == 0 && w % 32 == 0,
            "{h} {w}"
        );
        // video: 5 frames of 40 x 72 -> 32 x 64 (t rounds to 6, 6 * 32 * 64 within budget).
        assert_eq!(
            smart_resize_video(5, 40, 72, 2, 32, 1024, 65536).unwrap(),
            (32, 64)
        );
        assert!(smart_resize_video(1, 40, 72, 2, 32, 1024, 65536).is_err());
    }

    #[test]
    fn resize_keeps_constant_images_constant() {
        let f = RgbFrame::new(7, 5, vec![77; 7 * 5 * 3]).unwrap();
        let r = resize_bicubic_aa(&f, 12, 3);
        assert_eq!((r.height, r.width), (12, 3));
        assert!(r.data.iter().all(|&v| v == 77));
    }
}
