//! An `episodes-v1` dataset (simulator episodes, imagined rollouts) exported as a LeRobot v3.0
//! dataset (docs/lerobot.md, "Export"), read one episode at a time by byte ranges and written
//! through [`LeRobotWriter`], so nothing is left at the target if any episode is refused.
//!
//! Columns: `action` (f32 [28]: the unified row of the frame, frame 0 = the initial state, as
//! episodes-v1 stores it; element names are the unified slot names), `observation.joints`
//! (f32 [J], the same in URDF actuated-joint order), `next.success` and `next.done` (bool, at
//! the last frame); cameras `observation.images.<camera>` (the RGB frames) and
//! `pelican.action_video` (the skeleton action video); episode fields `success`, `progress`,
//! `valid`, `policy` (index into `meta/info.json`'s `pelican.policies`) and `seed`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use image::RgbImage;
use safetensors::Dtype;

use super::encode::EncodeOptions;
use super::mapping::slot_name;
use super::writer::{
    CameraFeature, EpisodeInput, LeRobotWriter, NumericDtype, NumericFeature, WriterSpec,
};
use crate::episodes::packed::{PackedFile, TensorSpan, f32s};
use crate::episodes::{TENSORS_FILE, UNIFIED_DIM, read_manifest};
use crate::error::{DataError, Result};

/// Manifest key of per-episode evaluator scores (`[{"q", "p", "a", "u"}, ...]`, one object per
/// episode), which `pelican imagine --evaluator` writes; exported as episode fields
/// `evaluator.q`, `evaluator.p`, `evaluator.a`, `evaluator.u`.
pub const SCORES_KEY: &str = "evaluator_scores";
const SCORE_FIELDS: [&str; 4] = ["q", "p", "a", "u"];

/// Video key of the skeleton action video.
pub const ACTION_VIDEO_KEY: &str = "pelican.action_video";

/// What an export wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportSummary {
    /// The dataset folder.
    pub out: PathBuf,
    /// Episodes.
    pub episodes: usize,
    /// Frames (rows).
    pub frames: usize,
}

