//! A private PostgreSQL server for tests: `initdb` in a temporary folder, `pg_ctl start` on a
//! free loopback port, stopped (immediate mode) and deleted on drop. Never the machine's own
//! cluster. PostgreSQL refuses to run as root, so as root the server runs as the `postgres`
//! user (the Debian package creates it) through `runuser`.
//!
//! Where no PostgreSQL is installed, [`PrivatePostgres::start`] returns `None` and the caller
//! skips, unless `PELICAN_REQUIRE_POSTGRES=1` (CI sets it: `.ci/run` installs the Debian
//! package), where a missing server is a failure.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::Command;

/// A running private server.
#[derive(Debug)]
pub struct PrivatePostgres {
    _dir: tempfile::TempDir,
    data: PathBuf,
    bin: PathBuf,
    /// Run the PostgreSQL programs as this user (`Some("postgres")` when we are root).
    run_as: Option<String>,
    pub port: u16,
}

/// The user every test connects as (created by `initdb -U`, trust authentication on loopback).
pub const USER: &str = "pelican";

fn required() -> bool {
    std::env::var("PELICAN_REQUIRE_POSTGRES").is_ok_and(|v| v == "1")
}

/// The folder of `initdb` and `pg_ctl`: on PATH, else the newest `/usr/lib/postgresql/*/bin`.
fn find_bin() -> Option<PathBuf> {
    if let Ok(path) = std::env::var("PATH") {
        for dir in std::env::split_paths(&path) {
            if dir.join("initdb").is_file() && dir.join("pg_ctl").is_file() {
                return Some(dir);
            }
        }
    }
    let mut versions: Vec<(u32, PathBuf)> = std::fs::read_dir("/usr/lib/postgresql")
        .ok()?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let version = e.file_name().to_string_lossy().parse::<u32>().ok()?;
            let bin = e.path().join("bin");
            bin.join("initdb").is_file().then_some((version, bin))
        })
        .collect();
    versions.sort();
    versions.pop().map(|(_, bin)| bin)
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

impl PrivatePostgres {
    /// Starts a server, or `None` (with a note on stderr) when PostgreSQL is not installed and
    /// not required. Panics with the server's log when it is installed but does not start.
    pub fn start() -> Option<Self> {
        let Some(bin) = find_bin() else {
            assert!(
                !required(),
                "PELICAN_REQUIRE_POSTGRES=1 but no PostgreSQL (initdb, pg_ctl) is installed: \
                 apt-get install postgresql"
            );
            eprintln!("skipped: PostgreSQL is not installed (apt-get install postgresql)");
            return None;
        };
        let run_as = is_root().then(|| "postgres".to_string());
        let dir = tempfile::Builder::new()
            .prefix("pelican-pg-")
            .tempdir()
            .expect("temporary folder");
        let data = dir.path().join("data");
        if run_as.is_some() {
            // The server's user must own its folder (and reach it through the temporary one).
            let status = Command::new("chown")
                .args(["-R", "postgres:postgres"])
                .arg(dir.path())
                .status()
                .expect("chown");
            assert!(status.success(), "chown of {} failed", dir.path().display());
        }
        let server = Self {
            _dir: dir,
            data,
            bin,
            run_as,
            port: free_port(),
        };
        server.run(
            "initdb",
            &[
                "-D",
                server.data.to_str().expect("utf-8 path"),
                "-U",
                USER,
                "-A",
                "trust",
                "--no-sync",
                "-E",
                "UTF8",
            ],
        );
        let options = format!(
            "-p {} -c listen_addresses=127.0.0.1 -k {} -c fsync=off -c synchronous_commit=off \
             -c full_page_writes=off -c max_connections=200",
            server.port,
            server.data.display()
        );
        let log = server.data.join("server.log");
        let started = server.try_run(
            "pg_ctl",
            &[
                "-D",
                server.data.to_str().expect("utf-8 path"),
                "-o",
                &options,
                "-l",
                log.to_str().expect("utf-8 path"),
                "-w",
                "-t",
                "60",
                "start",
            ],
        );
        if !started {
            panic!(
                "PostgreSQL did not start; its log:\n{}",
                std::fs::read_to_string(&log).unwrap_or_default()
            );
        }
        Some(server)
    }

    /// A connection string for database `db` on this server.
    pub fn url(&self, db: &str) -> String {
        format!("postgres://{USER}@127.0.0.1:{}/{db}", self.port)
    }

    /// Creates an empty database `name` (names: lowercase letters, digits, `_`).
    pub fn create_database(&self, name: &str) -> String {
        assert!(
            name.chars()
                .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_'),
            "database name {name}"
        );
        let mut client = postgres::Client::connect(&self.url("postgres"), postgres::NoTls)
            .expect("connect to the private server");
        client
            .batch_execute(&format!("CREATE DATABASE {name}"))
            .expect("create database");
        self.url(name)
    }

    /// Folder of the server's data and log.
    pub fn data_dir(&self) -> &Path {
        &self.data
    }

    fn command(&self, program: &str) -> Command {
        let path = self.bin.join(program);
        match &self.run_as {
            Some(user) => {
                let mut command = Command::new("runuser");
                command.args(["-u", user, "--"]).arg(path);
                command
            }
            None => Command::new(path),
        }
    }

    fn try_run(&self, program: &str, args: &[&str]) -> bool {
        let output = self
            .command(program)
            .args(args)
            .current_dir("/")
            .output()
            .unwrap_or_else(|e| panic!("cannot run {program}: {e}"));
        if !output.status.success() {
            eprintln!(
                "{program} failed: {}\n{}",
                String::from_utf8_lossy(&output.stdout),
                String::from_utf8_lossy(&output.stderr)
            );
        }
        output.status.success()
    }

    fn run(&self, program: &str, args: &[&str]) {
        assert!(self.try_run(program, args), "{program} failed");
    }
}

impl Drop for PrivatePostgres {
    fn drop(&mut self) {
        let data = self.data.to_string_lossy().into_owned();
        let _ = self.try_run("pg_ctl", &["-D", &data, "-m", "immediate", "-w", "stop"]);
    }
}
