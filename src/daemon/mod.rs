//! The daemon shell: threads, signals, systemd notification, reload.
//!
//! * tick thread ([`tick`]): the only real-time thread; owns the OP subscriber and command publisher.
//! * control thread ([`control`]): `status` and `ctl` requests, never blocking the tick.
//! * main thread: signals (SIGTERM/SIGINT → shutdown with a final bypass; SIGHUP → reload),
//!   periodic one-line statistics, systemd `READY=1`/`RELOADING=1`. It sleeps in poll(2) until a
//!   signal, the tick thread's end or the next statistics line: no periodic wake-ups.
//!
//! With `realtime.cpu`, the main and control threads run on the other CPUs (see [`rt::avoid_cpu`]).

pub mod auto;
pub mod auto_log;
pub mod control;
pub mod engine;
pub mod status;
pub mod tick;

use stictiond_core::{compensator, diagnosis, loop_core};
#[cfg(test)]
use stictiond_core::{sim, valve};
use stictiond_shell::{config, logging};
use stictiond_wire::ipc;
pub use stictiond_wire::rt;

use crate::config::{ConfigError, DaemonConfig};
use crate::ipc::Channel;
use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
use std::io::{Read, Write};
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use thiserror::Error;
use tracing::{error, info, warn};

/// Why the daemon stopped with an error.
#[derive(Debug, Error)]
pub enum DaemonError {
    /// Configuration unusable at start.
    #[error("config error: {0}")]
    Config(#[from] ConfigError),
    /// Shared memory could not be set up.
    #[error("{0}")]
    Ipc(#[from] crate::ipc::IpcError),
    /// Anything else at start (threads, signals).
    #[error("{0}")]
    Startup(String),
    /// The tick thread ended while the daemon was running (a bug: it only ends on shutdown). No
    /// commands are published any more, so the process exits with an error for systemd to
    /// restart it.
    #[error(
        "the tick thread ended unexpectedly; valve commands stopped (the daemon must be restarted)"
    )]
    TickThreadEnded,
}

/// Environment variable that enables the test-only stall hook: when the file it names exists, the
/// tick thread stalls (used to prove the systemd watchdog sees a dead tick loop).
///
/// Compiled only with the `test-hooks` cargo feature, which `cargo test` turns on (through the
/// package's dev-dependency on itself) and a plain `cargo build` does not.
#[cfg(feature = "test-hooks")]
pub const STALL_FILE_ENV: &str = "STICTIOND_TEST_STALL_FILE";

/// Environment variable of the test-only panic hook: the tick thread panics after this many ticks
/// (used to prove the daemon exits with an error at once when its tick thread dies). Compiled only
/// with the `test-hooks` feature, like [`STALL_FILE_ENV`].
#[cfg(feature = "test-hooks")]
pub const PANIC_AFTER_TICKS_ENV: &str = "STICTIOND_TEST_PANIC_AFTER_TICKS";

/// Stack of the tick and control threads, bytes. Each uses about 210 KiB at its deepest (creating
/// its iceoryx2 ports, which builds large values on the stack), so 1 MiB leaves about 5× margin.
/// Without `mlock` only touched stack pages are resident, so this changes nothing there; with
/// `mlock = true`, `mlockall` makes the whole stack resident, and Rust's default of 2 MiB per thread
/// cost 2 MiB more.
pub(crate) const THREAD_STACK_BYTES: usize = 1024 * 1024;

/// How often the main thread looks at the test-only stall file, when one is named.
#[cfg(feature = "test-hooks")]
const STALL_POLL: Duration = Duration::from_millis(20);

/// What wakes the main thread: SIGTERM/SIGINT/SIGHUP (a byte from signal-hook's self-pipe action)
/// and the tick thread ending (a byte from [`WakeOnDrop`]).
struct MainWake {
    rx: UnixStream,
    tx: UnixStream,
}

impl MainWake {
    fn new() -> std::io::Result<MainWake> {
        let (rx, tx) = UnixStream::pair()?;
        rx.set_nonblocking(true)?;
        tx.set_nonblocking(true)?;
        Ok(MainWake { rx, tx })
    }

