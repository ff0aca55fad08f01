//! Squared bicoherence over the principal domain and the non-Gaussianity and nonlinearity indices
//! (NGI, NLI) of Choudhury, Shah & Thornhill (2004), "Diagnosis of poor control-loop performance
//! using higher-order statistics", Automatica 40(10), 1719–1728; also Choudhury, Shah & Thornhill
//! (2008), *Diagnosis of Process Nonlinearities and Valve Stiction*, Springer, ch. 5–6.
//!
//! A linear, Gaussian signal has no phase coupling between frequencies: its squared bicoherence
//!
//! ```text
//! bic²(f₁, f₂) = |E[X(f₁) X(f₂) X*(f₁+f₂)]|² / (E[|X(f₁) X(f₂)|²] · E[|X(f₁+f₂)|²] + ε)
//! ```
//!
//! is zero everywhere but for estimation noise; a nonlinear one (a stiction limit cycle) puts
//! bicoherence peaks where its harmonics are phase-locked. Estimation (direct FFT method with
//! segment averaging, as in the paper and the book): the control error, detrended, is cut into
//! [`SEGMENT`]-sample segments with 50 % overlap (K segments); each segment has its mean removed,
//! a Hann window applied and its DFT taken; the expectations are means over the K segments. ε is
//! the small constant the book adds to the denominator so that bifrequencies with almost no power
//! do not give spurious peaks; here it is [`EPSILON`] times the largest denominator over the
//! principal domain (the book gives no scale-free value; this one keeps the test independent of
//! the signal's units).
//!
//! *Principal domain* (non-redundant triangle of a real signal's bispectrum): bins
//! 1 ≤ k₂ ≤ k₁, k₁ + k₂ ≤ [`SEGMENT`]/2 (the zero frequency is left out: every segment is zero-mean).
//!
//! *Significance:* under the Gaussian null, 2K·bic² is approximately χ² with 2 degrees of freedom,
//! so a bifrequency is significant at level α = [`ALPHA`] if bic² > χ²_α(2)/(2K).
//!
//! *Indices:*
//! * NGI = mean bic² over the principal domain − χ²_α(2)/(2K): the average bicoherence against its
//!   critical value; the signal is *non-Gaussian* if NGI > [`NGI_THRESHOLD`] (0.001). The other
//!   reading, the mean of the *significant* bic² only minus the same critical value, is reported as
//!   [`Bicoherence::ngi_significant`] but not used: a mean of values above the critical value is
//!   above it by construction, and on Gaussian noise it is ≈ 1/K (the exceedances of an
//!   exponential null with mean ≈ 1/K), so with K < 1000 segments no Gaussian signal could meet
//!   NGI ≤ 0.001 (the unit test `gaussian_noise_is_gaussian` shows 0.016 at K = 63). See
//!   docs/diagnosis-history.md, "Third design round".
//! * NLI = |max bic² − (robust mean + 2 · robust std of bic²)|, robust statistics over the
//!   principal domain with the largest and smallest [`TRIM`] (10 %) of the values left out; the
//!   signal is *nonlinear* if it is non-Gaussian and NLI > [`NLI_THRESHOLD`] (0.01).
//!
//! The thresholds are the published ones, not tuned. The book's optional band-pass (Wiener)
//! filtering around the oscillation is not done.

use crate::analysis::fft::{Complex, Fft};
use serde::Serialize;

