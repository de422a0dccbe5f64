//! Determinism (issue 6): the same seed on the virtual clock gives byte-identical flight logs.

mod common;

#[test]
fn same_seed_virtual_clock_gives_byte_identical_flight_logs() {
    let a = common::run_quiet(common::test_config(2, 11), common::out_dir("det-a"), None);
    let b = common::run_quiet(common::test_config(2, 11), common::out_dir("det-b"), None);
    let la = std::fs::read(&a.log_path).unwrap();
    let lb = std::fs::read(&b.log_path).unwrap();
    assert!(la.len() > 10_000, "log has content: {} bytes", la.len());
    let recs = rt::logger::read_log(&la);
    assert_eq!(recs.len() as u64, a.log.records, "every record reads back");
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
