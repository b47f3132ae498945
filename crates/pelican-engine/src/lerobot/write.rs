//! The two ends of a [`ClipSource`]: an episodes-v1 folder on disk ([`import`], for training
//! and `pelican lerobot import`), and a suite's conditions in memory ([`suite_episodes`]),
//! which are what reading that folder back gives: the same clips, their joint rows rounded to
//! f32 as the folder stores them, so a suite on the dataset and a suite on its import agree
//! item for item.

use std::path::Path;

use pelican_data::episodes::{DatasetWriter, EpisodeRecord, SelectedEpisode, SelectedEpisodes};
use pelican_embodiment::{ActionRows, Clamp, render_action_video};

use super::clips::{CLIP_FRAMES, ClipSource, Clips};
use super::robot::Robots;
use super::{Result, input};

/// What an import wrote.
#[derive(Debug, Clone)]
pub struct ImportSummary {
    /// Clips written.
    pub clips: usize,
    /// Episodes of the LeRobot dataset.
    pub episodes: usize,
    /// Episodes too short for one clip.
    pub skipped: usize,
    /// Rows between consecutive clip frames (0 for whole-episode clips).
    pub stride: usize,
}

/// Writes the clips of the LeRobot dataset at `dataset_dir`, mapped by `mapping_path`, as an
/// episodes-v1 folder at `out` (which must not hold a dataset), frames at `size`, with the
/// skeleton action video of each clip rendered through the mapped camera.
pub fn import(
    dataset_dir: &Path,
    mapping_path: &Path,
    robots: Robots<'_>,
    out: &Path,
    size: (u32, u32),
    clips: Clips,
) -> Result<ImportSummary> {
    let source = ClipSource::open(dataset_dir, mapping_path, robots, size, clips)?;
    let total = source.total()?;
    let dof = source.robot().model().dof();
    let mut writer = DatasetWriter::create(out, total, CLIP_FRAMES, size.1, size.0, dof)?;
    let policy_name = source.policy_name();
    let instruction = source.read(total, |i, clip| {
        let action_video = render_action_video(
            source.robot(),
            source.camera(),
            ActionRows::Native(&clip.joints),
            Clamp::Reject,
        )
        .map_err(|e| {
            input(
                dataset_dir,
                format!("episode {}: action video: {e}", clip.episode),
            )
        })?;
        writer.write(
            i,
            &EpisodeRecord {
                seed: clip.seed,
                policy: 0,
                policy_name: &policy_name,
                rgb: &clip.rgb,
                action_video: &action_video,
                joints: &clip.joints,
                unified: &clip.unified,
                success: clip.success,
                progress: if clip.success { 4 } else { 0 },
                valid: 1,
            },
        )?;
        Ok(())
    })?;
    writer.finish(source.manifest(instruction, total)?)?;
    Ok(ImportSummary {
        clips: total,
        episodes: source.episodes(),
        skipped: source.skipped(),
        stride: source.stride(),
    })
}

/// The first `limit` whole-episode clips of the LeRobot dataset at `dataset_dir` as a suite's
/// conditions: what `import(.., Clips::WholeEpisodes)` followed by reading the folder's first
/// `limit` episodes gives (frame 0, f32 joint rows, label, seed), without writing anything.
pub fn suite_episodes(
    dataset_dir: &Path,
    mapping_path: &Path,
    robots: Robots<'_>,
    size: (u32, u32),
    limit: usize,
) -> Result<SelectedEpisodes> {
    let source = ClipSource::open(
        dataset_dir,
        mapping_path,
        robots,
        size,
        Clips::WholeEpisodes,
    )?;
    let total = source.total()?;
    let mut episodes = Vec::with_capacity(limit.min(total));
    let instruction = source.read(limit, |index, clip| {
        let seed = i64::try_from(clip.seed).map_err(|_| {
            input(
                dataset_dir,
                format!("episode {}: seed {} exceeds i64", clip.episode, clip.seed),
            )
        })?;
        episodes.push(SelectedEpisode {
            index,
            seed,
            policy: 0,
            success: clip.success,
            initial_frame: clip.rgb.into_iter().next().expect("a clip has frames"),
            // episodes-v1 stores joint rows as f32
            joints: clip
                .joints
                .iter()
                .map(|row| row.iter().map(|&v| f64::from(v as f32)).collect())
                .collect(),
        });
        Ok(())
    })?;
    let mut manifest = source.manifest(instruction, total)?;
    manifest.format = pelican_data::episodes::FORMAT.into();
    // through JSON text, as the folder's manifest.json is read back: its camera's numbers are
    // then the ones a suite on the import sees, to the last bit
    let manifest = serde_json::to_string(&manifest)
        .and_then(|text| serde_json::from_str(&text))
        .map_err(|e| input(mapping_path, format!("manifest: {e}")))?;
    Ok(SelectedEpisodes {
        dir: dataset_dir.to_path_buf(),
        manifest,
        episodes,
    })
}
