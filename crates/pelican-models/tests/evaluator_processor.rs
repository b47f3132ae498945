//! Parity of the Rust Qwen3-VL processor with transformers' `Qwen3VLProcessor`: raw frames and
//! messages in, identical text, `input_ids` and grids, pixel values within 1e-5.
#![cfg(feature = "evaluator")]

use std::collections::HashMap;

use candle_core::{DType, Tensor};
use pelican_models::evaluator::image_ops::RgbFrame;
use pelican_models::evaluator::processor::{Content, Message, Part, Qwen3VlProcessor, VideoClip};
use serde_json::Value;

mod evaluator_common;
use evaluator_common::{CASES, fixtures, frame, load, spec};

fn messages(spec: &Value, tensors: &HashMap<String, Tensor>, fps: f64) -> Vec<Message> {
    let (mut ni, mut nv) = (0, 0);
    let indices = spec["frame_indices"].as_array();
    spec["messages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| {
            let content = match &m["content"] {
                Value::String(s) => Content::Text(s.clone()),
                Value::Array(items) => Content::Parts(
                    items
                        .iter()
                        .map(|it| match it["type"].as_str().unwrap() {
                            "text" => Part::Text(it["text"].as_str().unwrap().to_string()),
                            "image" => {
                                ni += 1;
                                Part::Image(frame(&tensors[&format!("raw_image_{}", ni - 1)]))
                            }
                            _ => {
                                nv += 1;
                                let v = &tensors[&format!("raw_video_{}", nv - 1)];
                                let frames = (0..v.dim(0).unwrap())
                                    .map(|i| frame(&v.get(i).unwrap()))
                                    .collect();
                                let idx = indices.unwrap()[nv - 1]
                                    .as_array()
                                    .unwrap()
                                    .iter()
                                    .map(|x| x.as_u64().unwrap() as usize)
                                    .collect();
                                Part::Video(VideoClip {
                                    frames,
                                    frame_indices: idx,
                                    fps,
                                })
                            }
                        })
                        .collect(),
                ),
                other @ (Value::Null | Value::Bool(_) | Value::Number(_) | Value::Object(_)) => {
                    panic!("content {other:?}")
                }
            };
            Message {
                role: m["role"].as_str().unwrap().to_string(),
                content,
            }
        })
        .collect()
}

fn grids(t: &Tensor) -> Vec<[usize; 3]> {
    t.to_vec2::<i64>()
        .unwrap()
        .into_iter()
        .map(|r| [r[0] as usize, r[1] as usize, r[2] as usize])
        .collect()
}

fn max_diff(a: &[f32], b: &Tensor) -> f32 {
    let b = b
        .to_dtype(DType::F32)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Pixel values within 1e-5 and identical grids, or both absent.
fn check_pixels(
    case: &str,
    t: &HashMap<String, Tensor>,
    key: &str,
    got: &[f32],
    got_grids: &[[usize; 3]],
    grid_key: &str,
) {
    match t.get(key) {
        Some(p) => {
            assert_eq!(
                got_grids,
                grids(&t[grid_key]).as_slice(),
                "{case}: {grid_key}"
            );
            let d = max_diff(got, p);
            println!("{case}: {key} max|diff| = {d:.2e}");
            assert!(d <= 1e-5, "{case}: {key} differ by {d}");
        }
        None => assert!(
            got.is_empty() && got_grids.is_empty(),
            "{case}: unexpected {key}"
        ),
    }
}

#[test]
fn processor_matches_transformers_on_every_fixture_input() {
    let spec = spec();
    let fps = spec["_meta"]["video_fps"].as_f64().unwrap();
    let proc = Qwen3VlProcessor::load(&fixtures().join("tiny_a/model")).unwrap();
    for case in CASES {
        let t = load(&format!("inputs_{case}.safetensors"));
        let out = proc.process(&messages(&spec[case], &t, fps)).unwrap();
        assert_eq!(
            out.text,
            spec[case]["text"].as_str().unwrap(),
            "{case}: rendered text"
        );
        let ids: Vec<u32> = t["input_ids"]
            .get(0)
            .unwrap()
            .to_vec1::<i64>()
            .unwrap()
            .iter()
            .map(|&x| x as u32)
            .collect();
        assert_eq!(out.input_ids, ids, "{case}: input_ids");
        check_pixels(
            case,
            &t,
            "pixel_values",
            &out.pixel_values,
            &out.image_grid_thw,
            "image_grid_thw",
        );
        check_pixels(
            case,
            &t,
            "pixel_values_videos",
            &out.pixel_values_videos,
            &out.video_grid_thw,
            "video_grid_thw",
        );
    }
}

#[test]
fn processor_refuses_mismatched_media() {
    let proc = Qwen3VlProcessor::load(&fixtures().join("tiny_a/model")).unwrap();
    let f = RgbFrame::new(32, 32, vec![0; 32 * 32 * 3]).unwrap();
    let clip = VideoClip {
        frames: vec![f.clone(); 4],
        frame_indices: vec![0, 1, 2],
        fps: 2.0,
    };
    let msg = Message {
        role: "user".into(),
        content: Content::Parts(vec![Part::Video(clip)]),
    };
    let err = proc.process(&[msg]).unwrap_err().to_string();
    assert!(err.contains("frame_indices"), "{err}");
    let small = RgbFrame::new(16, 16, vec![0; 16 * 16 * 3]).unwrap();
    let clip = VideoClip {
        frames: vec![f, small],
        frame_indices: vec![0, 1],
        fps: 2.0,
    };
    let msg = Message {
        role: "user".into(),
        content: Content::Parts(vec![Part::Video(clip)]),
    };
    let err = proc.process(&[msg]).unwrap_err().to_string();
    assert!(err.contains("frames"), "{err}");
}
