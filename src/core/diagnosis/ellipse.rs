//! Apparent stiction from the OP–PV ellipse, after Choudhury, Thornhill & Shah (2006),
//! "Quantifying valve stiction", Control Eng. Practice 14, 1395–1412 (also in Jelali & Huang 2010).
//!
//! Choudhury et al. fit an ellipse to the PV-versus-OP plot of the (filtered) oscillation and take
//! its width along the OP axis through the centre as the apparent stiction,
//! `2mn / sqrt(m² sin²α + n² cos²α)` (m, n the semi-axes, α the tilt). We fit the same ellipse as
//! the fundamental harmonic of the oscillation: with `OP ≈ A cos(ωt)` and `PV ≈ B cos(ωt + φ)` the
//! curve is an ellipse whose chord along OP at PV = mean is exactly `2A|sin φ|`. The fit is linear
//! least squares at the measured frequency over a whole number of periods, so noise and harmonics
//! (which a fitted ellipse ignores too) drop out.
//!
//! It is an *apparent* stiction: the phase of the process changes the width, so it is close to the
//! valve's S only where PV follows the stem closely (flow loops); it is meaningful once stiction has
//! been diagnosed. For an integrating loop PV is the integral of the flow through the valve, so the
//! ellipse is taken between OP and the rate of change of PV (a stand-in for the stem position, whose
//! unknown gain does not change the width along OP): the chord is `2A|cos φ|`.

use serde::Serialize;

/// The fundamental-harmonic OP–PV ellipse.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ApparentStiction {
    /// Width of the ellipse along OP through its centre, OP units (% of span).
    pub width: f64,
    /// Amplitude of OP's fundamental, OP units.
    pub op_fundamental: f64,
    /// Amplitude of PV's fundamental, PV units.
    pub pv_fundamental: f64,
    /// Phase of PV's fundamental relative to OP's, rad (negative: PV lags).
    pub phase: f64,
}

/// Least-squares (cos, sin) coefficients of frequency `w` rad/sample over `x` and over `y` (of the
/// same length), in one pass: both fits use the same `sin_cos(w·t)` values and the same normal
/// equations (their sums `Σc²`, `Σs²`, `Σcs` run over the same values in the same order), so each
/// coefficient is bit for bit what a separate fit of that series gives, at half the `sin_cos` calls.
fn harmonics(x: &[f64], y: &[f64], w: f64) -> [(f64, f64); 2] {
    let n = x.len().min(y.len());
    let (mut cc, mut ss, mut cs) = (0.0, 0.0, 0.0);
    let (mut xc, mut xs, mut yc, mut ys) = (0.0, 0.0, 0.0, 0.0);
    for (t, (&u, &v)) in x[..n].iter().zip(&y[..n]).enumerate() {
        let (s, c) = (w * t as f64).sin_cos();
        cc += c * c;
        ss += s * s;
        cs += c * s;
        xc += u * c;
        xs += u * s;
        yc += v * c;
        ys += v * s;
    }
    let det = cc * ss - cs * cs;
    if det.abs() < 1e-12 {
        return [(0.0, 0.0); 2];
    }
    let solve = |vc: f64, vs: f64| ((vc * ss - vs * cs) / det, (vs * cc - vc * cs) / det);
    [solve(xc, xs), solve(yc, ys)]
}

