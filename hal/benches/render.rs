//! Criterion benchmark: one simulated D435 frame (848x480) of a 1.5 m plant, head-on, one core
//! (issue 5 target: < 30 ms).

use criterion::{criterion_group, criterion_main, Criterion};
use hal::sim::{view_pose, CameraMount, SimConfig, SimDepthCamera, SimShared, SimWorld, View};
use nalgebra::Point3;
use std::sync::Arc;

fn bench_render(c: &mut Criterion) {
    let mut cfg = SimConfig::default();
    cfg.plant.fixed_height_m = Some(1.5);
    let world = Arc::new(SimWorld::new(&cfg.world, &cfg.plant, 7));
    let shared = Arc::new(SimShared::new([0.0; 6], cfg.ugv.start_xy_yaw));
    let mut cam = SimDepthCamera::new(
        world.clone(),
        shared,
        CameraMount::from_config(&cfg),
        &cfg.camera,
        7,
    );
    let n = cam.max_points();
    let mut pts = vec![Point3::origin(); n];
    let mut cols = vec![[0u8; 3]; n];
    for (name, view) in [("head_on", View::HeadOn), ("side", View::Side)] {
        let pose = view_pose(&world, 3, view).expect("plant 3");
        c.bench_function(&format!("render_848x480_1.5m_{name}"), |b| {
            b.iter(|| cam.render_from(&pose, &mut pts, &mut cols).expect("render"))
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench_render
}
criterion_main!(benches);
