//! Anti-aliased RGB8 rasterization of thick line segments (capsules) and discs.
//!
//! Coverage of a pixel is `clamp(r + 0.5 - d, 0, 1)` where `d` is the distance of the pixel
//! centre to the primitive and `r` its radius (half the line width): a one-pixel linear ramp at
//! the edge. Pixel (i, j) has its centre at (i, j), as in OpenCV. Colours are composited
//! source-over in 8-bit fixed point: p' = p + ((c - p) a) / 256 with a = round(256 coverage).
//!
//! Speed (see `benches/render.rs`): primitives are scanned along the axis that gives the longest
//! spans (rows for flat lines and discs, columns for steep lines), each span covers only the
//! pixels the primitive can reach, the distance is updated incrementally per pixel, and the
//! canvas remembers which 16x16 tiles were written so that the next frame clears only those
//! tiles instead of the whole image.

use crate::error::{Result, invalid};

/// An RGB colour.
pub type Rgb = [u8; 3];

/// Tile height for dirty tracking (px); the tile width is chosen so a tile row fits a u64.
const TILE_H: usize = 16;

/// An RGB8 frame buffer that tracks the tiles drawn since the last clear.
#[derive(Debug, Clone)]
pub struct Canvas {
    width: usize,
    height: usize,
    data: Vec<u8>,
    /// log2 of the tile width (a power of two, so that marking needs no division).
    tile_shift: u32,
    /// One bit per tile of each tile row: drawn since the last clear.
    dirty: Vec<u64>,
}

