//! The mock TM5-900's Listen Node TCP server (issue 4 framing, via `hal::tm::listen_node`):
//! `$TMSCT` scripts run against the motion queue (`ID,OK` / `ID,ERROR;lines`), `$TMSTA` 00
//! (in the Listen Node?) and 01 (QueueTag status), `$CPERR` replies for bad packets
//! (01 packet, 02 checksum, 03 header, 04 data, F1 not in the Listen Node).
//!
//! Faults: stall / delay hold every frame back; disconnect closes the connection (refused
//! during a window); drop, ERROR, CPERR and corruption act on `$TMSCT` frames only, so a
//! scenario can aim them at motion scripts while the driver polls tags. A dropped reply still
//! executes the script (the nasty case for duplicate motion), so does a corrupted / truncated
//! one (truncated: the connection is closed after the stump); ERROR and CPERR faults do not.
//! Every executed PTP is counted per script id and per QueueTag (`TmShared::motions_by_*`), so
//! a test can assert each motion ran exactly once.

use super::arm_model::QueueItem;
use super::script::{parse_script, Statement};
use super::{ScriptOutcome, ScriptRecord, TmShared};
use crate::fault_plan::{Channel, Corruption, Fault, FaultSchedule};
use crate::stats::MockTmStats;
use hal::tm::listen_node::{self as ln, CpErr, FrameBuf, FrameDecoder, LnError, LnFrame};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::sync::broadcast;

/// Everything a connection task needs.
#[derive(Clone)]
pub(crate) struct LnCtx {
    pub shared: Arc<Mutex<TmShared>>,
    pub faults: Arc<FaultSchedule>,
    pub stats: Arc<MockTmStats>,
    pub start: Instant,
    pub name: String,
    /// Unsolicited `$TMSTA` 01 frames (tag completions), when enabled.
    pub tag_events: broadcast::Sender<u32>,
    pub push_tags: bool,
}

fn encode(header: &str, data: &str) -> Vec<u8> {
    let mut out = FrameBuf::new();
    match ln::encode_frame(header, data.as_bytes(), &mut out) {
        Ok(()) => out.to_vec(),
        Err(_) => Vec::new(),
    }
}

fn cperr_frame(e: CpErr) -> Vec<u8> {
    let mut out = FrameBuf::new();
    match ln::encode_cperr(e, &mut out) {
        Ok(()) => out.to_vec(),
        Err(_) => Vec::new(),
    }
}

/// CPERR code the real controller answers a framing error with.
fn cperr_for(e: &LnError) -> CpErr {
    match e {
        LnError::Checksum { .. } => CpErr::Checksum,
        LnError::BadHeader | LnError::UnexpectedHeader => CpErr::Header,
        LnError::MalformedReply => CpErr::Data,
        LnError::BadLength
        | LnError::TooLong(_)
        | LnError::BadTrailer
        | LnError::BufferTooSmall => CpErr::Packet,
    }
}

/// Damages an encoded frame; returns (bytes, close connection afterwards).
fn corrupt_frame(frame: &[u8], c: Corruption) -> (Vec<u8>, bool) {
    let mut b = frame.to_vec();
    let n = b.len();
    match c {
        Corruption::BadChecksum if n >= 4 => {
            // `...*XY\r\n`: flip the low checksum digit.
            b[n - 3] = if b[n - 3] == b'0' { b'1' } else { b'0' };
        }
        Corruption::BadLength => {
            if let Some(p) = b.iter().position(|&x| x == b',') {
                // First LEN digit + 1 (e.g. 4 -> 5).
                if let Some(d) = b.get_mut(p + 1) {
                    *d = if *d == b'9' { b'1' } else { *d + 1 };
                }
            }
        }
        Corruption::BadHeader if n >= 3 => {
            b[1] = b'X';
            b[2] = b'X';
        }
        Corruption::Truncated => {
            b.truncate(n / 2);
            return (b, true);
        }
        _ => {
            for (i, x) in b.iter_mut().enumerate() {
                *x = b"#garbage!"[i % 9];
            }
        }
    }
    (b, false)
}

enum Reply {
    Send(Vec<u8>),
    /// Send the bytes, then drop the connection.
    SendThenClose(Vec<u8>),
    Nothing,
    Close,
}

