//! Anti-aliased RGB8 rasterization of thick line segments (capsules) and discs.
//!
//! Coverage of a pixel is `clamp(r + 0.5 - d, 0, 1)` where `d` is the distance of the pixel
//! centre to the primitive and `r` its radius (half the line width): a one-pixel linear ramp at
//! the edge. Pixel (i, j) has its centre at (i, j), as in OpenCV. Only pixels whose centre can
//! be covered are visited (per-row exact spans of the convex primitive), and the canvas
//! remembers which span of each row was written so that the next frame clears only those
//! pixels instead of the whole image.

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
        if !(ymax >= 0.0 && ymin <= (self.height - 1) as f32) {
            return None;
        }
        let y0 = ymin.ceil().max(0.0) as usize;
        let y1 = (ymax.floor() as usize).min(self.height - 1);
        (y0 <= y1).then_some((y0, y1))
    }

    /// Visible pixel range of a row span [xmin, xmax] (None when empty).
    fn cols(&self, xmin: f32, xmax: f32) -> Option<(usize, usize)> {
        if !(xmax >= 0.0 && xmin <= (self.width - 1) as f32) {
            return None;
        }
        let x0 = xmin.ceil().max(0.0) as usize;
        let x1 = (xmax.floor() as usize).min(self.width - 1);
        (x0 <= x1).then_some((x0, x1))
    }

    #[inline]
    fn blend_row(
        &mut self,
        y: usize,
        x0: usize,
        coverage: impl Fn(usize) -> f32,
        color: Rgb,
        x1: usize,
    ) {
        self.mark(y, x0, x1 + 1);
        let row = y * self.width * 3;
        let [r, g, b] = color.map(f32::from);
        let pixels = &mut self.data[row + x0 * 3..row + (x1 + 1) * 3];
        for (i, px) in pixels.chunks_exact_mut(3).enumerate() {
            let a = coverage(x0 + i);
            if a <= 0.0 {
                continue;
            }
            if a >= 1.0 {
                px.copy_from_slice(&color);
            } else {
                px[0] = (f32::from(px[0]) + (r - f32::from(px[0])) * a + 0.5) as u8;
                px[1] = (f32::from(px[1]) + (g - f32::from(px[1])) * a + 0.5) as u8;
                px[2] = (f32::from(px[2]) + (b - f32::from(px[2])) * a + 0.5) as u8;
            }
        }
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
        for y in y0..=y1 {
            let dy = y as f32 - cy;
            let half = (outer * outer - dy * dy).max(0.0).sqrt();
            let Some((x0, x1)) = self.cols(cx - half, cx + half) else {
                continue;
            };
            let dy2 = dy * dy;
            self.blend_row(
                y,
                x0,
                |x| {
                    let dx = x as f32 - cx;
                    outer - (dx * dx + dy2).sqrt()
                },
                color,
                x1,
            );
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
        for y in y0..=y1 {
            let yf = y as f32;
            // Row span of the convex capsule: union of the slab and the two end circles.
            let mut lo = f32::INFINITY;
            let mut hi = f32::NEG_INFINITY;
            for c in [a, b] {
                let ey = yf - c[1];
                let h2 = outer * outer - ey * ey;
                if h2 >= 0.0 {
                    let h = h2.sqrt();
                    lo = lo.min(c[0] - h);
                    hi = hi.max(c[0] + h);
                }
            }
            let ry = yf - a[1];
            // along = ux (x - ax) + uy ry in [0, len]; across = -uy (x - ax) + ux ry in [-outer, outer]
            if let Some((s0, s1)) = linear_span(ux, uy * ry, 0.0, len)
                && let Some((t0, t1)) = linear_span(-uy, ux * ry, -outer, outer)
            {
                let (l, h) = (s0.max(t0), s1.min(t1));
                if l <= h {
                    lo = lo.min(a[0] + l);
                    hi = hi.max(a[0] + h);
                }
            }
            let Some((x0, x1)) = self.cols(lo, hi) else {
                continue;
            };
            self.blend_row(
                y,
                x0,
                |x| {
                    let rx = x as f32 - a[0];
                    let along = ux * rx + uy * ry;
                    let d = if along <= 0.0 {
                        (rx * rx + ry * ry).sqrt()
                    } else if along >= len {
                        let (ex, ey) = (rx - dx, ry - dy);
                        (ex * ex + ey * ey).sqrt()
                    } else {
                        (-uy * rx + ux * ry).abs()
                    };
                    outer - d
                },
                color,
                x1,
            );
        }
    }
}

/// Values of `t` (relative x) with `k * t + c` in [lo, hi]; None when empty.
fn linear_span(k: f32, c: f32, lo: f32, hi: f32) -> Option<(f32, f32)> {
    if k.abs() < 1e-9 {
        return (c >= lo && c <= hi).then_some((f32::NEG_INFINITY, f32::INFINITY));
    }
    let (t0, t1) = ((lo - c) / k, (hi - c) / k);
    Some((t0.min(t1), t0.max(t1)))
}
