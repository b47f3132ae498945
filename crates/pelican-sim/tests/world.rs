//! The reference world end to end: checkers on hand-built states, the grasp rules, determinism,
//! seed splits, the renderer, checkpoint quality ordering and the dataset round trip.

use std::sync::OnceLock;

use pelican_embodiment::Clamp;
use pelican_sim::grasp::{GRASP_XY, GRASP_Z};
use pelican_sim::policy::{PolicyParams, ik_row, plan, policy_by_name};
use pelican_sim::scene::{CUBE_HALF, Cube, CubeColour, PLATE_HEIGHT, Support};
use pelican_sim::tasks::{FRAMES, STEPS};
use pelican_sim::{
    CandidateSampler, EpisodeDataset, GenerateOptions, SimError, SimState, Split, Task, TaskKind,
    checkpoints, execute, generate, oracle, run_episode,
};

fn task(kind: TaskKind) -> &'static Task {
    static TASKS: OnceLock<Vec<Task>> = OnceLock::new();
    let tasks = TASKS.get_or_init(|| {
        TaskKind::ALL
            .iter()
            .map(|&k| Task::bundled(k).expect("bundled task loads"))
            .collect()
    });
    &tasks[TaskKind::ALL.iter().position(|&k| k == kind).unwrap()]
}

fn pick_place_state(seed: u64) -> SimState {
    task(TaskKind::PickPlace).initial_state(seed).unwrap()
}

/// Rows that move the (single) TCP through `points` with the given openings.
fn rows_through(t: &Task, state: &SimState, points: &[([f64; 3], f64)]) -> Vec<Vec<f64>> {
    let mut q = state.joints.clone();
    points
        .iter()
        .map(|&p| {
            q = ik_row(t, &q, &[p]).unwrap();
            q.clone()
        })
        .collect()
}

/// Pads a chunk to 16 rows by repeating its last row.
fn pad(mut rows: Vec<Vec<f64>>) -> Vec<Vec<f64>> {
    while rows.len() < STEPS {
        let last = rows.last().unwrap().clone();
        rows.push(last);
    }
    rows
}

#[test]
fn cube_on_plate_succeeds_and_beside_the_plate_fails() {
    let t = task(TaskKind::PickPlace);
    let mut s = pick_place_state(7);
    let plate = s.scene.plate.unwrap().centre;
    s.scene.cubes[0].centre = [plate[0] + 0.03, plate[1] - 0.02, PLATE_HEIGHT + CUBE_HALF];
    let out = t.check(&s);
    assert!(out.success, "{out:?}");
    assert_eq!(out.progress, 4);
    // beside the plate (centre 1 cm outside its radius), on the table
    s.scene.cubes[0].centre = [plate[0] + 0.09, plate[1], CUBE_HALF];
    let out = t.check(&s);
    assert!(!out.success);
    assert_eq!(out.progress, 0);
    // on the plate but the gripper is closed: not a success
    s.scene.cubes[0].centre = [plate[0], plate[1], PLATE_HEIGHT + CUBE_HALF];
    s.effectors[0].opening = 0.0;
    assert!(!t.check(&s).success);
}

#[test]
fn progress_levels_follow_the_milestones() {
    let t = task(TaskKind::PickPlace);
    let mut s = pick_place_state(8);
    assert_eq!(t.check(&s).progress, 0);
    s.milestones[0].reached = true;
    assert_eq!(t.check(&s).progress, 1);
    s.milestones[0].grasped = true;
    assert_eq!(t.check(&s).progress, 2);
    s.milestones[0].max_rise = 0.05;
    assert_eq!(t.check(&s).progress, 3);
}

#[test]
fn lift_and_stack_checkers() {
    let lift = task(TaskKind::Lift);
    let mut s = lift.initial_state(3).unwrap();
    assert!(!lift.check(&s).success);
    s.scene.cubes[0].centre[2] = 0.2;
    s.scene.cubes[0].held_by = Some(0);
    s.effectors[0].held = Some(0);
    assert!(lift.check(&s).success);
    s.scene.cubes[0].centre[2] = 0.1; // bottom at 7 cm: not high enough
    assert!(!lift.check(&s).success);

    let stack = task(TaskKind::Stack);
    let mut s = stack.initial_state(3).unwrap();
    let red = s.scene.cube_index(CubeColour::Red).unwrap();
    let green = s.scene.cube_index(CubeColour::Green).unwrap();
    let g = s.scene.cubes[green].centre;
    s.scene.cubes[red].centre = [g[0] + 0.01, g[1], g[2] + 2.0 * CUBE_HALF];
    assert_eq!(s.scene.resting_on(red), Some(Support::Cube(green)));
    assert!(stack.check(&s).success);
    s.scene.cubes[red].centre = [g[0] + 0.07, g[1], CUBE_HALF];
    assert!(!stack.check(&s).success);
}

