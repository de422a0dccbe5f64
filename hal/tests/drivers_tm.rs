//! Tm5Driver against small in-test peers on 127.0.0.1: a hand-rolled Modbus TCP server (so
//! faults can be injected byte-exactly) and a Listen Node peer that answers TMSCT / TMSTA.

use hal::tm::listen_node::{self as ln, FrameDecoder};
use hal::tm::registers::{self as reg, StatusBlock};
use hal::tm::{Tm5Config, Tm5Driver};
use hal::traits::DeviceError;
use hal::{Arm, ArmCommand, RealClock};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

// ---------- Modbus peer ----------

#[derive(Clone, Copy, Debug, PartialEq)]
enum MbMode {
    Normal,
    /// Reply to register reads with exception 0x04.
    Exception,
    /// Reply with a wrong byte count.
    Malformed,
    /// Read requests but never answer.
    Stall,
}

struct MbState {
    block: StatusBlock,
    di: [bool; 2],
    mode: MbMode,
    units_seen: Vec<u8>,
    requests: u64,
}

fn modbus_peer(state: Arc<Mutex<MbState>>) -> SocketAddr {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    std::thread::spawn(move || {
        for s in l.incoming() {
            let Ok(s) = s else { return };
            let st = state.clone();
            std::thread::spawn(move || serve_modbus(s, st));
        }
    });
    addr
}

fn serve_modbus(mut s: TcpStream, st: Arc<Mutex<MbState>>) {
    let mut hdr = [0u8; 7];
    loop {
        if s.read_exact(&mut hdr).is_err() {
            return;
        }
        let len = u16::from_be_bytes([hdr[4], hdr[5]]) as usize;
        let mut pdu = vec![0u8; len.saturating_sub(1)];
        if s.read_exact(&mut pdu).is_err() {
            return;
        }
        let (mode, regs, di) = {
            let mut g = st.lock().unwrap();
            g.units_seen.push(hdr[6]);
            g.requests += 1;
            (g.mode, g.block.to_registers(), g.di)
        };
        let fc = pdu[0];
        let addr = u16::from_be_bytes([pdu[1], pdu[2]]);
        let qty = u16::from_be_bytes([pdu[3], pdu[4]]);
        let body: Vec<u8> = match (mode, fc) {
            (MbMode::Stall, _) => continue,
            (MbMode::Exception, 0x04) => vec![0x84, 0x04],
            (MbMode::Malformed, 0x04) => vec![0x04, 5, 1, 2, 3],
            (_, 0x04) if addr == reg::STATUS_BASE && qty == reg::STATUS_LEN => {
                let mut b = vec![0x04, (qty * 2) as u8];
                for r in regs {
                    b.extend_from_slice(&r.to_be_bytes());
                }
                b
            }
            (_, 0x02) if addr == reg::DI_ERROR && qty == 2 => {
                vec![0x02, 1, u8::from(di[0]) | (u8::from(di[1]) << 1)]
            }
            _ => vec![fc | 0x80, 0x02],
        };
        let mut out = hdr[..4].to_vec();
        out.extend_from_slice(&((body.len() + 1) as u16).to_be_bytes());
        out.push(hdr[6]);
        out.extend_from_slice(&body);
        if s.write_all(&out).is_err() {
            return;
        }
    }
}

fn block_with_joints(j: [f32; 6]) -> StatusBlock {
    StatusBlock {
        joints_deg: j,
        ..Default::default()
    }
}

// ---------- Listen Node peer ----------

#[derive(Default)]
struct LnState {
    scripts: Vec<String>,
    tags_done: Vec<u32>,
    /// Send a frame with a wrong checksum before every reply.
    corrupt: bool,
    /// Reply CPERR 04 instead of OK.
    cperr: bool,
    /// Answer scripts with `ID,ERROR;1`.
    fail: bool,
    /// Drop the connection on the next script.
    hang_up: bool,
    connections: u32,
}

fn ln_peer(state: Arc<Mutex<LnState>>) -> SocketAddr {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    std::thread::spawn(move || {
        for s in l.incoming() {
            let Ok(s) = s else { return };
            state.lock().unwrap().connections += 1;
            let st = state.clone();
            std::thread::spawn(move || serve_ln(s, st));
        }
    });
    addr
}

fn send(s: &mut TcpStream, header: &str, data: &str) -> std::io::Result<()> {
    let mut f = ln::FrameBuf::new();
    ln::encode_frame(header, data.as_bytes(), &mut f).unwrap();
    s.write_all(&f)
}

