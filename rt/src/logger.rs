//! Logger thread: drains the rt thread's telemetry queue into the flight log and prints one
//! console line per phase group change (and every failure note).
//!
//! Framing (stopgap until `rt::flightlog` lands with the shared record types): each record is
//! `u32 LE length | postcard bytes | u32 LE CRC32 of the bytes`, so a truncated file still yields
//! every complete record. The first record is the effective config (TOML text).

use crate::mission::phase::Phase;
use crate::queues::Links;
use crate::telemetry::{Note, Telemetry};
use crossbeam::queue::ArrayQueue;
use std::io::{BufWriter, Write};
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

/// One flight-log record.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum LogRecord {
    /// The effective config, first in every log.
    Config(String),
    Telemetry(Telemetry),
}

/// What the logger wrote.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LoggerStats {
    pub records: u64,
    pub bytes: u64,
    pub write_errors: u64,
}

fn write_frame(w: &mut impl Write, rec: &LogRecord, st: &mut LoggerStats) {
    match postcard::to_allocvec(rec) {
        Ok(bytes) => {
            let crc = crc32fast::hash(&bytes);
            let ok = w.write_all(&(bytes.len() as u32).to_le_bytes()).is_ok()
                && w.write_all(&bytes).is_ok()
                && w.write_all(&crc.to_le_bytes()).is_ok();
            if ok {
                st.records += 1;
                st.bytes += bytes.len() as u64 + 8;
            } else {
                st.write_errors += 1;
            }
        }
        Err(_) => st.write_errors += 1,
    }
}

/// Reads every complete, CRC-valid record of a flight log (stops at the first damaged one).
pub fn read_log(bytes: &[u8]) -> Vec<LogRecord> {
    let mut out = Vec::new();
    let mut i = 0usize;
    while i + 4 <= bytes.len() {
        let n = u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]) as usize;
        let Some(end) = i.checked_add(4 + n + 4) else {
            break;
        };
        if end > bytes.len() {
            break;
        }
        let body = &bytes[i + 4..i + 4 + n];
        let crc = u32::from_le_bytes([
            bytes[end - 4],
            bytes[end - 3],
            bytes[end - 2],
            bytes[end - 1],
        ]);
        if crc32fast::hash(body) != crc {
            break;
        }
        match postcard::from_bytes::<LogRecord>(body) {
            Ok(r) => out.push(r),
            Err(_) => break,
        }
        i = end;
    }
    out
}

/// A console line for a telemetry record, if it deserves one.
pub fn console_line(
    t: &Telemetry,
    last_group: &mut Option<crate::mission::phase::PhaseGroup>,
) -> Option<String> {
    let Telemetry::Phase {
        t,
        plant,
        marker_id,
        phase,
        note,
    } = t
    else {
        return None;
    };
    let g = phase.group();
    let who = match (plant, marker_id) {
        (Some(p), Some(m)) => format!("plant {p} (marker {m})"),
        _ => "row".to_string(),
    };
    let noteworthy = !matches!(note, Note::None);
    let new_group = *last_group != Some(g) || matches!(phase, Phase::Done | Phase::SafeStop);
    if !new_group && !noteworthy {
        return None;
    }
    *last_group = Some(g);
    let mut s = format!("[{:8.2} s] {who}: {}", t.as_secs_f64(), phase.name());
    if noteworthy {
        s.push_str(&format!("  ({note:?})"));
    }
    Some(s)
}

/// Spawns the logger. It runs until `links.shutdown` and the queue is empty.
pub fn spawn_logger(
    path: PathBuf,
    config_toml: String,
    queue: Arc<ArrayQueue<Telemetry>>,
    links: Arc<Links>,
    mut on_line: Box<dyn FnMut(&str) + Send>,
) -> std::io::Result<JoinHandle<LoggerStats>> {
    let file = std::fs::File::create(&path)?;
    std::thread::Builder::new()
        .name("logger".into())
        .spawn(move || {
            let mut w = BufWriter::new(file);
            let mut st = LoggerStats::default();
            write_frame(&mut w, &LogRecord::Config(config_toml), &mut st);
            let mut last_group = None;
            loop {
                let mut any = false;
                while let Some(t) = queue.pop() {
                    any = true;
                    if let Some(line) = console_line(&t, &mut last_group) {
                        on_line(&line);
                    }
                    write_frame(&mut w, &LogRecord::Telemetry(t), &mut st);
                }
                if !any {
                    if links.shutdown.load(Ordering::Acquire) && queue.is_empty() {
                        break;
                    }
                    let _ = w.flush();
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
            if w.flush().is_err() {
                st.write_errors += 1;
            }
            st
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncated_log_yields_every_complete_record() {
        let mut buf = Vec::new();
        let mut st = LoggerStats::default();
        write_frame(&mut buf, &LogRecord::Config("a = 1".into()), &mut st);
        for i in 0..3 {
            let t = Telemetry::Ugv {
                t: Duration::from_millis(i),
                linear_mps: 0.1,
                angular_radps: 0.0,
                odom_m: i as f64,
            };
            write_frame(&mut buf, &LogRecord::Telemetry(t), &mut st);
        }
        assert_eq!(read_log(&buf).len(), 4);
        let cut = &buf[..buf.len() - 3];
        assert_eq!(read_log(cut).len(), 3);
        let mut bad = buf.clone();
        let k = bad.len() - 6;
        bad[k] ^= 0xff;
        assert_eq!(read_log(&bad).len(), 3, "CRC catches a flipped byte");
    }
}