#[test]
fn grasp_attaches_carries_and_releases_onto_the_plate() {
    let t = task(TaskKind::PickPlace);
    let s0 = pick_place_state(11);
    let c = s0.scene.cubes[0].centre;
    let plate = s0.scene.plate.unwrap().centre;
    let rows = rows_through(
        t,
        &s0,
        &[
            ([c[0], c[1], 0.2], 1.0),
            ([c[0], c[1], c[2]], 1.0),
            ([c[0], c[1], c[2]], 0.0), // close: attach
            ([c[0], c[1], 0.25], 0.0), // carry up
            ([plate[0], plate[1], 0.25], 0.0),
            ([plate[0], plate[1], 0.06], 0.0),
            ([plate[0], plate[1], 0.06], 1.0), // open: release
            ([plate[0], plate[1], 0.2], 1.0),
        ],
    );
    let exec = execute(t, &s0, &pad(rows)).unwrap();
    assert_eq!(exec.states.len(), FRAMES);
    assert_eq!(
        exec.states[2].effectors[0].held, None,
        "open gripper holds nothing"
    );
    assert_eq!(
        exec.states[3].effectors[0].held,
        Some(0),
        "closing attaches"
    );
    let carried = &exec.states[4].scene.cubes[0];
    assert!(
        (carried.centre[2] - 0.25).abs() < 2e-3,
        "carried with the TCP: {carried:?}"
    );
    assert_eq!(exec.states[7].effectors[0].held, None, "opening releases");
    assert_eq!(exec.states[7].scene.resting_on(0), Some(Support::Plate));
    assert!((exec.states[7].scene.cubes[0].bottom() - PLATE_HEIGHT).abs() < 1e-9);
    assert!(exec.outcome.success);
    assert_eq!(exec.outcome.progress, 4);
    // the caller's state is untouched
    assert_eq!(s0, pick_place_state(11));
}

#[test]
fn a_grasp_outside_the_tolerance_misses_and_an_already_closed_gripper_grabs_nothing() {
    let t = task(TaskKind::PickPlace);
    let s0 = pick_place_state(12);
    let c = s0.scene.cubes[0].centre;
    for (dx, dz, attaches) in [
        (0.8 * GRASP_XY, 0.0, true),
        (1.2 * GRASP_XY, 0.0, false),
        (0.0, 0.8 * GRASP_Z, true),
        (0.0, 1.3 * GRASP_Z, false),
    ] {
        let p = [c[0] + dx, c[1], c[2] + dz];
        let rows = rows_through(t, &s0, &[(p, 1.0), (p, 0.0), ([p[0], p[1], 0.2], 0.0)]);
        let exec = execute(t, &s0, &pad(rows)).unwrap();
        assert_eq!(
            exec.last().effectors[0].held.is_some(),
            attaches,
            "dx {dx} dz {dz}"
        );
        let expected_progress = if attaches { 3 } else { 1 };
        assert_eq!(exec.outcome.progress, expected_progress, "dx {dx} dz {dz}");
    }
    // closed above the cube, then lowered onto it: nothing attaches
    let rows = rows_through(
        t,
        &s0,
        &[([c[0], c[1], 0.2], 0.0), (c, 0.0), ([c[0], c[1], 0.2], 0.0)],
    );
    let exec = execute(t, &s0, &pad(rows)).unwrap();
    assert_eq!(exec.last().effectors[0].held, None);
    assert_eq!(exec.last().scene.cubes[0].centre, c);
}

