//! Qwen3-VL processor: chat template (minijinja, with Python string methods), placeholder
//! expansion (one `<|image_pad|>` per merged image token; per temporal patch of a video a
//! `<t seconds>` stamp and its own vision_start / pads / vision_end), HF `tokenizers`, and the
//! image / video pixel pipeline of [`super::image_ops`]. Raw frames and text in, exactly
//! transformers' `input_ids`, `pixel_values(_videos)` and `(image|video)_grid_thw` out.

use std::path::Path;

use candle_core::{Device, Tensor};
use serde::Deserialize;
use serde_json::{Value, json};

use super::error::{EvaluatorError, read_text};
use super::image_ops::{
    Normalise, RgbFrame, patchify, resize_bicubic_aa, smart_resize_image, smart_resize_video,
};
use super::model::ModelInputs;
use super::vision::GridThw;

const IMAGE_PAD: &str = "<|image_pad|>";
const VIDEO_PAD: &str = "<|video_pad|>";
const VISION_START: &str = "<|vision_start|>";
const VISION_END: &str = "<|vision_end|>";

/// A video clip: sampled frames, the index of each in the source video, and the source fps
/// (timestamps in the prompt are `index / fps`, averaged over each temporal patch).
#[derive(Debug, Clone, PartialEq)]
pub struct VideoClip {
    pub frames: Vec<RgbFrame>,
    pub frame_indices: Vec<usize>,
    pub fps: f64,
}

/// One item of a message's content.
#[derive(Debug, Clone, PartialEq)]
pub enum Part {
    Text(String),
    Image(RgbFrame),
    Video(VideoClip),
}

/// A message's content: a plain string or a list of parts.
#[derive(Debug, Clone, PartialEq)]
pub enum Content {
    Text(String),
    Parts(Vec<Part>),
}

/// One chat message.
#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    pub role: String,
    pub content: Content,
}

#[derive(Debug, Deserialize, Default)]
struct RawSize {
    shortest_edge: Option<usize>,
    longest_edge: Option<usize>,
}

#[derive(Debug, Deserialize)]
struct RawPixelConfig {
    size: Option<RawSize>,
    min_pixels: Option<usize>,
    max_pixels: Option<usize>,
    patch_size: Option<usize>,
    temporal_patch_size: Option<usize>,
    merge_size: Option<usize>,
    image_mean: Option<[f64; 3]>,
    image_std: Option<[f64; 3]>,
    rescale_factor: Option<f64>,
    do_resize: Option<bool>,
    do_rescale: Option<bool>,
    do_normalize: Option<bool>,
    resample: Option<u32>,
    cap_pixels_per_frame: Option<bool>,
    max_video_tokens: Option<usize>,
}

/// Pixel settings of the image or the video processor.
#[derive(Debug, Clone, PartialEq)]
pub struct PixelConfig {
    pub min_pixels: usize,
    pub max_pixels: usize,
    pub patch_size: usize,
    pub temporal_patch_size: usize,
    pub merge_size: usize,
    pub do_resize: bool,
    pub normalise: Normalise,
    pub cap_pixels_per_frame: bool,
    pub max_video_tokens: usize,
}

impl PixelConfig {
    fn from_raw(
        raw: RawPixelConfig,
        file: &str,
        default_min: usize,
        default_max: usize,
    ) -> Result<Self, EvaluatorError> {
        if let Some(r) = raw.resample
            && r != 3
        {
            return Err(EvaluatorError::Config {
                field: format!("{file}: resample"),
                reason: format!("{r}; only bicubic (3) is supported"),
            });
        }
        let size = raw.size.unwrap_or_default();
        let cfg = Self {
            min_pixels: size.shortest_edge.or(raw.min_pixels).unwrap_or(default_min),
            max_pixels: size.longest_edge.or(raw.max_pixels).unwrap_or(default_max),
            patch_size: raw.patch_size.unwrap_or(16),
            temporal_patch_size: raw.temporal_patch_size.unwrap_or(2),
            merge_size: raw.merge_size.unwrap_or(2),
            do_resize: raw.do_resize.unwrap_or(true),
            normalise: Normalise::new(
                raw.do_rescale.unwrap_or(true),
                raw.rescale_factor.unwrap_or(1.0 / 255.0),
                raw.do_normalize.unwrap_or(true),
                raw.image_mean.unwrap_or([0.5; 3]),
                raw.image_std.unwrap_or([0.5; 3]),
            ),
            cap_pixels_per_frame: raw.cap_pixels_per_frame.unwrap_or(false),
            max_video_tokens: raw.max_video_tokens.unwrap_or(768),
        };
        if cfg.patch_size == 0
            || cfg.temporal_patch_size == 0
            || cfg.merge_size == 0
            || cfg.min_pixels > cfg.max_pixels
        {
            return Err(EvaluatorError::Config {
                field: file.to_string(),
                reason: "patch sizes must be positive and shortest_edge <= longest_edge".into(),
            });
        }
        Ok(cfg)
    }

