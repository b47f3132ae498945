//! Generation of episode datasets (`pelican sim generate`): scripted policies rolled out from
//! seeded initial states, rendered, and written through `pelican-data`'s [`DatasetWriter`],
//! which owns the episode format (documented in `pelican_data::episodes`).

use std::path::PathBuf;

pub use pelican_data::episodes::{
    DatasetWriter, EpisodeDataset, EpisodeRecord, Manifest, ManifestTask,
};

use crate::episode::{Episode, render_execution};
use crate::error::{Result, invalid};
use crate::policy::{NamedPolicy, all_policies, policy_by_name};
use crate::split::{SPLIT_SIZE, Split};
use crate::tasks::{CAMERA, FPS, FRAMES, Task};

/// The record of `ep` for the dataset writer.
pub fn record<'a>(ep: &'a Episode, policy: u32, policy_name: &'a str) -> EpisodeRecord<'a> {
    EpisodeRecord {
        seed: ep.seed,
        policy,
        policy_name,
        rgb: &ep.rgb,
        action_video: &ep.action_video,
        joints: &ep.joints,
        unified: &ep.unified,
        success: ep.success,
        progress: ep.progress,
        valid: ep.valid,
    }
}

/// What `pelican sim generate` asks for.
#[derive(Debug, Clone, PartialEq)]
pub struct GenerateOptions {
    /// Number of episodes.
    pub episodes: usize,
    /// Seed split.
    pub split: Split,
    /// First episode's index within the split.
    pub seed_offset: u64,
    /// One policy by name, or None for the mix of every policy (round-robin over
    /// [`all_policies`]).
    pub policy: Option<String>,
    /// Output folder.
    pub out: PathBuf,
    /// Write the per-episode folders for people.
    pub episode_folders: bool,
}

/// The policies of a generation run, in manifest order.
pub fn run_policies(policy: Option<&str>) -> Result<Vec<NamedPolicy>> {
    match policy {
        None | Some("all") => Ok(all_policies()),
        Some(name) => Ok(vec![policy_by_name(name)?]),
    }
}

/// Generates a dataset: episode i has seed `split.seed(seed_offset + i)` and is rolled out by
/// policy `i % policies` (round-robin, so the mix is even and deterministic). `progress` is
/// called after each episode with (done, total, successes so far).
pub fn generate(
    task: &Task,
    opts: &GenerateOptions,
    progress: &mut dyn FnMut(usize, usize, usize),
) -> Result<Manifest> {
    let n = opts.episodes;
    if n == 0 {
        return Err(invalid("episodes", "must be >= 1"));
    }
    let end = opts
        .seed_offset
        .checked_add(n as u64)
        .filter(|&e| e <= SPLIT_SIZE);
    if end.is_none() {
        return Err(invalid(
            "seed_offset",
            format!(
                "seed offset {} + {n} episodes exceeds the {SPLIT_SIZE} seeds of a split",
                opts.seed_offset
            ),
        ));
    }
    let policies = run_policies(opts.policy.as_deref())?;
    let camera = task.camera();
    let mut writer = DatasetWriter::create(
        &opts.out,
        n,
        FRAMES,
        camera.height(),
        camera.width(),
        task.robot().model().dof(),
    )?;
    writer.set_episode_folders(opts.episode_folders);
    let first = opts.split.seed(opts.seed_offset)?;
    for i in 0..n {
        let seed = first + i as u64;
        let k = i % policies.len();
        let state = task.initial_state(seed)?;
        let chunk = policies[k].act(task, &state, seed)?;
        let exec = crate::episode::execute(task, &state, &chunk)?;
        let ep = render_execution(task, seed, &exec)?;
        writer.write(i, &record(&ep, k as u32, &policies[k].name))?;
        progress(i + 1, n, writer.successes());
    }
    let camera_spec = serde_json::to_value(camera.spec())
        .map_err(|e| invalid("camera", format!("cannot serialise its spec: {e}")))?;
    let manifest = Manifest {
        format: String::new(),
        task: ManifestTask {
            name: task.name().into(),
            instruction: task.instruction().into(),
            checklist: task.checklist(),
        },
        robot: task.robot().name().into(),
        camera: CAMERA.into(),
        camera_spec: Some(camera_spec),
        width: camera.width(),
        height: camera.height(),
        frames: FRAMES,
        fps: Some(FPS),
        split: Some(opts.split.name().to_string()),
        seeds: Some([first, first + n as u64]),
        policies: policies.iter().map(|p| p.name.clone()).collect(),
        episodes: n,
        successes: 0,
        generator: format!("pelican-sim {}", env!("CARGO_PKG_VERSION")),
        extra: Default::default(),
    };
    Ok(writer.finish(manifest)?)
}

#[cfg(test)]
mod tests {
    /// The dataset crate restates the unified width because it sits below the embodiment.
    #[test]
    fn unified_width_agrees_with_the_embodiment() {
        assert_eq!(
            pelican_data::episodes::UNIFIED_DIM,
            pelican_embodiment::UNIFIED_DIM
        );
    }
}
