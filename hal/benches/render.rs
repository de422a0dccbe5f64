//! Criterion benchmark: one simulated D435 frame (848x480) of a 1.5 m plant, head-on, one core
//! (issue 5 target: < 30 ms).
//!
//! Before criterion runs, each view is also rendered 40 times (`RENDER_LOOP_FRAMES`) in a plain loop that prints the
//! wall time and the CPU time of this thread per frame (Linux `/proc/thread-self/schedstat`):
//! on a shared, loaded machine the CPU time is the figure that does not include waiting for a
//! core. In the same loop a baseline — a plain per-pixel closest-hit BVH ray cast of the same
//! scene and pose — is timed, so the ratio is a figure that a loaded machine does not distort;
//! each view prints one JSON line.

use criterion::{criterion_group, criterion_main, Criterion};
use hal::sim::{view_pose, CameraMount, SimConfig, SimDepthCamera, SimShared, SimWorld, View};
use nalgebra::Point3;
use std::sync::Arc;
use std::time::Instant;

/// Nanoseconds this thread has run on a CPU (None where schedstat is unavailable).
fn thread_cpu_ns() -> Option<u64> {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// FNV-1a over bytes.
fn fnv(h: &mut u64, bytes: &[u8]) {
    for &b in bytes {
        *h ^= b as u64;
        *h = h.wrapping_mul(0x0100_0000_01b3);
    }
}

/// `RENDER_HASH=1`: prints a hash of 63 frames (3 seeds x up to 7 plants x 3 views: points,
/// colours, truth, depth image) to prove that optimisations keep the output bit-identical.
fn hash_frames() {
    let mut all = 0xcbf2_9ce4_8422_2325u64;
    let mut n_frames = 0;
    for seed in [1u64, 7, 42] {
        let mut cfg = SimConfig::default();
        cfg.plant.fixed_height_m = Some(1.5);
        let world = Arc::new(SimWorld::new(&cfg.world, &cfg.plant, seed));
        let shared = Arc::new(SimShared::new([0.0; 6], cfg.ugv.start_xy_yaw));
        let mut cam = SimDepthCamera::new(
            world.clone(),
            shared,
            CameraMount::from_config(&cfg),
            &cfg.camera,
            seed,
        );
        let n = cam.max_points();
        let mut pts = vec![Point3::origin(); n];
        let mut cols = vec![[0u8; 3]; n];
        for plant in 0..world.plants().len().min(7) {
            for view in [View::HeadOn, View::Side, View::Top] {
                let pose = view_pose(&world, plant, view).expect("plant");
                let k = cam.render_from(&pose, &mut pts, &mut cols).expect("render");
                let mut h = 0xcbf2_9ce4_8422_2325u64;
                for p in &pts[..k] {
                    for c in p.coords.iter() {
                        fnv(&mut h, &c.to_bits().to_le_bytes());
                    }
                }
                for c in &cols[..k] {
                    fnv(&mut h, c);
                }
                for t in cam.last_truth() {
                    fnv(&mut h, &[t.class as u8]);
                    fnv(&mut h, &t.plant.to_le_bytes());
                    fnv(&mut h, &t.organ.to_le_bytes());
                    fnv(&mut h, &t.z_true_m.to_bits().to_le_bytes());
                    fnv(&mut h, &t.pixel.to_le_bytes());
                }
                for d in cam.last_depth() {
                    fnv(&mut h, &d.to_bits().to_le_bytes());
                }
                fnv(&mut all, &h.to_le_bytes());
                n_frames += 1;
                println!("hash seed {seed} plant {plant} {view:?}: {k} points {h:016x}");
            }
        }
    }
    println!("hash of {n_frames} frames: {all:016x}");
}

/// Closest-hit BVH ray cast of every pixel from `t_g_c` (`SimWorld::cast`); returns the number
/// of pixels with a hit within `zmax`.
fn baseline_cast(
    world: &SimWorld,
    cam: &SimDepthCamera,
    t_g_c: &nalgebra::Isometry3<f64>,
    zmax: f32,
) -> usize {
    use hal::DepthCamera;
    let intr = cam.intrinsics();
    let tf = t_g_c.cast::<f32>();
    let rot = tf.rotation.to_rotation_matrix();
    let o = tf.translation.vector;
    let mut hits = 0;
    for v in 0..intr.height as usize {
        for u in 0..intr.width as usize {
            let d = nalgebra::Vector3::new(
                ((u as f64 - intr.cx) / intr.fx) as f32,
                ((v as f64 - intr.cy) / intr.fy) as f32,
                1.0,
            );
            hits += usize::from(world.cast(&o, &(rot * d), 1e-3, zmax).is_some());
        }
    }
    std::hint::black_box(hits)
}

fn bench_render(c: &mut Criterion) {
    if std::env::var_os("RENDER_HASH").is_some() {
        hash_frames();
        return;
    }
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
        let frames: u32 = std::env::var("RENDER_LOOP_FRAMES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(40)
            .max(1);
        let (c0, t0) = (thread_cpu_ns(), Instant::now());
        for _ in 0..frames {
            std::hint::black_box(cam.render_from(&pose, &mut pts, &mut cols).expect("render"));
        }
        let wall_ms = t0.elapsed().as_secs_f64() * 1e3 / frames as f64;
        let cpu_ms = c0
            .zip(thread_cpu_ns())
            .map(|(a, b)| (b - a) as f64 * 1e-6 / frames as f64);
        // Baseline in the same run, same scene and pose: a plain closest-hit ray cast through
        // the BVH for every pixel (visibility only: no noise, dropouts, shading or output), the
        // straightforward renderer the visibility pass is checked against (sim_render_raster).
        let base_frames = (frames / 4).max(1);
        let (bc0, bt0) = (thread_cpu_ns(), Instant::now());
        let mut hits = 0usize;
        for _ in 0..base_frames {
            hits = baseline_cast(&world, &cam, &pose, cfg.camera.max_range_m as f32);
        }
        let base_wall_ms = bt0.elapsed().as_secs_f64() * 1e3 / base_frames as f64;
        let base_cpu_ms = bc0
            .zip(thread_cpu_ns())
            .map(|(a, b)| (b - a) as f64 * 1e-6 / base_frames as f64);
        let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
        let f = |x: Option<f64>| x.map_or("null".into(), |c| format!("{c:.3}"));
        println!(
            "{{\"bench\":\"render_848x480_1.5m_{name}\",\"frames\":{frames},\"points\":{},\"wall_ms\":{wall_ms:.3},\"thread_cpu_ms\":{},\"target_ms\":30,\"baseline\":\"per-pixel BVH cast\",\"baseline_frames\":{base_frames},\"baseline_hits\":{hits},\"baseline_wall_ms\":{base_wall_ms:.3},\"baseline_thread_cpu_ms\":{},\"speedup_cpu\":{},\"loadavg\":\"{}\"}}",
            cam.last_truth().len(),
            f(cpu_ms),
            f(base_cpu_ms),
            f(cpu_ms.zip(base_cpu_ms).map(|(r, b)| b / r)),
            load.split_whitespace().take(3).collect::<Vec<_>>().join(" ")
        );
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
