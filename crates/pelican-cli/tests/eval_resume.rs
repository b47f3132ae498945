//! Durability of `pelican eval`: the real process is killed with SIGKILL after some results are
//! stored (polling `runs.sqlite`), resumed with `pelican eval --resume RUN_ID`, and the store
//! then holds every (policy, condition) exactly once, with the same numbers and the same report
//! statistics as an uninterrupted run of the same suite.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use pelican_tests::fixtures::{
    TASKS, tiny_evaluator_paths, write_tiny_heads, write_tiny_world_model,
};
use rusqlite::{Connection, OpenFlags};

const POLICIES: [&str; 2] = ["ckpt_2", "ckpt_4"];
const CONDITIONS: usize = 8;
const TOTAL: usize = POLICIES.len() * CONDITIONS;
/// Kill once at least this many results are stored.
const KILL_AFTER: usize = 3;

fn pelican() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pelican"))
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Tiny models, both checkpoints' episodes on the same test seeds, and the suite.
fn setup(dir: &Path) -> PathBuf {
    write_tiny_world_model(&dir.join("world_model"));
    std::fs::create_dir_all(dir.join("heads")).unwrap();
    write_tiny_heads(&dir.join("heads"));
    for policy in POLICIES {
        let out = pelican()
            .args(["sim", "generate", "--task", "pick_place", "--split", "test"])
            .args(["--episodes", &CONDITIONS.to_string(), "--policy", policy])
            .arg("--out")
            .arg(dir.join("data").join(policy))
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
    }
    let policies: String = POLICIES
        .iter()
        .map(|p| format!("[[policies]]\nname = \"{p}\"\nepisodes = \"data/{p}\"\n"))
        .collect();
    let suite = format!(
        "name = \"resume\"\nrobot = \"franka_panda\"\nconditions = {CONDITIONS}\nseed = 9\n\
         [bootstrap]\nresamples = 200\n[[tasks]]\nname = \"pick_place\"\ninstruction = \"{}\"\n\
         {policies}",
        TASKS[0]
    );
    let path = dir.join("suite.toml");
    std::fs::write(&path, suite).unwrap();
    path
}

/// `pelican eval` on the tiny models.
fn eval(dir: &Path, data: &Path, out: &Path) -> Command {
    let evaluator = tiny_evaluator_paths(&dir.join("heads"));
    let mut command = pelican();
    command
        .arg("eval")
        .arg("--no-default-models")
        .arg("--world-model")
        .arg(dir.join("world_model"))
        .arg("--evaluator")
        .arg(&evaluator.model_dir)
        .arg("--evaluator-adapter")
        .arg(evaluator.adapter_dir.as_ref().unwrap())
        .arg("--evaluator-heads")
        .arg(evaluator.heads_dir.as_ref().unwrap())
        .arg("--data-dir")
        .arg(data)
        .arg("--out")
        .arg(out);
    command
}

fn open(data: &Path) -> Option<Connection> {
    let path = data.join("runs.sqlite");
    if !path.is_file() {
        return None;
    }
    Connection::open_with_flags(&path, OpenFlags::SQLITE_OPEN_READ_ONLY).ok()
}

/// (run id, stored results) of the only run in `data`, if any yet.
fn progress(data: &Path) -> Option<(String, usize)> {
    let db = open(data)?;
    let id: String = db.query_row("SELECT id FROM runs", [], |r| r.get(0)).ok()?;
    let count: i64 = db
        .query_row(
            "SELECT COUNT(*) FROM results WHERE run_id = ?1",
            [&id],
            |r| r.get(0),
        )
        .ok()?;
    Some((id, count as usize))
}

/// Every stored result of `run`, ordered, as comparable text (floats bit-exact).
fn rows(data: &Path, run: &str) -> Vec<String> {
    let db = open(data).unwrap();
    let mut statement = db
        .prepare(
            "SELECT policy, condition, task, seed, q, p, a, u, success, reference_success
             FROM results WHERE run_id = ?1 ORDER BY policy, condition",
        )
        .unwrap();
    statement
        .query_map([run], |r| {
            Ok(format!(
                "{} {} {} {} {:?} {:?} {:?} {:?} {} {}",
                r.get::<_, String>(0)?,
                r.get::<_, i64>(1)?,
                r.get::<_, String>(2)?,
                r.get::<_, i64>(3)?,
                r.get::<_, f64>(4)?,
                r.get::<_, f64>(5)?,
                r.get::<_, f64>(6)?,
                r.get::<_, f64>(7)?,
                r.get::<_, i64>(8)?,
                r.get::<_, i64>(9)?,
            ))
        })
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap()
}

