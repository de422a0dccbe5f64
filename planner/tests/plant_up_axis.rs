//! `--up auto`: the up-axis heuristic on real scans (`shared/data`), in their own frame (z up) and
//! with the axes permuted / flipped. Skips when the data is absent.

use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use planner::io::read_cloud_file;
use planner::plant::scale::{estimate_up_axis, up_rotation};
use planner::Cloud;

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data/");

/// `cloud` (z up) turned so that its up lies on the signed axis `(axis, negative)`; and that up.
fn oriented(cloud: &Cloud, axis: usize, negative: bool) -> (Cloud, Vector3<f64>) {
    let to_axis = up_rotation(axis, negative).inverse();
    let mut c = cloud.clone();
    c.transform(&Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_rotation_matrix(&to_axis),
    ));
    (c, to_axis * Vector3::z())
}

#[test]
fn up_axis_is_recovered_on_real_scans() {
    let files = [
        "tomatopgt_tomato_seedling/BFS_05082025_annotated_ext.txt",
        "tomatopgt_tomato_seedling/BFS_05152025_annotated_ext.txt",
        "prbonn_4d_plant_registration/tomato_03-05.xyz",
        "prbonn_4d_plant_registration/maize_03-13.ply",
    ];
    let mut total = 0;
    let mut ok = 0;
    for f in files {
        let path = format!("{DATA}{f}");
        let Ok(cloud) = read_cloud_file(&path) else {
            println!("SKIP: {path} not readable");
            continue;
        };
        // Put the true up (+z) on each signed axis in turn; the estimate must undo it.
        for axis in 0..3 {
            for negative in [false, true] {
                let (c, want) = oriented(&cloud, axis, negative);
                let est = estimate_up_axis(&c, 0.1)[0];
                let got = up_rotation(est.axis, est.negative).inverse() * Vector3::z();
                total += 1;
                if (got - want).norm() < 1e-9 {
                    ok += 1;
                } else {
                    println!("{f}: true up {want:?}, estimated {got:?}");
                }
            }
        }
    }
    println!("up axis recovered in {ok}/{total} cases");
    let _ = Rotation3::<f64>::identity();
    if total > 0 {
        assert!(ok as f64 >= 0.75 * total as f64, "{ok}/{total}");
    }
}

/// `phenotool analyze --up auto` ([`analyze_upright`]): the three best heuristic axes are
/// analysed in turn and the first with an accepted stem wins. On both seedlings, in all six
/// orientations, that is the true up (the heuristic alone misses 05-08 in 6 of 6).
#[test]
fn up_axis_with_the_stem_check_on_the_seedlings() {
    use planner::plant::pipeline::{analyze_upright, AnalyzeConfig};
    for f in [
        "tomatopgt_tomato_seedling/BFS_05082025_annotated_ext.txt",
        "tomatopgt_tomato_seedling/BFS_05152025_annotated_ext.txt",
    ] {
        let path = format!("{DATA}{f}");
        let Ok(cloud) = read_cloud_file(&path) else {
            println!("SKIP: {path} not readable");
            continue;
        };
        let (mut ok, mut heuristic_ok) = (0, 0);
        for axis in 0..3 {
            for negative in [false, true] {
                let (c, want) = oriented(&cloud, axis, negative);
                let cands: Vec<(usize, bool)> = estimate_up_axis(&c, 0.1)
                    .iter()
                    .take(3)
                    .map(|s| (s.axis, s.negative))
                    .collect();
                let (up, rep, tried) =
                    analyze_upright(&c, &cands, &AnalyzeConfig::default(), None, &[1.5, 2.0])
                        .unwrap();
                let dir = |(a, n): (usize, bool)| up_rotation(a, n).inverse() * Vector3::z();
                heuristic_ok += usize::from((dir(cands[0]) - want).norm() < 1e-9);
                let hit = (dir((up.axis, up.negative)) - want).norm() < 1e-9;
                ok += usize::from(hit);
                println!(
                    "{f}: true up {:?}, chosen {}{} after {tried} ({}), eta {:.3}",
                    want.map(|v| v.round()),
                    if up.negative { "-" } else { "+" },
                    ["x", "y", "z"][up.axis],
                    if hit { "right" } else { "WRONG" },
                    rep.stem.eta_sp
                );
            }
        }
        println!("{f}: {ok}/6 with the stem check, {heuristic_ok}/6 heuristic alone");
        assert_eq!(ok, 6, "{f}");
    }
}