#[test]
fn a_released_cube_rests_on_a_cube_top_and_falls_when_its_support_is_taken() {
    let t = task(TaskKind::Stack);
    let s0 = t.initial_state(5).unwrap();
    let (red, green) = (0, 1);
    let r = s0.scene.cubes[red].centre;
    let g = s0.scene.cubes[green].centre;
    let top = g[2] + CUBE_HALF;
    let rows = rows_through(
        t,
        &s0,
        &[
            ([r[0], r[1], 0.2], 1.0),
            (r, 1.0),
            (r, 0.0),
            ([r[0], r[1], 0.22], 0.0),
            ([g[0], g[1], 0.22], 0.0),
            // lower the TCP below the green top: the red cube stops on it
            ([g[0], g[1], top + CUBE_HALF - 0.02], 0.0),
            ([g[0], g[1], top + CUBE_HALF + 0.01], 1.0),
            ([g[0], g[1], 0.2], 1.0),
        ],
    );
    let exec = execute(t, &s0, &pad(rows)).unwrap();
    let held_low = &exec.states[6].scene.cubes[red];
    assert!(
        held_low.bottom() >= top - 1e-9,
        "never sinks into the green cube: {held_low:?}"
    );
    let last = exec.last();
    assert_eq!(last.scene.resting_on(red), Some(Support::Cube(green)));
    assert!((last.scene.cubes[red].bottom() - top).abs() < 1e-9);
    assert!(exec.outcome.success);

    // take the green cube away from under the red one: the red cube falls to the table
    let mut s = last.clone();
    s.scene.cubes[green].centre = [g[0] + 0.2, g[1], g[2]];
    s.scene.settle();
    assert_eq!(s.scene.resting_on(red), Some(Support::Table));
    assert!((s.scene.cubes[red].centre[2] - CUBE_HALF).abs() < 1e-12);
}

#[test]
fn objects_never_go_below_the_table() {
    let t = task(TaskKind::Lift);
    let s0 = t.initial_state(9).unwrap();
    let c = s0.scene.cubes[0].centre;
    // grasp, then push the TCP 5 cm into the table
    let rows = rows_through(
        t,
        &s0,
        &[(c, 1.0), (c, 0.0), ([c[0], c[1], c[2] - 0.05], 0.0)],
    );
    let exec = execute(t, &s0, &pad(rows)).unwrap();
    for s in &exec.states {
        for cube in &s.scene.cubes {
            assert!(cube.bottom() >= -1e-12, "{cube:?}");
        }
    }
}

#[test]
fn same_seed_same_episode_and_a_cloned_state_executes_identically() {
    let t = task(TaskKind::PickPlace);
    let seed = Split::Test.seed(42).unwrap();
    let policy = policy_by_name("ckpt_3").unwrap();
    let a_state = t.initial_state(seed).unwrap();
    let b_state = t.initial_state(seed).unwrap();
    assert_eq!(a_state, b_state);
    let chunk = policy.act(t, &a_state, seed).unwrap();
    assert_eq!(chunk, policy.act(t, &b_state, seed).unwrap());
    let a = run_episode(t, seed, &chunk).unwrap();
    let b = run_episode(t, seed, &chunk).unwrap();
    assert_eq!(a.rgb, b.rgb);
    assert_eq!(a.action_video, b.action_video);
    assert_eq!(a.unified, b.unified);
    assert_eq!((a.success, a.progress), (b.success, b.progress));
    let cloned = a_state.clone();
    let e1 = execute(t, &a_state, &chunk).unwrap();
    let e2 = execute(t, &cloned, &chunk).unwrap();
    assert_eq!(e1.states, e2.states);
    assert_eq!(e1.outcome, e2.outcome);
    // different seeds give different scenes
    assert_ne!(t.initial_state(seed + 1).unwrap().scene, a_state.scene);
}

#[test]
fn chunks_of_17_rows_start_at_the_current_configuration() {
    let t = task(TaskKind::PickPlace);
    let s = pick_place_state(1);
    let chunk = plan(t, &s, &PolicyParams::EXACT, &mut rand_chacha_rng()).unwrap();
    let exec16 = execute(t, &s, &chunk).unwrap();
    let mut with_first = vec![s.joints.clone()];
    with_first.extend(chunk.iter().cloned());
    let exec17 = execute(t, &s, &with_first).unwrap();
    assert_eq!(exec16.states, exec17.states);
    assert_eq!(exec16.rows, exec17.rows);
    // an exact script always succeeds
    assert!(exec16.outcome.success);
    // a first row that is not the current configuration is refused
    with_first[0][0] += 0.1;
    let err = execute(t, &s, &with_first).unwrap_err();
    assert!(err.to_string().contains("chunk[0]"), "{err}");
    let err = execute(t, &s, &chunk[..5]).unwrap_err();
    assert!(err.to_string().contains("`chunk`"), "{err}");
    let mut bad = chunk.clone();
    bad[3][2] = f64::NAN;
    assert!(execute(t, &s, &bad).is_err());
    bad[3].pop();
    assert!(matches!(execute(t, &s, &bad), Err(SimError::Embodiment(_))));
}

