//! [`Tm5Driver`]: the TM5-900 arm driver implementing [`crate::Arm`] (issue 4 "TM5-900 driver").
//!
//! One I/O thread runs a single-threaded tokio runtime with two tasks:
//! - **Modbus poller** (tokio-modbus TCP client, unit id configurable): every `1/poll_hz`
//!   reads input registers 7001..=7036 and discrete inputs 7201..=7202 (see
//!   [`super::registers`]), stamps the sample on the process clock, flags out-of-range / NaN
//!   values and publishes the latest [`TmStatus`]. Exception replies keep the connection;
//!   timeouts, malformed replies and I/O errors drop it and reconnect with doubling backoff.
//! - **Listen Node client** (TCP 5890): asks `TMSTA 00` on connect, turns mailbox commands into
//!   `TMSCT` scripts (`PTP("JPP",..)` + `QueueTag(tag,0)`, `StopAndClearBuffer()`, `Pause()`,
//!   `Resume()`), matches `TMSCT` replies by id, and tracks completion of QueueTags from
//!   `TMSTA 01,tag,true` (queried every `tag_poll_ms` for the oldest pending tag; unsolicited
//!   ones are accepted too, but a `true` for a tag neither pending nor at most the highest tag
//!   sent is ignored, `ln_stray_tags`; pending tags survive a reconnect and are queried again,
//!   `none` drops them as lost, `ln_tags_lost`). On a reconnect, motions left in the mailbox
//!   (accepted while the old connection was stuck) are dropped as stale, a `StopAndClear` there
//!   is kept and written first on the new connection. A motion accepted and then dropped unsent
//!   (stale, queue full, script did not encode) counts `commands_refused` and raises
//!   `ArmState::failed_tag`. Motion tags must be non-zero (0 = untagged, resendable).
//!
//! # Listen Node retry policy (issue 7 scenario 6: no duplicated motion)
//!
//! A `CPERR` reply does not say which packet it refers to, so the client keeps the reply
//! stream unambiguous: **one request at a time**. A script is written only when no other
//! request (script, `TMSTA 00`, `TMSTA 01` tag poll) awaits its reply, and while a script awaits
//! its reply nothing else is written — tag polls and queued commands are held. The controller
//! answers the requests of one connection in order, so the next `TMSCT` / `CPERR` on the wire
//! belongs to that script. The one exception is `StopAndClearBuffer()`: it never waits (a
//! stop is not delayed behind a motion's reply); it supersedes the queued commands and the
//! script on the wire (never resent or verified: the stop clears it anyway), and while a stop
//! awaits its reply every `CPERR` is taken as the stop's (resending a stop is harmless).
//!
//! | fault while a script awaits its reply | reaction | counters |
//! |---|---|---|
//! | `CPERR` (packet rejected: nothing queued) | resend the same script (same id) at once, at most `listen_retry_max` times; then the command fails with [`TmCommandError::RetriesExhausted`] and its tag is dropped | `ln_cperr`, `ln_resends`, `ln_scripts_sent`; `ln_retries_exhausted`, `ln_commands_failed` |
//! | `ID,ERROR;lines` (script rejected) | no resend; the command fails with [`TmCommandError::Rejected`], its tag is dropped | `ln_script_errors`, `ln_commands_failed` |
//! | no reply within `script_reply_timeout_ms` | motion: verify on the same connection with `TMSTA 01,tag` (answered after the script was handled); untagged (stop / pause / resume, idempotent): resend, bounded | `ln_timeouts`, `ln_verify_queries` |
//! | connection dropped / reply cut off | reconnect; a motion is **not** resent blindly: `TMSTA 01,tag` first; `true` / `false` (done / queued) → keep waiting for the tag; `none` → resend (bounded as above); an untagged script is resent (bounded) | `ln_disconnects`, `ln_verify_queries`, `ln_verified_queued`, `ln_resends` |
//! | `CPERR` to a verification query | ask again (at most `listen_retry_max` times), then stop verifying and leave the tag to the tag polls (never resent) | `ln_cperr`, `ln_verify_abandoned` |
//! | `TMSTA` reply missing for `script_reply_timeout_ms` | the reply order is no longer trusted: drop the connection, reconnect (and verify an open script there) | `ln_timeouts`, `ln_disconnects` |
//!
//! A motion is resent only on evidence that the controller did not queue it (CPERR, or its tag
//! unknown), so it executes at most once. Residual risk: after a connection drop the old
//! connection's unread bytes could in principle still be handled by the controller after the
//! new connection's `TMSTA 01` query; the query is the best evidence available. Failures are
//! published in [`TmStatus::last_failure`] (the mission sees a tag that never completes).
//!
//! The control thread only reads a lock-free latest-value cell and pushes into a bounded
//! `ArrayQueue`; a lost connection never blocks it (commands are refused with
//! `DeviceError::NotConnected` while the Listen Node is down).
//!
//! # Bad values and a dead I/O thread (issue 4 "Bad input and faults")
//!
//! Every sample is checked ([`StatusBlock::check`]): a joint beyond its DH limit, a NaN /
//! infinite joint or pose, a pose beyond reach set [`TmStatus::flags`],
//! `ArmState::out_of_range` and count `range_flagged`; a non-finite sample never replaces the
//! published joints or stamp. If either I/O task panics, the whole I/O thread ends (counted in
//! `io_task_failures`); a guard owned by the thread clears [`Tm5Driver::io_alive`] however it
//! ends, after which commands are refused (`NotConnected("tm5 I/O thread ended")`) and the
//! state's stamp stops advancing (the control process's arm-state age watchdog trips).

use super::config::{Tm5Config, Tm5ConfigError, Tm5Resolved};
use super::listen_node::{
    self as ln, script, CpErr, FrameDecoder, ScriptStatus, TagState, TmstaReply,
};
use super::registers::{self as reg, RangeFlags, StatusBlock};
use crate::clock::Clock;
use crate::kinematics::Tm5Kinematics;
use crate::traits::{Arm, DeviceError};
use crate::types::{ArmCommand, ArmState, Joints};
use crate::ugv::latest::{latest, LatestReader, LatestWriter};
use crossbeam::queue::ArrayQueue;
use std::cell::RefCell;
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

