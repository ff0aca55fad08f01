//! The shared plant loop driven by an in-memory transport with a virtual clock: no I/O, no sleeps.

use super::*;
use crate::loop_core::Quality;

/// The transport numbers samples from here (as a gateway does), so the loop must use its seqs.
const SEQ_BASE: u64 = 1000;

/// The daemon of a test: its answer to sample `seq` of loop `i` with OP `op` (None: no answer).
type Daemon = fn(i: usize, seq: u64, op: f64) -> Option<Command>;

/// An in-memory transport: answers appear `delay` publishes after the sample they answer.
struct Fake {
    daemon: Daemon,
    /// 0: the answer is there at the first receive after its sample was published.
    delay: u64,
    published: u64,
    /// (visible once `published` exceeds this, loop, command)
    pending: Vec<(u64, usize, Command)>,
    now: u64,
    waits: u32,
    sleeps: Vec<u64>,
}

fn fake(daemon: Daemon, delay: u64) -> Fake {
    Fake {
        daemon,
        delay,
        published: 0,
        pending: Vec::new(),
        now: 1_000_000_000,
        waits: 0,
        sleeps: Vec::new(),
    }
}

impl Transport for Fake {
    fn publish(
        &mut self,
        outputs: &[PlantOutput],
        seqs: &mut [Option<u64>],
    ) -> Result<(), HilError> {
        for (i, o) in outputs.iter().enumerate() {
            let seq = o.k + SEQ_BASE;
            seqs[i] = Some(seq);
            if let Some(c) = (self.daemon)(i, seq, o.op) {
                self.pending.push((self.published + self.delay, i, c));
            }
        }
        self.published += 1;
        Ok(())
    }

    fn receive(
        &mut self,
        _seqs: &[Option<u64>],
        latest: &mut [Option<Command>],
    ) -> Result<(), HilError> {
        let published = self.published;
        self.pending.retain(|&(due, i, c)| {
            let visible = due < published;
            if visible && latest[i].is_none_or(|l| c.seq >= l.seq) {
                latest[i] = Some(c);
            }
            !visible
        });
        Ok(())
    }

    fn wait(&mut self, deadline_ns: u64) {
        self.waits += 1;
        self.now = self.now.max(deadline_ns);
    }

    fn sleep_until(&mut self, t_ns: u64) {
        self.sleeps.push(t_ns);
        self.now = self.now.max(t_ns);
    }

    fn now_ns(&self) -> u64 {
        self.now
    }
}

fn cfg(mode: HilMode, loops: u32) -> SimConfig {
    let mut c: SimConfig = crate::config::parse(crate::demo::PAPER_TOML, "paper.toml").unwrap();
    c.hil.mode = mode;
    c.hil.loops = loops;
    c.hil.tick_ms = 10;
    c.hil.lockstep_timeout_ms = 5;
    c.hil.command_max_age = 3;
    c
}

fn command(seq: u64, u: f64, fk: f64, quality: Quality) -> Command {
    Command {
        seq,
        u,
        fk,
        quality: quality as u8,
        ..Default::default()
    }
}

/// A good command: u = OP + 1, f_k = 1.
fn good(_: usize, seq: u64, op: f64) -> Option<Command> {
    Some(command(seq, op + 1.0, 1.0, Quality::Good))
}

/// Runs `samples` samples; returns the loop, each loop's rows and the transport.
fn run_fake(
    c: &SimConfig,
    t: Fake,
    samples: u64,
) -> (Vec<CommandCounters>, Vec<Vec<Sample>>, Fake) {
    let mut pl = PlantLoop::new(c, t).unwrap();
    let mut rows = vec![Vec::new(); c.hil.loops as usize];
    let stop = AtomicBool::new(false);
    let k = pl
        .run(samples, &stop, &mut |i, s| {
            rows[i].push(*s);
            Ok(())
        })
        .unwrap();
    assert_eq!(k, samples);
    (pl.counters().to_vec(), rows, pl.transport)
}

/// The stem positions a plant of `c` gives when its valve gets `u(row)` each sample.
fn reference_mv(c: &SimConfig, rows: &[Sample]) -> Vec<f64> {
    let mut p = Plant::new(c).unwrap();
    rows.iter()
        .map(|r| {
            let o = p.measure();
            assert_eq!(o.op, r.op, "sample {}", r.k);
            p.actuate(Some(r.u))
        })
        .collect()
}

fn counters(applied: u64, missing_or_old: u64, not_good: u64, aged: u64) -> CommandCounters {
    CommandCounters {
        applied,
        missing_or_old,
        not_good,
        aged,
    }
}

