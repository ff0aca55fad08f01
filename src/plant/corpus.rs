//! The labelled simulated corpus the learned verdict is trained on (issue 15), and its training.
//!
//! Every loop is drawn from a fixed seed and its index ([`LoopSpec::draw`]), simulated with the
//! project's own plant ([`crate::sim::Plant`]: the PI of the DCS, the valve models of
//! [`crate::valve`], FOPDT or integrating process) and diagnosed with the learned design, which
//! gives the feature vector. Draws (all independent, log-uniform where written logU):
//!
//! * process: 65 % self-regulating, K ∈ logU[0.3, 5], τ = h·logU[2, 200], θ = max(h, τ·logU[0.02, 1]);
//!   35 % integrating, K = 1/(h·logU[20, 2000]) (PV units per %·s), θ = h·logU[1, 30];
//!   h ∈ {0.1, 0.5, 1, 2, 5} s;
//! * tuning: SIMC with λ = θ·logU[0.1, 5] (near-unstable → sluggish), Kc × logU[0.8, 1.4];
//!   then, on 15 % of the loops (sticky or not alike), *near-unstable*: Kc = K_u·U[0.55, 0.85],
//!   K_u the ultimate gain of the PI (SIMC Tᵢ) on the continuous process with θ + h/2 of delay
//!   (phase crossover found by bisection): a lightly damped loop that rings at its own frequency;
//! * valve: 55 % sticky (Choudhury, Kano, He equally; S ∈ U[0.3, 10] %, J = S·U[0, 1]), else linear;
//! * PV noise: none (15 %) or σ = logU[0.01, 3] × the noise-free cycle's PV standard deviation
//!   (or the PV scale of a 2 % OP move for a loop without one);
//! * external disturbance on 85 % of linear loops and 35 % of sticky ones, the same draws for
//!   both: shape sine 20 %, square 15 %, sawtooth 15 %, *upstream* 15 % (the PV of another
//!   sticky loop, see below), random (first-order filtered noise) 20 %, drift (random walk) 15 %;
//!   amplitude logU[0.2, 5] × the PV scale, period h·logU[8, N/4]. It enters (issue 15, round 2)
//!   added to PV (40 %), added to PV through a first-order lag of time constant
//!   period·U[0.05, 0.5] (30 %), or as a load at the process input (30 %; amplitude
//!   logU[0.2, 5] × 2 % OP), so that it reaches PV through the loop's own process. A linear
//!   valve with any of them is *not stiction*: clean, regular, non-sinusoidal cycles of linear
//!   loops are in the corpus so that oscillation quality alone is no stiction evidence;
//! * upstream disturbance: a second loop simulated in lock-step with the same plant model: FOPDT
//!   K = 1, τ = period/8, θ = max(h, τ·U[0.1, 0.5]), a Choudhury, Kano or He valve with
//!   S ∈ U[1, 8] %, J = S·U[0, 1], SIMC PI with λ = θ·logU[0.5, 3]; its PV (a stick–slip cycle
//!   whose period is its own, about the drawn one) divided by S, times the amplitude;
//! * setpoint step (20 %) and load step (20 %, ±U[1, 8] % OP) at a random sample of the record;
//! * record length N ∈ {1000, 2000, 4000, 8000} samples after a warm-up of max(300, 5(τ+θ)/h).
//!
//! Loops whose OP saturates (more than 2 % of the record at 0 or 100 %) or whose PV is not finite
//! are redrawn with the next sub-seed: their verdict would be about saturation, not about the
//! valve. The label is the valve: sticky ⇒ stiction.

use crate::boost::{self, BoostParams};
use crate::config::{
    ControllerConfig, DisturbanceConfig, ProcessConfig, ProcessKind, RunConfig, SetpointConfig,
    SimConfig, ValveConfig,
};
use crate::diagnosis::model::{Classifier, Kind, Logistic, Model, MODEL_VERSION};
use crate::diagnosis::{
    diagnose_with, Design, DiagnosisConfig, Features, LoopType, Verdict, Workspace, N_FEATURES,
};
use crate::sim::Plant;
use crate::valve::ModelKind;
use serde::Serialize;

/// Deterministic generator (SplitMix64).
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Rng {
        Rng(seed ^ 0x5DEE_CE66_D1CE_4E5B)
    }
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [a, b).
    pub fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.uniform()
    }
    /// Log-uniform in [a, b).
    pub fn log_range(&mut self, a: f64, b: f64) -> f64 {
        (a.ln() + (b.ln() - a.ln()) * self.uniform()).exp()
    }
    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.uniform() < p
    }
    /// Standard Gaussian.
    pub fn gaussian(&mut self) -> f64 {
        let (u1, u2) = (self.uniform().max(1e-300), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// Shape of an external PV disturbance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    /// None.
    None,
    /// Sinusoid.
    Sine,
    /// Square wave.
    Square,
    /// First-order filtered white noise (time constant period/2π).
    Random,
    /// Random walk.
    Drift,
    /// Sawtooth (slow rise, sudden fall).
    Sawtooth,
    /// The PV of another loop with a sticky valve (a stick–slip cycle), see the module docs.
    Upstream,
}

/// Where an external disturbance enters the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Entry {
    /// Added to PV.
    Pv,
    /// Added to PV through a first-order lag.
    PvLag,
    /// A load at the process input (% OP), filtered by the process itself.
    Load,
}

