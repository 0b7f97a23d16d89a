//! Progress of a long computation on standard error: a bar when standard error is a
//! terminal, otherwise (a log, CI, a pipe) one line every few seconds.
//!
//! ```text
//! apcd: reproduce: 24/72 policies (33 %), 10.0 s elapsed, about 20 s left
//! ```
//!
//! The interval of those lines is `APCD_PROGRESS_INTERVAL` seconds (default 5; `0` turns
//! them off). [`Progress::set`] may be called from any thread.
//!
//! Used by `reproduce` (set from the sweep's worker threads), `reproduce --experiment arm`
//! and `learn`'s vanilla components (set as each component finishes), `evaluate` (per
//! demonstration, or per particle-filter replica for a mixture) and `cv` (per fold).

use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use anyhow::bail;

/// The environment variable holding the interval, in seconds, of the progress lines
/// printed when standard error is not a terminal.
pub const INTERVAL_VAR: &str = "APCD_PROGRESS_INTERVAL";

/// The interval of the progress lines when [`INTERVAL_VAR`] is not set.
pub const DEFAULT_INTERVAL: Duration = Duration::from_secs(5);

/// How progress is shown.
enum Mode {
    /// An indicatif bar (standard error is a terminal).
    Bar(indicatif::ProgressBar),
    /// A line at most every `interval`; `last` is when the last one was printed.
    Lines {
        interval: Duration,
        last: Mutex<Instant>,
    },
    /// Nothing (lines turned off by an interval of 0).
    Silent,
}

/// The progress of one command's computation.
pub struct Progress {
    command: String,
    unit: String,
    start: Instant,
    mode: Mode,
}

/// The interval from [`INTERVAL_VAR`]: [`DEFAULT_INTERVAL`] when unset, zero for off.
fn interval_from_env() -> anyhow::Result<Duration> {
    let Some(raw) = std::env::var_os(INTERVAL_VAR) else {
        return Ok(DEFAULT_INTERVAL);
    };
    let text = raw.to_string_lossy();
    match text.trim().parse::<f64>() {
        Ok(s) if (0.0..=1e9).contains(&s) => Ok(Duration::from_secs_f64(s)),
        _ => bail!(
            "{INTERVAL_VAR}={text:?} is not a number of seconds (the interval of the progress lines; 0 turns them off)"
        ),
    }
}

/// `"25 s"`, `"3 min 20 s"`, `"2 h 5 min"`: a duration to the second.
fn human(d: Duration) -> String {
    let s = d.as_secs_f64().round() as u64;
    match s {
        0..60 => format!("{s} s"),
        60..3600 => format!("{} min {} s", s / 60, s % 60),
        _ => format!("{} h {} min", s / 3600, (s % 3600) / 60),
    }
}

/// The line printed for `done` of `total` after `elapsed`.
fn line(command: &str, unit: &str, done: u64, total: u64, elapsed: Duration) -> String {
    let mut s = format!("apcd: {command}: {done}/{total} {unit}");
    if let Some(percent) = (done * 100).checked_div(total) {
        s.push_str(&format!(" ({percent} %)"));
    }
    s.push_str(&format!(", {:.1} s elapsed", elapsed.as_secs_f64()));
    if done > 0 && done < total {
        let left = elapsed.mul_f64((total - done) as f64 / done as f64);
        s.push_str(&format!(", about {} left", human(left)));
    }
    s
}

impl Progress {
    /// Starts the clock; `command` and `unit` name the lines (`"reproduce"`,
    /// `"policies"`). A bar if standard error is a terminal, otherwise lines every
    /// [`INTERVAL_VAR`] seconds.
    ///
    /// # Errors
    /// [`INTERVAL_VAR`] set to something that is not a number of seconds.
    pub fn new(command: &str, unit: &str) -> anyhow::Result<Self> {
        let mode = if std::io::stderr().is_terminal() {
            let b = indicatif::ProgressBar::new(0);
            b.set_style(
                indicatif::ProgressStyle::with_template(&format!(
                    "{{elapsed_precise}} [{{bar:40}}] {{pos}}/{{len}} {unit} ({{eta}} left)"
                ))
                .expect("valid template")
                .progress_chars("=> "),
            );
            Mode::Bar(b)
        } else {
            match interval_from_env()? {
                Duration::ZERO => Mode::Silent,
                interval => Mode::Lines {
                    interval,
                    last: Mutex::new(Instant::now()),
                },
            }
        };
        Ok(Self {
            command: command.to_string(),
            unit: unit.to_string(),
            start: Instant::now(),
            mode,
        })
    }

    /// Reports `done` of `total` units: moves the bar, or prints a line if the interval
    /// has passed since the last one (the first after one interval).
    pub fn set(&self, done: u64, total: u64) {
        match &self.mode {
            Mode::Bar(b) => {
                b.set_length(total);
                b.set_position(done);
            }
            Mode::Lines { interval, last } => {
                // Another thread printing right now: skip this update.
                let Ok(mut last) = last.try_lock() else {
                    return;
                };
                let now = Instant::now();
                if now.duration_since(*last) >= *interval && done < total {
                    *last = now;
                    eprintln!(
                        "{}",
                        line(&self.command, &self.unit, done, total, self.start.elapsed())
                    );
                }
            }
            Mode::Silent => {}
        }
    }

    /// Clears the bar (lines need no ending).
    pub fn finish(&self) {
        if let Mode::Bar(b) = &self.mode {
            b.finish_and_clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_say_done_total_elapsed_and_remaining() {
        assert_eq!(
            line("reproduce", "policies", 24, 72, Duration::from_secs(10)),
            "apcd: reproduce: 24/72 policies (33 %), 10.0 s elapsed, about 20 s left"
        );
        assert_eq!(
            line("learn", "components", 1, 1000, Duration::from_secs(2)),
            "apcd: learn: 1/1000 components (0 %), 2.0 s elapsed, about 33 min 18 s left"
        );
        assert_eq!(
            line("learn", "components", 0, 10, Duration::from_millis(300)),
            "apcd: learn: 0/10 components (0 %), 0.3 s elapsed"
        );
        assert_eq!(human(Duration::from_secs(7300)), "2 h 1 min");
    }
}
