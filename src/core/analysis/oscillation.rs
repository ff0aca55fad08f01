//! Oscillation detection and characterisation.
//!
//! * [`regularity`]: the regularity test of Thornhill, Huang & Zhang (2003), "Detection of multiple
//!   oscillations in control loops", J. Process Control 13, 91–100. The period comes from the zero
//!   crossings of the autocorrelation function (ACF) of the control error; the loop oscillates if
//!   `r = mean(T) / (3·std(T)) > 1`. We take the period estimates between *alternate* zero crossings
//!   (`T_i = z_{i+2} − z_i`), which equals twice the mean crossing interval for a symmetric
//!   oscillation and is not biased by unequal lobes of an asymmetric one; at most the first
//!   [`MAX_ACF_CROSSINGS`] crossings are used (Thornhill et al. use about ten intervals).
//! * [`Hagglund`]: load-disturbance counting of Hägglund (1995), "A control-loop performance
//!   monitor", Control Eng. Practice 3(11), 1543–1551: the IAE between successive zero crossings of
//!   the control error is compared with `IAE_lim = 2a/ω_u`; the rate of large IAEs,
//!   `x ← γ x + load`, `γ = 1 − h/T_sup`, raises an oscillation alarm when it exceeds `n_lim`
//!   (Hägglund: a = 1 % of the signal range, ω_u the ultimate frequency or 2π/T_i, T_sup = 50 T_i,
//!   n_lim = 10).
//! * [`characterise`]: amplitude and period of a signal cycle by cycle, with their spread.
//! * [`OscillationMonitor`]: the streaming form for a daemon — one `push` per sample (O(1), no
//!   allocation), `assess` on demand (O(N log N), no allocation; buffers sized at construction).

use super::signal::{
    detrend_into, smooth_into, std_dev, zero_crossings, Correlator, Ring, SpectralPeak, Spectrum,
    HARMONIC_TOLERANCE,
};
use serde::Serialize;

/// Most ACF zero crossings used by [`regularity`] (giving at most 10 period estimates).
pub const MAX_ACF_CROSSINGS: usize = 12;

/// Fewest period estimates [`regularity`] needs (5 ACF zero crossings).
pub const MIN_PERIOD_ESTIMATES: usize = 3;

/// Regularity threshold of Thornhill et al. (2003): oscillating if `r > 1`.
pub const REGULARITY_THRESHOLD: f64 = 1.0;

/// Largest reported regularity (a perfectly periodic signal has std(T) → 0).
pub const REGULARITY_CAP: f64 = 1000.0;

/// Fraction of the series length searched for ACF zero crossings.
pub const ACF_MAX_LAG_FRACTION: f64 = 0.6;

/// The ACF at one mean period must exceed `ACF_SIGNIFICANCE / √N` for the oscillation to count:
/// three standard errors of the ACF of white noise (Bartlett), so that the zero crossings of a
/// noise ACF (which can look regular by chance over a few intervals) are not read as an oscillation.
pub const ACF_SIGNIFICANCE: f64 = 3.0;

/// Result of the ACF regularity test.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Regularity {
    /// Mean oscillation period, samples.
    pub period: f64,
    /// Standard deviation of the period estimates, samples.
    pub period_std: f64,
    /// Regularity `r = mean(T) / (3·std(T))`, capped at [`REGULARITY_CAP`].
    pub r: f64,
    /// Number of period estimates used.
    pub estimates: usize,
    /// ACF value at the lag nearest to one mean period (1 for a pure, undamped oscillation).
    pub acf_at_period: f64,
    /// Length of the series the ACF was computed from, samples.
    pub samples: usize,
}

impl Regularity {
    /// True if `r > 1` (Thornhill et al. 2003) and the ACF at one period is significant
    /// (> [`ACF_SIGNIFICANCE`]/√N).
    pub fn is_oscillating(&self) -> bool {
        self.r > REGULARITY_THRESHOLD
            && self.acf_at_period > ACF_SIGNIFICANCE / (self.samples.max(1) as f64).sqrt()
    }
}

/// Regularity test on a normalised ACF (`acf[0] = 1`, lags 0, 1, …) of a series of `samples`
/// samples. `None` if fewer than [`MIN_PERIOD_ESTIMATES`] periods can be read from its zero
/// crossings.
pub fn regularity(acf: &[f64], samples: usize) -> Option<Regularity> {
    let mut z = [0.0f64; MAX_ACF_CROSSINGS];
    let mut nz = 0;
    for k in 1..acf.len() {
        let (a, b) = (acf[k - 1], acf[k]);
        if (a > 0.0 && b <= 0.0) || (a < 0.0 && b >= 0.0) {
            z[nz] = (k - 1) as f64 + a / (a - b);
            nz += 1;
            if nz == MAX_ACF_CROSSINGS {
                break;
            }
        }
    }
    if nz < MIN_PERIOD_ESTIMATES + 2 {
        return None;
    }
    let m = nz - 2;
    let mut sum = 0.0;
    for i in 0..m {
        sum += z[i + 2] - z[i];
    }
    let mean = sum / m as f64;
    let var = (0..m)
        .map(|i| (z[i + 2] - z[i] - mean).powi(2))
        .sum::<f64>()
        / (m - 1) as f64;
    let sd = var.sqrt();
    let r = if sd > 0.0 {
        (mean / (3.0 * sd)).min(REGULARITY_CAP)
    } else {
        REGULARITY_CAP
    };
    let lag = mean.round() as usize;
    Some(Regularity {
        period: mean,
        period_std: sd,
        r,
        estimates: m,
        acf_at_period: acf.get(lag).copied().unwrap_or(0.0),
        samples,
    })
}

/// A quantity estimated cycle by cycle: mean, spread and number of cycles.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    /// Mean over the cycles.
    pub value: f64,
    /// Sample standard deviation over the cycles (0 with one cycle).
    pub std: f64,
    /// Number of cycles.
    pub n: usize,
}

impl Estimate {
    /// The estimate multiplied by `k` (unit conversion).
    pub fn scaled(self, k: f64) -> Estimate {
        Estimate {
            value: self.value * k,
            std: self.std * k.abs(),
            n: self.n,
        }
    }

    fn from_accumulator(sum: f64, sum_sq: f64, n: usize) -> Estimate {
        let value = sum / n as f64;
        let std = if n > 1 {
            ((sum_sq - n as f64 * value * value) / (n - 1) as f64)
                .max(0.0)
                .sqrt()
        } else {
            0.0
        };
        Estimate { value, std, n }
    }
}

/// Amplitude and period of a signal, measured cycle by cycle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Cycles {
    /// Half peak-to-peak per cycle, signal units.
    pub amplitude: Estimate,
    /// Cycle length between upward zero crossings, samples.
    pub period: Estimate,
}

/// Scratch buffers for [`characterise`], sized for series of up to `capacity` samples.
#[derive(Debug, Clone)]
pub struct CycleScratch {
    smooth: Vec<f64>,
    light: Vec<f64>,
    zc: Vec<f64>,
    up: Vec<bool>,
    /// Samples and crossings of the last [`characterise`] call (0 after a [`half_cycles`] call).
    characterised: (usize, usize),
}

impl CycleScratch {
    /// Buffers for series of up to `capacity` samples.
    pub fn new(capacity: usize) -> CycleScratch {
        CycleScratch {
            smooth: vec![0.0; capacity.max(1)],
            light: vec![0.0; capacity.max(1)],
            zc: vec![0.0; capacity / 2 + 2],
            up: vec![false; capacity / 2 + 2],
            characterised: (0, 0),
        }
    }

    /// The smoothed signal of the last [`characterise`] call.
    pub fn smoothed(&self) -> &[f64] {
        &self.smooth
    }

    /// Half-cycle boundaries (zero crossings, fractional samples) of the last call and whether each
    /// crossing was upward.
    pub fn crossings(&self, n: usize) -> (&[f64], &[bool]) {
        (&self.zc[..n], &self.up[..n])
    }

