//! The per-loop compensation core shared by the offline simulation and the daemon.
//!
//! One call per OP sample: validate the sample, advance the compensator, and compute the valve command
//! `u = clamp(OP + f_k)`. Anything wrong with the input gives pass-through (f_k = 0) with a quality that
//! says why. No I/O, no clock, no allocation.

use crate::compensator::{Compensator, Method};
use crate::valve::Span;
use serde::Serialize;

/// Quality of a valve command, as published to the plant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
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
}

impl Quality {
    /// Decodes the wire value; unknown values read as `BadInput`.
    pub fn from_u8(v: u8) -> Quality {
        match v {
            0 => Quality::Good,
            1 => Quality::StaleInput,
            3 => Quality::Bypass,
            _ => Quality::BadInput,
        }
    }

    /// Name as shown in status and logs.
    pub fn name(self) -> &'static str {
        match self {
            Quality::Good => "good",
            Quality::StaleInput => "stale_input",
            Quality::BadInput => "bad_input",
            Quality::Bypass => "bypass",
        }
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
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    /// OP samples accepted.
    pub samples: u64,
    /// Samples rejected as NaN/Inf.
    pub non_finite: u64,
    /// Samples rejected as outside the valve span.
    pub out_of_range: u64,
    /// Samples whose seq was lower than the previous one.
    pub seq_backwards: u64,
    /// Samples missing between two accepted seqs (sum of gaps).
    pub seq_missed: u64,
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
        if !op.is_finite() {
            self.counters.non_finite += 1;
            return self.pass_through(Quality::BadInput);
        }
        if op < self.span.min || op > self.span.max {
            self.counters.out_of_range += 1;
            self.last_op = self.span.clip(op);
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
            Some(prev) if seq > prev + 1 => {
                let missed = seq - prev - 1;
                self.counters.seq_missed += missed;
                self.comp.skip(missed);
            }
            _ => {}
        }
        self.last_seq = Some(seq);
        self.last_op = op;
        self.counters.samples += 1;
        if let Some(at) = self.enable_at_seq {
            if seq >= at {
                self.comp.set_active(true);
                self.enable_at_seq = None;
            }
        }
        let fk = self.comp.step(op);
        Decision {
            fk,
            u: self.span.clip(op + fk),
            quality: Quality::Good,
        }
    }

    /// The command when no usable OP arrived: f_k = 0, u = the last valid OP, with `quality`.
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

    /// The last accepted seq.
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

    #[test]
    fn enable_at_seq_switches_on_there() {
        let m = Method::ConstantReinforcement { amplitude: 1.0 };
        let mut c = LoopCore::new(&m, 1.0, Span::default(), true, Some(3));
        let fks: Vec<f64> = (0..6).map(|k| c.on_sample(k, 50.0 + k as f64).fk).collect();
        assert_eq!(fks, vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
    }
}
