//! Stiction test for integrating loops after Horch (2000), *Condition Monitoring of Control Loops*,
//! PhD thesis, KTH Stockholm, and Horch & Isaksson's detection method for integrating processes.
//!
//! In an integrating loop (level control) with a sticky valve, the stem moves in jumps, so the
//! slope of PV is piecewise constant and the second derivative of PV is a train of isolated spikes
//! on top of noise: its distribution is bell-shaped with heavy tails. In a linear oscillation PV is
//! close to a sine and so is its second derivative, whose distribution is two-humped ("camel").
//! The second difference of PV, smoothed twice by a centred average about T/10 wide, is standardised and fitted by a Gaussian and by the best
//! symmetric two-Gaussian mixture `½N(−μ, 1−μ²) + ½N(μ, 1−μ²)` (same variance); the gain in mean
//! log-likelihood per sample of the camel over the Gaussian decides.
//!
//! The thresholds are ours, fixed on simulated loops before any real data was run (see
//! docs/diagnosis.md): a gain below [`GAUSSIAN_GAIN`] reads as Gaussian (stiction), above
//! [`CAMEL_GAIN`] as camel (no stiction), undetermined in between.

use crate::analysis::signal::{smooth_into, std_dev};
use serde::Serialize;

/// Log-likelihood gain per sample below which the distribution reads as Gaussian (stiction).
pub const GAUSSIAN_GAIN: f64 = 0.01;
/// Log-likelihood gain per sample above which the distribution reads as camel (no stiction).
pub const CAMEL_GAIN: f64 = 0.05;
/// The test is only meaningful if the filtered second difference is at least this many times
/// larger (in standard deviation) than measurement noise alone would make it; otherwise it is
/// noise, which is Gaussian whatever the valve does.
pub const NOISE_FACTOR: f64 = 2.0;

/// Result of the second-difference distribution test.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SecondDifference {
    /// Mean log-likelihood gain per sample of the camel fit over the Gaussian fit (≥ 0).
    pub camel_gain: f64,
    /// Hump position μ of the best camel fit (standardised units; 0 = Gaussian).
    pub camel_offset: f64,
    /// Excess kurtosis of the standardised second difference (−1.5 for a sine, 0 for Gaussian).
    pub excess_kurtosis: f64,
    /// Standard deviation of the filtered second difference over what PV's noise alone would give
    /// (PV noise estimated as the residual of a 3-sample average); below [`NOISE_FACTOR`] the test
    /// abstains.
    pub signal_to_noise: f64,
}

/// The test on zero-mean `pv` with oscillation period `period` samples; `a` and `b` are scratch
/// of at least `pv.len()` samples. `None` for fewer than 16 samples or a constant signal.
pub fn second_difference(
    pv: &[f64],
    period: f64,
    a: &mut [f64],
    b: &mut [f64],
) -> Option<SecondDifference> {
    let n = pv.len().min(a.len()).min(b.len());
    if n < 16 {
        return None;
    }
    let half = ((period / 20.0).round() as usize).max(1);
    // Gain of the filter (smooth twice, second difference) for white noise: run it on an impulse.
    let klen = (4 * half + 5).min(n);
    a[..klen].iter_mut().for_each(|v| *v = 0.0);
    a[klen / 2] = 1.0;
    smooth_into(&a[..klen], half, b);
    smooth_into(&b[..klen], half, a);
    let knorm = (1..klen - 1)
        .map(|t| (a[t + 1] - 2.0 * a[t] + a[t - 1]).powi(2))
        .sum::<f64>()
        .sqrt();
    // PV noise: the residual of a light smoothing (3 samples wide), corrected for the share of
    // white noise the average keeps (1/3).
    smooth_into(&pv[..n], 1, a);
    let resid = (0..n).map(|t| (pv[t] - a[t]).powi(2)).sum::<f64>() / n as f64;
    let noise_floor = (resid / (1.0 - 1.0 / 3.0)).sqrt() * knorm;
    smooth_into(&pv[..n], half, a);
    smooth_into(&a[..n], half, b);
    // Second difference, skipping the ends where the smoothing window shrinks.
    let edge = 2 * half + 1;
    if n <= 2 * edge + 8 {
        return None;
    }
    let mut m = 0;
    for t in edge..n - edge {
        a[m] = b[t + 1] - 2.0 * b[t] + b[t - 1];
        m += 1;
    }
    let d = &mut a[..m];
    let mean = d.iter().sum::<f64>() / m as f64;
    let sd = std_dev(d);
    let signal_to_noise = if noise_floor > 0.0 {
        sd / noise_floor
    } else {
        f64::MAX
    };
    if sd <= 0.0 || !sd.is_finite() {
        return None;
    }
    for v in d.iter_mut() {
        *v = (*v - mean) / sd;
    }
    let m4 = d.iter().map(|v| v.powi(4)).sum::<f64>() / m as f64;
    let ll_gauss = -0.5 * (2.0 * std::f64::consts::PI).ln() - 0.5;
    let (best, best_mu) = camel_fit(d, ll_gauss);
    Some(SecondDifference {
        camel_gain: best - ll_gauss,
        camel_offset: best_mu,
        excess_kurtosis: m4 - 3.0,
        signal_to_noise: signal_to_noise.min(1e6),
    })
}

