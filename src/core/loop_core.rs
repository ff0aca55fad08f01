//! The per-loop compensation core shared by the offline simulation and the daemon.
//!
//! One call per OP sample: validate the sample, advance the compensator, and compute the valve command
//! `u = clamp(OP + f_k)`. Anything wrong with the input gives pass-through (f_k = 0) with a quality that
//! says why. No I/O, no clock, no allocation.

use crate::compensator::{Compensator, Method};
use crate::valve::Span;
use serde::{Deserialize, Serialize};

/// Quality of a valve command, as published to the plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum Quality {
    /// Compensated (or deliberately uncompensated) command from a fresh, valid OP.
    Good = 0,
    /// No new OP within the staleness limit: pass-through of the last OP.
    StaleInput = 1,
    /// The OP sample was NaN/Inf/out of range or its seq went backwards: pass-through.
    BadInput = 2,
    /// Compensation bypassed (shutdown or operator): u = OP.
    Bypass = 3,
    // 4 is the gateway's `no_command` (`stictiond_wire::ipc::quality_code::NO_COMMAND`), never
    // sent here.
    /// The compensator produced a non-finite or out-of-span f_k or u (a fault inside the
    /// daemon, e.g. a parameter that overflows): pass-through of this sample's OP.
    BadOutput = 5,
    /// More than one plant publishes this loop's OP (different sender PIDs): pass-through of
    /// the newest valid OP until one publisher remains.
    MultiplePublishers = 6,
}

impl Quality {
    /// Every quality the daemon publishes, in wire-code order.
    pub const ALL: [Quality; 6] = [
        Quality::Good,
        Quality::StaleInput,
        Quality::BadInput,
        Quality::Bypass,
        Quality::BadOutput,
        Quality::MultiplePublishers,
    ];

    /// Decodes the wire value; unknown values read as `BadInput`.
    pub fn from_u8(v: u8) -> Quality {
        match v {
            0 => Quality::Good,
            1 => Quality::StaleInput,
            3 => Quality::Bypass,
            5 => Quality::BadOutput,
            6 => Quality::MultiplePublishers,
            _ => Quality::BadInput,
        }
    }

    /// Name as shown in status and logs.
    pub fn name(self) -> &'static str {
        crate::names::serde_name(&self)
    }
}

/// Commands per quality (status).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct QualityCounts {
    /// `good`.
    pub good: u64,
    /// `stale_input`.
    pub stale_input: u64,
    /// `bad_input`.
    pub bad_input: u64,
    /// `bypass`.
    pub bypass: u64,
    /// `bad_output`.
    pub bad_output: u64,
    /// `multiple_publishers`.
    pub multiple_publishers: u64,
}

impl QualityCounts {
    /// Counts one command of quality `q`.
    #[inline]
    pub fn add(&mut self, q: Quality) {
        let n = match q {
            Quality::Good => &mut self.good,
            Quality::StaleInput => &mut self.stale_input,
            Quality::BadInput => &mut self.bad_input,
            Quality::Bypass => &mut self.bypass,
            Quality::BadOutput => &mut self.bad_output,
            Quality::MultiplePublishers => &mut self.multiple_publishers,
        };
        *n += 1;
    }
}

/// What the core decided for one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    /// Compensation term f_k, %.
    pub fk: f64,
    /// Valve command u, %.
    pub u: f64,
    /// Why u is what it is.
    pub quality: Quality,
}

/// Event counters of one loop (monotonic).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    /// OP samples accepted.
    pub samples: u64,
    /// Samples rejected as NaN/Inf.
    pub non_finite: u64,
    /// Samples rejected as outside the valve span.
    pub out_of_range: u64,
    /// Samples whose seq was lower than the previous one.
    pub seq_backwards: u64,
    /// Samples that never arrived: the gaps between received seqs (a rejected sample arrived,
    /// so it is not counted here).
    pub seq_missed: u64,
    /// Samples whose computed f_k or u was non-finite or out of span (passed through instead).
    pub bad_output: u64,
}

