//! Each real driver notices its own I/O thread dying (issue 4 "Bad input and faults": never a
//! blocked control thread; a dead driver must not pass for a live one). The death is injected
//! through the process clock the drivers stamp with: it panics on the I/O thread once armed.
//! Peers are minimal on 127.0.0.1: TCP listeners that accept and hold the connection (Modbus,
//! Listen Node) and a UDP socket (cannelloni).

use hal::tm::{Tm5Config, Tm5Driver};
use hal::traits::DeviceError;
use hal::ugv::{CannelloniUdp, UgvLink, UgvLinkConfig};
use hal::{Arm, ArmCommand, Clock, RealClock, Ugv, UgvCommand};
use std::net::{SocketAddr, TcpListener, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A real clock that panics on any `now()` after `arm()`.
#[derive(Default)]
struct PanicClock {
    inner: RealClock,
    armed: AtomicBool,
}

impl PanicClock {
    fn arm(&self) {
        self.armed.store(true, Ordering::Release);
    }
}

impl Clock for PanicClock {
    fn now(&self) -> Duration {
        if self.armed.load(Ordering::Acquire) {
            panic!("injected: clock failure on the I/O thread");
        }
        self.inner.now()
    }
    fn sleep_until(&self, t: Duration) {
        self.inner.sleep_until(t)
    }
    fn is_virtual(&self) -> bool {
        false
    }
}

/// Accepts connections and keeps them open without ever answering.
fn silent_tcp_peer() -> SocketAddr {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    std::thread::spawn(move || {
        let mut held = Vec::new();
        for s in l.incoming() {
            let Ok(s) = s else { return };
            held.push(s);
        }
    });
    addr
}

fn wait_for(mut f: impl FnMut() -> bool) -> bool {
    let end = Instant::now() + Duration::from_secs(3);
    while Instant::now() < end {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    false
}

#[test]
fn tm5_driver_notices_its_io_thread_dying() {
    let clock = Arc::new(PanicClock::default());
    let cfg = Tm5Config {
        modbus_addr: silent_tcp_peer().to_string(),
        listen_node_addr: Some(silent_tcp_peer().to_string()),
        request_timeout_ms: 50,
        // The Listen Node task stays alive and idle (its TMSTA 00 query to the silent peer
        // times out only after a minute): only the Modbus task dies, and that alone must end
        // the driver.
        script_reply_timeout_ms: 60_000,
        reconnect_min_ms: 10,
        reconnect_max_ms: 50,
        ..Default::default()
    };
    let mut drv = Tm5Driver::start(cfg, clock.clone()).unwrap();
    assert!(drv.io_alive());
    assert!(wait_for(|| drv
        .status()
        .is_some_and(|s| s.listen_connected)));
    assert!(drv.status().unwrap().io_alive);
    assert_eq!(drv.command(ArmCommand::Pause), Ok(()));

    clock.arm();
    // The Modbus poll times out (50 ms) against the silent peer and publishes the drop: the
    // stamp read panics in that task, which ends the whole I/O thread.
    assert!(wait_for(|| !drv.io_alive()), "I/O thread death not noticed");
    let st = drv.status().unwrap();
    assert!(!st.io_alive);
    assert_eq!(drv.stats().io_task_failures, 1);
    let t0 = Instant::now();
    assert_eq!(
        drv.command(ArmCommand::Pause),
        Err(DeviceError::NotConnected("tm5 I/O thread ended"))
    );
    assert!(t0.elapsed() < Duration::from_millis(50));
    assert!(drv.stats().commands_refused >= 1);
    // No thread publishes any more: whatever the snapshot was stays as it was.
    let a = drv.status().map(|s| s.published);
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(drv.status().map(|s| s.published), a);
    drv.shutdown(); // joining a dead thread returns at once
}

#[test]
fn ugv_link_notices_its_io_thread_dying() {
    let clock = Arc::new(PanicClock::default());
    let peer = UdpSocket::bind("127.0.0.1:0").unwrap();
    let t =
        CannelloniUdp::bind("127.0.0.1:0".parse().unwrap(), peer.local_addr().unwrap()).unwrap();
    let link_addr = t.local_addr().unwrap();
    let mut link = UgvLink::start(t, UgvLinkConfig::default(), clock.clone()).unwrap();
    assert!(wait_for(|| link.status().is_some()));
    assert!(link.io_alive());
    assert_eq!(link.command(UgvCommand::Stop), Ok(()));

    clock.arm();
    // A feedback frame from the vehicle makes the link stamp it: the clock panics there.
    let mut buf = [0u8; 64];
    let frame = hal::ugv::agilex::AgxMessage::Odometry(hal::ugv::agilex::Odometry {
        left_mm: 1,
        right_mm: 2,
    })
    .encode();
    let n = hal::ugv::cannelloni::encode_datagram(0, &[frame], &mut buf).unwrap();
    peer.send_to(&buf[..n], link_addr).unwrap();
    assert!(
        wait_for(|| !link.io_alive()),
        "I/O thread death not noticed"
    );
    assert_eq!(
        link.command(UgvCommand::Stop),
        Err(DeviceError::NotConnected("ugv link thread ended"))
    );
    assert!(
        link.feedback().is_none(),
        "the frame that killed it was not published"
    );
    link.shutdown();
}
