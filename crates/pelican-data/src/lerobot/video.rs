//! Camera frames of an episode, decoded from its MP4 through the system libav* (the
//! `ffmpeg-next` binding; docs/lerobot.md, "Readers"). AV1 (LeRobot's default, decoded by
//! libdav1d or libaom) and H.264 both go through the same path; the codec is whatever the file
//! says.
//!
//! Frames are chosen as LeRobot chooses them: for each requested timestamp the decoded frame
//! whose presentation time is nearest, accepted only if it is nearer than `tolerance_s`
//! (LeRobot's default 1e-4 s). The file is sought to the key frame before the first request
//! and decoded forwards until the last request is passed, so a v3.0 file holding many episodes
//! costs the decoding of one episode's segment, and only the chosen frames are converted.
//! Conversion to RGB24 (and the resize to the model's input, when one is asked for) is
//! libswscale's, bilinear.

use std::path::Path;
#[cfg(feature = "video")]
use std::sync::OnceLock;

#[cfg(feature = "video")]
use ffmpeg::format::Pixel;
#[cfg(feature = "video")]
use ffmpeg::software::scaling;
#[cfg(feature = "video")]
use ffmpeg_next as ffmpeg;
use image::RgbImage;

use super::error::{LeRobotError, Result};

/// LeRobot's default tolerance between a requested timestamp and the frame returned.
pub const DEFAULT_TOLERANCE_S: f64 = 1e-4;

/// Which frames of one video to decode.
#[derive(Debug, Clone)]
pub struct FrameQuery<'a> {
    /// The video key (for errors).
    pub key: &'a str,
    /// The episode (for errors).
    pub episode: u64,
    /// Times in the file's clock (the episode's `from_timestamp` plus each row's timestamp).
    pub timestamps: &'a [f64],
    /// Largest accepted distance between a request and the frame's time (exclusive).
    pub tolerance_s: f64,
    /// Output size (width, height); `None` keeps the video's own.
    pub size: Option<(u32, u32)>,
}

#[cfg(feature = "video")]
pub(crate) fn init() -> std::result::Result<(), String> {
    static INIT: OnceLock<std::result::Result<(), String>> = OnceLock::new();
    INIT.get_or_init(|| {
        ffmpeg::init().map_err(|e| e.to_string())?;
        ffmpeg::util::log::set_level(ffmpeg::util::log::Level::Error);
        Ok(())
    })
    .clone()
}