/// Steps of the camel fit's grid: μ = i·[`MU_STEP`] for i = 1 … `MU_STEPS − 1`.
const MU_STEPS: usize = 200;
/// Spacing of the camel fit's grid of hump positions μ.
const MU_STEP: f64 = 0.005;
/// Every `COARSE`-th grid point is scored first; the grid points within `COARSE` steps of the best
/// of them are then scored too.
const COARSE: usize = 8;
/// Points of the coarse grid: 1, 1 + [`COARSE`], … below `MU_STEPS − 1`, and `MU_STEPS − 1`.
const COARSE_POINTS: usize = (MU_STEPS - 2) / COARSE + 2;
/// Grid points scored in one pass over the series (independent sums, which the CPU overlaps).
const LANES: usize = 4;

/// Mean log-likelihoods of the symmetric two-Gaussian mixture `½N(−μ, s²) + ½N(μ, s²)`,
/// `s² = 1 − μ²`, for the `K` hump positions `mus`, over the absolute values `ax` of a standardised
/// series whose mean square is `q` and mean absolute value `a`. With `u = (x − μ)²`,
/// `v = (x + μ)²`: `min(u, v) = (|x| − μ)²` and `|u − v| = 4|x|μ`, so
/// `log(½e^{−u/2s²} + ½e^{−v/2s²}) = −(|x| − μ)²/2s² + log(½ + ½e^{−2|x|μ/s²})`, whose first term
/// only needs `q` and `a`. One pass over `ax` scores all `K` positions; each position's sum runs
/// over the samples in their order, as `Iterator::sum` does, so its value does not depend on `K`.
#[inline(always)]
fn camel_log_likelihoods<const K: usize>(ax: &[f64], q: f64, a: f64, mus: [f64; K]) -> [f64; K] {
    let c = mus.map(|mu| 2.0 * mu / (1.0 - mu * mu));
    let t = mix_table();
    // `Iterator::sum` of f64 starts from −0.0. A plain loop (not `Iterator::fold`, which the
    // AVX2 build of this function would call rather than inline): the sums stay in registers.
    let mut mix = [-0.0; K];
    for &x in ax {
        for k in 0..K {
            mix[k] += t.at(c[k] * x);
        }
    }
    let mut ll = [0.0; K];
    for k in 0..K {
        let mu = mus[k];
        let s2 = 1.0 - mu * mu;
        let norm = -0.5 * (2.0 * std::f64::consts::PI * s2).ln();
        ll[k] = norm - (q - 2.0 * mu * a + mu * mu) / (2.0 * s2) + mix[k] / ax.len() as f64;
    }
    ll
}

/// Knots of [`MixTable`] per unit of y.
const MIX_KNOTS_PER_UNIT: f64 = 256.0;
/// Largest y tabulated: beyond it `g(y) = log ½` to double precision (e^{−40} ≈ 4·10⁻¹⁸).
const MIX_Y_MAX: f64 = 40.0;
/// Knots of [`MixTable`].
const MIX_KNOTS: usize = (MIX_Y_MAX * MIX_KNOTS_PER_UNIT) as usize + 1;

