//! `pelican improve`: policy improvement inside the world model (report Sec. 4.8; issue 18,
//! item 3; docs/ARCHITECTURE.md, "Policy improvement"), on the built-in reference world.
//!
//! 1. **Initial policy.** A small frame-reading stochastic policy
//!    (`pelican_train::plan_policy`) is cloned from a weak demo checkpoint (`ckpt_1` by
//!    default): its means regress where that checkpoint put the TCP to grasp (seen from frame
//!    0) and to release (seen from frame 8), its spread is the residual spread.
//! 2. **Improvement.** Each method of [`methods`] starts from that policy with the same budget
//!    and the same start states, and updates it from its own rollouts: in the world model
//!    (closed loop through imagination sessions: the policy's second decision sees an imagined
//!    frame) judged by the evaluator, or, for the oracle reference, in the simulator judged by
//!    its true outcome.
//! 3. **Judgement.** Every policy, the initial one included, runs closed loop in the simulator
//!    on the same held-out test-split starts with the same exploration noise: success with 95 %
//!    Wilson intervals, and each method's difference from the initial policy with a paired
//!    bootstrap interval. Learning curves are measured on validation-split starts.
//!
//! Module map: [`world`] (the simulator side), [`imagined`] (rollouts in imagination),
//! [`methods`] (the compared methods and their shared loop), [`report`] (report.md/json).

mod imagined;
mod methods;
mod report;
mod world;

use std::path::PathBuf;
use std::time::Instant;

