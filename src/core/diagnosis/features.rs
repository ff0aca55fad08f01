//! The features the learned verdict ([`super::model`]) weighs: the literature indices computed by
//! the diagnosis plus shape and oscillation descriptors. All are finite; an index that could not
//! be computed takes its neutral value ([`NEUTRAL`]), so a missing index neither accuses nor
//! clears the valve.
//!
//! "tri" is the signal a sticky valve makes triangular (OP for a self-regulating loop, PV for an
//! integrating one), "sq" the one it makes square-ish (PV, respectively the rate of change of
//! PV). Kurtosis: sine 1.5, triangle 1.8, square 1.0, Gaussian noise 3.

use serde::Serialize;

/// Number of features.
pub const N_FEATURES: usize = 18;

/// Feature names, in vector order (also the order in `model.json`).
pub const FEATURE_NAMES: [&str; N_FEATURES] = [
    "si",
    "ccf_phase",
    "camel_gain",
    "coupling",
    "kano_stuck",
    "yamashita_rho1",
    "yamashita_stick_slip",
    "kurtosis_tri",
    "kurtosis_sq",
    "log_regularity",
    "band_acf",
    "band_fraction",
    "noise_ratio",
    "period_cv",
    "ellipse_sin",
    "hammer_gain",
    "hammer_band",
    "hammer_linear_fit",
];

/// Value a feature takes when its index could not be computed (the middle of its range).
pub const NEUTRAL: [f64; N_FEATURES] = [
    0.5,                         // SI between He et al.'s thresholds
    std::f64::consts::FRAC_PI_4, // |Δφ| between Horch's even and odd
    0.03,                        // camel gain between its thresholds
    0.0,                         // coupling undetermined
    0.3,                         // stuck share
    0.25,                        // Yamashita's threshold
    0.5,                         // stick-slip share
    1.8,                         // triangle
    1.5,                         // sine
    0.0,                         // r = 1
    0.5,                         // band ACF
    0.5,                         // band fraction
    0.5,                         // noise ratio
    0.2,                         // period spread
    0.5,                         // ellipse
    0.0,                         // Hammerstein: the stiction model explains nothing more
    0.2,                         // Hammerstein band S/A_op (about the grid's geometric middle)
    0.5,                         // Hammerstein: linear model's R²
];

/// A feature vector in [`FEATURE_NAMES`] order.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Features(pub [f64; N_FEATURES]);

impl Features {
    /// All features at their neutral value.
    pub fn neutral() -> Features {
        Features(NEUTRAL)
    }

    /// Sets feature `i` to `v` if finite (else leaves it neutral).
    pub fn set(&mut self, i: usize, v: Option<f64>) {
        if let Some(v) = v.filter(|v| v.is_finite()) {
            self.0[i] = v;
        }
    }

    /// Feature by name.
    pub fn get(&self, name: &str) -> Option<f64> {
        FEATURE_NAMES
            .iter()
            .position(|n| *n == name)
            .map(|i| self.0[i])
    }
}

/// Kurtosis E[(x−μ)⁴]/σ⁴ of `x` (`None` for fewer than 4 samples or a constant signal).
pub fn kurtosis(x: &[f64]) -> Option<f64> {
    let n = x.len();
    if n < 4 {
        return None;
    }
    let m = x.iter().sum::<f64>() / n as f64;
    let (mut m2, mut m4) = (0.0, 0.0);
    for &v in x {
        let d = (v - m) * (v - m);
        m2 += d;
        m4 += d * d;
    }
    m2 /= n as f64;
    m4 /= n as f64;
    (m2 > 0.0).then(|| m4 / (m2 * m2))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kurtosis_of_a_sine_a_square_and_a_triangle() {
        let n = 4000;
        let s: Vec<f64> = (0..n).map(|i| (i as f64 * 0.05).sin()).collect();
        let q: Vec<f64> = s.iter().map(|v| v.signum()).collect();
        let t: Vec<f64> = s.iter().map(|v| v.asin()).collect();
        assert!((kurtosis(&s).unwrap() - 1.5).abs() < 0.02);
        assert!((kurtosis(&q).unwrap() - 1.0).abs() < 0.02);
        assert!((kurtosis(&t).unwrap() - 1.8).abs() < 0.03);
        assert_eq!(kurtosis(&[1.0; 10]), None);
        assert_eq!(FEATURE_NAMES.len(), NEUTRAL.len());
    }
}
