//! The mock TM5-900's Modbus TCP status server (tokio-modbus `tcp-server`), register map of
//! `hal::tm::registers` (issue 4): input registers 7001-7036 (float32 BE), discrete inputs
//! 7201/7202, coils 7104/7105. Faults: stall / delay (replies held back), drop (no reply),
//! disconnect (connection closed; refused during a window), exception replies, short replies
//! and byte-level corruption of the reply ADU through [`FaultyStream`].

use super::TmShared;
use crate::fault_plan::{Channel, Corruption, Fault, FaultSchedule};
use crate::stats::MockTmStats;
use hal::tm::registers as reg;
use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Instant;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::TcpStream;
use tokio_modbus::server::tcp::Server;
use tokio_modbus::{ExceptionCode, Request, Response, SlaveRequest};

/// Per-connection fault switches shared by the service and its stream.
#[derive(Debug, Default)]
struct ConnCtl {
    kill: AtomicBool,
    corrupt_next: Mutex<Option<Corruption>>,
}

/// A `TcpStream` whose next reply can be damaged and which can be killed from the service.
struct FaultyStream {
    inner: TcpStream,
    ctl: Arc<ConnCtl>,
    pending: Vec<u8>,
    pending_off: usize,
    reported: usize,
    kill_after_pending: bool,
}

fn corrupt_adu(bytes: &[u8], c: Corruption) -> (Vec<u8>, bool) {
    let mut b = bytes.to_vec();
    let mut kill = false;
    match c {
        Corruption::BadTransactionId if b.len() >= 2 => {
            b[0] ^= 0x5A;
            b[1] ^= 0xA5;
        }
        Corruption::BadProtocolId if b.len() >= 4 => {
            b[2] = 0x12;
            b[3] = 0x34;
        }
        Corruption::BadLength if b.len() >= 6 => {
            let len = u16::from_be_bytes([b[4], b[5]]).wrapping_add(4);
            b[4..6].copy_from_slice(&len.to_be_bytes());
        }
        Corruption::Truncated => {
            b.truncate(bytes.len() / 2);
            kill = true;
        }
        _ => {
            // Garbage (and anything without a Modbus meaning): a deterministic byte soup.
            for (i, x) in b.iter_mut().enumerate() {
                *x = (i as u8).wrapping_mul(37).wrapping_add(0xA7);
            }
        }
    }
    (b, kill)
}

impl AsyncRead for FaultyStream {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        if self.ctl.kill.load(Ordering::Acquire) {
            return Poll::Ready(Err(io::ErrorKind::ConnectionAborted.into()));
        }
        Pin::new(&mut self.inner).poll_read(cx, buf)
    }
}