/// Segment (and FFT) length, samples: 128, as in the book's worked examples.
pub const SEGMENT: usize = 128;
/// Overlap of consecutive segments: half a segment (50 %).
pub const HOP: usize = SEGMENT / 2;
/// Significance level of the bicoherence test (Choudhury et al. 2004: 5 %).
pub const ALPHA: f64 = 0.05;
/// χ²_α with 2 degrees of freedom at α = 0.05: −2 ln α = 5.991.
pub const CHI2_2_ALPHA: f64 = 5.991_464_547_107_979;
/// Non-Gaussianity threshold on NGI (Choudhury et al. 2004).
pub const NGI_THRESHOLD: f64 = 0.001;
/// Nonlinearity threshold on NLI (Choudhury et al. 2004).
pub const NLI_THRESHOLD: f64 = 0.01;
/// Share of the largest and of the smallest bic² left out of the robust mean and std (book: 10 %).
pub const TRIM: f64 = 0.10;
/// ε of the bicoherence denominator, relative to the largest denominator in the principal domain:
/// 10⁻¹², i.e. bins about 40 dB below the peak in each of the three spectral factors. (A first
/// value, 10⁻⁵, suppressed every bin ≈ 17 dB below the peak in each factor — the denominator is
/// cubic in power — and drove the mean bic² of narrow-band signals to ≈ 0 instead of the
/// estimator's ≈ 1/K; see docs/diagnosis-history.md, "Third design round".)
pub const EPSILON: f64 = 1e-12;

const HALF: usize = SEGMENT / 2;

/// Number of bifrequencies in the principal domain for [`SEGMENT`].
pub const PRINCIPAL: usize = principal_len();

const fn principal_len() -> usize {
    let mut n = 0;
    let mut k2 = 1;
    while 2 * k2 <= HALF {
        n += HALF - 2 * k2 + 1;
        k2 += 1;
    }
    n
}

/// What the indices say about the signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Gaussianity {
    /// NGI ≤ 0.001: Gaussian, the loop behaves linearly.
    Linear,
    /// NGI > 0.001 but NLI ≤ 0.01: non-Gaussian without a distinct nonlinear peak.
    NonGaussian,
    /// NGI > 0.001 and NLI > 0.01: nonlinear.
    Nonlinear,
}

impl Gaussianity {
    /// Short name for tables.
    pub fn name(self) -> &'static str {
        // Display name ("non-Gaussian"), not the serde name ("non_gaussian") the JSON reports use.
        match self {
            Gaussianity::Linear => "linear",
            Gaussianity::NonGaussian => "non-Gaussian",
            Gaussianity::Nonlinear => "nonlinear",
        }
    }
}

/// Result of the bicoherence test.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Bicoherence {
    /// Non-Gaussianity index: mean bic² over the principal domain − χ²_α(2)/(2K).
    pub ngi: f64,
    /// Mean of the significant bic² − χ²_α(2)/(2K) (0 if none is significant); reported only.
    pub ngi_significant: f64,
    /// Nonlinearity index.
    pub nli: f64,
    /// Largest squared bicoherence over the principal domain.
    pub max_bic2: f64,
    /// Where it is: (f₁, f₂) in cycles per sample.
    pub peak: [f64; 2],
    /// Significance threshold χ²_α(2)/(2K).
    pub threshold: f64,
    /// Significant bifrequencies.
    pub significant: usize,
    /// Number of segments K.
    pub segments: usize,
    /// The outcome of the published thresholds.
    pub outcome: Gaussianity,
}

/// Buffers for [`bicoherence`], allocated once.
#[derive(Debug, Clone)]
pub struct BicoherenceScratch {
    fft: Fft,
    seg: Vec<Complex>,
    window: Vec<f64>,
    power: Vec<f64>,
    bispec: Vec<Complex>,
    pair_power: Vec<f64>,
    bic2: Vec<f64>,
    sorted: Vec<f64>,
    bins: Vec<(u16, u16)>,
}

impl Default for BicoherenceScratch {
    fn default() -> Self {
        BicoherenceScratch::new()
    }
}

impl BicoherenceScratch {
    /// Buffers for one estimate (independent of the series length).
    pub fn new() -> BicoherenceScratch {
        let mut bins = Vec::with_capacity(PRINCIPAL);
        for k1 in 1..HALF {
            for k2 in 1..=k1 {
                if k1 + k2 <= HALF {
                    bins.push((k1 as u16, k2 as u16));
                }
            }
        }
        BicoherenceScratch {
            fft: Fft::new(SEGMENT),
            seg: vec![Complex::default(); SEGMENT],
            window: (0..SEGMENT)
                .map(|i| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / SEGMENT as f64).cos())
                .collect(),
            power: vec![0.0; HALF + 1],
            bispec: vec![Complex::default(); bins.len()],
            pair_power: vec![0.0; bins.len()],
            bic2: vec![0.0; bins.len()],
            sorted: vec![0.0; bins.len()],
            bins,
        }
    }

    /// Squared bicoherence of the last estimate at bins (k₁, k₂) of the [`SEGMENT`]-point DFT, in
    /// either order; `None` outside the principal domain.
    pub fn bic2_at(&self, k1: usize, k2: usize) -> Option<f64> {
        let (a, b) = if k1 >= k2 { (k1, k2) } else { (k2, k1) };
        self.bins
            .iter()
            .position(|&(x, y)| x as usize == a && y as usize == b)
            .map(|i| self.bic2[i])
    }
}

