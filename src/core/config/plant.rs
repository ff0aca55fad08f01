//! Configuration of a simulated loop: controller, valve, process, setpoint, disturbances, compensator,
//! metrics window, and the seed-paper experiment (`[paper]`).

use super::{
    check, finite, non_negative, positive, span_end, Invalid, Validate, MAX_SAMPLE_TIME_S,
};
use crate::compensator::Method;
use crate::valve::{ModelKind, Span};
use serde::{Deserialize, Serialize};

/// A complete simulated loop (`plantsim simulate`, `plantsim paper`, `plantsim run`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Run length and sample time.
    #[serde(default)]
    pub run: RunConfig,
    /// The PI controller (the DCS).
    pub controller: ControllerConfig,
    /// The sticky valve.
    pub valve: ValveConfig,
    /// The process.
    pub process: ProcessConfig,
    /// Setpoint schedule.
    #[serde(default)]
    pub setpoint: SetpointConfig,
    /// Load and measurement disturbances.
    #[serde(default)]
    pub disturbance: DisturbanceConfig,
    /// The compensator used by `simulate` (and by the daemon in HIL runs of this file).
    #[serde(default)]
    pub compensator: Method,
    /// Window over which metrics are computed.
    #[serde(default)]
    pub metrics: MetricsConfig,
    /// The seed-paper experiment: cases to run and compare with Table 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub paper: Option<PaperConfig>,
    /// Hardware-in-the-loop settings for `plantsim run`.
    #[serde(default)]
    pub hil: HilConfig,
}

/// Run length and timing.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Number of samples to simulate.
    #[serde(default = "default_samples")]
    pub samples: u64,
    /// Sample time h, s of process time.
    #[serde(default = "default_sample_time")]
    pub sample_time: f64,
    /// Sample at which the compensator is switched on.
    #[serde(default)]
    pub switch_on_sample: u64,
    /// Loop id used on the wire in HIL runs.
    #[serde(default = "default_loop_id")]
    pub loop_id: u32,
}

fn default_samples() -> u64 {
    1000
}
fn default_sample_time() -> f64 {
    1.0
}
fn default_loop_id() -> u32 {
    1
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            samples: default_samples(),
            sample_time: default_sample_time(),
            switch_on_sample: 0,
            loop_id: default_loop_id(),
        }
    }
}

/// PI controller `Kc (1 + 1/(Ti s))`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Proportional gain Kc, % of OP per PV unit (negative for reverse-acting loops).
    pub kc: f64,
    /// Integral time Ti, s (0 = no integral action).
    pub ti: f64,
    /// Lowest OP, %.
    #[serde(default = "zero")]
    pub out_min: f64,
    /// Highest OP, %.
    #[serde(default = "hundred")]
    pub out_max: f64,
    /// OP at rest (the operating point), %; the process works in deviation from it.
    #[serde(default = "fifty")]
    pub bias: f64,
}

fn zero() -> f64 {
    0.0
}
fn hundred() -> f64 {
    100.0
}
fn fifty() -> f64 {
    50.0
}

/// The valve and its stiction.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ValveConfig {
    /// Stiction model.
    #[serde(default)]
    pub model: ModelKind,
    /// S: deadband + stickband, % of span.
    pub s: f64,
    /// J: slip jump, % of span.
    pub j: f64,
    /// Lower end of the valve span, %.
    #[serde(default = "zero")]
    pub span_min: f64,
    /// Upper end of the valve span, %.
    #[serde(default = "hundred")]
    pub span_max: f64,
}

impl ValveConfig {
    /// The valve span.
    pub fn span(&self) -> Span {
        Span {
            min: self.span_min,
            max: self.span_max,
        }
    }
}

/// Kind of process.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum ProcessKind {
    /// First order plus dead time `K e^{-θs}/(τs+1)`.
    #[default]
    Fopdt,
    /// Integrating `K e^{-θs}/s` (level-type loops).
    Integrating,
}

