//! # stictiond-plant
//!
//! The plant side: the HIL plant process (this module), the demo ([`demo`]), replay of recorded
//! valve data ([`replay`]) and run reports with figures ([`report`]); every CSV they read goes
//! through [`csv_table`], loop data and the labelled data set through [`dataset`].
//!
//! The HIL plant process (`plantsim run`): PI + valve + process per loop on one side of the
//! iceoryx2 channel, the daemon on the other.
//!
//! * Lock-step: publish OP k, wait (bounded) for the command answering k, apply it, advance. With the
//!   daemon in event mode this is deterministic and gives the same samples, bit for bit, as
//!   `plantsim simulate` of the same configuration.
//! * Free-running: every `tick_ms` apply the newest command (if it answers an OP at most
//!   `command_max_age` samples old and is of good quality; otherwise the valve follows OP), then
//!   measure and publish the next OP. A command that answers the current OP is applied as it is; one
//!   that answers an older OP contributes only its compensation term: u = clamp(OP + f_k).

use crate::config::{HilMode, SimConfig};
use crate::daemon::rt::{self, now_ns};
use crate::ipc::{Channel, Command, OpSample};
use crate::loop_core::Quality;
use crate::sim::{Plant, PlantOutput, Sample, CSV_HEADER};
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use thiserror::Error;
use tracing::{info, warn};

pub mod corpus;
pub mod csv_table;
pub mod dataset;
pub mod demo;
#[cfg(feature = "remote")]
mod remote;
pub mod replay;
pub mod report;

use stictiond_core::{analysis, compensator, diagnosis, loop_core, paper, process, sim, valve};
use stictiond_daemon as daemon;
#[cfg(feature = "remote")]
use stictiond_gateway as gateway;
use stictiond_shell::config;
use stictiond_wire::ipc;

/// Why a HIL run failed.
#[derive(Debug, Error)]
pub enum HilError {
    /// Shared memory.
    #[error("{0}")]
    Ipc(#[from] ipc::IpcError),
    /// Building the plant.
    #[error("{0}")]
    Process(#[from] crate::process::ProcessError),
    /// Talking to a gateway (`hil.transport` = modbus or opcua).
    #[error("gateway: {0}")]
    Gateway(String),
    /// Writing the recording.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Error.
        source: std::io::Error,
    },
}

/// What happened to the commands of one loop.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq, Eq)]
pub struct CommandCounters {
    /// Samples where a good command was applied.
    pub applied: u64,
    /// Samples where the valve followed OP because no command answered in time (or it was too old).
    pub missing_or_old: u64,
    /// Samples where the newest command was not of good quality (stale/bad/bypass): valve followed OP.
    pub not_good: u64,
    /// Applied commands that answered an older OP than the current sample (free-running only).
    pub aged: u64,
}

/// Result of a HIL run.
#[derive(Debug, Clone, Serialize)]
pub struct HilSummary {
    /// Samples run.
    pub samples: u64,
    /// Per loop: id and command counters.
    pub loops: Vec<(u32, CommandCounters)>,
    /// Where the recordings went.
    pub csv: Vec<String>,
}

/// The CSV path of loop `id` when a run has `loops` loops (`run.csv` → `run-<id>.csv` for several).
pub(crate) fn csv_path_for(base: &Path, id: u32, loops: u32) -> PathBuf {
    if loops <= 1 {
        return base.to_path_buf();
    }
    let stem = base
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "run".into());
    let ext = base
        .extension()
        .map(|e| e.to_string_lossy().into_owned())
        .unwrap_or_else(|| "csv".into());
    base.with_file_name(format!("{stem}-{id}.{ext}"))
}

struct Recorder {
    writers: Vec<(String, std::io::BufWriter<std::fs::File>)>,
}

impl Recorder {
    fn new(base: Option<&Path>, first_id: u32, loops: u32) -> Result<Recorder, HilError> {
        let mut writers = Vec::new();
        if let Some(base) = base {
            for i in 0..loops {
                let p = csv_path_for(base, first_id + i, loops);
                let name = p.display().to_string();
                let f = std::fs::File::create(&p).map_err(|e| HilError::Io {
                    path: name.clone(),
                    source: e,
                })?;
                let mut w = std::io::BufWriter::new(f);
                writeln!(w, "{CSV_HEADER}").map_err(|e| HilError::Io {
                    path: name.clone(),
                    source: e,
                })?;
                writers.push((name, w));
            }
        }
        Ok(Recorder { writers })
    }