/// Exports the episodes-v1 dataset at `src` as a LeRobot v3.0 dataset at `out` (which must not
/// exist); `limit` exports only the first episodes.
pub fn episodes_to_lerobot(
    src: &Path,
    out: &Path,
    encode: EncodeOptions,
    limit: Option<usize>,
) -> Result<ExportSummary> {
    let manifest = read_manifest(src)?;
    let fps = manifest.fps.unwrap_or(4.0);
    if fps.fract() != 0.0 || !(1.0..=1000.0).contains(&fps) {
        return Err(crate::error::invalid(
            "fps",
            format!("LeRobot needs a whole fps, the manifest says {fps}"),
        ));
    }
    let mut file = PackedFile::open(&src.join(TENSORS_FILE))?;
    let n = limit.map_or(manifest.episodes, |l| l.min(manifest.episodes));
    let (f, h, w) = (
        manifest.frames,
        manifest.height as usize,
        manifest.width as usize,
    );
    let all = manifest.episodes;
    let rgb = file.tensor_shaped("rgb", Dtype::U8, &[all, f, h, w, 3])?;
    let action_video = file.tensor_shaped("action_video", Dtype::U8, &[all, f, h, w, 3])?;
    let unified = file.tensor_shaped("unified", Dtype::F32, &[all, f, UNIFIED_DIM])?;
    let joints = file.tensor("joints", Dtype::F32)?;
    let j = *joints
        .shape
        .get(2)
        .ok_or_else(|| crate::error::format_error(file.path(), "`joints` must be [N, F, J]"))?;
    let scalars =
        |file: &mut PackedFile, name: &str, dtype: Dtype, size: usize| -> Result<Vec<f64>> {
            let span = file.tensor_shaped(name, dtype, &[all])?;
            let bytes = file.read_all(&span)?;
            Ok(bytes
                .chunks_exact(size)
                .map(|c| match size {
                    1 => f64::from(c[0]),
                    4 => f64::from(u32::from_le_bytes([c[0], c[1], c[2], c[3]])),
                    _ => {
                        i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f64
                    }
                })
                .collect())
        };
    let success = scalars(&mut file, "success", Dtype::U8, 1)?;
    let progress = scalars(&mut file, "progress", Dtype::U8, 1)?;
    let valid = scalars(&mut file, "valid", Dtype::U8, 1)?;
    let policy = scalars(&mut file, "policy", Dtype::U32, 4)?;
    let seed = scalars(&mut file, "seed", Dtype::I64, 8)?;

    // evaluator scores of imagined rollouts, checked before anything is written
    let scores: Option<Vec<[f64; 4]>> = match manifest.extra.get(SCORES_KEY) {
        None => None,
        Some(value) => {
            let manifest_path = src.join(crate::episodes::MANIFEST_FILE);
            let bad = |reason: String| {
                crate::error::format_error(&manifest_path, format!("`{SCORES_KEY}`: {reason}"))
            };
            let list = value.as_array().ok_or_else(|| bad("not an array".into()))?;
            if list.len() != manifest.episodes {
                return Err(bad(format!(
                    "{} entries for {} episodes",
                    list.len(),
                    manifest.episodes
                )));
            }
            let mut out = Vec::with_capacity(list.len());
            for (i, entry) in list.iter().enumerate() {
                let mut row = [0.0; 4];
                for (k, name) in SCORE_FIELDS.iter().enumerate() {
                    row[k] = entry
                        .get(name)
                        .and_then(|v| v.as_f64())
                        .filter(|v| v.is_finite())
                        .ok_or_else(|| bad(format!("episode {i}: no finite `{name}`")))?;
                }
                out.push(row);
            }
            Some(out)
        }
    };
    let camera_key = format!(
        "observation.images.{}",
        if manifest.camera.is_empty() {
            "main"
        } else {
            &manifest.camera
        }
    );
    let spec = WriterSpec {
        fps: fps as u32,
        robot_type: (!manifest.robot.is_empty()).then(|| manifest.robot.clone()),
        features: vec![
            NumericFeature {
                name: "action".into(),
                width: UNIFIED_DIM,
                names: Some((0..UNIFIED_DIM).map(slot_name).collect()),
                dtype: NumericDtype::Float32,
            },
            NumericFeature {
                name: "observation.joints".into(),
                width: j,
                names: None,
                dtype: NumericDtype::Float32,
            },
            NumericFeature {
                name: "next.success".into(),
                width: 1,
                names: None,
                dtype: NumericDtype::Bool,
            },
            NumericFeature {
                name: "next.done".into(),
                width: 1,
                names: None,
                dtype: NumericDtype::Bool,
            },
        ],
        cameras: [camera_key.as_str(), ACTION_VIDEO_KEY]
            .iter()
            .map(|k| CameraFeature {
                key: k.to_string(),
                width: manifest.width,
                height: manifest.height,
            })
            .collect(),
        episode_fields: ["success", "progress", "valid", "policy", "seed"]
            .iter()
            .map(|s| s.to_string())
            .chain(
                scores
                    .iter()
                    .flat_map(|_| SCORE_FIELDS.iter().map(|k| format!("evaluator.{k}"))),
            )
            .collect(),
        encode,
        // the policy names and the source manifest's own block, for people and for pelican
        info_extra: BTreeMap::from([(
            "pelican".to_string(),
            serde_json::json!({
                "source_format": crate::episodes::FORMAT,
                "task": manifest.task.name,
                "camera": manifest.camera,
                "camera_spec": manifest.camera_spec,
                "policies": manifest.policies,
                "source": manifest.extra.get("source"),
            }),
        )]),
    };
    let mut writer = LeRobotWriter::create(out, spec)?;
    let frame_bytes = h * w * 3;
    let frames_of = |file: &mut PackedFile, span: &TensorSpan, i: usize| -> Result<Vec<RgbImage>> {
        let bytes = file.read_range(span, i * f * frame_bytes, f * frame_bytes)?;
        Ok(bytes
            .chunks_exact(frame_bytes)
            .map(|c| RgbImage::from_raw(w as u32, h as u32, c.to_vec()).expect("sized chunk"))
            .collect())
    };
    for i in 0..n {
        let mut columns = BTreeMap::new();
        columns.insert(
            "action".to_string(),
            f32s(&file.read_range(&unified, i * f * UNIFIED_DIM * 4, f * UNIFIED_DIM * 4)?),
        );
        columns.insert(
            "observation.joints".to_string(),
            f32s(&file.read_range(&joints, i * f * j * 4, f * j * 4)?),
        );
        let last = |v: bool| {
            (0..f)
                .map(|t| f32::from(u8::from(v && t + 1 == f)))
                .collect::<Vec<_>>()
        };
        columns.insert("next.success".to_string(), last(success[i] == 1.0));
        columns.insert("next.done".to_string(), last(true));
        let frames = BTreeMap::from([
            (camera_key.clone(), frames_of(&mut file, &rgb, i)?),
            (
                ACTION_VIDEO_KEY.to_string(),
                frames_of(&mut file, &action_video, i)?,
            ),
        ]);
        let mut fields = BTreeMap::from([
            ("success".to_string(), success[i]),
            ("progress".to_string(), progress[i]),
            ("valid".to_string(), valid[i]),
            ("policy".to_string(), policy[i]),
            ("seed".to_string(), seed[i]),
        ]);
        if let Some(scores) = &scores {
            for (k, name) in SCORE_FIELDS.iter().enumerate() {
                fields.insert(format!("evaluator.{name}"), scores[i][k]);
            }
        }
        writer
            .add_episode(&EpisodeInput {
                task: &manifest.task.instruction,
                length: f,
                columns: &columns,
                frames: &frames,
                fields: &fields,
            })
            .map_err(DataError::from)?;
    }
    let out = writer.finish()?;
    Ok(ExportSummary {
        out,
        episodes: n,
        frames: n * f,
    })
}