/// The process.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ProcessConfig {
    /// Kind of dynamics.
    #[serde(default, rename = "type")]
    pub kind: ProcessKind,
    /// Gain K (PV units per %; per % per second for an integrating process).
    pub gain: f64,
    /// Time constant τ, s (FOPDT only).
    #[serde(default)]
    pub time_constant: f64,
    /// Dead time θ, s; must be a whole number of sample times.
    #[serde(default)]
    pub dead_time: f64,
}

/// Setpoint: constant, with an optional step.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct SetpointConfig {
    /// Setpoint, PV units (deviation from the operating point).
    #[serde(default)]
    pub value: f64,
    /// Size of a setpoint step, PV units.
    #[serde(default)]
    pub step: f64,
    /// Sample at which the step happens.
    #[serde(default)]
    pub step_at: u64,
}

/// Disturbances: a load step at the process input, a sinusoid and white noise on the measured PV.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DisturbanceConfig {
    /// Load step added to the process input, % of span.
    #[serde(default)]
    pub load_step: f64,
    /// Sample at which the load step happens.
    #[serde(default)]
    pub load_step_at: u64,
    /// Amplitude of a sinusoidal disturbance added to PV, PV units.
    #[serde(default)]
    pub sine_amplitude: f64,
    /// Period of the sinusoidal disturbance, s.
    #[serde(default = "default_sine_period")]
    pub sine_period: f64,
    /// Amplitude of a square-wave disturbance added to PV, PV units (+A for the first half of
    /// each period, −A for the second).
    #[serde(default)]
    pub square_amplitude: f64,
    /// Period of the square wave, s.
    #[serde(default = "default_sine_period")]
    pub square_period: f64,
    /// Standard deviation of white Gaussian noise on the measured PV, PV units.
    #[serde(default)]
    pub noise_std: f64,
    /// Seed of the noise generator (runs are reproducible).
    #[serde(default = "default_seed")]
    pub noise_seed: u64,
}

fn default_sine_period() -> f64 {
    100.0
}
fn default_seed() -> u64 {
    1
}

impl Default for DisturbanceConfig {
    fn default() -> Self {
        DisturbanceConfig {
            load_step: 0.0,
            load_step_at: 0,
            sine_amplitude: 0.0,
            sine_period: default_sine_period(),
            square_amplitude: 0.0,
            square_period: default_sine_period(),
            noise_std: 0.0,
            noise_seed: default_seed(),
        }
    }
}

/// The metrics window, in samples `[window_start, window_end)`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields)]
pub struct MetricsConfig {
    /// First sample of the window.
    #[serde(default)]
    pub window_start: u64,
    /// One past the last sample of the window (default: the end of the run).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window_end: Option<u64>,
}

/// The seed experiment: a list of cases, each a compensator compared with one row of Table 1.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PaperConfig {
    /// The cases, run in order.
    #[serde(rename = "case")]
    pub cases: Vec<PaperCase>,
}

/// Which row of the paper's Table 1 a case is compared with.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum PaperRow {
    /// "Without compensation".
    None,
    /// "Compensation by knocker method".
    Knocker,
    /// "Compensation by proposed method" (sinusoid).
    Sinusoid,
}

/// One case of the paper experiment.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PaperCase {
    /// Name shown in the table.
    pub label: String,
    /// Table 1 row it is compared with.
    pub paper_row: PaperRow,
    /// The compensator.
    pub compensator: Method,
}

/// Timing of the HIL plant process.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "snake_case")]
pub enum HilMode {
    /// Publish OP k, wait (bounded) for the command answering k, then advance: deterministic.
    #[default]
    Lockstep,
    /// Advance on the plant's own clock every `tick_ms`, applying the newest command.
    FreeRunning,
}

