//! The real tomato seedling with manual organ labels (TomatoPGT, `shared/data`, README there):
//! stem / petiole / leaf accuracy of `plant::pipeline::analyze` with plant-size rescaling.
//!
//! Class mapping of the annotation: stem = {0 root, 2 junction, 7 main stem}, petiole = {9},
//! leaf = {3 cotyledon, 6 primordium}; unannotated (-1) points are not scored.

use nalgebra::Point3;
use planner::plant::pipeline::{analyze, analyze_rescaling, AnalyzeConfig};
use planner::plant::scale::{auto_length_scale, ScaleConfig};
use planner::plant::{LABEL_LEAF, LABEL_PETIOLE, LABEL_STEM};
use planner::Cloud;

const DIR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/tomatopgt_tomato_seedling/"
);

/// Minimal reader of the 11-column annotated text format: `x y z r g b class instance ...`.
fn read_annotated(path: &str) -> Option<(Cloud, Vec<i32>)> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut pts = Vec::new();
    let mut rgb = Vec::new();
    let mut class = Vec::new();
    for line in text.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() < 7 {
            continue;
        }
        let x: f32 = f[0].parse().ok()?;
        let y: f32 = f[1].parse().ok()?;
        let z: f32 = f[2].parse().ok()?;
        let c: Vec<u8> = f[3..6]
            .iter()
            .map(|s| s.parse::<f32>().unwrap_or(0.0) as u8)
            .collect();
        pts.push(Point3::new(x, y, z));
        rgb.push([c[0], c[1], c[2]]);
        class.push(f[6].parse().ok()?);
    }
    Some((Cloud::from_points_colors(pts, rgb), class))
}

fn truth_label(class: i32) -> Option<u8> {
    match class {
        0 | 2 | 7 => Some(LABEL_STEM),
        9 => Some(LABEL_PETIOLE),
        3 | 6 => Some(LABEL_LEAF),
        _ => None,
    }
}

/// Per-class recall (stem, petiole, leaf) and overall accuracy over annotated points.
fn score(labels: &[u8], class: &[i32]) -> ([f64; 3], f64) {
    let mut hit = [0usize; 3];
    let mut tot = [0usize; 3];
    for (&l, &c) in labels.iter().zip(class) {
        if let Some(t) = truth_label(c) {
            let k = (t - 1) as usize;
            tot[k] += 1;
            if l == t {
                hit[k] += 1;
            }
        }
    }
    let per = [0, 1, 2].map(|k| hit[k] as f64 / tot[k].max(1) as f64);
    let acc = hit.iter().sum::<usize>() as f64 / tot.iter().sum::<usize>().max(1) as f64;
    (per, acc)
}

#[test]
fn tomato_seedling_organ_accuracy() {
    let mut results = Vec::new();
    let mut rescaled = Vec::new();
    for file in [
        "BFS_05082025_annotated_ext.txt",
        "BFS_05152025_annotated_ext.txt",
    ] {
        let path = format!("{DIR}{file}");
        let Some((cloud, class)) = read_annotated(&path) else {
            println!("SKIP: {path} not found");
            return;
        };
        let (k, h, spacing) = auto_length_scale(&cloud, &ScaleConfig::default());
        for adapt in [false, true] {
            let cfg = AnalyzeConfig {
                length_scale: k,
                adapt_to_stem: adapt,
                ..Default::default()
            };
            let rep = analyze(&cloud, &cfg);
            let (per, acc) = score(&rep.labels, &class);
            println!(
            "{file} adapt {adapt}: D {:?} k {k:.4} (h {h:.4} m, spacing {spacing:?}) eta {:.3} d_adj {:.5} nodes {} leaves {} | stem {:.3} petiole {:.3} leaf {:.3} overall {acc:.3}",
            rep.stem_diameter_m,
            rep.stem.eta_sp,
            rep.stem.d_adj_m,
            rep.nodes,
            rep.leaves.len(),
            per[0],
            per[1],
            per[2]
        );
            results.push((file, adapt, per, acc));
        }
        // As `phenotool analyze` (default `--rescale 1.5,2`): retried at larger scales while no
        // stem is accepted (05-08 has none at k).
        let base = AnalyzeConfig {
            length_scale: k,
            ..Default::default()
        };
        let rep = analyze_rescaling(&cloud, &base, &[1.5, 2.0]);
        let (per, acc) = score(&rep.labels, &class);
        println!(
            "{file} rescaling {:?}: eta {:.3} accepted {} nodes {} leaves {} | stem {:.3} petiole {:.3} leaf {:.3} overall {acc:.3}",
            rep.length_scales_tried,
            rep.stem.eta_sp,
            rep.stem.accepted,
            rep.nodes,
            rep.leaves.len(),
            per[0],
            per[1],
            per[2]
        );
        rescaled.push((file, rep.stem.accepted, per, acc));
    }
    // Measured 2026-12-13: 05-08 accepted at 2 k, stem 0.806 petiole 0 leaf 0.914 overall
    // 0.874 (stem up from 0.542, leaf down from 1.000); 05-15 accepted at k (as above).
    for (file, accepted, per, acc) in &rescaled {
        assert!(*accepted, "{file}: no stem accepted");
        assert!(*acc >= 0.85, "{file}: overall {acc}");
        assert!(per[0] >= 0.65, "{file}: stem {}", per[0]);
        assert!(per[2] >= 0.88, "{file}: leaf {}", per[2]);
    }
    // Floors a little below what was measured on this data (2026-12-13, thesis parameters
    // rescaled by plant height, adapt_to_stem off): 05-08 overall 0.883 (stem 0.544, petiole 0,
    // leaf 1.000); 05-15 overall 0.809 (stem 0.751, petiole 0.413, leaf 0.837).
    // Issue 6 defaults (shape petiole rule, sheet-avoiding SEA, fruit voting): 05-08 overall
    // 0.882 (stem 0.542, leaf 1.000); 05-15 overall 0.904 (stem 0.691, petiole 0, leaf 0.988):
    // overall up, the 05-15 stem floor lowered from 0.70 to 0.65. Cause of the stem drop
    // (ablation, 2026-12-13): the sheet-avoiding SEA (`sea.shape_radius_m`) alone; with it off
    // 05-15 gives eta_sp 0.951 at d_adj 1.5 mm and stem 0.751 again (overall 0.906); with it on
    // the chains stop lower (points near the top are sheet-like at the rescaled 0.5 mm shape
    // radius; where exactly was not traced), eta_sp 0.894 is already accepted at d_adj 0.9 mm,
    // and the top stretch of the stem is lost. Root-axis start points, the axis gate, the petiole rule and
    // fruit voting change nothing on either scan.
    for (file, adapt, per, acc) in &results {
        if *adapt {
            continue;
        }
        let (floor_acc, floor_stem, floor_leaf) = if file.contains("0508") {
            (0.86, 0.50, 0.95)
        } else {
            (0.78, 0.65, 0.80)
        };
        assert!(*acc >= floor_acc, "{file}: overall {acc}");
        assert!(per[0] >= floor_stem, "{file}: stem {}", per[0]);
        assert!(per[2] >= floor_leaf, "{file}: leaf {}", per[2]);
    }
}
