//! Report tests: files produced, JSON fields per issue 6, accuracy, postcard compatibility.

use super::*;
use crate::flightlog::HistogramRecord;
use std::time::Duration;

fn plant(i: u32, truth: bool) -> PlantReport {
    let mut p = PlantReport::new(format!("plant {i}"), i, 10 + i, PlantOutcome::Done);
    p.height_m = Some(0.615 + 0.002 * f64::from(i));
    p.nodes = Some(7);
    p.leaf_count = Some(8);
    p.eta_sp_stage1 = Some(0.7);
    p.eta_sp_final = Some(0.9);
    p.stem_score_before = Some(47.0);
    p.stem_score_after = Some(53.0);
    p.node_organs = [0.061, 0.1234]
        .into_iter()
        .map(|z| planner::plant::segment::NodeOrgans {
            height_m: z,
            petioles: vec![1],
            leaves: vec![1],
        })
        .collect();
    p.stage1 = (0..6)
        .map(|k| HeadOnSample {
            view: k,
            view_h_m: 0.2 * f64::from(k + 1),
            height_m: (0.2 * f64::from(k + 1)).min(0.615),
        })
        .collect();
    p.stem_hist_before = Some(ZHistogram {
        z0_m: 0.0031272,
        bin_m: 0.01,
        counts: (0..60)
            .map(|k| if (28..32).contains(&k) { 1 } else { 9 })
            .collect(),
    });
    p.stem_hist_after = Some(ZHistogram {
        z0_m: 0.0031272,
        bin_m: 0.01,
        counts: vec![9; 60],
    });
    p.occluded_regions.push(RegionReport {
        round: 1,
        z_lo_m: 0.283,
        z_hi_m: 0.323,
        relevant: true,
    });
    p.viewpoints.push(ViewpointReport {
        stage: 2,
        round: Some(1),
        index: 0,
        region_m: Some([0.283, 0.323]),
        camera_p_m: [0.0, -0.4, 0.3],
        blocking_index: Some(3.0),
        points: 1200,
    });
    p.viewpoints.push(ViewpointReport {
        stage: 3,
        round: None,
        index: 0,
        region_m: None,
        camera_p_m: [0.0, -0.1, 0.82],
        blocking_index: None,
        points: 900,
    });
    p.phase_ms.insert("stage1".into(), 85_000.0);
    p.leaves.push(OrganReport {
        centroid_p_m: [0.05, -0.02, 0.3],
        centroid_b_m: None,
        points: 800,
        extent_m: [0.1, 0.08, 0.02],
    });
    if truth {
        p.truth = Some(Truth {
            height_m: 0.62,
            nodes: 7,
            leaf_count: if i == 0 { 8 } else { 9 },
            nodes_seen: Some(if i == 0 { 6 } else { 7 }),
        });
        p.organ_accuracy = Some(0.96);
    }
    p
}

fn ticks() -> TickHistograms {
    let mut h = crate::exec::Histogram::new();
    let mut w = crate::exec::Histogram::new();
    for k in 0..5000u64 {
        h.record(Duration::from_nanos(2_000 + (k * 7919) % 60_000));
        w.record(Duration::from_nanos(3_000 + (k * 104_729) % 20_000));
    }
    TickHistograms {
        rate_hz: 500,
        ticks: 5000,
        overruns: 1,
        skipped: 2,
        lateness: HistogramRecord::from_exec(&h),
        work: HistogramRecord::from_exec(&w),
        work_cpu: HistogramRecord::default(),
        bare_sleep: None,
        bare_sleep_concurrent: None,
    }
}

fn run_report(plants: Vec<PlantReport>) -> RunReport {
    let t = ticks();
    RunReport {
        version: "test".into(),
        hal: "sim".into(),
        clock: "virtual".into(),
        seed: Some(1),
        accuracy: AccuracySummary::compute(&plants, 0.85),
        plants,
        timing: Some(TimingReport::from_histograms(&t)),
        faults: [
            ("watchdog_trips".to_string(), 1u64),
            ("aruco.detect_us_max".to_string(), 9000),
        ]
        .into_iter()
        .collect(),
        ended: "end_of_row".into(),
    }
}

fn is_png(p: &std::path::Path) -> bool {
    std::fs::read(p).is_ok_and(|b| b.len() > 1000 && b.starts_with(&[0x89, b'P', b'N', b'G']))
}

