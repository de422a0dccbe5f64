//! The optional downstream step of issue 6: after segmentation, a guarded approach to the
//! lowest segmented petiole (IK for stand-off + touch pose, envelope check, slow final move,
//! retreat), recorded in the plant's report.

mod common;

use rt::flightlog::{FlightLogReader, Record};
use rt::mission::phase::Phase;
use rt::telemetry::Telemetry;

#[test]
fn petiole_approach_reaches_the_touch_pose_and_is_reported() {
    // Seed 3: a plant with a petiole segmented above min_height_m at the test camera's 212x120
    // (with the shape petiole rule, seeds 1 and 2 segment none there: the approach reports
    // NoPetiole, which is the documented outcome, not what this test is about).
    let mut cfg = common::test_config(1, 3);
    cfg.mission.petiole_approach.enabled = true;
    let res = common::run_quiet(cfg.clone(), common::out_dir("approach"), None);
    let p = &res.report.plants[0];
    let a = p.approach.as_ref().expect("the approach was attempted");
    eprintln!("{:?} {:?}: {a:?}", p.id, p.status);
    assert!(a.reached, "approach outcome: {}", a.detail);

    let recs = FlightLogReader::read_all(&res.log_path).unwrap().records;
    let t_retreat = recs
        .iter()
        .find_map(|r| match r {
            Record::Telemetry(Telemetry::Phase {
                t,
                phase: Phase::ApproachRetreat,
                ..
            }) => Some(*t),
            _ => None,
        })
        .expect("the retreat phase is logged");
    // The flange when the guarded move had settled (last joint record before the retreat).
    let flange = recs
        .iter()
        .rev()
        .find_map(|r| match r {
            Record::Telemetry(Telemetry::Joint { t, flange, .. }) if *t < t_retreat => {
                Some(*flange)
            }
            _ => None,
        })
        .expect("joint records");
    let d = ((flange[0] - a.target_b_m[0]).powi(2)
        + (flange[1] - a.target_b_m[1]).powi(2)
        + (flange[2] - a.target_b_m[2]).powi(2))
    .sqrt();
    let want = cfg.mission.petiole_approach.touch_distance_m;
    eprintln!("flange to petiole centroid at the touch: {d:.4} m (configured {want} m)");
    assert!(
        (d - want).abs() < 0.005,
        "flange {d:.4} m from the petiole centroid, configured {want} m"
    );
    assert!(res.report.plants[0].phase_ms.contains_key("approach"));
}