/// `g(y) = log(½ + ½e^{−y})`, y ≥ 0, and its slope `g′(y) = −1/(1 + e^{y})` at knots 1/256
/// apart, for cubic Hermite interpolation (error below 10⁻¹³: |g⁗| ≤ 1/8, step⁴/384·|g⁗| ≈
/// 8·10⁻¹⁴, small beside the likelihood differences of neighbouring grid points, ≈ μ⁴ ≥ 6·10⁻¹⁰
/// near μ = 0; with knots 1/64 apart, loops without a camel got μ = 0.005 instead of 0). It
/// replaces one `exp` and one `log` per sample and grid point of the camel fit.
struct MixTable {
    /// (g, g′·h) per knot, h = 1/256 the knot spacing (an exact scaling).
    knots: Box<[[f64; 2]; MIX_KNOTS]>,
}

impl MixTable {
    /// Without a branch on y (which mispredicts when the hump is far out): beyond the table,
    /// u = 10 240 gives the last interval at t = 1, whose Hermite weights are exactly 0, 0, 1, 0,
    /// so the last knot's value exactly. Below it the knot is `u` truncated, as `u as usize` gave
    /// (also for u < 0 and NaN), by a cheaper conversion.
    #[inline]
    fn at(&self, y: f64) -> f64 {
        let last = (MIX_KNOTS - 1) as f64;
        let u = y * MIX_KNOTS_PER_UNIT;
        let u = if u >= last { last } else { u };
        let k = (u as i32).clamp(0, MIX_KNOTS as i32 - 2);
        let t = u - k as f64;
        let i = k as usize;
        let ([p0, m0], [p1, m1]) = (self.knots[i], self.knots[i + 1]);
        let t2 = t * t;
        let t3 = t2 * t;
        (2.0 * t3 - 3.0 * t2 + 1.0) * p0
            + (t3 - 2.0 * t2 + t) * m0
            + (-2.0 * t3 + 3.0 * t2) * p1
            + (t3 - t2) * m1
    }
}

/// The table (164 kB), built on first use. [`crate::diagnosis::Workspace::new`] builds it, so
/// that an assessment in the daemon's tick never allocates.
fn mix_table() -> &'static MixTable {
    static TABLE: std::sync::OnceLock<MixTable> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let h = 1.0 / MIX_KNOTS_PER_UNIT;
        let mut knots: Vec<[f64; 2]> = (0..MIX_KNOTS)
            .map(|i| {
                let y = i as f64 / MIX_KNOTS_PER_UNIT;
                [(0.5 + 0.5 * (-y).exp()).ln(), -1.0 / (1.0 + y.exp()) * h]
            })
            .collect();
        knots[MIX_KNOTS - 1][0] = 0.5f64.ln();
        let knots = knots
            .into_boxed_slice()
            .try_into()
            .expect("MIX_KNOTS knots");
        MixTable { knots }
    })
}

/// Builds the camel fit's table now (at configuration time) rather than in the first fit.
pub fn prepare() {
    mix_table();
}

