//! Logging for the three binaries that never panics and never blocks the thread that logs.
//!
//! A `tracing` event is formatted on the thread that logs it (the tick thread, a tokio task) and
//! handed, as one line, to a bounded queue ([`QUEUE_LINES`]); a dedicated writer thread (`log`)
//! writes the lines to stderr. When the queue is full (stderr blocked: a full pipe, a stopped
//! terminal, a journald that does not read) or a write fails (a closed pipe or terminal: EPIPE,
//! EIO), the line is dropped and counted ([`dropped_lines`]), nothing else: the caller never
//! waits for the writer, and no write error reaches the caller as a panic (`tracing-subscriber`'s
//! own fallback prints a failed write with `eprintln!`, which panics on a closed stderr; it is
//! switched off, and the writer here never fails).
//!
//! Once writing works again, the writer logs `N log lines dropped` (at most once per
//! [`REPORT_INTERVAL`]); the daemon's `status` and the gateway's summary show the total.
//! iceoryx2's own log messages take the same path (its default logger writes to stderr directly,
//! from whatever thread calls it). [`flush`] waits, for a bounded time, until the queue is written,
//! so the last lines of a clean stop are kept unless stderr itself is blocked.
//!
//! Why not `tracing-appender`'s `non_blocking`: its worker loses the rest of a batch on a write
//! error without counting it, and its guard's drop prints with `println!`/`eprintln!` when the
//! worker does not answer in time, which panics on a closed stdout and blocks on a full one: the
//! case this module is for.

use std::io::Write;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Lines the queue holds; more are dropped (and counted) until the writer catches up. About
/// 200 KiB of text at the daemon's line lengths.
pub const QUEUE_LINES: usize = 1024;

/// Shortest time between two `N log lines dropped` reports.
pub(crate) const REPORT_INTERVAL: Duration = Duration::from_secs(1);

/// How long [`flush`] waits for the writer at the end of a command, at most.
pub(crate) const FLUSH_TIMEOUT: Duration = Duration::from_secs(1);

/// Stack of the writer thread, bytes (it formats only its own report line).
const WRITER_STACK_BYTES: usize = 256 * 1024;

/// Line counts shared by the loggers and the writer thread.
struct Counts {
    /// Lines accepted into the queue.
    queued: AtomicU64,
    /// Lines the writer took out of the queue (written or not).
    taken: AtomicU64,
    /// Lines lost: the queue was full, or the write failed.
    dropped: AtomicU64,
}

static COUNTS: Counts = Counts {
    queued: AtomicU64::new(0),
    taken: AtomicU64::new(0),
    dropped: AtomicU64::new(0),
};

/// The queue's sending end, once [`init`] started the writer.
static QUEUE: OnceLock<SyncSender<Vec<u8>>> = OnceLock::new();

/// Linux thread id of the writer thread (0 until it runs).
static WRITER_TID: std::sync::atomic::AtomicI32 = std::sync::atomic::AtomicI32::new(0);