    /// The signal of the last [`characterise`] call lightly smoothed (its T/30 average) and its
    /// half-cycle boundaries: what [`half_cycles`] and the same smoothing of that signal with the
    /// same period hint give again. Empty until a `characterise` call and after a `half_cycles`
    /// call.
    pub fn characterised(&self) -> (&[f64], &[f64]) {
        let (n, nzc) = self.characterised;
        (&self.light[..n], &self.zc[..nzc])
    }
}

/// Half-width of the smoothing window used to find cycles of a signal with period `period` samples:
/// a centred moving average about a tenth of a period wide.
pub fn smoothing_half_width(period: f64) -> usize {
    ((period / 20.0).round() as usize).max(if period >= 8.0 { 1 } else { 0 })
}

/// Smooths zero-mean `x` (about a tenth of `period_hint` wide), finds its zero crossings with a
/// hysteresis of a quarter of its standard deviation, and writes them into `s`. Returns the number of
/// crossings.
pub fn half_cycles(x: &[f64], period_hint: f64, s: &mut CycleScratch) -> usize {
    s.characterised = (0, 0);
    let n = x.len().min(s.smooth.len());
    smooth_into(&x[..n], smoothing_half_width(period_hint), &mut s.smooth);
    let band = 0.25 * std_dev(&s.smooth[..n]);
    zero_crossings(&s.smooth[..n], band, &mut s.zc, &mut s.up)
}

/// Amplitude and period of zero-mean `x`, cycle by cycle (between upward zero crossings of the
/// smoothed signal, see [`half_cycles`]). The amplitude is half the peak-to-peak range per cycle of
/// `x` lightly smoothed (a centred average about T/30 wide, which takes the edge off the noise but
/// hardly rounds a triangle's apex). `None` if there is not one full cycle.
pub fn characterise(x: &[f64], period_hint: f64, s: &mut CycleScratch) -> Option<Cycles> {
    let nzc = half_cycles(x, period_hint, s);
    let n = x.len().min(s.smooth.len());
    smooth_into(&x[..n], (period_hint / 60.0).round() as usize, &mut s.light);
    s.characterised = (n, nzc);
    let (mut a_sum, mut a_sq, mut p_sum, mut p_sq, mut cycles) = (0.0, 0.0, 0.0, 0.0, 0usize);
    let mut last_up: Option<f64> = None;
    for i in 0..nzc {
        if !s.up[i] {
            continue;
        }
        let z = s.zc[i];
        if let Some(z0) = last_up {
            let lo = (z0.ceil() as usize).min(n);
            let hi = (z.floor() as usize + 1).min(n);
            if hi > lo {
                let (mn, mx) = s.light[lo..hi]
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                        (a.min(v), b.max(v))
                    });
                let amp = (mx - mn) / 2.0;
                let per = z - z0;
                a_sum += amp;
                a_sq += amp * amp;
                p_sum += per;
                p_sq += per * per;
                cycles += 1;
            }
        }
        last_up = Some(z);
    }
    if cycles == 0 {
        return None;
    }
    Some(Cycles {
        amplitude: Estimate::from_accumulator(a_sum, a_sq, cycles),
        period: Estimate::from_accumulator(p_sum, p_sq, cycles),
    })
}

/// Parameters of Hägglund's load-disturbance detector.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HagglundConfig {
    /// IAE limit between zero crossings, (error units)·s.
    pub iae_limit: f64,
    /// Supervision time T_sup, s.
    pub supervision_time: f64,
    /// Alarm when the load rate exceeds this (n_lim).
    pub alarm_rate: f64,
}

impl HagglundConfig {
    /// Hägglund's (1995) defaults: `IAE_lim = 2a/ω_u` with `ω_u` the ultimate frequency if known,
    /// else `2π/T_i`; `T_sup = 50 T_i`; `n_lim = 10`. `a` is the smallest oscillation amplitude worth
    /// an alarm (Hägglund: 1 % of the signal range), `ti` the controller's integral time, s.
    pub fn from_tuning(a: f64, ti: f64, omega_u: Option<f64>) -> HagglundConfig {
        let w = omega_u.unwrap_or(2.0 * std::f64::consts::PI / ti);
        HagglundConfig {
            iae_limit: 2.0 * a / w,
            supervision_time: 50.0 * ti,
            alarm_rate: 10.0,
        }
    }
}

/// Hägglund's streaming load-disturbance counter on the control error. O(1) per sample.
#[derive(Debug, Clone)]
pub struct Hagglund {
    cfg: HagglundConfig,
    h: f64,
    gamma: f64,
    iae: f64,
    sign: i8,
    rate: f64,
    loads: u64,
}

/// State of a [`Hagglund`] detector.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HagglundStatus {
    /// Exponentially weighted number of large loads within the supervision time.
    pub rate: f64,
    /// Total large loads counted.
    pub loads: u64,
    /// `rate > n_lim`.
    pub alarm: bool,
    /// The configuration.
    pub config: HagglundConfig,
}

impl Hagglund {
    /// A detector with configuration `cfg` at sample time `h` s.
    pub fn new(cfg: HagglundConfig, h: f64) -> Hagglund {
        Hagglund {
            cfg,
            h,
            gamma: (1.0 - h / cfg.supervision_time).clamp(0.0, 1.0),
            iae: 0.0,
            sign: 0,
            rate: 0.0,
            loads: 0,
        }
    }

    /// Feeds one control-error sample; returns true if it closed a large load (IAE > limit).
    #[inline]
    pub fn push(&mut self, e: f64) -> bool {
        if !e.is_finite() {
            return false;
        }
        let s = if e > 0.0 {
            1
        } else if e < 0.0 {
            -1
        } else {
            0
        };
        let mut load = false;
        if s != 0 && self.sign != 0 && s != self.sign {
            load = self.iae > self.cfg.iae_limit;
            self.iae = 0.0;
        }
        if s != 0 {
            self.sign = s;
        }
        self.iae += e.abs() * self.h;
        self.rate *= self.gamma;
        if load {
            self.rate += 1.0;
            self.loads += 1;
        }
        load
    }

    /// Current state.
    pub fn status(&self) -> HagglundStatus {
        HagglundStatus {
            rate: self.rate,
            loads: self.loads,
            alarm: self.rate > self.cfg.alarm_rate,
            config: self.cfg,
        }
    }
}

/// What an [`OscillationMonitor`] says about its window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct OscillationStatus {
    /// Samples in the window.
    pub samples: usize,
    /// ACF regularity of the control error (None: too few ACF zero crossings).
    pub regularity: Option<Regularity>,
    /// Thornhill's verdict: `r > 1`.
    pub oscillating: bool,
    /// Hägglund's detector, if configured.
    pub hagglund: Option<HagglundStatus>,
}

/// Streaming oscillation detector on the control error: a window of the last `capacity` samples
/// for the ACF regularity test, and optionally Hägglund's counter on every sample.
#[derive(Debug, Clone)]
pub struct OscillationMonitor {
    ring: Ring,
    work: Vec<f64>,
    detrended: Vec<f64>,
    acf: Vec<f64>,
    corr: Correlator,
    hagglund: Option<Hagglund>,
}

impl OscillationMonitor {
    /// A monitor over the last `capacity` samples at sample time `h` s, with Hägglund's detector if
    /// `hagglund` is given. All buffers are allocated here.
    pub fn new(capacity: usize, h: f64, hagglund: Option<HagglundConfig>) -> OscillationMonitor {
        let capacity = capacity.max(8);
        OscillationMonitor {
            ring: Ring::new(capacity),
            work: vec![0.0; capacity],
            detrended: vec![0.0; capacity],
            acf: vec![0.0; capacity],
            corr: Correlator::new(capacity),
            hagglund: hagglund.map(|c| Hagglund::new(c, h)),
        }
    }

    /// Feeds one control-error sample (SP − PV). O(1), no allocation. Non-finite samples are
    /// skipped.
    #[inline]
    pub fn push(&mut self, e: f64) {
        if !e.is_finite() {
            return;
        }
        self.ring.push(e);
        if let Some(h) = &mut self.hagglund {
            h.push(e);
        }
    }

