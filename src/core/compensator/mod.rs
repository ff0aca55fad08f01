//! Stiction compensators: the additive term f_k added to the controller output OP.
//!
//! Every compensator advances exactly once per OP sample (gaps advance it by the gap), so its phase
//! follows plant time. Each can be switched on at any sample; switching on starts the pulse train or
//! the sinusoid at phase 0, so the command never jumps by more than the compensation amplitude.

mod sinusoid;

pub use sinusoid::Sinusoid;

use crate::valve::sign;
use serde::{Deserialize, Serialize};

/// Compensation method and its parameters, as written in configuration (`method = "..."`).
///
/// Deserialised through [`MethodDe`] so that unknown keys are rejected for every method, `none`
/// included.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "method", rename_all = "snake_case", from = "MethodDe")]
pub enum Method {
    /// No compensation: f_k = 0.
    #[default]
    None,
    /// Hägglund's knocker: pulses of `amplitude` % lasting `pulse_width` samples, one every
    /// `pulse_interval` samples, signed like the change of OP since the previous pulse.
    Knocker {
        /// Pulse amplitude a, % (Hägglund/the seed paper: a = d/2 for a stiction estimate d).
        amplitude: f64,
        /// Pulse width τ, samples.
        pulse_width: u32,
        /// Pulse interval h_k, samples (a pulse starts every h_k samples).
        pulse_interval: u32,
    },
    /// Sinusoidal dither f_k = A sin(ω t), t counted from switch-on.
    Sinusoid {
        /// Amplitude A, %.
        amplitude: f64,
        /// Frequency ω, rad/s; give either this or `multiplier` with `period`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        omega: Option<f64>,
        /// ω = multiplier · 2π / period.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        multiplier: Option<f64>,
        /// Oscillation period T, s, that `multiplier` refers to.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        period: Option<f64>,
    },
    /// Constant reinforcement: f_k = a·sign(ΔOP), held while OP does not change.
    ConstantReinforcement {
        /// Amplitude a, %.
        amplitude: f64,
    },
}

/// The configuration form of [`Method`], variant for variant, except that `none` is an empty
/// struct variant: serde ignores unknown fields beside the tag of a unit variant even with
/// `deny_unknown_fields` (serde-rs/serde#2123), so `method = "none"` with a stray `amplitude = 2`
/// would otherwise load silently.
#[derive(Deserialize)]
#[serde(tag = "method", rename_all = "snake_case", deny_unknown_fields)]
enum MethodDe {
    None {},
    Knocker {
        amplitude: f64,
        pulse_width: u32,
        pulse_interval: u32,
    },
    Sinusoid {
        amplitude: f64,
        #[serde(default)]
        omega: Option<f64>,
        #[serde(default)]
        multiplier: Option<f64>,
        #[serde(default)]
        period: Option<f64>,
    },
    ConstantReinforcement {
        amplitude: f64,
    },
}

impl From<MethodDe> for Method {
    fn from(m: MethodDe) -> Method {
        match m {
            MethodDe::None {} => Method::None,
            MethodDe::Knocker {
                amplitude,
                pulse_width,
                pulse_interval,
            } => Method::Knocker {
                amplitude,
                pulse_width,
                pulse_interval,
            },
            MethodDe::Sinusoid {
                amplitude,
                omega,
                multiplier,
                period,
            } => Method::Sinusoid {
                amplitude,
                omega,
                multiplier,
                period,
            },
            MethodDe::ConstantReinforcement { amplitude } => {
                Method::ConstantReinforcement { amplitude }
            }
        }
    }
}