    /// Wakes the main thread on `signal` (besides any flag the signal sets).
    fn on_signal(&self, signal: libc::c_int) -> std::io::Result<()> {
        signal_hook::low_level::pipe::register(signal, self.tx.try_clone()?)?;
        Ok(())
    }

    /// A handle another thread wakes the main thread with by dropping it; `ended` is set first.
    fn waker(&self, ended: Arc<AtomicBool>) -> std::io::Result<WakeOnDrop> {
        Ok(WakeOnDrop {
            tx: self.tx.try_clone()?,
            ended,
        })
    }

    /// Sleeps until woken or `timeout` passes (`None`: no timeout), then drains the wake bytes.
    fn wait(&self, timeout: Option<Duration>) {
        let ms = timeout.map_or(-1, |t| {
            t.as_micros().div_ceil(1000).min(i32::MAX as u128) as i32
        });
        let mut pfd = libc::pollfd {
            fd: self.rx.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd for the duration of the call. EINTR (a signal) is a wake-up too.
        unsafe { libc::poll(&mut pfd, 1, ms) };
        let mut buf = [0u8; 64];
        while matches!((&self.rx).read(&mut buf), Ok(n) if n > 0) {}
    }
}

/// Sets `ended` and wakes the main thread when dropped (the tick thread holds one: its end, or
/// its panic, is seen at once; the flag, not `JoinHandle::is_finished`, which turns true only a
/// little after the thread's function has returned).
struct WakeOnDrop {
    tx: UnixStream,
    ended: Arc<AtomicBool>,
}

impl Drop for WakeOnDrop {
    fn drop(&mut self) {
        self.ended.store(true, Ordering::Release);
        let _ = (&self.tx).write(&[1]);
    }
}

/// Longest wait for the tick thread's first tick at start-up.
const START_TIMEOUT: Duration = Duration::from_secs(30);

/// How long a stop during start-up waits for the tick thread to see it.
const STOP_JOIN_WAIT: Duration = Duration::from_secs(2);

/// How the tick thread's start-up ended without a first tick.
enum StartUp {
    /// Its ports could not be opened.
    Failed(String),
    /// SIGTERM/SIGINT came first.
    Stopped,
    /// No first tick within [`START_TIMEOUT`].
    TimedOut,
    /// It ended without a word (a panic).
    Ended,
}

/// Waits for the tick thread's first tick (its real-time outcomes), a stop signal, or
/// [`START_TIMEOUT`].
fn wait_ready(
    ready: &std::sync::mpsc::Receiver<Result<Vec<String>, String>>,
    term: &AtomicBool,
) -> Result<Vec<String>, StartUp> {
    use std::sync::mpsc::RecvTimeoutError;
    let until = Instant::now() + START_TIMEOUT;
    loop {
        if term.load(Ordering::Relaxed) {
            return Err(StartUp::Stopped);
        }
        let left = until.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(StartUp::TimedOut);
        }
        match ready.recv_timeout(left.min(Duration::from_millis(20))) {
            Ok(Ok(o)) => return Ok(o),
            Ok(Err(e)) => return Err(StartUp::Failed(e)),
            Err(RecvTimeoutError::Timeout) => {}
            // The sender is gone: the tick thread saw the stop before its first tick, or died.
            Err(RecvTimeoutError::Disconnected) if term.load(Ordering::Relaxed) => {
                return Err(StartUp::Stopped)
            }
            Err(RecvTimeoutError::Disconnected) => return Err(StartUp::Ended),
        }
    }
}

/// The IPC channel a daemon configuration names.
pub(crate) fn channel_of(cfg: &DaemonConfig) -> Result<Channel, crate::ipc::IpcError> {
    Channel::with_root(
        &cfg.ipc.namespace,
        cfg.ipc.prefix.as_deref(),
        cfg.ipc.root_path.as_deref(),
    )
}

/// The main thread's signals: SIGTERM/SIGINT set `term`, SIGHUP sets `hup`, and all three (and
/// the tick thread's end, which sets `tick_ended`) wake it from [`MainWake::wait`].
struct Signals {
    term: Arc<AtomicBool>,
    hup: Arc<AtomicBool>,
    tick_ended: Arc<AtomicBool>,
    wake: MainWake,
}