/// Per-loop compensation core.
#[derive(Debug, Clone)]
pub struct LoopCore {
    comp: Compensator,
    span: Span,
    enable_at_seq: Option<u64>,
    last_seq: Option<u64>,
    last_op: f64,
    counters: Counters,
}

impl LoopCore {
    /// A loop compensating with `method` at sample time `h` (s), commands clipped to `span`.
    /// `enabled` switches compensation on now; `enable_at_seq` switches it on at that OP seq.
    pub fn new(
        method: &Method,
        h: f64,
        span: Span,
        enabled: bool,
        enable_at_seq: Option<u64>,
    ) -> LoopCore {
        let mut comp = Compensator::new(method, h);
        comp.set_active(enabled && enable_at_seq.is_none());
        LoopCore {
            comp,
            span,
            enable_at_seq,
            last_seq: None,
            last_op: f64::NAN,
            counters: Counters::default(),
        }
    }

    /// Handles the OP sample `seq` with value `op` (a new seq; repeats must not be passed in).
    #[inline]
    pub fn on_sample(&mut self, seq: u64, op: f64) -> Decision {
        let valid = op.is_finite() && op >= self.span.min && op <= self.span.max;
        if !valid {
            if op.is_finite() {
                self.counters.out_of_range += 1;
                self.last_op = self.span.clip(op);
            } else {
                self.counters.non_finite += 1;
            }
            // A rejected sample still arrived: it is no gap for the next one, and the
            // compensator's phase moves past it (plant time goes on).
            if self.last_seq.is_none_or(|prev| seq > prev) {
                self.advance_seq(seq);
                self.comp.skip(1);
            }
            return self.pass_through(Quality::BadInput);
        }
        match self.last_seq {
            Some(prev) if seq < prev => {
                // The publisher restarted (or misbehaves): start over from this seq, uncompensated once.
                self.counters.seq_backwards += 1;
                self.last_seq = Some(seq);
                self.last_op = op;
                return self.pass_through(Quality::BadInput);
            }
            _ => self.advance_seq(seq),
        }
        self.last_op = op;
        self.counters.samples += 1;
        if let Some(at) = self.enable_at_seq {
            if seq >= at {
                self.comp.set_active(true);
                self.enable_at_seq = None;
            }
        }
        let fk = self.comp.step(op);
        let u = self.span.clip(op + fk);
        if !self.output_ok(fk, u) {
            // Never publish what the compensator got wrong: this sample's OP goes through.
            self.counters.bad_output += 1;
            return self.pass_through(Quality::BadOutput);
        }
        Decision {
            fk,
            u,
            quality: Quality::Good,
        }
    }

    /// Counts the samples missing before `seq` (advancing the compensator past them) and makes
    /// `seq` the last one seen.
    fn advance_seq(&mut self, seq: u64) {
        if let Some(prev) = self.last_seq {
            if seq > prev + 1 {
                let missed = seq - prev - 1;
                self.counters.seq_missed += missed;
                self.comp.skip(missed);
            }
        }
        self.last_seq = Some(seq);
    }

    /// Whether a command is safe to publish as good: f_k finite and within the span's width,
    /// u finite and within the span.
    #[inline]
    fn output_ok(&self, fk: f64, u: f64) -> bool {
        let width = self.span.max - self.span.min;
        fk.is_finite() && fk.abs() <= width && u >= self.span.min && u <= self.span.max
    }

    /// The command when no usable OP arrived: f_k = 0, u = the last valid OP, with `quality`.
    /// Before any usable OP ([`LoopCore::has_op`] false) u is the span minimum: such a command
    /// must not be published (the daemon leaves the loop out of its batch).
    pub fn pass_through(&self, quality: Quality) -> Decision {
        let u = if self.last_op.is_finite() {
            self.last_op
        } else {
            self.span.min
        };
        Decision {
            fk: 0.0,
            u,
            quality,
        }
    }