/// Best camel fit of the standardised series `d` (overwritten with its absolute values) on the
/// grid μ = 0.005 … 0.995: (mean log-likelihood, μ), or (`ll_gauss`, 0) if no μ beats the
/// Gaussian. The likelihood is a mean over the whole record, smooth in μ: the grid is scored
/// coarse to fine (every [`COARSE`]-th point, then the points around the best: 40 of 199), which
/// gave the same maximum as scoring every point on the 10 000 corpus loops and the real data
/// (docs/diagnosis-history.md, round 1, "Cost").
fn camel_fit(d: &mut [f64], ll_gauss: f64) -> (f64, f64) {
    let m = d.len() as f64;
    let q = d.iter().map(|v| v * v).sum::<f64>() / m;
    d.iter_mut().for_each(|v| *v = v.abs());
    let a = d.iter().sum::<f64>() / m;
    // Coarse grid: i = 1, 1 + COARSE, …, then MU_STEPS − 1.
    let mut coarse = [0usize; COARSE_POINTS];
    for (j, c) in coarse.iter_mut().enumerate() {
        *c = (1 + j * COARSE).min(MU_STEPS - 1);
    }
    let mut ll_coarse = [0.0; COARSE_POINTS];
    camel_points(d, q, a, &coarse, &mut ll_coarse);
    let (mut best_i, mut best_c) = (0usize, f64::NEG_INFINITY);
    for (&i, &l) in coarse.iter().zip(&ll_coarse) {
        if l > best_c {
            best_c = l;
            best_i = i;
        }
    }
    let lo = best_i.saturating_sub(COARSE).max(1);
    let hi = (best_i + COARSE).min(MU_STEPS - 1);
    // Fine grid: lo..=hi but best_i (scored already; at most 2·COARSE points), then compared in
    // grid order.
    let mut fine = [0usize; 2 * COARSE];
    let mut nf = 0;
    for i in (lo..=hi).filter(|&i| i != best_i) {
        fine[nf] = i;
        nf += 1;
    }
    let mut ll_fine = [0.0; 2 * COARSE];
    camel_points(d, q, a, &fine[..nf], &mut ll_fine[..nf]);
    let (mut best, mut best_mu) = (ll_gauss, 0.0);
    let mut f = 0;
    for i in lo..=hi {
        let l = if i == best_i {
            best_c
        } else {
            f += 1;
            ll_fine[f - 1]
        };
        if l > best {
            best = l;
            best_mu = i as f64 * MU_STEP;
        }
    }
    (best, best_mu)
}

/// [`camel_log_likelihoods`] at the grid points `idx` into `ll`: [`LANES`] points per pass, the
/// rest two and one at a time (no pass scores a point twice).
fn camel_points(d: &[f64], q: f64, a: f64, idx: &[usize], ll: &mut [f64]) {
    let mut c0 = 0;
    while idx.len() - c0 >= LANES {
        ll[c0..c0 + LANES].copy_from_slice(&camel_lanes_wide(d, q, a, &idx[c0..]));
        c0 += LANES;
    }
    if idx.len() - c0 >= 2 {
        ll[c0..c0 + 2].copy_from_slice(&camel_lanes::<2>(d, q, a, &idx[c0..]));
        c0 += 2;
    }
    if idx.len() > c0 {
        ll[c0] = camel_lanes::<1>(d, q, a, &idx[c0..])[0];
    }
}

/// [`camel_lanes`] of [`LANES`] points, in 256-bit vectors where the CPU has AVX2: the same IEEE
/// operations in the same order for each point (Rust never fuses a multiply and an add, whatever
/// the target features), so the same values, four lanes to a vector instead of two.
fn camel_lanes_wide(d: &[f64], q: f64, a: f64, idx: &[usize]) -> [f64; LANES] {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        return unsafe { camel_lanes_avx2(d, q, a, idx) };
    }
    camel_lanes::<LANES>(d, q, a, idx)
}

/// [`camel_lanes`] of [`LANES`] points compiled for AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn camel_lanes_avx2(d: &[f64], q: f64, a: f64, idx: &[usize]) -> [f64; LANES] {
    camel_lanes::<LANES>(d, q, a, idx)
}