impl Signals {
    /// Registers the handlers; returns the handle the tick thread wakes the main thread with.
    fn install() -> Result<(Signals, WakeOnDrop), DaemonError> {
        let term = Arc::new(AtomicBool::new(false));
        let hup = Arc::new(AtomicBool::new(false));
        for sig in [SIGTERM, SIGINT] {
            signal_hook::flag::register(sig, Arc::clone(&term))
                .map_err(|e| DaemonError::Startup(format!("signal {sig}: {e}")))?;
        }
        signal_hook::flag::register(SIGHUP, Arc::clone(&hup))
            .map_err(|e| DaemonError::Startup(format!("SIGHUP: {e}")))?;
        let wake = MainWake::new()
            .and_then(|w| {
                for sig in [SIGTERM, SIGINT, SIGHUP] {
                    w.on_signal(sig)?;
                }
                Ok(w)
            })
            .map_err(|e| DaemonError::Startup(format!("main thread wake-up pipe: {e}")))?;
        let tick_ended = Arc::new(AtomicBool::new(false));
        let tick_waker = wake
            .waker(Arc::clone(&tick_ended))
            .map_err(|e| DaemonError::Startup(format!("main thread wake-up pipe: {e}")))?;
        let signals = Signals {
            term,
            hup,
            tick_ended,
            wake,
        };
        Ok((signals, tick_waker))
    }
}

/// Starts the tick thread; it wakes the main thread through `waker` when it ends.
fn spawn_tick(setup: tick::TickSetup, waker: WakeOnDrop) -> Result<JoinHandle<()>, DaemonError> {
    std::thread::Builder::new()
        .name("tick".into())
        .stack_size(THREAD_STACK_BYTES)
        .spawn(move || {
            let _wake_main_at_end = waker;
            tick::run(setup)
        })
        .map_err(|e| DaemonError::Startup(format!("spawn tick thread: {e}")))
}

/// Ends a start-up that did not reach the first tick: stops the tick thread and says why (a
/// signal during start-up is a clean stop).
fn abandon_start_up(
    why: StartUp,
    tick_thread: JoinHandle<()>,
    term: &AtomicBool,
    channel: &Channel,
) -> Result<(), DaemonError> {
    term.store(true, Ordering::Relaxed);
    match why {
        StartUp::Failed(e) => {
            let _ = tick_thread.join();
            Err(DaemonError::Startup(format!(
                "tick thread failed to start: {e}"
            )))
        }
        StartUp::Stopped => {
            // SIGTERM/SIGINT during start-up: a clean stop. The tick thread ends before its first
            // tick (nothing was published) or, if it got that far, after its final bypass.
            let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Stopping]);
            let until = Instant::now() + STOP_JOIN_WAIT;
            while !tick_thread.is_finished() && Instant::now() < until {
                std::thread::sleep(Duration::from_millis(5));
            }
            if tick_thread.is_finished() {
                let _ = tick_thread.join();
            }
            info!("stopped by a signal during start-up");
            Ok(())
        }
        StartUp::TimedOut => Err(DaemonError::Startup(format!(
            "tick thread did not run its first tick within {} s (opening its iceoryx2 ports hangs; {})",
            START_TIMEOUT.as_secs(),
            channel.diagnose()
        ))),
        StartUp::Ended => {
            let _ = tick_thread.join();
            Err(DaemonError::TickThreadEnded)
        }
    }
}

/// Moves the main thread (and so the control thread started after it) and the log writer off
/// the tick's CPU.
fn housekeeping_off_tick_cpu(tick_cpu: Option<usize>) {
    // The log writer thread already runs: moved on its own.
    if let Some(tid) = crate::logging::writer_tid() {
        let _ = rt::avoid_cpu_for(tid, tick_cpu);
    }
    match rt::avoid_cpu(tick_cpu) {
        rt::RtOutcome::Applied => info!(tick_cpu, "main and control threads run on the other CPUs"),
        rt::RtOutcome::Refused(e) => {
            warn!(error = %e, "could not move the main and control threads off the tick's CPU")
        }
        rt::RtOutcome::Skipped => {}
    }
}

