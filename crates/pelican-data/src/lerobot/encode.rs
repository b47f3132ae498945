//! [`VideoEncoder`]: one camera's MP4 written frame by frame through libav* (docs/lerobot.md,
//! "Export"). Frames are RGB24 converted to yuv420p by libswscale and encoded with H.264
//! (libx264) or AV1 (libaom), a key frame every `gop` frames as LeRobot's own recorder does
//! (g = 2, so any frame decodes after at most one other). The presentation time of frame n is
//! n / fps exactly (time base 1/fps), so episodes appended one after another start at the
//! `from_timestamp` the episodes metadata records.

use std::path::Path;
#[cfg(feature = "video")]
use std::path::PathBuf;

#[cfg(feature = "video")]
use ffmpeg::format::Pixel;
#[cfg(feature = "video")]
use ffmpeg::software::scaling;
#[cfg(feature = "video")]
use ffmpeg::{Dictionary, Rational, codec, encoder};
#[cfg(feature = "video")]
use ffmpeg_next as ffmpeg;
use image::RgbImage;

use super::error::{LeRobotError, Result};

/// The codec of exported videos.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VideoCodec {
    /// H.264 through libx264 (`video.codec` "h264").
    H264,
    /// AV1 through libaom (`video.codec` "av1"), LeRobot's default codec.
    Av1,
}

impl VideoCodec {
    /// The name `meta/info.json` records (`video.codec`).
    pub fn info_name(self) -> &'static str {
        match self {
            VideoCodec::H264 => "h264",
            VideoCodec::Av1 => "av1",
        }
    }

    #[cfg(feature = "video")]
    fn encoder_name(self) -> &'static str {
        match self {
            VideoCodec::H264 => "libx264",
            VideoCodec::Av1 => "libaom-av1",
        }
    }
}

/// Encoder settings.
#[derive(Debug, Clone, Copy)]
pub struct EncodeOptions {
    /// Codec.
    pub codec: VideoCodec,
    /// Constant rate factor (lower: better; LeRobot records at 30).
    pub crf: u32,
    /// Frames between key frames (LeRobot: 2).
    pub gop: u32,
}

impl Default for EncodeOptions {
    fn default() -> Self {
        Self {
            codec: VideoCodec::H264,
            crf: 18,
            gop: 2,
        }
    }
}

/// An MP4 being written.
#[cfg(feature = "video")]
pub struct VideoEncoder {
    path: PathBuf,
    key: String,
    output: ffmpeg::format::context::Output,
    encoder: encoder::Video,
    scaler: scaling::Context,
    time_base: Rational,
    stream_time_base: Rational,
    width: u32,
    height: u32,
    frames: i64,
}

#[cfg(feature = "video")]
impl std::fmt::Debug for VideoEncoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VideoEncoder")
            .field("path", &self.path)
            .field("frames", &self.frames)
            .finish_non_exhaustive()
    }
}

#[cfg(feature = "video")]
impl VideoEncoder {
    /// Creates `path` for `width` x `height` frames at `fps`.
    pub fn create(
        path: &Path,
        key: &str,
        width: u32,
        height: u32,
        fps: u32,
        options: EncodeOptions,
    ) -> Result<Self> {
        let err = |reason: String| LeRobotError::Invalid {
            field: format!("video `{key}` ({})", path.display()),
            reason,
        };
        if !width.is_multiple_of(2) || !height.is_multiple_of(2) || width == 0 || height == 0 {
            return Err(err(format!(
                "frames {width}x{height}: yuv420p needs even, non-zero sides"
            )));
        }
        super::video::init().map_err(|e| err(format!("libav* cannot start: {e}")))?;
        let mut output = ffmpeg::format::output_as(path, "mp4")
            .map_err(|e| err(format!("cannot create: {e}")))?;
        let codec = encoder::find_by_name(options.codec.encoder_name()).ok_or_else(|| {
            err(format!(
                "this libavcodec has no {} encoder",
                options.codec.encoder_name()
            ))
        })?;
        let global_header = output
            .format()
            .flags()
            .contains(ffmpeg::format::Flags::GLOBAL_HEADER);
        let mut stream = output
            .add_stream(codec)
            .map_err(|e| err(format!("cannot add a stream: {e}")))?;
        let mut video = codec::context::Context::new_with_codec(codec)
            .encoder()
            .video()
            .map_err(|e| err(format!("not a video encoder: {e}")))?;
        let time_base = Rational(1, fps as i32);
        video.set_width(width);
        video.set_height(height);
        video.set_format(Pixel::YUV420P);
        video.set_time_base(time_base);
        video.set_frame_rate(Some(Rational(fps as i32, 1)));
        video.set_gop(options.gop);
        video.set_max_b_frames(0);
        if global_header {
            video.set_flags(codec::Flags::GLOBAL_HEADER);
        }
        let mut opts = Dictionary::new();
        opts.set("crf", &options.crf.to_string());
        match options.codec {
            VideoCodec::H264 => {
                opts.set("preset", "medium");
                // one thread: the same bytes on every machine
                opts.set("threads", "1");
            }
            VideoCodec::Av1 => {
                opts.set("cpu-used", "8");
                opts.set("row-mt", "0");
                opts.set("threads", "1");
            }
        }
        let encoder = video
            .open_with(opts)
            .map_err(|e| err(format!("cannot open the encoder: {e}")))?;
        stream.set_parameters(&encoder);
        stream.set_time_base(time_base);
        output
            .write_header()
            .map_err(|e| err(format!("cannot write the header: {e}")))?;
        let stream_time_base = output.stream(0).map(|s| s.time_base()).unwrap_or(time_base);
        let scaler = scaling::Context::get(
            Pixel::RGB24,
            width,
            height,
            Pixel::YUV420P,
            width,
            height,
            scaling::Flags::BILINEAR,
        )
        .map_err(|e| err(format!("cannot convert RGB to yuv420p: {e}")))?;
        Ok(Self {
            path: path.to_path_buf(),
            key: key.to_string(),
            output,
            encoder,
            scaler,
            time_base,
            stream_time_base,
            width,
            height,
            frames: 0,
        })
    }