fn statistics(out: &Path) -> serde_json::Value {
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    report["data"]["statistics"].clone()
}

#[test]
fn a_sigkilled_run_resumes_with_no_lost_and_no_duplicated_result() {
    let dir = tempfile::tempdir().unwrap();
    let suite = setup(dir.path());
    let data = dir.path().join("store");

    // Start the real process and SIGKILL it once a few results are durable.
    let log = std::fs::File::create(dir.path().join("first.log")).unwrap();
    let mut child = eval(dir.path(), &data, &dir.path().join("first"))
        .arg("--suite")
        .arg(&suite)
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap();
    let started = Instant::now();
    let (run_id, stored_at_kill) = loop {
        if let Some((id, n)) = progress(&data)
            && n >= KILL_AFTER
        {
            child.kill().unwrap(); // SIGKILL on Unix: no destructor, no flush, no goodbye.
            break (id, n);
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!(
                "pelican eval ended ({status}) before it was killed: {}",
                std::fs::read_to_string(dir.path().join("first.log")).unwrap()
            );
        }
        // A hang guard, not a timing check: generous enough for a loaded 2-core machine.
        assert!(
            started.elapsed() < Duration::from_secs(1800),
            "no results after 1800 s"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    let status = child.wait().unwrap();
    assert!(!status.success(), "killed: {status}");
    let (_, stored) = progress(&data).unwrap();
    assert!(
        stored >= stored_at_kill && stored < TOTAL,
        "{stored} of {TOTAL} stored after the kill"
    );
    let db = open(&data).unwrap();
    let state: String = db
        .query_row("SELECT state FROM runs WHERE id = ?1", [&run_id], |r| {
            r.get(0)
        })
        .unwrap();
    assert_eq!(
        state, "running",
        "the killed process could not record an end"
    );
    drop(db);

    // The interrupted run's report says how to resume it.
    let interim = dir.path().join("interim");
    let report = pelican()
        .args(["report", &run_id, "--data-dir"])
        .arg(&data)
        .arg("--out")
        .arg(&interim)
        .output()
        .unwrap();
    assert!(report.status.success(), "{}", stderr(&report));
    let interim: serde_json::Value =
        serde_json::from_slice(&std::fs::read(interim.join("report.json")).unwrap()).unwrap();
    assert_eq!(interim["data"]["interrupted"], true);
    assert_eq!(interim["data"]["statistics"]["completed"], stored as u64);

    // Resume with only the run id: the stored suite is used.
    let resumed_out = dir.path().join("resumed");
    let resumed = eval(dir.path(), &data, &resumed_out)
        .args(["--resume", &run_id])
        .output()
        .unwrap();
    assert_eq!(resumed.status.code(), Some(0), "{}", stderr(&resumed));

    // Every (policy, condition) exactly once.
    let db = open(&data).unwrap();
    let mut statement = db
        .prepare(
            "SELECT policy, condition, COUNT(*) FROM results WHERE run_id = ?1
             GROUP BY policy, condition ORDER BY policy, condition",
        )
        .unwrap();
    let counts: Vec<(String, i64, i64)> = statement
        .query_map([&run_id], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    let expected: Vec<(String, i64, i64)> = POLICIES
        .iter()
        .flat_map(|p| (0..CONDITIONS as i64).map(move |c| (p.to_string(), c, 1)))
        .collect();
    assert_eq!(counts, expected);
    let state: String = db
        .query_row("SELECT state FROM runs WHERE id = ?1", [&run_id], |r| {
            r.get(0)
        })
        .unwrap();
    assert_eq!(state, "succeeded");

    // The same numbers as a run that was never interrupted.
    let fresh_data = dir.path().join("fresh_store");
    let fresh_out = dir.path().join("fresh");
    let fresh = eval(dir.path(), &fresh_data, &fresh_out)
        .arg("--suite")
        .arg(&suite)
        .output()
        .unwrap();
    assert_eq!(fresh.status.code(), Some(0), "{}", stderr(&fresh));
    let (fresh_id, fresh_count) = progress(&fresh_data).unwrap();
    assert_eq!(fresh_count, TOTAL);
    assert_eq!(rows(&data, &run_id), rows(&fresh_data, &fresh_id));
    assert_eq!(statistics(&resumed_out), statistics(&fresh_out));
}