    fn factor(&self) -> usize {
        self.patch_size * self.merge_size
    }
}

fn read_json(path: &Path) -> Result<Option<Value>, EvaluatorError> {
    if !path.exists() {
        return Ok(None);
    }
    let text = read_text(path)?;
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| EvaluatorError::Config {
            field: path.display().to_string(),
            reason: e.to_string(),
        })
}

/// Reads one pixel config from its own file, or from the bundled `processor_config.json`.
fn pixel_config(
    dir: &Path,
    file: &str,
    bundled_key: &str,
    min: usize,
    max: usize,
) -> Result<PixelConfig, EvaluatorError> {
    let value = match read_json(&dir.join(file))? {
        Some(v) => v,
        None => read_json(&dir.join("processor_config.json"))?
            .and_then(|v| v.get(bundled_key).cloned())
            .ok_or_else(|| EvaluatorError::Config {
                field: file.to_string(),
                reason: format!("neither {file} nor processor_config.json[{bundled_key}] exists"),
            })?,
    };
    let raw: RawPixelConfig =
        serde_json::from_value(value).map_err(|e| EvaluatorError::Config {
            field: file.to_string(),
            reason: e.to_string(),
        })?;
    PixelConfig::from_raw(raw, file, min, max)
}

/// Finds the chat template: `chat_template.jinja`, `chat_template.json`, or
/// `tokenizer_config.json`'s `chat_template` (a string, or a list with a `default` entry).
fn chat_template(dir: &Path) -> Result<String, EvaluatorError> {
    let jinja = dir.join("chat_template.jinja");
    if jinja.exists() {
        return read_text(&jinja);
    }
    let from_value = |v: &Value| -> Option<String> {
        match v.get("chat_template")? {
            Value::String(s) => Some(s.clone()),
            Value::Array(list) => list
                .iter()
                .find(|t| t.get("name").and_then(Value::as_str) == Some("default"))
                .and_then(|t| t.get("template")?.as_str().map(str::to_string)),
            Value::Null | Value::Bool(_) | Value::Number(_) | Value::Object(_) => None,
        }
    };
    for file in ["chat_template.json", "tokenizer_config.json"] {
        if let Some(t) = read_json(&dir.join(file))?.as_ref().and_then(from_value) {
            return Ok(t);
        }
    }
    Err(EvaluatorError::Config {
        field: "chat_template".into(),
        reason: "no chat_template.jinja, chat_template.json or tokenizer_config.json chat_template"
            .into(),
    })
}

/// Processed prompt, ready for the model.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessedPrompt {
    /// The rendered text before placeholder expansion.
    pub text: String,
    pub input_ids: Vec<u32>,
    /// (patches x patch_dim) values of all images, row-major.
    pub pixel_values: Vec<f32>,
    pub image_grid_thw: Vec<GridThw>,
    pub pixel_values_videos: Vec<f32>,
    pub video_grid_thw: Vec<GridThw>,
    /// Length of one patch.
    pub patch_dim: usize,
}

impl ProcessedPrompt {
    /// Model inputs for this prompt alone.
    pub fn to_inputs(&self, device: &Device) -> Result<ModelInputs, EvaluatorError> {
        let pix = |v: &Vec<f32>| -> Result<Option<Tensor>, EvaluatorError> {
            if v.is_empty() {
                return Ok(None);
            }
            Ok(Some(Tensor::from_vec(
                v.clone(),
                (v.len() / self.patch_dim, self.patch_dim),
                device,
            )?))
        };
        Ok(ModelInputs {
            input_ids: vec![self.input_ids.clone()],
            pixel_values: pix(&self.pixel_values)?,
            image_grid_thw: self.image_grid_thw.clone(),
            pixel_values_videos: pix(&self.pixel_values_videos)?,
            video_grid_thw: self.video_grid_thw.clone(),
        })
    }
}

