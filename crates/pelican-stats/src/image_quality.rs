//! PSNR and SSIM of rendered frames against reference frames (report Sec. 4.3: world-model
//! video fidelity), computed exactly as scikit-image does.
//!
//! * PSNR: `skimage.metrics.peak_signal_noise_ratio` — `10 log10(R^2 / MSE)` over all pixels
//!   and channels in f64; identical images give `f64::INFINITY` (as numpy's division does).
//! * SSIM: `skimage.metrics.structural_similarity` with its defaults — 7x7 uniform window,
//!   K1 = 0.01, K2 = 0.03, sample covariance (49/48), the mean of the SSIM map over pixels
//!   whose window lies inside the image (scikit-image crops a 3-pixel border, so its
//!   reflect padding never enters the result), averaged over channels (`channel_axis=-1`).
//!
//! Images are row-major, channels interleaved (HWC). `f32` images are computed in f64, i.e.
//! they match scikit-image on the same data cast to float64.

use crate::error::{Position, StatsError};
use crate::validation::{at_least, finite_at, same_length};

/// SSIM window side (scikit-image's default `win_size`).
pub const SSIM_WINDOW: usize = 7;
const SSIM_K1: f64 = 0.01;
const SSIM_K2: f64 = 0.03;
/// Full dynamic range of 8-bit images.
pub const RGB8_DATA_RANGE: f64 = 255.0;

/// A pixel type the metrics accept.
pub trait Pixel: Copy {
    /// The value as f64.
    fn to_f64(self) -> f64;
}

impl Pixel for u8 {
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
}

impl Pixel for f32 {
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
}

/// A borrowed HWC image with its shape checked.
#[derive(Debug, Clone, Copy)]
pub struct ImageRef<'a, P> {
    data: &'a [P],
    width: usize,
    height: usize,
    channels: usize,
}

impl<'a, P: Pixel> ImageRef<'a, P> {
    /// Wraps `data` (length `width * height * channels`, every value finite).
    ///
    /// Errors: a zero dimension, a length that does not match the shape, or a non-finite
    /// value.
    pub fn new(
        data: &'a [P],
        width: usize,
        height: usize,
        channels: usize,
    ) -> Result<Self, StatsError> {
        at_least("width", width, 1)?;
        at_least("height", height, 1)?;
        at_least("channels", channels, 1)?;
        same_length(
            "data",
            data.len(),
            "width * height * channels",
            width * height * channels,
        )?;
        for (index, value) in data.iter().enumerate() {
            finite_at("data", Position::Element(index), value.to_f64())?;
        }
        Ok(Self {
            data,
            width,
            height,
            channels,
        })
    }

    fn shape(&self) -> [usize; 3] {
        [self.width, self.height, self.channels]
    }

    fn value(&self, row: usize, column: usize, channel: usize) -> f64 {
        self.data[(row * self.width + column) * self.channels + channel].to_f64()
    }
}

fn check_pair<P: Pixel>(
    reference: &ImageRef<'_, P>,
    test: &ImageRef<'_, P>,
    data_range: f64,
) -> Result<(), StatsError> {
    if reference.shape() != test.shape() {
        return Err(StatsError::ShapeMismatch {
            argument: "test",
            actual: test.shape(),
            other: "reference",
            expected: reference.shape(),
        });
    }
    if data_range.is_finite() && data_range > 0.0 {
        Ok(())
    } else {
        Err(StatsError::OutsideOpenInterval {
            argument: "data_range",
            value: data_range,
            lower: 0.0,
            upper: f64::INFINITY,
        })
    }
}

/// Peak signal-to-noise ratio in dB; `f64::INFINITY` for identical images.
///
/// Errors: shapes differ or `data_range` is not a positive finite number.
pub fn psnr<P: Pixel>(
    reference: ImageRef<'_, P>,
    test: ImageRef<'_, P>,
    data_range: f64,
) -> Result<f64, StatsError> {
    check_pair(&reference, &test, data_range)?;
    let squared_error: f64 = reference
        .data
        .iter()
        .zip(test.data)
        .map(|(a, b)| (a.to_f64() - b.to_f64()).powi(2))
        .sum();
    let mse = squared_error / reference.data.len() as f64;
    if mse == 0.0 {
        return Ok(f64::INFINITY);
    }
    Ok(10.0 * (data_range * data_range / mse).log10())
}

/// Mean structural similarity (scikit-image defaults, see module docs).
///
/// Errors: shapes differ, `data_range` is not a positive finite number, or a side shorter
/// than the 7-pixel window.
pub fn ssim<P: Pixel>(
    reference: ImageRef<'_, P>,
    test: ImageRef<'_, P>,
    data_range: f64,
) -> Result<f64, StatsError> {
    check_pair(&reference, &test, data_range)?;
    at_least("width", reference.width, SSIM_WINDOW)?;
    at_least("height", reference.height, SSIM_WINDOW)?;
    let total: f64 = (0..reference.channels)
        .map(|c| channel_ssim(&reference, &test, c, data_range))
        .sum();
    Ok(total / reference.channels as f64)
}

/// The five window sums SSIM needs at one window position.
#[derive(Debug, Default, Clone, Copy)]
struct WindowSums {
    x: f64,
    y: f64,
    xx: f64,
    yy: f64,
    xy: f64,
}