use pelican_engine::embodiment::Embodiments;
use pelican_engine::evaluator::{EvaluatorHandle, EvaluatorQueueConfig};
use pelican_engine::session::{SessionConfig, Sessions};
use pelican_engine::world_model::{WorldModelHandle, WorldModelQueueConfig};
use pelican_models::evaluator::Checklist;
use pelican_sim::Split;
use pelican_stats::reward::{GroupConfig, RewardConfig};
use pelican_train::plan_policy::{
    PlanPolicy, PlanPolicyConfig, PolicyLearner, SupervisedConfig, UpdateConfig, fit_supervised,
    output_map,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::cli::ImproveArgs;
use crate::error::CliError;
use imagined::Imaginer;
use methods::{Budget, Context, Method};
use world::{ImproveWorld, Start, policy_error};

/// Train-split index of the first demonstration episode (clear of the seeds the demo models
/// were trained on, which start at 0).
const DEMONSTRATION_OFFSET: u64 = 600_000;
/// Train-split index of the first improvement start; each run seed its own block.
const START_OFFSET: u64 = 700_000;
/// Test-split index of the first held-out start of the final comparison; each run seed its
/// own block (the demo's conditions use the indices below 1,000 per seed and 500,000 on).
const TEST_OFFSET: u64 = 900_000;
const SEED_BLOCK: u64 = 10_000;
/// Run seeds whose blocks fit in every split's range.
const MAX_SEED: u64 = (pelican_sim::split::SPLIT_SIZE - TEST_OFFSET) / SEED_BLOCK;
/// Exploration-noise stream of the final comparison (shared by every policy: paired).
const TEST_STREAM: u64 = 0x7E57;

fn input(flag: &str, reason: impl Into<String>) -> CliError {
    CliError::Input {
        path: PathBuf::from(flag),
        reason: reason.into(),
    }
}

pub fn run(args: ImproveArgs) -> Result<(), CliError> {
    check_args(&args)?;
    let methods: Vec<Method> = if args.methods.is_empty() {
        Method::ALL.to_vec()
    } else {
        args.methods
            .iter()
            .map(|m| Method::parse(m))
            .collect::<Result<_, _>>()?
    };
    let models = super::demo_models::DemoModels::find(args.models.as_deref())
        .ok_or_else(|| input("--models", "no demo models folder"))?;
    let wm_dir = models.world_model_dir().ok_or_else(|| {
        input(
            "--models",
            "the models folder has no world_model/config.json",
        )
    })?;
    let evaluator_paths = models
        .evaluator_paths()
        .ok_or_else(|| input("--models", "the models folder has no evaluator/config.json"))?;
    let weak = pelican_sim::policy::policy_by_name(&args.weak)
        .map_err(|e| input("--weak", e.to_string()))?;
    let backend = args.backend.config();
    let wall = Instant::now();

    let embodiments = Embodiments::load(&super::embodiment::robots_dir(None))?;
    let world_model = WorldModelHandle::load(
        &wm_dir,
        &WorldModelQueueConfig {
            capacity: 2 * args.group_size.max(8),
            backend,
            ..WorldModelQueueConfig::default()
        },
    )?;
    let evaluator = EvaluatorHandle::load(
        &evaluator_paths,
        &EvaluatorQueueConfig {
            capacity: 2 * args.group_size.max(16),
            backend,
            ..EvaluatorQueueConfig::default()
        },
    )?;
    let world = ImproveWorld::new()?;
    let checklist = world.task().checklist();
    let sessions = Sessions::new(
        world_model,
        Some(evaluator),
        embodiments,
        SessionConfig {
            open: pelican_engine::session::OpenSessions::new(args.group_size.max(1)),
            ..SessionConfig::default()
        },
    )?;
    let model_versions = sessions.models();
    let imaginer = Imaginer {
        sessions,
        instruction: world.task().instruction().to_string(),
        robot: world.task().robot().name().to_string(),
        camera: pelican_sim::tasks::CAMERA.to_string(),
        checklist: Checklist {
            success: checklist.success,
            failure: checklist.failure,
        },
    };
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(CliError::Runtime)?;

    // 1. The initial policy, cloned from the weak checkpoint (or an earlier run's).
    let clone_started = Instant::now();
    let (initial, clone) = match &args.initial {
        Some(dir) => {
            let policy = PlanPolicy::load(dir, &candle_core::Device::Cpu)
                .map_err(|e| input("--initial", e.to_string()))?;
            eprintln!("pelican improve: initial policy from {}", dir.display());
            (policy, None)
        }
        None => {
            eprintln!(
                "pelican improve: cloning {} from {} demonstrations",
                weak.name, args.demonstrations
            );
            let demonstrations = world.demonstrations(
                &weak,
                DEMONSTRATION_OFFSET + args.seed * SEED_BLOCK,
                args.demonstrations,
            )?;
            let (centre, scale) = output_map(&demonstrations).map_err(policy_error)?;
            let policy = PlanPolicy::new(
                PlanPolicyConfig {
                    centre,
                    scale,
                    ..PlanPolicyConfig::default()
                },
                args.seed,
                &candle_core::Device::Cpu,
            )
            .map_err(policy_error)?;
            let fit = fit_supervised(
                &policy,
                &demonstrations,
                &SupervisedConfig {
                    steps: args.clone_steps,
                    batch: 64,
                    lr: 3e-3,
                    seed: args.seed,
                },
            )
            .map_err(policy_error)?;
            eprintln!(
                "  cloned in {:.0} s: RMSE of the means {:.1} mm (grasp), {:.1} mm (place)",
                clone_started.elapsed().as_secs_f64(),
                fit.mse[0].sqrt() * 1e3,
                fit.mse[1].sqrt() * 1e3,
            );
            (policy, Some(fit))
        }
    };
    let clone_seconds = clone_started.elapsed().as_secs_f64();
    initial
        .save(&args.out.join("policies").join("initial"))
        .map_err(policy_error)?;
    let initial_sigma = initial.stds().map_err(policy_error)?;

    let curve_starts: Vec<Start> = (0..args.curve_episodes as u64)
        .map(|i| world.start(Split::Validation, args.seed * SEED_BLOCK + i))
        .collect::<Result<_, _>>()?;
    let test_starts: Vec<Start> = (0..args.test_episodes as u64)
        .map(|i| world.start(Split::Test, TEST_OFFSET + args.seed * SEED_BLOCK + i))
        .collect::<Result<_, _>>()?;
    {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let eps = world.episodes(&initial, &curve_starts, false, &mut rng)?;
        let mut misses: Vec<f64> = eps.iter().map(|e| e.grasp_miss).collect();
        misses.sort_by(f64::total_cmp);
        eprintln!(
            "  initial policy's mean grasp: median {:.1} mm from the cube, mean-action success {:.1} %",
            1e3 * misses[misses.len() / 2],
            100.0 * eps.iter().filter(|e| e.success).count() as f64 / eps.len() as f64
        );
    }
    let ctx = Context {
        world: &world,
        imaginer: &imaginer,
        runtime: &runtime,
        curve_starts: &curve_starts,
        seed: args.seed,
        start_offset: START_OFFSET + args.seed * SEED_BLOCK,
        reward: RewardConfig::default(),
        group: GroupConfig::default(),
    };
    let budget = Budget {
        iterations: args.iterations,
        groups: args.groups,
        group_size: args.group_size,
        curve_episodes: args.curve_episodes,
    };
    let update = UpdateConfig {
        lr: args.lr,
        epochs: args.epochs,
        eps_low: pelican_stats::reward::DEFAULT_EPS_LOW,
        eps_high: pelican_stats::reward::DEFAULT_EPS_HIGH,
        train_trunk: args.train_trunk,
    };

    let judge = |policy: &PlanPolicy| -> Result<Vec<f64>, CliError> {
        let mut rng = ChaCha8Rng::seed_from_u64(args.seed ^ TEST_STREAM);
        Ok(world
            .episodes(policy, &test_starts, true, &mut rng)?
            .iter()
            .map(|e| if e.success { 1.0 } else { 0.0 })
            .collect())
    };
    let mut rows = vec![report::PolicyRow {
        method: "initial".into(),
        label: "initial policy".into(),
        test_success: judge(&initial)?,
        curve: Vec::new(),
        seconds: clone_seconds,
        grasp_sigma: initial_sigma[0],
        strips: Vec::new(),
    }];
    eprintln!(
        "  initial policy: {:.1} % on {} held-out test episodes",
        100.0 * report::mean(&rows[0].test_success),
        args.test_episodes
    );
    for method in methods {
        eprintln!("pelican improve: {}", method.label());
        let started = Instant::now();
        let mut learner =
            PolicyLearner::new(initial.duplicate().map_err(policy_error)?, update.clone())
                .map_err(policy_error)?;
        let curve = methods::improve(&ctx, method, &mut learner, &budget, |p| {
            eprintln!(
                "  iteration {:>2}: validation success {:5.1} %, rollouts {:>4}, mean return {}, \
                 true success of the rollouts {}, used {}, left out {}, grasp sigma {:.1} mm, \
                 median grasp miss {:.1} mm, {:.0} s",
                p.iteration,
                100.0 * p.success,
                p.rollouts,
                p.mean_return.map_or("-".into(), |r| format!("{r:.3}")),
                p.rollout_true_success
                    .map_or("-".into(), |r| format!("{:.1} %", 100.0 * r)),
                p.used,
                p.left_out,
                p.grasp_sigma * 1e3,
                p.grasp_miss * 1e3,
                p.seconds
            )
        })?;
        let seconds = started.elapsed().as_secs_f64();
        learner
            .policy
            .save(&args.out.join("policies").join(method.name()))
            .map_err(policy_error)?;
        let test_success = judge(&learner.policy)?;
        let strips = if method == Method::GrpoOracle {
            Vec::new()
        } else {
            showcase(&ctx, &learner.policy, &test_starts, &args.out, method)?
        };
        eprintln!(
            "  {}: {:.1} % on the held-out test episodes ({seconds:.0} s)",
            method.name(),
            100.0 * report::mean(&test_success)
        );
        let sigma = learner.policy.stds().map_err(policy_error)?;
        rows.push(report::PolicyRow {
            method: method.name().into(),
            label: method.label().into(),
            test_success,
            curve,
            seconds,
            grasp_sigma: sigma[0],
            strips,
        });
    }
    let settings = report::Settings {
        initial: match &args.initial {
            Some(dir) => format!("loaded from {}", dir.display()),
            None => format!(
                "cloned from {} demonstrations of `{}` ({} steps)",
                args.demonstrations, weak.name, args.clone_steps
            ),
        },
        budget,
        update,
        test_episodes: args.test_episodes,
        seed: args.seed,
        parameters: initial.parameter_count(),
        clone_rmse_mm: clone
            .as_ref()
            .map(|f| [f.mse[0].sqrt() * 1e3, f.mse[1].sqrt() * 1e3]),
        wall_seconds: wall.elapsed().as_secs_f64(),
        // The program as a reader would type it, whatever path ran it.
        command: std::iter::once("pelican".to_string())
            .chain(std::env::args().skip(1))
            .collect::<Vec<_>>()
            .join(" "),
    };
    report::write(&args.out, &rows, &settings, &model_versions)
}

/// Test starts shown as GIF strips per imagined method.
const SHOWN: usize = 2;

/// One imagined rollout of `policy` from each of the first [`SHOWN`] test starts beside the
/// simulator's execution of the same rows, as GIF strips under `out/rollouts/`: what the
/// world model showed the policy, and what would have happened.
fn showcase(
    ctx: &Context,
    policy: &PlanPolicy,
    starts: &[Start],
    out: &std::path::Path,
    method: Method,
) -> Result<Vec<report::Strip>, CliError> {
    let dir = out.join("rollouts");
    std::fs::create_dir_all(&dir).map_err(|source| CliError::Write {
        path: dir.clone(),
        source,
    })?;
    let mut strips = Vec::new();
    for (i, start) in starts.iter().take(SHOWN).enumerate() {
        let mut rng = ChaCha8Rng::seed_from_u64(ctx.seed ^ TEST_STREAM ^ ((i as u64) << 32));
        let rollout = ctx
            .runtime
            .block_on(ctx.imaginer.group(
                ctx.world,
                policy,
                imagined::GroupRequest {
                    start,
                    k: 1,
                    seed: start.seed,
                    score_both: false,
                },
                &mut rng,
            ))?
            .into_iter()
            .next()
            .ok_or_else(|| CliError::Model("an empty imagined group".into()))?;
        let (truth, success) = ctx.world.render_rows(&start.state, &rollout.rows)?;
        let file = format!("rollouts/{}_{i}.gif", method.name());
        let path = out.join(&file);
        pelican_report::write_gif_strip(&path, &rollout.frames, &truth)
            .map_err(|e| CliError::Model(format!("{}: {e}", path.display())))?;
        let q = rollout.scores.last().map_or(f64::NAN, |s| s.score.q);
        strips.push(report::Strip {
            file,
            caption: format!(
                "{}, test start {i}: the evaluator's q on the imagined video {q:.2}; the \
                 simulator, executing the same rows: {}",
                method.name(),
                if success { "success" } else { "failure" }
            ),
        });
    }
    Ok(strips)
}

fn check_args(args: &ImproveArgs) -> Result<(), CliError> {
    let positive = [
        ("--demonstrations", args.demonstrations, 2),
        ("--clone-steps", args.clone_steps, 1),
        ("--groups", args.groups, 1),
        ("--group-size", args.group_size, 2),
        ("--epochs", args.epochs, 1),
        ("--curve-episodes", args.curve_episodes, 1),
        ("--test-episodes", args.test_episodes, 1),
    ];
    for (flag, value, min) in positive {
        if value < min {
            return Err(input(flag, format!("must be at least {min}, got {value}")));
        }
    }
    if args.group_size > pelican_engine::session::DEFAULT_MAX_OPEN {
        return Err(input(
            "--group-size",
            format!(
                "at most {} (one imagination session per rollout of a group), got {}",
                pelican_engine::session::DEFAULT_MAX_OPEN,
                args.group_size
            ),
        ));
    }
    if !(args.lr.is_finite() && args.lr > 0.0) {
        return Err(input(
            "--lr",
            format!("must be a positive number, got {}", args.lr),
        ));
    }
    if args.seed >= MAX_SEED {
        return Err(input(
            "--seed",
            format!(
                "must be below {MAX_SEED} (each seed owns a block of {SEED_BLOCK} start seeds \
                 per split), got {}",
                args.seed
            ),
        ));
    }
    Ok(())
}
