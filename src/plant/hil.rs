//! The HIL plant loop, written once for every transport. Per sample: the PI (the DCS) measures and
//! publishes OP, the command answering it comes back, the age/seq/quality filter ([`decide`])
//! chooses what the valve gets, and the process advances. A [`Transport`] only moves samples:
//! iceoryx2 (`iceoryx.rs`), Modbus TCP and OPC UA through a gateway (`remote.rs`).
//!
//! * Lock-step: publish OP k, wait (bounded) for the command answering k, apply it, advance.
//! * Free-running: every `tick_ms` apply the newest command to the sample published the tick before,
//!   then measure and publish the next one.

use super::{CommandCounters, HilError, HilSummary};
use crate::config::{HilMode, SimConfig};
use crate::ipc::Command;
use crate::loop_core::Quality;
use crate::sim::{Plant, PlantOutput, Sample, CSV_HEADER};
use crate::valve::Span;
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use stictiond_wire::rt;
use tracing::{info, warn};

/// How the plant loop reaches the daemon. It moves samples and keeps time, nothing else: which
/// command acts on the valve is [`decide`]'s.
pub(crate) trait Transport {
    /// Publishes `outputs[i]` (loop `run.loop_id + i`) and sets `seqs[i]` to the seq a command
    /// answering it will carry (`None`: not delivered this sample).
    fn publish(
        &mut self,
        outputs: &[PlantOutput],
        seqs: &mut [Option<u64>],
    ) -> Result<(), HilError>;

    /// Without waiting, sets `latest[i]` to the newest command of this run for loop `i` (a command
    /// answering an OP of an earlier run is never returned). May skip a loop whose `seqs[i]` is
    /// `None` or whose `latest[i]` already answers `seqs[i]`.
    fn receive(
        &mut self,
        seqs: &[Option<u64>],
        latest: &mut [Option<Command>],
    ) -> Result<(), HilError>;

    /// Lock-step: blocks until a command may have arrived, at most until `deadline_ns`.
    fn wait(&mut self, deadline_ns: u64);

    /// Free-running: sleeps until the tick at `t_ns` (CLOCK_MONOTONIC).
    fn sleep_until(&mut self, t_ns: u64) {
        rt::sleep_until(t_ns)
    }

    /// Now, CLOCK_MONOTONIC ns.
    fn now_ns(&self) -> u64 {
        rt::now_ns()
    }

    /// Free-running: called after publishing, with the rest of the tick to spare.
    fn idle(&mut self) {}

    /// Called once when the run ends.
    fn finish(&mut self) {}
}

/// What the valve got in one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Applied {
    /// A good command: valve input `u` and the command's compensation term `fk`; `aged` if it
    /// answers an older OP than this sample's (then `u` = [`aged_u`]).
    Command {
        /// Valve input, %.
        u: f64,
        /// The command's f_k, %.
        fk: f64,
        /// It answers an older OP.
        aged: bool,
    },
    /// No command answers this sample or one at most `max_age` older: the valve follows OP.
    Missing,
    /// The command is not of good quality (or not finite): the valve follows OP.
    NotGood,
}

impl Applied {
    /// The valve input (`None`: follow OP).
    pub(crate) fn u(&self) -> Option<f64> {
        match *self {
            Applied::Command { u, .. } => Some(u),
            _ => None,
        }
    }
}

/// The command-age filter: may a command answering the OP of seq `cmd_seq` act on sample `seq`?
/// Only if it answers it or one at most `max_age` samples older (lock-step: `max_age` 0).
pub(crate) fn is_fresh(cmd_seq: u64, seq: u64, max_age: u64) -> bool {
    cmd_seq <= seq && seq - cmd_seq <= max_age
}

/// The old-command rule: a good command answering an older OP contributes only its compensation
/// term, on the current OP (u = clip(OP + f_k)), so the OP path gets no extra delay.
pub(crate) fn aged_u(op: f64, fk: f64, span: Span) -> f64 {
    span.clip(op + fk)
}

/// What the valve gets for sample `seq` (`None`: not delivered) with OP `op`, given the newest
/// command `cmd` of the loop.
pub(crate) fn decide(
    cmd: Option<Command>,
    seq: Option<u64>,
    op: f64,
    max_age: u64,
    span: Span,
) -> Applied {
    let Some(seq) = seq else {
        return Applied::Missing;
    };
    let Some(c) = cmd.filter(|c| is_fresh(c.seq, seq, max_age)) else {
        return Applied::Missing;
    };
    let aged = c.seq != seq;
    if Quality::from_u8(c.quality) != Quality::Good
        || !c.u.is_finite()
        || (aged && !c.fk.is_finite())
    {
        return Applied::NotGood;
    }
    let u = if aged { aged_u(op, c.fk, span) } else { c.u };
    Applied::Command { u, fk: c.fk, aged }
}