impl Method {
    /// Short name of the method, as in configuration.
    pub fn name(&self) -> &'static str {
        // A table: internally tagged (`tag = "method"`), serde writes the name as a field, which
        // `serde_variant` cannot read; names.rs checks it against the serialised tag.
        match self {
            Method::None => "none",
            Method::Knocker { .. } => "knocker",
            Method::Sinusoid { .. } => "sinusoid",
            Method::ConstantReinforcement { .. } => "constant_reinforcement",
        }
    }

    /// The largest |f_k| this method can produce, %.
    pub fn amplitude(&self) -> f64 {
        match self {
            Method::None => 0.0,
            Method::Knocker { amplitude, .. }
            | Method::Sinusoid { amplitude, .. }
            | Method::ConstantReinforcement { amplitude } => *amplitude,
        }
    }

    /// The sinusoid's ω in rad/s, if this is a sinusoid with a valid frequency.
    pub fn omega(&self) -> Option<f64> {
        match self {
            Method::Sinusoid {
                omega: Some(w),
                multiplier: None,
                period: None,
                ..
            } => Some(*w),
            Method::Sinusoid {
                omega: None,
                multiplier: Some(m),
                period: Some(t),
                ..
            } => Some(m * 2.0 * std::f64::consts::PI / t),
            _ => None,
        }
    }

    /// Checks the parameters; `Err((key, reason))` names the offending key (relative to the method),
    /// with the reason as a configuration error shows it ([`crate::config::shown_reason`]: a
    /// value such as 1e300 compact, not in 301 digits).
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        self.check_params()
            .map_err(|(k, r)| (k, crate::config::shown_reason(&r)))
    }

    fn check_params(&self) -> Result<(), (&'static str, String)> {
        let amp = self.amplitude();
        if !(amp.is_finite() && amp >= 0.0) {
            return Err((
                "amplitude",
                format!("must be a finite number >= 0, got {amp}"),
            ));
        }
        match self {
            Method::Knocker {
                pulse_width,
                pulse_interval,
                ..
            } => {
                if *pulse_interval == 0 {
                    return Err(("pulse_interval", "must be at least 1 sample".into()));
                }
                if *pulse_width == 0 || pulse_width > pulse_interval {
                    return Err((
                        "pulse_width",
                        format!("must be between 1 and pulse_interval ({pulse_interval}) samples"),
                    ));
                }
            }
            Method::Sinusoid {
                omega,
                multiplier,
                period,
                ..
            } => match (omega, multiplier, period) {
                (Some(w), None, None) => {
                    if !(w.is_finite() && *w > 0.0) {
                        return Err(("omega", format!("must be > 0 rad/s, got {w}")));
                    }
                }
                (None, Some(m), Some(t)) => {
                    if !(m.is_finite() && *m > 0.0) {
                        return Err(("multiplier", format!("must be > 0, got {m}")));
                    }
                    if !(t.is_finite() && *t > 0.0) {
                        return Err(("period", format!("must be > 0 s, got {t}")));
                    }
                    // Both finite, yet ω = multiplier·2π/period can overflow (1e308 · 2π = inf).
                    let w = m * 2.0 * std::f64::consts::PI / t;
                    if !(w.is_finite() && w > 0.0) {
                        return Err((
                            "multiplier",
                            format!(
                                "gives omega = multiplier * 2 pi / period = {w} rad/s, \
                                 which must be a finite number > 0"
                            ),
                        ));
                    }
                }
                _ => {
                    return Err((
                        "omega",
                        "give either omega (rad/s) or both multiplier and period (s)".into(),
                    ))
                }
            },
            _ => {}
        }
        Ok(())
    }
}

impl Method {
    /// Largest phase step ω·h of a sinusoid, rad per sample: above π (the Nyquist frequency)
    /// the sampled dither aliases to a lower frequency than the one configured.
    pub(crate) const MAX_PHASE_STEP: f64 = std::f64::consts::PI;

    /// [`Method::validate`], plus the quantities derived with the loop it runs on: at sample
    /// time `h` (s) the sinusoid's phase step ω·h must be finite and at most
    /// [`Method::MAX_PHASE_STEP`], and the amplitude must not exceed the valve span
    /// `span_width` (%), since a larger f_k can only drive u to a span limit.
    pub fn validate_for(&self, h: f64, span_width: f64) -> Result<(), (&'static str, String)> {
        self.validate()?;
        self.check_with_loop(h, span_width)
            .map_err(|(k, r)| (k, crate::config::shown_reason(&r)))
    }

