//! `phenotool analyze` behaviour on laser scans from another lab (PRBonn 4D plant registration,
//! `shared/data`, README there: tomato, millimetres, z up, no colour, no per-point labels): with
//! the automatic plant-size scale and its retry ([`analyze_rescaling`], not in the thesis) a stem
//! is accepted on every tomato day, and on the days whose skeleton (`*.graph.txt`, the authors'
//! pipeline, organ 0 = main stem) names the stem, the points labelled stem lie on that skeleton
//! stem and cover its height (ALGORITHMS.md §3.8, §3.9, §3.12). Skips when the data is absent.

use nalgebra::{Point3, Vector3};
use planner::io::read_cloud_file;
use planner::plant::pipeline::{analyze, analyze_rescaling, AnalyzeConfig};
use planner::plant::scale::{auto_length_scale, ScaleConfig};
use planner::plant::LABEL_STEM;

const DIR: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../shared/data/prbonn_4d_plant_registration/"
);

/// Stem segments of a `*.graph.txt` skeleton (edges between two organ-0 vertices), in mm.
fn skeleton_stem(path: &str) -> Option<Vec<[Point3<f64>; 2]>> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut v = Vec::new();
    let mut seg = Vec::new();
    for line in text.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        match f.first() {
            Some(&"v") if f.len() >= 5 => {
                let c: Vec<f64> = f[1..5]
                    .iter()
                    .map(|s| s.parse().unwrap_or(f64::NAN))
                    .collect();
                v.push((Point3::new(c[0], c[1], c[2]), c[3] == 0.0));
            }
            Some(&"e") if f.len() >= 3 => {
                let (a, b): (usize, usize) = (f[1].parse().ok()?, f[2].parse().ok()?);
                seg.push((a, b));
            }
            _ => {}
        }
    }
    let stem: Vec<[Point3<f64>; 2]> = seg
        .into_iter()
        .filter(|&(a, b)| a < v.len() && b < v.len() && v[a].1 && v[b].1)
        .map(|(a, b)| [v[a].0, v[b].0])
        .collect();
    (!stem.is_empty()).then_some(stem)
}

fn dist_to_segment(p: &Point3<f64>, [a, b]: &[Point3<f64>; 2]) -> f64 {
    let ab: Vector3<f64> = b - a;
    let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
    (p - (a + ab * t)).norm()
}

#[test]
fn a_stem_is_accepted_on_every_tomato_day_and_lies_on_the_skeleton_stem() {
    let mut ran = 0;
    for (file, graph) in [
        ("tomato_03-05.xyz", None),
        ("tomato_03-06.xyz", None),
        ("tomato_03-08.ply", Some("tomato_03-08.graph.txt")),
        ("tomato_03-10.ply", Some("tomato_03-10.graph.txt")),
    ] {
        let Ok(mut cloud) = read_cloud_file(format!("{DIR}{file}")) else {
            println!("SKIP: {file} not readable");
            continue;
        };
        ran += 1;
        // As `phenotool analyze --units mm`: metres, lowest point at z = 0.
        for p in cloud.points_mut() {
            *p *= 0.001;
        }
        let z_min = cloud.bounds().unwrap().0.z;
        for p in cloud.points_mut() {
            p.z -= z_min;
        }
        let (k, h, _) = auto_length_scale(&cloud, &ScaleConfig::default());
        let base = AnalyzeConfig {
            length_scale: k,
            ..Default::default()
        };
        let plain = analyze(&cloud, &base);
        let rep = analyze_rescaling(&cloud, &base, &[1.5, 2.0]);
        let stem: Vec<Point3<f64>> = cloud
            .points()
            .iter()
            .zip(&rep.labels)
            .filter(|(_, &l)| l == LABEL_STEM)
            .map(|(p, _)| Point3::new(p.x as f64, p.y as f64, (p.z + z_min) as f64) * 1e3)
            .collect();
        let mut line = format!(
            "{file}: h {h:.4} m, k {k:.4} -> {:?}: eta {:.3} accepted {} (at k alone: eta {:.3} accepted {}), stem points {}, nodes {}, leaves {}",
            rep.length_scales_tried,
            rep.stem.eta_sp,
            rep.stem.accepted,
            plain.stem.eta_sp,
            plain.stem.accepted,
            stem.len(),
            rep.nodes,
            rep.leaves.len()
        );
        assert!(rep.stem.accepted, "{line}");
        if let Some(g) = graph {
            let skel = skeleton_stem(&format!("{DIR}{g}")).expect("skeleton stem");
            let on = stem
                .iter()
                .filter(|p| {
                    skel.iter()
                        .map(|s| dist_to_segment(p, s))
                        .fold(f64::INFINITY, f64::min)
                        <= 3.0
                })
                .count() as f64
                / stem.len().max(1) as f64;
            let (s_lo, s_hi) = skel
                .iter()
                .flatten()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                    (a.min(p.z), b.max(p.z))
                });
            let (p_lo, p_hi) = stem
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
                    (a.min(p.z), b.max(p.z))
                });
            let cover = (p_hi.min(s_hi) - p_lo.max(s_lo)).max(0.0) / (s_hi - s_lo);
            line += &format!(", stem points within 3 mm of the skeleton stem {on:.3}, skeleton stem height covered {cover:.3}");
            // Measured 2026-12-13: 03-08 0.772 within 3 mm (0.695 within 2, 0.932 within 5),
            // height covered 1.000; 03-10 0.835 (0.721, 0.997), covered 0.847 (the SEA stem
            // starts 2.6 mm above the skeleton's lowest vertex and runs ~4 mm above its top
            // into the apex). The skeleton has 5 stem vertices: a reference, not hand truth.
            assert!(on >= 0.75, "{line}");
            assert!(cover >= 0.8, "{line}");
        }
        println!("{line}");
    }
    println!("{ran} scans");
}