/// Runs one `$TMSCT` data field (`ID,script`) against the model.
fn run_script(
    ctx: &LnCtx,
    data: &[u8],
    allow_exec: bool,
) -> (Vec<u8>, ScriptOutcome, String, String) {
    let text = match std::str::from_utf8(data) {
        Ok(t) => t,
        Err(_) => {
            ctx.stats.ln_cperr_replies.inc();
            return (
                cperr_frame(CpErr::Data),
                ScriptOutcome::Cperr(CpErr::Data.code()),
                String::new(),
                String::new(),
            );
        }
    };
    let Some((id, script)) = text.split_once(',') else {
        ctx.stats.ln_cperr_replies.inc();
        return (
            cperr_frame(CpErr::Data),
            ScriptOutcome::Cperr(CpErr::Data.code()),
            String::new(),
            text.to_string(),
        );
    };
    let mut g = ctx.shared.lock().unwrap_or_else(|e| e.into_inner());
    if !g.in_listen_node || !g.project_running {
        ctx.stats.ln_cperr_replies.inc();
        let code = CpErr::NotInListenNode;
        return (
            cperr_frame(code),
            ScriptOutcome::Cperr(code.code()),
            id.to_string(),
            script.to_string(),
        );
    }
    match parse_script(script) {
        Err(lines) => {
            ctx.stats.ln_error_replies.inc();
            let mut d = format!("{id},ERROR");
            for l in lines {
                d.push_str(&format!(";{l}"));
            }
            (
                encode("TMSCT", &d),
                ScriptOutcome::Error,
                id.to_string(),
                script.to_string(),
            )
        }
        Ok(stmts) => {
            if allow_exec {
                let script_id: u32 = id.trim().parse().unwrap_or(0);
                let mut ptps = 0u32;
                let mut tags: Vec<u32> = Vec::new();
                for st in stmts {
                    match st {
                        Statement::Ptp {
                            joints_deg,
                            speed_pct,
                            accel_ms,
                            ..
                        } => {
                            ctx.stats.ptp_queued.inc();
                            ptps += 1;
                            g.arm.enqueue(QueueItem::Ptp {
                                target_rad: joints_deg.map(f64::to_radians),
                                speed_frac: speed_pct / 100.0,
                                ramp_s: accel_ms / 1000.0,
                                script_id,
                            });
                        }
                        Statement::QueueTag { tag, .. } => {
                            tags.push(tag);
                            g.arm.enqueue(QueueItem::Tag(tag))
                        }
                        Statement::StopAndClearBuffer => {
                            ctx.stats.stop_and_clear.inc();
                            g.arm.stop_and_clear();
                        }
                        Statement::Pause => {
                            ctx.stats.pauses.inc();
                            g.arm.pause();
                        }
                        Statement::Resume => {
                            ctx.stats.resumes.inc();
                            g.arm.resume();
                        }
                        Statement::ScriptExit => g.in_listen_node = false,
                    }
                }
                if ptps > 0 {
                    *g.motions_by_script.entry(script_id).or_insert(0) += ptps;
                    for t in tags {
                        *g.motions_by_tag.entry(t).or_insert(0) += ptps;
                    }
                }
            }
            ctx.stats.ln_scripts_ok.inc();
            (
                encode("TMSCT", &format!("{id},OK")),
                ScriptOutcome::Ok,
                id.to_string(),
                script.to_string(),
            )
        }
    }
}

fn run_sta(ctx: &LnCtx, data: &[u8]) -> Vec<u8> {
    ctx.stats.ln_sta_queries.inc();
    let text = std::str::from_utf8(data).unwrap_or("");
    let mut it = text.split(',');
    let g = ctx.shared.lock().unwrap_or_else(|e| e.into_inner());
    match it.next() {
        Some("00") => {
            let d = if g.in_listen_node && g.project_running {
                format!("00,true,{}", ctx.name)
            } else {
                "00,false,".to_string()
            };
            encode("TMSTA", &d)
        }
        Some("01") => match it.next().map(str::trim) {
            Some(tag_txt) => match tag_txt.parse::<u32>() {
                Ok(tag) => {
                    let st = match g.arm.tag_status(tag) {
                        Some(true) => "true",
                        Some(false) => "false",
                        None => "none",
                    };
                    encode("TMSTA", &format!("01,{tag_txt},{st}"))
                }
                Err(_) => {
                    ctx.stats.ln_cperr_replies.inc();
                    cperr_frame(CpErr::Data)
                }
            },
            None => {
                ctx.stats.ln_cperr_replies.inc();
                cperr_frame(CpErr::Data)
            }
        },
        _ => {
            ctx.stats.ln_cperr_replies.inc();
            cperr_frame(CpErr::Data)
        }
    }
}

fn is_tmsct_message_fault(f: &Fault) -> bool {
    match f {
        Fault::Drop { .. } | Fault::ListenNodeError | Fault::ListenNodeCperr { .. } => true,
        Fault::Corrupt { corruption, .. } => matches!(
            corruption,
            Corruption::BadChecksum
                | Corruption::BadLength
                | Corruption::BadHeader
                | Corruption::Truncated
                | Corruption::Garbage
        ),
        _ => false,
    }
}