impl AsyncWrite for FaultyStream {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        let this = &mut *self;
        if this.ctl.kill.load(Ordering::Acquire) {
            return Poll::Ready(Err(io::ErrorKind::BrokenPipe.into()));
        }
        if this.pending.is_empty() {
            let c = this
                .ctl
                .corrupt_next
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .take();
            match c {
                None => return Pin::new(&mut this.inner).poll_write(cx, buf),
                Some(c) => {
                    let (bytes, kill) = corrupt_adu(buf, c);
                    this.pending = bytes;
                    this.pending_off = 0;
                    this.reported = buf.len();
                    this.kill_after_pending = kill;
                }
            }
        }
        while this.pending_off < this.pending.len() {
            match Pin::new(&mut this.inner).poll_write(cx, &this.pending[this.pending_off..]) {
                Poll::Ready(Ok(n)) => this.pending_off += n,
                Poll::Ready(Err(e)) => return Poll::Ready(Err(e)),
                Poll::Pending => return Poll::Pending,
            }
        }
        this.pending.clear();
        if this.kill_after_pending {
            this.ctl.kill.store(true, Ordering::Release);
        }
        Poll::Ready(Ok(this.reported))
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

/// The per-connection Modbus service.
struct TmService {
    shared: Arc<Mutex<TmShared>>,
    faults: Arc<FaultSchedule>,
    stats: Arc<MockTmStats>,
    ctl: Arc<ConnCtl>,
    unit_id: u8,
}

type BoxFut = Pin<Box<dyn Future<Output = Result<Option<Response>, ExceptionCode>> + Send>>;

fn in_range(addr: u16, cnt: u16, base: u16, len: u16) -> bool {
    cnt >= 1 && addr >= base && u32::from(addr) + u32::from(cnt) <= u32::from(base) + u32::from(len)
}

/// J2 as the mock reports it during a `JointBeyondLimit` window (limit +-180 deg).
const J2_BEYOND_LIMIT_DEG: f32 = 200.0;

/// Answers one request from the register image (no faults but `short` and `beyond_limit`).
fn answer(
    shared: &TmShared,
    req: &Request<'_>,
    short: bool,
    beyond_limit: bool,
) -> Result<Response, ExceptionCode> {
    let cut = |n: u16| if short { n.saturating_sub(1) } else { n };
    match req {
        Request::ReadInputRegisters(addr, cnt) => {
            if !in_range(*addr, *cnt, reg::STATUS_BASE, reg::STATUS_LEN) {
                return Err(ExceptionCode::IllegalDataAddress);
            }
            let mut status = shared.status;
            if beyond_limit {
                status.joints_deg[1] = J2_BEYOND_LIMIT_DEG;
            }
            let regs = status.to_registers();
            let off = usize::from(addr - reg::STATUS_BASE);
            let n = usize::from(cut(*cnt));
            Ok(Response::ReadInputRegisters(regs[off..off + n].to_vec()))
        }
        Request::ReadDiscreteInputs(addr, cnt) => {
            if !in_range(*addr, *cnt, reg::DI_ERROR, reg::DI_LEN) {
                return Err(ExceptionCode::IllegalDataAddress);
            }
            let bits = [shared.error_now, shared.project_running];
            let off = usize::from(addr - reg::DI_ERROR);
            // A short reply for a bit read: drop to zero bits (the byte count becomes 0).
            let n = if short { 0 } else { usize::from(*cnt) };
            Ok(Response::ReadDiscreteInputs(bits[off..off + n].to_vec()))
        }
        Request::ReadCoils(addr, cnt) => {
            if !in_range(*addr, *cnt, reg::COIL_PLAY_PAUSE, 2) {
                return Err(ExceptionCode::IllegalDataAddress);
            }
            let off = usize::from(addr - reg::COIL_PLAY_PAUSE);
            let n = if short { 0 } else { usize::from(*cnt) };
            Ok(Response::ReadCoils(shared.coils[off..off + n].to_vec()))
        }
        _ => Err(ExceptionCode::IllegalFunction),
    }
}

/// Applies a coil write to the model: 7104 = play/pause toggle, 7105 = stop project.
fn write_coil(shared: &mut TmShared, addr: u16, on: bool) -> Result<Response, ExceptionCode> {
    match addr {
        reg::COIL_PLAY_PAUSE => {
            if on && !shared.coils[0] {
                if shared.arm.paused() {
                    shared.arm.resume();
                } else {
                    shared.arm.pause();
                }
            }
            shared.coils[0] = on;
        }
        reg::COIL_STOP => {
            if on {
                shared.arm.stop_and_clear();
                shared.project_running = false;
                shared.in_listen_node = false;
            }
            shared.coils[1] = on;
        }
        _ => return Err(ExceptionCode::IllegalDataAddress),
    }
    Ok(Response::WriteSingleCoil(addr, on))
}

fn is_modbus_window(f: &Fault) -> bool {
    matches!(
        f,
        Fault::Stall {
            channel: Channel::Modbus
        }
    )
}

fn is_modbus_message(f: &Fault) -> bool {
    match f {
        Fault::Drop { .. } | Fault::Disconnect { .. } | Fault::ModbusException { .. } => true,
        Fault::Corrupt { corruption, .. } => matches!(
            corruption,
            Corruption::BadTransactionId
                | Corruption::BadProtocolId
                | Corruption::BadLength
                | Corruption::ShortReply
                | Corruption::Truncated
                | Corruption::Garbage
        ),
        _ => false,
    }
}

impl tokio_modbus::server::Service for TmService {
    type Request = SlaveRequest<'static>;
    type Response = Option<Response>;
    type Exception = ExceptionCode;
    type Future = BoxFut;

