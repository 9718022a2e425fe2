//! Small tools shared by the measuring commands: a repeat-until-budget timer, markdown tables,
//! progress with an ETA, and the files a command writes into its `--out` directory.

use super::BenchError;
use std::io::IsTerminal;
use std::path::Path;
use std::time::{Duration, Instant};

/// Progress of a long run, on stderr: a progress bar with the elapsed time and an ETA when
/// stderr is a terminal (indicatif), one plain line per finished step otherwise (logs, CI).
///
/// Steps may weigh differently (`advance(units, ..)`): the ETA is the elapsed time per unit
/// done times the units left.
#[derive(Debug)]
pub struct Progress {
    label: String,
    total: u64,
    done: u64,
    started: Instant,
    bar: Option<indicatif::ProgressBar>,
}

impl Progress {
    /// Progress of `label` over `total` units; a bar only when stderr is a terminal.
    pub fn new(label: &str, total: u64) -> Self {
        Self::with_bar(label, total, std::io::stderr().is_terminal())
    }

    fn with_bar(label: &str, total: u64, bar: bool) -> Self {
        let bar = bar.then(|| {
            let b = indicatif::ProgressBar::new(total.max(1));
            if let Ok(style) = indicatif::ProgressStyle::with_template(
                "{prefix} [{bar:30}] {percent:>3}% {elapsed} elapsed, ETA {eta} {msg}",
            ) {
                b.set_style(style.progress_chars("=> "));
            }
            b.set_prefix(label.to_string());
            b
        });
        Self {
            label: label.to_string(),
            total: total.max(1),
            done: 0,
            started: Instant::now(),
            bar,
        }
    }

    /// Marks `units` more as done, saying what just finished.
    pub fn advance(&mut self, units: u64, finished: &str) {
        self.done = (self.done + units).min(self.total);
        match &self.bar {
            Some(bar) => {
                bar.set_message(finished.to_string());
                bar.set_position(self.done);
            }
            None => eprintln!("{}", self.line(finished)),
        }
    }

    /// The plain line: `LABEL: 40% (WHAT done), 12 s elapsed, about 18 s left`.
    fn line(&self, finished: &str) -> String {
        let elapsed = self.started.elapsed().as_secs_f64();
        let left = if self.done == 0 {
            f64::NAN
        } else {
            elapsed / self.done as f64 * (self.total - self.done) as f64
        };
        let eta = if self.done >= self.total {
            "finished".to_string()
        } else if left.is_finite() {
            format!("about {left:.0} s left")
        } else {
            "ETA unknown".to_string()
        };
        format!(
            "{}: {:.0}% ({finished} done), {elapsed:.0} s elapsed, {eta}",
            self.label,
            100.0 * self.done as f64 / self.total as f64
        )
    }

    /// Clears the bar (plain lines stay).
    pub fn finish(self) {
        if let Some(bar) = self.bar {
            bar.finish_and_clear();
        }
    }
}

/// The shortest wall time of one call of `f`, repeated until `budget` is spent (at least once,
/// at most `max_reps` times). One untimed warm-up call runs first unless the first call alone
/// exceeds the budget, in which case that call is the measurement.
///
/// The minimum, not the median: on a shared machine other processes only ever add time, so
/// the fastest repetition is the best estimate of the code's own cost.
pub fn best_time<F: FnMut()>(budget: Duration, max_reps: usize, mut f: F) -> Duration {
    let start = Instant::now();
    f();
    let first = start.elapsed();
    if first >= budget || max_reps <= 1 {
        return first;
    }
    let mut times = Vec::new();
    let started = Instant::now();
    while times.len() < max_reps && (times.is_empty() || started.elapsed() < budget) {
        let t = Instant::now();
        f();
        times.push(t.elapsed());
    }
    times.into_iter().min().unwrap_or(first)
}

/// Microseconds per item of a batch timed as a whole.
pub fn micros_per(d: Duration, items: usize) -> f64 {
    d.as_secs_f64() * 1e6 / items.max(1) as f64
}

