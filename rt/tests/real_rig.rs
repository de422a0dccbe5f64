//! `hal = "real"` without the camera present: the run is refused with the missing V4L2 node
//! named, before the TM5-900 driver connects (a listener on 127.0.0.1 standing in for the
//! controller sees no connection) and before anything moves.

mod common;

use rt::config::{load, HalKind};
use rt::rig::RigError;
use rt::run::{run, RunError, RunRequest};
use std::net::TcpListener;
use std::time::Duration;

#[test]
fn a_missing_d435_refuses_the_run_before_any_driver_connects() {
    let path = std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/tm5-900-real.toml"
    ));
    let mut cfg = load(path).unwrap();
    assert_eq!(cfg.hal, HalKind::Real);
    let tm = TcpListener::bind("127.0.0.1:0").unwrap();
    tm.set_nonblocking(true).unwrap();
    let addr = tm.local_addr().unwrap();
    cfg.tm.modbus_addr = addr;
    cfg.tm.listen_node_addr = addr;
    let dir = common::out_dir("real-no-camera");
    cfg.camera.d435.color_device = dir.join("no-video-colour");
    cfg.camera.d435.depth_device = dir.join("no-video-depth");
    let r = run(RunRequest::new(cfg, dir.clone()), Box::new(|_: &str| {}));
    match r {
        Err(RunError::Rig(RigError::Camera(msg))) => {
            assert!(msg.contains("no-video-colour"), "{msg}")
        }
        Err(e) => panic!("expected a camera error, got {e}"),
        Ok(_) => panic!("a run without a camera must not start"),
    }
    std::thread::sleep(Duration::from_millis(100));
    assert!(
        tm.accept().is_err(),
        "the arm driver must not connect when the camera is missing"
    );
}
