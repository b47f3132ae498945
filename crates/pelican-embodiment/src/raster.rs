//! Anti-aliased RGB8 rasterization of thick line segments (capsules) and discs.
//!
//! Coverage of a pixel is `clamp(r + 0.5 - d, 0, 1)` where `d` is the distance of the pixel
//! centre to the primitive and `r` its radius (half the line width): a one-pixel linear ramp at
//! the edge. Pixel (i, j) has its centre at (i, j), as in OpenCV. Colours are composited
//! source-over in 8-bit fixed point.
//!
//! Speed (see `benches/render.rs`): only the pixels of each row that the primitive can cover are
//! visited (row spans whose ends are linear in the row), the per-pixel distance is updated
//! incrementally and blended without branches, and the canvas remembers which span of each row
//! was written so that the next frame clears only those pixels instead of the whole image.
//! (A two-pass vectorized row pipeline was measured slower: spans of 3-5 px lines are too short.)

use crate::error::{Result, invalid};

/// An RGB colour.
pub type Rgb = [u8; 3];

/// An RGB8 frame buffer that tracks the pixels drawn since the last clear.
#[derive(Debug, Clone)]
pub struct Canvas {
    width: usize,
    height: usize,
    data: Vec<u8>,
    /// Per row: half-open x span written since the last clear (start > end when clean).
    dirty: Vec<(u32, u32)>,
    dirty_rows: (usize, usize),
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
            dirty: vec![(u32::MAX, 0); h],
            dirty_rows: (usize::MAX, 0),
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

    /// Sets every pixel drawn since the last clear back to black.
    pub fn clear(&mut self) {
        let (lo, hi) = self.dirty_rows;
        if lo <= hi {
            for y in lo..=hi {
                let (x0, x1) = self.dirty[y];
                if x0 < x1 {
                    let row = y * self.width * 3;
                    self.data[row + x0 as usize * 3..row + x1 as usize * 3].fill(0);
                }
                self.dirty[y] = (u32::MAX, 0);
            }
        }
        self.dirty_rows = (usize::MAX, 0);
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
        self.dirty.fill((u32::MAX, 0));
        self.dirty_rows = (usize::MAX, 0);
        Ok(())
    }

    fn mark(&mut self, y: usize, x0: usize, x1: usize) {
        let span = &mut self.dirty[y];
        span.0 = span.0.min(x0 as u32);
        span.1 = span.1.max(x1 as u32);
        self.dirty_rows.0 = self.dirty_rows.0.min(y);
        self.dirty_rows.1 = self.dirty_rows.1.max(y);
    }

    /// Visible row range of a primitive spanning [ymin, ymax] (None when off-screen).
    fn rows(&self, ymin: f32, ymax: f32) -> Option<(usize, usize)> {
        span(ymin, ymax, self.height)
    }

    /// Visible pixel range of a row span [xmin, xmax] (None when empty).
    fn cols(&self, xmin: f32, xmax: f32) -> Option<(usize, usize)> {
        span(xmin, xmax, self.width)
    }

    /// The pixels x0..=x1 of row y, marked as drawn.
    #[inline]
    fn row_pixels(&mut self, y: usize, x0: usize, x1: usize) -> &mut [u8] {
        self.mark(y, x0, x1 + 1);
        let row = y * self.width * 3;
        &mut self.data[row + x0 * 3..row + (x1 + 1) * 3]
    }

    /// An anti-aliased filled disc of `radius` pixels centred at (cx, cy).
    pub fn disc(&mut self, cx: f32, cy: f32, radius: f32, color: Rgb) {
        let outer = radius + 0.5;
        if !(cx.is_finite() && cy.is_finite() && outer > 0.0) {
            return;
        }
        let Some((y0, y1)) = self.rows(cy - outer, cy + outer) else {
            return;
        };
        // pixels with d <= outer - 1 are fully covered: compare squared distances, no sqrt
        let full2 = if outer > 1.0 {
            (outer - 1.0) * (outer - 1.0)
        } else {
            -1.0
        };
        for y in y0..=y1 {
            let dy = y as f32 - cy;
            let dy2 = dy * dy;
            let half = (outer * outer - dy2).max(0.0).sqrt();
            let Some((x0, x1)) = self.cols(cx - half, cx + half) else {
                continue;
            };
            let mut dx = x0 as f32 - cx;
            for px in self.row_pixels(y, x0, x1).chunks_exact_mut(3) {
                let d2 = dx * dx + dy2;
                let coverage = if d2 <= full2 { 1.0 } else { outer - d2.sqrt() };
                blend(px, color, coverage);
                dx += 1.0;
            }
        }
    }

