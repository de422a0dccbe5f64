//! The logger thread (ARCHITECTURE.md "logger thread: postcard records -> flight log").
//!
//! * The rt thread pushes fixed-size [`Telemetry`] into a bounded lock-free
//!   `crossbeam::queue::ArrayQueue` it shares with the logger (`push` never allocates, never
//!   blocks, never makes a syscall; a full queue is the rt side's counted drop).
//! * Non-rt threads send larger [`Record`]s through [`LogHandle`] (an unbounded channel: they may
//!   allocate and are never the rt thread).
//! * Ordering: telemetry is written in queue order. A record sent with [`LogHandle::log_at`]`(t, ..)`
//!   is held until telemetry with time `>= t` has been popped (or the log closes) and written just
//!   before it, so the file is ordered by mission time. On the virtual clock, where a job result
//!   of virtual time `t` is produced before the rt thread runs the tick at `t`, this makes the
//!   file byte-identical run to run. [`LogHandle::log`] writes at the next drain (use it before
//!   the rt thread starts and after it stops).
//!
//! ## Durability (fsync policy)
//! After every drained batch the buffered bytes are written to the OS (`write(2)`), so a killed
//! or crashed process loses at most the records still in the queue; the framing makes a record
//! cut mid-write invisible to the reader. `sync_data` (protection against power loss) follows
//! `logging.fsync`: `never`, `interval` (every `fsync_interval_ms` while records arrive, and at
//! close) or `on_close`.

use super::frame::{encode_frame, MAGIC};
use super::record::{telemetry_time, Record};
use super::LogError;
use crate::config::{FsyncPolicy, LoggingConfig};
use crate::telemetry::Telemetry;
use crossbeam::channel::{Receiver, Sender};
use crossbeam::queue::ArrayQueue;
use std::collections::VecDeque;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Logger options (see [`FlightLogOptions::from_config`]).
#[derive(Clone, Debug, PartialEq)]
pub struct FlightLogOptions {
    pub fsync: FsyncPolicy,
    pub fsync_interval: Duration,
    /// Sleep of the logger thread when both inputs are empty.
    pub idle_sleep: Duration,
}

impl Default for FlightLogOptions {
    fn default() -> Self {
        FlightLogOptions {
            fsync: FsyncPolicy::Interval,
            fsync_interval: Duration::from_millis(1000),
            idle_sleep: Duration::from_millis(1),
        }
    }
}

impl FlightLogOptions {
    pub fn from_config(c: &LoggingConfig) -> Self {
        FlightLogOptions {
            fsync: c.fsync,
            fsync_interval: Duration::from_millis(u64::from(c.fsync_interval_ms)),
            ..Default::default()
        }
    }
}

/// What the logger did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LogStats {
    pub records: u64,
    pub telemetry: u64,
    pub bytes: u64,
    pub fsyncs: u64,
    /// Records that could not be encoded or written (the first error is returned by `finish`).
    pub write_errors: u64,
}

enum Msg {
    /// Write at the next drain.
    Now(Record),
    /// Order into the telemetry stream at mission time `t`.
    At(Duration, Record),
}

struct Shared {
    closed: AtomicBool,
    records_written: AtomicU64,
    bytes_written: AtomicU64,
}

/// Called on the logger thread for every telemetry record (see [`FlightLogger::spawn_observed`]).
pub type TelemetryObserver = Box<dyn FnMut(&Telemetry) + Send>;

/// Cloneable, `Send` sender for non-rt threads.
#[derive(Clone)]
pub struct LogHandle {
    tx: Sender<Msg>,
}

impl std::fmt::Debug for LogHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LogHandle")
    }
}

impl LogHandle {
    /// Writes `rec` at the next drain. Returns `false` if the logger has stopped.
    pub fn log(&self, rec: Record) -> bool {
        self.tx.send(Msg::Now(rec)).is_ok()
    }
    /// Writes `rec` just before the first telemetry with time `>= t` (see module docs).
    pub fn log_at(&self, t: Duration, rec: Record) -> bool {
        self.tx.send(Msg::At(t, rec)).is_ok()
    }
}

