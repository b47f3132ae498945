//! Pixels in and out of the pixel-space world model: u8 RGB frames (`[S, S, 3]`, row-major)
//! average-pooled to the work resolution in [-1, 1], joint features, and the bilinear
//! upsampling of predictions back to the frame size. Training and serving share these, so the
//! network sees the same inputs in both.

/// Average-pools one u8 frame `[s, s, 3]` by `pool` into `out` (`[s / pool, s / pool, 3]`,
/// values in [-1, 1]).
pub fn pool_frame(frame: &[u8], size: usize, pool: usize, out: &mut Vec<f32>) {
    let r = size / pool;
    let scale = 1.0 / (127.5 * (pool * pool) as f32);
    for y in 0..r {
        for x in 0..r {
            let mut acc = [0u32; 3];
            for dy in 0..pool {
                let row = (y * pool + dy) * size;
                for dx in 0..pool {
                    let p = (row + x * pool + dx) * 3;
                    for c in 0..3 {
                        acc[c] += u32::from(frame[p + c]);
                    }
                }
            }
            out.extend(acc.iter().map(|&a| a as f32 * scale - 1.0));
        }
    }
}

/// Joint features of the transition `t - 1 -> t`: `u_{t-1}`, `u_t` and `(u_t - u_{t-1})`
/// scaled by `delta_scale`, appended to `out` (`3 A` values).
pub fn joint_features(prev: &[f32], cur: &[f32], delta_scale: f32, out: &mut Vec<f32>) {
    out.extend_from_slice(prev);
    out.extend_from_slice(cur);
    out.extend(prev.iter().zip(cur).map(|(a, b)| (b - a) * delta_scale));
}

/// Bilinear upsampling (half-pixel centres, edges clamped, as `align_corners = False`) of a
/// `[r, r, 3]` frame in [-1, 1] to `[s, s, 3]` u8, rounded to the nearest level.
pub fn upsample_to_u8(frame: &[f32], r: usize, s: usize) -> Vec<u8> {
    let scale = r as f32 / s as f32;
    let coord = |i: usize| -> (usize, usize, f32) {
        let src = ((i as f32 + 0.5) * scale - 0.5).max(0.0);
        let i0 = (src.floor() as usize).min(r - 1);
        let i1 = (i0 + 1).min(r - 1);
        (i0, i1, src - i0 as f32)
    };
    let mut out = Vec::with_capacity(s * s * 3);
    for y in 0..s {
        let (y0, y1, fy) = coord(y);
        for x in 0..s {
            let (x0, x1, fx) = coord(x);
            for c in 0..3 {
                let at = |yy: usize, xx: usize| frame[(yy * r + xx) * 3 + c];
                let top = at(y0, x0) * (1.0 - fx) + at(y0, x1) * fx;
                let bottom = at(y1, x0) * (1.0 - fx) + at(y1, x1) * fx;
                let v = top * (1.0 - fy) + bottom * fy;
                out.push(((v.clamp(-1.0, 1.0) + 1.0) * 127.5).round() as u8);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pooling_averages_blocks_into_the_unit_range() {
        // 4x4 frame, left half black, right half white, pooled by 2.
        let frame: Vec<u8> = (0..16)
            .flat_map(|i| {
                let v = if i % 4 >= 2 { 255 } else { 0 };
                [v, v, v]
            })
            .collect();
        let mut out = Vec::new();
        pool_frame(&frame, 4, 2, &mut out);
        assert_eq!(out.len(), 12);
        assert_eq!(&out[0..3], &[-1.0, -1.0, -1.0]);
        assert_eq!(&out[3..6], &[1.0, 1.0, 1.0]);
    }

    #[test]
    fn upsampling_a_constant_frame_keeps_it_and_edges_interpolate() {
        let flat = vec![0.0f32; 2 * 2 * 3];
        assert!(upsample_to_u8(&flat, 2, 4).iter().all(|&v| v == 128));
        // A 2x1 ramp (-1 then 1) upsampled to 4: clamped ends, interpolated middle.
        let ramp = [
            -1.0f32, -1.0, -1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0, 1.0, 1.0, 1.0,
        ];
        let up = upsample_to_u8(&ramp, 2, 4);
        let row: Vec<u8> = (0..4).map(|x| up[x * 3]).collect();
        assert_eq!(row, vec![0, 64, 191, 255]);
    }

    #[test]
    fn joint_features_hold_both_rows_and_the_scaled_delta() {
        let mut out = Vec::new();
        joint_features(&[1.0, 2.0], &[1.5, 1.0], 10.0, &mut out);
        assert_eq!(out, vec![1.0, 2.0, 1.5, 1.0, 5.0, -10.0]);
    }
}