    fn call(&self, req: Self::Request) -> Self::Future {
        let shared = self.shared.clone();
        let faults = self.faults.clone();
        let stats = self.stats.clone();
        let ctl = self.ctl.clone();
        let unit_id = self.unit_id;
        Box::pin(async move {
            stats.modbus_requests.inc();
            let now = Instant::now();
            if let Some((_, end)) = faults.active_until(now, is_modbus_window) {
                stats.modbus_stalled.inc();
                match end {
                    Some(end) => tokio::time::sleep_until(end.into()).await,
                    None => std::future::pending::<()>().await,
                }
            }
            if let Some((Fault::Delay { delay_ms, .. }, _)) = faults.active_until(now, |f| {
                matches!(
                    f,
                    Fault::Delay {
                        channel: Channel::Modbus,
                        ..
                    }
                )
            }) {
                tokio::time::sleep(std::time::Duration::from_millis(delay_ms)).await;
            }
            if req.slave != unit_id {
                stats.modbus_exceptions.inc();
                return Err(ExceptionCode::GatewayTargetDevice);
            }
            let mut short = false;
            match faults.take(Channel::Modbus, Instant::now(), is_modbus_message) {
                Some(Fault::Drop { .. }) => {
                    stats.modbus_dropped.inc();
                    return Ok(None);
                }
                Some(Fault::Disconnect { .. }) => {
                    stats.modbus_disconnects.inc();
                    ctl.kill.store(true, Ordering::Release);
                    return Ok(None);
                }
                Some(Fault::ModbusException { code }) => {
                    stats.modbus_exceptions.inc();
                    return Err(ExceptionCode::new(code));
                }
                Some(Fault::Corrupt { corruption, .. }) => {
                    stats.modbus_corrupted.inc();
                    if corruption == Corruption::ShortReply {
                        short = true;
                    } else {
                        *ctl.corrupt_next.lock().unwrap_or_else(|e| e.into_inner()) =
                            Some(corruption);
                    }
                }
                _ => {}
            }
            let beyond_limit = faults
                .active(Instant::now(), |f| {
                    matches!(
                        f,
                        Fault::Corrupt {
                            channel: Channel::Modbus,
                            corruption: Corruption::JointBeyondLimit
                        }
                    )
                })
                .is_some();
            if beyond_limit {
                stats.modbus_corrupted.inc();
            }
            let mut g = shared.lock().unwrap_or_else(|e| e.into_inner());
            let r = match &req.request {
                Request::WriteSingleCoil(addr, on) => {
                    stats.coil_writes.inc();
                    write_coil(&mut g, *addr, *on)
                }
                other => answer(&g, other, short, beyond_limit),
            };
            drop(g);
            match r {
                Ok(resp) => {
                    stats.modbus_replies.inc();
                    Ok(Some(resp))
                }
                Err(e) => {
                    stats.modbus_exceptions.inc();
                    Err(e)
                }
            }
        })
    }
}

/// Serves Modbus TCP on `listener` until `shutdown` resolves.
pub(crate) async fn serve(
    listener: std::net::TcpListener,
    shared: Arc<Mutex<TmShared>>,
    faults: Arc<FaultSchedule>,
    stats: Arc<MockTmStats>,
    unit_id: u8,
    shutdown: impl Future<Output = ()> + Send + Sync + 'static,
) -> io::Result<()> {
    let listener = tokio::net::TcpListener::from_std(listener)?;
    let server = Server::new(listener);
    let on_connected = |stream: TcpStream, _addr: SocketAddr| {
        let shared = shared.clone();
        let faults = faults.clone();
        let stats = stats.clone();
        async move {
            // During a disconnect window the peer is "gone": refuse (close at once).
            let refusing = faults
                .active_until(Instant::now(), |f| {
                    matches!(
                        f,
                        Fault::Disconnect {
                            channel: Channel::Modbus
                        }
                    )
                })
                .is_some_and(|(_, end)| end.is_some());
            if refusing {
                stats.modbus_refused.inc();
                return Ok(None);
            }
            stats.modbus_connections.inc();
            let _ = stream.set_nodelay(true);
            let ctl = Arc::new(ConnCtl::default());
            let svc = TmService {
                shared,
                faults,
                stats,
                ctl: ctl.clone(),
                unit_id,
            };
            let stream = FaultyStream {
                inner: stream,
                ctl,
                pending: Vec::new(),
                pending_off: 0,
                reported: 0,
                kill_after_pending: false,
            };
            Ok(Some((svc, stream)))
        }
    };
    server
        .serve_until(&on_connected, |_e| {}, shutdown)
        .await
        .map(|_| ())
}
