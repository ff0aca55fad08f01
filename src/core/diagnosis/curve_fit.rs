//! Curve-fitting stiction index of He, Pottmann, Qin & Shah (2007), "A curve fitting method for
//! detecting valve stiction in oscillating control loops", Ind. Eng. Chem. Res. 46, 4549–4560.
//!
//! Stiction in a self-regulating loop makes the controller output OP triangular (the integral of a
//! square-ish error); in an integrating loop it makes PV triangular. Each half cycle of the signal
//! (between zero crossings) is fitted by a triangle and by a sine, and
//! `SI = MSE_sine / (MSE_sine + MSE_triangle)`: He et al. call SI ≤ 0.4 "no stiction", SI ≥ 0.6
//! "stiction" and anything in between undetermined.
//!
//! Our fit: both shapes are zero at the two crossings and share the same two free parameters, the
//! amplitude and the position of the apex (the sine is two quarter-sines joined at the apex, the
//! triangle two straight lines), so neither shape wins by having more freedom. The fit runs on the
//! signal lightly smoothed (a centred average about T/30 wide) and the half cycles come from
//! [`half_cycles`](crate::analysis::oscillation::half_cycles).

use crate::analysis::oscillation::{half_cycles, CycleScratch};
use crate::analysis::signal::smooth_into;
use serde::Serialize;

/// He et al. (2007): SI at or below this is "no stiction".
pub const SI_NO_STICTION: f64 = 0.4;
/// He et al. (2007): SI at or above this is "stiction".
pub const SI_STICTION: f64 = 0.6;

/// Result of the curve fit on one signal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CurveFit {
    /// Stiction index `MSE_sine / (MSE_sine + MSE_triangle)`.
    pub si: f64,
    /// Mean squared error of the sine fits.
    pub mse_sine: f64,
    /// Mean squared error of the triangle fits.
    pub mse_triangle: f64,
    /// Number of half cycles fitted.
    pub half_cycles: usize,
}

/// Fits triangles and sines to the half cycles of zero-mean `x` (oscillation period
/// `period` samples). `None` with fewer than two complete half cycles. `light` is scratch of at
/// least `x.len()` samples.
pub fn curve_fit(
    x: &[f64],
    period: f64,
    s: &mut CycleScratch,
    light: &mut [f64],
) -> Option<CurveFit> {
    let n = x.len().min(light.len());
    let nzc = half_cycles(&x[..n], period, s);
    smooth_into(&x[..n], (period / 60.0).round() as usize, light);
    let (zc, _) = s.crossings(nzc);
    fit_half_cycles(&light[..n], zc)
}

/// [`curve_fit`] of the signal of the last [`characterise`] call on `s`, with its period hint:
/// that call smoothed the signal and found its half cycles just as `curve_fit` does (the same
/// calls on the same samples), so this gives the same fit bit for bit without doing it again
/// (when `s` and the signal's buffer are at least as long as it, as a [`Workspace`]'s are).
///
/// [`characterise`]: crate::analysis::oscillation::characterise
/// [`Workspace`]: crate::diagnosis::Workspace
pub fn curve_fit_characterised(s: &CycleScratch) -> Option<CurveFit> {
    let (light, zc) = s.characterised();
    fit_half_cycles(light, zc)
}

/// The fit over the half cycles between consecutive crossings `zc` of the lightly smoothed
/// signal `light`.
fn fit_half_cycles(light: &[f64], zc: &[f64]) -> Option<CurveFit> {
    let n = light.len();
    let (mut sse_s, mut sse_t, mut count, mut halves) = (0.0, 0.0, 0usize, 0usize);
    for w in zc.windows(2) {
        let (z0, z1) = (w[0], w[1]);
        let lo = z0.ceil() as usize;
        let hi = (z1.floor() as usize).min(n.saturating_sub(1));
        if hi < lo + 3 {
            continue;
        }
        let y = &light[lo..=hi];
        let (es, et) = fit_half_cycle(y, lo as f64, z0, z1);
        sse_s += es;
        sse_t += et;
        count += y.len();
        halves += 1;
    }
    if halves < 2 || count == 0 {
        return None;
    }
    let (ms, mt) = (sse_s / count as f64, sse_t / count as f64);
    let si = if ms + mt > 0.0 { ms / (ms + mt) } else { 0.5 };
    Some(CurveFit {
        si,
        mse_sine: ms,
        mse_triangle: mt,
        half_cycles: halves,
    })
}