    /// Forgets the window and Hägglund's state (e.g. after a setpoint change or mode switch).
    pub fn reset(&mut self) {
        self.ring.clear();
        if let Some(h) = &mut self.hagglund {
            *h = Hagglund::new(h.cfg, h.h);
        }
    }

    /// Runs the regularity test on the current window. No allocation.
    pub fn assess(&mut self) -> OscillationStatus {
        let n = self.ring.copy_into(&mut self.work);
        let regularity = regularity_of(
            &self.work[..n],
            &mut self.detrended,
            &mut self.acf,
            &mut self.corr,
        );
        OscillationStatus {
            samples: n,
            regularity,
            oscillating: regularity.is_some_and(|r| r.is_oscillating()),
            hagglund: self.hagglund.as_ref().map(|h| h.status()),
        }
    }
}

/// Detrends `x` into `detrended`, computes its ACF into `acf` (lags up to
/// [`ACF_MAX_LAG_FRACTION`]·N) and runs [`regularity`]. Buffers must hold `x.len()` samples.
pub fn regularity_of(
    x: &[f64],
    detrended: &mut [f64],
    acf: &mut [f64],
    corr: &mut Correlator,
) -> Option<Regularity> {
    let n = x.len();
    if n < 8 {
        return None;
    }
    detrend_into(x, detrended);
    let lags = ((n as f64 * ACF_MAX_LAG_FRACTION) as usize).max(2);
    if !corr.acf(&detrended[..n], &mut acf[..lags]) {
        return None;
    }
    regularity(&acf[..lags], n)
}

/// Pass band of [`detect`] around the dominant frequency f₀: `[f₀/BAND, f₀·BAND]` (ours, fixed a
/// priori: wide enough for cycles whose period varies by ±30 %, narrow enough to drop the
/// harmonics of a triangle or square wave and most of the noise).
pub const BAND: f64 = 1.6;
/// Shortest period [`detect`] looks for, samples.
pub const MIN_DETECT_PERIOD: f64 = 4.0;
/// Periods a record must hold for [`detect`] to judge it (the longest period searched is
/// N / this): 4 periods give the 5 ACF zero crossings the regularity test needs inside
/// [`ACF_MAX_LAG_FRACTION`] of the record.
pub const MIN_RECORD_PERIODS: f64 = 4.0;
/// Least band-filtered ACF at one period for an oscillation (ours; band-limited white noise
/// gives |ACF(T)| < 0.1 there, a limit cycle close to 1, an irregular cycle with ±15 % period
/// spread about 0.6).
pub const MIN_BAND_ACF: f64 = 0.3;
/// Round 3's gate (not applied since round 4, see [`detect`]): the pass band must hold at least
/// this multiple of the share white noise would have in it.
pub const MIN_BAND_EXCESS: f64 = 4.0;
/// ... and at least this share of the control error's power at the searched periods (slow
/// drift beyond N/[`MIN_RECORD_PERIODS`] excluded; ours; below it the cycle is buried in noise).
pub const MIN_BAND_FRACTION: f64 = 0.15;

/// Why [`detect`] judged a record not oscillating.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NotOscillating {
    /// The dominant period is too long for the record (fewer than [`MIN_RECORD_PERIODS`]
    /// periods; since round 5 also when the passing peak is a harmonic of a cycle that slow), or
    /// the signal has no spectral peak in the searched range.
    TooFewPeriods,
    /// The band-filtered ACF's zero crossings are irregular (r ≤ 1) or it has decayed by one
    /// period (below [`MIN_BAND_ACF`]).
    Irregular,
    /// The pass band around the peak holds too little of the power (noise or drift dominate).
    BuriedInNoise,
    /// The peak is not significant against a red-noise (AR(1)) background fitted outside its
    /// band and harmonics (see [`red_noise_test`]).
    RedNoise,
}

impl NotOscillating {
    /// Name as in reports.
    pub fn name(self) -> &'static str {
        crate::names::serde_name(&self)
    }
}

/// Result of the band-pass oscillation detection [`detect`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Detection {
    /// The spectral peak and the power shares around it.
    pub peak: Option<SpectralPeak>,
    /// Regularity test (Thornhill et al. 2003) on the band-filtered ACF (period in samples).
    pub regularity: Option<Regularity>,
    /// The verdict.
    pub oscillating: bool,
    /// Why not, if not.
    pub why_not: Option<NotOscillating>,
    /// Samples a record needs to hold [`MIN_RECORD_PERIODS`] periods of the dominant (or, if
    /// too slow, the slow) peak, or of the fundamental a passing harmonic belongs to.
    pub samples_needed: Option<usize>,
    /// Which spectral peak the result is about, by decreasing smoothed power (0: the dominant
    /// one; see [`detect`]).
    pub peak_rank: usize,
    /// The peak's significance against a red-noise background ([`red_noise_test`]).
    pub red_noise: Option<RedNoise>,
}

/// Level of the band test of [`red_noise_test`] (fixed a priori).
pub const BAND_CONFIDENCE: f64 = 0.99;
/// Standard normal quantile at [`BAND_CONFIDENCE`] (for the Wilson–Hilferty approximation).
const Z_BAND_CONFIDENCE: f64 = 2.326_347_874_040_841;
/// Family-wise false-alarm level of the line test of [`red_noise_test`] (fixed a priori).
pub const LINE_FALSE_ALARM: f64 = 0.01;
/// Variance inflation of a band average of Hann-tapered periodogram ordinates, C_h (Percival
/// & Walden 1993, "Spectral Analysis for Physical Applications", Table 248: 1.94 for the
/// Hanning taper): the band estimate has ν = 2·(Fourier frequencies in the band)/C_h degrees
/// of freedom.
pub const HANN_VARIANCE_INFLATION: f64 = 1.94;
/// Fewest ordinates outside the band and its harmonics for the background fit; with fewer the
/// whole searched range is used (which only makes the test harder to pass).
pub const MIN_BACKGROUND_ORDINATES: usize = 8;
/// Range of the fitted AR(1) pole.
pub const POLE_RANGE: (f64, f64) = (-0.99, 0.999);

/// A spectral peak against a red-noise background ([`red_noise_test`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RedNoise {
    /// AR(1) pole φ of the background, Whittle fit outside the band and its harmonics.
    pub pole: f64,
    /// Tapered-periodogram power in the pass band over the background's there.
    pub band_ratio: f64,
    /// The band test's limit χ²_ν(0.99)/ν.
    pub band_limit: f64,
    /// Degrees of freedom ν of the band estimate.
    pub dof: f64,
    /// Largest ordinate in the pass band over the background there.
    pub line_ratio: f64,
    /// The line test's limit ln(M/0.01), M the ordinates searched.
    pub line_limit: f64,
    /// `band_ratio ≥ band_limit` or `line_ratio > line_limit`.
    pub significant: bool,
}

/// χ²_ν quantile at the standard normal quantile `z`, by Wilson & Hilferty (1931):
/// `ν (1 − 2/(9ν) + z √(2/(9ν)))³`.
pub fn chi_square_quantile(nu: f64, z: f64) -> f64 {
    let a = 2.0 / (9.0 * nu);
    nu * (1.0 - a + z * a.sqrt()).max(0.0).powi(3)
}

/// Whittle's negative log-likelihood of an AR(1) spectrum with pole `phi`, its scale profiled
/// out, up to a constant: `K ln((1+φ²)A − 2φB) − Σ ln(1 − 2φ cos ω_k + φ²)`, with
/// `A = Σ I_k`, `B = Σ I_k cos ω_k` over the `K` ordinates `cos` used.
fn whittle_ar1(phi: f64, a: f64, b: f64, cos: &[f64]) -> f64 {
    let q = (1.0 + phi * phi) * a - 2.0 * phi * b;
    if q <= 0.0 {
        return f64::INFINITY;
    }
    // Σ ln d_k as the log of products of 32 factors (d_k ∈ [(1−|φ|)², (1+|φ|)²] cannot
    // under- or overflow in 32): one logarithm per 32 ordinates.
    let mut log_d = 0.0;
    for chunk in cos.chunks(32) {
        let p: f64 = chunk
            .iter()
            .map(|&c| 1.0 - 2.0 * phi * c + phi * phi)
            .product();
        log_d += p.ln();
    }
    cos.len() as f64 * q.ln() - log_d
}