    /// Frames written so far.
    pub fn frames(&self) -> i64 {
        self.frames
    }

    fn err(&self, reason: String) -> LeRobotError {
        LeRobotError::Invalid {
            field: format!("video `{}` ({})", self.key, self.path.display()),
            reason,
        }
    }

    /// Appends one frame.
    pub fn push(&mut self, image: &RgbImage) -> Result<()> {
        if (image.width(), image.height()) != (self.width, self.height) {
            return Err(self.err(format!(
                "frame {} is {}x{}, the video is {}x{}",
                self.frames,
                image.width(),
                image.height(),
                self.width,
                self.height
            )));
        }
        let mut rgb = ffmpeg::frame::Video::new(Pixel::RGB24, self.width, self.height);
        let stride = rgb.stride(0);
        let row = self.width as usize * 3;
        {
            let data = rgb.data_mut(0);
            for (y, src) in image.as_raw().chunks_exact(row).enumerate() {
                data[y * stride..y * stride + row].copy_from_slice(src);
            }
        }
        let mut yuv = ffmpeg::frame::Video::empty();
        self.scaler
            .run(&rgb, &mut yuv)
            .map_err(|e| self.err(format!("cannot convert frame {}: {e}", self.frames)))?;
        yuv.set_pts(Some(self.frames));
        self.encoder
            .send_frame(&yuv)
            .map_err(|e| self.err(format!("cannot encode frame {}: {e}", self.frames)))?;
        self.frames += 1;
        self.drain()
    }

    fn drain(&mut self) -> Result<()> {
        let mut packet = ffmpeg::Packet::empty();
        while self.encoder.receive_packet(&mut packet).is_ok() {
            packet.set_stream(0);
            // one frame long: without a duration the MP4's edit list ends at the last
            // frame's start and demuxers drop that frame
            packet.set_duration(1);
            packet.rescale_ts(self.time_base, self.stream_time_base);
            packet
                .write_interleaved(&mut self.output)
                .map_err(|e| self.err(format!("cannot write a packet: {e}")))?;
        }
        Ok(())
    }

    /// Flushes the encoder and writes the trailer.
    pub fn finish(mut self) -> Result<()> {
        self.encoder
            .send_eof()
            .map_err(|e| self.err(format!("cannot flush the encoder: {e}")))?;
        self.drain()?;
        self.output
            .write_trailer()
            .map_err(|e| self.err(format!("cannot write the trailer: {e}")))
    }
}

/// Without the `video` feature no encoder can be made (it cannot exist, so its other methods
/// are never reached); [`VideoEncoder::create`] says why.
#[cfg(not(feature = "video"))]
#[derive(Debug)]
pub struct VideoEncoder {
    never: std::convert::Infallible,
}

#[cfg(not(feature = "video"))]
impl VideoEncoder {
    /// Refuses: this build has no libav* (see [`super::video`]).
    pub fn create(
        path: &Path,
        key: &str,
        _width: u32,
        _height: u32,
        _fps: u32,
        _options: EncodeOptions,
    ) -> Result<Self> {
        Err(LeRobotError::Invalid {
            field: format!("video `{key}` ({})", path.display()),
            reason: super::video::NO_VIDEO.to_string(),
        })
    }

    /// Frames written so far.
    pub fn frames(&self) -> i64 {
        match self.never {}
    }

    /// Appends one frame.
    pub fn push(&mut self, _image: &RgbImage) -> Result<()> {
        match self.never {}
    }

    /// Flushes the encoder and writes the trailer.
    pub fn finish(self) -> Result<()> {
        match self.never {}
    }
}