/// The running logger thread. Dropping it without [`FlightLogger::finish`] also closes the log
/// (draining what is queued), but discards the statistics.
pub struct FlightLogger {
    shared: Arc<Shared>,
    handle: LogHandle,
    thread: Option<JoinHandle<Result<LogStats, LogError>>>,
    path: PathBuf,
}

impl std::fmt::Debug for FlightLogger {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FlightLogger")
            .field("path", &self.path)
            .finish()
    }
}

impl FlightLogger {
    /// Creates (truncates) `path`, writes the file header and starts the logger thread, which
    /// drains `telemetry` (the queue the rt thread pushes into) and the non-rt records.
    pub fn spawn(
        path: impl AsRef<Path>,
        telemetry: Arc<ArrayQueue<Telemetry>>,
        opts: FlightLogOptions,
    ) -> Result<FlightLogger, LogError> {
        Self::spawn_observed(path, telemetry, opts, None)
    }

    /// [`FlightLogger::spawn`] with an observer called on the logger thread for every telemetry
    /// record, in file order, before it is written (`phenobot run` prints its phase lines
    /// from here; the rt thread never formats text).
    pub fn spawn_observed(
        path: impl AsRef<Path>,
        telemetry: Arc<ArrayQueue<Telemetry>>,
        opts: FlightLogOptions,
        observer: Option<TelemetryObserver>,
    ) -> Result<FlightLogger, LogError> {
        let path = path.as_ref().to_path_buf();
        let mut file = File::create(&path).map_err(|e| LogError::io(&path, e))?;
        file.write_all(&MAGIC).map_err(|e| LogError::io(&path, e))?;
        let (tx, rx) = crossbeam::channel::unbounded();
        let shared = Arc::new(Shared {
            closed: AtomicBool::new(false),
            records_written: AtomicU64::new(0),
            bytes_written: AtomicU64::new(MAGIC.len() as u64),
        });
        let sh = shared.clone();
        let p = path.clone();
        let thread = std::thread::Builder::new()
            .name("flightlog".into())
            .spawn(move || {
                let mut w = Worker {
                    file,
                    path: p,
                    buf: Vec::with_capacity(1 << 16),
                    scratch: Vec::with_capacity(512),
                    pending: VecDeque::new(),
                    stats: LogStats::default(),
                    first_error: None,
                    last_sync: Instant::now(),
                    dirty: false,
                    opts,
                    shared: sh,
                    observer,
                };
                w.run(&telemetry, &rx)
            })
            .map_err(|e| LogError::io(&path, e))?;
        Ok(FlightLogger {
            shared,
            handle: LogHandle { tx },
            thread: Some(thread),
            path,
        })
    }

    /// A sender for other (non-rt) threads.
    pub fn handle(&self) -> LogHandle {
        self.handle.clone()
    }
    /// See [`LogHandle::log`].
    pub fn log(&self, rec: Record) -> bool {
        self.handle.log(rec)
    }
    /// See [`LogHandle::log_at`].
    pub fn log_at(&self, t: Duration, rec: Record) -> bool {
        self.handle.log_at(t, rec)
    }
    /// Records handed to the OS so far (they survive a process kill).
    pub fn records_written(&self) -> u64 {
        self.shared.records_written.load(Ordering::Acquire)
    }
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Drains everything still queued (telemetry and records), writes it, syncs per policy
    /// and joins the thread.
    pub fn finish(mut self) -> Result<LogStats, LogError> {
        self.close()
    }

    fn close(&mut self) -> Result<LogStats, LogError> {
        self.shared.closed.store(true, Ordering::Release);
        match self.thread.take() {
            Some(t) => t.join().map_err(|_| LogError::LoggerPanicked)?,
            None => Ok(LogStats::default()),
        }
    }
}

impl Drop for FlightLogger {
    fn drop(&mut self) {
        let _ = self.close();
    }
}