/// Significance of a spectral peak at `period` samples against a red-noise background, on the
/// Hann-tapered periodogram `corr` holds ([`Correlator::tapered_periodogram`] of the detrended
/// record of `n` samples). The AR(1) pole φ is fitted by Whittle's likelihood on the ordinates
/// (DC excluded, up to the Nyquist frequency) outside the pass band
/// `[f₀/band, f₀·band]` and ±[`HARMONIC_TOLERANCE`] around its 2nd–5th harmonics (the cycle
/// would inflate a lag-1 estimate), and the background `S(f) ∝ (1 − φ²)/(1 − 2φ cos 2πf + φ²)`
/// scaled to those ordinates' power (the scale's Whittle estimate). The peak is significant if
/// the band's power is at least `χ²_ν(0.99)/ν` times the background's there (Gilman, Fuglister
/// & Mitchell 1963; Torrence & Compo 1998; ν from [`HANN_VARIANCE_INFLATION`]) or its largest
/// ordinate over the background exceeds `ln(M/0.01)`, a Bonferroni bound on the M exponential
/// ordinates at the searched periods `min_period` … `max_period` (Mann & Lees 1996). `None` if the range or band holds no ordinate or no
/// power. No allocation.
pub fn red_noise_test(
    corr: &mut Correlator,
    n: usize,
    period: f64,
    band: f64,
    min_period: f64,
    max_period: f64,
) -> Option<RedNoise> {
    let (len, power, cos, fit) = corr.tapered();
    if len < 4 || n < 4 || period <= 0.0 {
        return None;
    }
    let lf = len as f64;
    let half = len / 2;
    let k_lo = ((lf / max_period).ceil() as usize).max(1);
    let k_hi = ((lf / min_period.max(2.0)).floor() as usize).min(half);
    if k_lo > k_hi {
        return None;
    }
    let f0 = lf / period;
    let in_band = |k: usize| {
        let kk = k as f64;
        kk >= f0 / band && kk <= f0 * band
    };
    let near_harmonic = |k: usize| {
        let kk = k as f64;
        (2..=5).any(|m| {
            let h = m as f64 * f0;
            (kk - h).abs() <= HARMONIC_TOLERANCE * h
        })
    };
    let fill = |all: bool, fit: &mut [f64]| {
        let (mut a, mut b, mut used) = (0.0, 0.0, 0usize);
        for k in 1..=half {
            if all || !(in_band(k) || near_harmonic(k)) {
                fit[used] = cos[k];
                a += power[k];
                b += power[k] * cos[k];
                used += 1;
            }
        }
        (a, b, used)
    };
    let (mut a, mut b, mut used) = fill(false, fit);
    if used < MIN_BACKGROUND_ORDINATES {
        (a, b, used) = fill(true, fit);
    }
    if a <= 0.0 || !a.is_finite() || used == 0 {
        return None;
    }
    let c = &fit[..used];
    // A coarse grid, then golden-section search around its best point.
    let (lo, hi) = POLE_RANGE;
    const GRID: usize = 24;
    let step = (hi - lo) / GRID as f64;
    let mut best = (f64::INFINITY, lo);
    for i in 0..=GRID {
        let phi = lo + step * i as f64;
        let l = whittle_ar1(phi, a, b, c);
        if l < best.0 {
            best = (l, phi);
        }
    }
    let (mut x0, mut x1) = ((best.1 - step).max(lo), (best.1 + step).min(hi));
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut p, mut q) = (x1 - g * (x1 - x0), x0 + g * (x1 - x0));
    let (mut lp, mut lq) = (whittle_ar1(p, a, b, c), whittle_ar1(q, a, b, c));
    for _ in 0..30 {
        if lp < lq {
            x1 = q;
            q = p;
            lq = lp;
            p = x1 - g * (x1 - x0);
            lp = whittle_ar1(p, a, b, c);
        } else {
            x0 = p;
            p = q;
            lp = lq;
            q = x0 + g * (x1 - x0);
            lq = whittle_ar1(q, a, b, c);
        }
    }
    let phi = if lp < lq { p } else { q };
    let phi = if best.0 < lp.min(lq) { best.1 } else { phi };
    // Whittle's scale: S_k = Q / (K d_k), Q = (1+φ²)A − 2φB.
    let scale = ((1.0 + phi * phi) * a - 2.0 * phi * b) / used as f64;
    let (mut p_band, mut s_band, mut line, mut in_band_count) = (0.0, 0.0, 0.0f64, 0usize);
    for k in k_lo..=k_hi {
        if in_band(k) {
            let s = scale / (1.0 - 2.0 * phi * cos[k] + phi * phi);
            p_band += power[k];
            s_band += s;
            line = line.max(power[k] / s);
            in_band_count += 1;
        }
    }
    if in_band_count == 0 || s_band <= 0.0 {
        return None;
    }
    let fourier = in_band_count as f64 * n as f64 / lf;
    let dof = (2.0 * fourier / HANN_VARIANCE_INFLATION).max(2.0);
    let band_limit = chi_square_quantile(dof, Z_BAND_CONFIDENCE) / dof;
    let band_ratio = p_band / s_band;
    let line_limit = ((k_hi - k_lo + 1) as f64 / LINE_FALSE_ALARM).ln();
    Some(RedNoise {
        pole: phi,
        band_ratio,
        band_limit,
        dof,
        line_ratio: line,
        line_limit,
        significant: band_ratio >= band_limit || line > line_limit,
    })
}

/// The oscillation gates compared in docs/diagnosis-history.md (issue 15 round 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Gate {
    /// Round 3's: the band's power share ([`MIN_BAND_FRACTION`], [`MIN_BAND_EXCESS`]).
    #[cfg_attr(not(test), allow(dead_code))]
    Share,
    /// The share tests and [`red_noise_test`].
    #[cfg_attr(not(test), allow(dead_code))]
    ShareAndRedNoise,
    /// [`red_noise_test`] instead of the share tests (shipped).
    RedNoise,
}

/// The gate [`detect`] applies (chosen by the declared rule, docs/diagnosis-history.md, round 4).
const SHIPPED_GATE: Gate = Gate::RedNoise;

/// Spectral peaks [`detect`] tests, largest first (Thornhill, Huang & Zhang 2003 test each
/// distinct peak of the spectrum as a candidate oscillation; 3 is ours, fixed a priori).
pub const MAX_PEAKS: usize = 3;

/// Oscillation detection for noisy, irregular, asymmetric and slow records, after Thornhill,
/// Huang & Zhang (2003): the ACF of the detrended control error `x` is band-pass filtered
/// around a spectral peak (periods [`MIN_DETECT_PERIOD`] … N/[`MIN_RECORD_PERIODS`]) and the
/// regularity test (r > 1) run on the filtered ACF. The filtering removes the noise and the
/// harmonics that make the zero crossings of a raw ACF irregular. A peak passes if r > 1, the
/// filtered ACF at one period is at least [`MIN_BAND_ACF`] and the peak is significant against
/// a red-noise background ([`red_noise_test`]; issue 15 round 4: this replaced round 3's share
/// tests [`MIN_BAND_FRACTION`] and [`MIN_BAND_EXCESS`], which the shipped gate no longer
/// applies, so `why_not` is never `buried_in_noise`).
///
/// Multiple oscillations: up to [`MAX_PEAKS`] distinct peaks of the smoothed periodogram are
/// tested, in decreasing order of their smoothed power, each with its own band-pass ACF; the
/// first that passes (the largest-power passing peak, a rule fixed a priori) is the loop's
/// oscillation and `peak_rank` says which it was (0: the dominant peak). A passing peak that is
/// the 2nd or 3rd harmonic of a cycle is replaced by that cycle ([`fundamental_of`], round 5);
/// if that cycle is too slow for the record, the record holds too few periods (as when a slow
/// peak dominates, [`judge`]) and no further peak is tried. If none passes, the result (and
/// `why_not`) is the dominant peak's. On return `acf` holds the band-filtered ACF of the
/// reported peak. `acf` must hold `x.len()` values. No allocation.
pub fn detect(x: &[f64], acf: &mut [f64], corr: &mut Correlator) -> Detection {
    detect_with(x, acf, corr, SHIPPED_GATE, SHIPPED_FUNDAMENTAL)
}

