//! Where an outcome is kept or lost, and whether the actions drive the rollout (the demo's
//! diagnostics): the evaluator's AUROC on the same clips as simulator video, as simulator
//! video through the world model's own resolution (its round trip), as world-model video and
//! as world-model video of shuffled actions; an evaluator-free check (the cube's position in
//! the last frame, located by its colour as the reference world draws it); per-state
//! agreement of imagined and simulated outcomes across Best-of-N candidates with the
//! shuffled-action control for selection and ranking; fidelity by horizon against the
//! copy-the-first-frame baseline.

use std::path::Path;

use image::RgbImage;
use pelican_models::pixel::PixelConfig;
use pelican_models::pixel::frames::{pool_frame, upsample_to_u8};
use pelican_proto::v1;
use pelican_report::{Block, Section, Table};

use super::policy_eval::{ConditionOutcome, Fidelity, PolicyEvaluation};
use super::selection::SelectionState;

/// The world model's own input and output resolution, applied to simulator frames: what its
/// frames could show at best.
#[derive(Debug, Clone)]
pub struct RoundTrip {
    name: String,
    frame_size: usize,
    work_size: usize,
}

impl RoundTrip {
    /// The round trip of the world model in `dir`, when it is a pixel-space model.
    pub fn of_world_model(dir: &Path) -> Option<Self> {
        let cfg: PixelConfig = pelican_models::pixel::read_config(dir).ok()?;
        Some(Self {
            name: format!(
                "average-pooled to {0}x{0} and upsampled bilinearly (the pixel model's resolution)",
                cfg.work_size
            ),
            frame_size: cfg.frame_size,
            work_size: cfg.work_size,
        })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// The frame through the round trip (frames of another size pass unchanged).
    pub fn apply(&self, frame: &RgbImage) -> RgbImage {
        let s = self.frame_size as u32;
        if frame.dimensions() != (s, s) {
            return frame.clone();
        }
        let mut pooled = Vec::with_capacity(self.work_size * self.work_size * 3);
        pool_frame(
            frame.as_raw(),
            self.frame_size,
            self.frame_size / self.work_size,
            &mut pooled,
        );
        let raw = upsample_to_u8(&pooled, self.work_size, self.frame_size);
        RgbImage::from_raw(s, s, raw).unwrap_or_else(|| frame.clone())
    }
}

/// Whether a pixel shows the red cube: the reference world shades the albedo (210, 40, 35)
/// by its light, so red stays far above green and blue.
fn is_cube_red(p: &image::Rgb<u8>) -> bool {
    let [r, g, b] = p.0.map(u16::from);
    r >= 70 && r >= 2 * g + 10 && r >= 2 * b + 10
}

/// Centre (x, y) in pixels of the cube's visible pixels; `None` when fewer than 2 show it.
pub fn cube_centre(frame: &RgbImage) -> Option<(f64, f64)> {
    let (mut n, mut sx, mut sy) = (0usize, 0f64, 0f64);
    for (x, y, p) in frame.enumerate_pixels() {
        if is_cube_red(p) {
            n += 1;
            sx += f64::from(x);
            sy += f64::from(y);
        }
    }
    (n >= 2).then(|| (sx / n as f64, sy / n as f64))
}

/// Euclidean distance, when both points exist.
pub fn distance(a: Option<(f64, f64)>, b: Option<(f64, f64)>) -> Option<f64> {
    let ((ax, ay), (bx, by)) = (a?, b?);
    Some(((ax - bx).powi(2) + (ay - by).powi(2)).sqrt())
}

fn auroc(labels: &[bool], scores: &[f64]) -> Option<f64> {
    pelican_stats::calibration(labels, scores, 0.5)
        .ok()
        .and_then(|r| r.auroc)
}

fn accuracy(labels: &[bool], decisions: &[bool]) -> f64 {
    let right = labels.iter().zip(decisions).filter(|(l, d)| l == d).count();
    right as f64 / labels.len().max(1) as f64
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "undefined".to_string(), |x| format!("{x:.digits$}"))
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (mut n, mut s) = (0usize, 0f64);
    for v in values {
        n += 1;
        s += v;
    }
    (n > 0).then(|| s / n as f64)
}

