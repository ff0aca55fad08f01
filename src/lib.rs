//! # stictiond
//!
//! A real-time soft-PLC daemon that compensates control-valve stiction in oscillating loops, and the
//! plant simulator that stands on the other side of the same iceoryx2 channel.
//!
//! The code lives in the workspace's crates under `src/` (docs/architecture.md): the pure core
//! (`stictiond-core`), the iceoryx2 contract (`stictiond-wire`), what the binaries share
//! (`stictiond-shell`), the daemon, the gateway and the plant simulator. This library re-exports
//! them by their module paths for the three binaries (`src/bin/`), the tests and the benches.

pub use stictiond_core::{
    analysis, auto_machine, compensator, controller, diagnosis, loop_core, paper, process, sim,
    text, valve,
};
pub use stictiond_daemon as daemon;
#[cfg(feature = "gateway")]
pub use stictiond_gateway as gateway;
pub use stictiond_plant as plant;
pub use stictiond_plant::{demo, replay, report};
pub use stictiond_shell::{cli, logging};
pub use stictiond_wire::{guard, ipc};

/// Configuration: the core's types, file loading, and (with the `gateway` feature) the gateway's.
pub mod config {
    // The gateway's config module re-exports the shell's (core types and `load`) beside its own.
    #[cfg(feature = "gateway")]
    pub use stictiond_gateway::config::*;
    #[cfg(not(feature = "gateway"))]
    pub use stictiond_shell::config::*;
}