/// [`detect`] with gate `gate`.
fn detect_with(
    x: &[f64],
    acf: &mut [f64],
    corr: &mut Correlator,
    gate: Gate,
    fundamental: bool,
) -> Detection {
    let n = x.len().min(corr.capacity());
    let mut d = Detection {
        peak: None,
        regularity: None,
        oscillating: false,
        why_not: Some(NotOscillating::TooFewPeriods),
        samples_needed: None,
        peak_rank: 0,
        red_noise: None,
    };
    if n < 16 {
        return d;
    }
    let lags = ((n as f64 * ACF_MAX_LAG_FRACTION) as usize).max(2);
    let max_period = n as f64 / MIN_RECORD_PERIODS;
    let mut bins = [0usize; MAX_PEAKS];
    let Some(spec) = corr.spectrum(&x[..n], MIN_DETECT_PERIOD, max_period, BAND, &mut bins) else {
        acf[..lags].iter_mut().for_each(|v| *v = 0.0);
        return d;
    };
    corr.tapered_periodogram(&x[..n]);
    for (rank, &k0) in bins[..spec.peaks].iter().enumerate() {
        let Some(peak) = corr.band_at(&spec, k0, BAND, &mut acf[..lags]) else {
            continue;
        };
        let red = red_noise_test(corr, n, peak.period, BAND, MIN_DETECT_PERIOD, max_period);
        let c = judge(peak, regularity(&acf[..lags], n), red, n, rank, gate);
        if c.oscillating {
            if fundamental {
                let at = Harmonic {
                    spec: &spec,
                    k0,
                    lags,
                    max_period,
                    rank,
                    gate,
                };
                return fundamental_of(&x[..n], acf, corr, at, c);
            }
            return c;
        }
        if rank == 0 {
            d = c;
        }
    }
    if spec.peaks > 1 {
        // Leave the dominant peak's filtered ACF in `acf`, as reported.
        let _ = corr.band_at(&spec, bins[0], BAND, &mut acf[..lags]);
    }
    d
}

/// Whether [`detect`] reads the period of a cycle whose chosen peak is the 2nd or 3rd harmonic
/// of a lower one at the lower one ([`fundamental_of`]; issue 15 round 5, branch `fundamental`).
const SHIPPED_FUNDAMENTAL: bool = true;

/// Sub-harmonic orders [`fundamental_of`] tries, in this order (fixed a priori): a square or
/// triangle wave's strongest harmonic is its 3rd, a sawtooth's its 2nd.
pub const FUNDAMENTAL_ORDERS: [usize; 2] = [2, 3];

/// The chosen peak [`fundamental_of`] looks under.
struct Harmonic<'a> {
    spec: &'a Spectrum,
    k0: usize,
    lags: usize,
    max_period: f64,
    rank: usize,
    gate: Gate,
}

/// Largest unbiased autocorrelation `r(τ)·N/(N−τ)` of the biased normalised ACF `acf` (of `n`
/// samples) at lags within ±[`HARMONIC_TOLERANCE`] of `lag` and at most `n`·(1 −
/// 1/[`MIN_RECORD_PERIODS`]) (a quarter of the record overlaps). `None` if no lag qualifies.
fn unbiased_acf_near(acf: &[f64], n: usize, lag: f64) -> Option<f64> {
    let top = (n as f64 * (1.0 - 1.0 / MIN_RECORD_PERIODS)).floor() as usize;
    let lo = ((lag * (1.0 - HARMONIC_TOLERANCE)).ceil() as usize).max(1);
    let hi = ((lag * (1.0 + HARMONIC_TOLERANCE)).floor() as usize)
        .min(top)
        .min(acf.len().saturating_sub(1));
    (lo <= hi).then(|| {
        (lo..=hi)
            .map(|k| acf[k] * n as f64 / (n - k) as f64)
            .fold(f64::NEG_INFINITY, f64::max)
    })
}

/// The cycle's fundamental under an oscillating detection `c` at period T₀ (Thornhill, Huang &
/// Zhang 2003 treat the harmonics of one oscillation as one oscillation). For m in
/// [`FUNDAMENTAL_ORDERS`], the cycle is read at m·T₀ if the record does not repeat one period
/// T₀ later (the unbiased raw ACF of `x` stays ≤ 0 within ±[`HARMONIC_TOLERANCE`] of T₀: a square
/// wave's is −1/3 at T/3, a sawtooth's −1/2 at T/2, a cycle at T₀ itself near 1) but does repeat
/// m·T₀ later (there it reaches [`MIN_BAND_ACF`]), and the band around m·T₀ passes the same
/// red-noise test ([`red_noise_test`], periods searched up to N). If m·T₀ lies in the searched
/// range (≤ N/[`MIN_RECORD_PERIODS`]) it must also pass the gate itself ([`judge`] on its own
/// band-filtered ACF), and is then the result; if it lies beyond, the record holds too few
/// periods of the cycle: not oscillating, [`NotOscillating::TooFewPeriods`], with the samples
/// [`MIN_RECORD_PERIODS`]·m·T₀ needs. Otherwise `c` stands. On return `acf` holds the
/// band-filtered ACF of the reported peak. No allocation.
fn fundamental_of(
    x: &[f64],
    acf: &mut [f64],
    corr: &mut Correlator,
    at: Harmonic,
    c: Detection,
) -> Detection {
    let n = x.len();
    let Some(t0) = c.regularity.map(|r| r.period) else {
        return c;
    };
    let mut found = None;
    if corr.acf(x, &mut acf[..n]) {
        let repeats_at_t0 = unbiased_acf_near(&acf[..n], n, t0).is_none_or(|r| r > 0.0);
        if !repeats_at_t0 {
            for m in FUNDAMENTAL_ORDERS {
                let tm = m as f64 * t0;
                if !unbiased_acf_near(&acf[..n], n, tm).is_some_and(|r| r >= MIN_BAND_ACF) {
                    continue;
                }
                let red = red_noise_test(corr, n, tm, BAND, MIN_DETECT_PERIOD, n as f64);
                if red.is_some_and(|r| r.significant) {
                    found = Some((tm, red));
                    break;
                }
            }
        }
    }
    let reported = |acf: &mut [f64], corr: &mut Correlator| {
        let _ = corr.band_at(at.spec, at.k0, BAND, &mut acf[..at.lags]);
    };
    let Some((tm, red)) = found else {
        reported(acf, corr);
        return c;
    };
    if tm <= at.max_period {
        let k = (at.k0 as f64 * t0 / tm).round() as usize;
        if k >= 1 {
            if let Some(peak) = corr.band_at(at.spec, k, BAND, &mut acf[..at.lags]) {
                let red_m =
                    red_noise_test(corr, n, peak.period, BAND, MIN_DETECT_PERIOD, at.max_period);
                let reg = regularity(&acf[..at.lags], n);
                let d = judge(peak, reg, red_m, n, at.rank, at.gate);
                if d.oscillating {
                    return d;
                }
            }
        }
        reported(acf, corr);
        return c;
    }
    reported(acf, corr);
    // The harmonic's regularity (its period, r > 1) would describe the wrong cycle.
    Detection {
        oscillating: false,
        why_not: Some(NotOscillating::TooFewPeriods),
        samples_needed: Some(((MIN_RECORD_PERIODS * tm).ceil() as usize).max(n + 1)),
        red_noise: red,
        regularity: None,
        ..c
    }
}