impl WindowSums {
    fn add(&mut self, other: &WindowSums) {
        self.x += other.x;
        self.y += other.y;
        self.xx += other.xx;
        self.yy += other.yy;
        self.xy += other.xy;
    }
}

/// Mean SSIM of one channel over all full 7x7 windows, by separable window sums.
fn channel_ssim<P: Pixel>(
    reference: &ImageRef<'_, P>,
    test: &ImageRef<'_, P>,
    channel: usize,
    data_range: f64,
) -> f64 {
    let (width, height) = (reference.width, reference.height);
    let out_width = width - SSIM_WINDOW + 1;
    let out_height = height - SSIM_WINDOW + 1;
    // Horizontal sums over SSIM_WINDOW columns, for every row.
    let mut horizontal = vec![WindowSums::default(); height * out_width];
    for row in 0..height {
        for start in 0..out_width {
            let sums = &mut horizontal[row * out_width + start];
            for column in start..start + SSIM_WINDOW {
                let x = reference.value(row, column, channel);
                let y = test.value(row, column, channel);
                sums.add(&WindowSums {
                    x,
                    y,
                    xx: x * x,
                    yy: y * y,
                    xy: x * y,
                });
            }
        }
    }
    let area = (SSIM_WINDOW * SSIM_WINDOW) as f64;
    let covariance_norm = area / (area - 1.0);
    let c1 = (SSIM_K1 * data_range).powi(2);
    let c2 = (SSIM_K2 * data_range).powi(2);
    let mut total = 0.0;
    for top in 0..out_height {
        for left in 0..out_width {
            let mut sums = WindowSums::default();
            for row in top..top + SSIM_WINDOW {
                sums.add(&horizontal[row * out_width + left]);
            }
            let (ux, uy) = (sums.x / area, sums.y / area);
            let vx = covariance_norm * (sums.xx / area - ux * ux);
            let vy = covariance_norm * (sums.yy / area - uy * uy);
            let vxy = covariance_norm * (sums.xy / area - ux * uy);
            let numerator = (2.0 * ux * uy + c1) * (2.0 * vxy + c2);
            let denominator = (ux * ux + uy * uy + c1) * (vx + vy + c2);
            total += numerator / denominator;
        }
    }
    total / (out_width * out_height) as f64
}

/// PSNR of two interleaved RGB8 images with data range 255.
///
/// Errors: as [`ImageRef::new`] and [`psnr`].
pub fn psnr_rgb8(
    reference: &[u8],
    test: &[u8],
    width: usize,
    height: usize,
) -> Result<f64, StatsError> {
    psnr(
        ImageRef::new(reference, width, height, 3)?,
        ImageRef::new(test, width, height, 3)?,
        RGB8_DATA_RANGE,
    )
}

/// SSIM of two interleaved RGB8 images with data range 255.
///
/// Errors: as [`ImageRef::new`] and [`ssim`].
pub fn ssim_rgb8(
    reference: &[u8],
    test: &[u8],
    width: usize,
    height: usize,
) -> Result<f64, StatsError> {
    ssim(
        ImageRef::new(reference, width, height, 3)?,
        ImageRef::new(test, width, height, 3)?,
        RGB8_DATA_RANGE,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identical_images_are_perfect() {
        let image: Vec<u8> = (0..8 * 9 * 3).map(|i| (i * 37 % 256) as u8).collect();
        assert_eq!(psnr_rgb8(&image, &image, 8, 9).unwrap(), f64::INFINITY);
        assert!((ssim_rgb8(&image, &image, 8, 9).unwrap() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn psnr_of_a_uniform_offset() {
        let a = vec![100_u8; 7 * 7 * 3];
        let b = vec![110_u8; 7 * 7 * 3];
        let expected = 10.0 * (255.0_f64 * 255.0 / 100.0).log10();
        assert!((psnr_rgb8(&a, &b, 7, 7).unwrap() - expected).abs() < 1e-12);
    }

    #[test]
    fn bad_images_are_rejected() {
        let a = vec![0_u8; 7 * 7 * 3];
        let err = psnr_rgb8(&a, &a[..10], 7, 7).unwrap_err();
        assert!(err.to_string().contains("`data` has 10 entries"), "{err}");
        let small = vec![0_u8; 6 * 7 * 3];
        let err = ssim_rgb8(&small, &small, 6, 7).unwrap_err();
        assert_eq!(
            err,
            StatsError::TooFewValues {
                argument: "width",
                actual: 6,
                minimum: 7
            }
        );
        let x = ImageRef::new(&a, 7, 7, 3).unwrap();
        let y_data = vec![0_u8; 7 * 7];
        let y = ImageRef::new(&y_data, 7, 7, 1).unwrap();
        assert!(matches!(
            psnr(x, y, 255.0),
            Err(StatsError::ShapeMismatch {
                argument: "test",
                ..
            })
        ));
        let err = ssim(x, x, 0.0).unwrap_err();
        assert!(err.to_string().starts_with("`data_range` = 0"), "{err}");
        let nan = [f32::NAN; 3];
        let err = ImageRef::new(&nan, 1, 1, 3).unwrap_err();
        assert!(err.to_string().contains("`data[0]` = NaN"), "{err}");
    }
}