    /// Passes `op` through with `quality` without stepping the compensator or tracking its seq
    /// (a sample whose origin is in doubt, e.g. from one of two publishers): a valid `op` becomes
    /// the OP passed through from now on, an invalid one is ignored.
    pub fn pass_through_op(&mut self, op: f64, quality: Quality) -> Decision {
        if op.is_finite() && op >= self.span.min && op <= self.span.max {
            self.last_op = op;
        }
        self.pass_through(quality)
    }

    /// Forgets the seq of the last sample: the next sample starts seq tracking afresh (neither a
    /// gap nor backwards), e.g. after samples from a second publisher were ignored.
    pub fn restart_seq(&mut self) {
        self.last_seq = None;
    }

    /// Whether a usable OP (finite; an out-of-span one clipped to the span) ever arrived, so a
    /// command can be derived from it.
    pub fn has_op(&self) -> bool {
        self.last_op.is_finite()
    }

    /// Switches compensation on or off (bumpless: takes effect with the next sample).
    pub fn set_enabled(&mut self, on: bool) {
        self.enable_at_seq = None;
        self.comp.set_active(on);
    }

    /// Whether compensation is on.
    pub fn enabled(&self) -> bool {
        self.comp.is_active()
    }

    /// Replaces the method (a new compensator at phase 0), keeping on/off state and seq tracking.
    pub fn set_method(&mut self, method: &Method, h: f64) {
        let on = self.comp.is_active();
        self.comp = Compensator::new(method, h);
        self.comp.set_active(on);
    }