fn rand_chacha_rng() -> rand_chacha::ChaCha8Rng {
    use rand::SeedableRng;
    rand_chacha::ChaCha8Rng::seed_from_u64(0)
}

#[test]
fn seed_splits_are_disjoint() {
    let ranges: Vec<_> = Split::ALL.iter().map(|s| s.range()).collect();
    for (i, a) in ranges.iter().enumerate() {
        for b in &ranges[i + 1..] {
            assert!(a.end <= b.start || b.end <= a.start, "{a:?} {b:?}");
        }
    }
    assert_eq!(Split::Train.seed(0).unwrap(), 0);
    assert_eq!(Split::Validation.seed(0).unwrap(), 1_000_000);
    assert_eq!(Split::Test.seed(999_999).unwrap(), 2_999_999);
    assert!(Split::Train.seed(1_000_000).is_err());
    assert_eq!(Split::parse("val").unwrap(), Split::Validation);
    assert!(
        Split::parse("dev")
            .unwrap_err()
            .to_string()
            .contains("split")
    );
    assert!(matches!(
        TaskKind::parse("push"),
        Err(SimError::UnknownTask { .. })
    ));
}

#[test]
fn cube_pixels_have_the_cube_colour_and_hidden_objects_are_not_drawn() {
    let t = task(TaskKind::Lift);
    let mut s = t.initial_state(2).unwrap();
    let cam = t.camera();
    s.scene.cubes = vec![Cube::on_table(CubeColour::Blue, 0.55, 0.05)];
    let img = t.renderer().render(&s).unwrap();
    let [u, v] = cam
        .project_point(&nalgebra::Point3::new(0.55, 0.05, 2.0 * CUBE_HALF))
        .unwrap();
    let p = img.get_pixel(u.round() as u32, v.round() as u32).0;
    assert!(
        u16::from(p[2]) > u16::from(p[0]) + 40 && u16::from(p[2]) > u16::from(p[1]) + 40,
        "top face is blue: {p:?}"
    );
    // the cube spans at least 5 px at 64x64
    let blue = img
        .pixels()
        .filter(|p| {
            p.0[2] > 100
                && u16::from(p.0[2]) > u16::from(p.0[0]) + 40
                && u16::from(p.0[2]) > u16::from(p.0[1]) + 40
        })
        .count();
    assert!(blue >= 25, "{blue} blue pixels");
    // at 64x64 a cube spans at least 5 px on both robots' cameras
    for kind in [TaskKind::Lift, TaskKind::BimanualLift] {
        let t = task(kind);
        let mut s = t.initial_state(2).unwrap();
        s.scene.cubes = vec![Cube::on_table(CubeColour::Blue, 0.32, 0.2)];
        let img = t.renderer().render(&s).unwrap();
        let xs: Vec<u32> = img
            .enumerate_pixels()
            .filter(|(_, _, p)| {
                p.0[2] > 100
                    && u16::from(p.0[2]) > u16::from(p.0[0]) + 40
                    && u16::from(p.0[2]) > u16::from(p.0[1]) + 40
            })
            .map(|(x, _, _)| x)
            .collect();
        let span = xs.iter().max().unwrap() - xs.iter().min().unwrap() + 1;
        assert!(span >= 5, "{kind}: cube spans {span} px");
    }
    // a red cube between the camera and the blue one hides it (the camera sits at +x, +y)
    let eye = nalgebra::Point3::from(
        -(nalgebra::Matrix3::from_row_slice(&[
            cam.spec().t_cam[0],
            cam.spec().t_cam[1],
            cam.spec().t_cam[2],
            cam.spec().t_cam[4],
            cam.spec().t_cam[5],
            cam.spec().t_cam[6],
            cam.spec().t_cam[8],
            cam.spec().t_cam[9],
            cam.spec().t_cam[10],
        ])
        .transpose()
            * nalgebra::Vector3::new(
                cam.spec().t_cam[3],
                cam.spec().t_cam[7],
                cam.spec().t_cam[11],
            )),
    );
    let target = nalgebra::Point3::new(0.55, 0.05, CUBE_HALF);
    let between = target + (eye - target) * 0.15;
    s.scene.cubes.push(Cube {
        colour: CubeColour::Red,
        centre: [between.x, between.y, between.z],
        held_by: None,
    });
    let img = t.renderer().render(&s).unwrap();
    let [u, v] = cam.project_point(&target).unwrap();
    let p = img.get_pixel(u.round() as u32, v.round() as u32).0;
    assert!(
        u16::from(p[0]) > u16::from(p[2]) + 40,
        "the nearer red cube wins: {p:?}"
    );
    // the table is lit, the background is darker
    let corner = img.get_pixel(0, 0).0;
    let table = img.get_pixel(32, 60).0;
    assert!(
        u32::from(table[0]) > u32::from(corner[0]) + 50,
        "{table:?} vs {corner:?}"
    );
}