/// `plantsim run` settings.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct HilConfig {
    /// Timing mode.
    #[serde(default)]
    pub mode: HilMode,
    /// Wall-clock period of one plant sample in free-running mode, ms.
    #[serde(default = "default_tick_ms")]
    pub tick_ms: u64,
    /// A command answering an OP older than this many samples is ignored (valve follows OP).
    #[serde(default = "default_command_max_age")]
    pub command_max_age: u64,
    /// Lock-step: how long to wait for the answering command before the valve follows OP, ms.
    #[serde(default = "default_lockstep_timeout_ms")]
    pub lockstep_timeout_ms: u64,
    /// iceoryx2 service namespace (must match the daemon's).
    #[serde(default = "default_namespace")]
    pub namespace: String,
    /// iceoryx2 resource prefix (default: iceoryx2's own); must match the daemon's `ipc.prefix`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prefix: Option<String>,
    /// Directory of iceoryx2's node, service and event files (default: iceoryx2's own,
    /// `/tmp/iceoryx2/`); must match the daemon's `ipc.root_path`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub root_path: Option<std::path::PathBuf>,
    /// Number of identical loops simulated, with ids `run.loop_id`, `run.loop_id + 1`, …
    #[serde(default = "default_loops")]
    pub loops: u32,
    /// How the plant reaches the daemon: iceoryx2 (default), or Modbus/OPC UA via a gateway.
    #[serde(default)]
    pub transport: super::HilTransport,
    /// Where the gateway is (`transport = "modbus"` or `"opcua"`), see docs/gateway.md.
    #[serde(default)]
    pub gateway: super::HilGatewayConfig,
}

fn default_loops() -> u32 {
    1
}

fn default_tick_ms() -> u64 {
    10
}
fn default_command_max_age() -> u64 {
    3
}
fn default_lockstep_timeout_ms() -> u64 {
    1000
}
/// The default iceoryx2 service namespace.
pub(crate) fn default_namespace() -> String {
    "stictiond".into()
}

impl Default for HilConfig {
    fn default() -> Self {
        HilConfig {
            mode: HilMode::default(),
            tick_ms: default_tick_ms(),
            command_max_age: default_command_max_age(),
            lockstep_timeout_ms: default_lockstep_timeout_ms(),
            namespace: default_namespace(),
            prefix: None,
            root_path: None,
            loops: default_loops(),
            transport: Default::default(),
            gateway: Default::default(),
        }
    }
}

/// Most samples of one simulation (`run.samples`): `plantsim simulate` and `paper` keep every
/// sample in memory (about 80 bytes each).
pub(crate) const MAX_SAMPLES: u64 = 10_000_000;
/// Longest dead time, samples (`process.dead_time / run.sample_time`: the delay line's length).
pub(crate) const MAX_DEAD_TIME_SAMPLES: f64 = 100_000.0;
/// Longest `hil.tick_ms` and `hil.lockstep_timeout_ms`, ms (one hour).
pub(crate) const MAX_HIL_MS: u64 = 3_600_000;
/// Largest `hil.command_max_age`, samples.
pub(crate) const MAX_COMMAND_AGE: u64 = 10_000;

/// Checks a compensator method, prefixing its keys with `prefix`.
pub(crate) fn validate_method(m: &Method, prefix: &str) -> Result<(), Invalid> {
    m.validate().map_err(|(k, r)| (format!("{prefix}.{k}"), r))
}

/// Checks a namespace: non-empty, `[A-Za-z0-9_-]` only (it becomes part of service names).
pub fn validate_namespace(ns: &str, key: &str) -> Result<(), Invalid> {
    check(
        !ns.is_empty()
            && ns.len() <= 64
            && ns
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-'),
        key,
        || format!("must be 1-64 characters of A-Z a-z 0-9 _ -, got {ns:?}"),
    )
}

/// Checks an iceoryx2 resource prefix: 1-32 characters of `[A-Za-z0-9_]` (it starts file names).
pub fn validate_prefix(p: &str, key: &str) -> Result<(), Invalid> {
    check(
        !p.is_empty() && p.len() <= 32 && p.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'),
        key,
        || format!("must be 1-32 characters of A-Z a-z 0-9 _, got {p:?}"),
    )
}