/// [`camel_log_likelihoods`] at the first `K` grid points of `idx`.
#[inline(always)]
fn camel_lanes<const K: usize>(d: &[f64], q: f64, a: f64, idx: &[usize]) -> [f64; K] {
    let mut mus = [0.0; K];
    for (mu, &i) in mus.iter_mut().zip(idx) {
        *mu = i as f64 * MU_STEP;
    }
    camel_log_likelihoods(d, q, a, mus)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// The exact fit: every grid point, `exp` and `log` per sample (the formula as first written).
    fn full_grid(d: &[f64], ll_gauss: f64) -> (f64, f64) {
        let m = d.len() as f64;
        let (mut best, mut best_mu) = (ll_gauss, 0.0);
        for i in 1..MU_STEPS {
            let mu = i as f64 * MU_STEP;
            let s2 = 1.0 - mu * mu;
            let norm = -0.5 * (2.0 * PI * s2).ln();
            let ll = d
                .iter()
                .map(|&x| {
                    let (u, v) = ((x - mu) * (x - mu), (x + mu) * (x + mu));
                    let lo = u.min(v);
                    norm - lo / (2.0 * s2)
                        + (0.5 + 0.5 * (-(u.max(v) - lo) / (2.0 * s2)).exp()).ln()
                })
                .sum::<f64>()
                / m;
            if ll > best {
                best = ll;
                best_mu = mu;
            }
        }
        (best, best_mu)
    }

    /// The fit as it was before it scored [`LANES`] grid points per pass: one pass per point.
    fn one_point_per_pass(d: &mut [f64], ll_gauss: f64) -> (f64, f64) {
        let m = d.len() as f64;
        let q = d.iter().map(|v| v * v).sum::<f64>() / m;
        d.iter_mut().for_each(|v| *v = v.abs());
        let a = d.iter().sum::<f64>() / m;
        // The table of (g, g′) and its interpolation as they were.
        let mut knots: Vec<[f64; 2]> = (0..MIX_KNOTS)
            .map(|i| {
                let y = i as f64 / MIX_KNOTS_PER_UNIT;
                [(0.5 + 0.5 * (-y).exp()).ln(), -1.0 / (1.0 + y.exp())]
            })
            .collect();
        knots[MIX_KNOTS - 1][0] = 0.5f64.ln();
        let at = |y: f64| {
            let u = y * MIX_KNOTS_PER_UNIT;
            if u >= (MIX_KNOTS - 1) as f64 {
                return knots[MIX_KNOTS - 1][0];
            }
            let i = u as usize;
            let t = u - i as f64;
            let h = 1.0 / MIX_KNOTS_PER_UNIT;
            let ([p0, s0], [p1, s1]) = (knots[i], knots[i + 1]);
            let (m0, m1) = (s0 * h, s1 * h);
            let t2 = t * t;
            let t3 = t2 * t;
            (2.0 * t3 - 3.0 * t2 + 1.0) * p0
                + (t3 - 2.0 * t2 + t) * m0
                + (-2.0 * t3 + 3.0 * t2) * p1
                + (t3 - t2) * m1
        };
        let ll = |i: usize| {
            let mu = i as f64 * MU_STEP;
            let s2 = 1.0 - mu * mu;
            let norm = -0.5 * (2.0 * PI * s2).ln();
            let c = 2.0 * mu / s2;
            let mix = d.iter().map(|&x| at(c * x)).sum::<f64>() / d.len() as f64;
            norm - (q - 2.0 * mu * a + mu * mu) / (2.0 * s2) + mix
        };
        let (mut best_i, mut best_c) = (0usize, f64::NEG_INFINITY);
        for i in (1..MU_STEPS).step_by(COARSE).chain([MU_STEPS - 1]) {
            let l = ll(i);
            if l > best_c {
                best_c = l;
                best_i = i;
            }
        }
        let lo = best_i.saturating_sub(COARSE).max(1);
        let hi = (best_i + COARSE).min(MU_STEPS - 1);
        let (mut best, mut best_mu) = (ll_gauss, 0.0);
        for i in lo..=hi {
            let l = if i == best_i { best_c } else { ll(i) };
            if l > best {
                best = l;
                best_mu = i as f64 * MU_STEP;
            }
        }
        (best, best_mu)
    }

    #[test]
    fn coarse_to_fine_tabulated_fit_matches_the_full_grid() {
        let ll_gauss = -0.5 * (2.0 * PI).ln() - 0.5;
        let mut noise = crate::diagnosis::uniform_noise(12345u64);
        let n = 2000;
        let series: Vec<Vec<f64>> = vec![
            (0..n).map(|k| (k as f64 * 0.05).sin()).collect(),
            (0..n)
                .map(|k| (k as f64 * 0.05).sin() + 0.5 * noise())
                .collect(),
            (0..n).map(|_| noise() + noise() + noise()).collect(),
            (0..n)
                .map(|k| if k % 97 == 0 { 8.0 } else { 0.1 * noise() })
                .collect(),
            (0..n)
                .map(|k| if (k / 50) % 2 == 0 { 1.0 } else { -1.0 } + 0.2 * noise())
                .collect(),
        ];
        for (j, x) in series.iter().enumerate() {
            let m = x.iter().sum::<f64>() / n as f64;
            let sd = (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n as f64).sqrt();
            let mut d: Vec<f64> = x.iter().map(|v| (v - m) / sd).collect();
            let (want, want_mu) = full_grid(&d, ll_gauss);
            let (got, got_mu) = camel_fit(&mut d, ll_gauss);
            assert_eq!(got_mu, want_mu, "series {j}");
            assert!((got - want).abs() < 1e-9, "series {j}: {got} vs {want}");
        }
    }

    #[test]
    fn scoring_several_points_per_pass_gives_the_per_point_fit_bit_for_bit() {
        let ll_gauss = -0.5 * (2.0 * PI).ln() - 0.5;
        let mut noise = crate::diagnosis::uniform_noise(987654321u64);
        let mut mus = Vec::new();
        for j in 0..60 {
            let n = [17, 100, 999, 2000, 4321][j % 5];
            let (shape, level) = (j % 4, [0.0, 0.05, 0.3, 1.0, 3.0][j % 5]);
            let x: Vec<f64> = (0..n)
                .map(|k| {
                    let ph = k as f64 * (0.01 + 0.003 * j as f64);
                    let clean = match shape {
                        0 => ph.sin(),
                        1 => ph.sin().signum(),
                        2 => ph.sin().powi(3),
                        _ => f64::from(k % 37 == 0) * 6.0,
                    };
                    clean + level * noise()
                })
                .collect();
            let m = x.iter().sum::<f64>() / n as f64;
            let sd = (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n as f64).sqrt();
            let d: Vec<f64> = x.iter().map(|v| (v - m) / sd).collect();
            let (old, old_mu) = one_point_per_pass(&mut d.clone(), ll_gauss);
            let (got, got_mu) = camel_fit(&mut d.clone(), ll_gauss);
            assert_eq!(
                (got.to_bits(), got_mu.to_bits()),
                (old.to_bits(), old_mu.to_bits()),
                "series {j}: {got} at {got_mu} vs {old} at {old_mu}"
            );
            mus.push(got_mu);
        }
        // The series reach the Gaussian (μ = 0, the grid's low end) and the grid's last point.
        assert!(mus.contains(&0.0), "{mus:?}");
        assert!(mus.contains(&((MU_STEPS - 1) as f64 * MU_STEP)), "{mus:?}");
    }

    #[test]
    fn wide_lanes_give_the_portable_lanes_bit_for_bit() {
        // On a CPU with AVX2 camel_lanes_wide runs the AVX2 build; camel_lanes is the portable one.
        let mut noise = crate::diagnosis::uniform_noise(42u64);
        for j in 0..12 {
            let n = [5, 333, 2000][j % 3];
            let d: Vec<f64> = (0..n)
                .map(|k| ((k as f64 * (0.02 + 0.01 * j as f64)).sin() + 0.4 * noise()).abs())
                .collect();
            let (q, a) = (d.iter().map(|v| v * v).sum::<f64>() / n as f64, 0.8);
            for first in [1, 97, 196] {
                let idx = [first, first + 1, first + 2, first + 3];
                let wide = camel_lanes_wide(&d, q, a, &idx);
                let portable = camel_lanes::<LANES>(&d, q, a, &idx);
                assert_eq!(
                    wide.map(f64::to_bits),
                    portable.map(f64::to_bits),
                    "series {j}"
                );
            }
        }
    }

    #[test]
    fn parabolic_arcs_are_gaussian_sine_is_camel() {
        let p = 100.0;
        let n = 2000;
        let sine: Vec<f64> = (0..n).map(|k| (2.0 * PI * k as f64 / p).sin()).collect();
        // Triangle wave: the PV of an integrating loop whose valve jumps between two positions.
        let tri: Vec<f64> = (0..n)
            .map(|k| {
                let ph = (k as f64 / p).fract();
                if ph < 0.5 {
                    4.0 * ph - 1.0
                } else {
                    3.0 - 4.0 * ph
                }
            })
            .collect();
        let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
        let s = second_difference(&sine, p, &mut a, &mut b).unwrap();
        let t = second_difference(&tri, p, &mut a, &mut b).unwrap();
        assert!(s.camel_gain > CAMEL_GAIN, "{s:?}");
        assert!(t.camel_gain < GAUSSIAN_GAIN, "{t:?}");
        assert!(t.excess_kurtosis > 1.0, "{t:?}");
    }
}
