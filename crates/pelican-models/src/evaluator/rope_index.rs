//! 3-D position ids for the text decoder's multimodal RoPE (transformers' `get_rope_index`).
//!
//! Text tokens advance all three axes together. A run of image or video placeholder tokens takes
//! positions `start + (t, h, w)` over its merged grid, and the next token starts at
//! `max + 1`. Videos are split into one grid per temporal patch, because Qwen3-VL writes a
//! timestamp and its own `<|vision_start|>..<|vision_end|>` around every frame group.

use super::error::EvaluatorError;
use super::vision::GridThw;

/// Which placeholder a token is: 0 text, 1 image, 2 video (transformers' `mm_token_type_ids`).
pub fn token_types(ids: &[u32], image_token_id: u32, video_token_id: u32) -> Vec<u8> {
    ids.iter()
        .map(|&id| {
            if id == image_token_id {
                1
            } else if id == video_token_id {
                2
            } else {
                0
            }
        })
        .collect()
}

/// Position ids `[t, h, w]` for every token of every row.
///
/// `image_grids` / `video_grids` are consumed in order across rows, like transformers does.
/// Rows are assumed right-padded: padding tokens must be text and simply continue the count.
pub fn rope_index(
    rows: &[Vec<u32>],
    image_token_id: u32,
    video_token_id: u32,
    image_grids: &[GridThw],
    video_grids: &[GridThw],
    spatial_merge_size: usize,
) -> Result<Vec<[Vec<i64>; 3]>, EvaluatorError> {
    let frame_grids: Vec<GridThw> = video_grids
        .iter()
        .flat_map(|g| std::iter::repeat_n([1, g[1], g[2]], g[0]))
        .collect();
    let mut images = image_grids.iter();
    let mut frames = frame_grids.iter();
    let m = spatial_merge_size;
    let mut out = Vec::with_capacity(rows.len());
    for ids in rows {
        let types = token_types(ids, image_token_id, video_token_id);
        let mut pos: [Vec<i64>; 3] = [
            Vec::with_capacity(ids.len()),
            Vec::with_capacity(ids.len()),
            Vec::with_capacity(ids.len()),
        ];
        let mut current: i64 = 0;
        let mut i = 0;
        while i < ids.len() {
            let kind = types[i];
            let mut end = i + 1;
            while end < ids.len() && types[end] == kind {
                end += 1;
            }
            if kind == 0 {
                for k in 0..(end - i) as i64 {
                    for axis in &mut pos {
                        axis.push(current + k);
                    }
                }
                current += (end - i) as i64;
            } else {
                let (grid, field) = if kind == 1 {
                    (images.next(), "image_grid_thw")
                } else {
                    (frames.next(), "video_grid_thw")
                };
                let g = grid.ok_or_else(|| {
                    EvaluatorError::input(field, "fewer grids than placeholder runs in input_ids")
                })?;
                let (gt, gh, gw) = (g[0], g[1] / m, g[2] / m);
                if gt * gh * gw != end - i {
                    return Err(EvaluatorError::input(
                        field,
                        format!(
                            "grid {g:?} gives {} tokens but the placeholder run has {}",
                            gt * gh * gw,
                            end - i
                        ),
                    ));
                }
                let mut max = current;
                for t in 0..gt {
                    for h in 0..gh {
                        for w in 0..gw {
                            let p = [current + t as i64, current + h as i64, current + w as i64];
                            for (axis, v) in pos.iter_mut().zip(p) {
                                axis.push(v);
                                max = max.max(v);
                            }
                        }
                    }
                }
                current = max + 1;
            }
            i = end;
        }
        out.push(pos);
    }
    if images.next().is_some() {
        return Err(EvaluatorError::input(
            "image_grid_thw",
            "more grids than image placeholder runs in input_ids",
        ));
    }
    if frames.next().is_some() {
        return Err(EvaluatorError::input(
            "video_grid_thw",
            "more frame groups than video placeholder runs in input_ids",
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_then_image_then_text() {
        // 2 text, a 1x4x4 image (merge 2 -> 2x2 tokens), 2 text.
        let ids = vec![5, 6, 9, 9, 9, 9, 7, 8];
        let pos = rope_index(&[ids], 9, 10, &[[1, 4, 4]], &[], 2).unwrap();
        assert_eq!(pos[0][0], vec![0, 1, 2, 2, 2, 2, 4, 5]);
        assert_eq!(pos[0][1], vec![0, 1, 2, 2, 3, 3, 4, 5]);
        assert_eq!(pos[0][2], vec![0, 1, 2, 3, 2, 3, 4, 5]);
    }

    #[test]
    fn video_is_split_per_temporal_patch() {
        // a 2x2x2 video: two frame groups of one token each, separated by text.
        let ids = vec![1, 10, 2, 10];
        let pos = rope_index(&[ids], 9, 10, &[], &[[2, 2, 2]], 2).unwrap();
        assert_eq!(pos[0][0], vec![0, 1, 2, 3]);
        assert_eq!(pos[0][1], vec![0, 1, 2, 3]);
    }

    #[test]
    fn mismatched_grid_is_refused() {
        let err = rope_index(&[vec![9, 9, 9]], 9, 10, &[[1, 4, 4]], &[], 2).unwrap_err();
        assert!(err.to_string().contains("image_grid_thw"), "{err}");
        let err = rope_index(&[vec![1, 2]], 9, 10, &[[1, 4, 4]], &[], 2).unwrap_err();
        assert!(err.to_string().contains("more grids"), "{err}");
    }
}