#[test]
fn report_files_and_figures_are_written() {
    let dir = std::env::temp_dir().join(format!("phenobot-report-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = run_report(vec![plant(0, true), plant(1, true)]);
    let files = write_report(&dir, &run, Some(&ticks()), true).unwrap();
    assert!(files.figure_errors.is_empty(), "{:?}", files.figure_errors);
    for name in [
        "report.json",
        "report.md",
        "stage1_heights.png",
        "tick_lateness.png",
        "tick_work.png",
        "stem_hist_plant_0.png",
        "stem_hist_plant_1.png",
    ] {
        assert!(dir.join(name).exists(), "{name} missing");
    }
    for f in &files.figures {
        assert!(is_png(&f.path), "{} is not a PNG", f.path.display());
    }
    let md = std::fs::read_to_string(&files.markdown).unwrap();
    assert!(md.contains("| plant 0 | done | 0.615 (0.620)"), "{md}");
    assert!(md.contains("stem_hist_plant_0.png"));
    assert!(
        md.contains("- node heights in {P} (m): 0.061, 0.123"),
        "{md}"
    );
    assert!(md.contains("| 0/1/1 |"), "views s1/s2/top: {md}");
    // mission faults and a driver's own counters (a gauge here) are listed apart
    let (faults, drivers) = (
        md.find("## Faults").expect("faults"),
        md.find("## Driver counters").expect("driver counters"),
    );
    let (trips, gauge) = (
        md.find("- watchdog_trips: 1").unwrap(),
        md.find("- aruco.detect_us_max: 9000").unwrap(),
    );
    assert!(faults < trips && trips < drivers && drivers < gauge, "{md}");
    assert!(
        md.contains("- overhead view: camera (0.00, -0.10, 0.82) m (900 pts)"),
        "{md}"
    );
    // report.json carries the issue-6 fields
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&files.json).unwrap()).unwrap();
    let p0 = &v["plants"][0];
    for k in [
        "id",
        "status",
        "height_m",
        "nodes",
        "leaf_count",
        "eta_sp_stage1",
        "eta_sp_final",
        "viewpoints",
        "phase_ms",
        "organ_accuracy",
        "truth",
    ] {
        assert!(p0.get(k).is_some(), "plants[0].{k} missing");
    }
    assert_eq!(p0["status"], "done");
    assert_eq!(p0["truth"]["nodes"], 7);
    assert_eq!(p0["phase_ms"]["stage1"], 85000.0);
    if std::env::var_os("PHENOBOT_KEEP_TEST_OUTPUT").is_none() {
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn accuracy_summary_counts_against_truth() {
    let mut plants = vec![plant(0, true), plant(1, true), plant(2, false)];
    plants[1].height_m = Some(0.60);
    plants[1].eta_sp_final = Some(0.8);
    let a = AccuracySummary::compute(&plants, 0.85).unwrap();
    assert_eq!(a.plants_with_truth, 2);
    // errors 5 mm and 20 mm -> median 12.5 mm, max 20 mm
    assert!((a.median_height_error_m.unwrap() - 0.0125).abs() < 1e-9);
    assert!((a.max_height_error_m.unwrap() - 0.020).abs() < 1e-9);
    assert_eq!(a.nodes_exact_frac, Some(1.0));
    // plant 0 saw 6 of its 7 nodes, plant 1 all 7 (and counted them)
    assert_eq!(a.nodes_all_seen_frac, Some(0.5));
    assert_eq!(a.nodes_exact_all_seen_frac, Some(1.0));
    assert_eq!(a.leaf_count_exact_frac, Some(0.5));
    assert_eq!(a.eta_sp_ok_frac, Some(0.5));
    assert!(AccuracySummary::compute(&plants[2..], 0.85).is_none());
}

#[test]
fn plant_report_survives_postcard_in_the_flight_log() {
    let p = plant(3, true);
    let rec = crate::flightlog::Record::Plant(Box::new(p.clone()));
    let bytes = postcard::to_stdvec(&rec).unwrap();
    let back: crate::flightlog::Record = postcard::from_bytes(&bytes).unwrap();
    assert_eq!(back, rec);
}

#[test]
fn figures_fall_back_to_no_text() {
    let dir = std::env::temp_dir().join(format!("phenobot-fig-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("x.png");
    let f = figures::draw_with_fallback(&path, |p, text| {
        if text {
            return Err("no fonts".into());
        }
        let root = plotters::prelude::BitMapBackend::new(p, (64, 64));
        use plotters::prelude::*;
        let root = root.into_drawing_area();
        root.fill(&WHITE).map_err(|e| format!("{e:?}"))?;
        root.present().map_err(|e| format!("{e:?}"))
    })
    .unwrap();
    assert!(!f.text);
    assert!(path.exists());
    let e = figures::draw_with_fallback(&path, |_, _| Err("broken".into())).unwrap_err();
    assert!(e.to_string().contains("broken"));
    let _ = std::fs::remove_dir_all(&dir);
}