/// One corpus loop: everything needed to simulate it again.
#[derive(Debug, Clone, Serialize)]
pub struct LoopSpec {
    /// Corpus seed and index.
    pub seed: u64,
    /// Index in the corpus.
    pub index: u64,
    /// Simulator configuration (process, PI, valve, noise, steps).
    #[serde(skip)]
    pub sim: SimConfig,
    /// Loop type as the diagnosis is told.
    pub loop_type: LoopType,
    /// Valve model.
    pub valve: ModelKind,
    /// S and J, %.
    pub s: f64,
    /// J, %.
    pub j: f64,
    /// Process gain, time constant, dead time.
    pub k: f64,
    /// τ, s (0 for integrating).
    pub tau: f64,
    /// θ, s.
    pub theta: f64,
    /// λ/θ of the SIMC tuning (small: aggressive).
    pub lambda_ratio: f64,
    /// Sample time, s.
    pub h: f64,
    /// PV noise σ relative to the noise-free cycle's PV std (0: none).
    pub noise_rel: f64,
    /// External disturbance shape, amplitude (PV units) and period (s).
    pub disturbance: Shape,
    /// Amplitude, PV units.
    pub dist_amplitude: f64,
    /// Period, s.
    pub dist_period: f64,
    /// PV scale of a 2 % OP move (the unit of the relative amplitudes).
    pub pv_scale: f64,
    /// Where the disturbance enters.
    pub dist_entry: Entry,
    /// Time constant of the PV-side lag (entry `PvLag`), s.
    pub dist_lag: f64,
    /// Kc set to a fraction of the ultimate gain (near-unstable tuning).
    pub near_unstable: bool,
    /// The upstream loop (shape `Upstream`).
    #[serde(skip)]
    pub upstream: Option<SimConfig>,
    /// Warm-up samples (not recorded).
    pub warmup: usize,
    /// Recorded samples.
    pub samples: usize,
    /// Label: the valve is sticky.
    pub stiction: bool,
}

/// A recorded corpus loop.
#[derive(Debug, Clone, Default)]
pub struct Record {
    /// Setpoint.
    pub sp: Vec<f64>,
    /// PV.
    pub pv: Vec<f64>,
    /// OP.
    pub op: Vec<f64>,
}

const SAMPLE_TIMES: [f64; 5] = [0.1, 0.5, 1.0, 2.0, 5.0];
const LENGTHS: [usize; 4] = [1000, 2000, 4000, 8000];

/// The process of a corpus loop: sample time h, integrating or not, gain K, time constant τ and
/// dead time θ (whole samples).
fn draw_process(r: &mut Rng) -> (f64, bool, f64, f64, f64) {
    let h = SAMPLE_TIMES[(r.uniform() * 5.0) as usize % 5];
    let integrating = r.chance(0.35);
    let (k, tau, theta) = if integrating {
        (
            1.0 / (h * r.log_range(20.0, 2000.0)),
            0.0,
            h * r.log_range(1.0, 30.0).round(),
        )
    } else {
        let tau = h * r.log_range(2.0, 200.0);
        // Dead time in whole samples (the plant's delay line).
        let theta = (tau * r.log_range(0.02, 1.0) / h).round().max(1.0) * h;
        (r.log_range(0.3, 5.0), tau, theta)
    };
    (h, integrating, k, tau, theta)
}

/// The PI tuning (Kc, Ti): lambda tuning with closed-loop time constant `lambda`, then Kc
/// detuned by a random factor in [0.8, 1.4].
fn draw_tuning(
    r: &mut Rng,
    integrating: bool,
    k: f64,
    tau: f64,
    theta: f64,
    lambda: f64,
) -> (f64, f64) {
    let (kc, ti) = if integrating {
        (1.0 / (k * (lambda + theta)), 4.0 * (lambda + theta))
    } else {
        (
            tau / (k * (lambda + theta)),
            tau.min(4.0 * (lambda + theta)),
        )
    };
    (kc * r.log_range(0.8, 1.4), ti)
}

/// The valve: sticky or not, its model, S and J.
fn draw_valve(r: &mut Rng) -> (bool, ModelKind, f64, f64) {
    let sticky = r.chance(0.55);
    let valve = if sticky {
        [ModelKind::Choudhury, ModelKind::Kano, ModelKind::He][(r.uniform() * 3.0) as usize % 3]
    } else {
        ModelKind::Linear
    };
    let s = if sticky { r.range(0.3, 10.0) } else { 0.0 };
    let j = s * r.uniform();
    (sticky, valve, s, j)
}

/// The set-point step (relative to the PV scale) and the load step (% OP), each with the sample
/// it comes at inside the recorded part (after `warmup`).
fn draw_steps(r: &mut Rng, warmup: usize, samples: usize) -> (f64, u64, f64, u64) {
    let sp_step = if r.chance(0.2) {
        r.range(-1.0, 1.0)
    } else {
        0.0
    };
    let sp_at = warmup as u64 + (r.uniform() * samples as f64) as u64;
    let load = if r.chance(0.2) {
        r.range(1.0, 8.0) * if r.chance(0.5) { 1.0 } else { -1.0 }
    } else {
        0.0
    };
    let load_at = warmup as u64 + (r.uniform() * samples as f64) as u64;
    (sp_step, sp_at, load, load_at)
}

/// The external disturbance (module docs): shape, relative amplitude, period (s), entry and the
/// time constant of the PV-side lag (s).
fn draw_disturbance(
    r: &mut Rng,
    sticky: bool,
    h: f64,
    samples: usize,
) -> (Shape, f64, f64, Entry, f64) {
    let dist = if r.chance(if sticky { 0.35 } else { 0.85 }) {
        let u = r.uniform();
        match u {
            _ if u < 0.20 => Shape::Sine,
            _ if u < 0.35 => Shape::Square,
            _ if u < 0.50 => Shape::Sawtooth,
            _ if u < 0.65 => Shape::Upstream,
            _ if u < 0.85 => Shape::Random,
            _ => Shape::Drift,
        }
    } else {
        Shape::None
    };
    let dist_amp_rel = r.log_range(0.2, 5.0);
    let dist_period = h * r.log_range(8.0, samples as f64 / 4.0);
    let u = r.uniform();
    let dist_entry = if u < 0.4 {
        Entry::Pv
    } else if u < 0.7 {
        Entry::PvLag
    } else {
        Entry::Load
    };
    let dist_lag = dist_period * r.range(0.05, 0.5);
    (dist, dist_amp_rel, dist_period, dist_entry, dist_lag)
}