/// The processor of one model folder.
#[derive(Debug)]
pub struct Qwen3VlProcessor {
    tokenizer: tokenizers::Tokenizer,
    template: String,
    pub image: PixelConfig,
    pub video: PixelConfig,
}

/// Timestamp text of a temporal patch, as Python's `f"<{t:.1f} seconds>"`.
pub fn timestamp_text(t: f64) -> String {
    format!("<{t:.1} seconds>")
}

/// Per-temporal-patch timestamps: `index / fps`, indices padded with the last one to a multiple
/// of `temporal`, then the mean of the first and last of each group.
pub fn timestamps(indices: &[usize], fps: f64, temporal: usize) -> Vec<f64> {
    if temporal == 0 {
        return Vec::new();
    }
    let mut idx = indices.to_vec();
    if let Some(&last) = idx.last() {
        while !idx.len().is_multiple_of(temporal) {
            idx.push(last);
        }
    }
    let t: Vec<f64> = idx.iter().map(|&i| i as f64 / fps).collect();
    t.chunks(temporal)
        .map(|c| (c[0] + c[c.len() - 1]) / 2.0)
        .collect()
}

impl Qwen3VlProcessor {
    /// Loads `tokenizer.json`, the chat template and the two pixel configs from `dir`.
    pub fn load(dir: &Path) -> Result<Self, EvaluatorError> {
        let tok_path = dir.join("tokenizer.json");
        let tokenizer = tokenizers::Tokenizer::from_file(&tok_path)
            .map_err(|e| EvaluatorError::Tokenizer(format!("{}: {e}", tok_path.display())))?;
        Ok(Self {
            tokenizer,
            template: chat_template(dir)?,
            image: pixel_config(
                dir,
                "preprocessor_config.json",
                "image_processor",
                56 * 56,
                28 * 28 * 1280,
            )?,
            video: pixel_config(
                dir,
                "video_preprocessor_config.json",
                "video_processor",
                128 * 32 * 32,
                32 * 32 * 768,
            )?,
        })
    }

    /// Token id of a special token.
    pub fn token_id(&self, token: &str) -> Result<u32, EvaluatorError> {
        self.tokenizer
            .token_to_id(token)
            .ok_or_else(|| EvaluatorError::Tokenizer(format!("{token} is not in the vocabulary")))
    }

    /// Renders the chat template (with `add_generation_prompt`).
    pub fn render(
        &self,
        messages: &[Message],
        add_generation_prompt: bool,
    ) -> Result<String, EvaluatorError> {
        let msgs: Vec<Value> = messages
            .iter()
            .map(|m| {
                let content = match &m.content {
                    Content::Text(t) => Value::String(t.clone()),
                    Content::Parts(parts) => Value::Array(
                        parts
                            .iter()
                            .map(|p| match p {
                                Part::Text(t) => json!({"type": "text", "text": t}),
                                Part::Image(_) => json!({"type": "image"}),
                                Part::Video(_) => json!({"type": "video"}),
                            })
                            .collect(),
                    ),
                };
                json!({"role": m.role, "content": content})
            })
            .collect();
        let mut env = minijinja::Environment::new();
        env.set_unknown_method_callback(minijinja_contrib::pycompat::unknown_method_callback);
        env.add_function(
            "raise_exception",
            |msg: String| -> Result<String, minijinja::Error> {
                Err(minijinja::Error::new(
                    minijinja::ErrorKind::InvalidOperation,
                    msg,
                ))
            },
        );
        let tmpl_err =
            |e: minijinja::Error| EvaluatorError::Tokenizer(format!("chat template: {e}"));
        env.add_template("chat", &self.template).map_err(tmpl_err)?;
        let tmpl = env.get_template("chat").map_err(tmpl_err)?;
        tmpl.render(minijinja::context! {
            messages => msgs,
            add_generation_prompt => add_generation_prompt,
            add_vision_id => false,
        })
        .map_err(tmpl_err)
    }