    fn check_with_loop(&self, h: f64, span_width: f64) -> Result<(), (&'static str, String)> {
        let amp = self.amplitude();
        if amp > span_width {
            return Err((
                "amplitude",
                format!("must not exceed the valve span ({span_width} %), got {amp}"),
            ));
        }
        if let (Method::Sinusoid { omega, .. }, Some(w)) = (self, self.omega()) {
            let step = w * h;
            if !(step.is_finite() && step <= Self::MAX_PHASE_STEP) {
                let key = if omega.is_some() {
                    "omega"
                } else {
                    "multiplier"
                };
                return Err((
                    key,
                    format!(
                        "gives a phase step omega * sample_time = {w} rad/s * {h} s = {step} rad \
                         per sample, which must be at most pi (the Nyquist frequency)"
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Per-method running state.
#[derive(Debug, Clone)]
enum State {
    None,
    Knocker {
        amplitude: f64,
        width: u64,
        interval: u64,
        op_ref: f64,
        pulse_sign: f64,
    },
    Sinusoid(Sinusoid),
    ConstantReinforcement {
        amplitude: f64,
        held_sign: f64,
    },
}

/// A compensator: feed it every OP sample, it returns f_k.
#[derive(Debug, Clone)]
pub struct Compensator {
    state: State,
    active: bool,
    /// Samples since switch-on.
    n: u64,
    /// OP of the previous sample (NaN before the first).
    last_op: f64,
}

impl Compensator {
    /// A compensator for `method` at sample time `h` (s). It starts switched off.
    /// The method must have passed [`Method::validate`].
    pub fn new(method: &Method, h: f64) -> Compensator {
        let state = match *method {
            Method::None => State::None,
            Method::Knocker {
                amplitude,
                pulse_width,
                pulse_interval,
            } => State::Knocker {
                amplitude,
                width: pulse_width as u64,
                interval: pulse_interval.max(1) as u64,
                op_ref: f64::NAN,
                pulse_sign: 0.0,
            },
            Method::Sinusoid { amplitude, .. } => {
                State::Sinusoid(Sinusoid::new(amplitude, method.omega().unwrap_or(0.0) * h))
            }
            Method::ConstantReinforcement { amplitude } => State::ConstantReinforcement {
                amplitude,
                held_sign: 0.0,
            },
        };
        Compensator {
            state,
            active: false,
            n: 0,
            last_op: f64::NAN,
        }
    }

    /// The method's name, as in the configuration (`Method::name`). The compensator keeps only its
    /// running state, not a copy of the configuration: it sits in the tick's per-loop hot data.
    pub fn method_name(&self) -> &'static str {
        match self.state {
            State::None => "none",
            State::Knocker { .. } => "knocker",
            State::Sinusoid(_) => "sinusoid",
            State::ConstantReinforcement { .. } => "constant_reinforcement",
        }
    }

    /// Whether the compensator is switched on.
    pub(crate) fn is_active(&self) -> bool {
        self.active
    }

    /// Switches on (phase restarts at 0 with the next sample) or off (f_k = 0 from the next sample).
    pub fn set_active(&mut self, on: bool) {
        if on && !self.active {
            self.n = 0;
            if let State::Sinusoid(s) = &mut self.state {
                s.seek(0);
            }
        }
        self.active = on;
    }

    /// Advances one OP sample and returns f_k (0 while switched off).
    #[inline]
    pub fn step(&mut self, op: f64) -> f64 {
        let last_op = self.last_op;
        self.last_op = op;
        let active = self.active;
        let f = match &mut self.state {
            State::None => 0.0,
            State::Knocker {
                amplitude,
                width,
                interval,
                op_ref,
                pulse_sign,
            } => {
                if !active {
                    // Track OP so the first pulse is signed like the latest OP change.
                    *op_ref = op;
                    0.0
                } else {
                    let phase = self.n % *interval;
                    if phase == 0 {
                        *pulse_sign = if op_ref.is_nan() {
                            0.0
                        } else {
                            sign(op - *op_ref)
                        };
                        *op_ref = op;
                    }
                    if phase < *width {
                        *amplitude * *pulse_sign
                    } else {
                        0.0
                    }
                }
            }
            State::Sinusoid(s) => {
                if active {
                    s.next_value()
                } else {
                    0.0
                }
            }
            State::ConstantReinforcement {
                amplitude,
                held_sign,
            } => {
                let d = op - last_op;
                if d.is_finite() && d != 0.0 {
                    *held_sign = sign(d);
                }
                if active {
                    *amplitude * *held_sign
                } else {
                    0.0
                }
            }
        };
        if active {
            self.n += 1;
        }
        f
    }

    /// Accounts for `missed` OP samples that never arrived (a seq gap), keeping the phase on plant time.
    pub(crate) fn skip(&mut self, missed: u64) {
        if !self.active || missed == 0 {
            return;
        }
        self.n += missed;
        if let State::Sinusoid(s) = &mut self.state {
            s.seek(self.n);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn knocker(a: f64, w: u32, hk: u32) -> Compensator {
        Compensator::new(
            &Method::Knocker {
                amplitude: a,
                pulse_width: w,
                pulse_interval: hk,
            },
            1.0,
        )
    }

    #[test]
    fn method_name_follows_the_method_it_was_built_from() {
        for m in [
            Method::None,
            Method::Knocker {
                amplitude: 1.0,
                pulse_width: 1,
                pulse_interval: 2,
            },
            Method::Sinusoid {
                amplitude: 1.0,
                omega: Some(0.3),
                multiplier: None,
                period: None,
            },
            Method::ConstantReinforcement { amplitude: 1.0 },
        ] {
            assert_eq!(Compensator::new(&m, 1.0).method_name(), m.name());
        }
    }

    #[test]
    fn method_config_round_trips_and_rejects_unknown_keys() {
        let all = [
            Method::None,
            Method::Knocker {
                amplitude: 2.5,
                pulse_width: 2,
                pulse_interval: 5,
            },
            Method::Sinusoid {
                amplitude: 10.0,
                omega: None,
                multiplier: Some(8.0),
                period: Some(40.0),
            },
            Method::Sinusoid {
                amplitude: 1.0,
                omega: Some(0.5),
                multiplier: None,
                period: None,
            },
            Method::ConstantReinforcement { amplitude: 1.5 },
        ];
        for m in all {
            let text = toml::to_string(&m).unwrap();
            assert_eq!(toml::from_str::<Method>(&text).unwrap(), m, "{text}");
            let extra = format!("{text}stray = 1\n");
            let e = toml::from_str::<Method>(&extra).unwrap_err();
            assert!(e.message().contains("unknown field `stray`"), "{m:?}: {e}");
        }
        assert_eq!(
            toml::from_str::<Method>("method = \"none\"\n").unwrap(),
            Method::None
        );
    }

    #[test]
    fn knocker_pulse_train_shape() {
        let mut c = knocker(2.5, 2, 5);
        c.step(10.0);
        c.set_active(true);
        // OP rising: every pulse is +a for 2 samples, then 0 for 3.
        let f: Vec<f64> = (1..=15).map(|i| c.step(10.0 + i as f64)).collect();
        assert_eq!(
            f,
            vec![2.5, 2.5, 0.0, 0.0, 0.0, 2.5, 2.5, 0.0, 0.0, 0.0, 2.5, 2.5, 0.0, 0.0, 0.0]
        );
    }

    #[test]
    fn knocker_sign_follows_op_change_since_previous_pulse() {
        let mut c = knocker(1.0, 1, 4);
        c.step(50.0);
        c.set_active(true);
        let ops = [
            49.0, 49.0, 49.0, 49.0, 51.0, 51.0, 51.0, 51.0, 51.0, 51.0, 51.0, 51.0,
        ];
        let f: Vec<f64> = ops.iter().map(|&op| c.step(op)).collect();
        // Pulse at n=0: 49 - 50 < 0; n=4: 51 - 49 > 0; n=8: 51 - 51 = 0 (no pulse).
        assert_eq!(
            f,
            vec![-1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        );
    }

    #[test]
    fn inactive_compensators_give_zero() {
        let methods = [
            Method::Knocker {
                amplitude: 1.0,
                pulse_width: 2,
                pulse_interval: 5,
            },
            Method::Sinusoid {
                amplitude: 1.0,
                omega: Some(1.0),
                multiplier: None,
                period: None,
            },
            Method::ConstantReinforcement { amplitude: 1.0 },
        ];
        for m in &methods {
            let mut c = Compensator::new(m, 1.0);
            for i in 0..50 {
                assert_eq!(c.step(i as f64), 0.0, "{m:?}");
            }
        }
    }

    #[test]
    fn constant_reinforcement_holds_sign_of_last_change() {
        let mut c = Compensator::new(&Method::ConstantReinforcement { amplitude: 3.0 }, 1.0);
        c.set_active(true);
        let f: Vec<f64> = [10.0, 11.0, 11.0, 11.0, 9.0, 9.0]
            .iter()
            .map(|&op| c.step(op))
            .collect();
        assert_eq!(f, vec![0.0, 3.0, 3.0, 3.0, -3.0, -3.0]);
    }

    #[test]
    fn switching_on_and_off_never_jumps_more_than_amplitude() {
        let m = Method::Sinusoid {
            amplitude: 2.0,
            omega: Some(1.3),
            multiplier: None,
            period: None,
        };
        let mut c = Compensator::new(&m, 1.0);
        let mut prev = 0.0;
        for k in 0..400 {
            if k % 37 == 0 {
                c.set_active(!c.is_active());
            }
            let f = c.step(50.0);
            assert!((f - prev).abs() <= 2.0 * 2.0 + 1e-12);
            assert!(f.abs() <= 2.0 + 1e-12);
            prev = f;
        }
    }

    #[test]
    fn sinusoid_frequency_forms_agree() {
        let t = 40.0;
        let a = Method::Sinusoid {
            amplitude: 1.0,
            omega: None,
            multiplier: Some(8.0),
            period: Some(t),
        };
        assert!((a.omega().unwrap() - 1.2566370614359172).abs() < 1e-12);
        let b = Method::Sinusoid {
            amplitude: 1.0,
            omega: None,
            multiplier: Some(1.0),
            period: Some(t),
        };
        assert!((b.omega().unwrap() - 0.15707963267948966).abs() < 1e-12);
    }

    #[test]
    fn validation_names_the_key() {
        let bad = Method::Knocker {
            amplitude: 1.0,
            pulse_width: 6,
            pulse_interval: 5,
        };
        assert_eq!(bad.validate().unwrap_err().0, "pulse_width");
        let bad = Method::Sinusoid {
            amplitude: 1.0,
            omega: Some(1.0),
            multiplier: Some(2.0),
            period: None,
        };
        assert_eq!(bad.validate().unwrap_err().0, "omega");
        let bad = Method::ConstantReinforcement { amplitude: -1.0 };
        assert_eq!(bad.validate().unwrap_err().0, "amplitude");
    }

    fn sinusoid(amplitude: f64, multiplier: f64, period: f64) -> Method {
        Method::Sinusoid {
            amplitude,
            omega: None,
            multiplier: Some(multiplier),
            period: Some(period),
        }
    }

    #[test]
    fn derived_quantities_are_validated() {
        // multiplier = 1e308 is finite, but omega = 1e308 * 2 pi / 1 overflows to inf.
        let (k, r) = sinusoid(1.0, 1e308, 1.0).validate().unwrap_err();
        assert_eq!(k, "multiplier");
        assert!(r.contains("inf"), "{r}");
        // Above Nyquist at the loop's sample time.
        let fast = sinusoid(1.0, 30.0, 40.0);
        assert!(fast.validate().is_ok());
        let (k, r) = fast.validate_for(1.0, 100.0).unwrap_err();
        assert_eq!(k, "multiplier");
        assert!(r.contains("at most pi"), "{r}");
        assert!(fast.validate_for(0.1, 100.0).is_ok());
        let w = Method::Sinusoid {
            amplitude: 1.0,
            omega: Some(1e300),
            multiplier: None,
            period: None,
        };
        assert_eq!(w.validate_for(1.0, 100.0).unwrap_err().0, "omega");
        // Amplitude beyond the span.
        let (k, r) = sinusoid(1e300, 1.0, 40.0)
            .validate_for(1.0, 100.0)
            .unwrap_err();
        assert_eq!(k, "amplitude");
        assert!(r.contains("valve span (100 %)"), "{r}");
        let big = Method::ConstantReinforcement { amplitude: 60.0 };
        assert!(big.validate_for(1.0, 100.0).is_ok());
        assert_eq!(big.validate_for(1.0, 50.0).unwrap_err().0, "amplitude");
        // The paper's cases pass.
        assert!(sinusoid(10.0, 8.0, 40.0).validate_for(1.0, 100.0).is_ok());
    }

    #[test]
    fn skip_keeps_phase_on_plant_time() {
        let m = Method::Sinusoid {
            amplitude: 1.0,
            omega: Some(0.3),
            multiplier: None,
            period: None,
        };
        let mut a = Compensator::new(&m, 1.0);
        let mut b = Compensator::new(&m, 1.0);
        a.set_active(true);
        b.set_active(true);
        for _ in 0..10 {
            a.step(0.0);
        }
        for _ in 0..3 {
            b.step(0.0);
        }
        b.skip(7);
        assert!((a.step(0.0) - b.step(0.0)).abs() < 1e-12);
    }
}
