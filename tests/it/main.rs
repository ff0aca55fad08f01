//! The integration tests, as one test binary (one build and one link instead of twenty; see
//! docs/architecture.md). Each module is one former `tests/*.rs` file; `common` is their harness.
//! A new file here must be added below, or it is not compiled: `.ci/run` checks that.

mod common;

#[global_allocator]
static GLOBAL: common::alloc::Counting = common::alloc::Counting;

mod alloc_free;
mod auto;
mod auto_no_alloc;
mod auto_slow;
mod cli_config;
mod cli_tools;
mod config_docs;
mod diagnosis;
mod diagnosis_hostile;
mod example_configs;
mod fail_safe;
mod gateway;
mod hil;
mod log_pipe;
mod no_alloc;
mod output_hostile;
mod paper;
mod report;
mod service;
mod shell_safety;
mod valve_reference;