fn serve_ln(mut s: TcpStream, st: Arc<Mutex<LnState>>) {
    let mut dec = FrameDecoder::new();
    let mut buf = [0u8; 512];
    loop {
        let n = match s.read(&mut buf) {
            Ok(0) | Err(_) => return,
            Ok(n) => n,
        };
        for b in &buf[..n] {
            let Some(Ok(f)) = dec.push(*b) else { continue };
            let data = f.data_str().unwrap().to_string();
            let mut g = st.lock().unwrap();
            if g.corrupt {
                let _ = s.write_all(b"$TMSCT,4,1,OK,*00\r\n");
            }
            match f.header.as_str() {
                "TMSCT" => {
                    if g.hang_up {
                        g.hang_up = false;
                        return;
                    }
                    let (id, script) = data.split_once(',').unwrap();
                    g.scripts.push(script.to_string());
                    if g.cperr {
                        let _ = send(&mut s, "CPERR", "04");
                    } else if g.fail || script.contains("FAIL") {
                        let _ = send(&mut s, "TMSCT", &format!("{id},ERROR;1"));
                    } else {
                        let _ = send(&mut s, "TMSCT", &format!("{id},OK"));
                    }
                }
                "TMSTA" if data == "00" => {
                    let _ = send(&mut s, "TMSTA", "00,true,Listen1");
                }
                "TMSTA" => {
                    let tag: u32 = data.split(',').nth(1).unwrap().parse().unwrap();
                    let done = g.tags_done.contains(&tag);
                    let _ = send(&mut s, "TMSTA", &format!("01,{tag:02},{done}"));
                }
                _ => {}
            }
        }
    }
}

