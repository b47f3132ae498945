//! Test fixtures: small episode datasets written by hand (only the tensors an evaluation
//! run reads), so that a test controls every byte a run sees. The format itself is
//! `pelican_data::episodes`.

use std::path::Path;

use pelican_data::episodes::{FORMAT, MANIFEST_FILE, TENSORS_FILE};
use safetensors::Dtype as StDtype;
use safetensors::tensor::TensorView;

/// One episode of a test dataset.
pub(crate) struct TestEpisode {
    pub seed: i64,
    pub policy: u32,
    pub success: bool,
    pub joints: Vec<Vec<f32>>,
    pub shade: u8,
}

/// Writes an episode dataset with `frames` frames of `size` x `size`.
pub(crate) fn write_dataset(
    dir: &Path,
    task: (&str, &str),
    policies: &[&str],
    size: u32,
    frames: usize,
    episodes: &[TestEpisode],
) {
    std::fs::create_dir_all(dir).unwrap();
    let n = episodes.len();
    let (s, j) = (size as usize, episodes[0].joints[0].len());
    let mut rgb = Vec::with_capacity(n * frames * s * s * 3);
    let mut joints = Vec::new();
    for e in episodes {
        for t in 0..frames {
            for p in 0..s * s {
                rgb.extend([e.shade, (p % 251) as u8, t as u8]);
            }
        }
        for row in &e.joints {
            joints.extend(row.iter().flat_map(|v| v.to_le_bytes()));
        }
    }
    let success: Vec<u8> = episodes.iter().map(|e| u8::from(e.success)).collect();
    let policy: Vec<u8> = episodes
        .iter()
        .flat_map(|e| e.policy.to_le_bytes())
        .collect();
    let seed: Vec<u8> = episodes.iter().flat_map(|e| e.seed.to_le_bytes()).collect();
    let tensors = vec![
        (
            "rgb",
            TensorView::new(StDtype::U8, vec![n, frames, s, s, 3], &rgb).unwrap(),
        ),
        (
            "joints",
            TensorView::new(StDtype::F32, vec![n, frames, j], &joints).unwrap(),
        ),
        (
            "success",
            TensorView::new(StDtype::U8, vec![n], &success).unwrap(),
        ),
        (
            "policy",
            TensorView::new(StDtype::U32, vec![n], &policy).unwrap(),
        ),
        (
            "seed",
            TensorView::new(StDtype::I64, vec![n], &seed).unwrap(),
        ),
    ];
    safetensors::serialize_to_file(tensors, None, &dir.join(TENSORS_FILE)).unwrap();
    let manifest = serde_json::json!({
        "format": FORMAT,
        "task": {"name": task.0, "instruction": task.1,
                 "checklist": {"success": ["the cube is lifted"], "failure": ["the cube falls"]}},
        "robot": "franka_panda", "camera": "tabletop",
        "camera_spec": {"fx": 60.0, "fy": 60.0, "cx": size as f64 / 2.0, "cy": size as f64 / 2.0,
                        "width": size, "height": size,
                        "T_cam": [0,-1,0,0, 0,0,-1,0.5, 1,0,0,1.8, 0,0,0,1]},
        "width": size, "height": size, "frames": frames, "fps": 4.0,
        "split": "test", "seeds": [0, n],
        "policies": policies, "episodes": n,
        "successes": success.iter().map(|&b| u64::from(b)).sum::<u64>(),
        "generator": "pelican-engine tests"
    });
    std::fs::write(
        dir.join(MANIFEST_FILE),
        serde_json::to_string_pretty(&manifest).unwrap(),
    )
    .unwrap();
}

pub(crate) fn panda_rows(speed: f32, frames: usize) -> Vec<Vec<f32>> {
    (0..frames)
        .map(|t| {
            let s = t as f32 * 0.02 * speed;
            vec![s, -0.3, 0.0, -2.0 + s, 0.0, 1.8, 0.8, 0.03]
        })
        .collect()
}