/// Longest accepted iceoryx2 root path for resource prefix `prefix` (default `iox2_`), bytes.
///
/// iceoryx2 puts its event sockets directly under the root path, named
/// `<prefix><node id, up to 39 digits>.event`, and a Unix socket path must fit in 107 bytes.
pub(crate) fn root_path_max(prefix: Option<&str>) -> usize {
    let prefix_len = prefix.map_or(5, str::len);
    (107 - 1 - 39 - ".event".len()).saturating_sub(prefix_len)
}

/// Checks an iceoryx2 root path: absolute, UTF-8, short enough for the event sockets under it
/// ([`root_path_max`]), free of the characters iceoryx2 rejects in paths, and a directory, or
/// creatable as one, on this machine (the one check that looks at the file system).
pub fn validate_root_path(
    p: &std::path::Path,
    prefix: Option<&str>,
    key: &str,
) -> Result<(), Invalid> {
    let text = p.to_str().unwrap_or("");
    let max = root_path_max(prefix);
    check(
        p.is_absolute()
            && !text.is_empty()
            && text.len() <= max
            && !text
                .chars()
                .any(|c| c.is_control() || "<>\"|?*".contains(c)),
        key,
        || {
            format!(
                "must be an absolute path of at most {max} bytes (with this prefix) without control characters or <>\"|?*, got {:?}",
                p.display().to_string()
            )
        },
    )?;
    // It is created if missing: whatever of it exists must be a directory, and so must the
    // nearest existing ancestor (a file there would fail only at start, with exit 1).
    if let Some(existing) = p.ancestors().find(|a| std::fs::symlink_metadata(a).is_ok()) {
        let is_dir = std::fs::metadata(existing).is_ok_and(|m| m.is_dir());
        check(is_dir, key, || {
            if existing == p {
                format!("{} exists and is not a directory", p.display())
            } else {
                format!(
                    "cannot be created: {} is not a directory",
                    existing.display()
                )
            }
        })?;
    }
    Ok(())
}

impl Validate for SimConfig {
    fn validate(&self) -> Result<(), Invalid> {
        self.validate_run_and_controller()?;
        self.validate_valve_and_process()?;
        self.validate_inputs_and_compensator()?;
        self.validate_hil()?;
        Ok(())
    }
}

impl SimConfig {
    /// `[run]` and `[controller]`.
    fn validate_run_and_controller(&self) -> Result<(), Invalid> {
        let r = &self.run;
        check(
            (1..=MAX_SAMPLES).contains(&r.samples),
            "run.samples",
            || format!("must be between 1 and {MAX_SAMPLES}, got {}", r.samples),
        )?;
        positive(r.sample_time, "run.sample_time")?;
        check(
            r.sample_time <= MAX_SAMPLE_TIME_S,
            "run.sample_time",
            || {
                format!(
                    "must be at most {MAX_SAMPLE_TIME_S} s, got {}",
                    r.sample_time
                )
            },
        )?;
        let c = &self.controller;
        finite(c.kc, "controller.kc")?;
        non_negative(c.ti, "controller.ti")?;
        span_end(c.out_min, "controller.out_min")?;
        span_end(c.out_max, "controller.out_max")?;
        check(c.out_min < c.out_max, "controller.out_max", || {
            format!(
                "must be greater than out_min ({}), got {}",
                c.out_min, c.out_max
            )
        })?;
        finite(c.bias, "controller.bias")?;
        check(
            c.bias >= c.out_min && c.bias <= c.out_max,
            "controller.bias",
            || {
                format!(
                    "must lie within [out_min, out_max] = [{}, {}], got {}",
                    c.out_min, c.out_max, c.bias
                )
            },
        )?;
        Ok(())
    }

