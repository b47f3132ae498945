//! Animated GIF strips: frame t shows the predicted frame t on the left and the ground-truth
//! frame t on the right, separated by a white gap, so a person sees at a glance where the world
//! model's prediction drifts from what the simulator rendered.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use image::RgbImage;

use crate::error::ReportError;

/// Frames per second of [`write_gif_strip`]: the simulator's episode rate.
pub const DEFAULT_FPS: f64 = 4.0;
/// Pixels of white between the two panels.
pub const GAP: u32 = 2;

/// Writes `predicted` beside `truth` as a looping GIF at [`DEFAULT_FPS`].
pub fn write_gif_strip(
    path: &Path,
    predicted: &[RgbImage],
    truth: &[RgbImage],
) -> Result<(), ReportError> {
    write_gif_strip_at(path, predicted, truth, DEFAULT_FPS)
}

/// Writes `predicted` beside `truth` as a looping GIF at `fps` (in (0, 100]).
///
/// Errors: no frames, different frame counts, frames of different sizes, a strip wider or
/// taller than GIF allows (65535 px), or the file cannot be written.
pub fn write_gif_strip_at(
    path: &Path,
    predicted: &[RgbImage],
    truth: &[RgbImage],
    fps: f64,
) -> Result<(), ReportError> {
    let first = predicted
        .first()
        .ok_or_else(|| ReportError::input("predicted", "needs at least 1 frame, got 0"))?;
    if truth.len() != predicted.len() {
        return Err(ReportError::input(
            "truth",
            format!(
                "needs as many frames as predicted ({}), got {}",
                predicted.len(),
                truth.len()
            ),
        ));
    }
    if !(fps.is_finite() && fps > 0.0 && fps <= 100.0) {
        return Err(ReportError::input(
            "fps",
            format!("must be within (0, 100], got {fps}"),
        ));
    }
    let (w, h) = first.dimensions();
    for (name, frames) in [("predicted", predicted), ("truth", truth)] {
        if let Some(i) = frames.iter().position(|f| f.dimensions() != (w, h)) {
            return Err(ReportError::input(
                name,
                format!(
                    "every frame must be {w}x{h} like predicted[0]; frame {i} is {}x{}",
                    frames[i].width(),
                    frames[i].height()
                ),
            ));
        }
    }
    let strip_w = 2 * w + GAP;
    let (Ok(gif_w), Ok(gif_h)) = (u16::try_from(strip_w), u16::try_from(h)) else {
        return Err(ReportError::input(
            "predicted",
            format!("a {strip_w}x{h} strip is larger than GIF allows (65535 px)"),
        ));
    };
    let encode = |e: &dyn std::fmt::Display| ReportError::Encode {
        path: path.to_path_buf(),
        reason: e.to_string(),
    };
    let file = File::create(path).map_err(ReportError::io(path))?;
    let mut encoder =
        gif::Encoder::new(BufWriter::new(file), gif_w, gif_h, &[]).map_err(|e| encode(&e))?;
    encoder
        .set_repeat(gif::Repeat::Infinite)
        .map_err(|e| encode(&e))?;
    let delay = (100.0 / fps).round().max(1.0) as u16;
    for (p, t) in predicted.iter().zip(truth) {
        let strip = side_by_side(p, t);
        // NeuQuant palette per frame at speed 10: deterministic for the same pixels.
        let mut frame = gif::Frame::from_rgb_speed(gif_w, gif_h, strip.as_raw(), 10);
        frame.delay = delay;
        encoder.write_frame(&frame).map_err(|e| encode(&e))?;
    }
    Ok(())
}

/// `left | gap | right` on a white background; both images have one size.
fn side_by_side(left: &RgbImage, right: &RgbImage) -> RgbImage {
    let (w, h) = left.dimensions();
    let mut strip = RgbImage::from_pixel(2 * w + GAP, h, image::Rgb([255, 255, 255]));
    for (x, y, px) in left.enumerate_pixels() {
        strip.put_pixel(x, y, *px);
    }
    for (x, y, px) in right.enumerate_pixels() {
        strip.put_pixel(w + GAP + x, y, *px);
    }
    strip
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frames(n: usize, shade: u8) -> Vec<RgbImage> {
        (0..n)
            .map(|t| RgbImage::from_pixel(8, 6, image::Rgb([shade, t as u8 * 40, 0])))
            .collect()
    }

    #[test]
    fn strip_decodes_to_both_panels_per_frame() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("strip.gif");
        write_gif_strip(&path, &frames(3, 200), &frames(3, 10)).unwrap();
        let mut options = gif::DecodeOptions::new();
        options.set_color_output(gif::ColorOutput::RGBA);
        let mut decoder = options.read_info(File::open(&path).unwrap()).unwrap();
        assert_eq!((decoder.width(), decoder.height()), (18, 6));
        let mut count = 0;
        while let Some(frame) = decoder.read_next_frame().unwrap() {
            // Left panel red ~200, right panel red ~10, the gap white.
            let px = |x: usize| frame.buffer[x * 4];
            assert!(px(0) > 150 && px(12) < 60, "{} {}", px(0), px(12));
            assert_eq!(&frame.buffer[8 * 4..8 * 4 + 3], &[255, 255, 255]);
            assert_eq!(frame.delay, 25);
            count += 1;
        }
        assert_eq!(count, 3);
    }

    #[test]
    fn mismatched_inputs_name_the_argument() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("x.gif");
        let err = write_gif_strip(&path, &frames(3, 0), &frames(2, 0)).unwrap_err();
        assert!(err.to_string().starts_with("`truth`"), "{err}");
        let err = write_gif_strip(&path, &[], &[]).unwrap_err();
        assert!(err.to_string().starts_with("`predicted`"), "{err}");
        let mut truth = frames(2, 0);
        truth[1] = RgbImage::new(4, 4);
        let err = write_gif_strip(&path, &frames(2, 0), &truth).unwrap_err();
        assert!(err.to_string().contains("frame 1 is 4x4"), "{err}");
    }
}
