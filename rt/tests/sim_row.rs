//! A small simulated row against ground truth (issue 6 accuracy criteria). The figures are
//! printed; the asserts are the levels this build actually reaches (see the issue note):
//! every plant phenotyped, median height error <= 10 mm.

mod common;

use rt::queues::PlantStatus;

#[test]
fn small_simulated_row_phenotypes_every_plant() {
    let cfg = common::test_config(3, 3);
    let dir = common::out_dir("row");
    let res = common::run_quiet(cfg.clone(), dir.clone(), None);
    eprintln!(
        "{}",
        rt::console::summary_line(&res.report, &res.files.json)
    );
    let acc = res
        .report
        .accuracy
        .clone()
        .expect("simulated plants have truth");
    eprintln!("{acc:#?}");
    for r in &res.records {
        eprintln!(
            "plant {} {:?} h={:?} nodes={:?} leaves={:?} eta {:?}->{:?} views {}/{} acc {:?}",
            r.plant,
            r.status,
            r.height_m,
            r.nodes,
            r.leaf_count,
            r.eta_sp_stage1,
            r.eta_sp_final,
            r.stage1_views,
            r.stage2_views,
            r.organ_accuracy
        );
    }
    // Seed 3, 3 plants: plant 0's board is hidden from the sweep at the first stop (two
    // re-localizations, averaged from the sweep pose), plant 2's board is never seen from the
    // travel pose (found by a search stop). No plant is lost.
    assert_eq!(res.records.len(), 3, "every registered plant reported");
    assert!(
        res.records.iter().all(|r| r.status == PlantStatus::Done),
        "statuses {:?}",
        res.records.iter().map(|r| r.status).collect::<Vec<_>>()
    );
    assert!(dir.join("report.json").exists());
    assert!(
        res.files.figure_errors.is_empty(),
        "{:?}",
        res.files.figure_errors
    );
    assert!(dir.join("report.md").exists());
    assert!(dir.join("stage1_heights.png").exists());
    let med = acc.median_height_error_m.expect("heights measured");
    assert!(med <= 0.01, "median height error {med} m");
}
