//! Writers for action videos: PNG frames (crate `image`) and animated GIFs (crate `gif`), and
//! `pelican render`'s one call that renders rows and writes both into a directory.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use crate::camera::Camera;
use crate::error::{EmbodimentError, Result, invalid, io_error};
use crate::registry::Robot;
use crate::render::{ActionRows, render_action_video};
use crate::urdf_model::Clamp;

fn encode_err(path: &Path, e: impl std::fmt::Display) -> EmbodimentError {
    EmbodimentError::Encode {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Writes one RGB8 frame as PNG.
pub fn write_png(path: &Path, frame: &image::RgbImage) -> Result<()> {
    frame
        .save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| encode_err(path, e))
}

/// Writes frames as a looping GIF at `fps` frames per second (NeuQuant palette per frame,
/// deterministic).
pub fn write_gif(path: &Path, frames: &[image::RgbImage], fps: f64) -> Result<()> {
    let first = frames
        .first()
        .ok_or_else(|| invalid("frames", "no frames to write"))?;
    if !(fps.is_finite() && fps > 0.0 && fps <= 100.0) {
        return Err(invalid("fps", format!("must be in (0, 100], got {fps}")));
    }
    let (w, h) = first.dimensions();
    if w > u32::from(u16::MAX) || h > u32::from(u16::MAX) {
        return Err(invalid("frames", format!("{w}x{h} is too large for GIF")));
    }
    let file = File::create(path).map_err(io_error(path))?;
    let mut encoder = gif::Encoder::new(BufWriter::new(file), w as u16, h as u16, &[])
        .map_err(|e| encode_err(path, e))?;
    encoder
        .set_repeat(gif::Repeat::Infinite)
        .map_err(|e| encode_err(path, e))?;
    let delay = (100.0 / fps).round().max(1.0) as u16;
    for (i, frame) in frames.iter().enumerate() {
        if frame.dimensions() != (w, h) {
            return Err(invalid(
                "frames",
                format!("frame {i} is {:?}, frame 0 is {w}x{h}", frame.dimensions()),
            ));
        }
        let mut gif_frame = gif::Frame::from_rgb_speed(w as u16, h as u16, frame.as_raw(), 10);
        gif_frame.delay = delay;
        encoder
            .write_frame(&gif_frame)
            .map_err(|e| encode_err(path, e))?;
    }
    Ok(())
}

/// What [`render_to_dir`] wrote.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RenderOutput {
    /// PNG frames, in order (`frame_0000.png`, ...).
    pub frames: Vec<PathBuf>,
    /// The animated GIF (`action_video.gif`).
    pub gif: PathBuf,
    /// Frame width (px).
    pub width: u32,
    /// Frame height (px).
    pub height: u32,
}

/// `pelican render`: renders action rows of a registry robot and writes PNG frames and a GIF
/// into `out_dir` (created if missing).
pub fn render_to_dir(
    robot: &Robot,
    camera: &Camera,
    rows: ActionRows<'_>,
    clamp: Clamp,
    out_dir: &Path,
    fps: f64,
) -> Result<RenderOutput> {
    let frames = render_action_video(robot, camera, rows, clamp)?;
    if frames.is_empty() {
        return Err(invalid("rows", "no action rows to render"));
    }
    std::fs::create_dir_all(out_dir).map_err(io_error(out_dir))?;
    let mut paths = Vec::with_capacity(frames.len());
    for (i, frame) in frames.iter().enumerate() {
        let path = out_dir.join(format!("frame_{i:04}.png"));
        write_png(&path, frame)?;
        paths.push(path);
    }
    let gif = out_dir.join("action_video.gif");
    write_gif(&gif, &frames, fps)?;
    Ok(RenderOutput {
        frames: paths,
        gif,
        width: camera.width(),
        height: camera.height(),
    })
}