/// Decodes the frames of `query` from `path`, in the order of `query.timestamps`.
#[cfg(feature = "video")]
pub fn decode_frames(path: &Path, query: &FrameQuery<'_>) -> Result<Vec<RgbImage>> {
    let err = |reason: String| LeRobotError::Video {
        path: path.to_path_buf(),
        episode: query.episode,
        key: query.key.to_string(),
        reason,
    };
    if query.timestamps.is_empty() {
        return Ok(Vec::new());
    }
    if !path.is_file() {
        return Err(err("the video file is missing".to_string()));
    }
    init().map_err(|e| err(format!("libav* cannot start: {e}")))?;
    let mut input = ffmpeg::format::input(path).map_err(|e| err(format!("cannot open: {e}")))?;
    let stream = input
        .streams()
        .best(ffmpeg::media::Type::Video)
        .ok_or_else(|| err("no video stream".to_string()))?;
    let stream_index = stream.index();
    let time_base = f64::from(stream.time_base());
    let context = ffmpeg::codec::context::Context::from_parameters(stream.parameters())
        .map_err(|e| err(format!("codec parameters: {e}")))?;
    let mut decoder = context
        .decoder()
        .video()
        .map_err(|e| err(format!("no decoder for this video's codec: {e}")))?;

    let first = query
        .timestamps
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let last = query
        .timestamps
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    if first > query.tolerance_s {
        // seek (in AV_TIME_BASE microseconds) to the key frame at or before the first request
        let target = ((first - query.tolerance_s) * 1e6).floor() as i64;
        input
            .seek(target, ..target)
            .map_err(|e| err(format!("cannot seek to {first} s: {e}")))?;
    }

    let mut best: Vec<Option<(f64, RgbImage)>> = vec![None; query.timestamps.len()];
    let mut scaler: Option<(scaling::Context, (Pixel, u32, u32))> = None;
    let mut decoded = ffmpeg::frame::Video::empty();
    let mut last_seen: Option<f64> = None;
    let mut done = false;

    let take = |frame: &ffmpeg::frame::Video,
                best: &mut Vec<Option<(f64, RgbImage)>>,
                scaler: &mut Option<(scaling::Context, (Pixel, u32, u32))>|
     -> Result<Option<f64>> {
        let Some(pts) = frame.timestamp().or(frame.pts()) else {
            return Err(err("a decoded frame has no timestamp".to_string()));
        };
        let t = pts as f64 * time_base;
        let improves: Vec<usize> = query
            .timestamps
            .iter()
            .enumerate()
            .filter(|(i, q)| {
                let d = (t - **q).abs();
                d < query.tolerance_s && best[*i].as_ref().is_none_or(|(bd, _)| d < *bd)
            })
            .map(|(i, _)| i)
            .collect();
        if !improves.is_empty() {
            let image = to_rgb(frame, query.size, scaler).map_err(&err)?;
            for i in improves {
                best[i] = Some(((t - query.timestamps[i]).abs(), image.clone()));
            }
        }
        Ok(Some(t))
    };

    for (s, packet) in input.packets() {
        if s.index() != stream_index {
            continue;
        }
        decoder
            .send_packet(&packet)
            .map_err(|e| err(format!("corrupt packet: {e}")))?;
        while decoder.receive_frame(&mut decoded).is_ok() {
            last_seen = take(&decoded, &mut best, &mut scaler)?;
            if last_seen.is_some_and(|t| t > last + query.tolerance_s) {
                done = true;
            }
        }
        if done {
            break;
        }
    }
    if !done {
        decoder
            .send_eof()
            .map_err(|e| err(format!("cannot flush the decoder: {e}")))?;
        while decoder.receive_frame(&mut decoded).is_ok() {
            last_seen = take(&decoded, &mut best, &mut scaler)?;
        }
    }
    best.into_iter()
        .zip(query.timestamps)
        .map(|(b, t)| {
            b.map(|(_, image)| image).ok_or_else(|| {
                err(match last_seen {
                    Some(l) if l < *t => format!(
                        "no frame at {t:.6} s: the video ends at {l:.6} s, shorter than the episode"
                    ),
                    Some(_) => format!(
                        "no frame within tolerance_s = {} of {t:.6} s",
                        query.tolerance_s
                    ),
                    None => "no frame decodes".to_string(),
                })
            })
        })
        .collect()
}

#[cfg(feature = "video")]
fn to_rgb(
    frame: &ffmpeg::frame::Video,
    size: Option<(u32, u32)>,
    scaler: &mut Option<(scaling::Context, (Pixel, u32, u32))>,
) -> std::result::Result<RgbImage, String> {
    let (w, h) = size.unwrap_or((frame.width(), frame.height()));
    let source = (frame.format(), frame.width(), frame.height());
    if scaler.as_ref().is_none_or(|(_, s)| *s != source) {
        let context = scaling::Context::get(
            source.0,
            source.1,
            source.2,
            Pixel::RGB24,
            w,
            h,
            scaling::Flags::BILINEAR,
        )
        .map_err(|e| format!("cannot convert {:?} frames to RGB: {e}", source.0))?;
        *scaler = Some((context, source));
    }
    let (context, _) = scaler.as_mut().expect("set above");
    let mut rgb = ffmpeg::frame::Video::empty();
    context
        .run(frame, &mut rgb)
        .map_err(|e| format!("cannot convert a frame to RGB: {e}"))?;
    let stride = rgb.stride(0);
    let data = rgb.data(0);
    let row = w as usize * 3;
    let mut out = Vec::with_capacity(row * h as usize);
    for y in 0..h as usize {
        out.extend_from_slice(&data[y * stride..y * stride + row]);
    }
    RgbImage::from_raw(w, h, out).ok_or_else(|| "frame buffer of the wrong size".to_string())
}

/// Why a build without the `video` feature (no system libav*: the GPU bundle of docs/gpu.md)
/// refuses every video.
#[cfg(not(feature = "video"))]
pub(crate) const NO_VIDEO: &str = "this build reads and writes no video: pelican-data was built \
     without its `video` feature (the system libav*)";

/// Without the `video` feature no frame can be decoded; the error names the video and why.
#[cfg(not(feature = "video"))]
pub fn decode_frames(path: &Path, query: &FrameQuery<'_>) -> Result<Vec<RgbImage>> {
    Err(LeRobotError::Video {
        path: path.to_path_buf(),
        episode: query.episode,
        key: query.key.to_string(),
        reason: NO_VIDEO.to_string(),
    })
}
