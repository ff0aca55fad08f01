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
//! Round 4 (corpus version 2, [`CORPUS_VERSION`]; version 1 is the above alone and draws the same
//! numbers): a second random stream per loop draws, all independent, every number drawn whether
//! used or not ([`Mechanisms`]; `r4:` slices of the report):
//!
//! * recording, both classes: quantisation (25 %) of the recorded OP to a step of logU[0.01, 1] %
//!   and of PV to logU[0.01, 1] % of the PV span (50 × the PV scale: the PV change of a full-range
//!   OP move); swinging-door compression (Bristol 1990; 25 %) with deviation logU[0.05, 1] % of
//!   the span, each of OP and PV, then linear interpolation between the kept points (quantised
//!   first when both); the loop itself runs on the exact values;
//! * coloured PV noise, both classes: on 40 % of the noisy loops AR(1) with pole U[0.5, 0.98] and
//!   the same stationary σ;
//! * limit cycles of linear-valve loops: 10 % of the linear loops get controller output limits
//!   50 ± U[5, 20] % and Kc = K_u·U[1.1, 2] (linearly unstable, the saturation bounds the cycle);
//!   another 10 % an actuator rate limit 4·logU[0.5, 5] %/P_u (P_u = 2π/ω_u) with
//!   Kc = K_u·U[0.6, 0.9];
//! * a gain that varies with the operating point, both classes, 15 % of the loops (of the linear
//!   ones, those without a limit cycle): PV = w·asinh(g·y/w) of the process output y, g ∈ U[1.5, 4],
//!   w = PV scale·logU[0.3, 3], with Kc = K_u·U[0.4, 0.8] of the nominal process (unstable near
//!   the operating point when g·Kc > K_u, stable away from it);
//! * half of the `Upstream` disturbances come from a linear loop (FOPDT K = 1,
//!   θ = period/U[2.5, 3.5], τ = θ·logU[0.5, 5], Kc = K_u·U[0.85, 0.97], PV noise 0.02) ringing
//!   at about its ultimate period, normalised by its PV std (a pre-run) instead of S;
//! * an interacting neighbour loop, both classes, 15 %: a linear FOPDT loop (K = 1,
//!   τ = h·logU[5, 200], θ = τ·logU[0.05, 0.5], SIMC λ = θ·logU[0.5, 3], PV noise 0.01) in
//!   lock-step; it gets the external disturbance as a load and U[0.1, 0.5] × our OP deviation,
//!   and we get the same factor × its OP deviation as a load;
//! * irregular stick–slip, 30 % of the sticky loops: S(t) = S·(1 + 0.3·m_S(t)), J likewise,
//!   m = 0.6 sin(2πt/T₁ + φ₁) + 0.4 sin(2πt/T₂ + φ₂), T₁ = D·U[0.5, 2], T₂ = D·U[0.1, 0.4], D the
//!   simulated duration.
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

/// The corpus generator's version: 1 is rounds 1–3 (main up to round 3), 2 adds the round-4
/// mechanisms ([`Mechanisms`]). Version 1 draws and simulates exactly as before (the round-4
/// draws come from a second random stream that version 1 never reads).
pub const CORPUS_VERSION: u32 = 2;

/// A nonlinearity of a linear-valve loop that makes a limit cycle (round 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Limit {
    /// None.
    #[default]
    None,
    /// Controller output limits 50 ± `op_half_range` % on a linearly unstable loop.
    Saturation,
    /// Actuator rate limit `rate` %/s on a near-unstable loop.
    RateLimit,
}

/// The round-4 mechanisms of one loop (module docs; all off in corpus version 1).
#[derive(Debug, Clone, Default, Serialize)]
pub struct Mechanisms {
    /// Quantisation step of the recorded OP, % (0: none).
    pub quant_op: f64,
    /// Quantisation step of the recorded PV, PV units (0: none).
    pub quant_pv: f64,
    /// Swinging-door compression deviation of the recorded OP, % (0: none).
    pub door_op: f64,
    /// Swinging-door compression deviation of the recorded PV, PV units (0: none).
    pub door_pv: f64,
    /// AR(1) pole of the PV noise (0: white).
    pub noise_pole: f64,
    /// Limit-cycle nonlinearity of a linear-valve loop.
    pub limit: Limit,
    /// Half range of the controller output limits, % (`Saturation`).
    pub op_half_range: f64,
    /// Actuator rate limit, %/s (`RateLimit`).
    pub rate: f64,
    /// Slope of the measurement curve at the operating point (0: no curve).
    pub curve_gain: f64,
    /// Width of the measurement curve, PV units.
    pub curve_width: f64,
    /// The upstream loop is a linear loop oscillating from aggressive tuning.
    pub upstream_linear: bool,
    /// Standard deviation of the linear upstream loop's PV (pre-run), PV units.
    pub upstream_std: f64,
    /// Coupling with the interacting neighbour loop, % OP per % OP (0: none).
    pub coupling: f64,
    /// The interacting neighbour loop.
    #[serde(skip)]
    pub neighbour: Option<SimConfig>,
    /// Relative amplitude of the slow drift of S and J (0: none).
    pub band_drift: f64,
    /// Periods (s) and phases of the drift: S slow, S fast, J slow, J fast (period, phase).
    pub drift_terms: [(f64, f64); 4],
}