/// The test on `x` (the detrended control error). `None` if `x` is shorter than one segment or
/// has no power. No allocation.
pub fn bicoherence(x: &[f64], s: &mut BicoherenceScratch) -> Option<Bicoherence> {
    if x.len() < SEGMENT || x.iter().any(|v| !v.is_finite()) {
        return None;
    }
    s.power.iter_mut().for_each(|p| *p = 0.0);
    s.bispec.iter_mut().for_each(|b| *b = Complex::default());
    s.pair_power.iter_mut().for_each(|p| *p = 0.0);
    let mut k = 0usize;
    let mut start = 0usize;
    while start + SEGMENT <= x.len() {
        let d = &x[start..start + SEGMENT];
        let mean = d.iter().sum::<f64>() / SEGMENT as f64;
        for (i, z) in s.seg.iter_mut().enumerate() {
            *z = Complex::new((d[i] - mean) * s.window[i], 0.0);
        }
        s.fft.forward(&mut s.seg);
        for (p, z) in s.power.iter_mut().zip(&s.seg) {
            *p += z.norm_sqr();
        }
        for (i, &(k1, k2)) in s.bins.iter().enumerate() {
            let (k1, k2) = (k1 as usize, k2 as usize);
            let prod = s.seg[k1] * s.seg[k2];
            s.bispec[i] = s.bispec[i] + prod * s.seg[k1 + k2].conj();
            s.pair_power[i] += prod.norm_sqr();
        }
        k += 1;
        start += HOP;
    }
    let kf = k as f64;
    let mut max_den = 0.0f64;
    for (i, &(k1, k2)) in s.bins.iter().enumerate() {
        let den = (s.pair_power[i] / kf) * (s.power[k1 as usize + k2 as usize] / kf);
        max_den = max_den.max(den);
    }
    if !(max_den > 0.0 && max_den.is_finite()) {
        return None;
    }
    let eps = EPSILON * max_den;
    let threshold = CHI2_2_ALPHA / (2.0 * kf);
    let (mut sig_sum, mut significant, mut all_sum) = (0.0, 0usize, 0.0);
    let (mut max_bic2, mut peak) = (0.0f64, [0.0, 0.0]);
    for (i, &(k1, k2)) in s.bins.iter().enumerate() {
        let den = (s.pair_power[i] / kf) * (s.power[k1 as usize + k2 as usize] / kf);
        let b = (s.bispec[i].scale(1.0 / kf).norm_sqr() / (den + eps)).clamp(0.0, 1.0);
        s.bic2[i] = b;
        all_sum += b;
        if b > threshold {
            sig_sum += b;
            significant += 1;
        }
        if b > max_bic2 {
            max_bic2 = b;
            peak = [k1 as f64 / SEGMENT as f64, k2 as f64 / SEGMENT as f64];
        }
    }
    let ngi = all_sum / s.bins.len() as f64 - threshold;
    let ngi_significant = if significant > 0 {
        sig_sum / significant as f64 - threshold
    } else {
        0.0
    };
    s.sorted.copy_from_slice(&s.bic2);
    s.sorted.sort_unstable_by(f64::total_cmp);
    let cut = (TRIM * s.sorted.len() as f64).floor() as usize;
    let kept = &s.sorted[cut..s.sorted.len() - cut];
    let m = kept.iter().sum::<f64>() / kept.len() as f64;
    let sd = (kept.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / kept.len() as f64).sqrt();
    let nli = (max_bic2 - (m + 2.0 * sd)).abs();
    let outcome = if ngi <= NGI_THRESHOLD {
        Gaussianity::Linear
    } else if nli > NLI_THRESHOLD {
        Gaussianity::Nonlinear
    } else {
        Gaussianity::NonGaussian
    };
    Some(Bicoherence {
        ngi,
        ngi_significant,
        nli,
        max_bic2,
        peak,
        threshold,
        significant,
        segments: k,
        outcome,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    struct Rng(u64);
    impl Rng {
        fn uniform(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
        fn gauss(&mut self) -> f64 {
            let (u, v) = (self.uniform(), self.uniform());
            (-2.0 * u.ln()).sqrt() * (2.0 * PI * v).cos()
        }
    }

    #[test]
    fn principal_domain_size() {
        assert_eq!(PRINCIPAL, 1024);
        assert_eq!(BicoherenceScratch::new().bins.len(), PRINCIPAL);
    }

    #[test]
    fn gaussian_noise_is_gaussian() {
        let mut rng = Rng(7);
        let x: Vec<f64> = (0..4096).map(|_| rng.gauss()).collect();
        let mut s = BicoherenceScratch::new();
        let b = bicoherence(&x, &mut s).unwrap();
        assert_eq!(b.segments, 63);
        assert!(b.ngi <= NGI_THRESHOLD, "{b:?}");
        assert_eq!(b.outcome, Gaussianity::Linear);
        // The significant-only reading is ≈ 1/K on noise, far above 0.001.
        assert!(b.ngi_significant > 0.5 / b.segments as f64, "{b:?}");
    }

    /// cos a + cos b + cos c with slowly wandering phases; `coupled`: c = a + b, else c has its own
    /// phase.
    fn triad(coupled: bool, seed: u64) -> Vec<f64> {
        let mut rng = Rng(seed);
        let (f1, f2) = (20.0 / SEGMENT as f64, 12.0 / SEGMENT as f64);
        let (mut p1, mut p2, mut p3) = (0.0, 1.0, 2.0);
        (0..4096)
            .map(|n| {
                p1 += 0.05 * rng.gauss();
                p2 += 0.05 * rng.gauss();
                p3 += 0.05 * rng.gauss();
                let t = n as f64;
                let a = 2.0 * PI * f1 * t + p1;
                let b = 2.0 * PI * f2 * t + p2;
                let c = if coupled {
                    a + b
                } else {
                    2.0 * PI * (f1 + f2) * t + p3
                };
                a.cos() + b.cos() + c.cos() + 0.1 * rng.gauss()
            })
            .collect()
    }

    #[test]
    fn quadratic_phase_coupling_gives_high_bicoherence_at_the_triad() {
        let mut s = BicoherenceScratch::new();
        let b = bicoherence(&triad(true, 3), &mut s).unwrap();
        let at = s.bic2_at(20, 12).unwrap();
        assert!(at > 0.8, "{at} {b:?}");
        assert_eq!(b.peak, [20.0 / 128.0, 12.0 / 128.0]);
        assert!(b.nli > NLI_THRESHOLD, "{b:?}");
        // One coupled triad among 1024 bifrequencies barely moves the mean over the plane: NGI
        // (the average reading) stays low, the significant-only reading sees it.
        assert!(b.ngi_significant > 0.1, "{b:?}");
    }

    #[test]
    fn random_phases_give_low_bicoherence_at_the_triad() {
        let mut s = BicoherenceScratch::new();
        bicoherence(&triad(false, 3), &mut s).unwrap();
        let at = s.bic2_at(12, 20).unwrap();
        assert!(at < 0.3, "{at}");
    }

    #[test]
    fn short_or_bad_input_is_none() {
        let mut s = BicoherenceScratch::new();
        assert!(bicoherence(&[1.0; 100], &mut s).is_none());
        assert!(bicoherence(&[0.0; 512], &mut s).is_none());
        let mut x = vec![1.0; 512];
        x[3] = f64::NAN;
        assert!(bicoherence(&x, &mut s).is_none());
    }
}
