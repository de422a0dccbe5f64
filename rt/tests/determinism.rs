//! Determinism (issue 6): the same seed on the virtual clock gives byte-identical flight logs.

mod common;

#[test]
fn same_seed_virtual_clock_gives_byte_identical_flight_logs() {
    let a = common::run_quiet(common::test_config(2, 11), common::out_dir("det-a"), None);
    let b = common::run_quiet(common::test_config(2, 11), common::out_dir("det-b"), None);
    let la = std::fs::read(&a.log_path).unwrap();
    let lb = std::fs::read(&b.log_path).unwrap();
    assert!(la.len() > 10_000, "log has content: {} bytes", la.len());
    let all = rt::flightlog::FlightLogReader::read_all(&a.log_path).unwrap();
    assert!(all.errors.is_empty(), "read errors {:?}", all.errors);
    assert_eq!(
        all.records.len() as u64,
        a.log.records,
        "every record reads back"
    );
    assert!(matches!(
        all.records[0],
        rt::flightlog::Record::EffectiveConfig(_)
    ));
    let plants = all
        .records
        .iter()
        .filter(|r| matches!(r, rt::flightlog::Record::Plant(_)))
        .count();
    assert_eq!(plants, a.records.len(), "one Plant record per plant");
    assert!(matches!(
        all.records.last(),
        Some(rt::flightlog::Record::Summary(_))
    ));
    assert!(
        la == lb,
        "flight logs differ ({} vs {} bytes)",
        la.len(),
        lb.len()
    );
    // A different seed gives a different log (the check above is not vacuous).
    let c = common::run_quiet(common::test_config(2, 12), common::out_dir("det-c"), None);
    let lc = std::fs::read(&c.log_path).unwrap();
    assert!(la != lc, "a different seed must change the log");
}

#[test]
fn replay_reproduces_the_report() {
    let dir = common::out_dir("replay");
    let a = common::run_quiet(common::test_config(2, 5), dir.clone(), None);
    let out = rt::replay::replay(&a.log_path, &dir.join("replay"), true).expect("replay");
    assert_eq!(
        out.logged.plants, a.report.plants,
        "the log holds every plant report"
    );
    assert_eq!(
        out.rerun,
        Some((a.report.plants.len(), a.report.plants.len()))
    );
    assert!(out.mismatches.is_empty(), "{:?}", out.mismatches);
    let rebuilt: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("replay/report.json")).unwrap()).unwrap();
    let original: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("report.json")).unwrap()).unwrap();
    assert_eq!(rebuilt["plants"], original["plants"]);
    assert_eq!(rebuilt["accuracy"], original["accuracy"]);
}