impl CommandCounters {
    /// Counts one sample's outcome.
    pub(crate) fn count(&mut self, a: Applied) {
        match a {
            Applied::Command { aged, .. } => {
                self.applied += 1;
                self.aged += u64::from(aged);
            }
            Applied::Missing => self.missing_or_old += 1,
            Applied::NotGood => self.not_good += 1,
        }
    }
}

/// The recorded row of sample `o` whose valve got `a` and moved to `mv`.
fn sample_of(o: &PlantOutput, a: Applied, mv: f64) -> Sample {
    let (u, fk) = match a {
        Applied::Command { u, fk, .. } => (u, fk),
        _ => (o.op, 0.0),
    };
    Sample {
        k: o.k,
        t: o.t,
        sp: o.sp,
        pv: o.pv,
        op: o.op,
        fk,
        u,
        mv,
    }
}

/// Timing and filter settings of a run, from `[hil]` and `[valve]`.
#[derive(Debug, Clone, Copy)]
struct Settings {
    mode: HilMode,
    period_ns: u64,
    lockstep_timeout_ns: u64,
    max_age: u64,
    span: Span,
}

/// The plant side of every loop of a run, over transport `T`.
pub(crate) struct PlantLoop<T> {
    transport: T,
    set: Settings,
    plants: Vec<Plant>,
    /// This sample's outputs (empty before the first).
    outputs: Vec<PlantOutput>,
    /// The transport's seq of each loop's published sample.
    seqs: Vec<Option<u64>>,
    /// The newest command of each loop.
    latest: Vec<Option<Command>>,
    counters: Vec<CommandCounters>,
}

impl<T: Transport> PlantLoop<T> {
    /// The plants of `cfg` (`hil.loops` of them) over `transport`.
    pub(crate) fn new(cfg: &SimConfig, transport: T) -> Result<PlantLoop<T>, HilError> {
        let h = &cfg.hil;
        let n = h.loops as usize;
        Ok(PlantLoop {
            transport,
            set: Settings {
                mode: h.mode,
                period_ns: h.tick_ms * 1_000_000,
                lockstep_timeout_ns: h.lockstep_timeout_ms * 1_000_000,
                max_age: h.command_max_age,
                span: cfg.valve.span(),
            },
            plants: (0..n).map(|_| Plant::new(cfg)).collect::<Result<_, _>>()?,
            outputs: Vec::with_capacity(n),
            seqs: vec![None; n],
            latest: vec![None; n],
            counters: vec![CommandCounters::default(); n],
        })
    }

    /// Runs `samples` samples (0: until `stop`), handing each loop's row to `record(i, row)`;
    /// returns the samples run.
    pub(crate) fn run(
        &mut self,
        samples: u64,
        stop: &AtomicBool,
        record: &mut impl FnMut(usize, &Sample) -> Result<(), HilError>,
    ) -> Result<u64, HilError> {
        let done = |k: u64| (samples != 0 && k >= samples) || stop.load(Ordering::Relaxed);
        let k = match self.set.mode {
            HilMode::Lockstep => self.lockstep(&done, stop, record)?,
            HilMode::FreeRunning => self.free_running(&done, record)?,
        };
        self.transport.finish();
        Ok(k)
    }

    /// Lock-step: publish OP k, wait (bounded) for its answer, actuate, until `done(k)`.
    fn lockstep(
        &mut self,
        done: &impl Fn(u64) -> bool,
        stop: &AtomicBool,
        record: &mut impl FnMut(usize, &Sample) -> Result<(), HilError>,
    ) -> Result<u64, HilError> {
        let mut k = 0;
        while !done(k) {
            self.measure_and_publish()?;
            self.await_answers(stop)?;
            self.actuate(0, record)?;
            k += 1;
        }
        Ok(k)
    }

    /// Free-running: each tick, actuate the sample published the tick before with the newest
    /// command, then publish the next, until `done(k)`.
    fn free_running(
        &mut self,
        done: &impl Fn(u64) -> bool,
        record: &mut impl FnMut(usize, &Sample) -> Result<(), HilError>,
    ) -> Result<u64, HilError> {
        let mut k = 0;
        let mut next = self.transport.now_ns() + self.set.period_ns;
        while !done(k) {
            self.pace(&mut next);
            self.transport.receive(&self.seqs, &mut self.latest)?;
            if !self.outputs.is_empty() {
                self.actuate(self.set.max_age, record)?;
                k += 1;
                if done(k) {
                    break;
                }
            }
            self.measure_and_publish()?;
            self.transport.idle();
        }
        Ok(k)
    }