impl LoopSpec {
    /// Draws loop `index` of the corpus with seed `seed` (see the module documentation).
    pub fn draw(seed: u64, index: u64) -> LoopSpec {
        let mut r = Rng::new(seed.wrapping_mul(0x1000_0000_01B3) ^ index.wrapping_mul(0x9E37));
        let (h, integrating, k, tau, theta) = draw_process(&mut r);
        let lambda_ratio = r.log_range(0.1, 5.0);
        let lambda = theta * lambda_ratio;
        let (mut kc, ti) = draw_tuning(&mut r, integrating, k, tau, theta, lambda);
        let (sticky, valve, s, j) = draw_valve(&mut r);
        let noise_rel = if r.chance(0.15) {
            0.0
        } else {
            r.log_range(0.01, 3.0)
        };
        let samples = LENGTHS[(r.uniform() * 4.0) as usize % 4];
        let (dist, dist_amp_rel, dist_period, dist_entry, dist_lag) =
            draw_disturbance(&mut r, sticky, h, samples);
        let near_unstable = r.chance(0.15);
        if near_unstable {
            let dead = theta + h / 2.0;
            kc = r.range(0.55, 0.85) * ultimate_gain(k, tau, dead, ti, integrating);
        }
        let upstream = (dist == Shape::Upstream).then(|| upstream_loop(&mut r, h, dist_period));
        let warmup = (5.0 * (tau + theta) / h).clamp(300.0, 20_000.0) as usize;
        let total = (warmup + samples) as u64;
        let (sp_step, sp_at, load, load_at) = draw_steps(&mut r, warmup, samples);
        // PV scale of a 2 % OP move: K·2 (self-regulating), K·2·(λ+θ) (integrating).
        let scale = if integrating {
            2.0 * k * (lambda + theta)
        } else {
            2.0 * k
        };
        let sim = SimConfig {
            run: RunConfig {
                samples: total,
                sample_time: h,
                ..RunConfig::default()
            },
            controller: ControllerConfig {
                kc,
                ti,
                out_min: 0.0,
                out_max: 100.0,
                bias: 50.0,
            },
            valve: ValveConfig {
                model: valve,
                s,
                j,
                span_min: 0.0,
                span_max: 100.0,
            },
            process: ProcessConfig {
                kind: [ProcessKind::Fopdt, ProcessKind::Integrating][integrating as usize],
                gain: k,
                time_constant: tau,
                dead_time: theta,
            },
            setpoint: SetpointConfig {
                value: 0.0,
                step: sp_step * scale,
                step_at: sp_at,
            },
            disturbance: DisturbanceConfig {
                load_step: load,
                load_step_at: load_at,
                sine_amplitude: 0.0,
                noise_std: 0.0,
                noise_seed: r.next_u64(),
                ..DisturbanceConfig::default()
            },
            compensator: Default::default(),
            metrics: Default::default(),
            paper: None,
            hil: Default::default(),
        };
        LoopSpec {
            seed,
            index,
            sim,
            loop_type: if integrating {
                LoopType::Integrating
            } else {
                LoopType::SelfRegulating
            },
            valve,
            s,
            j,
            k,
            tau,
            theta,
            lambda_ratio,
            h,
            noise_rel,
            disturbance: dist,
            dist_amplitude: dist_amp_rel * scale,
            dist_period,
            pv_scale: scale,
            dist_entry,
            dist_lag,
            near_unstable,
            upstream,
            warmup,
            samples,
            stiction: sticky,
        }
    }

    fn run(&self, noise: f64, with_dist: bool, rec: &mut Record) -> Option<()> {
        let mut cfg = self.sim.clone();
        cfg.disturbance.noise_std = noise;
        let mut plant = Plant::new(&cfg).ok()?;
        let mut r = Rng::new(cfg.disturbance.noise_seed ^ 0xD15);
        let h = self.h;
        let (mut state, mut sat) = (0.0f64, 0usize);
        let a = self.dist_amplitude;
        let w = 2.0 * std::f64::consts::PI / self.dist_period;
        let alpha = (-h * w).exp();
        // Random: std a/√2 (as a sine of amplitude a); drift: random walk with a std of about a
        // over the record.
        let rand_gain = a / std::f64::consts::SQRT_2 * (1.0 - alpha * alpha).sqrt();
        let walk = a / (self.samples as f64).sqrt();
        // A load enters in % OP: the same relative amplitude times a 2 % OP move.
        let a_load = a / self.pv_scale * 2.0;
        let beta = (-h / self.dist_lag.max(h)).exp();
        let mut lagged = 0.0f64;
        let mut up = match &self.upstream {
            Some(c) => Some(Plant::new(c).ok()?),
            None => None,
        };
        let up_s = self.upstream.as_ref().map_or(1.0, |c| c.valve.s.max(0.1));
        rec.sp.clear();
        rec.pv.clear();
        rec.op.clear();
        for k in 0..self.warmup + self.samples {
            let t = k as f64 * h;
            let d = if !with_dist {
                0.0
            } else {
                match self.disturbance {
                    Shape::None => 0.0,
                    Shape::Sine => a * (w * t).sin(),
                    Shape::Square => a * (w * t).sin().signum(),
                    Shape::Random => {
                        state = alpha * state + rand_gain * r.gaussian();
                        state
                    }
                    Shape::Drift => {
                        state += walk * r.gaussian();
                        state
                    }
                    Shape::Sawtooth => a * (2.0 * (t / self.dist_period).fract() - 1.0),
                    Shape::Upstream => match &mut up {
                        Some(u) => {
                            let o = u.measure();
                            u.actuate(None);
                            a * (o.pv - o.sp) / up_s
                        }
                        None => 0.0,
                    },
                }
            };
            let (d_pv, d_load) = match self.dist_entry {
                Entry::Pv => (d, 0.0),
                Entry::PvLag => {
                    lagged = beta * lagged + (1.0 - beta) * d;
                    (lagged, 0.0)
                }
                Entry::Load => (0.0, if a > 0.0 { d * a_load / a } else { 0.0 }),
            };
            let out = plant.measure_with(d_pv);
            plant.actuate_with(None, d_load);
            if !out.pv.is_finite() || out.pv.abs() > 1e9 {
                return None;
            }
            if k >= self.warmup {
                if out.op <= 0.0 || out.op >= 100.0 {
                    sat += 1;
                }
                rec.sp.push(out.sp);
                rec.pv.push(out.pv);
                rec.op.push(out.op);
            }
        }
        (sat as f64 <= 0.02 * self.samples as f64).then_some(())
    }