/// The ellipse of zero-mean `op` and `pv` at period `period` samples; `integrating` uses the rate of
/// change of PV instead of PV. `None` if there is less than one period of data.
pub fn apparent_stiction(
    op: &[f64],
    pv: &[f64],
    period: f64,
    integrating: bool,
) -> Option<ApparentStiction> {
    let n = op.len().min(pv.len());
    if period.is_nan() || period <= 2.0 || (n as f64) < period {
        return None;
    }
    let whole = ((n as f64 / period).floor() * period).round() as usize;
    let whole = whole.clamp(1, n);
    let w = 2.0 * std::f64::consts::PI / period;
    let [(oc, os), (pc, ps)] = harmonics(&op[..whole], &pv[..whole], w);
    // x = a cos + b sin = R cos(ωt − θ), θ = atan2(b, a).
    let (ra, ta) = (oc.hypot(os), os.atan2(oc));
    let (rb, tb) = (pc.hypot(ps), ps.atan2(pc));
    if ra <= 0.0 {
        return None;
    }
    let mut phase = -(tb - ta);
    while phase > std::f64::consts::PI {
        phase -= 2.0 * std::f64::consts::PI;
    }
    while phase < -std::f64::consts::PI {
        phase += 2.0 * std::f64::consts::PI;
    }
    let chord = if integrating {
        phase.cos().abs()
    } else {
        phase.sin().abs()
    };
    Some(ApparentStiction {
        width: 2.0 * ra * chord,
        op_fundamental: ra,
        pv_fundamental: rb,
        phase,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// The fit of one series as it was before [`harmonics`] (one pass per series).
    fn harmonic_alone(x: &[f64], w: f64) -> (f64, f64) {
        let (mut cc, mut ss, mut cs, mut xc, mut xs) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (t, &v) in x.iter().enumerate() {
            let (s, c) = (w * t as f64).sin_cos();
            cc += c * c;
            ss += s * s;
            cs += c * s;
            xc += v * c;
            xs += v * s;
        }
        let det = cc * ss - cs * cs;
        if det.abs() < 1e-12 {
            return (0.0, 0.0);
        }
        ((xc * ss - xs * cs) / det, (xs * cc - xc * cs) / det)
    }

    #[test]
    fn fitting_both_series_in_one_pass_gives_each_separate_fit_bit_for_bit() {
        let mut noise = crate::diagnosis::uniform_noise(0x2545_f491_4f6c_dd1du64);
        let mut checked = 0;
        for &(p, n) in &[
            (50.0, 1000),
            (37.3, 2000),
            (123.7, 1999),
            (8.5, 300),
            (611.0, 2000),
        ] {
            let w = 2.0 * PI / p;
            let op: Vec<f64> = (0..n)
                .map(|k| 3.0 * (w * k as f64).cos() + noise())
                .collect();
            let pv: Vec<f64> = (0..n)
                .map(|k| 7.0 * (w * k as f64 - 0.4).cos().signum() + 2.0 * noise())
                .collect();
            for whole in [n, n - 7, (n as f64 / p).floor() as usize * p as usize] {
                let [a, b] = harmonics(&op[..whole], &pv[..whole], w);
                let (a0, b0) = (
                    harmonic_alone(&op[..whole], w),
                    harmonic_alone(&pv[..whole], w),
                );
                for (new, old) in [(a.0, a0.0), (a.1, a0.1), (b.0, b0.0), (b.1, b0.1)] {
                    assert_eq!(new.to_bits(), old.to_bits(), "p {p}, {whole} samples");
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, 60);
    }

    #[test]
    fn width_of_a_known_ellipse() {
        let p = 50.0;
        let op: Vec<f64> = (0..1000)
            .map(|k| 3.0 * (2.0 * PI * k as f64 / p).cos())
            .collect();
        let pv: Vec<f64> = (0..1000)
            .map(|k| 7.0 * (2.0 * PI * k as f64 / p - PI / 6.0).cos())
            .collect();
        let e = apparent_stiction(&op, &pv, p, false).unwrap();
        assert!((e.width - 3.0).abs() < 1e-6, "{e:?}"); // 2·3·sin 30°
        assert!((e.phase + PI / 6.0).abs() < 1e-6);
        assert!((e.pv_fundamental - 7.0).abs() < 1e-6);
        let i = apparent_stiction(&op, &pv, p, true).unwrap();
        assert!((i.width - 6.0 * (PI / 6.0).cos()).abs() < 1e-6, "{i:?}");
    }
}
