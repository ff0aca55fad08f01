//! # stictiond-plant
//!
//! The plant side: the HIL plant process (this module), the demo ([`demo`]), replay of recorded
//! valve data ([`replay`]) and run reports with figures ([`report`]); every CSV they read goes
//! through [`csv_table`], loop data and the labelled data set through [`dataset`].
//!
//! The HIL plant process (`plantsim run`): PI + valve + process per loop on one side of the
//! channel, the daemon on the other. The loop is written once (`hil.rs`) over a transport trait
//! that only moves samples: iceoryx2 (`iceoryx.rs`), or Modbus TCP / OPC UA through a
//! `stictiond-gateway` (`remote.rs`, feature `remote`).
//!
//! * Lock-step: publish OP k, wait (bounded) for the command answering k, apply it, advance. With the
//!   daemon in event mode this is deterministic and gives the same samples, bit for bit, as
//!   `plantsim simulate` of the same configuration.
//! * Free-running: every `tick_ms` apply the newest command (if it answers an OP at most
//!   `command_max_age` samples old and is of good quality; otherwise the valve follows OP), then
//!   measure and publish the next OP. A command that answers the current OP is applied as it is; one
//!   that answers an older OP contributes only its compensation term: u = clamp(OP + f_k).

use crate::config::{HilTransport, SimConfig};
use iceoryx::Iceoryx2;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use thiserror::Error;

pub mod boost;
pub mod corpus;
pub mod csv_table;
pub mod dataset;
pub mod demo;
mod hil;
mod iceoryx;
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

/// Runs the plant side for `samples` samples (0 = until `stop`), recording to `csv` if given.
pub fn run(
    cfg: &SimConfig,
    samples: u64,
    csv: Option<&Path>,
    stop: &AtomicBool,
) -> Result<HilSummary, HilError> {
    match cfg.hil.transport {
        HilTransport::Iceoryx2 => hil::run(cfg, Iceoryx2::open(cfg)?, samples, csv, stop),
        #[cfg(feature = "remote")]
        _ => remote::run(cfg, samples, csv, stop),
        #[cfg(not(feature = "remote"))]
        other => Err(HilError::Gateway(format!(
            "hil.transport = {other:?} needs plantsim built with the `gateway` feature (the default)"
        ))),
    }
}