    /// An anti-aliased line segment of `width` pixels with round caps from a to b.
    pub fn line(&mut self, a: [f32; 2], b: [f32; 2], width: f32, color: Rgb) {
        let radius = 0.5 * width;
        let outer = radius + 0.5;
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = (dx * dx + dy * dy).sqrt();
        if !(len.is_finite() && a[0].is_finite() && a[1].is_finite()) || outer <= 0.0 {
            return;
        }
        if len < 1e-3 {
            self.disc(a[0], a[1], radius, color);
            return;
        }
        let (ux, uy) = (dx / len, dy / len);
        let Some((y0, y1)) = self.rows(a[1].min(b[1]) - outer, a[1].max(b[1]) + outer) else {
            return;
        };
        // In segment coordinates along = ux rx + uy ry, across = -uy rx + ux ry (rx, ry relative
        // to a) the capsule lies in the rectangle along in [-outer, len + outer], across in
        // [-outer, outer]; each row visits only that rectangle's span, whose ends are linear in ry.
        let along_bounds = RowBounds::new(ux, uy, -outer, len + outer);
        let across_bounds = RowBounds::new(-uy, ux, -outer, outer);
        for y in y0..=y1 {
            let ry = y as f32 - a[1];
            let (Some((s0, s1)), Some((t0, t1))) = (along_bounds.at(ry), across_bounds.at(ry))
            else {
                continue;
            };
            let Some((x0, x1)) = self.cols(a[0] + s0.max(t0), a[0] + s1.min(t1)) else {
                continue;
            };
            let rx = x0 as f32 - a[0];
            let mut along = ux * rx + uy * ry;
            let mut across = -uy * rx + ux * ry;
            for px in self.row_pixels(y, x0, x1).chunks_exact_mut(3) {
                let d = if along < 0.0 {
                    (along * along + across * across).sqrt()
                } else if along > len {
                    let e = along - len;
                    (e * e + across * across).sqrt()
                } else {
                    across.abs()
                };
                blend(px, color, outer - d);
                along += ux;
                across -= uy;
            }
        }
    }
}

/// Source-over blend of `color` at `coverage` (clamped to [0, 1]) into one RGB8 pixel, in
/// 8-bit fixed point, without branches (coverage 1 writes `color` exactly, 0 keeps the pixel).
#[inline(always)]
fn blend(px: &mut [u8], color: Rgb, coverage: f32) {
    let a = (coverage.clamp(0.0, 1.0) * 256.0) as u32;
    let keep = 256 - a;
    for (p, &c) in px.iter_mut().zip(&color) {
        *p = ((u32::from(*p) * keep + u32::from(c) * a + 128) >> 8) as u8;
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

/// The rx values with `k * rx + m * ry` in [lo, hi], as a function of ry.
#[derive(Debug, Clone, Copy)]
struct RowBounds {
    /// rx bounds are (lo_base + slope * ry, hi_base + slope * ry) when k != 0.
    lo_base: f32,
    hi_base: f32,
    slope: f32,
    /// For k = 0: (m, lo, hi), bounds on m * ry alone.
    flat: Option<(f32, f32, f32)>,
}

impl RowBounds {
    fn new(k: f32, m: f32, lo: f32, hi: f32) -> Self {
        if k.abs() < 1e-6 {
            return Self {
                lo_base: 0.0,
                hi_base: 0.0,
                slope: 0.0,
                flat: Some((m, lo, hi)),
            };
        }
        let (a, b) = (lo / k, hi / k);
        Self {
            lo_base: a.min(b),
            hi_base: a.max(b),
            slope: -m / k,
            flat: None,
        }
    }

    #[inline]
    fn at(&self, ry: f32) -> Option<(f32, f32)> {
        match self.flat {
            Some((m, lo, hi)) => {
                let v = m * ry;
                (v >= lo && v <= hi).then_some((f32::NEG_INFINITY, f32::INFINITY))
            }
            None => Some((
                self.lo_base + self.slope * ry,
                self.hi_base + self.slope * ry,
            )),
        }
    }
}