#[test]
fn the_renderer_works_at_any_resolution_and_refuses_distortion() {
    let t = task(TaskKind::BimanualLift);
    let big = t.with_resolution(128, 96).unwrap();
    let s = big.initial_state(0).unwrap();
    let img = big.renderer().render(&s).unwrap();
    assert_eq!(img.dimensions(), (128, 96));
    assert!(t.with_resolution(0, 64).is_err());
    let mut spec = t.camera().spec().clone();
    spec.distortion = Some(vec![0.1, 0.0, 0.0, 0.0, 0.0]);
    let cam = pelican_embodiment::Camera::new(spec).unwrap();
    let err = pelican_sim::Renderer::new(t.robot(), &cam).unwrap_err();
    assert!(err.to_string().contains("distortion"), "{err}");
}

#[test]
fn render_speed_at_64x64() {
    for kind in [TaskKind::PickPlace, TaskKind::BimanualLift] {
        let t = task(kind);
        let s = t.initial_state(0).unwrap();
        let n = 20;
        let start = std::time::Instant::now();
        for _ in 0..n {
            t.renderer().render(&s).unwrap();
        }
        let ms = start.elapsed().as_secs_f64() * 1e3 / f64::from(n);
        // A figure to read, not a gate: a wall-clock bound fails on a loaded CI machine.
        println!("{kind}: {ms:.2} ms per 64x64 frame (this build profile)");
    }
}

fn success_rate(t: &Task, policy: &pelican_sim::NamedPolicy, n: u64) -> f64 {
    let mut ok = 0;
    for i in 0..n {
        let seed = Split::Test.seed(i).unwrap();
        let s = t.initial_state(seed).unwrap();
        let chunk = policy.act(t, &s, seed).unwrap();
        ok += u32::from(execute(t, &s, &chunk).unwrap().outcome.success);
    }
    f64::from(ok) / n as f64
}

#[test]
fn checkpoints_are_ordered_on_test_seeds() {
    for kind in [TaskKind::PickPlace, TaskKind::Lift, TaskKind::Stack] {
        let t = task(kind);
        let rates: Vec<f64> = checkpoints()
            .iter()
            .map(|p| success_rate(t, p, 100))
            .collect();
        println!("{kind}: {rates:?}");
        for w in rates.windows(2) {
            assert!(w[0] < w[1], "{kind}: {rates:?}");
        }
    }
    let t = task(TaskKind::PickPlace);
    let rates: Vec<f64> = checkpoints()
        .iter()
        .map(|p| success_rate(t, p, 100))
        .collect();
    assert!(rates[0] >= 0.05 && rates[0] <= 0.35, "{rates:?}");
    assert!(rates[4] >= 0.8, "{rates:?}");
}

#[test]
fn candidates_differ_and_the_oracle_reports_each() {
    let t = task(TaskKind::PickPlace);
    let sampler = CandidateSampler::default();
    let seed = Split::Test.seed(3).unwrap();
    let s = t.initial_state(seed).unwrap();
    let cands = sampler.sample_many(t, &s, seed, 8).unwrap();
    assert_eq!(cands.len(), 8);
    assert_ne!(cands[0], cands[1]);
    assert_eq!(cands[2], sampler.sample(t, &s, seed, 2).unwrap());
    let outcomes = oracle(t, &s, &cands).unwrap();
    assert_eq!(outcomes.len(), 8);
    for (c, o) in cands.iter().zip(&outcomes) {
        assert_eq!(execute(t, &s, c).unwrap().outcome, *o);
    }
    // single-sample success over many states is moderate
    let mut ok = 0;
    let n = 60;
    for i in 0..n {
        let seed = Split::Test.seed(100 + i).unwrap();
        let s = t.initial_state(seed).unwrap();
        let c = sampler.sample(t, &s, seed, 0).unwrap();
        ok += u32::from(execute(t, &s, &c).unwrap().outcome.success);
    }
    let rate = f64::from(ok) / n as f64;
    assert!((0.2..=0.65).contains(&rate), "{rate}");
}