/// The verdict on one spectral peak and its band-filtered ACF's regularity.
fn judge(
    peak: SpectralPeak,
    reg: Option<Regularity>,
    red: Option<RedNoise>,
    n: usize,
    rank: usize,
    gate: Gate,
) -> Detection {
    let share_ok = peak.range_fraction >= MIN_BAND_FRACTION
        && peak.range_fraction >= MIN_BAND_EXCESS * peak.white_fraction;
    let significant = red.is_some_and(|r| r.significant);
    let (excess_ok, significant_ok) = match gate {
        Gate::Share => (share_ok, true),
        Gate::ShareAndRedNoise => (share_ok, significant),
        Gate::RedNoise => (true, significant),
    };
    let regular =
        reg.is_some_and(|r| r.r > REGULARITY_THRESHOLD && r.acf_at_period >= MIN_BAND_ACF);
    let oscillating = excess_ok && significant_ok && regular;
    let mut samples_needed = Some((MIN_RECORD_PERIODS * peak.period).ceil() as usize);
    let why_not = if oscillating {
        None
    } else if reg.is_none() || peak.slow_fraction > peak.band_fraction {
        // The peak may sit at the longest period searched: the record needs more than it holds.
        let slow = peak
            .slow_period
            .filter(|_| peak.slow_fraction > 0.1 * peak.band_fraction)
            .unwrap_or(0.0);
        let need = (MIN_RECORD_PERIODS * peak.period.max(slow)).ceil() as usize;
        samples_needed = Some(need.max(n + 1));
        Some(NotOscillating::TooFewPeriods)
    } else if !excess_ok {
        Some(NotOscillating::BuriedInNoise)
    } else if !significant_ok {
        Some(NotOscillating::RedNoise)
    } else {
        Some(NotOscillating::Irregular)
    };
    Detection {
        peak: Some(peak),
        regularity: reg,
        oscillating,
        why_not,
        samples_needed,
        peak_rank: rank,
        red_noise: red,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    }

    #[test]
    fn sine_is_regular_with_its_period() {
        let x: Vec<f64> = (0..1000)
            .map(|k| (2.0 * PI * k as f64 / 50.0).sin())
            .collect();
        let mut m = OscillationMonitor::new(1000, 1.0, None);
        x.iter().for_each(|&v| m.push(v));
        let s = m.assess();
        let r = s.regularity.unwrap();
        assert!(s.oscillating);
        assert!((r.period - 50.0).abs() < 0.5, "{}", r.period);
        assert!(r.r > 10.0);
    }

    #[test]
    fn white_noise_is_not_regular() {
        let mut seed = 7;
        let mut osc = 0;
        for _ in 0..20 {
            let x: Vec<f64> = (0..1000).map(|_| lcg(&mut seed)).collect();
            let mut m = OscillationMonitor::new(1000, 1.0, None);
            x.iter().for_each(|&v| m.push(v));
            if m.assess().oscillating {
                osc += 1;
            }
        }
        assert!(osc <= 1, "{osc} of 20 noise series called oscillating");
    }

    #[test]
    fn cycles_of_a_noisy_triangle() {
        let mut seed = 3;
        let p = 60.0;
        let x: Vec<f64> = (0..1200)
            .map(|k| {
                let ph = (k as f64 / p).fract();
                let tri = if ph < 0.5 {
                    4.0 * ph - 1.0
                } else {
                    3.0 - 4.0 * ph
                };
                2.0 * tri + 0.2 * lcg(&mut seed)
            })
            .collect();
        let mut s = CycleScratch::new(x.len());
        let c = characterise(&x, p, &mut s).unwrap();
        assert!((c.period.value - p).abs() < 1.0, "{:?}", c.period);
        assert!((c.amplitude.value - 2.0).abs() < 0.15, "{:?}", c.amplitude);
        assert!(c.period.n >= 18);
    }

    fn detect_on(x: &[f64]) -> Detection {
        let mut e = vec![0.0; x.len()];
        detrend_into(x, &mut e);
        let mut acf = vec![0.0; x.len()];
        let mut corr = Correlator::new(x.len());
        detect(&e, &mut acf, &mut corr)
    }

    #[test]
    fn secondary_peak_is_found_under_a_slow_wander() {
        // A level shift (a step at 40 % of the record: aperiodic power at the longest periods
        // searched, the dominant peak) and a regular 40-sample cycle with less power, plus noise.
        let mut seed = 11;
        let x: Vec<f64> = (0..3000)
            .map(|k| {
                let step = if k > 1200 { 8.0 } else { 0.0 };
                step + 0.8 * (2.0 * PI * k as f64 / 40.0).sin() + 0.3 * lcg(&mut seed)
            })
            .collect();
        let d = detect_on(&x);
        assert!(d.oscillating, "{d:?}");
        assert!(d.peak_rank > 0, "{d:?}");
        let p = d.regularity.unwrap().period;
        assert!((p - 40.0).abs() < 2.0, "{p}");
    }

    #[test]
    fn dominant_cycle_is_rank_zero() {
        let x: Vec<f64> = (0..2000)
            .map(|k| (2.0 * PI * k as f64 / 70.0).sin() + 0.2 * (2.0 * PI * k as f64 / 23.0).sin())
            .collect();
        let d = detect_on(&x);
        assert!(d.oscillating && d.peak_rank == 0, "{d:?}");
        assert!((d.regularity.unwrap().period - 70.0).abs() < 1.0, "{d:?}");
    }

    #[test]
    fn white_noise_is_not_oscillating_with_several_peaks_tested() {
        // Testing three peaks must not turn white noise's chance peaks into oscillations; when
        // nothing passes, the report is about the dominant peak. (First-order filtered noise is
        // another matter: docs/diagnosis-history.md, rounds 2 and 4, gives the measured
        // false-positive rates.)
        let mut seed = 5;
        let mut osc = 0;
        for _ in 0..30 {
            let x: Vec<f64> = (0..2000).map(|_| lcg(&mut seed)).collect();
            let d = detect_on(&x);
            if d.oscillating {
                osc += 1;
            } else {
                assert_eq!(d.peak_rank, 0, "{d:?}");
                assert!(d.why_not.is_some());
            }
        }
        assert!(osc <= 1, "{osc} of 30 noise series called oscillating");
    }

    /// Standard normal deviate (Box–Muller on [`lcg`]).
    fn gauss(seed: &mut u64) -> f64 {
        let u1 = (lcg(seed) + 0.5).max(1e-300);
        let u2 = lcg(seed) + 0.5;
        (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
    }

    /// AR(1) noise `x(t) = φ x(t−1) + w(t)`, `n` samples after 1000 of burn-in.
    fn ar1(phi: f64, n: usize, seed: &mut u64) -> Vec<f64> {
        let mut v = 0.0;
        for _ in 0..1000 {
            v = phi * v + gauss(seed);
        }
        (0..n)
            .map(|_| {
                v = phi * v + gauss(seed);
                v
            })
            .collect()
    }

    const GATES: [Gate; 3] = [Gate::Share, Gate::ShareAndRedNoise, Gate::RedNoise];

    fn detect_gate_on(x: &[f64], gate: Gate) -> Detection {
        let mut e = vec![0.0; x.len()];
        detrend_into(x, &mut e);
        let mut acf = vec![0.0; x.len()];
        let mut corr = Correlator::new(x.len());
        detect_with(&e, &mut acf, &mut corr, gate, SHIPPED_FUNDAMENTAL)
    }

    #[test]
    fn wilson_hilferty_matches_tabulated_chi_square_quantiles() {
        // χ²_ν(0.99) from tables: ν = 2: 9.210, 10: 23.209, 40: 63.691, 100: 135.807.
        for (nu, q, tol) in [
            (2.0, 9.210, 0.05),
            (10.0, 23.209, 0.01),
            (40.0, 63.691, 0.005),
            (100.0, 135.807, 0.005),
        ] {
            let w = chi_square_quantile(nu, Z_BAND_CONFIDENCE);
            assert!((w / q - 1.0).abs() < tol, "nu {nu}: {w} vs {q}");
        }
    }

    #[test]
    fn red_noise_pole_is_fitted_outside_the_cycle() {
        // AR(1) noise (φ = 0.9) plus a sine at period 20: the cycle would inflate a lag-1
        // estimate; the Whittle fit outside its band recovers φ, and the line is significant.
        let mut seed = 21;
        let x: Vec<f64> = ar1(0.9, 2000, &mut seed)
            .iter()
            .enumerate()
            .map(|(k, v)| v + 2.0 * (2.0 * PI * k as f64 / 20.0).sin())
            .collect();
        let mut e = vec![0.0; x.len()];
        detrend_into(&x, &mut e);
        let mut corr = Correlator::new(x.len());
        corr.tapered_periodogram(&e);
        let r = red_noise_test(&mut corr, x.len(), 20.0, BAND, MIN_DETECT_PERIOD, 500.0).unwrap();
        assert!((r.pole - 0.9).abs() < 0.05, "{r:?}");
        assert!(r.significant && r.line_ratio > r.line_limit, "{r:?}");
    }

    #[test]
    fn ar1_red_noise_is_rarely_called_oscillating() {
        // 30 series of 2000 samples per pole. Bound from the declared levels, not from a
        // measured count: each of up to MAX_PEAKS = 3 peaks passes the red-noise test by chance
        // with probability ≤ 0.01 (band) + 0.01 (line), so a record with ≤ 0.06; at most 5 of
        // 30 is exceeded with probability P(Bin(30, 0.06) > 5) = 0.008.
        for phi in [0.8, 0.9, 0.95, 0.98] {
            let mut seed = 1000 + (phi * 100.0) as u64;
            let mut osc = [0usize; 3];
            for _ in 0..30 {
                let x = ar1(phi, 2000, &mut seed);
                for (g, o) in GATES.iter().zip(osc.iter_mut()) {
                    if detect_gate_on(&x, *g).oscillating {
                        *o += 1;
                    }
                }
            }
            eprintln!(
                "AR(1) pole {phi}: oscillating of 30, gates share / both / red noise: {osc:?}"
            );
            assert!(osc[1] <= 5 && osc[2] <= 5, "pole {phi}: {osc:?}");
        }
    }

    #[test]
    fn periodic_waves_under_white_noise_are_detected() {
        // Sine, square and sawtooth of amplitude 1 and period 50 under white Gaussian noise of
        // σ = 1, 2000 samples, 5 records each: every one is detected, with its period.
        type Wave = fn(f64) -> f64;
        let waves: [(&str, Wave); 3] = [
            ("sine", |ph| (2.0 * PI * ph).sin()),
            ("square", |ph| if ph < 0.5 { 1.0 } else { -1.0 }),
            ("sawtooth", |ph| 2.0 * ph - 1.0),
        ];
        for (name, wave) in waves {
            let mut seed = 77;
            for _ in 0..5 {
                let x: Vec<f64> = (0..2000)
                    .map(|k| wave((k as f64 / 50.0).fract()) + gauss(&mut seed))
                    .collect();
                for g in GATES {
                    let d = detect_gate_on(&x, g);
                    assert!(d.oscillating, "{name} {g:?}: {d:?}");
                    let p = d.regularity.unwrap().period;
                    assert!((p - 50.0).abs() < 2.5, "{name} {g:?}: period {p}");
                }
            }
        }
    }

    #[test]
    fn clear_line_under_heavy_noise_is_significant() {
        // A sine of amplitude 1 (period 50) under white noise of σ = 4 over 2000 samples holds
        // under 15 % of the searched power (main's share test fails it), but its spectral line
        // stands far above the background: the line test passes.
        let mut seed = 9;
        let mut sig = 0;
        for _ in 0..5 {
            let x: Vec<f64> = (0..2000)
                .map(|k| (2.0 * PI * k as f64 / 50.0).sin() + 4.0 * gauss(&mut seed))
                .collect();
            let mut e = vec![0.0; x.len()];
            detrend_into(&x, &mut e);
            let mut corr = Correlator::new(x.len());
            corr.tapered_periodogram(&e);
            let r = red_noise_test(&mut corr, x.len(), 50.0, BAND, MIN_DETECT_PERIOD, 500.0);
            if r.is_some_and(|r| r.significant) {
                sig += 1;
            }
            // Main's share test fails it; the shipped gate finds it.
            assert_eq!(
                detect_gate_on(&x, Gate::Share).why_not,
                Some(NotOscillating::BuriedInNoise)
            );
            assert!(detect_on(&x).oscillating);
        }
        assert_eq!(sig, 5);
    }

    #[test]
    fn hagglund_counts_large_half_cycles_only() {
        // Sine of amplitude 2 and period 40 s at h = 1: IAE per half cycle = 2·2/(2π/40) ≈ 25.5.
        let cfg = HagglundConfig {
            iae_limit: 20.0,
            supervision_time: 400.0,
            alarm_rate: 10.0,
        };
        let mut big = Hagglund::new(cfg, 1.0);
        let mut small = Hagglund::new(cfg, 1.0);
        for k in 0..2000 {
            let s = (2.0 * PI * (k as f64 + 0.5) / 40.0).sin();
            big.push(2.0 * s);
            small.push(1.0 * s);
        }
        assert!(big.status().alarm, "{:?}", big.status());
        assert!(big.status().loads >= 95);
        assert_eq!(small.status().loads, 0);
        assert!(!small.status().alarm);
    }

    /// One case of the period-read check set (issue 15 round 5, branch `fundamental`).
    #[derive(Debug, Clone, Copy)]
    struct PeriodCase {
        shape: &'static str,
        period: f64,
        window: usize,
        noise: f64,
        seed: u64,
    }

    /// The error signal (SP − PV, amplitude 1) of a cycle of shape `shape` at phase `u` ∈ [0, 1).
    fn cycle_shape(shape: &str, u: f64) -> f64 {
        match shape {
            "square" => {
                if u < 0.5 {
                    1.0
                } else {
                    -1.0
                }
            }
            "triangle" => {
                if u < 0.5 {
                    4.0 * u - 1.0
                } else {
                    3.0 - 4.0 * u
                }
            }
            // A sticky valve's OP: a slow ramp while the valve sticks, a fast return at the slip.
            "sawtooth" => 2.0 * u - 1.0,
            // The control error of a first-order closed loop (time constant τ_cl = T/10 or T/20)
            // rejecting a square load at the process output: each half period it jumps to ±1 and
            // decays as exp(−t/τ_cl) (round 5d; peak 1, periodic steady state).
            "pulses_t10" | "pulses_t20" => {
                let periods_per_tau = if shape == "pulses_t10" { 10.0 } else { 20.0 };
                let (v, sign) = if u < 0.5 { (u, 1.0) } else { (u - 0.5, -1.0) };
                sign * (-v * periods_per_tau).exp()
            }
            // A sticky self-regulating loop's PV: the valve jumps every half cycle and PV follows
            // through a first-order lag of a tenth of the period (periodic steady state).
            _ => {
                let half_lag: f64 = 5.0; // (T/2)/τ with τ = T/10
                let a = (1.0 - (-half_lag).exp()) / (1.0 + (-half_lag).exp());
                let (v, sign) = if u < 0.5 { (u, 1.0) } else { (u - 0.5, -1.0) };
                sign * (1.0 - (1.0 + a) * (-v * 10.0).exp())
            }
        }
    }

    /// Round 5's shapes: square, triangle, sawtooth OP, lagged-square PV.
    const PERIOD_SHAPES: [&str; 4] = ["square", "triangle", "sawtooth", "stick_slip"];

    /// Round 5d's extension (declared before it was first run): round 5's shapes and the
    /// decaying pulses of a first-order loop rejecting a square load, τ_cl = T/10 and T/20.
    const PERIOD_SHAPES_EXTENDED: [&str; 6] = [
        "square",
        "triangle",
        "sawtooth",
        "stick_slip",
        "pulses_t10",
        "pulses_t20",
    ];

    /// The check set, declared before it was first run: `shapes` (round 5: 4 shapes, square,
    /// triangle, sawtooth OP, lagged-square PV) × periods 200, 400, 600, 1000 s at h = 1 s ×
    /// white Gaussian noise σ = 0.2 and 0.5 (of an amplitude of 1) × windows of 1000 and 2048
    /// samples × 3 records (random start phase and noise) = 48 cases per shape (round 5: 192;
    /// round 5d's extension keeps those 192 unchanged, seeds included, and adds 96).
    fn period_check_set(shapes: &[&'static str]) -> Vec<PeriodCase> {
        let mut v = Vec::new();
        let mut seed = 1;
        for &shape in shapes {
            for period in [200.0, 400.0, 600.0, 1000.0] {
                for window in [1000, 2048] {
                    for noise in [0.2, 0.5] {
                        for _ in 0..3 {
                            seed += 1;
                            v.push(PeriodCase {
                                shape,
                                period,
                                window,
                                noise,
                                seed,
                            });
                        }
                    }
                }
            }
        }
        v
    }

    fn period_case_record(c: &PeriodCase) -> Vec<f64> {
        let mut seed = c.seed * 7919;
        let phase = lcg(&mut seed) + 0.5;
        (0..c.window)
            .map(|k| {
                let u = (k as f64 / c.period + phase).fract();
                cycle_shape(c.shape, u) + c.noise * gauss(&mut seed)
            })
            .collect()
    }

    /// How a case is counted (fixed before the first run): a window holding at least
    /// [`MIN_RECORD_PERIODS`] periods (the gate cannot read a longer period, N/4 is the longest
    /// it searches) is right iff it is called oscillating with a period within ±15 %; a shorter
    /// window is right iff it is called not oscillating for too few periods. The second value
    /// says whether a too-short window asked for at least 0.85·4·T samples (reported only).
    fn period_read_is_right(c: &PeriodCase, d: &Detection) -> (bool, bool) {
        if c.window as f64 >= MIN_RECORD_PERIODS * c.period {
            let ok = d.oscillating
                && d.regularity
                    .is_some_and(|r| (r.period / c.period - 1.0).abs() <= 0.15);
            (ok, false)
        } else {
            let ok = !d.oscillating && d.why_not == Some(NotOscillating::TooFewPeriods);
            let asks = d
                .samples_needed
                .is_some_and(|s| s as f64 >= 0.85 * MIN_RECORD_PERIODS * c.period);
            (ok, ok && asks)
        }
    }

    /// Runs `detector` on the check set: per-case rightness, printed per group.
    fn run_period_check_set(
        name: &str,
        shapes: &[&'static str],
        detector: fn(&[f64]) -> Detection,
    ) -> Vec<bool> {
        let cases = period_check_set(shapes);
        let mut right = Vec::with_capacity(cases.len());
        let mut asks = 0;
        for group in cases.chunks(3) {
            let mut line = String::new();
            let mut g = 0;
            for c in group {
                let d = detector(&period_case_record(c));
                let (ok, a) = period_read_is_right(c, &d);
                g += ok as usize;
                asks += a as usize;
                right.push(ok);
                line.push_str(&format!(
                    " [{} T {:.0} {:?}]",
                    if d.oscillating { "osc" } else { "not" },
                    d.regularity.map_or(f64::NAN, |r| r.period),
                    d.why_not.map(|w| w.name()),
                ));
            }
            let c = group[0];
            eprintln!(
                "{name}: {:10} T {:4} N {:4} sigma {}: {g}/3{line}",
                c.shape, c.period, c.window, c.noise
            );
        }
        let total = right.iter().filter(|&&r| r).count();
        eprintln!(
            "{name}: period read right in {total} of {} cases; too-short windows asking for >= 0.85*4T samples: {asks}",
            right.len()
        );
        right
    }

    fn detect_main_on(x: &[f64]) -> Detection {
        let mut e = vec![0.0; x.len()];
        detrend_into(x, &mut e);
        let mut acf = vec![0.0; x.len()];
        let mut corr = Correlator::new(x.len());
        detect_with(&e, &mut acf, &mut corr, SHIPPED_GATE, false)
    }

    #[test]
    fn period_check_set_fundamental_beats_main() {
        // Round 5's rule (a): more cases right than main's gate, none main reads right wrong.
        let main = run_period_check_set("main", &PERIOD_SHAPES, detect_main_on);
        let new = run_period_check_set("fundamental", &PERIOD_SHAPES, detect_on);
        let count = |v: &[bool]| v.iter().filter(|&&r| r).count();
        let turned: Vec<usize> = (0..main.len()).filter(|&i| main[i] && !new[i]).collect();
        eprintln!(
            "check set: main {} / fundamental {} of {}; turned wrong: {turned:?}",
            count(&main),
            count(&new),
            main.len()
        );
        assert!(count(&new) > count(&main) && turned.is_empty());
    }

    #[test]
    fn period_check_set_main_gate() {
        // Main's gate (5b9f383) read 188 of the 192 right when the set was first run; the
        // floor pins that measurement (docs/diagnosis-history.md, round 5, branch `fundamental`).
        let right = run_period_check_set("main", &PERIOD_SHAPES, detect_main_on);
        let total = right.iter().filter(|&&r| r).count();
        assert!(total >= 188, "{total} of {}", right.len());
    }

    #[test]
    fn period_check_set_extended_shipped_gate() {
        // Round 5d: the shipped gate (main 7456607, `fundamental` merged) read 255 of the 288
        // right when the extended set was first run, before the gate was changed (191 of
        // round 5's 192, 64 of the 96 pulse cases); the floor pins that measurement.
        let right = run_period_check_set("shipped", &PERIOD_SHAPES_EXTENDED, detect_on);
        let total = right.iter().filter(|&&r| r).count();
        assert!(total >= 255, "{total} of {}", right.len());
    }

    // ---- review5 (review of branch `fundamental`) ----

    /// A square cycle of `period` samples, phase `phase`, plus white noise `sigma`.
    fn review_square(n: usize, period: f64, phase: f64, sigma: f64, seed: u64) -> Vec<f64> {
        let mut s = seed;
        (0..n)
            .map(|k| {
                cycle_shape("square", (k as f64 / period + phase).fract()) + sigma * gauss(&mut s)
            })
            .collect()
    }

    #[test]
    fn review5_short_records_and_edge_periods_do_not_panic() {
        // Lengths around the FFT plan sizes, periods whose harmonics sit near N/4 and
        // fundamentals near 3N/4 and N; also a correlator shorter than the record.
        for n in [
            16, 17, 31, 63, 64, 65, 100, 127, 128, 129, 255, 256, 257, 1000, 1023, 1025,
        ] {
            for frac in [0.2, 0.25, 0.26, 0.5, 0.74, 0.75, 0.76, 0.9, 1.0] {
                for shape in ["square", "sawtooth", "triangle"] {
                    let period = frac * n as f64;
                    let x: Vec<f64> = (0..n)
                        .map(|k| cycle_shape(shape, (k as f64 / period + 0.1).fract()))
                        .collect();
                    let d = detect_on(&x);
                    if d.why_not == Some(NotOscillating::TooFewPeriods) {
                        let s = d.samples_needed.unwrap_or(0);
                        assert!(s > n, "{shape} n {n} T {period}: needs {s}");
                    }
                    let mut e = vec![0.0; n];
                    detrend_into(&x, &mut e);
                    let mut acf = vec![0.0; n];
                    let mut corr = Correlator::new((n / 2).max(1));
                    let _ = detect(&e, &mut acf, &mut corr);
                }
            }
        }
        for bad in [f64::NAN, f64::INFINITY, 1e200] {
            let mut x = review_square(1024, 100.0, 0.0, 0.1, 3);
            x[500] = bad;
            let d = detect_on(&x);
            assert!(bad.is_finite() || !d.oscillating, "{bad}: {d:?}");
        }
    }
}
