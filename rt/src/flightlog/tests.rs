//! Flight-log tests: round trip, truncation at every byte, corruption, crash, ordering.

use super::frame::{encode_frame, MAGIC};
use super::*;
use crate::telemetry::Telemetry;
use crossbeam::queue::ArrayQueue;
use std::sync::Arc;
use std::time::Duration;

fn joint(i: u64) -> Telemetry {
    Telemetry::Joint {
        t: Duration::from_millis(i),
        q_rad: [i as f64 * 0.01, -0.5, 1.0, -1.2, 1.57, 0.0],
        flange: [0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0],
        moving: i % 2 == 0,
    }
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("phenobot-fl-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join("flight.log")
}

fn sample_records() -> Vec<Record> {
    let mut v = vec![Record::EffectiveConfig("hal = \"sim\"\n".into())];
    for i in 0..5 {
        v.push(Record::Telemetry(joint(i)));
    }
    v.push(Record::Text(TextRecord {
        t: Duration::from_millis(3),
        level: Level::Warn,
        source: "setup".into(),
        text: "SCHED_FIFO refused (EPERM)".into(),
    }));
    v.push(Record::Summary(RunSummary {
        plants: 2,
        ended: "end_of_row".into(),
        faults: vec![("watchdog_trips".into(), 1)],
        ..Default::default()
    }));
    v
}

/// Encodes records the way the writer does; returns the bytes and each record's end offset.
fn encode_all(recs: &[Record]) -> (Vec<u8>, Vec<usize>) {
    let mut buf = MAGIC.to_vec();
    let mut ends = Vec::new();
    for r in recs {
        encode_frame(&postcard::to_stdvec(r).unwrap(), &mut buf);
        ends.push(buf.len());
    }
    (buf, ends)
}

#[test]
fn writer_round_trip_keeps_config_first_and_all_records() {
    let p = tmp("rt");
    let q = Arc::new(ArrayQueue::new(64));
    let log = FlightLogger::spawn(&p, q.clone(), FlightLogOptions::default()).unwrap();
    log.log(Record::EffectiveConfig("x = 1".into()));
    // give the logger the config before the first telemetry
    while log.records_written() < 1 {
        std::thread::sleep(Duration::from_millis(1));
    }
    for i in 0..200 {
        while q.push(joint(i)).is_err() {
            std::thread::yield_now();
        }
    }
    let st = log.finish().unwrap();
    assert_eq!(st.records, 201);
    assert_eq!(st.telemetry, 200);
    let all = FlightLogReader::read_all(&p).unwrap();
    assert!(all.errors.is_empty(), "{:?}", all.errors);
    assert_eq!(all.records[0], Record::EffectiveConfig("x = 1".into()));
    for (i, r) in all.records[1..].iter().enumerate() {
        assert_eq!(*r, Record::Telemetry(joint(i as u64)));
    }
}

#[test]
fn truncation_at_every_byte_yields_exactly_the_complete_prefix() {
    let recs = sample_records();
    let (buf, ends) = encode_all(&recs);
    for cut in 0..=buf.len() {
        let complete = ends.iter().filter(|e| **e <= cut).count();
        let bytes = buf[..cut].to_vec();
        let rd = FlightLogReader::from_bytes(bytes).unwrap();
        let mut ok = Vec::new();
        let mut errs = Vec::new();
        for item in rd {
            match item {
                Ok(r) => ok.push(r),
                Err(e) => errs.push(e),
            }
        }
        assert_eq!(ok, recs[..complete], "cut at {cut}");
        let at_boundary = cut == MAGIC.len() || ends.contains(&cut) || cut == 0;
        if at_boundary {
            assert!(errs.is_empty(), "cut at {cut}: {errs:?}");
        } else {
            assert_eq!(errs.len(), 1, "cut at {cut}: {errs:?}");
            assert!(
                matches!(errs[0], LogError::Truncated { .. }),
                "cut at {cut}: {errs:?}"
            );
        }
    }
}

#[test]
fn corrupted_middle_record_is_detected_and_the_rest_recovered() {
    let recs = sample_records();
    let (buf, ends) = encode_all(&recs);
    // flip one payload byte of record 3 (index 3 spans ends[2]..ends[3])
    for off in [ends[2] + 1, ends[2] + 4, ends[2] + 12, ends[3] - 1] {
        let mut b = buf.clone();
        b[off] ^= 0x40;
        let items: Vec<_> = FlightLogReader::from_bytes(b).unwrap().collect();
        let ok: Vec<Record> = items
            .iter()
            .filter_map(|i| i.as_ref().ok().cloned())
            .collect();
        let corrupt = items
            .iter()
            .filter(|i| matches!(i, Err(LogError::Corrupt { .. })))
            .count();
        assert_eq!(corrupt, 1, "offset {off}: {items:?}");
        let mut expect = recs.clone();
        expect.remove(3);
        assert_eq!(ok, expect, "offset {off}");
    }
}

#[test]
fn garbage_is_not_a_log_and_random_bytes_never_panic() {
    assert!(matches!(
        FlightLogReader::from_bytes(b"hello world".to_vec()),
        Err(LogError::BadMagic)
    ));
    // deterministic pseudo-random tails after a valid header
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    for len in [0usize, 1, 9, 10, 11, 100, 1000, 5000] {
        let mut b = MAGIC.to_vec();
        for _ in 0..len {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            b.push(x as u8);
        }
        let items: Vec<_> = FlightLogReader::from_bytes(b).unwrap().collect();
        assert!(items.len() <= len + 1);
    }
}

#[test]
fn log_at_records_are_placed_by_mission_time() {
    let p = tmp("order");
    let q = Arc::new(ArrayQueue::new(256));
    let log = FlightLogger::spawn(&p, q.clone(), FlightLogOptions::default()).unwrap();
    let h = log.handle();
    // a record for t = 5 ms sent before the telemetry for 0..10 ms is pushed
    h.log_at(
        Duration::from_millis(5),
        Record::Text(TextRecord {
            t: Duration::from_millis(5),
            level: Level::Info,
            source: "planner".into(),
            text: "result".into(),
        }),
    );
    std::thread::sleep(Duration::from_millis(5));
    for i in 0..10 {
        q.push(joint(i)).unwrap();
    }
    log.finish().unwrap();
    let recs = FlightLogReader::read_all(&p).unwrap().records;
    let pos = recs
        .iter()
        .position(|r| matches!(r, Record::Text(_)))
        .unwrap();
    // telemetry 0..=4 (t < 5) first, then the record, then t = 5 ..
    assert_eq!(pos, 5, "{recs:?}");
    assert_eq!(recs[pos + 1], Record::Telemetry(joint(5)));
    assert_eq!(recs.len(), 11);
}

#[test]
fn histogram_record_percentiles_match_the_executor_histogram() {
    let mut h = crate::exec::Histogram::new();
    for us in 1..=1000u64 {
        h.record(Duration::from_micros(us));
    }
    let r = HistogramRecord::from_exec(&h);
    for p in [0.5, 0.99, 0.999, 1.0] {
        assert_eq!(r.percentile_ns(p), h.percentile_ns(p), "p = {p}");
    }
    assert_eq!(r.n, 1000);
    assert_eq!(r.max_ns, 1_000_000);
    // 500 us .. 1000 us inclusive: buckets with lower edge >= 500 us hold 501 samples
    assert_eq!(r.count_at_least_ns(500_000), 501);
    let back: HistogramRecord = postcard::from_bytes(&postcard::to_stdvec(&r).unwrap()).unwrap();
    assert_eq!(back, r);
}

/// Child half of the crash test: only runs when the parent sets the env var.
#[test]
#[ignore]
fn crash_child() {
    let Ok(path) = std::env::var("PHENOBOT_FLIGHTLOG_CRASH_CHILD") else {
        return;
    };
    let q = Arc::new(ArrayQueue::new(4096));
    let log = FlightLogger::spawn(&path, q.clone(), FlightLogOptions::default()).unwrap();
    log.log(Record::EffectiveConfig("crash = true".into()));
    for i in 0..100 {
        q.push(joint(i)).unwrap();
    }
    // wait until these reached the OS, then keep logging and die mid-stream
    while log.records_written() < 101 {
        std::thread::sleep(Duration::from_millis(1));
    }
    for i in 100..3000 {
        let _ = q.push(joint(i));
    }
    std::process::abort();
}

/// A killed process keeps every record the logger had handed to the OS.
#[test]
fn records_survive_a_killed_writer_process() {
    let p = tmp("crash");
    let exe = std::env::current_exe().unwrap();
    let st = std::process::Command::new(exe)
        .args([
            "--exact",
            "flightlog::tests::crash_child",
            "--ignored",
            "--nocapture",
        ])
        .env("PHENOBOT_FLIGHTLOG_CRASH_CHILD", &p)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(!st.success(), "the child must die by abort");
    let all = FlightLogReader::read_all(&p).unwrap();
    assert!(
        all.errors
            .iter()
            .all(|e| matches!(e, LogError::Truncated { .. })),
        "{:?}",
        all.errors
    );
    assert!(
        all.records.len() >= 101,
        "only {} records",
        all.records.len()
    );
    assert_eq!(
        all.records[0],
        Record::EffectiveConfig("crash = true".into())
    );
    for (i, r) in all.records[1..].iter().enumerate() {
        assert_eq!(*r, Record::Telemetry(joint(i as u64)));
    }
}