#[test]
fn bimanual_episode_packs_both_sides() {
    let t = task(TaskKind::BimanualLift);
    let seed = 4;
    let s = t.initial_state(seed).unwrap();
    let chunk = policy_by_name("ckpt_5").unwrap().act(t, &s, seed).unwrap();
    let ep = run_episode(t, seed, &chunk).unwrap();
    assert_eq!(ep.unified.len(), FRAMES);
    // both grippers open at frame 0, closed while lifting
    assert_eq!(ep.unified[0][7], 1.0);
    assert_eq!(ep.unified[0][21], 1.0);
    assert_eq!(ep.unified[10][7], 0.0);
    assert_eq!(ep.unified[10][21], 0.0);
    let back = t
        .robot()
        .mapping()
        .unpack(t.robot().model(), &ep.unified, Clamp::Reject)
        .unwrap();
    for (a, b) in back.iter().zip(&ep.joints) {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-9);
        }
    }
}

#[test]
fn dataset_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");
    let t = task(TaskKind::PickPlace);
    let opts = GenerateOptions {
        episodes: 9,
        split: Split::Validation,
        seed_offset: 5,
        policy: None,
        out: out.clone(),
        episode_folders: true,
    };
    let mut calls = 0;
    let manifest = generate(t, &opts, &mut |done, total, _| {
        calls += 1;
        assert!(done <= total);
    })
    .unwrap();
    assert_eq!(calls, 9);
    assert_eq!(manifest.seeds, Some([1_000_005, 1_000_014]));
    assert_eq!(manifest.policies.len(), 7);
    let ds = EpisodeDataset::load(&out).unwrap();
    assert_eq!(ds.manifest, manifest);
    assert_eq!(
        (ds.episodes, ds.frames, ds.height, ds.width, ds.joints_dim),
        (9, 17, 64, 64, 8)
    );
    assert_eq!(ds.seed, (1_000_005..1_000_014).collect::<Vec<i64>>());
    assert_eq!(ds.policy, vec![0, 1, 2, 3, 4, 5, 6, 0, 1]);
    assert_eq!(ds.valid, vec![1; 9]);
    assert_eq!(
        ds.success.iter().map(|&s| usize::from(s)).sum::<usize>(),
        manifest.successes
    );
    // episode 4 re-run by hand matches what was stored
    let policy = policy_by_name(&manifest.policies[4]).unwrap();
    let seed = 1_000_009;
    let s = t.initial_state(seed).unwrap();
    let ep = run_episode(t, seed, &policy.act(t, &s, seed).unwrap()).unwrap();
    assert_eq!(ds.rgb_frame(4, 16).unwrap(), ep.rgb[16].as_raw().as_slice());
    assert_eq!(
        ds.action_frame(4, 0).unwrap(),
        ep.action_video[0].as_raw().as_slice()
    );
    assert_eq!(ds.success[4], u8::from(ep.success));
    assert_eq!(ds.progress[4], ep.progress);
    let u = &ds.unified[4 * 17 * 28..5 * 17 * 28];
    assert_eq!(u[28 * 3 + 7], ep.unified[3][7] as f32);
    // a standard safetensors reader accepts the file
    let bytes = std::fs::read(out.join("episodes.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.tensor("rgb").unwrap().shape(), &[9, 17, 64, 64, 3]);
    assert_eq!(st.tensor("seed").unwrap().dtype(), safetensors::Dtype::I64);
    // people's folders
    let ep_dir = out.join("episodes").join("000004");
    let strip = image::open(ep_dir.join("rgb.png")).unwrap();
    assert_eq!((strip.width(), strip.height()), (64 * 17, 64));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ep_dir.join("episode.json")).unwrap())
            .unwrap();
    assert_eq!(json["policy"], "ckpt_5");
    assert_eq!(json["unified"].as_array().unwrap().len(), 17);
    // a second run into the same folder is refused; seeds past the split are refused
    assert!(generate(t, &opts, &mut |_, _, _| {}).is_err());
    let past = GenerateOptions {
        seed_offset: 999_995,
        out: dir.path().join("other"),
        ..opts
    };
    let err = generate(t, &past, &mut |_, _, _| {}).unwrap_err();
    assert!(err.to_string().contains("seed_offset"), "{err}");
}