/// One corpus loop: everything needed to simulate it again.
#[derive(Debug, Clone, Serialize)]
pub struct LoopSpec {
    /// Corpus generator version ([`CORPUS_VERSION`]).
    pub version: u32,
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
    /// Round-4 mechanisms (all off in version 1).
    pub mech: Mechanisms,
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
    /// Valve stem position (not given to the diagnosis; for the generator's tests).
    pub mv: Vec<f64>,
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
    let (kc, ti) = simc(integrating, k, tau, theta, lambda);
    (kc * r.log_range(0.8, 1.4), ti)
}

/// SIMC PI tuning (Skogestad 2003) with closed-loop time constant `lambda`: (Kc, Tᵢ) for
/// K·e^{−θs}/(τs + 1), or K·e^{−θs}/s if `integrating`.
fn simc(integrating: bool, k: f64, tau: f64, theta: f64, lambda: f64) -> (f64, f64) {
    if integrating {
        (1.0 / (k * (lambda + theta)), 4.0 * (lambda + theta))
    } else {
        (
            tau / (k * (lambda + theta)),
            tau.min(4.0 * (lambda + theta)),
        )
    }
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
        LoopSpec::draw_version(seed, index, CORPUS_VERSION)
    }

    /// [`LoopSpec::draw`] with generator `version` (1 or 2).
    pub fn draw_version(seed: u64, index: u64, version: u32) -> LoopSpec {
        let stream = seed.wrapping_mul(0x1000_0000_01B3) ^ index.wrapping_mul(0x9E37);
        let mut r = Rng::new(stream);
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
        let mut upstream = (dist == Shape::Upstream).then(|| upstream_loop(&mut r, h, dist_period));
        let warmup = (5.0 * (tau + theta) / h).clamp(300.0, 20_000.0) as usize;
        let total = (warmup + samples) as u64;
        let (sp_step, sp_at, load, load_at) = draw_steps(&mut r, warmup, samples);
        // PV scale of a 2 % OP move: K·2 (self-regulating), K·2·(λ+θ) (integrating).
        let scale = if integrating {
            2.0 * k * (lambda + theta)
        } else {
            2.0 * k
        };
        let mut mech = Mechanisms::default();
        let (mut out_min, mut out_max) = (0.0, 100.0);
        if version >= 2 {
            // Round 4: a second stream, so that the draws above are version 1's.
            let mut m = Rng::new(stream ^ 0xA5A5_0004_C0DE_0004);
            let base = Base {
                h,
                integrating,
                k,
                tau,
                theta,
                ti,
                sticky,
                noisy: noise_rel > 0.0,
                pv_scale: scale,
                duration: total as f64 * h,
            };
            let kc_new;
            (mech, kc_new) = draw_mechanisms(&mut m, &base, kc);
            kc = kc_new;
            if mech.limit == Limit::Saturation {
                (out_min, out_max) = (50.0 - mech.op_half_range, 50.0 + mech.op_half_range);
            }
            if upstream.is_some() && m.chance(0.5) {
                mech.upstream_linear = true;
                upstream = Some(upstream_linear_loop(&mut m, h, dist_period));
            }
        }
        let sim = SimConfig {
            run: RunConfig {
                samples: total,
                sample_time: h,
                ..RunConfig::default()
            },
            controller: ControllerConfig {
                kc,
                ti,
                out_min,
                out_max,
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
            version,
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
            mech,
        }
    }

    fn run(&self, noise: f64, with_dist: bool, rec: &mut Record) -> Option<()> {
        let mech = &self.mech;
        let mut cfg = self.sim.clone();
        // Coloured noise (round 4) is added here, not by the plant's white noise.
        let coloured = mech.noise_pole > 0.0;
        cfg.disturbance.noise_std = if coloured { 0.0 } else { noise };
        let mut plant = Plant::new(&cfg).ok()?;
        let mut r = Rng::new(cfg.disturbance.noise_seed ^ 0xD15);
        let mut nr = Rng::new(cfg.disturbance.noise_seed ^ 0xC010_4ED0);
        let mut coloured_n = noise * nr.gaussian();
        let coloured_gain = noise * (1.0 - mech.noise_pole * mech.noise_pole).sqrt();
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
        // A sticky upstream loop's PV cycles over about its S; a linear one's std is measured.
        let up_s = if mech.upstream_linear {
            (mech.upstream_std * std::f64::consts::SQRT_2).max(1e-9)
        } else {
            self.upstream.as_ref().map_or(1.0, |c| c.valve.s.max(0.1))
        };
        let mut nb = match &mech.neighbour {
            Some(c) => Some(Plant::new(c).ok()?),
            None => None,
        };
        let (mut nb_op, mut u_prev) = (50.0f64, 50.0f64);
        rec.sp.clear();
        rec.pv.clear();
        rec.op.clear();
        rec.mv.clear();
        for k in 0..self.warmup + self.samples {
            let t = k as f64 * h;
            if mech.band_drift > 0.0 {
                let m = |i: usize| {
                    let (p1, f1) = mech.drift_terms[i];
                    let (p2, f2) = mech.drift_terms[i + 1];
                    0.6 * (2.0 * std::f64::consts::PI * t / p1 + f1).sin()
                        + 0.4 * (2.0 * std::f64::consts::PI * t / p2 + f2).sin()
                };
                plant.set_valve_band(
                    self.s * (1.0 + mech.band_drift * m(0)),
                    self.j * (1.0 + mech.band_drift * m(2)),
                );
            }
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
            // The disturbance scaled to enter at the process input.
            let d_as_load = if a > 0.0 { d * a_load / a } else { 0.0 };
            let (mut d_pv, mut d_load) = match self.dist_entry {
                Entry::Pv => (d, 0.0),
                Entry::PvLag => {
                    lagged = beta * lagged + (1.0 - beta) * d;
                    (lagged, 0.0)
                }
                Entry::Load => (0.0, d_as_load),
            };
            if coloured {
                coloured_n = mech.noise_pole * coloured_n + coloured_gain * nr.gaussian();
                d_pv += coloured_n;
            }
            if mech.curve_gain > 0.0 {
                let y = plant.process_output();
                d_pv += measurement_curve(y, mech.curve_gain, mech.curve_width) - y;
            }
            let out = plant.measure_with(d_pv);
            if let Some(n) = &mut nb {
                // The neighbour feels the same disturbance (as a load) and our OP.
                nb_op = n.measure().op;
                n.actuate_with(None, d_as_load + mech.coupling * (out.op - 50.0));
                d_load += mech.coupling * (nb_op - 50.0);
            }
            let command = match mech.limit {
                Limit::RateLimit => {
                    let step = mech.rate * h;
                    u_prev += (out.op - u_prev).clamp(-step, step);
                    Some(u_prev)
                }
                _ => None,
            };
            let mv = plant.actuate_with(command, d_load);
            if !out.pv.is_finite() || out.pv.abs() > 1e9 || !nb_op.is_finite() {
                return None;
            }
            if k >= self.warmup {
                if out.op <= 0.0 || out.op >= 100.0 {
                    sat += 1;
                }
                rec.sp.push(out.sp);
                rec.pv.push(out.pv);
                rec.op.push(out.op);
                rec.mv.push(mv);
            }
        }
        if with_dist {
            // Recording effects (round 4): quantisation, then swinging-door compression.
            quantise(&mut rec.op, mech.quant_op);
            quantise(&mut rec.pv, mech.quant_pv);
            swinging_door(&mut rec.op, mech.door_op);
            swinging_door(&mut rec.pv, mech.door_pv);
        }
        (sat as f64 <= 0.02 * self.samples as f64).then_some(())
    }

    /// Simulates the loop: a noise-free pilot run (for the noise scale), then the recorded run.
    /// `None` if the loop saturates or diverges.
    pub fn simulate(&mut self, rec: &mut Record) -> Option<()> {
        if self.mech.upstream_linear {
            self.mech.upstream_std =
                upstream_std(self.upstream.as_ref()?, self.warmup, self.samples)?;
        }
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
        LoopSpec::draw_valid_version(seed, index, CORPUS_VERSION)
    }

    /// [`LoopSpec::draw_valid`] with generator `version`.
    pub fn draw_valid_version(seed: u64, index: u64, version: u32) -> (LoopSpec, Record) {
        let mut rec = Record::default();
        for attempt in 0..64u64 {
            let mut s = LoopSpec::draw_version(
                seed.wrapping_add(attempt.wrapping_mul(0x7F4A_7C15)),
                index,
                version,
            );
            if s.simulate(&mut rec).is_some() {
                s.seed = seed;
                return (s, rec);
            }
        }
        // Practically unreachable; fall back to a linear, noise-free loop.
        let mut s = LoopSpec::draw_version(seed, index, 1);
        s.version = version;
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
    ultimate(k, tau, theta, ti, integrating).0
}

/// [`ultimate_gain`] and the phase-crossover frequency ω_u (rad/s).
pub fn ultimate(k: f64, tau: f64, theta: f64, ti: f64, integrating: bool) -> (f64, f64) {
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
    (1.0 / (pi_mag * g_mag), w)
}

/// What the round-4 draws need of a loop's base draws.
struct Base {
    h: f64,
    integrating: bool,
    k: f64,
    tau: f64,
    theta: f64,
    ti: f64,
    sticky: bool,
    noisy: bool,
    pv_scale: f64,
    /// Warm-up plus record, s.
    duration: f64,
}

/// The round-4 mechanisms (module docs) from their own stream `m`, and the controller gain
/// (changed from `kc` by the limit-cycle and measurement-curve mechanisms). Every number is drawn
/// whether used or not, so that one mechanism's share does not shift another's draws.
fn draw_mechanisms(m: &mut Rng, b: &Base, kc: f64) -> (Mechanisms, f64) {
    let mut x = Mechanisms::default();
    // PV span: the PV change of a full-range OP move (50 × the PV scale of a 2 % move).
    let pv_span = 50.0 * b.pv_scale;
    let (quantised, q_op, q_pv) = (
        m.chance(0.25),
        m.log_range(0.01, 1.0),
        m.log_range(0.01, 1.0),
    );
    if quantised {
        x.quant_op = q_op;
        x.quant_pv = pv_span * q_pv / 100.0;
    }
    let (compressed, e_op, e_pv) = (
        m.chance(0.25),
        m.log_range(0.05, 1.0),
        m.log_range(0.05, 1.0),
    );
    if compressed {
        x.door_op = e_op;
        x.door_pv = pv_span * e_pv / 100.0;
    }
    let (coloured, pole) = (m.chance(0.4), m.range(0.5, 0.98));
    if coloured && b.noisy {
        x.noise_pole = pole;
    }
    let (ku, wu) = ultimate(b.k, b.tau, b.theta + b.h / 2.0, b.ti, b.integrating);
    let u = m.uniform();
    let (half, sat_f) = (m.range(5.0, 20.0), m.range(1.1, 2.0));
    let (rate_amp, rate_f) = (m.log_range(0.5, 5.0), m.range(0.6, 0.9));
    let (g0, width, curve_f) = (
        m.range(1.5, 4.0),
        b.pv_scale * m.log_range(0.3, 3.0),
        m.range(0.4, 0.8),
    );
    let mut kc = kc;
    if !b.sticky && u < 0.10 {
        x.limit = Limit::Saturation;
        x.op_half_range = half;
        kc = sat_f * ku;
    } else if !b.sticky && u < 0.20 {
        x.limit = Limit::RateLimit;
        // The actuator can follow a triangle of amplitude rate_amp at the ultimate period.
        x.rate = 4.0 * rate_amp * wu / (2.0 * std::f64::consts::PI);
        kc = rate_f * ku;
    } else if u >= 0.85 {
        x.curve_gain = g0;
        x.curve_width = width;
        kc = curve_f * ku;
    }
    let (interacting, coupling) = (m.chance(0.15), m.range(0.1, 0.5));
    let neighbour = neighbour_loop(m, b.h);
    if interacting {
        x.coupling = coupling;
        x.neighbour = Some(neighbour);
    }
    let drifting = m.chance(0.3);
    let mut terms = [(0.0, 0.0); 4];
    for (i, t) in terms.iter_mut().enumerate() {
        let period = if i % 2 == 0 {
            m.range(0.5, 2.0)
        } else {
            m.range(0.1, 0.4)
        };
        *t = (
            b.duration * period,
            m.range(0.0, 2.0 * std::f64::consts::PI),
        );
    }
    if b.sticky && drifting {
        x.band_drift = 0.3;
        x.drift_terms = terms;
    }
    (x, kc)
}

/// The measurement curve of a loop whose gain varies with the operating point (a titration-like
/// curve): slope `g` at the operating point PV = 0, falling as `w`/|y| far from it.
pub fn measurement_curve(y: f64, g: f64, w: f64) -> f64 {
    w * (g * y / w).asinh()
}

/// Rounds every value to a multiple of `q` (0: unchanged).
pub fn quantise(x: &mut [f64], q: f64) {
    if q > 0.0 {
        for v in x.iter_mut() {
            *v = (*v / q).round() * q;
        }
    }
}

/// Swinging-door compression (Bristol 1990) with deviation `e` (0: unchanged), then the
/// historian's linear interpolation between the kept points. From the last kept point, the
/// slopes to every later point ± `e` bound a door; when the door closes (the lowest upper slope
/// falls below the highest lower slope) the point before is kept and the door restarts there.
/// The first and last points are kept. The reconstruction is within 2e of every sample.
pub fn swinging_door(x: &mut [f64], e: f64) {
    let n = x.len();
    if e <= 0.0 || n < 3 {
        return;
    }
    let mut kept: Vec<usize> = vec![0];
    let mut a = 0usize;
    let (mut up, mut lo) = (f64::INFINITY, f64::NEG_INFINITY);
    for i in 1..n {
        let dt = (i - a) as f64;
        up = up.min((x[i] + e - x[a]) / dt);
        lo = lo.max((x[i] - e - x[a]) / dt);
        if lo > up {
            a = i - 1;
            kept.push(a);
            up = x[i] + e - x[a];
            lo = x[i] - e - x[a];
        }
    }
    if kept.last() != Some(&(n - 1)) {
        kept.push(n - 1);
    }
    for w in kept.windows(2) {
        let (i0, i1) = (w[0], w[1]);
        let (v0, v1) = (x[i0], x[i1]);
        for (j, v) in x.iter_mut().enumerate().take(i1).skip(i0 + 1) {
            *v = v0 + (v1 - v0) * (j - i0) as f64 / (i1 - i0) as f64;
        }
    }
}

/// A linear-valve FOPDT loop at sample time `h` for the round-4 mechanisms: K = 1, τ, θ, PI
/// (`kc`, `ti`), PV noise `noise` and sub-seed `seed`.
fn linear_loop(h: f64, tau: f64, theta: f64, kc: f64, ti: f64, noise: f64, seed: u64) -> SimConfig {
    let linear = ValveConfig {
        model: ModelKind::Linear,
        s: 0.0,
        j: 0.0,
        span_min: 0.0,
        span_max: 100.0,
    };
    fopdt_loop(h, (tau, theta), (kc, ti), linear, 0.0, (noise, seed))
}

/// An FOPDT loop with K = 1 at sample time `h`: (τ, θ), PI (Kc, Tᵢ), valve `valve`, setpoint
/// `sp`, PV noise (σ, sub-seed); runs until stopped.
fn fopdt_loop(
    h: f64,
    (tau, theta): (f64, f64),
    (kc, ti): (f64, f64),
    valve: ValveConfig,
    sp: f64,
    (noise, seed): (f64, u64),
) -> SimConfig {
    SimConfig {
        run: RunConfig {
            samples: u64::MAX / 2,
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
        valve,
        process: ProcessConfig {
            kind: ProcessKind::Fopdt,
            gain: 1.0,
            time_constant: tau,
            dead_time: theta,
        },
        setpoint: SetpointConfig {
            value: sp,
            step: 0.0,
            step_at: 0,
        },
        disturbance: DisturbanceConfig {
            noise_std: noise,
            noise_seed: seed,
            ..DisturbanceConfig::default()
        },
        compensator: Default::default(),
        metrics: Default::default(),
        paper: None,
        hil: Default::default(),
    }
}

/// The linear upstream loop of an `Upstream` disturbance (round 4): FOPDT, θ = period/U[2.5, 3.5]
/// (whole samples, ≥ h), τ = θ·logU[0.5, 5], SIMC Tᵢ with λ = θ, Kc = K_u·U[0.85, 0.97]; its PV
/// noise (σ 0.02) keeps the lightly damped loop ringing at about its ultimate period.
fn upstream_linear_loop(m: &mut Rng, h: f64, period: f64) -> SimConfig {
    let theta = (period / m.range(2.5, 3.5) / h).round().max(1.0) * h;
    let tau = theta * m.log_range(0.5, 5.0);
    let ti = tau.min(8.0 * theta);
    let kc = m.range(0.85, 0.97) * ultimate_gain(1.0, tau, theta + h / 2.0, ti, false);
    linear_loop(h, tau, theta, kc, ti, 0.02, m.next_u64())
}

/// The interacting neighbour loop (round 4): FOPDT K = 1, τ = h·logU[5, 200],
/// θ = max(h, τ·logU[0.05, 0.5]), SIMC PI with λ = θ·logU[0.5, 3], PV noise σ 0.01.
fn neighbour_loop(m: &mut Rng, h: f64) -> SimConfig {
    let tau = h * m.log_range(5.0, 200.0);
    let theta = (tau * m.log_range(0.05, 0.5) / h).round().max(1.0) * h;
    let lambda = theta * m.log_range(0.5, 3.0);
    let (kc, ti) = simc(false, 1.0, tau, theta, lambda);
    linear_loop(h, tau, theta, kc, ti, 0.01, m.next_u64())
}

/// The standard deviation of a linear upstream loop's PV − SP over the recorded part of a run of
/// `warmup + samples` (`None` if it diverges).
fn upstream_std(c: &SimConfig, warmup: usize, samples: usize) -> Option<f64> {
    let mut p = Plant::new(c).ok()?;
    let (mut s1, mut s2) = (0.0f64, 0.0f64);
    for k in 0..warmup + samples {
        let o = p.measure();
        p.actuate(None);
        if k >= warmup {
            let e = o.pv - o.sp;
            s1 += e;
            s2 += e * e;
        }
    }
    let n = samples.max(1) as f64;
    let sd = (s2 / n - (s1 / n).powi(2)).max(0.0).sqrt();
    (sd.is_finite() && sd < 1e9).then_some(sd)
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
    let sticky = ValveConfig {
        model,
        s,
        j,
        span_min: 0.0,
        span_max: 100.0,
    };
    let pi = simc(false, 1.0, tau, theta, lambda);
    // A setpoint away from the initial steady state starts the cycle.
    let noise = (0.002 * s, r.next_u64());
    fopdt_loop(h, (tau, theta), pi, sticky, 0.5 * s, noise)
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

/// Generates and diagnoses loops `range` of corpus `seed` (generator `version`) on `threads`
/// threads, with model `m` for the verdict (features do not depend on it).
pub fn generate(
    seed: u64,
    range: std::ops::Range<u64>,
    threads: usize,
    m: &Model,
    version: u32,
) -> Vec<Row> {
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
                        .map(|&i| diagnose_loop_version(seed, i, &mut ws, version))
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
    diagnose_loop_version(seed, index, ws, CORPUS_VERSION)
}

/// [`diagnose_loop`] with generator `version`.
pub fn diagnose_loop_version(seed: u64, index: u64, ws: &mut Workspace, version: u32) -> Row {
    let (spec, rec) = LoopSpec::draw_valid_version(seed, index, version);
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
/// shipped (declared before the first CV run, docs/diagnosis-history.md, round 3).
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
                &BoostParams::shipped(depth, most),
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
                params: BoostParams::shipped(depth, rounds),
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
    // Round-4 mechanisms (empty in corpus version 1).
    type Pick = fn(&Mechanisms) -> bool;
    let mechanisms: [(&str, Pick); 9] = [
        ("r4: quantised OP and PV", |x| x.quant_op > 0.0),
        ("r4: swinging-door compressed", |x| x.door_op > 0.0),
        ("r4: coloured noise", |x| x.noise_pole > 0.0),
        ("r4: OP saturation limit cycle", |x| {
            x.limit == Limit::Saturation
        }),
        ("r4: actuator rate limit", |x| x.limit == Limit::RateLimit),
        ("r4: gain curve, aggressive", |x| x.curve_gain > 0.0),
        ("r4: upstream linear loop", |x| x.upstream_linear),
        ("r4: interacting neighbour", |x| x.coupling > 0.0),
        ("r4: S and J drift", |x| x.band_drift > 0.0),
    ];
    for (name, pick) in mechanisms {
        out.push(slice(
            name,
            m,
            rows.iter().copied().filter(|r| pick(&r.spec.mech)),
        ));
    }
    out
}

/// Generates loops `first..first + loops` of corpus `seed` and either trains a model on its
/// training part (every loop with index % 5 != 4: 5-fold CV over [`PENALTIES`], the best mean
/// balanced accuracy wins, refit on the whole training part) and scores it on the held-out part,
/// or (`train == false`) scores `committed` on all the loops and, separately, on their held-out
/// part. `version` is the generator's ([`CORPUS_VERSION`]). Returns the report and the model
/// scored.
pub fn train_or_score(
    seed: u64,
    first: u64,
    loops: u64,
    threads: usize,
    train: bool,
    committed: &Model,
    version: u32,
) -> (CorpusReport, Model, Vec<Row>) {
    let rows = generate(seed, first..first + loops, threads, committed, version);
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
        let test: Vec<&Row> = rows.iter().filter(|r| held_out(r)).collect();
        for mut x in breakdown(committed, &test) {
            x.name = format!("held-out: {}", x.name);
            report.slices.push(x);
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The first index in 0..2000 whose version-2 draw `pick`s.
    fn first_spec(pick: impl Fn(&LoopSpec) -> bool) -> LoopSpec {
        (0..2000)
            .map(|i| LoopSpec::draw_version(1, i, 2))
            .find(|s| pick(s))
            .expect("no corpus loop with the mechanism in 2000 draws")
    }

    fn simulated(mut s: LoopSpec) -> (LoopSpec, Record) {
        let mut rec = Record::default();
        s.simulate(&mut rec)
            .expect("the loop saturates or diverges");
        (s, rec)
    }

    fn no_recording_effect(s: &LoopSpec) -> bool {
        s.mech.quant_op == 0.0 && s.mech.door_op == 0.0
    }

    #[test]
    fn corpus_loop_is_the_same_for_the_same_seed_and_index() {
        for version in [1, 2] {
            for i in [0u64, 7, 123, 4567] {
                let (a, ra) = LoopSpec::draw_valid_version(1, i, version);
                let (b, rb) = LoopSpec::draw_valid_version(1, i, version);
                assert_eq!(format!("{a:?}"), format!("{b:?}"), "spec v{version} #{i}");
                assert_eq!((ra.sp, ra.pv, ra.op), (rb.sp, rb.pv, rb.op), "record #{i}");
            }
        }
        let (_, r1) = LoopSpec::draw_valid(1, 3);
        let (_, r2) = LoopSpec::draw_valid(2, 3);
        assert_ne!(r1.pv, r2.pv, "another seed gives another loop");
    }

    #[test]
    fn corpus_version_1_has_no_round_4_mechanism_and_version_2_without_one_is_the_same_loop() {
        let mut same = 0;
        for i in 0..300 {
            let s1 = LoopSpec::draw_version(1, i, 1);
            let m = &s1.mech;
            assert!(
                m.quant_op == 0.0
                    && m.door_op == 0.0
                    && m.noise_pole == 0.0
                    && m.limit == Limit::None
                    && m.curve_gain == 0.0
                    && !m.upstream_linear
                    && m.coupling == 0.0
                    && m.neighbour.is_none()
                    && m.band_drift == 0.0,
                "v1 #{i}: {m:?}"
            );
            let s2 = LoopSpec::draw_version(1, i, 2);
            let none = format!("{:?}", Mechanisms::default()) == format!("{:?}", s2.mech);
            if none && same < 3 {
                let ((_, r1), (_, r2)) = (simulated(s1), simulated(s2));
                assert_eq!((r1.pv, r1.op), (r2.pv, r2.op), "#{i}");
                same += 1;
            }
        }
        assert_eq!(same, 3, "three v2 loops without a mechanism compared");
    }

    #[test]
    fn corpus_labels_follow_the_valve_and_mechanisms_their_class() {
        for i in 0..300 {
            let (s, _) = LoopSpec::draw_valid_version(1, i, 2);
            assert_eq!(s.stiction, s.valve != ModelKind::Linear, "#{i}");
            assert_eq!(s.valve, s.sim.valve.model, "#{i}");
            if s.mech.limit != Limit::None {
                assert!(!s.stiction, "limit cycle on a sticky loop #{i}");
            }
            if s.mech.band_drift > 0.0 {
                assert!(s.stiction, "drifting band on a linear valve #{i}");
            }
            if s.mech.upstream_linear {
                let up = s.upstream.as_ref().expect("upstream loop");
                assert_eq!(up.valve.model, ModelKind::Linear, "#{i}");
            }
            if let Some(n) = &s.mech.neighbour {
                assert_eq!(n.valve.model, ModelKind::Linear, "#{i}");
            }
        }
    }

    #[test]
    fn corpus_mechanism_shares_are_the_documented_ones() {
        let specs: Vec<LoopSpec> = (0..4000).map(|i| LoopSpec::draw_version(1, i, 2)).collect();
        let share = |of: &dyn Fn(&LoopSpec) -> bool, among: &dyn Fn(&LoopSpec) -> bool| {
            let pop: Vec<&LoopSpec> = specs.iter().filter(|s| among(s)).collect();
            pop.iter().filter(|s| of(s)).count() as f64 / pop.len().max(1) as f64
        };
        let all = |_: &LoopSpec| true;
        let linear = |s: &LoopSpec| !s.stiction;
        let cases: [(&str, f64, f64); 9] = [
            ("quantised", share(&|s| s.mech.quant_op > 0.0, &all), 0.25),
            ("compressed", share(&|s| s.mech.door_op > 0.0, &all), 0.25),
            (
                "coloured among noisy",
                share(&|s| s.mech.noise_pole > 0.0, &|s| s.noise_rel > 0.0),
                0.40,
            ),
            (
                "saturation among linear",
                share(&|s| s.mech.limit == Limit::Saturation, &linear),
                0.10,
            ),
            (
                "rate limit among linear",
                share(&|s| s.mech.limit == Limit::RateLimit, &linear),
                0.10,
            ),
            (
                "gain curve",
                share(&|s| s.mech.curve_gain > 0.0, &all),
                0.15,
            ),
            ("interacting", share(&|s| s.mech.coupling > 0.0, &all), 0.15),
            (
                "drift among sticky",
                share(&|s| s.mech.band_drift > 0.0, &|s| s.stiction),
                0.30,
            ),
            (
                "linear upstream among upstream",
                share(&|s| s.mech.upstream_linear, &|s| {
                    s.disturbance == Shape::Upstream
                }),
                0.50,
            ),
        ];
        for (name, got, want) in cases {
            // Binomial standard deviation at these counts is below 0.012 (0.04 for the
            // upstream share, about 250 loops).
            let tol = if name.starts_with("linear upstream") {
                0.1
            } else {
                0.04
            };
            assert!(
                (got - want).abs() < tol,
                "{name}: {got:.3}, documented {want}"
            );
        }
    }

    #[test]
    fn corpus_quantised_record_moves_in_whole_steps() {
        let s = first_spec(|s| s.mech.quant_op > 0.0 && s.mech.door_op == 0.0);
        let (s, rec) = simulated(s);
        for (x, q) in [(&rec.op, s.mech.quant_op), (&rec.pv, s.mech.quant_pv)] {
            for w in x.windows(2) {
                let steps = (w[1] - w[0]) / q;
                assert!((steps - steps.round()).abs() < 1e-6, "step {steps} of {q}");
            }
            let levels: std::collections::BTreeSet<i64> =
                x.iter().map(|v| (v / q).round() as i64).collect();
            assert!(
                levels.len() < x.len(),
                "quantised to {} levels",
                levels.len()
            );
        }
    }

    #[test]
    fn corpus_swinging_door_record_is_piecewise_linear_within_twice_its_deviation() {
        let mut r = Rng::new(5);
        let x: Vec<f64> = (0..2000)
            .map(|k| (k as f64 / 40.0).sin() + 0.05 * r.gaussian())
            .collect();
        let e = 0.1;
        let mut y = x.clone();
        swinging_door(&mut y, e);
        let worst = x
            .iter()
            .zip(&y)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(worst <= 2.0 * e + 1e-12, "error {worst} > 2e");
        // Kinks (kept points) are original samples; everything between them is a straight line.
        let kinks: Vec<usize> = (1..y.len() - 1)
            .filter(|&i| (y[i + 1] - 2.0 * y[i] + y[i - 1]).abs() > 1e-9)
            .collect();
        assert!(kinks.len() < x.len() / 5, "{} kinks", kinks.len());
        assert!(kinks.iter().all(|&i| y[i] == x[i]));
        // A corpus loop's recorded OP and PV are the swinging door of the uncompressed ones.
        let s = first_spec(|s| s.mech.door_op > 0.0 && s.mech.quant_op == 0.0);
        let mut plain = s.clone();
        (plain.mech.door_op, plain.mech.door_pv) = (0.0, 0.0);
        let ((s, rec), (_, mut raw)) = (simulated(s), simulated(plain));
        assert_ne!(rec.op, raw.op);
        swinging_door(&mut raw.op, s.mech.door_op);
        swinging_door(&mut raw.pv, s.mech.door_pv);
        assert_eq!((rec.op, rec.pv), (raw.op, raw.pv));
    }

    /// PV of a loop reduced to its measurement noise: no disturbance, no steps, no controller.
    fn noise_only(mut s: LoopSpec, pole: f64) -> Vec<f64> {
        s.mech = Mechanisms {
            noise_pole: pole,
            ..Mechanisms::default()
        };
        s.disturbance = Shape::None;
        s.sim.controller.kc = 0.0;
        s.sim.setpoint.step = 0.0;
        s.sim.disturbance.load_step = 0.0;
        s.noise_rel = 1.0;
        let (_, rec) = simulated(s);
        rec.pv
    }

    fn lag_one(x: &[f64]) -> f64 {
        let m = x.iter().sum::<f64>() / x.len() as f64;
        let v: f64 = x.iter().map(|a| (a - m).powi(2)).sum();
        x.windows(2).map(|w| (w[0] - m) * (w[1] - m)).sum::<f64>() / v
    }

    #[test]
    fn corpus_coloured_noise_has_its_pole_and_white_noise_none() {
        let s = first_spec(|s| s.samples >= 4000);
        let white = lag_one(&noise_only(s.clone(), 0.0));
        let coloured = lag_one(&noise_only(s, 0.9));
        assert!(white.abs() < 0.06, "white noise lag-1 ACF {white}");
        assert!(
            (coloured - 0.9).abs() < 0.05,
            "AR(1) 0.9 lag-1 ACF {coloured}"
        );
    }

    #[test]
    fn corpus_saturation_loop_cycles_between_its_output_limits() {
        let mut seen = 0;
        for i in 0..600 {
            let (s, rec) = LoopSpec::draw_valid_version(1, i, 2);
            if s.mech.limit != Limit::Saturation || !no_recording_effect(&s) {
                continue;
            }
            let (lo, hi) = (50.0 - s.mech.op_half_range, 50.0 + s.mech.op_half_range);
            let (min, max) = rec
                .op
                .iter()
                .fold((f64::MAX, f64::MIN), |(a, b), &v| (a.min(v), b.max(v)));
            assert!(
                min >= lo - 1e-9 && max <= hi + 1e-9,
                "#{i}: OP {min}..{max}"
            );
            // Linearly unstable (Kc > K_u): the output reaches a limit.
            assert!(
                min <= lo + 1e-9 || max >= hi - 1e-9,
                "#{i}: OP {min}..{max}"
            );
            seen += 1;
        }
        assert!(seen >= 3, "{seen} saturation loops");
    }

    #[test]
    fn corpus_rate_limited_valve_moves_at_most_its_rate() {
        let s = first_spec(|s| s.mech.limit == Limit::RateLimit);
        let (s, rec) = simulated(s);
        let step = s.mech.rate * s.h;
        let worst = rec
            .mv
            .windows(2)
            .map(|w| (w[1] - w[0]).abs())
            .fold(0.0, f64::max);
        assert!(worst <= step * (1.0 + 1e-9), "valve step {worst} > {step}");
        let op = rec
            .op
            .windows(2)
            .map(|w| (w[1] - w[0]).abs())
            .fold(0.0, f64::max);
        assert!(
            op > worst,
            "the controller output is not rate limited ({op})"
        );
    }

    #[test]
    fn corpus_gain_curve_drift_and_neighbour_change_the_loop() {
        let g = measurement_curve(1e-6, 3.0, 2.0) / 1e-6;
        assert!((g - 3.0).abs() < 1e-6, "slope at the operating point {g}");
        assert!(
            measurement_curve(20.0, 3.0, 2.0) < 20.0,
            "gain falls away from it"
        );
        type Off = fn(&mut Mechanisms);
        type Pick = fn(&LoopSpec) -> bool;
        let cases: [(&str, Pick, Off); 3] = [
            ("drift", |s| s.mech.band_drift > 0.0, |m| m.band_drift = 0.0),
            ("neighbour", |s| s.mech.coupling > 0.0, |m| m.coupling = 0.0),
            (
                "gain curve",
                |s| s.mech.curve_gain > 0.0,
                |m| m.curve_gain = 0.0,
            ),
        ];
        for (name, pick, off) in cases {
            let s = first_spec(pick);
            let mut without = s.clone();
            off(&mut without.mech);
            let ((_, a), (_, b)) = (simulated(s), simulated(without));
            assert_ne!(a.pv, b.pv, "{name} has no effect");
        }
    }
}
