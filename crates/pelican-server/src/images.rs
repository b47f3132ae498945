//! Wire images -> RGB8 frames. Encoded images are PNG or JPEG (by magic bytes); raw images
//! carry their shape. Sizes are checked from the header before decoding, and every request has
//! a budget of decoded bytes, so a small compressed message cannot expand into an OOM.

use std::io::Cursor;

use pelican_engine::validation::FieldPath;
use pelican_engine::{EngineError, ValidationError};
use pelican_models::evaluator::RgbFrame;
use pelican_proto::v1;

/// Largest width or height of any image, in pixels.
pub const MAX_SIDE: u32 = 4096;
/// Largest encoded image, in bytes.
pub const MAX_ENCODED_BYTES: usize = 32 * 1024 * 1024;
/// Decoded RGB8 bytes one request may hold in all (1 GiB: e.g. 64 videos x 16 frames of
/// 480x640, with room to spare).
pub const DEFAULT_DECODED_BUDGET: usize = 1 << 30;

/// Remaining decoded-byte allowance of one request.
#[derive(Debug)]
pub struct DecodeBudget {
    remaining: usize,
    total: usize,
}

impl DecodeBudget {
    pub fn new(total: usize) -> Self {
        Self {
            remaining: total,
            total,
        }
    }

    fn take(&mut self, path: &FieldPath, bytes: usize) -> Result<(), ValidationError> {
        if bytes > self.remaining {
            return Err(path.error(format!(
                "decoded images of this request would exceed {} bytes in all",
                self.total
            )));
        }
        self.remaining -= bytes;
        Ok(())
    }
}

fn check_side(path: &FieldPath, width: u32, height: u32) -> Result<(), ValidationError> {
    if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
        return Err(path.error(format!(
            "width and height must each be in [1, {MAX_SIDE}], got {width}x{height}"
        )));
    }
    Ok(())
}

/// Decodes one wire image at `path`.
pub fn decode(
    path: &FieldPath,
    image: &v1::Image,
    budget: &mut DecodeBudget,
) -> Result<RgbFrame, ValidationError> {
    let v1::Image { data } = image;
    match data {
        None => Err(path.error("must hold `encoded` (PNG/JPEG) or `raw` (RGB8) pixels")),
        Some(v1::image::Data::Raw(raw)) => {
            let v1::RawImage {
                width,
                height,
                rgb8,
            } = raw;
            let raw_path = path.field("raw");
            check_side(&raw_path, *width, *height)?;
            let expected = *width as usize * *height as usize * 3;
            if rgb8.len() != expected {
                return Err(raw_path.field("rgb8").error(format!(
                    "must hold width * height * 3 = {expected} bytes for {width}x{height}, got {}",
                    rgb8.len()
                )));
            }
            budget.take(path, expected)?;
            RgbFrame::new(*width as usize, *height as usize, rgb8.clone())
                .map_err(|e| raw_path.error(e.to_string()))
        }
        Some(v1::image::Data::Encoded(bytes)) => {
            let enc_path = path.field("encoded");
            if bytes.len() > MAX_ENCODED_BYTES {
                return Err(enc_path.error(format!(
                    "must be at most {MAX_ENCODED_BYTES} bytes, got {}",
                    bytes.len()
                )));
            }
            let format = match bytes.get(..4) {
                Some([0x89, b'P', b'N', b'G']) => image::ImageFormat::Png,
                Some([0xFF, 0xD8, 0xFF, _]) => image::ImageFormat::Jpeg,
                _ => return Err(enc_path.error("must be a PNG or JPEG file (unknown magic bytes)")),
            };
            let reader = image::ImageReader::with_format(Cursor::new(bytes), format);
            let (width, height) = reader
                .into_dimensions()
                .map_err(|e| enc_path.error(format!("cannot read the image header: {e}")))?;
            check_side(&enc_path, width, height)?;
            budget.take(path, width as usize * height as usize * 3)?;
            let decoded = image::load_from_memory_with_format(bytes, format)
                .map_err(|e| enc_path.error(format!("cannot decode: {e}")))?
                .to_rgb8();
            RgbFrame::new(width as usize, height as usize, decoded.into_raw())
                .map_err(|e| enc_path.error(e.to_string()))
        }
    }
}

