//! Progress of long commands where no terminal shows a bar.
//!
//! indicatif draws its bar on stderr only when stderr is a terminal; in a CI log the bar is
//! hidden and a command that runs for minutes prints nothing. [`heartbeat`] starts a thread
//! that, while stderr is not a terminal, writes one plain line about the bar every
//! [`INTERVAL`] (so at least every 15 s) until the returned guard is dropped, then one last
//! line. On a terminal it does nothing: the bar is visible there.
//!
//! The schedule and the text are separate from the clock and the stream ([`run_heartbeat`]
//! takes a `wait` function and a writer), so tests count lines without sleeping.

use std::io::{IsTerminal, Write};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::thread::JoinHandle;
use std::time::Duration;

use indicatif::ProgressBar;

/// Time between two progress lines (CI promises a line at least every 15 s).
pub const INTERVAL: Duration = Duration::from_secs(10);

/// What one line reports.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    pub position: u64,
    pub length: Option<u64>,
    pub message: String,
    pub elapsed: Duration,
}

impl Snapshot {
    fn of(bar: &ProgressBar) -> Self {
        Self {
            position: bar.position(),
            length: bar.length(),
            message: bar.message(),
            elapsed: bar.elapsed(),
        }
    }
}

/// `pelican demo: 12/60 (20 %) policy evaluation, 1m05s elapsed, about 4m20s left`.
pub fn line(label: &str, s: &Snapshot) -> String {
    let mut out = format!("{label}: {}", s.position);
    if let Some(length) = s.length.filter(|&l| l > 0) {
        out.push_str(&format!(
            "/{length} ({} %)",
            (100 * s.position.min(length)) / length
        ));
    }
    if !s.message.is_empty() {
        out.push(' ');
        out.push_str(&s.message);
    }
    out.push_str(&format!(", {} elapsed", duration(s.elapsed)));
    if let Some(length) = s.length.filter(|&l| s.position > 0 && s.position < l) {
        let per_item = s.elapsed.as_secs_f64() / s.position as f64;
        let left = Duration::from_secs_f64(per_item * (length - s.position) as f64);
        out.push_str(&format!(", about {} left", duration(left)));
    }
    out
}

fn duration(d: Duration) -> String {
    let s = d.as_secs();
    if s >= 3600 {
        format!("{}h{:02}m{:02}s", s / 3600, (s / 60) % 60, s % 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

/// Writes a line from `snapshot()` each time `wait()` returns `true` (an interval passed), and
/// a final line when it returns `false` (stopped). Returns the number of lines written.
pub fn run_heartbeat(
    label: &str,
    snapshot: &dyn Fn() -> Snapshot,
    wait: &mut dyn FnMut() -> bool,
    out: &mut dyn Write,
) -> usize {
    let mut lines = 0;
    loop {
        let more = wait();
        let _ = writeln!(out, "{}", line(label, &snapshot()));
        let _ = out.flush();
        lines += 1;
        if !more {
            return lines;
        }
    }
}

/// Stops the heartbeat thread (and writes its last line) when dropped.
pub struct Heartbeat {
    stop: Option<mpsc::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl Drop for Heartbeat {
    fn drop(&mut self) {
        drop(self.stop.take());
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// Plain progress lines about `bar` on stderr every [`INTERVAL`] while stderr is not a
/// terminal (see the module docs); keep the guard alive for the duration of the work.
pub fn heartbeat(bar: &ProgressBar, label: &str) -> Heartbeat {
    if std::io::stderr().is_terminal() {
        return Heartbeat {
            stop: None,
            thread: None,
        };
    }
    let (stop, stopped) = mpsc::channel::<()>();
    let bar = bar.clone();
    let label = label.to_string();
    let thread = std::thread::Builder::new()
        .name("progress".into())
        .spawn(move || {
            let mut wait = || {
                matches!(
                    stopped.recv_timeout(INTERVAL),
                    Err(RecvTimeoutError::Timeout)
                )
            };
            run_heartbeat(
                &label,
                &|| Snapshot::of(&bar),
                &mut wait,
                &mut std::io::stderr(),
            );
        })
        .ok();
    Heartbeat {
        stop: Some(stop),
        thread,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_line_per_interval_and_a_last_one_without_sleeping() {
        let mut ticks = 0;
        // Five intervals pass, then the work ends.
        let mut wait = || {
            ticks += 1;
            ticks <= 5
        };
        let mut out = Vec::new();
        let position = std::cell::Cell::new(0_u64);
        let snapshot = || {
            position.set(position.get() + 10);
            Snapshot {
                position: position.get(),
                length: Some(60),
                message: "policy evaluation".into(),
                elapsed: Duration::from_secs(10 * position.get() / 10),
            }
        };
        let lines = run_heartbeat("pelican demo", &snapshot, &mut wait, &mut out);
        assert_eq!(lines, 6);
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 6);
        assert_eq!(
            lines[0],
            "pelican demo: 10/60 (16 %) policy evaluation, 10s elapsed, about 50s left"
        );
        assert_eq!(
            lines[5],
            "pelican demo: 60/60 (100 %) policy evaluation, 1m00s elapsed"
        );
    }

    #[test]
    fn the_interval_keeps_ci_logs_within_fifteen_seconds() {
        assert!(INTERVAL <= Duration::from_secs(15));
    }

    #[test]
    fn lines_without_a_length_or_message() {
        let s = Snapshot {
            position: 3,
            length: None,
            message: String::new(),
            elapsed: Duration::from_secs(3725),
        };
        assert_eq!(
            line("pelican eval", &s),
            "pelican eval: 3, 1h02m05s elapsed"
        );
    }

    #[test]
    fn a_stopped_heartbeat_thread_ends_when_dropped() {
        let bar = ProgressBar::hidden();
        bar.set_length(4);
        // Under `cargo test` stderr is usually not a terminal: the thread runs, and dropping
        // the guard wakes it at once (the stop channel closes) and joins it.
        drop(heartbeat(&bar, "test"));
    }
}