    /// Simulates the loop: a noise-free pilot run (for the noise scale), then the recorded run.
    /// `None` if the loop saturates or diverges.
    pub fn simulate(&mut self, rec: &mut Record) -> Option<()> {
        self.run(0.0, false, rec)?;
        let n = rec.pv.len() as f64;
        let m = rec.pv.iter().sum::<f64>() / n;
        let sd = (rec.pv.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n).sqrt();
        let scale = if self.loop_type == LoopType::Integrating {
            2.0 * self.k * (self.lambda_ratio + 1.0) * self.theta
        } else {
            2.0 * self.k
        };
        let base = if sd > 1e-3 * scale { sd } else { scale };
        self.run(self.noise_rel * base, true, rec)
    }

    /// Draws loop `index`, redrawing (sub-seeds) while it saturates or diverges; returns the
    /// spec and its record.
    pub fn draw_valid(seed: u64, index: u64) -> (LoopSpec, Record) {
        let mut rec = Record::default();
        for attempt in 0..64u64 {
            let mut s = LoopSpec::draw(seed.wrapping_add(attempt.wrapping_mul(0x7F4A_7C15)), index);
            if s.simulate(&mut rec).is_some() {
                s.seed = seed;
                return (s, rec);
            }
        }
        // Practically unreachable; fall back to a linear, noise-free loop.
        let mut s = LoopSpec::draw(seed, index);
        s.sim.valve.model = ModelKind::Linear;
        s.sim.controller.kc *= 0.2;
        s.stiction = false;
        s.valve = ModelKind::Linear;
        let _ = s.run(0.0, false, &mut rec);
        (s, rec)
    }
}