fn wait_for(mut f: impl FnMut() -> bool) -> bool {
    let end = Instant::now() + Duration::from_secs(3);
    while Instant::now() < end {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    false
}

fn cfg(modbus: SocketAddr, listen: Option<SocketAddr>) -> Tm5Config {
    Tm5Config {
        modbus_addr: modbus.to_string(),
        listen_node_addr: listen.map(|a| a.to_string()),
        unit_id: 3,
        request_timeout_ms: 100,
        reconnect_min_ms: 20,
        reconnect_max_ms: 100,
        tag_poll_ms: 10,
        ..Default::default()
    }
}

fn mb_state(j: [f32; 6]) -> Arc<Mutex<MbState>> {
    Arc::new(Mutex::new(MbState {
        block: block_with_joints(j),
        di: [false, true],
        mode: MbMode::Normal,
        units_seen: vec![],
        requests: 0,
    }))
}

#[test]
fn config_validation_names_the_key() {
    let c = Tm5Config {
        poll_hz: 0.0,
        ..Default::default()
    };
    assert_eq!(c.validate().unwrap_err().key, "poll_hz");
    let c = Tm5Config {
        modbus_addr: "robot".into(),
        ..Default::default()
    };
    assert_eq!(c.validate().unwrap_err().key, "modbus_addr");
    assert!(Tm5Config::default().validate().is_ok());
    let toml_txt = "modbus_addr = \"10.0.0.5:502\"\nunit_id = 2\npoll_hz = 25.0\n";
    let c: Tm5Config = toml::from_str(toml_txt).unwrap();
    assert_eq!((c.unit_id, c.poll_hz, c.accel_ms), (2, 25.0, 200));
}

#[test]
fn modbus_status_poll_stamps_flags_and_rate() {
    let mb = mb_state([0.0, 0.0, 90.0, 0.0, 90.0, 0.0]);
    let addr = modbus_peer(mb.clone());
    let drv = Tm5Driver::start(cfg(addr, None), Arc::new(RealClock::new())).unwrap();
    assert!(wait_for(|| drv.state().is_some()));
    let s = drv.state().unwrap();
    assert!((s.q_rad[2] - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
    let p = s.t_b_f.translation.vector;
    assert!(
        (p - nalgebra::Vector3::new(0.5175, -0.1223, 0.46105)).norm() < 1e-5,
        "{p:?}"
    );
    assert!(s.project_running && !s.error);
    // Rate: 50 Hz for ~500 ms.
    let n0 = drv.stats().modbus_samples;
    std::thread::sleep(Duration::from_millis(500));
    let n = drv.stats().modbus_samples - n0;
    // 25 expected; the lower bound tolerates a starved poll thread on a loaded CI machine
    // (the rate is still told apart from a stopped poll or a doubled rate).
    assert!((8..=30).contains(&n), "{n} samples in 500 ms at 50 Hz");
    assert!(drv.state().unwrap().stamp > s.stamp);
    assert!(mb.lock().unwrap().units_seen.iter().all(|u| *u == 3));

    // Joint 3 beyond +-155 deg is flagged (and still reported); NaN is flagged, never published.
    mb.lock().unwrap().block.joints_deg[2] = 170.0;
    assert!(wait_for(|| drv
        .status()
        .is_some_and(|s| s.flags.joints_bad == 0b100)));
    mb.lock().unwrap().block.joints_deg[2] = f32::NAN;
    assert!(wait_for(|| drv
        .status()
        .is_some_and(|s| s.block.joints_deg[2].is_nan())));
    let q = drv.state().unwrap().q_rad;
    assert!(q.iter().all(|v| v.is_finite()));
    assert!(drv.stats().range_flagged >= 2);
    assert_eq!(drv.stats().modbus_connects, 1);
}

#[test]
fn modbus_faults_are_typed_counted_and_recovered() {
    let mb = mb_state([10.0; 6]);
    let addr = modbus_peer(mb.clone());
    let drv = Tm5Driver::start(cfg(addr, None), Arc::new(RealClock::new())).unwrap();
    assert!(wait_for(|| drv.state().is_some()));

    mb.lock().unwrap().mode = MbMode::Exception;
    assert!(wait_for(|| drv.stats().modbus_exceptions >= 3));
    assert_eq!(
        drv.stats().modbus_connects,
        1,
        "exceptions keep the connection"
    );

    mb.lock().unwrap().mode = MbMode::Malformed;
    assert!(
        wait_for(|| drv.stats().modbus_malformed >= 1),
        "{:?}",
        drv.stats()
    );

    // A stalled peer: timeouts, and the control side never blocks meanwhile.
    mb.lock().unwrap().mode = MbMode::Stall;
    // (p99 rather than max: a loaded 2-core machine preempts the test thread now and then;
    // a call that waited on the stalled socket would take >= the 100 ms request timeout.)
    let t0 = Instant::now();
    let mut calls = Vec::new();
    while t0.elapsed() < Duration::from_millis(400) {
        let c = Instant::now();
        let _ = drv.state();
        calls.push(c.elapsed());
    }
    calls.sort();
    let p99 = calls[calls.len() * 99 / 100];
    assert!(
        calls.len() > 100 && p99 < Duration::from_millis(1),
        "state() p99 {p99:?} over {} calls",
        calls.len()
    );
    assert!(
        wait_for(|| drv.stats().modbus_timeouts >= 1),
        "{:?}",
        drv.stats()
    );

    mb.lock().unwrap().mode = MbMode::Normal;
    let before = drv.state().unwrap().stamp;
    assert!(wait_for(
        || drv.state().unwrap().stamp > before && drv.status().unwrap().modbus_connected
    ));
    assert!(drv.stats().modbus_connects >= 2, "{:?}", drv.stats());
}

#[test]
fn modbus_peer_absent_then_appears() {
    // Reserve a port, close it: connections are refused, the driver backs off and retries.
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    drop(l);
    let drv = Tm5Driver::start(cfg(addr, None), Arc::new(RealClock::new())).unwrap();
    assert!(wait_for(|| drv.stats().modbus_connect_failures >= 2));
    assert!(drv.state().is_none());
    assert!(!drv.status().map(|s| s.modbus_connected).unwrap_or(false));
}

#[test]
fn listen_node_motion_tags_errors_and_reconnect() {
    let mb = mb_state([0.0; 6]);
    let maddr = modbus_peer(mb);
    let lns = Arc::new(Mutex::new(LnState::default()));
    let laddr = ln_peer(lns.clone());
    let mut drv = Tm5Driver::start(cfg(maddr, Some(laddr)), Arc::new(RealClock::new())).unwrap();
    assert!(wait_for(|| drv.status().is_some_and(|s| s
        .listen_connected
        && s.in_listen_node == Some(true))));

    // Out-of-limit targets are refused before anything is sent.
    let bad = ArmCommand::MoveJoints {
        target_rad: [0.0, 0.0, 3.0, 0.0, 0.0, 0.0],
        speed_frac: 0.5,
        tag: 9,
    };
    assert!(matches!(drv.command(bad), Err(DeviceError::Fault(_))));

    let target = [0.0, 0.0, 90f64.to_radians(), 0.0, 90f64.to_radians(), 0.0];
    drv.command(ArmCommand::MoveJoints {
        target_rad: target,
        speed_frac: 0.35,
        tag: 1,
    })
    .unwrap();
    assert!(wait_for(|| lns.lock().unwrap().scripts.len() == 1));
    let sc = lns.lock().unwrap().scripts[0].clone();
    assert_eq!(
        sc,
        "PTP(\"JPP\",0.0000,0.0000,90.0000,0.0000,90.0000,0.0000,35,200,0,true)\r\nQueueTag(1,0)"
    );
    assert!(wait_for(
        || drv.status().unwrap().pending_tags == 1 && drv.stats().ln_scripts_ok == 1
    ));
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(drv.state().unwrap().completed_tag, 0, "not done yet");
    lns.lock().unwrap().tags_done.push(1);
    assert!(wait_for(|| drv
        .state()
        .is_some_and(|s| s.completed_tag == 1)));
    assert_eq!(drv.status().unwrap().pending_tags, 0);
    assert_eq!(drv.stats().ln_tags_completed, 1);

    // Script ERROR: counted, line kept, tag dropped (it can never complete).
    lns.lock().unwrap().scripts.clear();
    lns.lock().unwrap().fail = true;
    drv.command(ArmCommand::MoveJoints {
        target_rad: [0.0; 6],
        speed_frac: 1.0,
        tag: 2,
    })
    .unwrap();
    assert!(
        wait_for(|| drv.stats().ln_script_errors == 1),
        "{:?}",
        drv.stats()
    );
    assert_eq!(drv.status().unwrap().last_script_error_line, Some(1));
    assert_eq!(drv.status().unwrap().pending_tags, 0);
    assert_eq!(drv.state().unwrap().completed_tag, 1);
    lns.lock().unwrap().fail = false;
    drv.command(ArmCommand::StopAndClear).unwrap();
    drv.command(ArmCommand::Pause).unwrap();
    drv.command(ArmCommand::Resume).unwrap();
    assert!(wait_for(|| lns.lock().unwrap().scripts.len() == 4));
    assert_eq!(
        &lns.lock().unwrap().scripts[1..],
        &["StopAndClearBuffer()", "Pause()", "Resume()"]
    );
    assert!(wait_for(|| drv.status().unwrap().pending_tags == 0));

    // Corrupt checksum and CPERR: counted, connection kept.
    {
        let mut g = lns.lock().unwrap();
        g.corrupt = true;
        g.cperr = true;
    }
    drv.command(ArmCommand::Pause).unwrap();
    assert!(
        wait_for(|| drv.stats().ln_cperr == 1 && drv.stats().ln_bad_frames >= 1),
        "{:?}",
        drv.stats()
    );
    assert_eq!(drv.status().unwrap().last_cperr, Some(ln::CpErr::Data));
    // The script never got a TMSCT reply: a timeout is counted after script_reply_timeout_ms.
    assert!(
        wait_for(|| drv.stats().ln_timeouts >= 1),
        "{:?}",
        drv.stats()
    );
    {
        let mut g = lns.lock().unwrap();
        g.corrupt = false;
        g.cperr = false;
        g.hang_up = true;
    }
    // Peer hangs up: the driver notices, refuses commands while down, reconnects.
    drv.command(ArmCommand::Resume).unwrap();
    assert!(
        wait_for(|| lns.lock().unwrap().connections >= 2),
        "no reconnect"
    );
    assert!(wait_for(|| drv.status().unwrap().listen_connected));
    assert!(drv.stats().ln_disconnects >= 1);
    drv.command(ArmCommand::Pause).unwrap();
    assert!(wait_for(|| lns
        .lock()
        .unwrap()
        .scripts
        .last()
        .map(|s| s.as_str())
        == Some("Pause()")));
}

#[test]
fn listen_node_script_error_is_counted() {
    let lns = Arc::new(Mutex::new(LnState::default()));
    let laddr = ln_peer(lns.clone());
    let maddr = modbus_peer(mb_state([0.0; 6]));
    let drv = Tm5Driver::start(cfg(maddr, Some(laddr)), Arc::new(RealClock::new())).unwrap();
    assert!(wait_for(|| drv
        .status()
        .is_some_and(|s| s.listen_connected)));
    // A script whose text contains FAIL is answered `ID,ERROR;1` by the peer; use the raw
    // one-shot client to send it (same codec and framing as the driver).
    let rep = hal::tm::oneshot::send_script(laddr, "FAIL()", Duration::from_secs(1)).unwrap();
    assert_eq!(rep.status, ln::ScriptStatus::Error);
    assert_eq!(&rep.lines[..], &[1]);
}

#[test]
fn command_refused_while_listen_node_down() {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let dead = l.local_addr().unwrap();
    drop(l);
    let maddr = modbus_peer(mb_state([0.0; 6]));
    let mut drv = Tm5Driver::start(cfg(maddr, Some(dead)), Arc::new(RealClock::new())).unwrap();
    let t0 = Instant::now();
    let r = drv.command(ArmCommand::Pause);
    // Refused at once from the connection state, not after a connect timeout (seconds); the
    // bound leaves room for a descheduled test thread on a loaded CI machine.
    assert!(t0.elapsed() < Duration::from_millis(100));
    assert_eq!(r, Err(DeviceError::NotConnected("listen node")));
    assert!(wait_for(|| drv.stats().ln_connect_failures >= 1));
    assert!(drv.stats().commands_refused >= 1);
}
