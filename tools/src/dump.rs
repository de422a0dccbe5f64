//! `phenotool dump LOG [--plot PNG]`: flight-log records as JSON lines (issue 7 "Timing audit").
//!
//! One line per record: `{"i": n, "kind": "...", "record": {...}}`; a damaged stretch or a
//! truncated tail prints `{"i": n, "error": "..."}` and the dump goes on. `--plot` writes the
//! tick lateness histogram of the run (the `TickHistograms` record) as a PNG.

use anyhow::Context;
use rt::flightlog::{FlightLogReader, Record};
use std::io::Write;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The flight log.
    pub log: PathBuf,
    /// Write the tick lateness histogram to this PNG.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Only records of this kind (`Telemetry`, `Plant`, `EffectiveConfig`, ...).
    #[arg(long)]
    pub kind: Option<String>,
}

/// One JSON line for item `i`.
pub fn json_line(i: usize, item: &Result<Record, rt::flightlog::LogError>) -> String {
    match item {
        Ok(r) => serde_json::json!({"i": i, "kind": r.kind(), "record": r}).to_string(),
        Err(e) => serde_json::json!({"i": i, "error": e.to_string()}).to_string(),
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let reader = FlightLogReader::open(&args.log)
        .with_context(|| format!("reading {}", args.log.display()))?;
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let mut lateness = None;
    for (i, item) in reader.enumerate() {
        if let Ok(Record::TickHistograms(h)) = &item {
            lateness = Some(h.lateness.clone());
        }
        let keep = match (&args.kind, &item) {
            (Some(k), Ok(r)) => r.kind().eq_ignore_ascii_case(k),
            _ => true,
        };
        if keep {
            if let Err(e) = writeln!(out, "{}", json_line(i, &item)) {
                if e.kind() == std::io::ErrorKind::BrokenPipe {
                    return Ok(());
                }
                return Err(e.into());
            }
        }
    }
    out.flush().ok();
    if let Some(p) = &args.plot {
        let h =
            lateness.context("no TickHistograms record in the log (run did not end cleanly)")?;
        let f = rt::report::figures::tick_histogram(p, "tick lateness", &h)?;
        eprintln!(
            "wrote {}{}",
            f.path.display(),
            if f.text {
                ""
            } else {
                " (no fonts: drawn without text)"
            }
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_lines_carry_kind_and_errors() {
        let l = json_line(0, &Ok(Record::EffectiveConfig("a = 1".into())));
        let v: serde_json::Value = serde_json::from_str(&l).unwrap();
        assert_eq!(v["kind"], "EffectiveConfig");
        assert_eq!(v["record"]["EffectiveConfig"], "a = 1");
        let l = json_line(
            3,
            &Err(rt::flightlog::LogError::Truncated {
                offset: 10,
                bytes: 4,
            }),
        );
        let v: serde_json::Value = serde_json::from_str(&l).unwrap();
        assert!(v["error"].as_str().unwrap().contains("truncated"));
    }
}