impl Canvas {
    /// A black canvas.
    pub fn new(width: u32, height: u32) -> Result<Self> {
        if width == 0 || height == 0 || width > 16384 || height > 16384 {
            return Err(invalid(
                "width/height",
                format!("frame size must be 1..=16384 per side, got {width}x{height}"),
            ));
        }
        let (w, h) = (width as usize, height as usize);
        Ok(Self {
            width: w,
            height: h,
            data: vec![0; w * h * 3],
            tile_shift: w.div_ceil(64).max(16).next_power_of_two().trailing_zeros(),
            dirty: vec![0; h.div_ceil(TILE_H)],
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width as u32
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height as u32
    }

    /// Row-major RGB8 bytes.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// Copies the canvas into an `image` buffer.
    pub fn to_image(&self) -> image::RgbImage {
        image::RgbImage::from_raw(self.width as u32, self.height as u32, self.data.clone())
            .unwrap_or_else(|| image::RgbImage::new(self.width as u32, self.height as u32))
    }

    /// Sets every tile drawn since the last clear back to black.
    pub fn clear(&mut self) {
        let row_bytes = self.width * 3;
        let tile_bytes = (1usize << self.tile_shift) * 3;
        for ty in 0..self.dirty.len() {
            let mut mask = std::mem::take(&mut self.dirty[ty]);
            while mask != 0 {
                let tx = mask.trailing_zeros() as usize;
                mask &= mask - 1;
                let x0 = tx * tile_bytes;
                let x1 = (x0 + tile_bytes).min(row_bytes);
                let y1 = ((ty + 1) * TILE_H).min(self.height);
                for y in ty * TILE_H..y1 {
                    self.data[y * row_bytes + x0..y * row_bytes + x1].fill(0);
                }
            }
        }
    }

    /// Replaces the whole canvas with an RGB8 background of the same size (overlay mode).
    pub fn load_background(&mut self, rgb: &[u8]) -> Result<()> {
        if rgb.len() != self.data.len() {
            return Err(invalid(
                "background",
                format!(
                    "expected {}x{} RGB8 ({} bytes), got {} bytes",
                    self.width,
                    self.height,
                    self.data.len(),
                    rgb.len()
                ),
            ));
        }
        self.data.copy_from_slice(rgb);
        self.dirty.fill(0);
        Ok(())
    }

    /// Marks pixels x0..=x1 of row y as drawn.
    #[inline]
    fn mark_row(&mut self, y: usize, x0: usize, x1: usize) {
        let (t0, t1) = (x0 >> self.tile_shift, x1 >> self.tile_shift);
        self.dirty[y / TILE_H] |= (u64::MAX >> (63 - t1)) & (u64::MAX << t0);
    }

    /// Marks pixels y0..=y1 of column x as drawn.
    #[inline]
    fn mark_column(&mut self, x: usize, y0: usize, y1: usize) {
        let bit = 1u64 << (x >> self.tile_shift);
        for mask in &mut self.dirty[y0 / TILE_H..=y1 / TILE_H] {
            *mask |= bit;
        }
    }

    /// An anti-aliased filled disc of `radius` pixels centred at (cx, cy).
    pub fn disc(&mut self, cx: f32, cy: f32, radius: f32, colour: Rgb) {
        let outer = radius + 0.5;
        if !(cx.is_finite() && cy.is_finite() && outer > 0.0) {
            return;
        }
        let Some((y0, y1)) = span(cy - outer, cy + outer, self.height) else {
            return;
        };
        // pixels with d <= outer - 1 are fully covered: compare squared distances, no sqrt
        let full2 = if outer > 1.0 {
            (outer - 1.0) * (outer - 1.0)
        } else {
            -1.0
        };
        let row_bytes = self.width * 3;
        for y in y0..=y1 {
            let dy = y as f32 - cy;
            let dy2 = dy * dy;
            let half = (outer * outer - dy2).max(0.0).sqrt();
            let Some((x0, x1)) = span(cx - half, cx + half, self.width) else {
                continue;
            };
            self.mark_row(y, x0, x1);
            let mut dx = x0 as f32 - cx;
            let start = y * row_bytes + x0 * 3;
            for px in self.data[start..start + (x1 - x0 + 1) * 3].chunks_exact_mut(3) {
                let d2 = dx * dx + dy2;
                let coverage = if d2 <= full2 { 1.0 } else { outer - d2.sqrt() };
                blend(px, colour, coverage);
                dx += 1.0;
            }
        }
    }

    /// An anti-aliased line segment of `width` pixels with round caps from a to b.
    pub fn line(&mut self, a: [f32; 2], b: [f32; 2], width: f32, colour: Rgb) {
        let radius = 0.5 * width;
        let outer = radius + 0.5;
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = (dx * dx + dy * dy).sqrt();
        if !(len.is_finite() && a[0].is_finite() && a[1].is_finite()) || outer <= 0.0 {
            return;
        }
        if len < 1e-3 {
            self.disc(a[0], a[1], radius, colour);
            return;
        }
        if dy.abs() <= dx.abs() {
            self.scan_line(a, b, len, outer, colour, false);
        } else {
            // steep: scan columns, spans run down the image
            self.scan_line([a[1], a[0]], [b[1], b[0]], len, outer, colour, true);
        }
    }

    /// Scans a capsule given in (v, u) coordinates: u is the scanned axis (rows, or columns
    /// when `columns`), v runs along each span. With along = dir_v rv + dir_u ru and
    /// across = -dir_u rv + dir_v ru (rv, ru relative to a), the capsule lies in the rectangle
    /// along in [-outer, len + outer], across in [-outer, outer], whose span ends are linear in
    /// ru; the distance to the segment is |(max(-along, along - len, 0), across)|.
    fn scan_line(
        &mut self,
        a: [f32; 2],
        b: [f32; 2],
        len: f32,
        outer: f32,
        colour: Rgb,
        columns: bool,
    ) {
        let (su, sv) = if columns {
            (self.width, self.height)
        } else {
            (self.height, self.width)
        };
        let Some((u0, u1)) = span(a[1].min(b[1]) - outer, a[1].max(b[1]) + outer, su) else {
            return;
        };
        let (ev, eu) = ((b[0] - a[0]) / len, (b[1] - a[1]) / len);
        let along = SpanBounds::new(ev, eu, -outer, len + outer);
        let across = SpanBounds::new(-eu, ev, -outer, outer);
        let v_max = (sv - 1) as f32;
        let row_bytes = self.width * 3;
        let (u_step, v_step) = if columns {
            (3, row_bytes)
        } else {
            (row_bytes, 3)
        };
        for u in u0..=u1 {
            let ru = u as f32 - a[1];
            let lo = (a[0] + along.lo(ru).max(across.lo(ru))).max(0.0);
            let hi = (a[0] + along.hi(ru).min(across.hi(ru))).min(v_max);
            if lo > hi {
                continue;
            }
            let first = lo as usize;
            let v0 = first + usize::from((first as f32) < lo);
            let v1 = hi as usize;
            if v0 > v1 {
                continue;
            }
            if columns {
                self.mark_column(u, v0, v1);
            } else {
                self.mark_row(u, v0, v1);
            }
            let rv = v0 as f32 - a[0];
            let mut t_along = ev * rv + eu * ru;
            let mut t_across = -eu * rv + ev * ru;
            let start = u * u_step + v0 * v_step;
            let end = start + (v1 - v0) * v_step + 3;
            let mut shade = |px: &mut [u8]| {
                let beyond = (-t_along).max(t_along - len).max(0.0);
                let d = if beyond > 0.0 {
                    (beyond * beyond + t_across * t_across).sqrt()
                } else {
                    t_across.abs()
                };
                blend(px, colour, outer - d);
                t_along += ev;
                t_across -= eu;
            };
            if columns {
                self.data[start..end]
                    .chunks_mut(v_step)
                    .for_each(|c| shade(&mut c[..3]));
            } else {
                self.data[start..end].chunks_exact_mut(3).for_each(shade);
            }
        }
    }
}

/// Source-over blend of `colour` at `coverage` (clamped to [0, 1]) into one RGB8 pixel, in
/// 8-bit fixed point (coverage 1 writes `colour` exactly, 0 keeps the pixel).
#[inline(always)]
fn blend(px: &mut [u8], colour: Rgb, coverage: f32) {
    // round(256 * coverage) through the float mantissa: 1.5 * 2^23 + x has x in its low bits
    let a = ((coverage.clamp(0.0, 1.0) * 256.0 + 12_582_912.0).to_bits() & 0x1ff) as i32;
    for (p, &c) in px.iter_mut().zip(&colour) {
        let old = i32::from(*p);
        *p = (old + (((i32::from(c) - old) * a) >> 8)) as u8;
    }
}

/// Integer range [ceil(lo), floor(hi)] clipped to 0..n (None when empty), without libm calls.
#[inline]
fn span(lo: f32, hi: f32, n: usize) -> Option<(usize, usize)> {
    let max = (n - 1) as f32;
    if !(hi >= 0.0 && lo <= max && lo <= hi) {
        return None;
    }
    let (lo, hi) = (lo.max(0.0), hi.min(max));
    let mut first = lo as usize;
    if (first as f32) < lo {
        first += 1;
    }
    let last = hi as usize;
    (first <= last).then_some((first, last))
}

/// The rv values with `k * rv + m * ru` in [lo, hi] are [lo + slope ru, hi + slope ru].
/// For k = 0 the scanned range already lies inside the band, so the bounds are infinite.
#[derive(Debug, Clone, Copy)]
struct SpanBounds {
    lo: f32,
    hi: f32,
    slope: f32,
}

impl SpanBounds {
    fn new(k: f32, m: f32, lo: f32, hi: f32) -> Self {
        if k.abs() < 1e-6 {
            return Self {
                lo: f32::NEG_INFINITY,
                hi: f32::INFINITY,
                slope: 0.0,
            };
        }
        let (a, b) = (lo / k, hi / k);
        Self {
            lo: a.min(b),
            hi: a.max(b),
            slope: -m / k,
        }
    }

    #[inline]
    fn lo(&self, ru: f32) -> f32 {
        self.lo + self.slope * ru
    }

    #[inline]
    fn hi(&self, ru: f32) -> f32 {
        self.hi + self.slope * ru
    }
}