    /// `[valve]` and `[process]` (the dead time in whole samples of `run.sample_time`).
    fn validate_valve_and_process(&self) -> Result<(), Invalid> {
        let r = &self.run;
        let v = &self.valve;
        non_negative(v.s, "valve.s")?;
        non_negative(v.j, "valve.j")?;
        span_end(v.span_min, "valve.span_min")?;
        span_end(v.span_max, "valve.span_max")?;
        check(v.span_min < v.span_max, "valve.span_max", || {
            format!(
                "must be greater than span_min ({}), got {}",
                v.span_min, v.span_max
            )
        })?;
        let p = &self.process;
        finite(p.gain, "process.gain")?;
        non_negative(p.dead_time, "process.dead_time")?;
        if p.kind == ProcessKind::Fopdt {
            positive(p.time_constant, "process.time_constant")?;
        }
        let d = p.dead_time / r.sample_time;
        check(d <= MAX_DEAD_TIME_SAMPLES, "process.dead_time", || {
            format!(
                "must be at most {MAX_DEAD_TIME_SAMPLES} samples of run.sample_time = {} s, got {} s = {d} samples",
                r.sample_time, p.dead_time
            )
        })?;
        check(
            (d - d.round()).abs() <= 1e-9 * d.max(1.0),
            "process.dead_time",
            || {
                format!(
                    "{} s is not a whole number of samples of run.sample_time = {} s",
                    p.dead_time, r.sample_time
                )
            },
        )?;
        Ok(())
    }

    /// `[setpoint]`, `[disturbance]`, `[compensator]`, `[metrics]` (its window inside the run) and `[paper]`.
    fn validate_inputs_and_compensator(&self) -> Result<(), Invalid> {
        let r = &self.run;
        finite(self.setpoint.value, "setpoint.value")?;
        finite(self.setpoint.step, "setpoint.step")?;
        let dist = &self.disturbance;
        finite(dist.load_step, "disturbance.load_step")?;
        non_negative(dist.sine_amplitude, "disturbance.sine_amplitude")?;
        positive(dist.sine_period, "disturbance.sine_period")?;
        non_negative(dist.square_amplitude, "disturbance.square_amplitude")?;
        positive(dist.square_period, "disturbance.square_period")?;
        non_negative(dist.noise_std, "disturbance.noise_std")?;
        validate_method(&self.compensator, "compensator")?;
        if let Some(end) = self.metrics.window_end {
            check(
                end > self.metrics.window_start,
                "metrics.window_end",
                || {
                    format!(
                        "must be greater than window_start ({}), got {end}",
                        self.metrics.window_start
                    )
                },
            )?;
        }
        check(
            self.metrics.window_start < r.samples,
            "metrics.window_start",
            || {
                format!(
                    "must be less than run.samples ({}), got {}",
                    r.samples, self.metrics.window_start
                )
            },
        )?;
        if let Some(paper) = &self.paper {
            check(!paper.cases.is_empty(), "paper.case", || {
                "needs at least one case".into()
            })?;
            for (i, case) in paper.cases.iter().enumerate() {
                super::printable(&case.label, &format!("paper.case[{i}].label"))?;
                validate_method(&case.compensator, &format!("paper.case[{i}].compensator"))?;
            }
        }
        Ok(())
    }

    /// `[hil]`.
    fn validate_hil(&self) -> Result<(), Invalid> {
        let h = &self.hil;
        for (v, key) in [
            (h.tick_ms, "hil.tick_ms"),
            (h.lockstep_timeout_ms, "hil.lockstep_timeout_ms"),
        ] {
            check((1..=MAX_HIL_MS).contains(&v), key, || {
                format!("must be between 1 and {MAX_HIL_MS} ms, got {v}")
            })?;
        }
        check(
            (1..=MAX_COMMAND_AGE).contains(&h.command_max_age),
            "hil.command_max_age",
            || {
                format!(
                    "must be between 1 and {MAX_COMMAND_AGE} samples, got {}",
                    h.command_max_age
                )
            },
        )?;
        validate_namespace(&h.namespace, "hil.namespace")?;
        if let Some(p) = &h.prefix {
            validate_prefix(p, "hil.prefix")?;
        }
        if let Some(r) = &h.root_path {
            validate_root_path(r, h.prefix.as_deref(), "hil.root_path")?;
        }
        check(h.loops >= 1 && h.loops <= 100_000, "hil.loops", || {
            format!("must be between 1 and 100000, got {}", h.loops)
        })?;
        super::validate_hil_gateway(h.transport, &h.gateway, h.loops)?;
        Ok(())
    }
}