/// A markdown table with a heading.
#[derive(Debug, Clone, Default)]
pub struct Table {
    /// Heading printed above the table.
    pub title: String,
    /// Column headers.
    pub headers: Vec<String>,
    /// Cells, row by row.
    pub rows: Vec<Vec<String>>,
    /// Lines printed below the table.
    pub notes: Vec<String>,
}

impl Table {
    /// An empty table with the given heading and column headers.
    pub fn new(title: &str, headers: &[&str]) -> Self {
        Self {
            title: title.to_string(),
            headers: headers.iter().map(|h| h.to_string()).collect(),
            rows: vec![],
            notes: vec![],
        }
    }

    /// Adds a row.
    pub fn row(&mut self, cells: Vec<String>) {
        self.rows.push(cells);
    }

    /// The table as markdown.
    pub fn to_markdown(&self) -> String {
        let mut s = format!("### {}\n\n", self.title);
        s += &format!("| {} |\n", self.headers.join(" | "));
        s += &format!("|{}\n", "---|".repeat(self.headers.len()));
        for r in &self.rows {
            s += &format!("| {} |\n", r.join(" | "));
        }
        for n in &self.notes {
            s += &format!("\n{n}\n");
        }
        s
    }
}

/// A number with `digits` significant digits (at least one decimal below 1000).
pub fn sig(x: f64, digits: usize) -> String {
    if !x.is_finite() {
        return format!("{x}");
    }
    if x == 0.0 {
        return "0".into();
    }
    let magnitude = x.abs().log10().floor() as i32;
    let decimals = (digits as i32 - 1 - magnitude).max(0) as usize;
    format!("{x:.decimals$}")
}

/// A line describing where and when a measurement ran: CPU model, core count, date (UTC).
pub fn machine_line() -> String {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    format!(
        "Machine: {model}, {cores} cores; measured {} UTC.",
        jiff::Timestamp::now().strftime("%Y-%m-%d %H:%M")
    )
}

/// Writes `contents` to `dir/name`, creating `dir`.
pub fn write_output(dir: &Path, name: &str, contents: &str) -> Result<(), BenchError> {
    std::fs::create_dir_all(dir)?;
    std::fs::write(dir.join(name), contents)?;
    Ok(())
}

/// The `q`-quantile (nearest rank) of `values`.
pub fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_by_nearest_rank() {
        let v = [3.0, 1.0, 2.0, 4.0, f64::NAN];
        assert_eq!(quantile(&v, 0.5), 2.0);
        assert_eq!(quantile(&v, 0.95), 4.0);
        assert_eq!(quantile(&v, 1.0), 4.0);
        assert!(quantile(&[], 0.5).is_nan());
    }

    #[test]
    fn numbers_format() {
        assert_eq!(sig(1234.5, 3), "1234");
        assert_eq!(sig(0.012345, 3), "0.0123");
        assert_eq!(sig(2.5, 3), "2.50");
    }

    #[test]
    fn a_table_renders_as_markdown() {
        let mut t = Table::new("T", &["a", "b"]);
        t.row(vec!["1".into(), "2".into()]);
        let md = t.to_markdown();
        assert!(md.contains("| a | b |\n|---|---|\n| 1 | 2 |"));
    }

    #[test]
    fn progress_lines_say_the_share_and_an_eta() {
        let mut p = Progress::with_bar("accuracy", 4, false);
        assert!(p.line("x").contains("ETA unknown"), "{}", p.line("x"));
        p.advance(1, "environment 0");
        let line = p.line("environment 0");
        assert!(
            line.starts_with("accuracy: 25% (environment 0 done), "),
            "{line}"
        );
        assert!(line.contains(" s left"), "{line}");
        p.advance(9, "rest");
        assert!(p.line("rest").ends_with("finished"), "{}", p.line("rest"));
        p.finish();
    }

    #[test]
    fn the_best_timer_runs_at_least_once_and_respects_max_reps() {
        let mut calls = 0;
        best_time(Duration::from_secs(1), 3, || calls += 1);
        assert_eq!(calls, 4);
    }
}