/// The measured figures of the diagnostics, also stored in report.json.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Diagnostics {
    pub rows: Vec<DiagnosticRow>,
    pub action_control: ActionControl,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct DiagnosticRow {
    pub video: String,
    pub clips: usize,
    pub auroc: Option<f64>,
    pub accuracy: f64,
    /// Mean cube-centre distance in the last frame (px) over clips where both show the cube.
    pub cube_error_px: Option<f64>,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct ActionControl {
    /// Mean over states whose pool holds both outcomes of the AUROC of the imagined q against
    /// the simulated outcome across the pool's candidates.
    pub per_state_auroc: Option<f64>,
    pub states_with_both_outcomes: usize,
    pub selection_success: f64,
    pub shuffled_selection_success: f64,
    pub random_selection_success: f64,
    pub selection_recall: Option<f64>,
    pub shuffled_selection_recall: Option<f64>,
    pub spearman: Option<f64>,
    pub shuffled_spearman: Option<f64>,
    pub pearson: Option<f64>,
    pub shuffled_pearson: Option<f64>,
}

fn row(
    name: &str,
    outcomes: &[ConditionOutcome],
    scores: impl Fn(&ConditionOutcome) -> Option<&super::ScoreRow>,
    cube: impl Fn(&ConditionOutcome) -> Option<f64>,
) -> Option<DiagnosticRow> {
    let picked: Vec<(&ConditionOutcome, &super::ScoreRow)> = outcomes
        .iter()
        .filter_map(|o| scores(o).map(|s| (o, s)))
        .collect();
    if picked.is_empty() {
        return None;
    }
    let labels: Vec<bool> = picked.iter().map(|(o, _)| o.true_success).collect();
    let q: Vec<f64> = picked.iter().map(|(_, s)| s.q.clamp(0.0, 1.0)).collect();
    let decisions: Vec<bool> = picked.iter().map(|(_, s)| s.success).collect();
    Some(DiagnosticRow {
        video: name.to_string(),
        clips: picked.len(),
        auroc: auroc(&labels, &q),
        accuracy: accuracy(&labels, &decisions),
        cube_error_px: mean(picked.iter().filter_map(|(o, _)| cube(o))),
    })
}

fn correlation(
    r: &v1::RankPoliciesResponse,
    pick: fn(&v1::RankingMetrics) -> &Option<v1::Correlation>,
) -> Option<f64> {
    r.metrics
        .as_ref()
        .and_then(|m| pick(m).as_ref())
        .map(|c| c.value)
}

/// Computes the diagnostics from the policy-evaluation and selection records.
pub fn measure(
    evaluation: &PolicyEvaluation,
    states: &[SelectionState],
    round_trip: Option<&RoundTrip>,
) -> Diagnostics {
    let o = &evaluation.outcomes;
    let mut rows = Vec::new();
    rows.extend(row("simulator video", o, |x| Some(&x.real), |_| Some(0.0)));
    if let Some(rt) = round_trip {
        rows.extend(row(
            &format!("simulator video {}", rt.name()),
            o,
            |x| x.round_trip.as_ref(),
            |x| x.round_trip_cube_error_px,
        ));
    }
    rows.extend(row(
        "world model, the clip's own actions",
        o,
        |x| Some(&x.imagined),
        |x| x.cube_error_px,
    ));
    rows.extend(row(
        "world model, shuffled checkpoints' actions (control)",
        o,
        |x| Some(&x.shuffled),
        |_| None,
    ));

    let mut per_state = Vec::new();
    for s in states {
        let both =
            s.candidate_success.iter().any(|&x| x) && s.candidate_success.iter().any(|&x| !x);
        if both {
            let q: Vec<f64> = s
                .pelican_scores
                .iter()
                .map(|r| r.q.clamp(0.0, 1.0))
                .collect();
            if let Some(a) = auroc(&s.candidate_success, &q) {
                per_state.push(a);
            }
        }
    }
    let n = states.len().max(1) as f64;
    let success = |pick: fn(&SelectionState) -> usize| {
        states
            .iter()
            .filter(|s| s.candidate_success[pick(s)])
            .count() as f64
            / n
    };
    let recall = |pick: fn(&SelectionState) -> usize| {
        let with: Vec<&SelectionState> = states
            .iter()
            .filter(|s| s.candidate_success.iter().any(|&x| x))
            .collect();
        (!with.is_empty()).then(|| {
            with.iter().filter(|s| s.candidate_success[pick(s)]).count() as f64 / with.len() as f64
        })
    };
    let action_control = ActionControl {
        per_state_auroc: mean(per_state.iter().copied()),
        states_with_both_outcomes: per_state.len(),
        selection_success: success(|s| s.pelican_choice),
        shuffled_selection_success: success(|s| s.shuffled_choice),
        random_selection_success: success(|s| s.random_choice),
        selection_recall: recall(|s| s.pelican_choice),
        shuffled_selection_recall: recall(|s| s.shuffled_choice),
        spearman: correlation(&evaluation.ranking, |m| &m.spearman),
        shuffled_spearman: correlation(&evaluation.ranking_shuffled, |m| &m.spearman),
        pearson: correlation(&evaluation.ranking, |m| &m.pearson),
        shuffled_pearson: correlation(&evaluation.ranking_shuffled, |m| &m.pearson),
    };
    Diagnostics {
        rows,
        action_control,
    }
}

fn pct(v: f64) -> String {
    format!("{:.1} %", 100.0 * v)
}

/// The report sections of the diagnostics.
pub fn sections(d: &Diagnostics, fidelity: &Fidelity) -> Vec<Section> {
    let mut kept = Section::new("Where the outcome is kept or lost");
    kept.blocks.push(Block::Text(
        "The same policy-evaluation clips, scored by the evaluator against the simulator's \
         labels (success AUROC of q, accuracy of the success decision), and the distance \
         between the cube's centre in the last frame and in the simulator's (located by its \
         colour, over clips where both frames show it). A drop between two rows is where the \
         outcome is lost; the control row must fall to chance."
            .into(),
    ));
    let mut t = Table::new([
        "video",
        "clips",
        "evaluator AUROC",
        "accuracy",
        "cube position error, last frame (px)",
    ]);
    for r in &d.rows {
        t.push_row([
            r.video.clone(),
            r.clips.to_string(),
            opt(r.auroc, 3),
            format!("{:.3}", r.accuracy),
            opt(r.cube_error_px, 2),
        ]);
    }
    kept.blocks.push(Block::Table(t));

    let a = &d.action_control;
    let mut control = Section::new("Do the actions drive the rollout?");
    control.blocks.push(Block::Text(format!(
        "Per-state agreement: the AUROC of the imagined q against the simulated outcome across \
         the candidates of one state, averaged over the {} selection states whose pool holds both \
         outcomes. Shuffled-action control: every candidate (or checkpoint) is imagined with \
         another's actions and graded by its own outcome, so a method whose choice follows the \
         imagined outcome of the actions falls to chance under it (checkpoints: a seeded permutation per condition; candidates: each imagined with the next one's actions).",
        a.states_with_both_outcomes
    )));
    let mut t = Table::new(["measure", "actions as given", "shuffled actions", "chance"]);
    t.push_row([
        "per-state AUROC (imagined q vs simulated outcome)".to_string(),
        opt(a.per_state_auroc, 3),
        String::new(),
        "0.500".to_string(),
    ]);
    t.push_row([
        "Best-of-N selection success".to_string(),
        pct(a.selection_success),
        pct(a.shuffled_selection_success),
        format!("{} (random of M)", pct(a.random_selection_success)),
    ]);
    t.push_row([
        "selection recall".to_string(),
        opt(a.selection_recall.map(|v| 100.0 * v), 1) + " %",
        opt(a.shuffled_selection_recall.map(|v| 100.0 * v), 1) + " %",
        String::new(),
    ]);
    t.push_row([
        "ranking Spearman rho".to_string(),
        opt(a.spearman, 3),
        opt(a.shuffled_spearman, 3),
        "0".to_string(),
    ]);
    t.push_row([
        "ranking Pearson r".to_string(),
        opt(a.pearson, 3),
        opt(a.shuffled_pearson, 3),
        "0".to_string(),
    ]);
    control.blocks.push(Block::Table(t));

    let mut horizon = Section::new("Fidelity by horizon");
    horizon.blocks.push(Block::Text(
        "Mean PSNR and SSIM of the predicted frame at each step against the simulator's, beside \
         repeating the first frame."
            .into(),
    ));
    let mut t = Table::new([
        "frame",
        "PSNR (dB)",
        "copy PSNR (dB)",
        "SSIM",
        "copy SSIM",
        "beats copy in both",
    ]);
    for (i, (((p, cp), s), cs)) in fidelity
        .psnr_by_frame
        .iter()
        .zip(&fidelity.copy_first_psnr_by_frame)
        .zip(&fidelity.ssim_by_frame)
        .zip(&fidelity.copy_first_ssim_by_frame)
        .enumerate()
    {
        t.push_row([
            (i + 1).to_string(),
            format!("{p:.2}"),
            format!("{cp:.2}"),
            format!("{s:.3}"),
            format!("{cs:.3}"),
            if p > cp && s > cs { "yes" } else { "no" }.to_string(),
        ]);
    }
    horizon.blocks.push(Block::Table(t));
    vec![kept, control, horizon]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cube_is_found_by_its_colour() {
        let mut frame = RgbImage::from_pixel(16, 16, image::Rgb([120, 110, 100]));
        for y in 4..6 {
            for x in 10..12 {
                frame.put_pixel(x, y, image::Rgb([150, 30, 25]));
            }
        }
        let (x, y) = cube_centre(&frame).unwrap();
        assert_eq!((x, y), (10.5, 4.5));
        assert!(cube_centre(&RgbImage::from_pixel(8, 8, image::Rgb([120, 110, 100]))).is_none());
        assert_eq!(distance(Some((0.0, 0.0)), Some((3.0, 4.0))), Some(5.0));
        assert_eq!(distance(None, Some((3.0, 4.0))), None);
    }

    #[test]
    fn shuffled_sources_permute_the_checkpoints_and_mix_them_over_conditions() {
        use super::super::policy_eval::shuffled_source;
        let mut counts = [[0usize; 5]; 5];
        for c in 0..500 {
            let mut seen: Vec<usize> = (0..5).map(|k| shuffled_source(k, c, 5, 3)).collect();
            for (k, &src) in seen.iter().enumerate() {
                counts[k][src] += 1;
            }
            seen.sort_unstable();
            assert_eq!(seen, vec![0, 1, 2, 3, 4], "a permutation per condition");
        }
        for row in counts {
            for n in row {
                assert!((60..=140).contains(&n), "uneven mixing {row:?}");
            }
        }
        assert_eq!(shuffled_source(2, 7, 5, 3), shuffled_source(2, 7, 5, 3));
    }
}