#[test]
fn the_age_filter_takes_the_answer_and_at_most_max_age_older() {
    assert!(is_fresh(10, 10, 0));
    assert!(!is_fresh(9, 10, 0));
    assert!(is_fresh(7, 10, 3));
    assert!(!is_fresh(6, 10, 3));
    // A command answering a later OP than this sample's is not this sample's.
    assert!(!is_fresh(11, 10, 3));
    assert!(is_fresh(0, 0, 3));
}

#[test]
fn an_old_command_adds_its_fk_to_the_current_op_within_the_span() {
    let span = Span {
        min: 0.0,
        max: 100.0,
    };
    assert_eq!(aged_u(40.0, 2.5, span), 42.5);
    assert_eq!(aged_u(40.0, -2.5, span), 37.5);
    assert_eq!(aged_u(99.0, 2.5, span), 100.0);
    assert_eq!(aged_u(1.0, -2.5, span), 0.0);
}

#[test]
fn decide_applies_only_fresh_good_finite_commands() {
    let span = Span::default();
    let c = |seq, u, fk, q| Some(command(seq, u, fk, q));
    let g = Quality::Good;
    assert_eq!(
        decide(c(5, 60.0, 2.0, g), Some(5), 50.0, 3, span),
        Applied::Command {
            u: 60.0,
            fk: 2.0,
            aged: false
        }
    );
    // Two samples old: its f_k on this OP, not its own u.
    assert_eq!(
        decide(c(3, 60.0, 2.0, g), Some(5), 50.0, 3, span),
        Applied::Command {
            u: 52.0,
            fk: 2.0,
            aged: true
        }
    );
    assert_eq!(
        decide(c(1, 60.0, 2.0, g), Some(5), 50.0, 3, span),
        Applied::Missing
    );
    assert_eq!(
        decide(c(6, 60.0, 2.0, g), Some(5), 50.0, 3, span),
        Applied::Missing
    );
    assert_eq!(decide(None, Some(5), 50.0, 3, span), Applied::Missing);
    // The sample did not reach the daemon.
    assert_eq!(
        decide(c(5, 60.0, 2.0, g), None, 50.0, 3, span),
        Applied::Missing
    );
    for q in [
        Quality::StaleInput,
        Quality::BadInput,
        Quality::Bypass,
        Quality::BadOutput,
    ] {
        assert_eq!(
            decide(c(5, 60.0, 2.0, q), Some(5), 50.0, 3, span),
            Applied::NotGood
        );
        assert_eq!(
            decide(c(4, 60.0, 2.0, q), Some(5), 50.0, 3, span),
            Applied::NotGood
        );
    }
    assert_eq!(
        decide(c(5, f64::NAN, 2.0, g), Some(5), 50.0, 3, span),
        Applied::NotGood
    );
    assert_eq!(
        decide(c(4, 60.0, f64::INFINITY, g), Some(5), 50.0, 3, span),
        Applied::NotGood
    );
}

#[test]
fn lockstep_applies_the_answer_without_waiting() {
    let c = cfg(HilMode::Lockstep, 1);
    let (cnt, rows, t) = run_fake(&c, fake(good, 0), 50);
    assert_eq!(cnt, vec![counters(50, 0, 0, 0)]);
    assert_eq!(t.waits, 0, "every answer was there at the first receive");
    for r in &rows[0] {
        assert_eq!((r.u, r.fk), (r.op + 1.0, 1.0), "sample {}", r.k);
    }
    let mv: Vec<f64> = rows[0].iter().map(|r| r.mv).collect();
    assert_eq!(mv, reference_mv(&c, &rows[0]));
}

#[test]
fn lockstep_stale_commands_are_not_applied_and_the_valve_follows_op() {
    let wrong_seq: Daemon = |_, seq, op| Some(command(seq - 1, op + 1.0, 1.0, Quality::Good));
    let stale: Daemon = |_, seq, op| Some(command(seq, op + 1.0, 1.0, Quality::StaleInput));
    let bad: Daemon = |_, seq, op| Some(command(seq, op + 1.0, 1.0, Quality::BadInput));
    let nan: Daemon = |_, seq, _| Some(command(seq, f64::NAN, 1.0, Quality::Good));
    let none: Daemon = |_, _, _| None;
    let c = cfg(HilMode::Lockstep, 1);
    for (name, daemon, delay, want) in [
        ("wrong seq", wrong_seq, 0, counters(0, 20, 0, 0)),
        ("one sample late", good, 1, counters(0, 20, 0, 0)),
        ("no answer", none, 0, counters(0, 20, 0, 0)),
        ("stale input", stale, 0, counters(0, 0, 20, 0)),
        ("bad input", bad, 0, counters(0, 0, 20, 0)),
        ("non-finite u", nan, 0, counters(0, 0, 20, 0)),
    ] {
        let (cnt, rows, t) = run_fake(&c, fake(daemon, delay), 20);
        assert_eq!(cnt, vec![want], "{name}");
        for r in &rows[0] {
            assert_eq!((r.u, r.fk), (r.op, 0.0), "{name}: sample {}", r.k);
        }
        let mv: Vec<f64> = rows[0].iter().map(|r| r.mv).collect();
        assert_eq!(mv, reference_mv(&c, &rows[0]), "{name}");
        if want.not_good == 0 {
            // No answer to this sample: the loop waited, bounded by the timeout, every sample.
            assert!(t.waits >= 20, "{name}: {} waits", t.waits);
        } else {
            assert_eq!(
                t.waits, 0,
                "{name}: an answer, even a bad one, ends the wait"
            );
        }
    }
}

