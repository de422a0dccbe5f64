//! The mock peers themselves, spoken to with plain protocol clients (tokio-modbus client, raw
//! Listen Node frames from `hal::tm::listen_node`, the `hal` cannelloni transport): register
//! map and FK pose, motion queue at the TM speed limits, CPERR / ERROR / dropped replies, the
//! UGV's feedback rate, rolling count, watchdog, e-stop and corrupted datagrams.
//! Every wait is bounded.

use hal::tm::listen_node::{self as ln, FrameBuf, FrameDecoder, LnFrame};
use hal::tm::registers::{StatusBlock, STATUS_BASE, STATUS_LEN};
use hal::ugv::agilex::{AgxMessage, Motion, VehicleStateCode, MODE_CAN};
use hal::ugv::transport::{CanTransport, CannelloniUdp};
use hil_tests::{
    Channel, Corruption, Fault, FaultEvent, FaultPlan, MockTm, MockTmConfig, MockUgv, MockUgvConfig,
};
use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};
use tokio_modbus::client::{tcp, Reader};
use tokio_modbus::Slave;

const T: Duration = Duration::from_secs(2);

async fn read_status(ctx: &mut tokio_modbus::client::Context) -> Option<StatusBlock> {
    let r = tokio::time::timeout(T, ctx.read_input_registers(STATUS_BASE, STATUS_LEN))
        .await
        .ok()?;
    let regs = r.ok()?.ok()?;
    StatusBlock::from_registers(&regs).ok()
}

#[tokio::test]
async fn modbus_register_map_fk_and_faults() {
    let cfg = MockTmConfig {
        q0_deg: [0.0, 0.0, 90.0, 0.0, 90.0, 0.0],
        ..Default::default()
    };
    let tm = MockTm::spawn(cfg, FaultPlan::none()).expect("mock starts");
    let mut ctx = tokio::time::timeout(T, tcp::connect_slave(tm.modbus_addr, Slave(1)))
        .await
        .expect("connect in time")
        .expect("connects");
    let b = read_status(&mut ctx).await.expect("status block");
    assert_eq!(b.joints_deg, [0.0, 0.0, 90.0, 0.0, 90.0, 0.0]);
    // Issue 4 FK vector: q = (0,0,90,0,90,0) deg -> flange at (0.5175, -0.1223, 0.46105) m.
    let want = [517.5f32, -122.3, 461.05];
    for (k, w) in want.iter().enumerate() {
        assert!((b.pose_flange[k] - w).abs() < 0.05, "{:?}", b.pose_flange);
    }
    assert_eq!(b.pose_tool, b.pose_flange, "no tool configured");
    let di = tokio::time::timeout(T, ctx.read_discrete_inputs(7201, 2))
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    assert_eq!(&di[..2], &[false, true], "no error, project running");
    // Outside the map -> IllegalDataAddress exception.
    let r = tokio::time::timeout(T, ctx.read_input_registers(7030, 10))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(r, Err(tokio_modbus::ExceptionCode::IllegalDataAddress));

    // Scripted: one exception reply, then a stall of 400 ms.
    tm.inject(FaultEvent::at(0, Fault::ModbusException { code: 4 }));
    let r = tokio::time::timeout(T, ctx.read_input_registers(STATUS_BASE, STATUS_LEN))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(r, Err(tokio_modbus::ExceptionCode::ServerDeviceFailure));
    assert!(read_status(&mut ctx).await.is_some(), "next read is fine");

    let t0 = tm.inject(
        FaultEvent::at(
            0,
            Fault::Stall {
                channel: Channel::Modbus,
            },
        )
        .for_ms(400),
    );
    let r = tokio::time::timeout(
        Duration::from_millis(150),
        ctx.read_input_registers(STATUS_BASE, STATUS_LEN),
    )
    .await;
    assert!(r.is_err(), "stalled server does not answer within 150 ms");
    // A fresh connection after the window is answered.
    tokio::time::sleep_until((t0 + Duration::from_millis(420)).into()).await;
    let mut ctx2 = tcp::connect_slave(tm.modbus_addr, Slave(1)).await.unwrap();
    assert!(read_status(&mut ctx2).await.is_some());
    assert!(tm.stats.modbus_stalled.get() >= 1);
    assert_eq!(tm.stats.modbus_exceptions.get(), 2);

    // Corrupted reply (bad transaction id) is an error on the client, not a hang.
    tm.inject(FaultEvent::at(
        0,
        Fault::Corrupt {
            channel: Channel::Modbus,
            corruption: Corruption::BadTransactionId,
        },
    ));
    let r = tokio::time::timeout(T, ctx2.read_input_registers(STATUS_BASE, STATUS_LEN))
        .await
        .expect("answered (corrupt) in time");
    assert!(r.is_err(), "transport error expected, got {r:?}");
    tm.shutdown();
}