/// Starts the control thread (`status` and `ctl` requests).
fn spawn_control(
    channel: &Channel,
    shared: &Arc<Mutex<status::Shared>>,
    inbox: &SyncSender<tick::TickMsg>,
    term: &Arc<AtomicBool>,
    info: &control::StaticInfo,
    loops: usize,
) -> Result<JoinHandle<()>, DaemonError> {
    let (channel, shared, inbox, term, info) = (
        channel.clone(),
        Arc::clone(shared),
        inbox.clone(),
        Arc::clone(term),
        info.clone(),
    );
    std::thread::Builder::new()
        .name("control".into())
        .stack_size(THREAD_STACK_BYTES)
        .spawn(move || {
            if let Err(e) = control::serve(&channel, shared, info, inbox, term, loops) {
                error!(error = %e, "control service unavailable; status and ctl will not answer");
            }
        })
        .map_err(|e| DaemonError::Startup(format!("spawn control thread: {e}")))
}

/// What the main thread's loop works with once the daemon is ready.
struct MainLoop<'a> {
    path: &'a Path,
    cfg: &'a DaemonConfig,
    signals: &'a Signals,
    inbox: &'a SyncSender<tick::TickMsg>,
    shared: &'a Mutex<status::Shared>,
    info: &'a control::StaticInfo,
    /// Test hook: the stall flag the tick thread reads, and the file that sets it.
    #[cfg(feature = "test-hooks")]
    stall: (&'a AtomicBool, Option<std::path::PathBuf>),
}

impl MainLoop<'_> {
    /// Sleeps until a signal, the tick thread's end or the next statistics line, and handles
    /// it, until SIGTERM/SIGINT. Returns whether the tick thread died.
    fn run(&self) -> bool {
        let summary_interval = Duration::try_from_secs_f64(self.cfg.daemon.summary_interval_s)
            .ok()
            .filter(|d| !d.is_zero());
        let mut last_summary = Instant::now();
        let mut failed_reloads = 0u64;
        let (term, hup) = (&self.signals.term, &self.signals.hup);
        while !term.load(Ordering::Relaxed) {
            let mut timeout = summary_interval.map(|d| d.saturating_sub(last_summary.elapsed()));
            // A SIGHUP that came before its wake-up byte was registered (start-up) set only the flag.
            if hup.load(Ordering::Relaxed) {
                timeout = Some(Duration::ZERO);
            }
            #[cfg(feature = "test-hooks")]
            if self.stall.1.is_some() {
                timeout = Some(timeout.map_or(STALL_POLL, |t| t.min(STALL_POLL)));
            }
            self.signals.wake.wait(timeout);
            if term.load(Ordering::Relaxed) {
                break;
            }
            if hup.swap(false, Ordering::Relaxed) {
                self.reload(&mut failed_reloads);
            }
            #[cfg(feature = "test-hooks")]
            if let (stall, Some(f)) = (self.stall.0, &self.stall.1) {
                stall.store(f.exists(), Ordering::Relaxed);
            }
            if self.signals.tick_ended.load(Ordering::Acquire) && !term.load(Ordering::Relaxed) {
                error!("tick thread ended unexpectedly; stopping with an error");
                term.store(true, Ordering::Relaxed);
                return true;
            }
            if summary_interval.is_some_and(|d| last_summary.elapsed() >= d) {
                last_summary = Instant::now();
                self.log_statistics();
            }
        }
        false
    }

    /// SIGHUP: loads the configuration again and hands it to the tick thread if it is valid.
    fn reload(&self, failed_reloads: &mut u64) {
        let path = self.path;
        let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Reloading]);
        match config::load::<DaemonConfig>(path) {
            Ok(new_cfg) => {
                if new_cfg.ipc != self.cfg.ipc {
                    warn!(
                        "ipc settings changed in the new config; they take effect only on restart"
                    );
                }
                info!(config = %config::shown_path(path), "SIGHUP: new configuration valid; applying at the next tick");
                if self
                    .inbox
                    .send(tick::TickMsg::Reload(Box::new(new_cfg)))
                    .is_err()
                {
                    error!("tick thread gone; cannot reload");
                }
            }
            Err(e) => {
                *failed_reloads += 1;
                let failed_reloads = *failed_reloads;
                error!(error = %e, failed_reloads, "SIGHUP: new configuration rejected; keeping the running one");
                let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Ready]);
            }
        }
    }

    /// The periodic one-line statistics.
    fn log_statistics(&self) {
        let r = control::status_report(self.shared, self.info);
        let stale = r
            .loops
            .iter()
            .filter(|l| l.quality == Some(crate::loop_core::Quality::StaleInput))
            .count();
        info!(
            ticks = r.tick.ticks,
            overruns = r.tick.overruns,
            latency_p99_us = r.latency.p99_ns as f64 / 1e3,
            latency_max_us = r.latency.max_ns as f64 / 1e3,
            exec_p99_us = r.exec.p99_ns as f64 / 1e3,
            loops = r.loops.len(),
            stale,
            log_lines_dropped = r.log_lines_dropped,
            "tick statistics"
        );
    }
}

