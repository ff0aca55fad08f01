//! Harmonic phase-coupling (nonlinearity) test on the control error, after the bicoherence test
//! of Choudhury, Shah & Thornhill (2004), "Diagnosis of poor control-loop performance using
//! higher-order statistics", Automatica 40, 1719–1728.
//!
//! A linear loop driven by noise oscillates as a narrow-band random process: its harmonics (if any)
//! have random phases relative to the fundamental. A stiction limit cycle is a nonlinear,
//! phase-locked waveform. Choudhury et al. measure this with the squared bicoherence over the whole
//! bifrequency plane; we evaluate it where a limit cycle puts it — at the oscillation's harmonics —
//! as the bicoherence at (f₀, f₀) and the tricoherence at (f₀, f₀, f₀):
//!
//! ```text
//! b² = |Σ X₁² X₂*|² / (Σ|X₁|⁴ · Σ(|X₂|² + ε|X₁|²))      t² = |Σ X₁³ X₃*|² / (Σ|X₁|⁶ · Σ(|X₃|² + ε|X₁|²))
//! ```
//!
//! summed over K Hann-windowed, 50 %-overlapping segments of 32 samples after block-averaging the
//! error to about 8–16 samples per period; X_h is the spectrum at the bin of the h-th harmonic. The
//! tricoherence matters because a symmetric limit cycle has only odd harmonics, for which the
//! bispectrum vanishes. ε = 10⁻³ (a harmonic 30 dB below the fundamental counts as absent) keeps
//! window leakage of a pure sine from looking like coupling — the role of the ε that Choudhury et
//! al. add to the bicoherence denominator.
//!
//! Significance: with random harmonic phases (H₀), each coherence is approximately exponential with
//! mean `μ₀ = Σ_k|a_k|² / (denominator)` (a_k the segment terms of the numerator) computed from the
//! data, so the level-α threshold is `μ₀ ln(2/α)` (Bonferroni over the two tests; α = 0.05 as in
//! Choudhury et al.), and never below [`MIN_COHERENCE`]. Nonlinear if either coherence exceeds its
//! threshold; linear if neither does *and* the test has power (both thresholds equal to
//! [`MIN_COHERENCE`]); otherwise undetermined.

use crate::analysis::fft::{Complex, Fft};
use crate::analysis::signal::decimate_into;
use serde::Serialize;

/// Segment length after decimation.
pub const SEGMENT: usize = 32;
/// Target samples per oscillation period after decimation (lower end).
pub const SAMPLES_PER_PERIOD: f64 = 8.0;
/// Significance level of the coupling test (Choudhury et al. 2004 use 5 %).
pub const ALPHA: f64 = 0.05;
/// Relative floor ε on harmonic power (−30 dB).
pub const EPSILON: f64 = 1e-3;
/// Smallest coherence that counts as coupling, whatever its significance: with the ε floor, a
/// harmonic at or below −30 dB (the worst Hann-window leakage of the fundamental) cannot reach it.
/// It is also the power condition: a "linear" outcome needs both significance thresholds at or
/// below it, so that a phase-locked harmonic (coherence near 1) would have been found.
pub const MIN_COHERENCE: f64 = 0.5;

/// Outcome of the coupling test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Coupling {
    /// Significant phase coupling: a nonlinear oscillation.
    Nonlinear,
    /// No coupling, and enough data to have seen it: a linear oscillation.
    Linear,
    /// No significant coupling, but too few segments to call it linear.
    Undetermined,
}

/// Result of the harmonic phase-coupling test.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HarmonicCoupling {
    /// Squared bicoherence at (f₀, f₀).
    pub bicoherence: f64,
    /// Its significance threshold.
    pub bicoherence_threshold: f64,
    /// Squared tricoherence at (f₀, f₀, f₀).
    pub tricoherence: f64,
    /// Its significance threshold.
    pub tricoherence_threshold: f64,
    /// Power of the 2nd and 3rd harmonics relative to the fundamental, dB.
    pub harmonic_db: [f64; 2],
    /// Number of segments K.
    pub segments: usize,
    /// Block-averaging factor.
    pub decimation: usize,
    /// The outcome.
    pub outcome: Coupling,
}

/// Scratch for [`harmonic_coupling`], sized for series of up to `capacity` samples.
#[derive(Debug, Clone)]
pub struct CouplingScratch {
    fft: Fft,
    seg: Vec<Complex>,
    window: Vec<f64>,
    dec: Vec<f64>,
}

impl CouplingScratch {
    /// Scratch for series of up to `capacity` samples.
    pub fn new(capacity: usize) -> CouplingScratch {
        CouplingScratch {
            fft: Fft::new(SEGMENT),
            seg: vec![Complex::default(); SEGMENT],
            window: (0..SEGMENT)
                .map(|i| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / SEGMENT as f64).cos())
                .collect(),
            dec: vec![0.0; capacity.max(1)],
        }
    }
}