/// A blocking Listen Node client for the tests.
struct LnClient {
    s: TcpStream,
    dec: FrameDecoder,
}

impl LnClient {
    fn connect(addr: std::net::SocketAddr) -> Self {
        let s = TcpStream::connect_timeout(&addr, T).expect("connect");
        s.set_read_timeout(Some(Duration::from_millis(50))).unwrap();
        LnClient {
            s,
            dec: FrameDecoder::new(),
        }
    }
    fn send_raw(&mut self, b: &[u8]) {
        self.s.write_all(b).unwrap();
    }
    fn script(&mut self, id: &str, script: &str) {
        let mut out = FrameBuf::new();
        ln::encode_tmsct(id, script, &mut out).unwrap();
        self.send_raw(&out);
    }
    /// Next frame within `within`.
    fn recv(&mut self, within: Duration) -> Option<Result<LnFrame, ln::LnError>> {
        let end = Instant::now() + within;
        let mut b = [0u8; 256];
        while Instant::now() < end {
            match self.s.read(&mut b) {
                Ok(0) => return None,
                Ok(n) => {
                    // Feed byte-wise; keep the rest for later frames is unnecessary here
                    // (one reply per request), but do not lose a frame split over reads.
                    for &x in &b[..n] {
                        if let Some(r) = self.dec.push(x) {
                            return Some(r);
                        }
                    }
                }
                Err(_) => continue,
            }
        }
        None
    }
    fn tag_done(&mut self, tag: u32) -> bool {
        let mut out = FrameBuf::new();
        ln::encode_tag_query(tag, &mut out).unwrap();
        self.send_raw(&out);
        match self.recv(T) {
            Some(Ok(f)) => matches!(
                ln::parse_tmsta(&f.data),
                Ok(ln::TmstaReply::TagStatus {
                    status: ln::TagState::Done,
                    ..
                })
            ),
            _ => false,
        }
    }
}

fn reply_text(r: Option<Result<LnFrame, ln::LnError>>) -> (String, String) {
    let f = r.expect("a reply in time").expect("well-formed reply");
    (f.header.to_string(), f.data_str().unwrap_or("").to_string())
}