/// Ultimate gain of a PI controller with integral time `ti` on the continuous process
/// K·e^{−θs}/(τs + 1) (`tau` > 0) or K·e^{−θs}/s (`integrating`): the gain at the frequency where
/// the open loop's phase is −180° (bisection on the frequency; the phase falls monotonically).
pub fn ultimate_gain(k: f64, tau: f64, theta: f64, ti: f64, integrating: bool) -> f64 {
    use std::f64::consts::{FRAC_PI_2, PI};
    let phase = |w: f64| {
        let pi = (w * ti).atan() - FRAC_PI_2;
        let g = if integrating {
            -FRAC_PI_2 - w * theta
        } else {
            -(w * tau).atan() - w * theta
        };
        pi + g
    };
    let (mut lo, mut hi) = (1e-9 / theta.max(1e-9), 1e3 / theta.max(1e-9));
    for _ in 0..200 {
        let mid = (lo * hi).sqrt();
        if phase(mid) > -PI {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let w = (lo * hi).sqrt();
    let pi_mag = (1.0 + 1.0 / (w * ti).powi(2)).sqrt();
    let g_mag = if integrating {
        k / w
    } else {
        k / (1.0 + (w * tau).powi(2)).sqrt()
    };
    1.0 / (pi_mag * g_mag)
}

/// The upstream loop of an `Upstream` disturbance (module docs): a sticky FOPDT loop at sample
/// time `h` whose stick–slip cycle has about `period` s.
fn upstream_loop(r: &mut Rng, h: f64, period: f64) -> SimConfig {
    let tau = (period / 8.0).max(h);
    let theta = ((tau * r.range(0.1, 0.5)) / h).round().max(1.0) * h;
    let lambda = theta * r.log_range(0.5, 3.0);
    let model =
        [ModelKind::Choudhury, ModelKind::Kano, ModelKind::He][(r.uniform() * 3.0) as usize % 3];
    let s = r.range(1.0, 8.0);
    let j = s * r.range(0.2, 1.0);
    SimConfig {
        run: RunConfig {
            samples: u64::MAX / 2,
            sample_time: h,
            ..RunConfig::default()
        },
        controller: ControllerConfig {
            kc: tau / (lambda + theta),
            ti: tau.min(4.0 * (lambda + theta)),
            out_min: 0.0,
            out_max: 100.0,
            bias: 50.0,
        },
        valve: ValveConfig {
            model,
            s,
            j,
            span_min: 0.0,
            span_max: 100.0,
        },
        process: ProcessConfig {
            kind: ProcessKind::Fopdt,
            gain: 1.0,
            time_constant: tau,
            dead_time: theta,
        },
        // A setpoint away from the initial steady state starts the cycle.
        setpoint: SetpointConfig {
            value: 0.5 * s,
            step: 0.0,
            step_at: 0,
        },
        disturbance: DisturbanceConfig {
            noise_std: 0.002 * s,
            noise_seed: r.next_u64(),
            ..DisturbanceConfig::default()
        },
        compensator: Default::default(),
        metrics: Default::default(),
        paper: None,
        hil: Default::default(),
    }
}

/// One diagnosed corpus loop.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// What was simulated.
    pub spec: LoopSpec,
    /// Gate: the loop oscillates (features exist).
    pub oscillating: bool,
    /// Why not (gate), if not oscillating.
    pub why_not: Option<&'static str>,
    /// The gate's detection details.
    pub detection: Option<crate::analysis::oscillation::Detection>,
    /// Block-averaging factor of the analysed series.
    pub decimation: usize,
    /// The features (oscillating loops).
    pub features: Option<Features>,
    /// Verdict of the model the corpus was diagnosed with.
    pub verdict: Verdict,
    /// P(stiction) of that model.
    pub probability: Option<f64>,
}

/// Generates and diagnoses loops `range` of corpus `seed` on `threads` threads, with model `m`
/// for the verdict (features do not depend on it).
pub fn generate(seed: u64, range: std::ops::Range<u64>, threads: usize, m: &Model) -> Vec<Row> {
    let idx: Vec<u64> = range.collect();
    let threads = threads.max(1);
    let chunk = idx.len().div_ceil(threads).max(1);
    let mut out: Vec<Row> = Vec::with_capacity(idx.len());
    std::thread::scope(|sc| {
        let hs: Vec<_> = idx
            .chunks(chunk)
            .map(|c| {
                sc.spawn(move || {
                    let mut ws = Workspace::new(8000);
                    ws.set_model(m.clone());
                    c.iter()
                        .map(|&i| diagnose_loop(seed, i, &mut ws))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for h in hs {
            out.extend(h.join().expect("corpus worker"));
        }
    });
    out
}

/// Simulates and diagnoses one corpus loop.
pub fn diagnose_loop(seed: u64, index: u64, ws: &mut Workspace) -> Row {
    let (spec, rec) = LoopSpec::draw_valid(seed, index);
    let cfg = DiagnosisConfig {
        loop_type: spec.loop_type,
        ..DiagnosisConfig::with_design(Design::Learned)
    };
    let d = diagnose_with(&rec.sp, &rec.pv, &rec.op, spec.h, &cfg, ws);
    Row {
        oscillating: d.oscillation.oscillating,
        why_not: d
            .oscillation
            .detection
            .and_then(|x| x.why_not)
            .map(|w| w.name()),
        detection: d.oscillation.detection,
        decimation: d.decimation,
        features: d.model.map(|e| e.features),
        verdict: d.verdict,
        probability: d.model.map(|e| e.probability),
        spec,
    }
}

/// Confusion counts (rows: truth stiction / not; columns: said stiction / no stiction /
/// inconclusive).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Confusion {
    /// Truth stiction: [said stiction, no stiction, inconclusive].
    pub stiction: [usize; 3],
    /// Truth no stiction: [said stiction, no stiction, inconclusive].
    pub no_stiction: [usize; 3],
}

impl Confusion {
    /// Adds one loop.
    pub fn add(&mut self, truth: bool, v: Verdict) {
        let c = match v {
            Verdict::Stiction => 0,
            Verdict::NoStiction => 1,
            Verdict::Inconclusive => 2,
        };
        if truth {
            self.stiction[c] += 1;
        } else {
            self.no_stiction[c] += 1;
        }
    }
    /// Balanced accuracy with inconclusive counted as not stiction (the evaluation's rule).
    pub fn balanced_accuracy(&self) -> f64 {
        let tp = self.stiction[0] as f64 / self.stiction.iter().sum::<usize>().max(1) as f64;
        let tn = (self.no_stiction[1] + self.no_stiction[2]) as f64
            / self.no_stiction.iter().sum::<usize>().max(1) as f64;
        0.5 * (tp + tn)
    }
    /// Inconclusive verdicts.
    pub fn inconclusive(&self) -> usize {
        self.stiction[2] + self.no_stiction[2]
    }
}

/// Verdict of `m` on a row (the gate's no stiction for a non-oscillating loop).
pub fn verdict_of(m: &Model, row: &Row) -> Verdict {
    match row.features {
        None => row.verdict,
        Some(f) => {
            let p = m.explain(row.spec.loop_type, &f).probability;
            if p >= m.p_stiction {
                Verdict::Stiction
            } else if p <= m.p_no_stiction {
                Verdict::NoStiction
            } else {
                Verdict::Inconclusive
            }
        }
    }
}

/// Is a row in the held-out part (every fifth loop)?
pub fn held_out(row: &Row) -> bool {
    row.spec.index % 5 == 4
}

/// The oscillation-quality features (indices in [`crate::diagnosis::features::FEATURE_NAMES`]):
/// log₁₀ r, band ACF, band power share, noise/amplitude and period spread. They say how clean and
/// regular a cycle is, which a linear loop with a clean external cycle shares with a sticky one.
pub const QUALITY_FEATURES: [usize; 5] = [9, 10, 11, 12, 13];

/// Largest loss of cross-validated balanced accuracy accepted for a model without the
/// [`QUALITY_FEATURES`] (fixed before its first run, issue 15 round 2): within it the model that
/// does not reward oscillation quality is shipped.
pub const QUALITY_TOLERANCE: f64 = 0.01;

/// The oscillating rows of one loop type (`integrating` or not) as features and labels; with
/// `masked` the [`QUALITY_FEATURES`] are held at 0.
fn training_set(rows: &[&Row], integrating: bool, masked: bool) -> (Vec<Features>, Vec<bool>) {
    rows.iter()
        .filter(|r| (r.spec.loop_type == LoopType::Integrating) == integrating)
        .filter_map(|r| {
            r.features.map(|mut f| {
                if masked {
                    QUALITY_FEATURES.iter().for_each(|&i| f.0[i] = 0.0);
                }
                (f, r.spec.stiction)
            })
        })
        .unzip()
}

/// Cross-validation fold `k` of 5 of the training rows (by index): (fitting rows, test rows).
fn fold<'a>(train: &[&'a Row], k: u64) -> (Vec<&'a Row>, Vec<&'a Row>) {
    train.iter().partition(|r| (r.spec.index / 5) % 5 != k)
}

/// Balanced accuracy of model `m` on `rows` (inconclusive = not stiction).
fn score(m: &Model, rows: &[&Row]) -> f64 {
    let mut c = Confusion::default();
    for r in rows {
        c.add(r.spec.stiction, verdict_of(m, r));
    }
    c.balanced_accuracy()
}

/// Fits the two regressions (self-regulating, integrating) on the oscillating rows given; with
/// `masked` the [`QUALITY_FEATURES`] are held at 0 (weight 0, no contribution).
pub fn fit(rows: &[&Row], l2: f64, p_no: f64, p_yes: f64, masked: bool) -> Model {
    let part = |int: bool| {
        let (x, y) = training_set(rows, int, masked);
        Logistic::fit(&x, &y, l2)
    };
    Model {
        version: MODEL_VERSION,
        self_regulating: Classifier::Logistic(part(false)),
        integrating: Classifier::Logistic(part(true)),
        p_stiction: p_yes,
        p_no_stiction: p_no,
    }
}

/// Cross-validation result for one penalty.
#[derive(Debug, Clone, Serialize)]
pub struct CvResult {
    /// L2 penalty.
    pub l2: f64,
    /// Without the [`QUALITY_FEATURES`].
    pub masked: bool,
    /// Balanced accuracy per fold.
    pub folds: Vec<f64>,
    /// Mean over folds.
    pub mean: f64,
}

/// The penalties compared by cross-validation.
pub const PENALTIES: [f64; 4] = [1e-4, 1e-3, 1e-2, 1e-1];
/// Decision band, fixed a priori.
pub const P_NO_STICTION: f64 = 0.3;
/// Decision band, fixed a priori.
pub const P_STICTION: f64 = 0.7;

/// 5-fold cross-validation on the training rows (by index) for each of [`PENALTIES`], with and
/// without the [`QUALITY_FEATURES`].
pub fn cross_validate(train: &[&Row]) -> Vec<CvResult> {
    [false, true]
        .iter()
        .flat_map(|&masked| PENALTIES.iter().map(move |&l2| (masked, l2)))
        .map(|(masked, l2)| {
            let folds: Vec<f64> = (0..5u64)
                .map(|k| {
                    let (fit_rows, test_rows) = fold(train, k);
                    score(
                        &fit(&fit_rows, l2, P_NO_STICTION, P_STICTION, masked),
                        &test_rows,
                    )
                })
                .collect();
            let mean = folds.iter().sum::<f64>() / folds.len() as f64;
            CvResult {
                l2,
                masked,
                folds,
                mean,
            }
        })
        .collect()
}

/// Fits boosted trees (one ensemble per loop type) on the oscillating rows given (all features).
pub fn fit_boosted(rows: &[&Row], params: &BoostParams, p_no: f64, p_yes: f64) -> Model {
    let part = |int: bool| {
        let (x, y) = training_set(rows, int, false);
        boost::fit(&x, &y, params)
    };
    Model {
        version: MODEL_VERSION,
        self_regulating: Classifier::Boosted(part(false)),
        integrating: Classifier::Boosted(part(true)),
        p_stiction: p_yes,
        p_no_stiction: p_no,
    }
}

/// Cross-validation result for one cell of the boosted-trees grid.
#[derive(Debug, Clone, Serialize)]
pub struct BoostCv {
    /// Settings.
    pub params: BoostParams,
    /// Balanced accuracy per fold.
    pub folds: Vec<f64>,
    /// Mean over folds.
    pub mean: f64,
}

/// Margin by which the boosted trees' best CV balanced accuracy must beat the logistic's to be
/// shipped (declared before the first CV run, docs/diagnosis.md round 3).
pub const BOOST_MARGIN: f64 = 0.02;

/// The first `rounds` trees of both ensembles of a boosted model.
fn truncated_model(m: &Model, rounds: usize) -> Model {
    let cut = |c: &Classifier| match c {
        Classifier::Boosted(b) => Classifier::Boosted(boost::truncated(b, rounds)),
        other => other.clone(),
    };
    Model {
        self_regulating: cut(&m.self_regulating),
        integrating: cut(&m.integrating),
        ..m.clone()
    }
}

/// 5-fold cross-validation (the logistic's folds) of the boosted trees over
/// [`boost::DEPTHS`] × [`boost::ROUNDS`]; the fewer rounds are the first trees of the fit with
/// the most (boosting is sequential), so one fit per depth and fold.
pub fn cross_validate_boosted(train: &[&Row]) -> Vec<BoostCv> {
    let most = boost::ROUNDS.iter().copied().max().unwrap_or(100);
    let mut out = Vec::new();
    for depth in boost::DEPTHS {
        let mut folds = vec![Vec::new(); boost::ROUNDS.len()];
        for k in 0..5u64 {
            let (fit_rows, test_rows) = fold(train, k);
            let full = fit_boosted(
                &fit_rows,
                &BoostParams::round3(depth, most),
                P_NO_STICTION,
                P_STICTION,
            );
            for (j, &rounds) in boost::ROUNDS.iter().enumerate() {
                folds[j].push(score(&truncated_model(&full, rounds), &test_rows));
            }
        }
        for (j, &rounds) in boost::ROUNDS.iter().enumerate() {
            let mean = folds[j].iter().sum::<f64>() / folds[j].len() as f64;
            out.push(BoostCv {
                params: BoostParams::round3(depth, rounds),
                folds: folds[j].clone(),
                mean,
            });
        }
    }
    out
}

/// The best grid cell (highest mean; ties: the smaller depth, then the fewer rounds).
pub fn best_boosted(cv: &[BoostCv]) -> Option<&BoostCv> {
    let mut best: Option<&BoostCv> = None;
    for c in cv {
        let better = match best {
            None => true,
            Some(b) => {
                c.mean > b.mean
                    || (c.mean == b.mean
                        && (c.params.depth, c.params.rounds) < (b.params.depth, b.params.rounds))
            }
        };
        if better {
            best = Some(c);
        }
    }
    best
}

/// Feature vector length (re-exported for the trainer's CSV).
pub const FEATURES: usize = N_FEATURES;

/// Confusion on a subset of rows, with a label for the report.
#[derive(Debug, Clone, Serialize)]
pub struct Slice {
    /// What the rows are.
    pub name: String,
    /// Loops.
    pub loops: usize,
    /// Confusion.
    pub confusion: Confusion,
    /// Balanced accuracy (inconclusive = not stiction).
    pub balanced_accuracy: f64,
}

/// What `plantsim corpus` found.
#[derive(Debug, Clone, Serialize)]
pub struct CorpusReport {
    /// Corpus seed.
    pub seed: u64,
    /// Loop indices.
    pub first: u64,
    /// Loops generated.
    pub loops: u64,
    /// Share of the loops the gate judged oscillating.
    pub oscillating_share: f64,
    /// Why the rest were not, counts.
    pub not_oscillating: Vec<(String, usize)>,
    /// Cross-validation on the training part (only when training).
    pub cross_validation: Vec<CvResult>,
    /// The penalty chosen (only when training).
    pub chosen_l2: Option<f64>,
    /// Whether the shipped model leaves out the [`QUALITY_FEATURES`] (only when training).
    pub chosen_masked: Option<bool>,
    /// Cross-validation of the boosted trees' grid (only when training).
    pub boosted_cross_validation: Vec<BoostCv>,
    /// The logistic's CV balanced accuracy (its chosen penalty and features; only when training).
    pub logistic_cv: Option<f64>,
    /// The kind shipped by the round-3 rule (only when training).
    pub chosen_kind: Option<Kind>,
    /// The boosted settings shipped (only when the boosted trees are).
    pub chosen_boost: Option<BoostParams>,
    /// Confusions of the model scored: whole corpus slice, held-out part, and breakdowns.
    pub slices: Vec<Slice>,
}

fn slice<'a>(name: &str, m: &Model, rows: impl Iterator<Item = &'a Row>) -> Slice {
    let mut c = Confusion::default();
    let mut n = 0;
    for r in rows {
        c.add(r.spec.stiction, verdict_of(m, r));
        n += 1;
    }
    Slice {
        name: name.to_string(),
        loops: n,
        confusion: c,
        balanced_accuracy: c.balanced_accuracy(),
    }
}

/// Breakdown slices of `rows` (all of them counted) under model `m`.
pub fn breakdown(m: &Model, rows: &[&Row]) -> Vec<Slice> {
    let mut out = vec![slice("all", m, rows.iter().copied())];
    for v in [
        ModelKind::Choudhury,
        ModelKind::Kano,
        ModelKind::He,
        ModelKind::Linear,
    ] {
        out.push(slice(
            &format!("valve {}", v.name()),
            m,
            rows.iter().copied().filter(|r| r.spec.valve == v),
        ));
    }
    for t in [LoopType::SelfRegulating, LoopType::Integrating] {
        out.push(slice(
            &format!("loop {}", t.name()),
            m,
            rows.iter().copied().filter(|r| r.spec.loop_type == t),
        ));
    }
    for d in [
        Shape::None,
        Shape::Sine,
        Shape::Square,
        Shape::Sawtooth,
        Shape::Upstream,
        Shape::Random,
        Shape::Drift,
    ] {
        out.push(slice(
            &format!("disturbance {d:?}").to_lowercase(),
            m,
            rows.iter().copied().filter(|r| r.spec.disturbance == d),
        ));
    }
    for e in [Entry::Pv, Entry::PvLag, Entry::Load] {
        out.push(slice(
            &format!("disturbance entry {e:?}").to_lowercase(),
            m,
            rows.iter()
                .copied()
                .filter(|r| r.spec.disturbance != Shape::None && r.spec.dist_entry == e),
        ));
    }
    out.push(slice(
        "linear valve, periodic disturbance",
        m,
        rows.iter().copied().filter(|r| {
            r.spec.valve == ModelKind::Linear
                && matches!(
                    r.spec.disturbance,
                    Shape::Sine | Shape::Square | Shape::Sawtooth | Shape::Upstream
                )
        }),
    ));
    out.push(slice(
        "near-unstable (Kc = 0.55-0.85 Ku)",
        m,
        rows.iter().copied().filter(|r| r.spec.near_unstable),
    ));
    out.push(slice(
        "noise >= 0.5 x cycle",
        m,
        rows.iter().copied().filter(|r| r.spec.noise_rel >= 0.5),
    ));
    out.push(slice(
        "aggressive (lambda < 0.3 theta)",
        m,
        rows.iter().copied().filter(|r| r.spec.lambda_ratio < 0.3),
    ));
    out
}

/// Generates loops `first..first + loops` of corpus `seed` and either trains a model on its
/// training part (every loop with index % 5 != 4: 5-fold CV over [`PENALTIES`], the best mean
/// balanced accuracy wins, refit on the whole training part) and scores it on the held-out part,
/// or (`train == false`) scores `committed` on all the loops. Returns the report and the model
/// scored.
pub fn train_or_score(
    seed: u64,
    first: u64,
    loops: u64,
    threads: usize,
    train: bool,
    committed: &Model,
) -> (CorpusReport, Model, Vec<Row>) {
    let rows = generate(seed, first..first + loops, threads, committed);
    let osc = rows.iter().filter(|r| r.oscillating).count();
    let mut why: Vec<(String, usize)> = Vec::new();
    for r in rows.iter().filter(|r| !r.oscillating) {
        let w = r.why_not.unwrap_or("not diagnosed").to_string();
        match why.iter_mut().find(|(k, _)| *k == w) {
            Some(e) => e.1 += 1,
            None => why.push((w, 1)),
        }
    }
    let mut report = CorpusReport {
        seed,
        first,
        loops,
        oscillating_share: osc as f64 / rows.len().max(1) as f64,
        not_oscillating: why,
        cross_validation: Vec::new(),
        chosen_l2: None,
        chosen_masked: None,
        boosted_cross_validation: Vec::new(),
        logistic_cv: None,
        chosen_kind: None,
        chosen_boost: None,
        slices: Vec::new(),
    };
    let model = if train {
        let train_rows: Vec<&Row> = rows.iter().filter(|r| !held_out(r)).collect();
        let cv = cross_validate(&train_rows);
        let best_of = |masked: bool| {
            cv.iter()
                .filter(|c| c.masked == masked)
                .max_by(|a, b| a.mean.total_cmp(&b.mean))
                .map_or((PENALTIES[1], 0.0), |c| (c.l2, c.mean))
        };
        let (full, masked) = (best_of(false), best_of(true));
        let use_masked = masked.1 >= full.1 - QUALITY_TOLERANCE;
        let (best, ba_log) = if use_masked { masked } else { full };
        report.cross_validation = cv;
        report.chosen_l2 = Some(best);
        report.chosen_masked = Some(use_masked);
        report.logistic_cv = Some(ba_log);
        // Round 3's rule: the boosted trees' best grid cell must beat the logistic by
        // BOOST_MARGIN.
        let bcv = cross_validate_boosted(&train_rows);
        let pick = best_boosted(&bcv)
            .filter(|b| b.mean >= ba_log + BOOST_MARGIN)
            .map(|b| b.params);
        report.boosted_cross_validation = bcv;
        report.chosen_kind = Some(if pick.is_some() {
            Kind::Boosted
        } else {
            Kind::Logistic
        });
        report.chosen_boost = pick;
        let m = match pick {
            Some(p) => fit_boosted(&train_rows, &p, P_NO_STICTION, P_STICTION),
            None => fit(&train_rows, best, P_NO_STICTION, P_STICTION, use_masked),
        };
        let test: Vec<&Row> = rows.iter().filter(|r| held_out(r)).collect();
        let mut s = breakdown(&m, &test);
        for x in &mut s {
            x.name = format!("held-out: {}", x.name);
        }
        report.slices = s;
        m
    } else {
        let all: Vec<&Row> = rows.iter().collect();
        report.slices = breakdown(committed, &all);
        committed.clone()
    };
    (report, model, rows)
}

/// Text form of a [`CorpusReport`].
pub fn format_report(r: &CorpusReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "corpus seed {} loops {}..{}: {:.1} % oscillating; not oscillating: {:?}",
        r.seed,
        r.first,
        r.first + r.loops,
        100.0 * r.oscillating_share,
        r.not_oscillating
    );
    for c in &r.cross_validation {
        let _ = writeln!(
            s,
            "  5-fold CV l2 = {:<7}{} balanced accuracy {:.3} (folds {:?})",
            c.l2,
            if c.masked {
                " without quality features"
            } else {
                ""
            },
            c.mean,
            c.folds
                .iter()
                .map(|v| format!("{v:.3}"))
                .collect::<Vec<_>>()
        );
    }
    if let Some(l2) = r.chosen_l2 {
        let _ = writeln!(
            s,
            "  chosen l2 = {l2}{}",
            if r.chosen_masked == Some(true) {
                ", without the quality features"
            } else {
                ""
            }
        );
    }
    for c in &r.boosted_cross_validation {
        let _ = writeln!(
            s,
            "  5-fold CV boosted depth {} rounds {:<4} balanced accuracy {:.3} (folds {:?})",
            c.params.depth,
            c.params.rounds,
            c.mean,
            c.folds
                .iter()
                .map(|v| format!("{v:.3}"))
                .collect::<Vec<_>>()
        );
    }
    if let (Some(kind), Some(log)) = (r.chosen_kind, r.logistic_cv) {
        let _ = writeln!(
            s,
            "  shipped: {kind:?} (rule: boosted iff its best CV >= logistic {log:.3} + {BOOST_MARGIN}){}",
            r.chosen_boost.map_or(String::new(), |p| format!(
                ", depth {} rounds {}",
                p.depth, p.rounds
            ))
        );
    }
    let _ = writeln!(
        s,
        "  {:<40} {:>6}  {:>22}  {:>22}  {:>6} {:>6}",
        "slice", "loops", "stiction: S / N / ?", "no stiction: S / N / ?", "BA", "incl."
    );
    for x in &r.slices {
        let c = &x.confusion;
        let _ = writeln!(
            s,
            "  {:<40} {:>6}  {:>6} {:>7} {:>7}  {:>6} {:>7} {:>7}  {:>6.3} {:>6}",
            x.name,
            x.loops,
            c.stiction[0],
            c.stiction[1],
            c.stiction[2],
            c.no_stiction[0],
            c.no_stiction[1],
            c.no_stiction[2],
            x.balanced_accuracy,
            c.inconclusive()
        );
    }
    s
}