/// Runs the daemon with the configuration at `path` until SIGTERM/SIGINT.
pub fn run(path: &Path) -> Result<(), DaemonError> {
    let cfg: DaemonConfig = config::load(path)?;
    crate::logging::init(&cfg.log.level, None);
    let channel = channel_of(&cfg)?;
    // One daemon per namespace: held until the process ends (the kernel drops it even on SIGKILL).
    let _instance = channel.lock_instance()?;
    let (signals, tick_waker) = Signals::install()?;
    let shared = Arc::new(Mutex::new(status::Shared::default()));
    let (inbox_tx, inbox_rx) = std::sync::mpsc::sync_channel(64);
    let (ready_tx, ready_rx) = std::sync::mpsc::sync_channel(1);
    let stall = Arc::new(AtomicBool::new(false));
    info!(
        config = %config::shown_path(path),
        loops = cfg.loops.len(),
        tick_period_ms = cfg.daemon.tick_period_ms,
        trigger = ?cfg.daemon.trigger,
        namespace = %cfg.ipc.namespace,
        "stictiond starting"
    );
    let setup = tick::TickSetup {
        cfg: cfg.clone(),
        channel: channel.clone(),
        shared: Arc::clone(&shared),
        term: Arc::clone(&signals.term),
        inbox: inbox_rx,
        ready: ready_tx,
        stall: Arc::clone(&stall),
    };
    let tick_thread = spawn_tick(setup, tick_waker)?;
    let rt_outcomes = match wait_ready(&ready_rx, &signals.term) {
        Ok(o) => o,
        Err(why) => return abandon_start_up(why, tick_thread, &signals.term, &channel),
    };

    // Housekeeping off the tick's CPU; the control thread started below inherits it.
    housekeeping_off_tick_cpu(cfg.realtime.cpu);
    let info = control::StaticInfo {
        tick_period_ms: cfg.daemon.tick_period_ms,
        trigger: cfg.daemon.trigger,
        realtime: rt_outcomes,
        started: Instant::now(),
    };
    let loops = cfg.loops.len();
    let ctl_thread = spawn_control(&channel, &shared, &inbox_tx, &signals.term, &info, loops)?;
    let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Ready]);
    info!(loops, "ready: ports open, first tick done");

    let tick_died = MainLoop {
        path,
        cfg: &cfg,
        signals: &signals,
        inbox: &inbox_tx,
        shared: &shared,
        info: &info,
        #[cfg(feature = "test-hooks")]
        stall: (
            &stall,
            std::env::var_os(STALL_FILE_ENV).map(std::path::PathBuf::from),
        ),
    }
    .run();
    let _ = sd_notify::notify(false, &[sd_notify::NotifyState::Stopping]);
    info!("shutting down");
    let _ = tick_thread.join();
    let _ = ctl_thread.join();
    if tick_died {
        return Err(DaemonError::TickThreadEnded);
    }
    info!("stopped");
    Ok(())
}