thread_local! {
    /// True on the writer thread.
    static ON_WRITER: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Log lines lost since start because stderr could not take them (queue full or write failed).
pub fn dropped_lines() -> u64 {
    COUNTS.dropped.load(Ordering::Relaxed)
}

/// The writer thread's Linux thread id, once it runs (for CPU affinity).
pub fn writer_tid() -> Option<libc::pid_t> {
    match WRITER_TID.load(Ordering::Relaxed) {
        0 => None,
        t => Some(t),
    }
}

/// Hands `line` to the writer, or drops and counts it: never blocks, never fails. Before
/// [`init`], `line` is written to stderr directly (errors ignored).
pub(crate) fn enqueue(line: &[u8]) {
    // The writer's own line (its drop report) is written at once, not queued behind a full queue.
    if ON_WRITER.get() {
        if std::io::stderr().write_all(line).is_err() {
            COUNTS.dropped.fetch_add(1, Ordering::Relaxed);
        }
        return;
    }
    match QUEUE.get() {
        Some(q) => enqueue_to(q, line.to_vec(), &COUNTS),
        None => {
            let _ = std::io::stderr().write_all(line);
        }
    }
}

fn enqueue_to(q: &SyncSender<Vec<u8>>, line: Vec<u8>, counts: &Counts) {
    // Counted before the send, so the writer can never have taken more than was queued.
    counts.queued.fetch_add(1, Ordering::Relaxed);
    match q.try_send(line) {
        Ok(()) => {}
        Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
            counts.queued.fetch_sub(1, Ordering::Relaxed);
            counts.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Waits until every line queued so far has been taken by the writer, at most `timeout`; true if
/// it has (false: stderr is blocked, or the writer is behind).
pub(crate) fn flush(timeout: Duration) -> bool {
    flush_counts(&COUNTS, timeout)
}

fn flush_counts(counts: &Counts, timeout: Duration) -> bool {
    let until = Instant::now() + timeout;
    loop {
        if counts.taken.load(Ordering::Acquire) >= counts.queued.load(Ordering::Acquire) {
            return true;
        }
        if Instant::now() >= until {
            return false;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// A formatted event as exactly one line, with nothing in it that a terminal acts on: every
/// unsafe character before the final newline ([`stictiond_core::text::is_unsafe`] except tab:
/// control characters with ESC and C1, line separators, bidirectional-text controls), which a
/// library's message or a field may carry from an untrusted string (a certificate's common name),
/// is written as `\n`, `\r`, `\u{..}`, so nobody can forge a log line or drive the terminal that
/// shows it. Bytes that are not UTF-8 become U+FFFD. `None`: `line` is clean as it is.
fn one_line(line: &[u8]) -> Option<Vec<u8>> {
    use stictiond_core::text::is_unsafe;
    let body = line.strip_suffix(b"\n").unwrap_or(line);
    let text = String::from_utf8_lossy(body);
    let bad = |c: char| c != '\t' && is_unsafe(c);
    if matches!(text, std::borrow::Cow::Borrowed(_)) && !text.chars().any(bad) {
        return None;
    }
    let mut out = String::with_capacity(line.len() + 16);
    for c in text.chars() {
        match c {
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            c if bad(c) => out.extend(c.escape_unicode()),
            c => out.push(c),
        }
    }
    out.push('\n');
    Some(out.into_bytes())
}

/// The `tracing` writer: each event's line goes to the queue (as one line: [`one_line`]).
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct QueueWriter;

impl Write for QueueWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match one_line(buf) {
            Some(safe) => enqueue(&safe),
            None => enqueue(buf),
        }
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for QueueWriter {
    type Writer = QueueWriter;
    fn make_writer(&'a self) -> QueueWriter {
        QueueWriter
    }
}

/// The writer thread: takes lines off the queue and writes them to `out`; a failed write drops
/// the line (counted). After drops, once a write succeeds again (or the queue has been idle for
/// [`REPORT_INTERVAL`] after a success), it logs how many lines were lost since the last report.
/// Ends when every sender is gone.
fn writer_loop(rx: Receiver<Vec<u8>>, mut out: impl Write, counts: &Counts, report: impl Fn(u64)) {
    let mut reported = 0u64;
    let mut last_report: Option<Instant> = None;
    let mut last_ok = true;
    loop {
        let unreported = counts.dropped.load(Ordering::Relaxed) > reported;
        let next = if unreported && last_ok {
            rx.recv_timeout(REPORT_INTERVAL)
        } else {
            rx.recv().map_err(|_| RecvTimeoutError::Disconnected)
        };
        match next {
            Ok(line) => {
                last_ok = out.write_all(&line).is_ok();
                if !last_ok {
                    counts.dropped.fetch_add(1, Ordering::Relaxed);
                }
                counts.taken.fetch_add(1, Ordering::Release);
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return,
        }
        let dropped = counts.dropped.load(Ordering::Relaxed);
        if last_ok
            && dropped > reported
            && last_report.is_none_or(|t| t.elapsed() >= REPORT_INTERVAL)
        {
            report(dropped - reported);
            reported = dropped;
            last_report = Some(Instant::now());
        }
    }
}

/// iceoryx2's log messages, as `tracing` events (target `iceoryx2`).
struct IceoryxToTracing;

impl iceoryx2_log::Log for IceoryxToTracing {
    fn log(
        &self,
        level: iceoryx2_log::LogLevel,
        origin: std::fmt::Arguments,
        message: std::fmt::Arguments,
    ) {
        use iceoryx2_log::LogLevel as L;
        match level {
            L::Trace => tracing::trace!(target: "iceoryx2", %origin, "{message}"),
            L::Debug => tracing::debug!(target: "iceoryx2", %origin, "{message}"),
            L::Info => tracing::info!(target: "iceoryx2", %origin, "{message}"),
            L::Warn => tracing::warn!(target: "iceoryx2", %origin, "{message}"),
            L::Error | L::Fatal => tracing::error!(target: "iceoryx2", %origin, "{message}"),
        }
    }
}

static IOX_LOGGER: IceoryxToTracing = IceoryxToTracing;

/// The event format of every binary: plain text without ANSI colours, no target, no fallback
/// printing of write errors. No colours, on a terminal either: with them on, the formatter lets an
/// ESC inside a field through (tracing-subscriber 0.3.23 escapes the message, not a `%` field), and
/// [`one_line`] could not tell it from a colour code.
fn formatter<W>(
    writer: W,
) -> tracing_subscriber::fmt::SubscriberBuilder<
    tracing_subscriber::fmt::format::DefaultFields,
    tracing_subscriber::fmt::format::Format,
    tracing_subscriber::filter::LevelFilter,
    W,
>
where
    W: for<'w> tracing_subscriber::fmt::MakeWriter<'w> + Send + Sync + 'static,
{
    tracing_subscriber::fmt()
        .with_ansi(false)
        .with_writer(writer)
        .with_target(false)
        .log_internal_errors(false)
}

/// Sets up `tracing` for a binary: plain text on stderr through the writer thread (no colours:
/// [`formatter`]), `RUST_LOG` overriding `level`, and
/// `extra` directives (e.g. `opcua=warn`) added to `level`. Also routes iceoryx2's log messages
/// here. Only the first call does anything.
///
/// Without `RUST_LOG` and `extra`, a plain level filter is used: the same filtering for a level,
/// without building an `EnvFilter` (whose directive parser and regex code would otherwise run, and
/// stay resident, in every daemon).
pub fn init(level: &str, extra: Option<&str>) {
    static DONE: AtomicBool = AtomicBool::new(false);
    if DONE.swap(true, Ordering::AcqRel) {
        return;
    }
    use tracing_subscriber::filter::{EnvFilter, LevelFilter};

    let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<u8>>(QUEUE_LINES);
    let started = std::thread::Builder::new()
        .name("log".into())
        .stack_size(WRITER_STACK_BYTES)
        .spawn(move || {
            // SAFETY: gettid(2) has no preconditions.
            WRITER_TID.store(unsafe { libc::gettid() }, Ordering::Relaxed);
            ON_WRITER.set(true);
            writer_loop(rx, std::io::stderr(), &COUNTS, |n| {
                tracing::warn!(
                    dropped = n,
                    total = dropped_lines(),
                    "{n} log lines dropped"
                )
            })
        });
    // Without a writer thread (cannot spawn), lines go to stderr directly, errors ignored.
    if started.is_ok() {
        let _ = QUEUE.set(tx);
    }

    let builder = formatter(QueueWriter);
    let from_env = std::env::var_os(EnvFilter::DEFAULT_ENV).is_some_and(|v| !v.is_empty());
    let plain = level
        .parse::<LevelFilter>()
        .ok()
        .filter(|_| !from_env && extra.is_none());
    let _ = match plain {
        Some(l) => builder.with_max_level(l).try_init(),
        None => {
            let directives = match extra {
                Some(x) => format!("{level},{x}"),
                None => level.to_string(),
            };
            builder
                .with_env_filter(
                    EnvFilter::try_from_default_env()
                        .unwrap_or_else(|_| EnvFilter::new(directives)),
                )
                .try_init()
        }
    };
    let _ = iceoryx2::prelude::set_logger(&IOX_LOGGER);
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    #[test]
    fn every_event_is_one_line() {
        assert_eq!(one_line(b"plain line\tand tab\n"), None);
        assert_eq!(one_line("Ventil ü FIC101\n".as_bytes()), None);
        let forged = b"Certificate x\n2026-01-01T00:00:00Z ERROR FORGED \x1b[31m [ab].der\n";
        let safe = one_line(forged).unwrap();
        let text = String::from_utf8(safe).unwrap();
        assert_eq!(text.matches('\n').count(), 1, "{text}");
        assert!(text.ends_with('\n') && !text.contains('\x1b'), "{text}");
        assert!(
            text.contains("x\\n2026") && text.contains("\\u{1b}[31m"),
            "{text}"
        );
        assert_eq!(one_line(b"a\rb\n").unwrap(), b"a\\rb\n");
        // C1 (CSI as one character), a bidi override, a line separator; bytes that are not UTF-8.
        let text = one_line("a\u{9b}2J b\u{202e}c d\u{2028}e\n".as_bytes()).unwrap();
        assert_eq!(
            text,
            br"a\u{9b}2J b\u{202e}c d\u{2028}e"
                .iter()
                .chain(b"\n")
                .copied()
                .collect::<Vec<u8>>()
        );
        assert_eq!(
            one_line(b"a\xff\xc2b\n").unwrap(),
            "a\u{fffd}\u{fffd}b\n".as_bytes()
        );
    }

    /// An event that carries an untrusted string in its message, a `%` field and a `?` field,
    /// formatted as the binaries format it ([`formatter`]) and made one line as the writer does:
    /// nothing a terminal acts on is left (before, on a terminal, colours were on and the line
    /// was passed with its ESC: the `%` field's `ESC]0;` and `ESC[2J` reached the terminal raw).
    #[test]
    fn an_untrusted_string_in_any_field_never_reaches_the_terminal_raw() {
        let sink = Sink::default();
        let got = sink.got.clone();
        let subscriber = formatter(move || sink.clone()).finish();
        let hostile = "CN=x\u{1b}]0;owned\u{7}\u{1b}[2J\u{9b}31m\u{202e}\nFORGED";
        tracing::subscriber::with_default(subscriber, || {
            tracing::warn!(subject = %hostile, debug = ?hostile, "certificate {hostile} rejected");
        });
        let raw = got.lock().unwrap().clone();
        let line = one_line(&raw).unwrap_or(raw);
        let text = String::from_utf8(line).unwrap();
        let body = text.strip_suffix('\n').unwrap();
        assert!(
            !body.chars().any(stictiond_core::text::is_unsafe),
            "raw unsafe character: {text:?}"
        );
        assert!(body.contains("subject=CN=x\\u{1b}]0;owned"), "{text:?}");
        assert!(body.contains("FORGED rejected"), "{text:?}");
    }

    fn counts() -> &'static Counts {
        Box::leak(Box::new(Counts {
            queued: AtomicU64::new(0),
            taken: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
        }))
    }

    /// Fails every write while `broken`, else keeps the bytes.
    #[derive(Clone, Default)]
    struct Sink {
        broken: Arc<AtomicBool>,
        got: Arc<Mutex<Vec<u8>>>,
    }

    impl Write for Sink {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if self.broken.load(Ordering::Relaxed) {
                return Err(std::io::Error::from_raw_os_error(libc::EPIPE));
            }
            self.got.lock().unwrap().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn a_full_queue_drops_and_counts_without_waiting() {
        let c = counts();
        let (tx, _rx) = std::sync::mpsc::sync_channel(2);
        for _ in 0..5 {
            enqueue_to(&tx, b"x\n".to_vec(), c);
        }
        assert_eq!(c.queued.load(Ordering::Relaxed), 2);
        assert_eq!(c.dropped.load(Ordering::Relaxed), 3);
        assert!(!flush_counts(c, Duration::from_millis(20)), "nobody writes");
    }

    #[test]
    fn failed_writes_are_counted_and_reported_once_writing_works_again() {
        let c = counts();
        let sink = Sink::default();
        let reports = Arc::new(Mutex::new(Vec::new()));
        let (tx, rx) = std::sync::mpsc::sync_channel(16);
        let writer = {
            let (sink, reports) = (sink.clone(), Arc::clone(&reports));
            std::thread::spawn(move || {
                writer_loop(rx, sink, c, |n| reports.lock().unwrap().push(n))
            })
        };
        sink.broken.store(true, Ordering::Relaxed);
        for _ in 0..3 {
            enqueue_to(&tx, b"lost\n".to_vec(), c);
        }
        assert!(flush_counts(c, Duration::from_secs(5)));
        assert_eq!(c.dropped.load(Ordering::Relaxed), 3);
        assert!(reports.lock().unwrap().is_empty(), "no report while broken");
        sink.broken.store(false, Ordering::Relaxed);
        enqueue_to(&tx, b"kept\n".to_vec(), c);
        assert!(flush_counts(c, Duration::from_secs(5)));
        drop(tx);
        writer.join().unwrap();
        assert_eq!(*reports.lock().unwrap(), [3]);
        assert_eq!(&*sink.got.lock().unwrap(), b"kept\n");
    }

    #[test]
    fn drops_after_the_last_line_are_reported_when_the_queue_is_idle() {
        let c = counts();
        let sink = Sink::default();
        let reports = Arc::new(Mutex::new(Vec::new()));
        let (tx, rx) = std::sync::mpsc::sync_channel(16);
        let writer = {
            let (sink, reports) = (sink.clone(), Arc::clone(&reports));
            std::thread::spawn(move || {
                writer_loop(rx, sink, c, |n| reports.lock().unwrap().push(n))
            })
        };
        sink.broken.store(true, Ordering::Relaxed);
        enqueue_to(&tx, b"lost\n".to_vec(), c);
        assert!(flush_counts(c, Duration::from_secs(5)));
        sink.broken.store(false, Ordering::Relaxed);
        enqueue_to(&tx, b"a\n".to_vec(), c);
        assert!(flush_counts(c, Duration::from_secs(5)));
        // Lines lost at the sender (a full queue) right after that report, then one line that is
        // written within REPORT_INTERVAL of it, then nothing: the idle writer still reports.
        c.dropped.fetch_add(7, Ordering::Relaxed);
        enqueue_to(&tx, b"b\n".to_vec(), c);
        let until = Instant::now() + Duration::from_secs(10);
        while reports.lock().unwrap().len() < 2 && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(10));
        }
        drop(tx);
        writer.join().unwrap();
        assert_eq!(*reports.lock().unwrap(), [1, 7]);
    }
}