struct Worker {
    file: File,
    path: PathBuf,
    buf: Vec<u8>,
    scratch: Vec<u8>,
    /// `log_at` records waiting for their place, sorted by time (stable).
    pending: VecDeque<(Duration, Record)>,
    stats: LogStats,
    first_error: Option<LogError>,
    last_sync: Instant,
    dirty: bool,
    opts: FlightLogOptions,
    shared: Arc<Shared>,
    observer: Option<TelemetryObserver>,
}

impl Worker {
    fn run(
        &mut self,
        telemetry: &ArrayQueue<Telemetry>,
        rx: &Receiver<Msg>,
    ) -> Result<LogStats, LogError> {
        loop {
            // Read `closed` before draining: everything pushed before `finish` is then seen.
            let closing = self.shared.closed.load(Ordering::Acquire);
            let mut n = self.take_messages(rx);
            while let Some(t) = telemetry.pop() {
                // Records sent before this telemetry was pushed are visible now (the pop
                // synchronises with the push); take them before placing `t`.
                n += self.take_messages(rx);
                let tt = telemetry_time(&t);
                while self.pending.front().is_some_and(|(pt, _)| *pt <= tt) {
                    let (_, r) = self.pending.pop_front().unwrap_or_else(|| unreachable!());
                    self.write(&r);
                }
                if let Some(obs) = &mut self.observer {
                    obs(&t);
                }
                self.write(&Record::Telemetry(t));
                self.stats.telemetry += 1;
                n += 1;
                if self.buf.len() >= 1 << 16 {
                    self.flush_os();
                }
            }
            if n > 0 {
                self.flush_os();
            }
            if closing {
                self.take_messages(rx);
                while let Some((_, r)) = self.pending.pop_front() {
                    self.write(&r);
                }
                self.flush_os();
                if self.opts.fsync != FsyncPolicy::Never {
                    self.sync();
                }
                return match self.first_error.take() {
                    Some(e) => Err(e),
                    None => Ok(self.stats.clone()),
                };
            }
            if self.opts.fsync == FsyncPolicy::Interval
                && self.dirty
                && self.last_sync.elapsed() >= self.opts.fsync_interval
            {
                self.sync();
            }
            if n == 0 {
                std::thread::sleep(self.opts.idle_sleep);
            }
        }
    }

    fn take_messages(&mut self, rx: &Receiver<Msg>) -> usize {
        let mut n = 0;
        while let Ok(m) = rx.try_recv() {
            n += 1;
            match m {
                Msg::Now(r) => self.write(&r),
                Msg::At(t, r) => {
                    // stable insert after every pending record with time <= t
                    let i = self.pending.partition_point(|(pt, _)| *pt <= t);
                    self.pending.insert(i, (t, r));
                }
            }
        }
        n
    }

    fn write(&mut self, r: &Record) {
        self.scratch.clear();
        match postcard::to_extend(r, std::mem::take(&mut self.scratch)) {
            Ok(v) => {
                self.scratch = v;
                encode_frame(&self.scratch, &mut self.buf);
                self.stats.records += 1;
            }
            Err(e) => {
                self.stats.write_errors += 1;
                if self.first_error.is_none() {
                    self.first_error = Some(LogError::Encode(e.to_string()));
                }
            }
        }
    }

    fn flush_os(&mut self) {
        if self.buf.is_empty() {
            return;
        }
        match self.file.write_all(&self.buf) {
            Ok(()) => {
                self.stats.bytes += self.buf.len() as u64;
                self.shared
                    .bytes_written
                    .fetch_add(self.buf.len() as u64, Ordering::AcqRel);
                self.shared
                    .records_written
                    .store(self.stats.records, Ordering::Release);
                self.dirty = true;
            }
            Err(e) => {
                self.stats.write_errors += 1;
                if self.first_error.is_none() {
                    self.first_error = Some(LogError::io(&self.path, e));
                }
            }
        }
        self.buf.clear();
    }

    fn sync(&mut self) {
        if let Err(e) = self.file.sync_data() {
            self.stats.write_errors += 1;
            if self.first_error.is_none() {
                self.first_error = Some(LogError::io(&self.path, e));
            }
        } else {
            self.stats.fsyncs += 1;
        }
        self.dirty = false;
        self.last_sync = Instant::now();
    }
}
