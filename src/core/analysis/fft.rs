//! FFTs with their plans and scratch allocated once, at construction: a complex transform
//! ([`Fft`]) and a real-input one ([`RealFft`]), both backed by the `rustfft` / `realfft` crates.
//!
//! Used for autocorrelation, cross-correlation and bispectrum estimates. The transforms do not
//! allocate after construction (they use the scratch planned with them), so a detector that owns
//! them can run in a real-time thread. They replaced a hand-written radix-2 transform, which
//! bench/auto_assess.rs keeps as the reference it is measured against (bench/RESULTS.md).

use realfft::{ComplexToReal, RealFftPlanner, RealToComplex};
use rustfft::FftPlanner;
use std::fmt;
use std::sync::Arc;

/// A complex number (`num_complex::Complex<f64>`, as `rustfft` takes it).
pub type Complex = rustfft::num_complex::Complex<f64>;

/// In-place complex FFT of one fixed length.
#[derive(Clone)]
pub struct Fft {
    n: usize,
    forward: Arc<dyn rustfft::Fft<f64>>,
    inverse: Arc<dyn rustfft::Fft<f64>>,
    scratch: Vec<Complex>,
}

impl fmt::Debug for Fft {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Fft").field("n", &self.n).finish()
    }
}

impl Fft {
    /// Plans an FFT of length `n`, which must be a power of two (>= 1).
    ///
    /// # Panics
    /// If `n` is not a power of two.
    pub fn new(n: usize) -> Fft {
        assert!(n.is_power_of_two(), "FFT length must be a power of two");
        let mut planner = FftPlanner::new();
        let forward = planner.plan_fft_forward(n);
        let inverse = planner.plan_fft_inverse(n);
        let len = forward
            .get_inplace_scratch_len()
            .max(inverse.get_inplace_scratch_len());
        Fft {
            n,
            forward,
            inverse,
            scratch: vec![Complex::default(); len],
        }
    }

    /// The transform length.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Always false (a plan has length >= 1); present for API symmetry with `len`.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// In-place forward transform `X[k] = Σ x[j] e^{-2πijk/n}` of `buf[..n]`.
    pub fn forward(&mut self, buf: &mut [Complex]) {
        self.forward
            .process_with_scratch(&mut buf[..self.n], &mut self.scratch);
    }

    /// In-place inverse transform, scaled by `1/n` (so `inverse(forward(x)) = x`).
    pub fn inverse(&mut self, buf: &mut [Complex]) {
        let buf = &mut buf[..self.n];
        self.inverse.process_with_scratch(buf, &mut self.scratch);
        let k = 1.0 / self.n as f64;
        for z in buf.iter_mut() {
            *z = z.scale(k);
        }
    }
}

/// Real-input FFT of one fixed even length `n`: `n` real samples to the `n/2 + 1` bins
/// `X[0..=n/2]` and back (the other bins are their conjugates).
#[derive(Clone)]
pub struct RealFft {
    n: usize,
    forward: Arc<dyn RealToComplex<f64>>,
    inverse: Arc<dyn ComplexToReal<f64>>,
    scratch: Vec<Complex>,
}

impl fmt::Debug for RealFft {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("RealFft").field("n", &self.n).finish()
    }
}

impl RealFft {
    /// Plans a real FFT of length `n` (even, >= 2).
    ///
    /// # Panics
    /// If `n` is odd or below 2.
    pub fn new(n: usize) -> RealFft {
        assert!(
            n >= 2 && n.is_multiple_of(2),
            "real FFT length must be even"
        );
        let mut planner = RealFftPlanner::<f64>::new();
        let forward = planner.plan_fft_forward(n);
        let inverse = planner.plan_fft_inverse(n);
        let len = forward.get_scratch_len().max(inverse.get_scratch_len());
        RealFft {
            n,
            forward,
            inverse,
            scratch: vec![Complex::default(); len],
        }
    }

    /// The transform length (real samples).
    pub fn len(&self) -> usize {
        self.n
    }

    /// Always false (a plan has length >= 2); present for API symmetry with `len`.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Forward transform of `x[..n]` (used as scratch: overwritten) into `spec[..n/2 + 1]`.
    pub fn forward(&mut self, x: &mut [f64], spec: &mut [Complex]) {
        // Lengths are the plan's, so the transform cannot fail.
        let _ = self.forward.process_with_scratch(
            &mut x[..self.n],
            &mut spec[..self.n / 2 + 1],
            &mut self.scratch,
        );
    }

    /// Unscaled inverse transform of the Hermitian spectrum `spec[..n/2 + 1]` (used as scratch:
    /// overwritten; the imaginary parts of bins 0 and n/2 are taken as zero) into `x[..n]`:
    /// `x = n · IDFT(X)`.
    pub fn inverse_unscaled(&mut self, spec: &mut [Complex], x: &mut [f64]) {
        let h = self.n / 2;
        spec[0].im = 0.0;
        spec[h].im = 0.0;
        let _ = self.inverse.process_with_scratch(
            &mut spec[..h + 1],
            &mut x[..self.n],
            &mut self.scratch,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn matches_direct_dft() {
        let n = 16;
        let x: Vec<Complex> = (0..n)
            .map(|j| Complex::new((j as f64 * 0.7).sin() + 0.1 * j as f64, (j as f64).cos()))
            .collect();
        let mut y = x.clone();
        let mut f = Fft::new(n);
        f.forward(&mut y);
        for (k, yk) in y.iter().enumerate() {
            let mut s = Complex::default();
            for (j, xj) in x.iter().enumerate() {
                let (si, co) = (-2.0 * PI * (j * k) as f64 / n as f64).sin_cos();
                s += *xj * Complex::new(co, si);
            }
            assert!((s - *yk).norm_sqr() < 1e-18, "bin {k}");
        }
        f.inverse(&mut y);
        for (a, b) in x.iter().zip(&y) {
            assert!((*a - *b).norm_sqr() < 1e-20);
        }
    }

    #[test]
    fn real_fft_matches_the_complex_one_and_inverts() {
        let n = 64;
        let x: Vec<f64> = (0..n)
            .map(|j| (j as f64 * 0.3).sin() + 0.05 * j as f64)
            .collect();
        let mut c: Vec<Complex> = x.iter().map(|&v| Complex::new(v, 0.0)).collect();
        Fft::new(n).forward(&mut c);
        let mut r = RealFft::new(n);
        let (mut xr, mut spec) = (x.clone(), vec![Complex::default(); n / 2 + 1]);
        r.forward(&mut xr, &mut spec);
        for k in 0..=n / 2 {
            assert!((spec[k] - c[k]).norm_sqr() < 1e-20, "bin {k}");
        }
        r.inverse_unscaled(&mut spec, &mut xr);
        for (a, b) in x.iter().zip(&xr) {
            assert!((a - b / n as f64).abs() < 1e-12);
        }
    }
}