macro_rules! counters {
    ($($(#[$m:meta])* $name:ident),* $(,)?) => {
        /// Driver counters (atomics; written by the I/O thread).
        #[derive(Debug, Default)]
        pub struct TmCounters { $($(#[$m])* pub $name: AtomicU64,)* }
        /// Plain copy of [`TmCounters`].
        #[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
        pub struct DriverStats { $($(#[$m])* pub $name: u64,)* }
        impl TmCounters {
            pub fn snapshot(&self) -> DriverStats {
                DriverStats { $($name: self.$name.load(Ordering::Relaxed),)* }
            }
        }
    };
}

counters! {
    modbus_connects,
    modbus_connect_failures,
    modbus_polls,
    modbus_samples,
    /// Modbus exception replies (connection kept).
    modbus_exceptions,
    /// Replies that did not decode or had the wrong length.
    modbus_malformed,
    modbus_timeouts,
    /// Connection lost (I/O error / EOF).
    modbus_disconnects,
    /// Samples with a NaN / out-of-limit joint or pose.
    range_flagged,
    ln_connects,
    ln_connect_failures,
    ln_disconnects,
    /// TMSCT / TMSTA replies not received within `script_reply_timeout_ms` / socket writes
    /// that timed out.
    ln_timeouts,
    ln_frames_rx,
    /// Framing or checksum errors on received frames.
    ln_bad_frames,
    /// Well-framed replies whose content did not parse.
    ln_malformed_replies,
    ln_cperr,
    ln_scripts_sent,
    ln_scripts_ok,
    /// `ID,OK;l1;..` (accepted with warnings).
    ln_script_warnings,
    ln_script_errors,
    /// Scripts written again (after CPERR, or after a lost reply whose tag was unknown).
    ln_resends,
    /// Commands given up after `listen_retry_max` resends.
    ln_retries_exhausted,
    /// Commands that failed at the controller (ERROR reply or retries exhausted).
    ln_commands_failed,
    /// `TMSTA 01,tag` queries asking whether a script whose reply was lost got queued.
    ln_verify_queries,
    /// Verifications that found the script queued or done (not resent).
    ln_verified_queued,
    /// Verifications given up after repeated CPERR (the tag is left to the tag polls).
    ln_verify_abandoned,
    /// Commands dropped unsent because a later `StopAndClear` superseded them.
    commands_superseded,
    ln_tags_completed,
    /// Pending tags the controller no longer knows (`TMSTA 01,tag,none`, e.g. after a restart).
    ln_tags_lost,
    /// Unexpected headers or reply ids.
    ln_unexpected,
    /// `TMSTA 01,tag,true` for a tag that was not pending and above the last one sent (never
    /// raises `completed_tag`).
    ln_stray_tags,
    /// Commands refused because the Listen Node was down, the mailbox full or the I/O thread
    /// ended, or accepted and dropped unsent (stale on a reconnect, queue full, script did not
    /// encode; a dropped motion also raises `ArmState::failed_tag`).
    commands_refused,
    /// I/O tasks that ended abnormally (panicked); the I/O thread ends with them.
    io_task_failures,
    /// `StopAndClearBuffer()` written at shutdown because a motion was still pending.
    shutdown_stops,
}

/// Everything the driver knows, as one copyable snapshot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TmStatus {
    /// Latest arm state (valid when `has_sample`).
    pub arm: ArmState,
    pub has_sample: bool,
    /// Raw decoded register block of the latest sample (vendor units).
    pub block: StatusBlock,
    /// Flags of the latest sample.
    pub flags: RangeFlags,
    pub modbus_connected: bool,
    pub listen_connected: bool,
    /// Answer to `TMSTA 00` (or `false` after CPERR F1); `None` = unknown.
    pub in_listen_node: Option<bool>,
    /// Last CPERR code received.
    pub last_cperr: Option<CpErr>,
    /// First error line of the last `ID,ERROR;..` reply.
    pub last_script_error_line: Option<u16>,
    /// The last command that failed at the controller (typed; see the module doc).
    pub last_failure: Option<TmCommandError>,
    /// QueueTags sent but not yet completed.
    pub pending_tags: u8,
    /// Highest tag sent.
    pub last_sent_tag: u32,
    pub published: Duration,
    /// The I/O thread is running (set by [`Tm5Driver::status`] at the read).
    pub io_alive: bool,
}

impl Default for TmStatus {
    fn default() -> Self {
        TmStatus {
            arm: ArmState {
                stamp: Duration::ZERO,
                q_rad: [0.0; 6],
                t_b_f: nalgebra::Isometry3::identity(),
                moving: false,
                error: false,
                project_running: false,
                out_of_range: false,
                completed_tag: 0,
                failed_tag: 0,
            },
            has_sample: false,
            block: StatusBlock::default(),
            flags: RangeFlags::default(),
            modbus_connected: false,
            listen_connected: false,
            in_listen_node: None,
            last_cperr: None,
            last_script_error_line: None,
            last_failure: None,
            pending_tags: 0,
            last_sent_tag: 0,
            published: Duration::ZERO,
            io_alive: true,
        }
    }
}

/// Why a command the driver accepted failed at the controller (in [`TmStatus::last_failure`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum TmCommandError {
    /// `ID,ERROR;line..`: the controller rejected the script; not resent.
    #[error(
        "script {id} (tag {tag}) rejected by the controller (ERROR, line {line:?}); not resent"
    )]
    Rejected {
        id: u32,
        tag: u32,
        line: Option<u16>,
    },
    /// The script was not accepted after `attempts` writes (`listen_retry_max` + 1).
    #[error(
        "script {id} (tag {tag}) not accepted after {attempts} attempts (last CPERR {last_cperr:?}); listen_retry_max reached"
    )]
    RetriesExhausted {
        id: u32,
        tag: u32,
        attempts: u32,
        last_cperr: Option<CpErr>,
    },
}

/// Driver start-up errors.
#[derive(Debug, thiserror::Error)]
pub enum Tm5Error {
    #[error(transparent)]
    Config(#[from] Tm5ConfigError),
    #[error("spawning the I/O thread: {0}")]
    Spawn(#[from] std::io::Error),
}

/// The TM5-900 driver. Dropping it ends the I/O thread.
pub struct Tm5Driver {
    mailbox: Arc<ArrayQueue<ArmCommand>>,
    status: LatestReader<TmStatus>,
    counters: Arc<TmCounters>,
    listen_up: Arc<AtomicBool>,
    /// Cleared when the I/O thread ends (see [`Tm5Driver::io_alive`]).
    io_alive: Arc<AtomicBool>,
    shutdown: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    kin: Tm5Kinematics,
    motion_enabled: bool,
}

/// Owned by the I/O thread; its drop (normal end or unwinding panic) marks the driver dead.
struct IoAliveGuard {
    alive: Arc<AtomicBool>,
    listen_up: Arc<AtomicBool>,
}

impl Drop for IoAliveGuard {
    fn drop(&mut self) {
        self.listen_up.store(false, Ordering::Release);
        self.alive.store(false, Ordering::Release);
    }
}

impl Tm5Driver {
    /// Validates `cfg` and starts the I/O thread. Stamps come from `clock`.
    pub fn start(cfg: Tm5Config, clock: Arc<dyn Clock>) -> Result<Tm5Driver, Tm5Error> {
        let res = cfg.resolve()?;
        let kin = Tm5Kinematics::with_delta(cfg.delta_dh);
        let mailbox = Arc::new(ArrayQueue::new(cfg.mailbox_capacity));
        let (w, r) = latest();
        let counters = Arc::new(TmCounters::default());
        let listen_up = Arc::new(AtomicBool::new(false));
        let shutdown = Arc::new(AtomicBool::new(false));
        let io = Io {
            cfg: cfg.clone(),
            res: res.clone(),
            clock,
            kin: kin.clone(),
            mailbox: mailbox.clone(),
            out: w,
            c: counters.clone(),
            listen_up: listen_up.clone(),
            shutdown: shutdown.clone(),
            st: RefCell::new(TmStatus::default()),
        };
        let io_alive = Arc::new(AtomicBool::new(true));
        let guard = IoAliveGuard {
            alive: io_alive.clone(),
            listen_up: listen_up.clone(),
        };
        let thread = std::thread::Builder::new()
            .name("tm5-io".into())
            .spawn(move || {
                // Clears `io_alive` (and `listen_up`) however this thread ends: return or panic.
                let _guard = guard;
                let rt = match tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                {
                    Ok(rt) => rt,
                    Err(e) => {
                        tracing::error!("tm5: tokio runtime: {e}");
                        return;
                    }
                };
                let io = Rc::new(io);
                let c = io.c.clone();
                let local = tokio::task::LocalSet::new();
                local.block_on(&rt, async move {
                    let mut a = tokio::task::spawn_local(modbus_task(io.clone()));
                    let mut b = tokio::task::spawn_local(listen_task(io.clone()));
                    let (mut a_done, mut b_done) = (false, false);
                    // A task that panics ends the whole I/O thread (the other task is aborted
                    // when the LocalSet drops), so a dead poller is never mistaken for a live
                    // driver: `io_alive()` turns false and commands are refused.
                    while !(a_done && b_done) {
                        let (name, r) = tokio::select! {
                            r = &mut a, if !a_done => { a_done = true; ("modbus", r) }
                            r = &mut b, if !b_done => { b_done = true; ("listen node", r) }
                        };
                        if let Err(e) = r {
                            inc(&c.io_task_failures);
                            tracing::error!("tm5: {name} task ended abnormally: {e}");
                            return;
                        }
                    }
                });
            })?;
        Ok(Tm5Driver {
            mailbox,
            status: r,
            counters,
            listen_up,
            io_alive,
            shutdown,
            thread: Some(thread),
            kin,
            motion_enabled: res.listen.is_some(),
        })
    }

    /// Latest full status (`None` until the I/O thread published once). `io_alive` is filled
    /// in at the read: after the I/O thread ended, the rest is the last thing it published.
    pub fn status(&self) -> Option<TmStatus> {
        let alive = self.io_alive();
        self.status.get().map(|mut s| {
            s.io_alive = alive;
            s
        })
    }
    /// The I/O thread is running (false once it returned or panicked, or after `shutdown`).
    /// Lock-free: one atomic load. After its end [`Arm::state`] keeps returning the last sample,
    /// whose stamp no longer advances (the control process's arm-state age watchdog trips), and
    /// [`Arm::command`] is refused with `NotConnected`.
    pub fn io_alive(&self) -> bool {
        self.io_alive.load(Ordering::Acquire)
    }
    pub fn stats(&self) -> DriverStats {
        self.counters.snapshot()
    }
    pub fn counters(&self) -> Arc<TmCounters> {
        self.counters.clone()
    }
    pub fn kinematics(&self) -> &Tm5Kinematics {
        &self.kin
    }
    /// Ends the I/O thread and waits for it (at most one poll period + timeouts).
    pub fn shutdown(&mut self) {
        self.shutdown.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Tm5Driver {
    fn drop(&mut self) {
        self.shutdown();
    }
}

impl Arm for Tm5Driver {
    fn state(&self) -> Option<ArmState> {
        self.status.get().filter(|s| s.has_sample).map(|s| s.arm)
    }

    fn command(&mut self, cmd: ArmCommand) -> Result<(), DeviceError> {
        if let ArmCommand::MoveJoints {
            target_rad,
            speed_frac,
            tag,
        } = &cmd
        {
            if *tag == 0 {
                // Tag 0 means "untagged, safe to resend" inside the driver: a motion with it
                // could run twice.
                return Err(DeviceError::Fault("motion tag must be non-zero"));
            }
            let lim = self.kin.limits_rad();
            let ok = target_rad
                .iter()
                .zip(&lim)
                .all(|(q, (lo, hi))| q.is_finite() && q >= lo && q <= hi);
            if !ok {
                return Err(DeviceError::Fault(
                    "joint target outside limits or non-finite",
                ));
            }
            if !(speed_frac.is_finite() && *speed_frac > 0.0 && *speed_frac <= 1.0) {
                return Err(DeviceError::Fault("speed_frac must be in (0, 1]"));
            }
        }
        if !self.io_alive() {
            self.counters
                .commands_refused
                .fetch_add(1, Ordering::Relaxed);
            return Err(DeviceError::NotConnected("tm5 I/O thread ended"));
        }
        if !self.motion_enabled {
            return Err(DeviceError::NotConnected("listen node disabled in config"));
        }
        if !self.listen_up.load(Ordering::Acquire) {
            self.counters
                .commands_refused
                .fetch_add(1, Ordering::Relaxed);
            return Err(DeviceError::NotConnected("listen node"));
        }
        self.mailbox.push(cmd).map_err(|_| {
            self.counters
                .commands_refused
                .fetch_add(1, Ordering::Relaxed);
            DeviceError::MailboxFull
        })
    }
}

struct Io {
    cfg: Tm5Config,
    res: Tm5Resolved,
    clock: Arc<dyn Clock>,
    kin: Tm5Kinematics,
    mailbox: Arc<ArrayQueue<ArmCommand>>,
    out: LatestWriter<TmStatus>,
    c: Arc<TmCounters>,
    listen_up: Arc<AtomicBool>,
    shutdown: Arc<AtomicBool>,
    st: RefCell<TmStatus>,
}

fn inc(a: &AtomicU64) {
    a.fetch_add(1, Ordering::Relaxed);
}

impl Io {
    fn stopped(&self) -> bool {
        self.shutdown.load(Ordering::Acquire)
    }
    fn update(&self, f: impl FnOnce(&mut TmStatus)) {
        let mut st = self.st.borrow_mut();
        f(&mut st);
        st.published = self.clock.now();
        self.out.publish(*st);
    }
    /// Sleeps `d` in small slices so shutdown stays prompt.
    async fn nap(&self, d: Duration) {
        let end = Instant::now() + d;
        while !self.stopped() && Instant::now() < end {
            tokio::time::sleep(Duration::from_millis(10).min(end - Instant::now())).await;
        }
    }
    fn backoff(&self, cur: &mut Duration) -> Duration {
        let d = *cur;
        *cur = (*cur * 2).min(Duration::from_millis(self.cfg.reconnect_max_ms));
        d
    }
}

enum PollEnd {
    Reconnect,
    Shutdown,
}

async fn modbus_task(io: Rc<Io>) {
    use tokio_modbus::client::Reader;
    let min_backoff = Duration::from_millis(io.cfg.reconnect_min_ms);
    let mut backoff = min_backoff;
    let ct = Duration::from_millis(io.cfg.connect_timeout_ms);
    let rt = Duration::from_millis(io.cfg.request_timeout_ms);
    while !io.stopped() {
        let conn = tokio::time::timeout(
            ct,
            tokio_modbus::client::tcp::connect_slave(
                io.res.modbus,
                tokio_modbus::Slave(io.cfg.unit_id),
            ),
        )
        .await;
        let mut ctx = match conn {
            Ok(Ok(ctx)) => ctx,
            _ => {
                inc(&io.c.modbus_connect_failures);
                let d = io.backoff(&mut backoff);
                io.nap(d).await;
                continue;
            }
        };
        inc(&io.c.modbus_connects);
        backoff = min_backoff;
        io.update(|s| s.modbus_connected = true);
        let mut tick = tokio::time::interval(io.res.poll_period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut prev_q: Option<Joints> = None;
        let end = loop {
            tick.tick().await;
            if io.stopped() {
                break PollEnd::Shutdown;
            }
            inc(&io.c.modbus_polls);
            let regs = match tokio::time::timeout(
                rt,
                ctx.read_input_registers(reg::STATUS_BASE, reg::STATUS_LEN),
            )
            .await
            {
                Err(_) => {
                    inc(&io.c.modbus_timeouts);
                    break PollEnd::Reconnect;
                }
                Ok(Err(e)) => {
                    count_modbus_error(&io, &e);
                    break PollEnd::Reconnect;
                }
                Ok(Ok(Err(_exception))) => {
                    inc(&io.c.modbus_exceptions);
                    continue;
                }
                Ok(Ok(Ok(r))) => r,
            };
            let block = match StatusBlock::from_registers(&regs) {
                Ok(b) => b,
                Err(_) => {
                    inc(&io.c.modbus_malformed);
                    continue;
                }
            };
            let stamp = io.clock.now();
            let di = match tokio::time::timeout(
                rt,
                ctx.read_discrete_inputs(reg::DI_ERROR, reg::DI_LEN),
            )
            .await
            {
                Err(_) => {
                    inc(&io.c.modbus_timeouts);
                    break PollEnd::Reconnect;
                }
                Ok(Err(e)) => {
                    count_modbus_error(&io, &e);
                    break PollEnd::Reconnect;
                }
                Ok(Ok(Err(_))) => {
                    inc(&io.c.modbus_exceptions);
                    continue;
                }
                Ok(Ok(Ok(bits))) if bits.len() >= 2 => [bits[0], bits[1]],
                Ok(Ok(Ok(_))) => {
                    inc(&io.c.modbus_malformed);
                    continue;
                }
            };
            let lim_deg = io.kin.dh.map(|j| (j.lower_deg, j.upper_deg));
            let flags = block.check(&lim_deg);
            if flags.any() {
                inc(&io.c.range_flagged);
            }
            let q: Joints = block.joints_deg.map(|d| f64::from(d).to_radians());
            let finite = q.iter().all(|v| v.is_finite());
            let thr = io.cfg.moving_threshold_deg.to_radians();
            let stepped =
                prev_q.is_some_and(|p| p.iter().zip(&q).any(|(a, b)| (a - b).abs() > thr));
            inc(&io.c.modbus_samples);
            io.update(|s| {
                s.block = block;
                s.flags = flags;
                s.modbus_connected = true;
                s.arm.out_of_range = flags.any();
                if finite {
                    // A NaN joint never reaches the control process as a state.
                    s.arm.stamp = stamp;
                    s.arm.q_rad = q;
                    s.arm.t_b_f = io.kin.fk(&q);
                    s.arm.moving = stepped || s.pending_tags > 0;
                    s.arm.error = di[0];
                    s.arm.project_running = di[1];
                    s.has_sample = true;
                }
            });
            if finite {
                prev_q = Some(q);
            }
        };
        io.update(|s| s.modbus_connected = false);
        drop(ctx);
        if let PollEnd::Shutdown = end {
            break;
        }
        let d = io.backoff(&mut backoff);
        io.nap(d).await;
    }
}

fn count_modbus_error(io: &Io, e: &tokio_modbus::Error) {
    match e {
        tokio_modbus::Error::Protocol(_) => inc(&io.c.modbus_malformed),
        tokio_modbus::Error::Transport(e) if e.kind() == std::io::ErrorKind::InvalidData => {
            inc(&io.c.modbus_malformed)
        }
        tokio_modbus::Error::Transport(_) => inc(&io.c.modbus_disconnects),
    }
}

/// Where a script stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Step {
    /// To be (re)written when the wire is free.
    Send,
    /// Written; its `TMSCT` reply (or a `CPERR`) is awaited.
    AwaitReply,
    /// Its reply was lost: ask `TMSTA 01,tag` when the wire is free.
    Query,
    /// That query is awaiting its answer.
    AwaitQuery,
}

/// A script on (or about to go on) the wire.
#[derive(Clone, Debug)]
struct Inflight {
    id: u32,
    /// QueueTag of a motion; 0 = untagged (stop / pause / resume: idempotent).
    tag: u32,
    script: ln::ScriptBuf,
    step: Step,
    since: Instant,
    /// Resends decided so far (each bounded by `listen_retry_max`).
    resends: u32,
    /// Verification queries answered with CPERR.
    query_cperrs: u32,
    /// A `StopAndClear` went out behind it: never resent or verified.
    superseded: bool,
    last_cperr: Option<CpErr>,
    /// Written at least once (later writes count as resends).
    written: bool,
}

impl Inflight {
    fn new(id: u32, tag: u32, script: ln::ScriptBuf) -> Self {
        Inflight {
            id,
            tag,
            script,
            step: Step::Send,
            since: Instant::now(),
            resends: 0,
            query_cperrs: 0,
            superseded: false,
            last_cperr: None,
            written: false,
        }
    }
    fn on_wire(&self) -> bool {
        matches!(self.step, Step::AwaitReply | Step::AwaitQuery)
    }
}

/// An outstanding status query.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Poll {
    /// `TMSTA 00`
    Mode,
    /// `TMSTA 01,tag`
    Tag(u32),
}

/// Listen Node bookkeeping; survives reconnects (see [`LnSession::connection_lost`]).
struct LnSession {
    next_id: u32,
    /// Pending QueueTags (tag, sent at).
    tags: heapless::Vec<(u32, Instant), 32>,
    frame: ln::FrameBuf,
    /// Commands taken from the mailbox, not yet written (one script on the wire at a time).
    queue: std::collections::VecDeque<ArmCommand>,
    /// The (non-stop) script on the wire.
    script: Option<Inflight>,
    /// A `StopAndClear` on the wire (it does not wait for the wire).
    stop: Option<Inflight>,
    poll: Option<(Poll, Instant)>,
}

impl LnSession {
    /// Nothing awaits a reply: a new script or a tag poll may be written.
    fn wire_idle(&self) -> bool {
        self.script.is_none() && self.stop.is_none() && self.poll.is_none()
    }

    /// The connection is gone: what was on the wire is settled on the next one.
    fn connection_lost(&mut self, io: &Io) {
        for cmd in self.queue.drain(..) {
            drop_command(io, &cmd, "unsent when the listen node connection dropped");
        }
        self.poll = None;
        if self.stop.as_ref().is_some_and(Inflight::on_wire) {
            // A stop is idempotent: send it again on the new connection (bounded).
            retry(io, &mut self.stop, &mut self.tags);
        }
        if let Some(s) = self.script.as_mut() {
            if s.superseded {
                self.script = None;
            } else if s.step != Step::Send {
                if s.tag != 0 {
                    // It may have been queued: ask before resending.
                    s.step = Step::Query;
                    s.query_cperrs = 0;
                } else {
                    retry(io, &mut self.script, &mut self.tags);
                }
            }
        }
        publish_pending(io, &self.tags);
    }
}

/// A command the driver accepted is dropped unsent: counted in `commands_refused`; a motion
/// also raises `ArmState::failed_tag` (as [`fail`] does), so the mission sees the failure at
/// once instead of waiting out its motion timeout.
fn drop_command(io: &Io, cmd: &ArmCommand, why: &str) {
    inc(&io.c.commands_refused);
    if let ArmCommand::MoveJoints { tag, .. } = *cmd {
        tracing::warn!("tm5: motion (tag {tag}) dropped: {why}");
        if tag != 0 {
            io.update(|st| st.arm.failed_tag = st.arm.failed_tag.max(tag));
        }
    } else {
        tracing::warn!("tm5: {cmd:?} dropped: {why}");
    }
}

/// Takes what is left in the mailbox when a new Listen Node connection is up: motions (and
/// pause / resume) accepted while the old connection was stuck are stale and dropped
/// ([`drop_command`]); a `StopAndClear` among them is kept ([`apply_stop`]), so it is the
/// first script written on the new connection.
fn drain_mailbox_on_connect(io: &Io, sess: &mut LnSession) {
    let mut stop = false;
    while let Some(cmd) = io.mailbox.pop() {
        if matches!(cmd, ArmCommand::StopAndClear) {
            if stop {
                inc(&io.c.commands_superseded);
            }
            stop = true;
        } else {
            drop_command(io, &cmd, "stale on listen node reconnect");
        }
    }
    if stop {
        apply_stop(io, sess);
    }
}

fn publish_pending(io: &Io, tags: &heapless::Vec<(u32, Instant), 32>) {
    let pending = tags.len() as u8;
    io.update(|s| s.pending_tags = pending);
}

/// The command in `slot` failed for good: drop its tag, count and publish the typed error.
fn fail(
    io: &Io,
    slot: &mut Option<Inflight>,
    tags: &mut heapless::Vec<(u32, Instant), 32>,
    e: TmCommandError,
) {
    let Some(s) = slot.take() else { return };
    inc(&io.c.ln_commands_failed);
    tracing::warn!("tm5: {e}");
    if s.tag != 0 {
        tags.retain(|(t, _)| *t != s.tag);
    }
    let pending = tags.len() as u8;
    let tag = s.tag;
    io.update(|st| {
        st.last_failure = Some(e);
        st.pending_tags = pending;
        st.arm.failed_tag = st.arm.failed_tag.max(tag);
    });
}

/// The script in `slot` was provably not queued: resend it if the budget allows, else fail.
fn retry(io: &Io, slot: &mut Option<Inflight>, tags: &mut heapless::Vec<(u32, Instant), 32>) {
    let Some(s) = slot.as_mut() else { return };
    if s.resends < io.cfg.listen_retry_max {
        s.resends += 1;
        s.step = Step::Send;
        return;
    }
    inc(&io.c.ln_retries_exhausted);
    let e = TmCommandError::RetriesExhausted {
        id: s.id,
        tag: s.tag,
        attempts: s.resends + 1,
        last_cperr: s.last_cperr,
    };
    fail(io, slot, tags, e);
}

async fn listen_task(io: Rc<Io>) {
    let Some(addr) = io.res.listen else {
        return;
    };
    let min_backoff = Duration::from_millis(io.cfg.reconnect_min_ms);
    let mut backoff = min_backoff;
    let ct = Duration::from_millis(io.cfg.connect_timeout_ms);
    // Pending tags and an unsettled script survive a reconnect.
    let mut sess = LnSession {
        next_id: 1,
        tags: heapless::Vec::new(),
        frame: ln::FrameBuf::new(),
        queue: std::collections::VecDeque::with_capacity(io.cfg.mailbox_capacity),
        script: None,
        stop: None,
        poll: None,
    };
    while !io.stopped() {
        let stream = match tokio::time::timeout(ct, tokio::net::TcpStream::connect(addr)).await {
            Ok(Ok(s)) => s,
            _ => {
                inc(&io.c.ln_connect_failures);
                let d = io.backoff(&mut backoff);
                io.nap(d).await;
                continue;
            }
        };
        let _ = stream.set_nodelay(true);
        inc(&io.c.ln_connects);
        backoff = min_backoff;
        // Commands queued while down were refused; what is left was accepted while the old
        // connection was stuck: motions are stale (dropped, failed), a stop is kept.
        drain_mailbox_on_connect(&io, &mut sess);
        io.listen_up.store(true, Ordering::Release);
        let pending = sess.tags.len() as u8;
        io.update(|s| {
            s.listen_connected = true;
            s.in_listen_node = None;
            s.pending_tags = pending;
        });
        let shutdown = run_session(&io, stream, &mut sess).await;
        io.listen_up.store(false, Ordering::Release);
        io.update(|s| s.listen_connected = false);
        if shutdown {
            break;
        }
        sess.connection_lost(&io);
        inc(&io.c.ln_disconnects);
        let d = io.backoff(&mut backoff);
        io.nap(d).await;
    }
}

/// Returns `true` on shutdown, `false` when the connection must be re-established.
async fn run_session(io: &Io, stream: tokio::net::TcpStream, sess: &mut LnSession) -> bool {
    let (mut rd, mut wr) = stream.into_split();
    let wt = Duration::from_millis(io.cfg.request_timeout_ms);
    let reply_to = Duration::from_millis(io.cfg.script_reply_timeout_ms);
    let mut dec = FrameDecoder::new();
    let mut buf = [0u8; 1024];
    let mut cmd_tick = tokio::time::interval(Duration::from_millis(2));
    cmd_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut tag_tick = tokio::time::interval(Duration::from_millis(io.cfg.tag_poll_ms));
    tag_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);

    // A stop kept over the reconnect goes out first (it never waits for the wire).
    if let Some(s) = sess.stop.as_mut().filter(|s| s.step == Step::Send) {
        if !write_script(io, &mut wr, &mut sess.frame, s, wt).await {
            return false;
        }
    }
    if ln::encode_tmsta_query(&mut sess.frame).is_ok() {
        sess.poll = Some((Poll::Mode, Instant::now()));
        if !write_frame(io, &mut wr, &sess.frame, wt).await {
            return false;
        }
    }
    loop {
        tokio::select! {
            r = rd.read(&mut buf) => {
                let n = match r { Ok(0) | Err(_) => return false, Ok(n) => n };
                for b in &buf[..n] {
                    match dec.push(*b) {
                        None => {}
                        Some(Err(_)) => inc(&io.c.ln_bad_frames),
                        Some(Ok(f)) => { inc(&io.c.ln_frames_rx); handle_frame(io, sess, &f); }
                    }
                }
                // A CPERR or a settled script may let the next write go at once.
                if !pump(io, sess, &mut wr, wt).await { return false; }
            }
            _ = cmd_tick.tick() => {
                if io.stopped() {
                    stop_on_shutdown(io, sess, &mut wr, wt).await;
                    return true;
                }
                take_mailbox(io, sess);
                if !check_timeouts(io, sess, reply_to) { return false; }
                if !pump(io, sess, &mut wr, wt).await { return false; }
            }
            _ = tag_tick.tick(), if !sess.tags.is_empty() => {
                // Held while anything awaits its reply (and behind queued commands).
                if sess.wire_idle() && sess.queue.is_empty() {
                    let tag = sess.tags[0].0;
                    if ln::encode_tag_query(tag, &mut sess.frame).is_ok() {
                        sess.poll = Some((Poll::Tag(tag), Instant::now()));
                        if !write_frame(io, &mut wr, &sess.frame, wt).await {
                            return false;
                        }
                    }
                }
            }
        }
    }
}

/// The driver shuts down (the controller process ends or its rt thread died): a motion still
/// queued, on the wire or running on the arm would go on with nobody watching it, so the arm is
/// stopped — `StopAndClearBuffer()`, one write bounded by the write timeout, no wait for its
/// reply. A `StopAndClear` still in the mailbox is taken first. With nothing pending (the arm
/// settled at the end of a row) nothing is sent.
async fn stop_on_shutdown(
    io: &Io,
    sess: &mut LnSession,
    wr: &mut tokio::net::tcp::OwnedWriteHalf,
    wt: Duration,
) {
    take_mailbox(io, sess);
    let motion_pending = !sess.tags.is_empty() || sess.script.is_some() || !sess.queue.is_empty();
    if motion_pending && sess.stop.is_none() {
        apply_stop(io, sess);
    }
    if let Some(s) = sess.stop.as_mut().filter(|s| s.step == Step::Send) {
        inc(&io.c.shutdown_stops);
        let _ = write_script(io, wr, &mut sess.frame, s, wt).await;
    }
}

/// Moves mailbox commands into the session queue; a `StopAndClear` supersedes what is queued
/// and the script on the wire, and is written without waiting for the wire ([`apply_stop`]).
fn take_mailbox(io: &Io, sess: &mut LnSession) {
    while let Some(cmd) = io.mailbox.pop() {
        if matches!(cmd, ArmCommand::StopAndClear) {
            apply_stop(io, sess);
            continue;
        }
        if sess.queue.len() >= io.cfg.mailbox_capacity {
            drop_command(io, &cmd, "command queue full behind an unanswered script");
            continue;
        }
        sess.queue.push_back(cmd);
    }
}

/// A `StopAndClear`: supersedes the queued commands and the script on the wire, clears the
/// pending tags and queues the stop script (unless one is already out).
fn apply_stop(io: &Io, sess: &mut LnSession) {
    for _ in sess.queue.drain(..) {
        inc(&io.c.commands_superseded);
    }
    if let Some(s) = sess.script.as_mut() {
        if s.on_wire() {
            s.superseded = true;
        } else {
            // Not on the wire (awaiting a resend or a verification): never send it.
            sess.script = None;
        }
    }
    // Queued motion is gone: pending tags will never complete.
    sess.tags.clear();
    publish_pending(io, &sess.tags);
    if sess.stop.is_some() {
        // One stop on the wire covers this one.
        inc(&io.c.commands_superseded);
        return;
    }
    let mut txt = ln::ScriptBuf::new();
    if script::stop_and_clear_buffer(&mut txt).is_err() {
        inc(&io.c.commands_refused);
        return;
    }
    let id = sess.next_id;
    sess.next_id = sess.next_id.wrapping_add(1).max(1);
    sess.stop = Some(Inflight::new(id, 0, txt));
}

/// Reply timeouts (see the module doc). `false` = drop the connection.
fn check_timeouts(io: &Io, sess: &mut LnSession, reply_to: Duration) -> bool {
    if sess
        .stop
        .as_ref()
        .is_some_and(|s| s.step == Step::AwaitReply && s.since.elapsed() > reply_to)
    {
        inc(&io.c.ln_timeouts);
        retry(io, &mut sess.stop, &mut sess.tags);
    }
    if let Some(s) = sess.script.as_mut() {
        if s.on_wire() && s.since.elapsed() > reply_to {
            inc(&io.c.ln_timeouts);
            if s.superseded {
                sess.script = None;
            } else if s.step == Step::AwaitQuery {
                // The query went unanswered too: settle it on a fresh connection.
                return false;
            } else if s.tag != 0 {
                // Same connection: the controller answers the query after handling the script.
                s.step = Step::Query;
                s.query_cperrs = 0;
            } else {
                retry(io, &mut sess.script, &mut sess.tags);
            }
        }
    }
    if sess.poll.is_some_and(|(_, t)| t.elapsed() > reply_to) {
        inc(&io.c.ln_timeouts);
        return false;
    }
    true
}

/// Writes `s` (first time or resend). `false` = the connection is broken.
async fn write_script(
    io: &Io,
    wr: &mut tokio::net::tcp::OwnedWriteHalf,
    frame: &mut ln::FrameBuf,
    s: &mut Inflight,
    wt: Duration,
) -> bool {
    let mut id_txt: heapless::String<12> = heapless::String::new();
    let _ = core::fmt::Write::write_fmt(&mut id_txt, format_args!("{}", s.id));
    if ln::encode_tmsct(&id_txt, &s.script, frame).is_err() {
        // Checked when the command was taken (same id and text): cannot happen. Treated as an
        // unanswered write, so the reply timeout settles it (bounded).
        s.step = Step::AwaitReply;
        s.since = Instant::now();
        return true;
    }
    if s.written {
        inc(&io.c.ln_resends);
    }
    inc(&io.c.ln_scripts_sent);
    s.written = true;
    // On the wire from here on, even if the write fails half-way (then: verify, not resend).
    s.step = Step::AwaitReply;
    s.since = Instant::now();
    write_frame(io, wr, frame, wt).await
}

/// Performs every write the state allows: a stop at once; a (re)send or verification query
/// when nothing else awaits a reply; then the next queued command when the wire is idle.
async fn pump(
    io: &Io,
    sess: &mut LnSession,
    wr: &mut tokio::net::tcp::OwnedWriteHalf,
    wt: Duration,
) -> bool {
    if let Some(s) = sess.stop.as_mut().filter(|s| s.step == Step::Send) {
        if !write_script(io, wr, &mut sess.frame, s, wt).await {
            return false;
        }
    }
    let others_busy = sess.poll.is_some() || sess.stop.is_some();
    if !others_busy {
        if let Some(s) = sess.script.as_mut() {
            match s.step {
                Step::Send => {
                    if !write_script(io, wr, &mut sess.frame, s, wt).await {
                        return false;
                    }
                }
                Step::Query => {
                    if ln::encode_tag_query(s.tag, &mut sess.frame).is_ok() {
                        inc(&io.c.ln_verify_queries);
                        s.step = Step::AwaitQuery;
                        s.since = Instant::now();
                        if !write_frame(io, wr, &sess.frame, wt).await {
                            return false;
                        }
                    }
                }
                Step::AwaitReply | Step::AwaitQuery => {}
            }
        }
    }
    while sess.wire_idle() {
        let Some(cmd) = sess.queue.pop_front() else {
            break;
        };
        let Some(txt) = build_script(io, &cmd) else {
            drop_command(io, &cmd, "script did not build");
            continue;
        };
        let id = sess.next_id;
        let mut id_txt: heapless::String<12> = heapless::String::new();
        let _ = core::fmt::Write::write_fmt(&mut id_txt, format_args!("{id}"));
        if ln::encode_tmsct(&id_txt, &txt, &mut sess.frame).is_err() {
            drop_command(io, &cmd, "script did not encode");
            continue;
        }
        sess.next_id = sess.next_id.wrapping_add(1).max(1);
        let tag = match cmd {
            ArmCommand::MoveJoints { tag, .. } => tag,
            _ => 0,
        };
        let now = Instant::now();
        if tag != 0
            && !sess.tags.iter().any(|(t, _)| *t == tag)
            && sess.tags.push((tag, now)).is_err()
        {
            sess.tags.remove(0);
            let _ = sess.tags.push((tag, now));
        }
        let pending = sess.tags.len() as u8;
        io.update(|s| {
            s.pending_tags = pending;
            if tag != 0 {
                s.last_sent_tag = s.last_sent_tag.max(tag);
            }
        });
        let s = sess.script.insert(Inflight::new(id, tag, txt));
        if !write_script(io, wr, &mut sess.frame, s, wt).await {
            return false;
        }
    }
    true
}

async fn write_frame(
    io: &Io,
    wr: &mut tokio::net::tcp::OwnedWriteHalf,
    frame: &[u8],
    t: Duration,
) -> bool {
    match tokio::time::timeout(t, wr.write_all(frame)).await {
        Ok(Ok(())) => true,
        Ok(Err(_)) => false,
        Err(_) => {
            inc(&io.c.ln_timeouts);
            false
        }
    }
}

fn build_script(io: &Io, cmd: &ArmCommand) -> Option<ln::ScriptBuf> {
    let mut s = ln::ScriptBuf::new();
    let r = match cmd {
        ArmCommand::MoveJoints {
            target_rad,
            speed_frac,
            tag,
        } => {
            let deg = target_rad.map(f64::to_degrees);
            let pct = (speed_frac * 100.0).round().clamp(1.0, 100.0) as u8;
            script::ptp_jpp(
                &mut s,
                &deg,
                pct,
                io.cfg.accel_ms,
                io.cfg.blend_pct,
                io.cfg.fine,
            )
            .and_then(|_| script::newline(&mut s))
            .and_then(|_| script::queue_tag(&mut s, *tag, false))
        }
        ArmCommand::StopAndClear => script::stop_and_clear_buffer(&mut s),
        ArmCommand::Pause => script::pause(&mut s),
        ArmCommand::Resume => script::resume(&mut s),
    };
    r.ok().map(|_| s)
}

fn handle_frame(io: &Io, sess: &mut LnSession, f: &ln::LnFrame) {
    match f.header.as_str() {
        "TMSCT" => {
            let Ok(rep) = ln::parse_tmsct_reply(&f.data) else {
                inc(&io.c.ln_malformed_replies);
                return;
            };
            let id: Option<u32> = rep.id.parse().ok();
            let is = |s: &Option<Inflight>| s.as_ref().is_some_and(|s| Some(s.id) == id);
            let is_stop = is(&sess.stop);
            if !is_stop && !is(&sess.script) {
                inc(&io.c.ln_unexpected);
                return;
            }
            let slot = if is_stop {
                &mut sess.stop
            } else {
                &mut sess.script
            };
            let Some(s) = slot.as_ref() else { return };
            let (sid, tag, superseded) = (s.id, s.tag, s.superseded);
            if s.step == Step::AwaitQuery {
                // A late reply while its verification query is out: that answer still comes.
                sess.poll = Some((Poll::Tag(tag), s.since));
            }
            match rep.status {
                ScriptStatus::Ok => {
                    inc(&io.c.ln_scripts_ok);
                    if !rep.lines.is_empty() {
                        inc(&io.c.ln_script_warnings);
                    }
                    *slot = None;
                }
                ScriptStatus::Error => {
                    inc(&io.c.ln_script_errors);
                    let line = rep.lines.first().copied();
                    io.update(|s| s.last_script_error_line = line);
                    if superseded {
                        *slot = None;
                    } else {
                        // The script was rejected (nothing queued): no resend.
                        fail(
                            io,
                            slot,
                            &mut sess.tags,
                            TmCommandError::Rejected { id: sid, tag, line },
                        );
                    }
                }
            }
        }
        "TMSTA" => match ln::parse_tmsta(&f.data) {
            Ok(TmstaReply::InListenNode { entered, .. }) => {
                if matches!(sess.poll, Some((Poll::Mode, _))) {
                    sess.poll = None;
                }
                io.update(|s| s.in_listen_node = Some(entered));
            }
            Ok(TmstaReply::TagStatus { tag, status }) => {
                if matches!(sess.poll, Some((Poll::Tag(t), _)) if t == tag) {
                    sess.poll = None;
                }
                if let Some(s) = sess
                    .script
                    .as_mut()
                    .filter(|s| s.step == Step::AwaitQuery && s.tag == tag)
                {
                    if s.superseded {
                        sess.script = None;
                        return;
                    }
                    if status == TagState::Unknown {
                        // Provably not queued: resend (bounded).
                        retry(io, &mut sess.script, &mut sess.tags);
                        return;
                    }
                    // Queued or done: never resent; the tag is tracked as usual.
                    inc(&io.c.ln_verified_queued);
                    sess.script = None;
                }
                tag_status(io, sess, tag, status);
            }
            Ok(TmstaReply::Other { .. }) => inc(&io.c.ln_unexpected),
            Err(_) => inc(&io.c.ln_malformed_replies),
        },
        "CPERR" => match ln::parse_cperr(&f.data) {
            Ok(code) => {
                inc(&io.c.ln_cperr);
                io.update(|s| {
                    s.last_cperr = Some(code);
                    if code == CpErr::NotInListenNode {
                        s.in_listen_node = Some(false);
                    }
                });
                on_cperr(io, sess, code);
            }
            Err(_) => inc(&io.c.ln_malformed_replies),
        },
        _ => inc(&io.c.ln_unexpected),
    }
}

/// Attributes a CPERR to the one request it can belong to (see the module doc).
fn on_cperr(io: &Io, sess: &mut LnSession, code: CpErr) {
    if let Some(s) = sess.stop.as_mut().filter(|s| s.step == Step::AwaitReply) {
        s.last_cperr = Some(code);
        retry(io, &mut sess.stop, &mut sess.tags);
        return;
    }
    if let Some(s) = sess.script.as_mut() {
        match s.step {
            Step::AwaitReply if s.superseded => {
                sess.script = None;
                return;
            }
            Step::AwaitReply => {
                // Rejected packet: nothing was queued.
                s.last_cperr = Some(code);
                retry(io, &mut sess.script, &mut sess.tags);
                return;
            }
            Step::AwaitQuery => {
                s.query_cperrs += 1;
                if s.query_cperrs <= io.cfg.listen_retry_max && !s.superseded {
                    s.step = Step::Query;
                } else {
                    // Cannot tell whether it was queued: never resend; the tag polls decide.
                    inc(&io.c.ln_verify_abandoned);
                    sess.script = None;
                }
                return;
            }
            Step::Send | Step::Query => {}
        }
    }
    if sess.poll.is_some() {
        // The status query was rejected.
        sess.poll = None;
    }
}

/// Tag bookkeeping from a `TMSTA 01,tag,status` (answer to a poll or unsolicited).
fn tag_status(io: &Io, sess: &mut LnSession, tag: u32, status: TagState) {
    if status == TagState::Unknown && sess.tags.iter().any(|(t, _)| *t == tag) {
        sess.tags.retain(|(t, _)| *t != tag);
        inc(&io.c.ln_tags_lost);
        publish_pending(io, &sess.tags);
    }
    if status == TagState::Done {
        let was_pending = sess.tags.iter().any(|(t, _)| *t == tag);
        sess.tags.retain(|(t, _)| *t != tag);
        if was_pending {
            inc(&io.c.ln_tags_completed);
        }
        // A tag never sent (above the last one sent, not pending) must not make later moves
        // look complete.
        let known = was_pending || tag <= io.st.borrow().last_sent_tag;
        if !known {
            inc(&io.c.ln_stray_tags);
            tracing::warn!("tm5: TMSTA 01 reports tag {tag} done, never sent; ignored");
        }
        let pending = sess.tags.len() as u8;
        io.update(|s| {
            if known {
                s.arm.completed_tag = s.arm.completed_tag.max(tag);
            }
            s.pending_tags = pending;
            s.arm.moving = pending > 0;
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn io() -> Io {
        let cfg = Tm5Config {
            modbus_addr: "127.0.0.1:1".into(),
            listen_node_addr: Some("127.0.0.1:2".into()),
            mailbox_capacity: 4,
            ..Default::default()
        };
        let res = cfg.resolve().unwrap();
        let (w, _r) = latest();
        Io {
            kin: Tm5Kinematics::with_delta(cfg.delta_dh),
            mailbox: Arc::new(ArrayQueue::new(cfg.mailbox_capacity)),
            cfg,
            res,
            clock: Arc::new(crate::RealClock::new()),
            out: w,
            c: Arc::new(TmCounters::default()),
            listen_up: Arc::new(AtomicBool::new(false)),
            shutdown: Arc::new(AtomicBool::new(false)),
            st: RefCell::new(TmStatus::default()),
        }
    }

    fn sess(io: &Io) -> LnSession {
        LnSession {
            next_id: 1,
            tags: heapless::Vec::new(),
            frame: ln::FrameBuf::new(),
            queue: std::collections::VecDeque::with_capacity(io.cfg.mailbox_capacity),
            script: None,
            stop: None,
            poll: None,
        }
    }

    fn mv(tag: u32) -> ArmCommand {
        ArmCommand::MoveJoints {
            target_rad: [0.0; 6],
            speed_frac: 1.0,
            tag,
        }
    }

    fn script_on_wire(tag: u32) -> Inflight {
        let mut s = Inflight::new(7, tag, ln::ScriptBuf::new());
        s.step = Step::AwaitReply;
        s.written = true;
        s
    }

    /// A stop accepted while the old connection was stuck survives the reconnect drain (same
    /// handling as `take_mailbox`); stale motions are dropped, counted and failed.
    #[test]
    fn reconnect_drain_keeps_stop_and_fails_stale_motions() {
        let io = io();
        let mut sess = sess(&io);
        sess.script = Some(script_on_wire(3));
        sess.tags.push((3, Instant::now())).unwrap();
        io.mailbox.push(mv(4)).unwrap();
        io.mailbox.push(ArmCommand::StopAndClear).unwrap();
        io.mailbox.push(mv(5)).unwrap();
        drain_mailbox_on_connect(&io, &mut sess);
        assert!(io.mailbox.is_empty());
        let stop = sess.stop.as_ref().expect("stop kept");
        assert_eq!((stop.tag, stop.step), (0, Step::Send));
        assert_eq!(stop.script.as_str(), "StopAndClearBuffer()");
        assert!(
            sess.script.as_ref().unwrap().superseded,
            "stop supersedes it"
        );
        assert!(sess.tags.is_empty(), "stop clears pending tags");
        let c = io.c.snapshot();
        assert_eq!(c.commands_refused, 2, "{c:?}");
        let st = *io.st.borrow();
        assert_eq!(st.arm.failed_tag, 5);
        assert_eq!(st.pending_tags, 0);
    }

    #[test]
    fn reconnect_drain_without_stop_sends_nothing() {
        let io = io();
        let mut sess = sess(&io);
        io.mailbox.push(mv(9)).unwrap();
        io.mailbox.push(ArmCommand::Pause).unwrap();
        drain_mailbox_on_connect(&io, &mut sess);
        assert!(sess.stop.is_none() && sess.queue.is_empty());
        assert_eq!(io.c.snapshot().commands_refused, 2);
        assert_eq!(io.st.borrow().arm.failed_tag, 9);
    }

    /// A motion dropped because the session queue is full raises `failed_tag` at once.
    #[test]
    fn queue_full_drop_fails_the_motion() {
        let io = io();
        let mut sess = sess(&io);
        for t in 1..=4 {
            sess.queue.push_back(mv(t));
        }
        io.mailbox.push(mv(11)).unwrap();
        take_mailbox(&io, &mut sess);
        assert_eq!(sess.queue.len(), 4);
        assert_eq!(io.c.snapshot().commands_refused, 1);
        assert_eq!(io.st.borrow().arm.failed_tag, 11);
        // A stop still goes through the same handling.
        io.mailbox.push(ArmCommand::StopAndClear).unwrap();
        take_mailbox(&io, &mut sess);
        assert!(sess.queue.is_empty() && sess.stop.is_some());
        assert_eq!(io.c.snapshot().commands_superseded, 4);
    }

    /// Dropped on the connection loss (unsent in the session queue): failed too.
    #[test]
    fn connection_lost_queue_drop_fails_the_motion() {
        let io = io();
        let mut sess = sess(&io);
        sess.queue.push_back(mv(6));
        sess.connection_lost(&io);
        assert_eq!(io.c.snapshot().commands_refused, 1);
        assert_eq!(io.st.borrow().arm.failed_tag, 6);
    }

    /// The build / encode failure path uses the same helper.
    #[test]
    fn drop_command_raises_failed_tag_monotonically() {
        let io = io();
        drop_command(&io, &mv(8), "test");
        drop_command(&io, &mv(3), "test");
        drop_command(&io, &ArmCommand::Resume, "test");
        assert_eq!(io.c.snapshot().commands_refused, 3);
        assert_eq!(io.st.borrow().arm.failed_tag, 8);
    }

    /// `TMSTA 01,999999,true` for a tag never sent must not raise `completed_tag`.
    #[test]
    fn stray_done_tag_does_not_complete() {
        let io = io();
        let mut sess = sess(&io);
        io.update(|s| s.last_sent_tag = 2);
        sess.tags.push((2, Instant::now())).unwrap();
        tag_status(&io, &mut sess, 999_999, TagState::Done);
        assert_eq!(io.st.borrow().arm.completed_tag, 0);
        assert_eq!(io.c.snapshot().ln_stray_tags, 1);
        assert_eq!(sess.tags.len(), 1);
        // Pending, or at most the last tag sent: accepted.
        tag_status(&io, &mut sess, 2, TagState::Done);
        assert_eq!(io.st.borrow().arm.completed_tag, 2);
        tag_status(&io, &mut sess, 1, TagState::Done);
        assert_eq!(io.st.borrow().arm.completed_tag, 2);
        let c = io.c.snapshot();
        assert_eq!((c.ln_stray_tags, c.ln_tags_completed), (1, 1));
    }
}