/// Best sine and triangle SSE over one half cycle: samples `y` at times `t0, t0+1, …`, zeros at
/// `z0 < z1`. The apex runs over the sample grid (5 %–95 % of the half cycle).
fn fit_half_cycle(y: &[f64], t0: f64, z0: f64, z1: f64) -> (f64, f64) {
    let len = z1 - z0;
    let yy: f64 = y.iter().map(|v| v * v).sum();
    let (mut best_s, mut best_t) = (yy, yy);
    let steps = y.len().clamp(8, 200);
    for i in 0..=steps {
        let p = z0 + len * (0.05 + 0.9 * i as f64 / steps as f64);
        let (mut ys, mut ss, mut yt, mut tt) = (0.0, 0.0, 0.0, 0.0);
        for (j, &v) in y.iter().enumerate() {
            let t = t0 + j as f64;
            let u = if t <= p {
                (t - z0) / (p - z0)
            } else {
                (z1 - t) / (z1 - p)
            }
            .clamp(0.0, 1.0);
            let sv = (std::f64::consts::FRAC_PI_2 * u).sin();
            ys += v * sv;
            ss += sv * sv;
            yt += v * u;
            tt += u * u;
        }
        if ss > 0.0 {
            best_s = best_s.min(yy - ys * ys / ss);
        }
        if tt > 0.0 {
            best_t = best_t.min(yy - yt * yt / tt);
        }
    }
    (best_s.max(0.0), best_t.max(0.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn run(x: &[f64], p: f64) -> CurveFit {
        let mut s = CycleScratch::new(x.len());
        let mut light = vec![0.0; x.len()];
        curve_fit(x, p, &mut s, &mut light).unwrap()
    }

    #[test]
    fn triangle_scores_high_sine_low() {
        let p = 80.0;
        let tri: Vec<f64> = (0..800)
            .map(|k| {
                let ph = (k as f64 / p + 0.1).fract();
                if ph < 0.5 {
                    4.0 * ph - 1.0
                } else {
                    3.0 - 4.0 * ph
                }
            })
            .collect();
        let sine: Vec<f64> = (0..800).map(|k| (2.0 * PI * k as f64 / p).sin()).collect();
        let t = run(&tri, p);
        let s = run(&sine, p);
        assert!(t.si > 0.9, "triangle SI {}", t.si);
        assert!(s.si < 0.1, "sine SI {}", s.si);
        assert!(t.half_cycles >= 18);
    }

    #[test]
    fn sawtooth_like_skewed_triangle_is_still_triangular() {
        let p = 60.0;
        let x: Vec<f64> = (0..900)
            .map(|k| {
                let ph = (k as f64 / p).fract();
                if ph < 0.8 {
                    2.0 * ph / 0.8 - 1.0
                } else {
                    1.0 - 2.0 * (ph - 0.8) / 0.2
                }
            })
            .collect();
        assert!(run(&x, p).si > 0.6);
    }

    #[test]
    fn fit_after_characterise_equals_a_fresh_fit_bit_for_bit() {
        use crate::analysis::oscillation::characterise;
        let mut noise = crate::diagnosis::uniform_noise(0x9e37_79b9_7f4a_7c15u64);
        let bits = |f: CurveFit| {
            (
                f.si.to_bits(),
                f.mse_sine.to_bits(),
                f.mse_triangle.to_bits(),
                f.half_cycles,
            )
        };
        let capacity = 2000;
        let mut s = CycleScratch::new(capacity);
        let (mut fresh, mut light) = (CycleScratch::new(capacity), vec![0.0; capacity]);
        let mut fitted = 0;
        for j in 0..40 {
            let n = [2000, 1999, 700, 1234, 300][j % 5];
            let p = [80.0, 23.5, 151.3, 9.0, 400.0, 61.7, 33.3, 120.0][j % 8];
            let hint = p * [1.0, 0.8, 1.3, 1.0][j % 4];
            let level = [0.0, 0.1, 0.5, 1.5][j % 4];
            let x: Vec<f64> = (0..n)
                .map(|k| {
                    let ph = (k as f64 / p + 0.1 * j as f64).fract();
                    let clean = match j % 3 {
                        0 => (2.0 * PI * ph).sin(),
                        1 => 1.0 - 4.0 * (ph - 0.5).abs(),
                        _ => (2.0 * PI * ph).sin().signum() * 0.7,
                    };
                    clean + level * noise()
                })
                .collect();
            characterise(&x, hint, &mut s);
            let kept = curve_fit_characterised(&s);
            let again = curve_fit(&x, hint, &mut fresh, &mut light);
            assert_eq!(kept.map(bits), again.map(bits), "series {j}");
            fitted += usize::from(kept.is_some());
        }
        assert!(fitted >= 30, "{fitted} of 40 series fitted");
        // After half_cycles alone (no light smoothing) there is nothing to fit from.
        half_cycles(&[0.0; 100], 20.0, &mut s);
        assert_eq!(curve_fit_characterised(&s), None);
    }
}
