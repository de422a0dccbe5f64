//! Plant filter (§3.6) and Stage-1 helpers on a synthetic plant with clutter.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use planner::plant::filter::{plant_filter, plant_filter_into, PlantFilterConfig};
use planner::plant::{plant_height_m, LABEL_OTHER};
use planner::synth::{SynthPlant, SynthPlantParams};
use planner::{Channels, Cloud};

fn cluttered() -> SynthPlant {
    SynthPlant::generate(
        &SynthPlantParams {
            points: 30_000,
            clutter_points: 3000,
            ..Default::default()
        },
        3,
    )
}

#[test]
fn filter_removes_clutter_from_a_camera_frame_cloud() {
    let p = cluttered();
    // Express the plant-frame cloud in a camera frame {C}: T_P_C maps it back.
    let t_p_c = Isometry3::from_parts(
        Translation3::new(0.0, -0.4, 0.3),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -1.9),
    );
    let mut in_c = p.cloud.clone();
    in_c.transform(&t_p_c.inverse());
    let (out, stats) = plant_filter(&in_c, &t_p_c, &PlantFilterConfig::default());
    assert!(stats.hsv_applied);
    let labels = out.labels().unwrap();
    let clutter_left = labels.iter().filter(|&&l| l == LABEL_OTHER).count();
    // Plant points inside the default ROI (x, y in +-0.2 m; outer leaf tips reach 0.22 m).
    let roi = planner::plant::BoxRoi::default();
    let inside = |q: &nalgebra::Point3<f32>| {
        roi.contains(&nalgebra::Point3::new(q.x as f64, q.y as f64, q.z as f64))
    };
    let plant_in = p
        .cloud
        .points()
        .iter()
        .zip(p.cloud.labels().unwrap())
        .filter(|(q, &l)| l != LABEL_OTHER && inside(q))
        .count();
    let plant_out = labels.len() - clutter_left;
    println!("{stats:?}: clutter left {clutter_left}, plant kept {plant_out}/{plant_in}");
    assert_eq!(clutter_left, 0, "red/white clutter removed by HSV");
    assert!(plant_out as f64 >= 0.98 * plant_in as f64);
    // Output in {P}: the height is the plant's.
    assert!((plant_height_m(&out).unwrap() - p.truth.height_m).abs() < 0.01);

    // Without colour: HSV skipped, the ROI and ECE still apply; the bounded variant matches.
    let mut xyz = in_c.clone();
    xyz.set_color_channel(false);
    let mut bounded = Cloud::bounded(
        40_000,
        Channels {
            color: false,
            label: true,
            instance: true,
        },
    );
    let s2 = plant_filter_into(&xyz, &t_p_c, &PlantFilterConfig::default(), &mut bounded);
    assert!(!s2.hsv_applied);
    assert_eq!(bounded.limit(), Some(40_000));
    let (growable, _) = plant_filter(&xyz, &t_p_c, &PlantFilterConfig::default());
    assert_eq!(bounded.points(), growable.points());
    // Clutter outside the +-0.2 m box is gone; clutter inside may stay (no colour to tell).
    assert!(bounded
        .points()
        .iter()
        .all(|q| q.x.abs() <= 0.2001 && q.y.abs() <= 0.2001 && q.z >= -1e-4));
    assert!(bounded.len() < xyz.len());
}

#[test]
fn ece_noise_removal_drops_small_clusters_only() {
    let p = SynthPlant::generate(
        &SynthPlantParams {
            points: 20_000,
            color: false,
            ..Default::default()
        },
        4,
    );
    let mut c = p.cloud.clone();
    // 30 isolated noise points, far apart.
    for i in 0..30 {
        c.push(nalgebra::Point3::new(
            0.15,
            -0.15 + 0.01 * i as f32 * 1.5,
            1.2,
        ))
        .unwrap();
    }
    let cfg = PlantFilterConfig {
        hsv: None,
        ..Default::default()
    };
    let (out, s) = plant_filter(&c, &Isometry3::identity(), &cfg);
    let roi = planner::plant::BoxRoi::default();
    let in_roi = c
        .points()
        .iter()
        .filter(|q| roi.contains(&nalgebra::Point3::new(q.x as f64, q.y as f64, q.z as f64)))
        .count();
    assert_eq!(s.after_predicates, in_roi, "only the ROI applies");
    assert!(out.points().iter().all(|q| q.z < 1.0), "noise removed");
    assert!(
        out.len() as f64 > 0.99 * (in_roi - 30) as f64,
        "{} of {} plant points in the ROI",
        out.len(),
        in_roi - 30
    );
    // Voxelised ECE (speed option): same noise removal, within 1% of the exact point count.
    let cfg_v = PlantFilterConfig {
        hsv: None,
        ece_voxel_m: 0.003,
        ..Default::default()
    };
    let (out_v, _) = plant_filter(&c, &Isometry3::identity(), &cfg_v);
    assert!(out_v.points().iter().all(|q| q.z < 1.0));
    let diff = (out_v.len() as f64 - out.len() as f64).abs();
    assert!(
        diff <= 0.01 * out.len() as f64,
        "{} vs {}",
        out_v.len(),
        out.len()
    );
}