    /// Pixel values and grid of one image.
    pub fn image_pixels(&self, image: &RgbFrame) -> Result<(Vec<f32>, GridThw), EvaluatorError> {
        let c = &self.image;
        let frame = if c.do_resize {
            let (h, w) = smart_resize_image(
                image.height,
                image.width,
                c.factor(),
                c.min_pixels,
                c.max_pixels,
            )?;
            resize_bicubic_aa(image, h, w)
        } else {
            image.clone()
        };
        // An image is one temporal patch of identical frames.
        let frames = vec![frame; c.temporal_patch_size];
        let (v, g) = patchify(
            &frames,
            &c.normalise,
            c.patch_size,
            c.temporal_patch_size,
            c.merge_size,
        )?;
        Ok((v, g))
    }

    /// Pixel values and grid of one video.
    pub fn video_pixels(&self, frames: &[RgbFrame]) -> Result<(Vec<f32>, GridThw), EvaluatorError> {
        let c = &self.video;
        let first = frames
            .first()
            .ok_or_else(|| EvaluatorError::input("frames", "a video needs frames"))?;
        if frames
            .iter()
            .any(|f| f.height != first.height || f.width != first.width)
        {
            return Err(EvaluatorError::input(
                "frames",
                "all frames of one video must share one size",
            ));
        }
        let resized: Vec<RgbFrame> = if c.do_resize {
            let n = frames.len();
            let max_pixels = if c.cap_pixels_per_frame {
                let cap = c.max_video_tokens * c.factor() * c.factor();
                let per_frame = cap
                    .min(c.max_pixels / n)
                    .max((c.min_pixels as f64 * 1.05) as usize);
                per_frame * n
            } else {
                c.max_pixels
            };
            let (h, w) = smart_resize_video(
                n,
                first.height,
                first.width,
                c.temporal_patch_size,
                c.factor(),
                c.min_pixels,
                max_pixels,
            )?;
            frames.iter().map(|f| resize_bicubic_aa(f, h, w)).collect()
        } else {
            frames.to_vec()
        };
        patchify(
            &resized,
            &c.normalise,
            c.patch_size,
            c.temporal_patch_size,
            c.merge_size,
        )
    }

    /// Text of a video's placeholder: per temporal patch, its timestamp and its vision tokens.
    pub fn video_placeholder(
        &self,
        clip: &VideoClip,
        grid: GridThw,
    ) -> Result<String, EvaluatorError> {
        if clip.frame_indices.len() != clip.frames.len() {
            return Err(EvaluatorError::input(
                "frame_indices",
                format!(
                    "{} indices for {} frames",
                    clip.frame_indices.len(),
                    clip.frames.len()
                ),
            ));
        }
        if !(clip.fps.is_finite() && clip.fps > 0.0) {
            return Err(EvaluatorError::input(
                "fps",
                format!("{} must be positive", clip.fps),
            ));
        }
        let m2 = self.video.merge_size * self.video.merge_size;
        let per_frame = grid[1] * grid[2] / m2;
        let stamps = timestamps(
            &clip.frame_indices,
            clip.fps,
            self.video.temporal_patch_size,
        );
        let mut s = String::new();
        for t in stamps.iter().take(grid[0]) {
            s.push_str(&timestamp_text(*t));
            s.push_str(VISION_START);
            s.push_str(&VIDEO_PAD.repeat(per_frame));
            s.push_str(VISION_END);
        }
        Ok(s)
    }

    /// Tokenises text that already holds the expanded placeholders.
    pub fn tokenize(&self, text: &str) -> Result<Vec<u32>, EvaluatorError> {
        let enc = self
            .tokenizer
            .encode(text, true)
            .map_err(|e| EvaluatorError::Tokenizer(e.to_string()))?;
        Ok(enc.get_ids().to_vec())
    }