#[test]
fn listen_node_motion_queue_tags_and_error_replies() {
    let tm = MockTm::spawn(MockTmConfig::default(), FaultPlan::none()).unwrap();
    let mut c = LnClient::connect(tm.listen_addr);
    // Golden status query: $TMSTA,2,00,*41
    c.send_raw(b"$TMSTA,2,00,*41\r\n");
    assert_eq!(
        reply_text(c.recv(T)),
        ("TMSTA".into(), "00,true,Listen1".into())
    );
    // 36 deg on J1 at 100 %: 0.2 s + 0.05 s ramp.
    let t0 = Instant::now();
    c.script(
        "1",
        "PTP(\"JPP\",36,0,0,0,0,0,100,50,0,false)\r\nQueueTag(1,0)",
    );
    assert_eq!(reply_text(c.recv(T)), ("TMSCT".into(), "1,OK".into()));
    let mut done = false;
    while t0.elapsed() < T {
        if c.tag_done(1) {
            done = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let took = t0.elapsed();
    assert!(done, "tag 1 completed");
    assert!(
        took >= Duration::from_millis(240) && took < Duration::from_millis(1500),
        "36 deg at 180 deg/s takes ~0.25 s, took {took:?}"
    );
    assert!((tm.joints_rad()[0].to_degrees() - 36.0).abs() < 1e-6);

    // Bad checksum -> CPERR 02; unknown function -> ERROR;1; nothing moves.
    c.send_raw(b"$TMSTA,2,00,*42\r\n");
    assert_eq!(reply_text(c.recv(T)), ("CPERR".into(), "02".into()));
    c.script("2", "Fly(1)");
    assert_eq!(reply_text(c.recv(T)), ("TMSCT".into(), "2,ERROR;1".into()));

    // Scripted ERROR and CPERR replies are not executed; a dropped reply is.
    tm.inject(FaultEvent::at(0, Fault::ListenNodeError));
    c.script("3", "PTP(\"JPP\",0,0,0,0,0,0,100,50,0,false)");
    assert_eq!(reply_text(c.recv(T)), ("TMSCT".into(), "3,ERROR;1".into()));
    tm.inject(FaultEvent::at(0, Fault::ListenNodeCperr { code: 0x04 }));
    c.script("4", "PTP(\"JPP\",0,0,0,0,0,0,100,50,0,false)");
    assert_eq!(reply_text(c.recv(T)), ("CPERR".into(), "04".into()));
    assert_eq!(tm.motions().len(), 1, "ERROR / CPERR scripts did not move");
    tm.inject(FaultEvent::at(
        0,
        Fault::Drop {
            channel: Channel::ListenNode,
        },
    ));
    c.script(
        "5",
        "PTP(\"JPP\",0,0,0,0,0,0,100,50,0,false)\r\nQueueTag(5)",
    );
    assert!(
        c.recv(Duration::from_millis(200)).is_none(),
        "reply dropped"
    );
    let t1 = Instant::now();
    while !c.tag_done(5) && t1.elapsed() < T {
        std::thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(tm.motions().len(), 2, "the dropped-reply script still ran");
    assert_eq!(tm.completed_tag(), 5);

    // StopAndClearBuffer mid-motion: stops, the pending tag never completes.
    c.script(
        "6",
        "PTP(\"JPP\",90,0,0,0,0,0,20,50,0,false)\r\nQueueTag(6)",
    );
    assert_eq!(reply_text(c.recv(T)), ("TMSCT".into(), "6,OK".into()));
    std::thread::sleep(Duration::from_millis(100));
    c.script("7", "StopAndClearBuffer()");
    assert_eq!(reply_text(c.recv(T)), ("TMSCT".into(), "7,OK".into()));
    let q = tm.joints_rad()[0];
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(tm.joints_rad()[0], q, "stopped");
    assert!(q > 0.0 && q < 90f64.to_radians());
    assert!(!c.tag_done(6));
    assert_eq!(tm.stats.stop_and_clear.get(), 1);

    // Disconnect on the next TMSCT: the connection closes, the script is not run.
    tm.inject(FaultEvent::at(
        0,
        Fault::Disconnect {
            channel: Channel::ListenNode,
        },
    ));
    c.script("8", "PTP(\"JPP\",0,0,0,0,0,0,100,50,0,false)");
    assert!(c.recv(Duration::from_millis(300)).is_none(), "closed");
    assert_eq!(tm.motions().len(), 3);
    let mut c2 = LnClient::connect(tm.listen_addr);
    c2.send_raw(b"$TMSTA,2,00,*41\r\n");
    assert_eq!(reply_text(c2.recv(T)).0, "TMSTA");
    tm.shutdown();
}

fn ugv_client(mock: std::net::SocketAddr) -> CannelloniUdp {
    CannelloniUdp::bind("127.0.0.1:0".parse().unwrap(), mock).expect("bind")
}

/// Collects decoded feedback for `d`, sending `cmd` every 20 ms when given.
fn drive_for(
    c: &mut CannelloniUdp,
    d: Duration,
    cmd: Option<Motion>,
) -> (Vec<(Instant, AgxMessage)>, u64) {
    let end = Instant::now() + d;
    let mut next_cmd = Instant::now();
    let mut got = Vec::new();
    let mut errors = 0;
    while Instant::now() < end {
        if let Some(m) = cmd {
            if Instant::now() >= next_cmd {
                c.send(&AgxMessage::MotionCommand(m).encode()).unwrap();
                next_cmd += Duration::from_millis(20);
            }
        }
        match c.recv(Duration::from_millis(5)) {
            Ok(Some(f)) => match AgxMessage::decode(&f) {
                Ok(m) => got.push((Instant::now(), m)),
                Err(_) => errors += 1,
            },
            Ok(None) => {}
            Err(_) => errors += 1,
        }
    }
    (got, errors)
}

fn system_states(v: &[(Instant, AgxMessage)]) -> Vec<(Instant, hal::ugv::agilex::SystemState)> {
    v.iter()
        .filter_map(|(t, m)| match m {
            AgxMessage::SystemState(s) => Some((*t, *s)),
            _ => None,
        })
        .collect()
}

#[test]
fn ugv_feedback_rate_watchdog_estop_and_corruption() {
    let ugv = MockUgv::spawn(MockUgvConfig::default(), FaultPlan::none()).unwrap();
    let mut c = ugv_client(ugv.addr.unwrap());
    c.send(&AgxMessage::ModeCommand(MODE_CAN).encode()).unwrap();
    let fwd = Motion::from_si(0.3, 0.0);
    let skipped_before = ugv.stats.feedback_periods_skipped.get();
    let (fb, errs) = drive_for(&mut c, Duration::from_millis(1000), Some(fwd));
    let skipped = ugv.stats.feedback_periods_skipped.get() - skipped_before;
    assert_eq!(errs, 0);
    let sys = system_states(&fb);
    // 20 ms period -> ~50 per second (first one after the mode command). On a loaded CI machine
    // the mock's thread can wake late; it then skips (and counts) the missed periods instead of
    // bursting, so emitted + skipped is what the 50 Hz schedule accounts for.
    assert!(
        (40..=56).contains(&(sys.len() + skipped as usize)) && sys.len() >= 20,
        "{} x 0x211 + {skipped} skipped periods in 1 s",
        sys.len()
    );
    for w in sys.windows(2) {
        assert_eq!(w[1].1.rolling_count, w[0].1.rolling_count.wrapping_add(1));
    }
    assert_eq!(sys.last().unwrap().1.control_mode, MODE_CAN);
    let snap = ugv.snapshot();
    assert!(snap.drive.x_m > 0.1, "moved {}", snap.drive.x_m);
    assert!(fb
        .iter()
        .any(|(_, m)| matches!(m, AgxMessage::Odometry(o) if o.left_mm > 100)));

    // Stop commanding: the vehicle-side watchdog zeroes motion after 500 ms.
    let t_last = Instant::now();
    let (_, _) = drive_for(&mut c, Duration::from_millis(650), None);
    assert_eq!(ugv.stats.watchdog_trips.get(), 1);
    let snap = ugv.snapshot();
    assert_eq!(snap.cmd_linear_mps, 0.0);
    assert!(t_last.elapsed() >= Duration::from_millis(500));

    // E-stop window: state 1, motion ignored.
    ugv.inject(FaultEvent::at(0, Fault::EStop).for_ms(300));
    let (fb, _) = drive_for(&mut c, Duration::from_millis(200), Some(fwd));
    let sys = system_states(&fb);
    assert!(sys
        .iter()
        .any(|(_, s)| s.vehicle_state == VehicleStateCode::EStop));
    assert!(ugv.stats.motion_cmds_ignored.get() >= 5);
    assert_eq!(ugv.snapshot().cmd_linear_mps, 0.0);

    // Corrupted datagrams are rejected by the transport / codec, never silently accepted.
    for corruption in [
        Corruption::BadVersion,
        Corruption::Truncated,
        Corruption::WrongDlc,
        Corruption::UnknownId,
    ] {
        ugv.inject(FaultEvent::at(
            0,
            Fault::Corrupt {
                channel: Channel::Can,
                corruption,
            },
        ));
        let (_, errs) = drive_for(&mut c, Duration::from_millis(60), None);
        assert!(errs >= 1, "{corruption:?} was not rejected");
    }
    assert_eq!(ugv.stats.feedback_corrupted.get(), 4);

    // Peer death: no feedback for the window, back in standby afterwards.
    ugv.inject(
        FaultEvent::at(
            0,
            Fault::Disconnect {
                channel: Channel::Can,
            },
        )
        .for_ms(200),
    );
    let (fb, _) = drive_for(&mut c, Duration::from_millis(150), None);
    assert!(system_states(&fb).len() <= 1, "silent while dead");
    let (fb, _) = drive_for(&mut c, Duration::from_millis(200), None);
    let sys = system_states(&fb);
    assert!(!sys.is_empty(), "back after the window");
    assert_eq!(
        sys.last().unwrap().1.control_mode,
        0,
        "rebooted into standby"
    );
    ugv.shutdown();
}