    /// The command counters of each loop.
    pub(crate) fn counters(&self) -> &[CommandCounters] {
        &self.counters
    }

    /// Free-running: sleeps until tick `next` and sets the one after (skipping ticks overrun).
    fn pace(&mut self, next: &mut u64) {
        self.transport.sleep_until(*next);
        *next += self.set.period_ns;
        let now = self.transport.now_ns();
        if now > *next {
            *next = now + self.set.period_ns;
        }
    }

    /// Runs every PI on its PV and publishes the OPs.
    fn measure_and_publish(&mut self) -> Result<(), HilError> {
        self.outputs.clear();
        self.outputs
            .extend(self.plants.iter_mut().map(Plant::measure));
        self.transport.publish(&self.outputs, &mut self.seqs)
    }

    /// Lock-step: receives until every published sample has its answer, the timeout, or `stop`.
    fn await_answers(&mut self, stop: &AtomicBool) -> Result<(), HilError> {
        let deadline = self.transport.now_ns() + self.set.lockstep_timeout_ns;
        loop {
            self.transport.receive(&self.seqs, &mut self.latest)?;
            let answered = self.seqs.iter().zip(&self.latest).all(|(s, c)| match s {
                Some(s) => c.is_some_and(|c| c.seq == *s),
                None => true,
            });
            if answered || self.transport.now_ns() >= deadline || stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            self.transport.wait(deadline);
        }
    }

    /// Gives each valve what [`decide`] says, advances the processes and records the samples.
    fn actuate(
        &mut self,
        max_age: u64,
        record: &mut impl FnMut(usize, &Sample) -> Result<(), HilError>,
    ) -> Result<(), HilError> {
        for (i, o) in self.outputs.iter().enumerate() {
            let a = decide(self.latest[i], self.seqs[i], o.op, max_age, self.set.span);
            self.counters[i].count(a);
            let mv = self.plants[i].actuate(a.u());
            record(i, &sample_of(o, a, mv))?;
        }
        Ok(())
    }
}

/// Runs the plant of `cfg` over `transport` for `samples` samples (0 = until `stop`), recording
/// to `csv` if given.
pub(crate) fn run<T: Transport>(
    cfg: &SimConfig,
    transport: T,
    samples: u64,
    csv: Option<&Path>,
    stop: &AtomicBool,
) -> Result<HilSummary, HilError> {
    let h = &cfg.hil;
    let first_id = cfg.run.loop_id;
    let mut plant = PlantLoop::new(cfg, transport)?;
    let mut recorder = Recorder::new(csv, first_id, h.loops)?;
    info!(loops = h.loops, mode = ?h.mode, transport = ?h.transport, namespace = %h.namespace, "plant running");
    let samples = plant.run(samples, stop, &mut |i, s| recorder.record(i, s))?;
    let summary = HilSummary {
        samples,
        loops: (first_id..).zip(plant.counters().iter().copied()).collect(),
        csv: recorder.finish()?,
    };
    for (id, c) in &summary.loops {
        if c.missing_or_old > 0 || c.not_good > 0 {
            warn!(
                loop_id = id,
                applied = c.applied,
                missing_or_old = c.missing_or_old,
                not_good = c.not_good,
                "valve followed OP for some samples"
            );
        }
    }
    Ok(summary)
}

/// The CSV recordings of a run, one file per loop.
struct Recorder {
    writers: Vec<(String, std::io::BufWriter<std::fs::File>)>,
}

impl Recorder {
    fn new(base: Option<&Path>, first_id: u32, loops: u32) -> Result<Recorder, HilError> {
        let mut writers = Vec::new();
        if let Some(base) = base {
            for i in 0..loops {
                let p = super::csv_path_for(base, first_id + i, loops);
                let name = p.display().to_string();
                let io = |source| HilError::Io {
                    path: name.clone(),
                    source,
                };
                let mut w = std::io::BufWriter::new(std::fs::File::create(&p).map_err(io)?);
                writeln!(w, "{CSV_HEADER}").map_err(io)?;
                writers.push((name, w));
            }
        }
        Ok(Recorder { writers })
    }

    fn record(&mut self, i: usize, s: &Sample) -> Result<(), HilError> {
        if let Some((name, w)) = self.writers.get_mut(i) {
            s.write_csv(w).map_err(|source| HilError::Io {
                path: name.clone(),
                source,
            })?;
        }
        Ok(())
    }

    fn finish(mut self) -> Result<Vec<String>, HilError> {
        let mut names = Vec::new();
        for (name, w) in &mut self.writers {
            w.flush().map_err(|source| HilError::Io {
                path: name.clone(),
                source,
            })?;
            names.push(name.clone());
        }
        Ok(names)
    }
}

#[cfg(test)]
mod tests;