    /// Full processing of a conversation (generation prompt appended).
    pub fn process(&self, messages: &[Message]) -> Result<ProcessedPrompt, EvaluatorError> {
        let text = self.render(messages, true)?;
        let mut images = Vec::new();
        let mut videos = Vec::new();
        for m in messages {
            if let Content::Parts(parts) = &m.content {
                for p in parts {
                    match p {
                        Part::Image(i) => images.push(i),
                        Part::Video(v) => videos.push(v),
                        Part::Text(_) => {}
                    }
                }
            }
        }
        let mut out = ProcessedPrompt {
            text: text.clone(),
            input_ids: Vec::new(),
            pixel_values: Vec::new(),
            image_grid_thw: Vec::new(),
            pixel_values_videos: Vec::new(),
            video_grid_thw: Vec::new(),
            patch_dim: 3
                * self.image.temporal_patch_size
                * self.image.patch_size
                * self.image.patch_size,
        };
        let mut image_text = Vec::new();
        for img in images {
            let (v, g) = self.image_pixels(img)?;
            out.pixel_values.extend(v);
            out.image_grid_thw.push(g);
            let m2 = self.image.merge_size * self.image.merge_size;
            image_text.push(IMAGE_PAD.repeat(g[0] * g[1] * g[2] / m2));
        }
        let mut video_text = Vec::new();
        for clip in videos {
            let (v, g) = self.video_pixels(&clip.frames)?;
            out.pixel_values_videos.extend(v);
            out.video_grid_thw.push(g);
            video_text.push(self.video_placeholder(clip, g)?);
        }
        let expanded = expand_placeholders(&text, &image_text, &video_text)?;
        out.input_ids = self.tokenize(&expanded)?;
        Ok(out)
    }
}

/// Replaces, in order, each `<|image_pad|>` by its image's pads and each
/// `<|vision_start|><|video_pad|><|vision_end|>` by its video's timestamped blocks.
pub fn expand_placeholders(
    text: &str,
    images: &[String],
    videos: &[String],
) -> Result<String, EvaluatorError> {
    let wrapper = format!("{VISION_START}{VIDEO_PAD}{VISION_END}");
    let mut out = String::with_capacity(text.len());
    let (mut ni, mut nv) = (0, 0);
    let mut rest = text;
    while !rest.is_empty() {
        if let Some(r) = rest.strip_prefix(wrapper.as_str()) {
            let v = videos.get(nv).ok_or_else(|| {
                EvaluatorError::input(
                    "videos",
                    "the prompt has more video placeholders than videos",
                )
            })?;
            out.push_str(v);
            nv += 1;
            rest = r;
        } else if let Some(r) = rest.strip_prefix(IMAGE_PAD) {
            let i = images.get(ni).ok_or_else(|| {
                EvaluatorError::input(
                    "images",
                    "the prompt has more image placeholders than images",
                )
            })?;
            out.push_str(i);
            ni += 1;
            rest = r;
        } else {
            let ch = rest.chars().next().map_or(1, char::len_utf8);
            out.push_str(&rest[..ch]);
            rest = &rest[ch..];
        }
    }
    if ni != images.len() || nv != videos.len() {
        return Err(EvaluatorError::input(
            "messages",
            format!(
                "{} images / {} videos given but the prompt places {ni} / {nv}",
                images.len(),
                videos.len()
            ),
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamps_match_python() {
        // _calculate_timestamps([0, 2, 4, 6], 2.0, 2) -> [0.5, 2.5]; odd count repeats the last.
        assert_eq!(timestamps(&[0, 2, 4, 6], 2.0, 2), vec![0.5, 2.5]);
        assert_eq!(timestamps(&[0, 3, 6], 2.0, 2), vec![0.75, 3.0]);
        assert!(timestamps(&[0, 1], 2.0, 0).is_empty());
        // Python: f"{0.25:.1f}" = "0.2", f"{0.75:.1f}" = "0.8", f"{2.5:.1f}" = "2.5"
        assert_eq!(timestamp_text(0.25), "<0.2 seconds>");
        assert_eq!(timestamp_text(0.75), "<0.8 seconds>");
        assert_eq!(timestamp_text(2.5), "<2.5 seconds>");
    }

    #[test]
    fn placeholder_counts_must_match() {
        let t = "a<|image_pad|>b<|vision_start|><|video_pad|><|vision_end|>c";
        let s = expand_placeholders(t, &["I".into()], &["V".into()]).unwrap();
        assert_eq!(s, "aIbVc");
        assert!(expand_placeholders(t, &[], &["V".into()]).is_err());
        assert!(expand_placeholders(t, &["I".into(), "J".into()], &["V".into()]).is_err());
    }
}