async fn handle_frame(ctx: &LnCtx, frame: LnFrame) -> Reply {
    let now = Instant::now();
    if let Some((_, end)) = ctx.faults.active_until(now, |f| {
        matches!(
            f,
            Fault::Stall {
                channel: Channel::ListenNode
            }
        )
    }) {
        match end {
            Some(end) => tokio::time::sleep_until(end.into()).await,
            None => std::future::pending::<()>().await,
        }
    }
    if let Some((Fault::Delay { delay_ms, .. }, _)) = ctx.faults.active_until(now, |f| {
        matches!(
            f,
            Fault::Delay {
                channel: Channel::ListenNode,
                ..
            }
        )
    }) {
        tokio::time::sleep(Duration::from_millis(delay_ms)).await;
    }
    if ctx
        .faults
        .take(Channel::ListenNode, Instant::now(), |f| {
            matches!(f, Fault::Disconnect { .. })
        })
        .is_some()
    {
        ctx.stats.ln_disconnects.inc();
        return Reply::Close;
    }
    match frame.header.as_str() {
        "TMSCT" => {
            let fault =
                ctx.faults
                    .take(Channel::ListenNode, Instant::now(), is_tmsct_message_fault);
            let allow_exec = !matches!(
                fault,
                Some(Fault::ListenNodeError | Fault::ListenNodeCperr { .. })
            );
            let (reply, mut outcome, id, script) = run_script(ctx, &frame.data, allow_exec);
            let reply = match fault {
                Some(Fault::Drop { .. }) => {
                    ctx.stats.ln_dropped.inc();
                    outcome = ScriptOutcome::ReplyDropped;
                    Reply::Nothing
                }
                Some(Fault::ListenNodeError) => {
                    ctx.stats.ln_error_replies.inc();
                    outcome = ScriptOutcome::Error;
                    Reply::Send(encode("TMSCT", &format!("{id},ERROR;1")))
                }
                Some(Fault::ListenNodeCperr { code }) => {
                    ctx.stats.ln_cperr_replies.inc();
                    outcome = ScriptOutcome::Cperr(code);
                    Reply::Send(cperr_frame(CpErr::from_code(code)))
                }
                Some(Fault::Corrupt { corruption, .. }) => {
                    ctx.stats.ln_corrupted.inc();
                    outcome = ScriptOutcome::ReplyCorrupted;
                    let (b, close) = corrupt_frame(&reply, corruption);
                    if close {
                        // Send the stump, then drop the connection.
                        record(ctx, id, script, outcome);
                        return Reply::SendThenClose(b);
                    }
                    Reply::Send(b)
                }
                _ => Reply::Send(reply),
            };
            record(ctx, id, script, outcome);
            reply
        }
        "TMSTA" => Reply::Send(run_sta(ctx, &frame.data)),
        _ => {
            ctx.stats.ln_bad_frames.inc();
            ctx.stats.ln_cperr_replies.inc();
            Reply::Send(cperr_frame(CpErr::Header))
        }
    }
}

fn record(ctx: &LnCtx, id: String, script: String, outcome: ScriptOutcome) {
    let mut g = ctx.shared.lock().unwrap_or_else(|e| e.into_inner());
    g.scripts.push(ScriptRecord {
        t: ctx.start.elapsed(),
        id,
        script,
        outcome,
    });
}

/// One client connection.
pub(crate) async fn connection(ctx: LnCtx, mut stream: TcpStream) {
    let _ = stream.set_nodelay(true);
    let mut dec = FrameDecoder::new();
    let mut buf = [0u8; 2048];
    let mut tags = ctx.tag_events.subscribe();
    loop {
        let n = tokio::select! {
            r = stream.read(&mut buf) => match r {
                Ok(0) | Err(_) => return,
                Ok(n) => n,
            },
            t = tags.recv(), if ctx.push_tags => {
                if let Ok(tag) = t {
                    let f = encode("TMSTA", &format!("01,{tag:02},true"));
                    if stream.write_all(&f).await.is_err() {
                        return;
                    }
                }
                continue;
            }
        };
        for &b in &buf[..n] {
            let Some(res) = dec.push(b) else { continue };
            ctx.stats.ln_frames.inc();
            let reply = match res {
                Ok(frame) => handle_frame(&ctx, frame).await,
                Err(e) => {
                    ctx.stats.ln_bad_frames.inc();
                    ctx.stats.ln_cperr_replies.inc();
                    Reply::Send(cperr_frame(cperr_for(&e)))
                }
            };
            match reply {
                Reply::Send(bytes) => {
                    if stream.write_all(&bytes).await.is_err() {
                        return;
                    }
                }
                Reply::SendThenClose(bytes) => {
                    let _ = stream.write_all(&bytes).await;
                    return;
                }
                Reply::Nothing => {}
                Reply::Close => return,
            }
        }
    }
}

/// Accepts Listen Node clients until the task is dropped.
pub(crate) async fn serve(listener: std::net::TcpListener, ctx: LnCtx) -> std::io::Result<()> {
    let listener = tokio::net::TcpListener::from_std(listener)?;
    loop {
        let (stream, _) = listener.accept().await?;
        let refusing = ctx
            .faults
            .active_until(Instant::now(), |f| {
                matches!(
                    f,
                    Fault::Disconnect {
                        channel: Channel::ListenNode
                    }
                )
            })
            .is_some_and(|(_, end)| end.is_some());
        if refusing {
            ctx.stats.ln_refused.inc();
            drop(stream);
            continue;
        }
        ctx.stats.ln_connections.inc();
        tokio::spawn(connection(ctx.clone(), stream));
    }
}