/// Encodes an RGB8 frame in the requested wire format.
pub fn encode(
    width: u32,
    height: u32,
    rgb8: Vec<u8>,
    format: v1::ImageFormat,
) -> Result<v1::Image, String> {
    let data = match format {
        v1::ImageFormat::RawRgb8 => v1::image::Data::Raw(v1::RawImage {
            width,
            height,
            rgb8,
        }),
        v1::ImageFormat::Unspecified | v1::ImageFormat::Png => {
            use image::ImageEncoder;
            let mut out = Vec::new();
            image::codecs::png::PngEncoder::new(&mut out)
                .write_image(&rgb8, width, height, image::ExtendedColorType::Rgb8)
                .map_err(|e| format!("PNG encoding failed: {e}"))?;
            v1::image::Data::Encoded(out)
        }
    };
    Ok(v1::Image { data: Some(data) })
}

/// Encodes predicted or rendered frames in the requested wire format.
pub fn encode_frames(
    frames: Vec<image::RgbImage>,
    format: v1::ImageFormat,
) -> Result<Vec<v1::Image>, EngineError> {
    frames
        .into_iter()
        .map(|f| {
            let (w, h) = f.dimensions();
            encode(w, h, f.into_raw(), format).map_err(EngineError::Internal)
        })
        .collect()
}

/// The required first frame of a request at `field`, decoded within the default budget.
pub fn decode_initial_frame(
    field: &FieldPath,
    frame: Option<v1::Image>,
) -> Result<image::RgbImage, EngineError> {
    let frame = frame.ok_or_else(|| EngineError::Invalid(field.error("is required")))?;
    let frame = decode(
        field,
        &frame,
        &mut DecodeBudget::new(DEFAULT_DECODED_BUDGET),
    )?;
    image::RgbImage::from_raw(frame.width as u32, frame.height as u32, frame.data)
        .ok_or_else(|| EngineError::Internal("initial frame buffer size".into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(width: u32, height: u32, len: usize) -> v1::Image {
        v1::Image {
            data: Some(v1::image::Data::Raw(v1::RawImage {
                width,
                height,
                rgb8: vec![7; len],
            })),
        }
    }

    #[test]
    fn png_round_trips_exactly() {
        let pixels: Vec<u8> = (0..(5 * 3 * 3)).map(|i| (i * 17 % 256) as u8).collect();
        let png = encode(5, 3, pixels.clone(), v1::ImageFormat::Png).unwrap();
        let frame = decode(
            &FieldPath::root("img"),
            &png,
            &mut DecodeBudget::new(1 << 20),
        )
        .unwrap();
        assert_eq!((frame.width, frame.height), (5, 3));
        assert_eq!(frame.data, pixels);
    }

    #[test]
    fn raw_shape_and_limits_are_checked() {
        let path = FieldPath::root("videos").index(0).field("frames").index(2);
        let mut budget = DecodeBudget::new(1 << 20);
        let err = decode(&path, &raw(4, 4, 47), &mut budget).unwrap_err();
        assert_eq!(err.field, "videos[0].frames[2].raw.rgb8");
        assert!(err.reason.contains("48"), "{err}");
        let err = decode(&path, &raw(5000, 1, 15000), &mut budget).unwrap_err();
        assert!(err.reason.contains("[1, 4096]"), "{err}");
        let err = decode(&path, &v1::Image { data: None }, &mut budget).unwrap_err();
        assert_eq!(err.field, "videos[0].frames[2]");
        let garbage = v1::Image {
            data: Some(v1::image::Data::Encoded(b"GIF89a...".to_vec())),
        };
        let err = decode(&path, &garbage, &mut budget).unwrap_err();
        assert!(err.reason.contains("PNG or JPEG"), "{err}");
    }

    #[test]
    fn decoded_budget_is_enforced() {
        let mut budget = DecodeBudget::new(100);
        let path = FieldPath::root("frame");
        decode(&path, &raw(4, 4, 48), &mut budget).unwrap();
        decode(&path, &raw(4, 4, 48), &mut budget).unwrap();
        let err = decode(&path, &raw(4, 4, 48), &mut budget).unwrap_err();
        assert!(err.reason.contains("exceed 100 bytes"), "{err}");
    }
}
