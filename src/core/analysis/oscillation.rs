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
    detrend_into, smooth_into, std_dev, zero_crossings, Correlator, Ring, SpectralPeak,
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
}

impl CycleScratch {
    /// Buffers for series of up to `capacity` samples.
    pub fn new(capacity: usize) -> CycleScratch {
        CycleScratch {
            smooth: vec![0.0; capacity.max(1)],
            light: vec![0.0; capacity.max(1)],
            zc: vec![0.0; capacity / 2 + 2],
            up: vec![false; capacity / 2 + 2],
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
/// The pass band must hold at least this multiple of the share white noise would have in it.
pub const MIN_BAND_EXCESS: f64 = 4.0;
/// ... and at least this share of the control error's power at the searched periods (slow
/// drift beyond N/[`MIN_RECORD_PERIODS`] excluded; ours; below it the cycle is buried in noise).
pub const MIN_BAND_FRACTION: f64 = 0.15;

/// Why [`detect`] judged a record not oscillating.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NotOscillating {
    /// The dominant period is too long for the record (fewer than [`MIN_RECORD_PERIODS`]
    /// periods), or the signal has no spectral peak in the searched range.
    TooFewPeriods,
    /// The band-filtered ACF's zero crossings are irregular (r ≤ 1) or it has decayed by one
    /// period (below [`MIN_BAND_ACF`]).
    Irregular,
    /// The pass band around the peak holds too little of the power (noise or drift dominate).
    BuriedInNoise,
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
    /// too slow, the slow) peak.
    pub samples_needed: Option<usize>,
    /// Which spectral peak the result is about, by decreasing smoothed power (0: the dominant
    /// one; see [`detect`]).
    pub peak_rank: usize,
}

/// Spectral peaks [`detect`] tests, largest first (Thornhill, Huang & Zhang 2003 test each
/// distinct peak of the spectrum as a candidate oscillation; 3 is ours, fixed a priori).
pub const MAX_PEAKS: usize = 3;

/// Oscillation detection for noisy, irregular, asymmetric and slow records, after Thornhill,
/// Huang & Zhang (2003): the ACF of the detrended control error `x` is band-pass filtered
/// around a spectral peak (periods [`MIN_DETECT_PERIOD`] … N/[`MIN_RECORD_PERIODS`]) and the
/// regularity test (r > 1) run on the filtered ACF. The filtering removes the noise and the
/// harmonics that make the zero crossings of a raw ACF irregular. A peak passes if r > 1, the
/// filtered ACF at one period is at least [`MIN_BAND_ACF`] and the band holds at least
/// [`MIN_BAND_FRACTION`] of the power and [`MIN_BAND_EXCESS`] times white noise's share.
///
/// Multiple oscillations: up to [`MAX_PEAKS`] distinct peaks of the smoothed periodogram are
/// tested, in decreasing order of their smoothed power, each with its own band-pass ACF; the
/// first that passes (the largest-power passing peak, a rule fixed a priori) is the loop's
/// oscillation and `peak_rank` says which it was (0: the dominant peak). If none passes, the
/// result (and `why_not`) is the dominant peak's. On return `acf` holds the band-filtered ACF of
/// the reported peak. `acf` must hold `x.len()` values. No allocation.
pub fn detect(x: &[f64], acf: &mut [f64], corr: &mut Correlator) -> Detection {
    let n = x.len().min(corr.capacity());
    let mut d = Detection {
        peak: None,
        regularity: None,
        oscillating: false,
        why_not: Some(NotOscillating::TooFewPeriods),
        samples_needed: None,
        peak_rank: 0,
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
    for (rank, &k0) in bins[..spec.peaks].iter().enumerate() {
        let Some(peak) = corr.band_at(&spec, k0, BAND, &mut acf[..lags]) else {
            continue;
        };
        let c = judge(peak, regularity(&acf[..lags], n), n, rank);
        if c.oscillating {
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

/// The verdict on one spectral peak and its band-filtered ACF's regularity.
fn judge(peak: SpectralPeak, reg: Option<Regularity>, n: usize, rank: usize) -> Detection {
    let excess_ok = peak.range_fraction >= MIN_BAND_FRACTION
        && peak.range_fraction >= MIN_BAND_EXCESS * peak.white_fraction;
    let regular =
        reg.is_some_and(|r| r.r > REGULARITY_THRESHOLD && r.acf_at_period >= MIN_BAND_ACF);
    let oscillating = excess_ok && regular;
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
        // another matter: docs/diagnosis.md gives the measured false-positive rates.)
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
}