/// The test on zero-mean `x` (the control error) with oscillation period `period` samples.
/// `None` if there is not a single segment.
pub fn harmonic_coupling(
    x: &[f64],
    period: f64,
    s: &mut CouplingScratch,
) -> Option<HarmonicCoupling> {
    let m = ((period / SAMPLES_PER_PERIOD).floor() as usize).max(1);
    let nd = decimate_into(x, m, &mut s.dec);
    let f = SEGMENT as f64 * m as f64 / period; // fundamental, bins
    let k1 = (f.round() as usize).max(1);
    let k2 = ((2.0 * f).round() as usize).max(2);
    let k3 = ((3.0 * f).round() as usize).max(3);
    if k3 >= SEGMENT / 2 || nd < SEGMENT {
        return None;
    }
    let hop = SEGMENT / 2;
    let (mut b2n, mut t3n) = (Complex::default(), Complex::default());
    let (mut p11, mut p111, mut p1, mut p2, mut p3) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut a2, mut a3) = (0.0, 0.0); // Σ|a_k|² for the null means
    let mut k = 0usize;
    let mut start = 0usize;
    while start + SEGMENT <= nd {
        let d = &s.dec[start..start + SEGMENT];
        let mean = d.iter().sum::<f64>() / SEGMENT as f64;
        for (i, z) in s.seg.iter_mut().enumerate() {
            *z = Complex::new((d[i] - mean) * s.window[i], 0.0);
        }
        s.fft.forward(&mut s.seg);
        let (x1, x2, x3) = (s.seg[k1], s.seg[k2], s.seg[k3]);
        let x1sq = x1 * x1;
        let x1cu = x1sq * x1;
        let q2 = x1sq * x2.conj();
        let q3 = x1cu * x3.conj();
        b2n += q2;
        t3n += q3;
        let (e1, e2, e3) = (x1.norm_sqr(), x2.norm_sqr(), x3.norm_sqr());
        p1 += e1;
        p11 += e1 * e1;
        p111 += e1 * e1 * e1;
        p2 += e2;
        p3 += e3;
        a2 += e1 * e1 * e2;
        a3 += e1 * e1 * e1 * e3;
        k += 1;
        start += hop;
    }
    if k == 0 || p1 <= 0.0 {
        return None;
    }
    let floor = EPSILON * p1;
    let (p2e, p3e) = (p2 + floor, p3 + floor);
    let bic = b2n.norm_sqr() / (p11 * p2e);
    let tric = t3n.norm_sqr() / (p111 * p3e);
    let lnq = (2.0 / ALPHA).ln();
    let c2 = (a2 / (p11 * p2e) * lnq).max(MIN_COHERENCE);
    let c3 = (a3 / (p111 * p3e) * lnq).max(MIN_COHERENCE);
    let outcome = if bic > c2 || tric > c3 {
        Coupling::Nonlinear
    } else if c2 <= MIN_COHERENCE && c3 <= MIN_COHERENCE {
        Coupling::Linear
    } else {
        Coupling::Undetermined
    };
    let db = |p: f64| 10.0 * (p / p1).max(1e-30).log10();
    Some(HarmonicCoupling {
        bicoherence: bic,
        bicoherence_threshold: c2,
        tricoherence: tric,
        tricoherence_threshold: c3,
        harmonic_db: [db(p2), db(p3)],
        segments: k,
        decimation: m,
        outcome,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn noise(seed: &mut u64) -> f64 {
        // Sum of 4 uniforms: roughly Gaussian, deterministic.
        let mut s = 0.0;
        for _ in 0..4 {
            *seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            s += ((*seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5;
        }
        s
    }

    #[test]
    fn square_wave_is_nonlinear_sine_is_linear() {
        let p = 50.0;
        let mut seed = 11;
        let sq: Vec<f64> = (0..4000)
            .map(|k| {
                (if (k as f64 / p).fract() < 0.5 {
                    1.0
                } else {
                    -1.0
                }) + 0.2 * noise(&mut seed)
            })
            .collect();
        let sine: Vec<f64> = (0..4000)
            .map(|k| (2.0 * PI * k as f64 / p).sin() + 0.2 * noise(&mut seed))
            .collect();
        let mut s = CouplingScratch::new(4000);
        let a = harmonic_coupling(&sq, p, &mut s).unwrap();
        let b = harmonic_coupling(&sine, p, &mut s).unwrap();
        assert_eq!(a.outcome, Coupling::Nonlinear, "{a:?}");
        assert_eq!(b.outcome, Coupling::Linear, "{b:?}");
    }
}