    /// The current method's name (`Method::name`).
    pub fn method_name(&self) -> &'static str {
        self.comp.method_name()
    }

    /// The seq of the newest sample received in order (accepted, or rejected for its value).
    pub fn last_seq(&self) -> Option<u64> {
        self.last_seq
    }

    /// Event counters.
    pub fn counters(&self) -> Counters {
        self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn core() -> LoopCore {
        let m = Method::ConstantReinforcement { amplitude: 2.0 };
        LoopCore::new(&m, 1.0, Span::default(), true, None)
    }

    #[test]
    fn bad_samples_pass_through_and_are_counted() {
        let mut c = core();
        assert_eq!(c.on_sample(0, 50.0).quality, Quality::Good);
        for (i, bad) in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY]
            .into_iter()
            .enumerate()
        {
            let d = c.on_sample(1 + i as u64, bad);
            assert_eq!(d.quality, Quality::BadInput);
            assert_eq!(d.fk, 0.0);
            assert_eq!(d.u, 50.0);
        }
        let d = c.on_sample(10, 150.0);
        assert_eq!((d.quality, d.fk, d.u), (Quality::BadInput, 0.0, 100.0));
        let d = c.on_sample(11, -3.0);
        assert_eq!((d.quality, d.u), (Quality::BadInput, 0.0));
        assert_eq!(c.counters().non_finite, 3);
        assert_eq!(c.counters().out_of_range, 2);
    }

    #[test]
    fn seq_backwards_is_counted_and_restarts() {
        let mut c = core();
        c.on_sample(100, 50.0);
        assert_eq!(c.on_sample(101, 51.0).quality, Quality::Good);
        let d = c.on_sample(3, 52.0);
        assert_eq!((d.quality, d.fk, d.u), (Quality::BadInput, 0.0, 52.0));
        assert_eq!(c.counters().seq_backwards, 1);
        assert_eq!(c.on_sample(4, 53.0).quality, Quality::Good);
    }

    #[test]
    fn gaps_are_counted() {
        let mut c = core();
        c.on_sample(0, 50.0);
        c.on_sample(5, 50.0);
        assert_eq!(c.counters().seq_missed, 4);
    }

    #[test]
    fn command_is_clamped_to_span() {
        let mut c = core();
        c.on_sample(0, 99.5);
        let d = c.on_sample(1, 99.9);
        assert_eq!(d.fk, 2.0);
        assert_eq!(d.u, 100.0);
    }

    fn sinusoid(amplitude: f64, multiplier: f64) -> Method {
        Method::Sinusoid {
            amplitude,
            omega: None,
            multiplier: Some(multiplier),
            period: Some(1.0),
        }
    }

    #[test]
    fn a_non_finite_fk_is_never_published_as_good() {
        // Built without validation: omega = 1e308 * 2 pi overflows, so every f_k is NaN.
        let mut c = LoopCore::new(&sinusoid(1.0, 1e308), 1.0, Span::default(), true, None);
        for k in 0..20 {
            let d = c.on_sample(k, 40.0 + k as f64);
            assert_eq!(d.quality, Quality::BadOutput, "sample {k}: {d:?}");
            assert_eq!((d.fk, d.u), (0.0, 40.0 + k as f64), "OP passes through");
        }
        assert_eq!(c.counters().bad_output, 20);
        assert_eq!(c.counters().samples, 20);
    }

    #[test]
    fn an_out_of_span_fk_is_never_published_as_good() {
        // amplitude 1e300: sin(0) = 0 at switch-on, then |f_k| far beyond the span.
        let m = Method::Sinusoid {
            amplitude: 1e300,
            omega: Some(1.0),
            multiplier: None,
            period: None,
        };
        let mut c = LoopCore::new(&m, 1.0, Span::default(), true, None);
        assert_eq!(c.on_sample(0, 50.0).quality, Quality::Good);
        for k in 1..10 {
            let d = c.on_sample(k, 50.0);
            assert_eq!(
                (d.quality, d.fk, d.u),
                (Quality::BadOutput, 0.0, 50.0),
                "{k}"
            );
        }
        assert_eq!(c.counters().bad_output, 9);
    }

    #[test]
    fn a_rejected_sample_is_not_also_missed() {
        let mut c = core();
        c.on_sample(19, 50.0);
        assert_eq!(c.on_sample(20, f64::NAN).quality, Quality::BadInput);
        assert_eq!(c.last_seq(), Some(20));
        assert_eq!(c.on_sample(21, 50.0).quality, Quality::Good);
        assert_eq!(c.on_sample(22, 500.0).quality, Quality::BadInput);
        assert_eq!(c.on_sample(23, 50.0).quality, Quality::Good);
        let n = c.counters();
        assert_eq!((n.non_finite, n.out_of_range, n.seq_missed), (1, 1, 0));
        // A real gap before a rejected sample still counts.
        c.on_sample(30, f64::NAN);
        c.on_sample(31, 50.0);
        assert_eq!(c.counters().seq_missed, 6);
    }

    #[test]
    fn a_rejected_sample_keeps_the_sinusoid_on_plant_time() {
        let m = Method::Sinusoid {
            amplitude: 1.0,
            omega: Some(0.3),
            multiplier: None,
            period: None,
        };
        let mut a = LoopCore::new(&m, 1.0, Span::default(), true, None);
        let mut b = LoopCore::new(&m, 1.0, Span::default(), true, None);
        for k in 0..5 {
            a.on_sample(k, 50.0);
            b.on_sample(k, if k == 3 { f64::NAN } else { 50.0 });
        }
        let (fa, fb) = (a.on_sample(5, 50.0).fk, b.on_sample(5, 50.0).fk);
        assert!(fa != 0.0 && (fa - fb).abs() < 1e-12, "{fa} vs {fb}");
    }

    #[test]
    fn no_op_until_a_usable_sample() {
        let mut c = core();
        assert!(!c.has_op());
        c.on_sample(0, f64::NAN);
        assert!(!c.has_op(), "a NaN OP gives nothing to pass through");
        c.on_sample(1, 50.0);
        assert!(c.has_op());
    }

    #[test]
    fn enable_at_seq_switches_on_there() {
        let m = Method::ConstantReinforcement { amplitude: 1.0 };
        let mut c = LoopCore::new(&m, 1.0, Span::default(), true, Some(3));
        let fks: Vec<f64> = (0..6).map(|k| c.on_sample(k, 50.0 + k as f64).fk).collect();
        assert_eq!(fks, vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
    }
}