    fn record(&mut self, i: usize, s: &Sample) -> Result<(), HilError> {
        if let Some((name, w)) = self.writers.get_mut(i) {
            s.write_csv(w).map_err(|e| HilError::Io {
                path: name.clone(),
                source: e,
            })?;
        }
        Ok(())
    }

    fn finish(mut self) -> Result<Vec<String>, HilError> {
        let mut names = Vec::new();
        for (name, w) in &mut self.writers {
            w.flush().map_err(|e| HilError::Io {
                path: name.clone(),
                source: e,
            })?;
            names.push(name.clone());
        }
        Ok(names)
    }
}

/// Runs the plant side for `samples` samples (0 = until `stop`), recording to `csv` if given.
pub fn run(
    cfg: &SimConfig,
    samples: u64,
    csv: Option<&Path>,
    stop: &AtomicBool,
) -> Result<HilSummary, HilError> {
    if cfg.hil.transport != crate::config::HilTransport::Iceoryx2 {
        #[cfg(feature = "remote")]
        return remote::run(cfg, samples, csv, stop);
        #[cfg(not(feature = "remote"))]
        return Err(HilError::Gateway(format!(
            "hil.transport = {:?} needs plantsim built with the `gateway` feature (the default)",
            cfg.hil.transport
        )));
    }
    let h = &cfg.hil;
    let n = h.loops as usize;
    let first_id = cfg.run.loop_id;
    let channel = Channel::with_root(&h.namespace, h.prefix.as_deref(), h.root_path.as_deref())?;
    let node = channel.node(&format!("plantsim_{}", std::process::id()))?;
    let op_svc = channel.op_service(&node)?;
    let op_events = channel.event_service(&node, ipc::OP_READY)?;
    let mut op_pub = ipc::batch_publisher::<OpSample>(&op_svc, &op_events, n)?;
    let cmd_svc = channel.cmd_service(&node)?;
    let cmd_sub = cmd_svc
        .subscriber_builder()
        .create()
        .map_err(|e| ipc::IpcError(format!("create subscriber: {e:?}")))?;
    let cmd_events = channel.event_service(&node, ipc::CMD_READY)?;
    let cmd_listener = cmd_events
        .listener_builder()
        .create()
        .map_err(|e| ipc::IpcError(format!("create listener: {e:?}")))?;

    let mut plants = (0..n)
        .map(|_| Plant::new(cfg))
        .collect::<Result<Vec<_>, _>>()?;
    let mut recorder = Recorder::new(csv, first_id, h.loops)?;
    let mut counters = vec![CommandCounters::default(); n];
    let mut latest: Vec<Option<Command>> = vec![None; n];
    let mut outputs: Vec<PlantOutput> = Vec::with_capacity(n);
    let mut batch: Vec<OpSample> = Vec::with_capacity(n);
    let run_start = now_ns();
    let index_of = |loop_id: u32| -> Option<usize> {
        let i = loop_id.checked_sub(first_id)? as usize;
        (i < n).then_some(i)
    };
    info!(loops = n, mode = ?h.mode, namespace = %h.namespace, "plant running");

    let period = h.tick_ms * 1_000_000;
    let span = cfg.valve.span();
    let max_age = h.command_max_age;
    let mut next = now_ns() + period;
    let mut k: u64 = 0;
    let mut last_cleanup = now_ns();
    // Free-running: the OP published last tick waits for its command until this tick.
    let mut published: Vec<OpSample> = Vec::with_capacity(n);

    while (samples == 0 || k < samples) && !stop.load(Ordering::Relaxed) {
        match h.mode {
            HilMode::Lockstep => {
                outputs.clear();
                batch.clear();
                let ts = now_ns();
                for (i, p) in plants.iter_mut().enumerate() {
                    let o = p.measure();
                    batch.push(OpSample {
                        loop_id: first_id + i as u32,
                        reserved: 0,
                        seq: o.k,
                        timestamp_ns: ts,
                        op: o.op,
                        sp: o.sp,
                        pv: o.pv,
                    });
                    outputs.push(o);
                }
                op_pub.send(&batch)?;
                let deadline = now_ns() + h.lockstep_timeout_ms * 1_000_000;
                loop {
                    ipc::drain(&cmd_sub, |_, _, c| {
                        if let Some(i) = index_of(c.loop_id) {
                            if c.seq == batch[i].seq && c.op_timestamp_ns == ts {
                                latest[i] = Some(*c);
                            }
                        }
                    })?;
                    let all = latest
                        .iter()
                        .all(|c| c.is_some_and(|c| c.op_timestamp_ns == ts));
                    let now = now_ns();
                    if all || now >= deadline || stop.load(Ordering::Relaxed) {
                        break;
                    }
                    let wait = Duration::from_nanos((deadline - now).min(20_000_000));
                    let _ = cmd_listener.timed_wait(|_| {}, wait);
                }
                for i in 0..n {
                    let cmd = latest[i].filter(|c| c.op_timestamp_ns == ts);
                    let applied = apply_decision(cmd, &mut counters[i]);
                    actuate_and_record(
                        &mut recorder,
                        &mut plants[i],
                        i,
                        &outputs[i],
                        applied,
                        cmd,
                    )?;
                }
            }
            HilMode::FreeRunning => {
                rt::sleep_until(next);
                next += period;
                let now = now_ns();
                if now > next {
                    next = now + period;
                }
                ipc::drain(&cmd_sub, |_, _, c| {
                    if let Some(i) = index_of(c.loop_id) {
                        if c.op_timestamp_ns >= run_start
                            && latest[i].is_none_or(|l| {
                                c.seq >= l.seq || c.op_timestamp_ns > l.op_timestamp_ns
                            })
                        {
                            latest[i] = Some(*c);
                        }
                    }
                })?;
                // Apply commands to the sample published last tick, then measure the next one.
                if !published.is_empty() {
                    for i in 0..n {
                        let o = outputs[i];
                        let cmd = latest[i].filter(|c| {
                            c.seq <= o.k && o.k - c.seq <= max_age && c.op_timestamp_ns >= run_start
                        });
                        let mut applied = apply_decision(cmd, &mut counters[i]);
                        if let (Some(_), Some(c)) = (applied, cmd) {
                            if c.seq != o.k {
                                // The command answers an older OP: apply its compensation term to the
                                // current OP rather than its old u, so the OP path gets no extra delay.
                                counters[i].aged += 1;
                                applied = Some(span.clip(o.op + c.fk));
                            }
                        }
                        actuate_and_record(&mut recorder, &mut plants[i], i, &o, applied, cmd)?;
                    }
                    k += 1;
                    if samples != 0 && k >= samples {
                        break;
                    }
                }
                outputs.clear();
                published.clear();
                let ts = now_ns();
                for (i, p) in plants.iter_mut().enumerate() {
                    let o = p.measure();
                    published.push(OpSample {
                        loop_id: first_id + i as u32,
                        reserved: 0,
                        seq: o.k,
                        timestamp_ns: ts,
                        op: o.op,
                        sp: o.sp,
                        pv: o.pv,
                    });
                    outputs.push(o);
                }
                op_pub.send(&published)?;
                // Periodically reclaim what a SIGKILLed daemon left, so its restart finds free ports.
                if ts.saturating_sub(last_cleanup) > 1_000_000_000 {
                    node.try_cleanup_dead_nodes();
                    last_cleanup = ts;
                }
                continue;
            }
        }
        k += 1;
    }
    let csv = recorder.finish()?;
    let summary = HilSummary {
        samples: k,
        loops: (0..n).map(|i| (first_id + i as u32, counters[i])).collect(),
        csv,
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

/// Applies `applied` (or OP) to the valve of `plant`, advances it, and records sample `o` of loop `i`.
fn actuate_and_record(
    recorder: &mut Recorder,
    plant: &mut Plant,
    i: usize,
    o: &PlantOutput,
    applied: Option<f64>,
    cmd: Option<Command>,
) -> Result<(), HilError> {
    let mv = plant.actuate(applied);
    let fk = if applied.is_some() {
        cmd.map(|c| c.fk).unwrap_or(0.0)
    } else {
        0.0
    };
    recorder.record(
        i,
        &Sample {
            k: o.k,
            t: o.t,
            sp: o.sp,
            pv: o.pv,
            op: o.op,
            fk,
            u: applied.unwrap_or(o.op),
            mv,
        },
    )
}

/// The command the valve gets: `Some(u)` for a good command, `None` (follow OP) otherwise.
fn apply_decision(cmd: Option<Command>, counters: &mut CommandCounters) -> Option<f64> {
    match cmd {
        None => {
            counters.missing_or_old += 1;
            None
        }
        Some(c) if Quality::from_u8(c.quality) == Quality::Good && c.u.is_finite() => {
            counters.applied += 1;
            Some(c.u)
        }
        Some(_) => {
            counters.not_good += 1;
            None
        }
    }
}