#[test]
fn lockstep_waits_for_the_loop_without_an_answer_only() {
    let only_first: Daemon = |i, seq, op| good(i, seq, op).filter(|_| i == 0);
    let c = cfg(HilMode::Lockstep, 2);
    let (cnt, rows, t) = run_fake(&c, fake(only_first, 0), 10);
    assert_eq!(cnt, vec![counters(10, 0, 0, 0), counters(0, 10, 0, 0)]);
    assert!(rows[0].iter().all(|r| r.u == r.op + 1.0));
    assert!(rows[1].iter().all(|r| r.u == r.op && r.fk == 0.0));
    // One wait reaches the deadline: the virtual clock jumps to it.
    assert_eq!(t.waits, 10);
}

#[test]
fn free_running_applies_the_current_answer_as_it_is_and_keeps_the_tick() {
    let c = cfg(HilMode::FreeRunning, 1);
    let (cnt, rows, t) = run_fake(&c, fake(good, 0), 30);
    assert_eq!(cnt, vec![counters(30, 0, 0, 0)]);
    assert!(rows[0].iter().all(|r| r.u == r.op + 1.0 && r.fk == 1.0));
    let period = c.hil.tick_ms * 1_000_000;
    assert_eq!(
        t.sleeps.len(),
        31,
        "one tick to publish the first sample, one per sample"
    );
    assert!(t.sleeps.windows(2).all(|w| w[1] - w[0] == period));
}

#[test]
fn free_running_old_command_contributes_only_its_fk() {
    // u = 0 marks a command whose own u must never reach the valve once it is old.
    let far: Daemon = |_, seq, _| Some(command(seq, 0.0, 2.5, Quality::Good));
    let c = cfg(HilMode::FreeRunning, 1);
    let span = c.valve.span();
    for delay in 1..=3 {
        let (cnt, rows, _) = run_fake(&c, fake(far, delay), 30);
        // The first `delay` samples have no answer yet.
        assert_eq!(
            cnt,
            vec![counters(30 - delay, delay, 0, 30 - delay)],
            "delay {delay}"
        );
        for r in &rows[0] {
            let want = if r.k < delay {
                (r.op, 0.0)
            } else {
                (aged_u(r.op, 2.5, span), 2.5)
            };
            assert_eq!((r.u, r.fk), want, "delay {delay}, sample {}", r.k);
        }
        let mv: Vec<f64> = rows[0].iter().map(|r| r.mv).collect();
        assert_eq!(mv, reference_mv(&c, &rows[0]));
    }
}

#[test]
fn free_running_command_older_than_max_age_is_not_applied() {
    let c = cfg(HilMode::FreeRunning, 1);
    let (cnt, rows, _) = run_fake(&c, fake(good, c.hil.command_max_age + 1), 30);
    assert_eq!(cnt, vec![counters(0, 30, 0, 0)]);
    assert!(rows[0].iter().all(|r| r.u == r.op && r.fk == 0.0));
}

#[test]
fn free_running_old_bad_command_is_not_applied() {
    let bypass: Daemon = |_, seq, op| Some(command(seq, op, 2.5, Quality::Bypass));
    let c = cfg(HilMode::FreeRunning, 1);
    let (cnt, rows, _) = run_fake(&c, fake(bypass, 1), 30);
    assert_eq!(cnt, vec![counters(0, 1, 29, 0)]);
    assert!(rows[0].iter().all(|r| r.u == r.op && r.fk == 0.0));
}

#[test]
fn a_stopped_run_runs_no_sample() {
    for mode in [HilMode::Lockstep, HilMode::FreeRunning] {
        let mut pl = PlantLoop::new(&cfg(mode, 1), fake(good, 0)).unwrap();
        let stop = AtomicBool::new(true);
        let k = pl.run(0, &stop, &mut |_, _| panic!("no sample")).unwrap();
        assert_eq!(k, 0);
        assert_eq!(pl.transport.published, 0);
    }
}
