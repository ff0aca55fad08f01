//! Auto mode's pure state machine (`[loop.auto]`, docs/auto.md): it diagnoses nothing and reads
//! no clock; it sees good samples and assessments and answers with actions for the loop core.
//!
//! ```text
//!             stiction confirmed                settle_periods·T
//!  observing ─────────────────────► compensating ───────────────► evaluating
//!      ▲  (confirm consecutive            (f_k on, transient)          │ evaluate_periods·T
//!      │   assessments, period stable)                                 ▼
//!      │                                  cycle amplitude fell ≥ min_reduction, raw one
//!      │                                  did not rise, travel ≤ max_travel_ratio × before
//!      │                                  ──► kept
//!      │  backoff over                    otherwise: f_k off ──► backoff (backoff_s, doubling)
//!      └──────────────────────────────────────────────────────────┘   or rejected after
//!                                                                     max_rejections
//! ```
//!
//! [`AutoMachine`] sees good samples (control error e = SP − PV and the command u) and
//! [`Assessment`]s distilled from a [`Diagnosis`], and answers with an [`Action`] for the loop core
//! and an [`AutoEventKind`] for the log. Time is the sample count (h s per sample): no clock, no
//! logging, no I/O. The daemon's supervisor (`daemon::auto::AutoLoop`) feeds it and runs the
//! diagnosis; `daemon::auto_log` writes its log lines. Every buffer is allocated in the
//! constructor; per sample nothing allocates.
//!
//! **The window follows the period.** Assessments start once `window` samples are in. While no
//! oscillation is found the window grows with the data, up to `max_window`; once one is found with
//! period T, the window is `window_periods`·T/h samples (at least `window`, at most `max_window`).
//! A stiction verdict counts as a confirmation only from a window that holds `window_periods`
//! periods; until then the status says why (`window_too_short`, `period_too_long`, or why the
//! diagnosis saw no oscillation: [`NoOscillation`]).
//!
//! **The knocker follows the period.** Hägglund's h_k = 5h costs a slow loop far more command travel
//! relative to its own (the loop's travel per sample falls with 1/T, the knocker's does not). The
//! derived pulse interval is h_k = max(5, ⌊T / (40 h)⌋) samples: [`KNOCKER_PULSES_PER_PERIOD`] pulses
//! per period, never more often than h_k = 5h, so the knocker's travel relative to the loop's stays
//! about the same at any period; τ stays 2h. Loops up to T = 200 s keep the paper's h_k = 5h.
//!
//! **The judge.** Right before switch-on and after the settling time, over `evaluate_periods`
//! periods each, the machine measures two amplitudes of e: the *cycle amplitude*, √2 × the
//! standard deviation of e after a two-pole low-pass with corner `lowpass_corner`/T ([`LowPass`]:
//! measurement noise and the compensator's fast ripple mostly removed, the cycle kept), and the
//! *raw amplitude*, √2 × the standard deviation of e itself (the amplitude of a sinusoid; it
//! includes noise and the dither's own ripple). A trial is kept iff the cycle amplitude fell by
//! `min_reduction`, the raw amplitude did not rise, and the travel stayed within budget. Travel is
//! Σ|Δu| per sample of the command the daemon sends (the daemon does not see the stem; for a
//! sticky valve the stem moves less than the command, so this is the conservative side).
//!
//! **A trial that made the cycle grow is not the next trial's yardstick.** When a trial is
//! rejected with a cycle amplitude that grew as much as a kept trial's must fall (before ≤
//! (1 − `min_reduction`) × after: the mirror image of the keep rule), the cycle measured before
//! the next trial may be the one that trial left behind (a knock can restart or enlarge a
//! stick-slip cycle that then outlives the switch-off). The next trial is then judged against the
//! smaller of its own "before" and the rejected trial's (status `judged_against_trial`). The
//! carry holds for that next trial only, and goes on to the one after only if that trial, too,
//! ends with a cycle grown against the yardstick; an input interruption ends it. (An assessment
//! that sees no oscillation does not end it: right after a rejection the window is short, and a
//! slow cycle reads as `too_few_periods`.)

use crate::analysis::oscillation::{NotOscillating, MIN_RECORD_PERIODS};
use crate::compensator::Method;
use crate::config::{AutoApply, AutoConfig};
use crate::diagnosis::{self, Diagnosis, Verdict, Vote};
use serde::{Deserialize, Serialize};

/// Where the supervisor of one loop is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AutoState {
    /// Compensation off; diagnosing the loop every `assess_every` samples.
    Observing,
    /// Compensation on; waiting `settle_periods` periods for the transient to pass.
    Compensating,
    /// Compensation on; measuring amplitudes and travel for `evaluate_periods` periods.
    Evaluating,
    /// Compensation on for good: it reduced the cycle amplitude within the travel budget.
    Kept,
    /// Compensation off after a rejected trial; observing again after the back-off time.
    Backoff,
    /// Compensation off for good: `max_rejections` trials were rejected.
    Rejected,
    /// An operator changed the loop with `stictiond ctl`; auto mode stays out until a reload.
    Manual,
}

impl AutoState {
    /// Name as in status and logs.
    pub fn name(self) -> &'static str {
        crate::names::serde_name(&self)
    }

    /// Whether compensation is on in this state.
    pub fn compensating(self) -> bool {
        matches!(
            self,
            AutoState::Compensating | AutoState::Evaluating | AutoState::Kept
        )
    }
}

/// Why the supervisor is where it is (the last thing that decided).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AutoReason {
    /// The diagnosis window is not full yet.
    FillingWindow,
    /// Last assessment: no regular oscillation.
    NoOscillation,
    /// Last assessment: an oscillation without stiction.
    NotStiction,
    /// Last assessment: inconclusive verdict.
    Inconclusive,
    /// Last assessment: unusable data (constant or non-finite signal).
    UnusableData,
    /// Stiction, but no compensator parameter could be derived (no period or stiction estimate).
    NoEstimate,
    /// Stiction seen in fewer than `confirm` consecutive assessments so far.
    Confirming,
    /// Last assessment: stiction, but OP's cycle amplitude is below `min_op_amplitude`: too
    /// small a cycle to be worth a compensator's valve wear (and too small for a stick-slip cycle
    /// of a valve that needs one).
    OpCycleTooSmall,
    /// Stiction seen again, but the period moved by more than `period_tolerance`: count restarted.
    PeriodChanged,
    /// An oscillation with period T was found, but the window holds fewer than `window_periods`·T/h
    /// samples (it grows as samples come in).
    WindowTooShort,
    /// An oscillation was found whose `window_periods` periods do not fit in `max_window`.
    PeriodTooLong,
    /// Switched on; waiting for the transient.
    Settling,
    /// Measuring the compensated loop.
    Measuring,
    /// Kept: the cycle amplitude fell by at least `min_reduction`, the raw amplitude did not
    /// rise, and the travel stayed within budget.
    Reduced,
    /// Rejected: the cycle amplitude did not fall by `min_reduction`.
    TooLittleReduction,
    /// Rejected: command travel exceeded `max_travel_ratio` × travel before.
    TravelBudgetExceeded,
    /// Rejected: both of the above.
    NoReductionAndTravelExceeded,
    /// Rejected: the cycle amplitude fell enough within the travel budget, but the raw
    /// amplitude (√2·σ of the unfiltered control error) rose: the compensator added variability.
    RawAmplitudeRose,
    /// Trial aborted: the input went stale or its publisher restarted.
    InputInterrupted,
    /// `stictiond ctl` changed the loop.
    OperatorOverride,
}

impl AutoReason {
    /// Name as in status and logs.
    pub fn name(self) -> &'static str {
        crate::names::serde_name(&self)
    }
}

/// Why the last assessment saw no oscillation, from the diagnosis's oscillation gate (the ACF
/// regularity test of Thornhill et al. 2003, docs/diagnosis.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoOscillation {
    /// Too few periods in the window: the ACF has too few zero crossings to read a period from.
    TooFewPeriods,
    /// The periods read from the ACF spread too much (regularity r ≤ 1).
    Irregular,
    /// Regular, but the ACF at one period is within the noise band (≤ 3/√N).
    BuriedInNoise,
}

impl NoOscillation {
    /// Name as in status and logs.
    pub fn name(self) -> &'static str {
        crate::names::serde_name(&self)
    }

    /// Why, from the regularity `r` of the gate (`None`: the test found no period).
    pub fn of(r: Option<f64>) -> NoOscillation {
        match r {
            None => NoOscillation::TooFewPeriods,
            Some(r) if r <= crate::analysis::oscillation::REGULARITY_THRESHOLD => {
                NoOscillation::Irregular
            }
            Some(_) => NoOscillation::BuriedInNoise,
        }
    }

    /// The band-pass gate's reason ([`crate::analysis::oscillation::detect`]) in these terms:
    /// a peak not significant against red noise is buried in noise.
    pub fn of_gate(why: NotOscillating) -> NoOscillation {
        match why {
            NotOscillating::TooFewPeriods => NoOscillation::TooFewPeriods,
            NotOscillating::Irregular => NoOscillation::Irregular,
            NotOscillating::BuriedInNoise | NotOscillating::RedNoise => {
                NoOscillation::BuriedInNoise
            }
        }
    }
}

/// Knocker pulses per oscillation period the derived pulse interval keeps at least (h_k =
/// max(5h, ⌊T / 40⌋)). Chosen on six simulated slow loops (docs/auto.md, "The knocker on slow
/// loops"): 16 and 30 were too sparse to reduce two of them by 20 %; 60 and the fixed h_k = 5h
/// exceeded the travel budget on noise-free slow loops.
pub const KNOCKER_PULSES_PER_PERIOD: f64 = 40.0;

/// Floor of the derived knocker amplitude, as a fraction of the OP cycle's amplitude (half
/// peak-to-peak): a = max(d/2, ½·A_op). Hägglund (2002) and the seed paper set a = d/2 with d the
/// stiction band. In a stick-slip limit cycle OP must cross the whole band between two stops of the
/// stem (for the Choudhury model an input movement of exactly S after a reversal), so its
/// peak-to-peak 2·A_op is S plus the overshoot: S ≤ 2·A_op. The floor takes d = A_op, i.e. it
/// assumes the band is at least half of the OP swing (overshoot ≤ S). Fixed a priori from that
/// argument, not fitted on a loop. It matters when the ellipse width d (a fit at the measured
/// period) collapses, e.g. when the period read is a harmonic of the cycle (docs/auto.md, "The
/// knocker's amplitude").
pub const KNOCKER_OP_FRACTION: f64 = 0.5;

/// What one assessment found, in the units of the diagnosis (s, % and PV units). No heap data.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Evidence {
    /// The verdict.
    pub verdict: Verdict,
    /// Why (from the diagnosis).
    pub diagnosis: diagnosis::Reason,
    /// Indices voting stiction and no stiction.
    pub votes: [usize; 2],
    /// Score in [−1, 1] the verdict came from: 2P − 1 for the learned design (P = P(stiction)),
    /// the weighted evidence score for the rule-based ones (stiction at ≥ the threshold, no
    /// stiction at ≤ its negative; `None` unless the loop oscillates).
    pub score: Option<f64>,
    /// Samples diagnosed (the assessment window).
    pub window: usize,
    /// ACF regularity r of the control error (oscillating if > 1).
    pub regularity: Option<f64>,
    /// Period read from the ACF, s, also when the loop was judged not oscillating.
    pub acf_period_s: Option<f64>,
    /// Oscillation period, s.
    pub period_s: Option<f64>,
    /// PV amplitude, half peak-to-peak per cycle (mean), PV units.
    pub pv_amplitude: Option<f64>,
    /// OP amplitude, half peak-to-peak per cycle (mean), %.
    pub op_amplitude: Option<f64>,
    /// Apparent stiction (OP–PV ellipse width), %.
    pub apparent_stiction: Option<f64>,
    /// He et al. curve-fit stiction index SI.
    pub si: Option<f64>,
    /// Horch cross-correlation phase Δφ, rad.
    pub ccf_phase: Option<f64>,
    /// Horch second-difference camel gain (integrating loops).
    pub camel_gain: Option<f64>,
    /// Harmonic phase coupling vote.
    pub coupling: Option<Vote>,
    /// Why the band-pass gate (learned design) judged the window not oscillating; the status
    /// reason then comes from it rather than from `regularity`.
    pub gate_why_not: Option<NoOscillation>,
    /// The cycle's period, s, when the gate judged the window too short for it (its
    /// `samples_needed` over [`MIN_RECORD_PERIODS`]); the period read may then be a harmonic's.
    pub too_slow_period_s: Option<f64>,
}

/// An assessment as the state machine sees it: the evidence and the recommended compensators.
#[derive(Debug, Clone, PartialEq)]
pub struct Assessment {
    /// What was found.
    pub evidence: Evidence,
    /// Recommended knocker (stiction verdicts with an estimate only).
    pub knocker: Option<Method>,
    /// Recommended sinusoid (stiction verdicts with an estimate only).
    pub sinusoid: Option<Method>,
}

impl Assessment {
    /// Distils a diagnosis.
    pub fn of(d: &Diagnosis) -> Assessment {
        let o = &d.oscillation;
        Assessment {
            evidence: Evidence {
                verdict: d.verdict,
                diagnosis: d.reason,
                votes: d.votes,
                score: d.score,
                window: d.samples,
                regularity: o.regularity.map(|r| r.r),
                // The regularity's period is in samples of the series analysed (block-averaged
                // by `decimation` for a long window).
                acf_period_s: o
                    .regularity
                    .map(|r| r.period * d.decimation as f64 * d.sample_time),
                period_s: o.period_s.map(|p| p.value),
                pv_amplitude: o.pv.map(|c| c.amplitude.value),
                op_amplitude: o.op.map(|c| c.amplitude.value),
                apparent_stiction: d.apparent_stiction.map(|s| s.width),
                si: d.indices.curve_fit.map(|i| i.result.fit.si),
                ccf_phase: d.indices.cross_correlation.map(|i| i.result.phase),
                camel_gain: d.indices.second_difference.map(|i| i.result.camel_gain),
                coupling: d.indices.coupling.map(|i| i.vote),
                gate_why_not: o
                    .detection
                    .and_then(|x| x.why_not)
                    .map(NoOscillation::of_gate),
                too_slow_period_s: o
                    .detection
                    .filter(|x| x.why_not == Some(NotOscillating::TooFewPeriods))
                    .and_then(|x| x.samples_needed)
                    .map(|s| s as f64 * d.decimation as f64 * d.sample_time / MIN_RECORD_PERIODS),
            },
            knocker: d.recommendation.as_ref().map(|r| r.knocker.clone()),
            sinusoid: d.recommendation.as_ref().map(|r| r.sinusoid.clone()),
        }
    }
}

/// PV amplitude and travel over a span of samples.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Measure {
    /// Cycle amplitude, the one the trial is judged on: √2 × standard deviation of the control
    /// error after the judge's [`LowPass`], divided by the filter's gain at the confirmed period
    /// (so a sine at T reads its amplitude), PV units. With `lowpass_corner = 0` it is
    /// [`Measure::pv_amp_raw`].
    pub pv_amp: f64,
    /// √2 × standard deviation of the raw control error (noise, dither ripple and all), PV units.
    pub pv_amp_raw: f64,
    /// Σ|Δu| per sample of the command, %.
    pub travel: f64,
    /// Samples measured.
    pub samples: u64,
}

/// Streaming mean/variance (Welford) of one signal. O(1), no allocation.
#[derive(Debug, Clone, Copy)]
struct Welford {
    mean: f64,
    m2: f64,
}

impl Welford {
    const EMPTY: Welford = Welford { mean: 0.0, m2: 0.0 };

    /// Adds `x` as the `n`-th sample (n ≥ 1).
    fn push(&mut self, n: u64, x: f64) {
        let d = x - self.mean;
        self.mean += d / n as f64;
        self.m2 += d * (x - self.mean);
    }

    /// √2 × standard deviation over `n` samples (0 for none).
    fn amp(&self, n: u64) -> f64 {
        if n > 0 {
            (2.0 * self.m2 / n as f64).sqrt()
        } else {
            0.0
        }
    }
}

/// Raw and low-passed amplitude and travel of one span. O(1), no allocation.
#[derive(Debug, Clone, Copy)]
struct Acc {
    n: u64,
    raw: Welford,
    low: Welford,
    travel: f64,
    steps: u64,
    last_u: f64,
}

impl Acc {
    const EMPTY: Acc = Acc {
        n: 0,
        raw: Welford::EMPTY,
        low: Welford::EMPTY,
        travel: 0.0,
        steps: 0,
        last_u: f64::NAN,
    };

    /// One sample: raw control error `e`, its low-passed value `low`, command `u`.
    fn push(&mut self, e: f64, low: f64, u: f64) {
        self.n += 1;
        self.raw.push(self.n, e);
        self.low.push(self.n, low);
        if self.last_u.is_finite() {
            self.travel += (u - self.last_u).abs();
            self.steps += 1;
        }
        self.last_u = u;
    }

    fn measure(&self) -> Measure {
        Measure {
            pv_amp: self.low.amp(self.n),
            pv_amp_raw: self.raw.amp(self.n),
            travel: if self.steps > 0 {
                self.travel / self.steps as f64
            } else {
                0.0
            },
            samples: self.n,
        }
    }
}

/// The judge's low-pass: two identical first-order sections y += α(x − y) in series (a
/// critically damped two-pole filter) with corner `lowpass_corner`/T, T the confirmed period.
/// Its output is divided by its gain at T, so a sine at T reads its own amplitude. O(1) per
/// sample, two numbers of state.
///
/// Why this filter: the control error of a noisy sticky loop is a slow cycle plus broadband noise
/// (PV measurement noise enters e directly) plus, once compensated, the compensator's fast ripple.
/// Only the cycle is what the trial should reduce. With the default corner 5/T (α = 1 −
/// e^(−2π·5h/T)), relative to the gain at T: a sine at T/2 keeps 0.90, at T/3 0.77 (a stiction
/// cycle's harmonics count less, and a cycle that the compensator speeds up reads ≤ 10 % low at
/// T/2); the sinusoid dither at 8/T passes 0.29, knocker pulses at 40/T about 0.016; white
/// noise keeps σ × 0.13 at T = 483 h (×0.09 at 1000 h, ×0.32 at 83 h), against ×1 for the raw
/// √2·σ. A moving average over T/10 would attenuate noise alike (×0.14 at 483 h) but needs the
/// last T/10 samples during the trial, when the history ring is not written.
///
/// The filter runs continuously from the start of the history through the settling time into
/// the measurement (it is started at the history's mean), so its start transient (time constant
/// T/(2π·corner) ≈ T/31) has died out long before either span is measured, and "before" and
/// "after" see the same filter in the same steady state.
#[derive(Debug, Clone, Copy)]
struct LowPass {
    alpha: f64,
    gain: f64,
    y1: f64,
    y2: f64,
}

impl LowPass {
    /// No filtering (the raw judge).
    const OFF: LowPass = LowPass {
        alpha: 1.0,
        gain: 1.0,
        y1: 0.0,
        y2: 0.0,
    };

    /// The filter for `corner`/T (0: none) at sample time `h`, started at `x0`.
    fn new(corner: f64, period_s: f64, h: f64, x0: f64) -> LowPass {
        if !(corner > 0.0 && period_s > 0.0 && h > 0.0) {
            return LowPass {
                y1: x0,
                y2: x0,
                ..LowPass::OFF
            };
        }
        let alpha = 1.0 - (-std::f64::consts::TAU * corner * h / period_s).exp();
        let (beta, w) = (1.0 - alpha, std::f64::consts::TAU * h / period_s);
        // |α / (1 − β e^{−jω})|² = the amplitude gain of the two sections at T.
        let gain = alpha * alpha / (1.0 - 2.0 * beta * w.cos() + beta * beta);
        LowPass {
            alpha,
            gain: if gain.is_finite() && gain > 0.0 {
                gain
            } else {
                1.0
            },
            y1: x0,
            y2: x0,
        }
    }

    /// Filters one sample; returns the output divided by the gain at T.
    fn push(&mut self, x: f64) -> f64 {
        self.y1 += self.alpha * (x - self.y1);
        self.y2 += self.alpha * (self.y1 - self.y2);
        self.y2 / self.gain
    }
}

/// The judge's two amplitudes of `x[from..]` for a cycle of period `period_s` at sample time `h`
/// s: (cycle amplitude with the low-pass of corner `lowpass_corner`/T, raw √2·σ), as
/// [`Measure::pv_amp`] and [`Measure::pv_amp_raw`]. The low-pass runs over all of `x` (started at
/// its mean), so samples before `from` warm it up, as the history does for the trial's "before".
/// For offline checks of a recorded signal (e.g. a plant's PV in the HIL tests); allocation-free.
pub fn amplitudes(
    x: &[f64],
    from: usize,
    lowpass_corner: f64,
    period_s: f64,
    h: f64,
) -> (f64, f64) {
    let mut mean = Welford::EMPTY;
    for (i, &v) in x.iter().enumerate() {
        mean.push(i as u64 + 1, v);
    }
    let mut lp = LowPass::new(lowpass_corner, period_s, h, mean.mean);
    let mut acc = Acc::EMPTY;
    for (i, &v) in x.iter().enumerate() {
        let low = lp.push(v);
        if i >= from {
            acc.push(v, low, 0.0);
        }
    }
    let m = acc.measure();
    (m.pv_amp, m.pv_amp_raw)
}

/// What the loop core should do after a supervisor step.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Nothing.
    None,
    /// Switch this method on (bumpless: it starts at phase 0 with the next sample).
    SwitchOn(Method),
    /// Switch compensation off (f_k = 0 from the next sample) and return to the configured method.
    SwitchOff,
}

/// Something worth a log line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AutoEventKind {
    /// An assessment ran (debug level; rate-limited).
    Assessed,
    /// Stiction confirmed; compensation switched on.
    SwitchedOn,
    /// Settling time over; measuring.
    Measuring,
    /// Trial passed; compensation kept.
    Kept,
    /// Trial failed; compensation switched off (back-off or given up).
    Rejected,
    /// Trial aborted by an input interruption; compensation switched off.
    Aborted,
    /// Back-off over; observing again.
    Retrying,
}

/// The result of one supervisor step.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// For the loop core.
    pub action: Action,
    /// For the log.
    pub event: Option<AutoEventKind>,
}

impl Step {
    /// No action, no event.
    pub const NONE: Step = Step {
        action: Action::None,
        event: None,
    };

    fn event(kind: AutoEventKind) -> Step {
        Step {
            action: Action::None,
            event: Some(kind),
        }
    }
}

/// An auto-mode transition (or, at debug level, an assessment) worth a log line, with its evidence.
#[derive(Debug, Clone, PartialEq)]
pub struct AutoEvent {
    /// Loop id.
    pub loop_id: u32,
    /// Seq of the sample that triggered it.
    pub seq: u64,
    /// What happened.
    pub kind: AutoEventKind,
    /// The loop's auto status right after it (verdict, evidence, parameters, before/after).
    pub status: AutoStatus,
}

/// Auto mode of one loop as shown by `stictiond status` (`loops[i].auto`). No heap data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AutoStatus {
    /// State.
    pub state: AutoState,
    /// Why.
    pub reason: AutoReason,
    /// Compensator this loop tries.
    pub apply: AutoApply,
    /// Verdict of the last assessment.
    pub verdict: Option<Verdict>,
    /// Assessments run.
    pub assessments: u64,
    /// Consecutive stiction assessments so far.
    pub confirmations: u32,
    /// Trials (switch-ons) so far.
    pub trials: u32,
    /// Trials rejected so far.
    pub rejections: u32,
    /// Oscillation period the current or last trial was derived from, s.
    pub period_s: Option<f64>,
    /// Cycle amplitude before switch-on, the judged one ([`Measure::pv_amp`]: √2·σ of SP − PV
    /// after the judge's low-pass, scaled to read a sine at T), PV units.
    pub pv_amp_before: Option<f64>,
    /// Cycle amplitude with compensation, after settling (as `pv_amp_before`).
    pub pv_amp_after: Option<f64>,
    /// Raw amplitude before switch-on (√2·σ of the unfiltered SP − PV), PV units.
    pub pv_amp_raw_before: Option<f64>,
    /// Raw amplitude with compensation, after settling.
    pub pv_amp_raw_after: Option<f64>,
    /// Command travel per sample before switch-on, %.
    pub travel_before: Option<f64>,
    /// Command travel per sample with compensation, %.
    pub travel_after: Option<f64>,
    /// The trial whose "before" (`pv_amp_before`, `pv_amp_raw_before`, `travel_before`) the
    /// current or last trial is judged against: itself, or an earlier trial when the trial before
    /// it was rejected with a grown cycle (module documentation).
    #[serde(default)]
    pub judged_against_trial: Option<u32>,
    /// Cycle amplitude measured right before the current or last trial's switch-on (equal to
    /// `pv_amp_before` unless `judged_against_trial` is an earlier trial).
    #[serde(default)]
    pub pv_amp_at_switch_on: Option<f64>,
    /// Compensator parameters of the current or last trial.
    pub params: Option<Method>,
    /// Samples left in the current timed state (settling, measuring, back-off).
    pub samples_left: Option<u64>,
    /// What the last assessment found.
    pub evidence: Option<Evidence>,
    /// Why the last assessment saw no oscillation (`None` if it did, or none ran).
    pub no_oscillation: Option<NoOscillation>,
    /// Samples diagnosed by the last assessment.
    pub window: Option<u64>,
    /// Samples the window must hold for the period last seen (`window_periods`·T/h).
    pub window_needed: Option<u64>,
    /// Largest window, samples.
    pub max_window: u64,
    /// Samples in the history now (the next assessment diagnoses at most this many).
    pub samples: u64,
    /// Period last seen (the oscillating period, or the one the ACF read), s.
    pub period_seen_s: Option<f64>,
    /// Duration of the last assessment, µs.
    pub assess_us_last: Option<f64>,
    /// Longest assessment so far, µs.
    pub assess_us_max: Option<f64>,
}

impl AutoStatus {
    /// Cycle amplitude reduction of the last trial, fraction (1 − after/before).
    pub fn reduction(&self) -> Option<f64> {
        match (self.pv_amp_before, self.pv_amp_after) {
            (Some(b), Some(a)) if b > 0.0 => Some(1.0 - a / b),
            _ => None,
        }
    }

    /// Raw amplitude reduction of the last trial, fraction (1 − after/before).
    pub fn raw_reduction(&self) -> Option<f64> {
        match (self.pv_amp_raw_before, self.pv_amp_raw_after) {
            (Some(b), Some(a)) if b > 0.0 => Some(1.0 - a / b),
            _ => None,
        }
    }

    /// Travel ratio of the last trial (after / before).
    pub fn travel_ratio(&self) -> Option<f64> {
        match (self.travel_before, self.travel_after) {
            (Some(b), Some(a)) if b > 0.0 => Some(a / b),
            _ => None,
        }
    }
}

/// Largest |SP − PV| auto mode takes: the squares the judge sums over up to a million samples
/// stay finite (√(f64::MAX / 10⁶) ≈ 1.3e151); no process variable comes near it.
pub const MAX_ABS_ERROR: f64 = 1e150;

/// Whether a sample with control error `e` (SP − PV, which can overflow although SP and PV are
/// finite) and command `u` can be used: `u` finite, |e| ≤ [`MAX_ABS_ERROR`].
pub fn usable(e: f64, u: f64) -> bool {
    e.abs() <= MAX_ABS_ERROR && u.is_finite()
}

/// The pure state machine of one loop (see the module documentation).
#[derive(Debug, Clone)]
pub struct AutoMachine {
    cfg: AutoConfig,
    h: f64,
    stagger: u64,
    state: AutoState,
    reason: AutoReason,
    // Observation epoch: samples since the window was last reset.
    observed: u64,
    since_assess: u64,
    confirmations: u32,
    last_period_s: Option<f64>,
    last: Option<Evidence>,
    assessments: u64,
    reset_window: bool,
    // Window rule: the next assessment diagnoses min(target, len) samples.
    target: u64,
    needed: Option<u64>,
    seen_period_s: Option<f64>,
    assessed_window: Option<u64>,
    no_oscillation: Option<NoOscillation>,
    // History of (e, u) for the "before" measurement, `max_window` samples.
    hist_e: Vec<f64>,
    hist_u: Vec<f64>,
    head: usize,
    len: usize,
    // Trial.
    period_s: Option<f64>,
    params: Option<Method>,
    // The judged "before" (this trial's own, or a carried earlier one) and the trial it is from.
    before: Option<Measure>,
    judged_against: Option<u32>,
    // Measured right before this trial's switch-on.
    at_switch_on: Option<Measure>,
    // After a trial rejected with a grown cycle: its judged "before", for the next trial.
    carried: Option<(Measure, u32)>,
    after: Option<Measure>,
    eval_len: u64,
    left: u64,
    acc: Acc,
    // The judge's low-pass, set at confirmation, run through settling and measuring.
    lp: LowPass,
    trials: u32,
    rejections: u32,
}

impl AutoMachine {
    /// A machine for a validated `cfg` at sample time `h` s. `stagger` (samples, reduced modulo
    /// `assess_every`) delays this loop's assessments so that loops started together do not all
    /// assess in the same tick.
    pub fn new(cfg: &AutoConfig, h: f64, stagger: u64) -> AutoMachine {
        let w = cfg.max_window().max(cfg.window).max(1) as usize;
        AutoMachine {
            cfg: *cfg,
            h,
            stagger: stagger % cfg.assess_every.max(1) as u64,
            state: AutoState::Observing,
            reason: AutoReason::FillingWindow,
            observed: 0,
            since_assess: cfg.assess_every as u64,
            confirmations: 0,
            last_period_s: None,
            last: None,
            assessments: 0,
            reset_window: false,
            target: cfg.window as u64,
            needed: None,
            seen_period_s: None,
            assessed_window: None,
            no_oscillation: None,
            hist_e: vec![0.0; w],
            hist_u: vec![0.0; w],
            head: 0,
            len: 0,
            period_s: None,
            params: None,
            before: None,
            judged_against: None,
            at_switch_on: None,
            carried: None,
            after: None,
            eval_len: 0,
            left: 0,
            acc: Acc::EMPTY,
            lp: LowPass::OFF,
            trials: 0,
            rejections: 0,
        }
    }

    /// The state.
    pub fn state(&self) -> AutoState {
        self.state
    }

    /// The reason.
    pub fn reason(&self) -> AutoReason {
        self.reason
    }

    /// Whether the diagnoser should be fed this sample (compensation off).
    pub fn observing(&self) -> bool {
        matches!(self.state, AutoState::Observing | AutoState::Backoff)
    }

    /// Whether an assessment is due now.
    pub fn wants_assessment(&self) -> bool {
        self.state == AutoState::Observing
            && self.observed >= self.cfg.window as u64 + self.stagger
            && self.since_assess >= self.cfg.assess_every as u64
    }

    /// Samples the next assessment should diagnose: the newest `min(target, history)` samples,
    /// where the target follows the period (see the module documentation).
    pub fn assess_window(&self) -> usize {
        (self.target as usize).min(self.len)
    }

    /// Samples `window_periods` periods of `period_s` take.
    fn needed_for(&self, period_s: f64) -> u64 {
        (self.cfg.window_periods * period_s / self.h)
            .ceil()
            .max(1.0) as u64
    }

    /// True once after the observation window was reset (the diagnoser must forget its window).
    pub fn take_reset(&mut self) -> bool {
        std::mem::take(&mut self.reset_window)
    }

    fn samples(&self, seconds: f64) -> u64 {
        (seconds / self.h).round().max(0.0) as u64
    }

    fn reset_observation(&mut self) {
        self.observed = 0;
        self.since_assess = self.cfg.assess_every as u64;
        self.confirmations = 0;
        self.last_period_s = None;
        self.head = 0;
        self.len = 0;
        self.reset_window = true;
        self.target = self.cfg.window as u64;
    }

    fn remember(&mut self, e: f64, u: f64) {
        let cap = self.hist_e.len();
        self.hist_e[self.head] = e;
        self.hist_u[self.head] = u;
        self.head = (self.head + 1) % cap;
        self.len = (self.len + 1).min(cap);
    }

    /// Amplitudes and travel of the newest `n` remembered samples, for a trial at period
    /// `period_s`. Sets up the judge's low-pass and runs it over the whole history (started at
    /// its mean), so it is warm when the measured span begins and it continues, in the same
    /// state, into the settling time. O(history), once per trial.
    fn measure_history(&mut self, n: usize, period_s: f64) -> Measure {
        let cap = self.hist_e.len();
        let n = n.min(self.len);
        let first = (self.head + cap - self.len) % cap;
        let mut mean = Welford::EMPTY;
        for i in 0..self.len {
            mean.push(i as u64 + 1, self.hist_e[(first + i) % cap]);
        }
        self.lp = LowPass::new(self.cfg.lowpass_corner, period_s, self.h, mean.mean);
        let mut acc = Acc::EMPTY;
        for i in 0..self.len {
            let j = (first + i) % cap;
            let low = self.lp.push(self.hist_e[j]);
            if i >= self.len - n {
                acc.push(self.hist_e[j], low, self.hist_u[j]);
            }
        }
        acc.measure()
    }

    /// One good sample: control error `e` = SP − PV and the command `u` sent for it. A sample
    /// that is not [`usable`] is ignored: it would poison the history, the judge's low-pass and
    /// its amplitudes for good.
    pub fn on_sample(&mut self, e: f64, u: f64) -> Step {
        if !usable(e, u) {
            return Step::NONE;
        }
        match self.state {
            AutoState::Observing | AutoState::Backoff => {
                self.remember(e, u);
                self.observed += 1;
                self.since_assess += 1;
                if self.state == AutoState::Backoff {
                    self.left = self.left.saturating_sub(1);
                    if self.left == 0 {
                        self.state = AutoState::Observing;
                        self.since_assess = 0;
                        return Step::event(AutoEventKind::Retrying);
                    }
                }
                Step::NONE
            }
            AutoState::Compensating => {
                self.lp.push(e);
                self.left = self.left.saturating_sub(1);
                if self.left == 0 {
                    self.start_measuring();
                    return Step::event(AutoEventKind::Measuring);
                }
                Step::NONE
            }
            AutoState::Evaluating => {
                let low = self.lp.push(e);
                self.acc.push(e, low, u);
                self.left = self.left.saturating_sub(1);
                if self.acc.n >= self.eval_len {
                    return self.conclude();
                }
                Step::NONE
            }
            AutoState::Kept | AutoState::Rejected | AutoState::Manual => Step::NONE,
        }
    }

    fn start_measuring(&mut self) {
        self.state = AutoState::Evaluating;
        self.reason = AutoReason::Measuring;
        self.acc = Acc::EMPTY;
        self.left = self.eval_len;
    }

    fn conclude(&mut self) -> Step {
        let after = self.acc.measure();
        self.after = Some(after);
        let before = self.before.unwrap_or(after);
        let reduced = after.pv_amp <= (1.0 - self.cfg.min_reduction) * before.pv_amp;
        // A grown cycle may outlive the switch-off: the next trial must beat this yardstick too.
        // Grown is the mirror image of reduced (before ≤ (1 − min_reduction)·after), so that the
        // cycle-to-cycle spread of a noisy loop does not count as growth.
        let grew = before.pv_amp <= (1.0 - self.cfg.min_reduction) * after.pv_amp;
        self.carried = grew.then_some((before, self.judged_against.unwrap_or(self.trials)));
        let travel_ok = after.travel <= self.cfg.max_travel_ratio * before.travel;
        // The cycle may fall while the compensator adds fast variability (its own PV ripple)
        // that the low-pass does not see: the raw amplitude must not rise.
        let raw_ok = after.pv_amp_raw <= before.pv_amp_raw;
        self.left = 0;
        if reduced && travel_ok && raw_ok {
            self.state = AutoState::Kept;
            self.reason = AutoReason::Reduced;
            return Step::event(AutoEventKind::Kept);
        }
        self.reason = match (reduced, travel_ok) {
            (true, true) => AutoReason::RawAmplitudeRose,
            (false, true) => AutoReason::TooLittleReduction,
            (true, false) => AutoReason::TravelBudgetExceeded,
            (false, false) => AutoReason::NoReductionAndTravelExceeded,
        };
        self.rejections += 1;
        self.reset_observation();
        if self.rejections >= self.cfg.max_rejections {
            self.state = AutoState::Rejected;
        } else {
            let doubling = 1u64 << (self.rejections - 1).min(20);
            self.left = self
                .samples(self.cfg.backoff_s)
                .saturating_mul(doubling)
                .max(1);
            self.state = AutoState::Backoff;
        }
        Step {
            action: Action::SwitchOff,
            event: Some(AutoEventKind::Rejected),
        }
    }

    /// The compensator this machine would switch on for `a`, amplitude clipped to `max_amplitude`.
    pub fn derive(&self, a: &Assessment) -> Option<Method> {
        let m = match self.cfg.apply {
            AutoApply::Knocker => a.knocker.clone()?,
            AutoApply::Sinusoid => a.sinusoid.clone()?,
        };
        // Not f64::min, which would turn a NaN amplitude into max_amplitude: NaN stays NaN and
        // fails validation.
        let clip = |x: f64| {
            if x > self.cfg.max_amplitude {
                self.cfg.max_amplitude
            } else {
                x
            }
        };
        let m = match m {
            Method::Knocker {
                amplitude,
                pulse_width,
                pulse_interval,
            } => {
                // At least KNOCKER_PULSES_PER_PERIOD pulses per period, never more often than
                // recommended (h_k = 5h).
                let per_period = a
                    .evidence
                    .period_s
                    .filter(|t| t.is_finite() && *t > 0.0)
                    .map_or(0.0, |t| (t / (self.h * KNOCKER_PULSES_PER_PERIOD)).floor());
                // At least KNOCKER_OP_FRACTION of the OP cycle's amplitude (the band that OP
                // crosses between two stops); a non-finite estimate stays invalid.
                let floor = a
                    .evidence
                    .op_amplitude
                    .filter(|x| x.is_finite() && *x > 0.0)
                    .map_or(0.0, |x| KNOCKER_OP_FRACTION * x);
                let amplitude = if amplitude.is_finite() {
                    amplitude.max(floor)
                } else {
                    amplitude
                };
                Method::Knocker {
                    amplitude: clip(amplitude),
                    pulse_width,
                    pulse_interval: pulse_interval.max(per_period.min(1e6) as u32),
                }
            }
            Method::Sinusoid {
                amplitude,
                omega,
                multiplier,
                period,
            } => Method::Sinusoid {
                amplitude: clip(amplitude),
                omega,
                multiplier,
                period,
            },
            other => other,
        };
        // As a daemon loop's config and `ctl` check it (docs/config.md), but against the clipped
        // amplitude: a sinusoid's phase step ω·h must be at most π (else it aliases).
        (m.validate_for(self.h, self.cfg.max_amplitude).is_ok() && m.amplitude() > 0.0).then_some(m)
    }

    /// One assessment (call only when [`AutoMachine::wants_assessment`]).
    pub fn on_assessment(&mut self, a: &Assessment) -> Step {
        self.assessments += 1;
        self.since_assess = 0;
        let ev = a.evidence;
        self.last = Some(ev);
        let assessed = Step::event(AutoEventKind::Assessed);
        // The window rule: an oscillating period sets the window; without one it grows.
        let oscillating = ev.diagnosis == diagnosis::Reason::Votes;
        let window = ev.window as u64;
        self.assessed_window = Some(window);
        self.seen_period_s = ev
            .too_slow_period_s
            .or(ev.period_s)
            .or(ev.acf_period_s)
            .filter(|t| t.is_finite() && *t > 0.0);
        self.needed = self.seen_period_s.map(|t| self.needed_for(t));
        let max = self.cfg.max_window() as u64;
        // The window never shrinks while observing: a noisy cycle seen once in a long window
        // is not lost by diagnosing a shorter one next time.
        self.target = match (oscillating, self.needed) {
            (true, Some(n)) => n.clamp(self.cfg.window as u64, max).max(self.target),
            _ => max,
        };
        self.no_oscillation = (ev.diagnosis == diagnosis::Reason::NoOscillation)
            .then(|| ev.gate_why_not.unwrap_or(NoOscillation::of(ev.regularity)));
        if self.state != AutoState::Observing {
            return assessed;
        }
        if let (true, Some(n)) = (oscillating, self.needed) {
            if n > window {
                self.confirmations = 0;
                self.reason = if n > max {
                    AutoReason::PeriodTooLong
                } else {
                    AutoReason::WindowTooShort
                };
                return assessed;
            }
        }
        match ev.verdict {
            Verdict::Stiction => {}
            Verdict::NoStiction => {
                self.confirmations = 0;
                self.reason = if ev.diagnosis == diagnosis::Reason::NoOscillation {
                    AutoReason::NoOscillation
                } else {
                    AutoReason::NotStiction
                };
                return assessed;
            }
            Verdict::Inconclusive => {
                self.confirmations = 0;
                self.reason = if ev.diagnosis == diagnosis::Reason::Votes {
                    AutoReason::Inconclusive
                } else {
                    AutoReason::UnusableData
                };
                return assessed;
            }
        }
        if ev
            .op_amplitude
            .is_some_and(|x| x.is_nan() || x < self.cfg.min_op_amplitude)
        {
            self.confirmations = 0;
            self.reason = AutoReason::OpCycleTooSmall;
            return assessed;
        }
        let (Some(period), Some(method)) = (ev.period_s.filter(|t| *t > 0.0), self.derive(a))
        else {
            self.confirmations = 0;
            self.reason = AutoReason::NoEstimate;
            return assessed;
        };
        self.reason = AutoReason::Confirming;
        if let Some(prev) = self.last_period_s.filter(|_| self.confirmations > 0) {
            if (period - prev).abs() > self.cfg.period_tolerance * prev {
                self.confirmations = 0;
                self.reason = AutoReason::PeriodChanged;
            }
        }
        self.confirmations += 1;
        self.last_period_s = Some(period);
        if self.confirmations < self.cfg.confirm {
            return assessed;
        }
        // Confirmed: measure "before" over the same span the trial will be measured on.
        let span = self.samples(self.cfg.evaluate_periods * period).max(2);
        let span = span.min(self.len as u64);
        let measured = self.measure_history(span as usize, period);
        self.trials += 1;
        let (before, against) = match self.carried.take() {
            Some((m, k)) if m.pv_amp < measured.pv_amp => (m, k),
            _ => (measured, self.trials),
        };
        self.before = Some(before);
        self.judged_against = Some(against);
        self.at_switch_on = Some(measured);
        self.after = None;
        self.eval_len = span;
        self.period_s = Some(period);
        self.params = Some(method.clone());
        self.state = AutoState::Compensating;
        self.reason = AutoReason::Settling;
        self.left = self.samples(self.cfg.settle_periods * period);
        if self.left == 0 {
            self.start_measuring();
        }
        Step {
            action: Action::SwitchOn(method),
            event: Some(AutoEventKind::SwitchedOn),
        }
    }

    /// The input was interrupted (went stale, or its publisher restarted): the window restarts;
    /// a running trial is aborted (not counted as a rejection).
    pub fn on_interruption(&mut self) -> Step {
        // A hole in the input: what the loop did before it is no yardstick.
        self.carried = None;
        match self.state {
            AutoState::Observing | AutoState::Backoff => {
                self.reset_observation();
                if self.state == AutoState::Observing {
                    self.reason = AutoReason::FillingWindow;
                }
                Step::NONE
            }
            AutoState::Compensating | AutoState::Evaluating => {
                self.reset_observation();
                self.state = AutoState::Observing;
                self.reason = AutoReason::InputInterrupted;
                self.left = 0;
                Step {
                    action: Action::SwitchOff,
                    event: Some(AutoEventKind::Aborted),
                }
            }
            AutoState::Kept | AutoState::Rejected | AutoState::Manual => Step::NONE,
        }
    }

    /// An operator took the loop over: auto mode stops acting on it.
    pub fn set_manual(&mut self) {
        self.state = AutoState::Manual;
        self.reason = AutoReason::OperatorOverride;
        self.left = 0;
    }

    /// The status (no heap data).
    pub fn status(&self) -> AutoStatus {
        AutoStatus {
            state: self.state,
            reason: self.reason,
            apply: self.cfg.apply,
            verdict: self.last.map(|e| e.verdict),
            assessments: self.assessments,
            confirmations: self.confirmations,
            trials: self.trials,
            rejections: self.rejections,
            period_s: self.period_s,
            pv_amp_before: self.before.map(|m| m.pv_amp),
            pv_amp_after: self.after.map(|m| m.pv_amp),
            pv_amp_raw_before: self.before.map(|m| m.pv_amp_raw),
            pv_amp_raw_after: self.after.map(|m| m.pv_amp_raw),
            travel_before: self.before.map(|m| m.travel),
            travel_after: self.after.map(|m| m.travel),
            judged_against_trial: self.judged_against,
            pv_amp_at_switch_on: self.at_switch_on.map(|m| m.pv_amp),
            params: self.params.clone(),
            samples_left: matches!(
                self.state,
                AutoState::Compensating | AutoState::Evaluating | AutoState::Backoff
            )
            .then_some(self.left),
            evidence: self.last,
            no_oscillation: self.no_oscillation,
            window: self.assessed_window,
            window_needed: self.needed,
            max_window: self.cfg.max_window() as u64,
            samples: self.len as u64,
            period_seen_s: self.seen_period_s,
            assess_us_last: None,
            assess_us_max: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::diagnosis::Reason;

    const T: f64 = 20.0;

    fn cfg() -> AutoConfig {
        AutoConfig {
            window: 200,
            assess_every: 10,
            confirm: 3,
            settle_periods: 1.0,
            evaluate_periods: 2.0,
            backoff_s: 50.0,
            max_rejections: 3,
            ..AutoConfig::default()
        }
    }

    fn evidence(verdict: Verdict, reason: Reason, period: Option<f64>) -> Evidence {
        Evidence {
            verdict,
            diagnosis: reason,
            votes: [2, 0],
            score: Some(0.8),
            window: 200,
            regularity: Some(5.0),
            acf_period_s: period,
            period_s: period,
            pv_amplitude: Some(8.0),
            op_amplitude: Some(3.0),
            apparent_stiction: Some(4.0),
            si: Some(0.7),
            ccf_phase: Some(1.2),
            camel_gain: None,
            coupling: Some(Vote::Stiction),
            gate_why_not: None,
            too_slow_period_s: None,
        }
    }

    fn stiction(period: f64, s: f64) -> Assessment {
        Assessment {
            evidence: evidence(Verdict::Stiction, Reason::Votes, Some(period)),
            knocker: Some(Method::Knocker {
                amplitude: s / 2.0,
                pulse_width: 2,
                pulse_interval: 5,
            }),
            sinusoid: Some(Method::Sinusoid {
                amplitude: 6.0,
                omega: None,
                multiplier: Some(8.0),
                period: Some(period),
            }),
        }
    }

    fn other(verdict: Verdict, reason: Reason) -> Assessment {
        Assessment {
            evidence: evidence(verdict, reason, Some(T)),
            knocker: None,
            sinusoid: None,
        }
    }

    /// Feeds `n` samples: e a sinusoid of amplitude `amp` and period T, u stepping by `travel`
    /// every sample. Returns the steps that carried an action or event.
    fn feed(m: &mut AutoMachine, n: usize, amp: f64, travel: f64) -> Vec<Step> {
        thread_local! {
            // Sample clock of this test's signal, so the sinusoid is continuous across calls.
            static K: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
        }
        let mut out = Vec::new();
        for _ in 0..n {
            let k = K.with(|c| {
                c.set(c.get() + 1);
                c.get()
            });
            let e = amp * (std::f64::consts::TAU * k as f64 / T).sin();
            let u = 50.0 + if k.is_multiple_of(2) { 0.0 } else { travel };
            let s = m.on_sample(e, u);
            if s != Step::NONE {
                out.push(s);
            }
        }
        out
    }

    /// Fills the window and confirms stiction `confirm` times; returns the switch-on step.
    fn switch_on(m: &mut AutoMachine, amp: f64, travel: f64) -> Step {
        let mut fed = 0;
        while !m.wants_assessment() {
            assert!(feed(m, 1, amp, travel).is_empty());
            fed += 1;
            assert!(fed <= 10_000, "no assessment due in state {:?}", m.state());
        }
        let mut last = Step::NONE;
        for i in 0..cfg().confirm {
            assert!(m.wants_assessment(), "assessment {i} due");
            last = m.on_assessment(&stiction(T, 4.0));
            if i + 1 < cfg().confirm {
                assert_eq!(last.action, Action::None);
                assert_eq!(m.reason(), AutoReason::Confirming);
                assert!(feed(m, cfg().assess_every as usize, amp, travel).is_empty());
            }
        }
        last
    }

    #[test]
    fn assessments_start_when_the_window_is_full_and_repeat_every_assess_every() {
        let mut m = AutoMachine::new(&cfg(), 1.0, 0);
        feed(&mut m, 199, 8.0, 0.2);
        assert!(!m.wants_assessment());
        assert_eq!(m.reason(), AutoReason::FillingWindow);
        feed(&mut m, 1, 8.0, 0.2);
        assert!(m.wants_assessment());
        m.on_assessment(&other(Verdict::NoStiction, Reason::NoOscillation));
        assert_eq!(m.reason(), AutoReason::NoOscillation);
        feed(&mut m, 9, 8.0, 0.2);
        assert!(!m.wants_assessment());
        feed(&mut m, 1, 8.0, 0.2);
        assert!(m.wants_assessment());
        // A stagger delays the first assessment only.
        let mut s = AutoMachine::new(&cfg(), 1.0, 7);
        feed(&mut s, 206, 8.0, 0.2);
        assert!(!s.wants_assessment());
        feed(&mut s, 1, 8.0, 0.2);
        assert!(s.wants_assessment());
    }

    #[test]
    fn a_stiction_verdict_on_a_tiny_op_cycle_does_not_count() {
        // OP swings ±0.06 % (a noise-driven resonance of a tight linear loop, docs/auto.md "Too
        // small to compensate"): below min_op_amplitude = 0.1 % no confirmation counts, and the
        // count restarts; NaN counts as too small.
        let tiny = |op: f64| {
            let mut a = stiction(T, 4.0);
            a.evidence.op_amplitude = Some(op);
            a
        };
        let mut m = AutoMachine::new(&cfg(), 1.0, 0);
        feed(&mut m, 200, 8.0, 0.2);
        m.on_assessment(&stiction(T, 4.0));
        assert_eq!(m.status().confirmations, 1);
        for op in [0.06, f64::NAN, 0.06] {
            feed(&mut m, 10, 8.0, 0.2);
            assert_eq!(m.on_assessment(&tiny(op)).action, Action::None);
            assert_eq!(m.reason(), AutoReason::OpCycleTooSmall);
            assert_eq!(m.status().confirmations, 0);
        }
        assert_eq!(m.state(), AutoState::Observing);
        assert_eq!(AutoReason::OpCycleTooSmall.name(), "op_cycle_too_small");
        // At the limit it counts, and with the check off (0) a tiny cycle counts too.
        feed(&mut m, 10, 8.0, 0.2);
        m.on_assessment(&tiny(0.1));
        assert_eq!(
            (m.reason(), m.status().confirmations),
            (AutoReason::Confirming, 1)
        );
        let off = AutoConfig {
            min_op_amplitude: 0.0,
            ..cfg()
        };
        let mut m = AutoMachine::new(&off, 1.0, 0);
        feed(&mut m, 200, 8.0, 0.2);
        m.on_assessment(&tiny(0.06));
        assert_eq!(m.status().confirmations, 1);
    }

    #[test]
    fn switches_on_only_after_confirm_consecutive_stiction_assessments() {
        let mut m = AutoMachine::new(&cfg(), 1.0, 0);
        feed(&mut m, 200, 8.0, 0.2);
        assert_eq!(m.on_assessment(&stiction(T, 4.0)).action, Action::None);
        feed(&mut m, 10, 8.0, 0.2);
        assert_eq!(m.on_assessment(&stiction(T, 4.0)).action, Action::None);
        feed(&mut m, 10, 8.0, 0.2);
        // An inconclusive assessment in between restarts the count.
        m.on_assessment(&other(Verdict::Inconclusive, Reason::Votes));
        assert_eq!(m.reason(), AutoReason::Inconclusive);
        assert_eq!(m.status().confirmations, 0);
        let s = switch_on(&mut m, 8.0, 0.2);
        let want = Method::Knocker {
            amplitude: 2.0,
            pulse_width: 2,
            pulse_interval: 5,
        };
        assert_eq!(s.action, Action::SwitchOn(want.clone()));
        assert_eq!(s.event, Some(AutoEventKind::SwitchedOn));
        assert_eq!(m.state(), AutoState::Compensating);
        let st = m.status();
        assert_eq!(st.params, Some(want));
        assert_eq!(st.trials, 1);
        assert_eq!(st.period_s, Some(T));
        assert_eq!(st.samples_left, Some(20), "settle = 1 period");
        assert!((st.pv_amp_before.unwrap() - 8.0).abs() < 1e-9);
        // u alternated by 0.2 every sample: 0.2 per sample.
        assert!((st.travel_before.unwrap() - 0.2).abs() < 1e-9);
    }

    #[test]
    fn a_moving_period_restarts_confirmation() {
        let mut m = AutoMachine::new(&cfg(), 1.0, 0);
        feed(&mut m, 200, 8.0, 0.2);
        m.on_assessment(&stiction(T, 4.0));
        feed(&mut m, 10, 8.0, 0.2);
        m.on_assessment(&stiction(T, 4.0));
        feed(&mut m, 10, 8.0, 0.2);
        m.on_assessment(&stiction(1.5 * T, 4.0));
        assert_eq!(m.reason(), AutoReason::PeriodChanged);
        assert_eq!(m.status().confirmations, 1);
        assert_eq!(m.state(), AutoState::Observing);
        // Within tolerance (25 %) it counts on.
        feed(&mut m, 10, 8.0, 0.2);
        m.on_assessment(&stiction(1.4 * T, 4.0));
        feed(&mut m, 10, 8.0, 0.2);
        let s = m.on_assessment(&stiction(1.6 * T, 4.0));
        assert!(matches!(s.action, Action::SwitchOn(_)));
    }

    #[test]
    fn other_verdicts_never_switch_on() {
        let mut m = AutoMachine::new(&cfg(), 1.0, 0);
        feed(&mut m, 200, 8.0, 0.2);
        let cases = [
            (
                other(Verdict::NoStiction, Reason::Votes),
                AutoReason::NotStiction,
            ),
            (
                other(Verdict::NoStiction, Reason::NoOscillation),
                AutoReason::NoOscillation,
            ),
            (
                other(Verdict::Inconclusive, Reason::ConstantSignal),
                AutoReason::UnusableData,
            ),
            (
                // Stiction, but nothing to derive parameters from.
                other(Verdict::Stiction, Reason::Votes),
                AutoReason::NoEstimate,
            ),
        ];
        for _ in 0..5 {
            for (a, why) in &cases {
                assert!(m.wants_assessment());
                let s = m.on_assessment(a);
                assert_eq!(s.action, Action::None);
                assert_eq!(s.event, Some(AutoEventKind::Assessed));
                assert_eq!(m.reason(), *why);
                assert_eq!(m.state(), AutoState::Observing);
                feed(&mut m, 10, 8.0, 0.2);
            }
        }
        assert_eq!(m.status().trials, 0);
        assert_eq!(m.status().assessments, 20);
    }

    #[test]
    fn kept_when_pv_amplitude_falls_within_the_travel_budget() {
        let mut m = AutoMachine::new(&cfg(), 1.0, 0);
        assert!(matches!(
            switch_on(&mut m, 8.0, 0.2).action,
            Action::SwitchOn(_)
        ));
        // Settling: one period; the amplitude during the transient does not count.
        let s = feed(&mut m, 20, 20.0, 5.0);
        assert_eq!(s, vec![Step::event(AutoEventKind::Measuring)]);
        assert_eq!(m.state(), AutoState::Evaluating);
        // Measuring: two periods with half the amplitude and 5x the travel.
        let s = feed(&mut m, 40, 4.0, 1.0);
        assert_eq!(s, vec![Step::event(AutoEventKind::Kept)]);
        let st = m.status();
        assert_eq!(
            (st.state, st.reason),
            (AutoState::Kept, AutoReason::Reduced)
        );
        // The raw amplitude halves exactly; the cycle amplitude too, but for the low-pass's
        // transient from the settling time's larger amplitude (time constant T/31 < 1 sample).
        assert!((st.raw_reduction().unwrap() - 0.5).abs() < 1e-9);
        assert!(
            (st.reduction().unwrap() - 0.5).abs() < 0.02,
            "{:?}",
            st.reduction()
        );
        assert!((st.travel_ratio().unwrap() - 5.0).abs() < 1e-9);
        // Kept is final: nothing else happens.
        assert!(feed(&mut m, 1000, 8.0, 0.2).is_empty());
        assert!(!m.wants_assessment());
    }

    #[test]
    fn rejected_trials_switch_off_back_off_doubling_and_finally_give_up() {
        let mut m = AutoMachine::new(&cfg(), 1.0, 0);
        // Trial 1: amplitude 8 -> 7 (12.5 % < 20 %): too little reduction.
        switch_on(&mut m, 8.0, 0.2);
        feed(&mut m, 20, 8.0, 0.2);
        let s = feed(&mut m, 40, 7.0, 0.2);
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].action, Action::SwitchOff);
        assert_eq!(s[0].event, Some(AutoEventKind::Rejected));
        let st = m.status();
        assert_eq!(
            (st.state, st.reason, st.rejections),
            (AutoState::Backoff, AutoReason::TooLittleReduction, 1)
        );
        assert_eq!(st.samples_left, Some(50), "backoff_s = 50 at h = 1 s");
        assert!(m.take_reset(), "the diagnosis window restarts");
        assert_eq!(feed(&mut m, 49, 8.0, 0.2), vec![]);
        assert_eq!(
            feed(&mut m, 1, 8.0, 0.2),
            vec![Step::event(AutoEventKind::Retrying)]
        );
        assert_eq!(m.state(), AutoState::Observing);
        assert_eq!(m.reason(), AutoReason::TooLittleReduction, "the why stays");

        // Trial 2: amplitude halves, but travel 0.2 -> 3 exceeds 10 x 0.2.
        switch_on(&mut m, 8.0, 0.2);
        feed(&mut m, 20, 8.0, 0.2);
        let s = feed(&mut m, 40, 4.0, 3.0);
        assert_eq!(s[0].action, Action::SwitchOff);
        let st = m.status();
        assert_eq!(
            (st.state, st.reason),
            (AutoState::Backoff, AutoReason::TravelBudgetExceeded)
        );
        assert_eq!(st.samples_left, Some(100), "the back-off doubles");
        feed(&mut m, 100, 8.0, 0.2);

        // Trial 3: neither; that was the last one.
        switch_on(&mut m, 8.0, 0.2);
        feed(&mut m, 20, 8.0, 0.2);
        let s = feed(&mut m, 40, 8.0, 3.0);
        assert_eq!(s[0].action, Action::SwitchOff);
        let st = m.status();
        assert_eq!(
            (st.state, st.reason, st.trials, st.rejections),
            (
                AutoState::Rejected,
                AutoReason::NoReductionAndTravelExceeded,
                3,
                3
            )
        );
        assert!(feed(&mut m, 5000, 8.0, 0.2).is_empty());
        assert!(!m.wants_assessment(), "no retry after max_rejections");
    }

    /// Rejects the running trial (settling at `amp`, measuring at `after`) and waits out the
    /// back-off of `backoff` samples at amplitude `amp_then`.
    fn reject(m: &mut AutoMachine, amp: f64, after: f64, backoff: usize, amp_then: f64) {
        feed(m, 20, amp, 0.2);
        let s = feed(m, 40, after, 0.2);
        assert_eq!(
            s[0].event,
            Some(AutoEventKind::Rejected),
            "{:?}",
            m.status()
        );
        assert!(m.take_reset());
        assert_eq!(feed(m, backoff - 1, amp_then, 0.2), vec![]);
        assert_eq!(
            feed(m, 1, amp_then, 0.2),
            vec![Step::event(AutoEventKind::Retrying)]
        );
    }

    #[test]
    fn after_a_trial_that_grew_the_cycle_the_next_is_judged_against_the_loop_before_it() {
        let close = |x: Option<f64>, want: f64| (x.unwrap() - want).abs() < 0.02 * want;
        let mut m = AutoMachine::new(&cfg(), 1.0, 0);
        // Trial 1: the cycle grows 8 -> 12 and outlives the switch-off (16 afterwards).
        switch_on(&mut m, 8.0, 0.2);
        reject(&mut m, 8.0, 12.0, 50, 16.0);
        let st = m.status();
        assert_eq!(st.reason, AutoReason::TooLittleReduction);
        assert_eq!(st.judged_against_trial, Some(1));
        // Trial 2 lowers the cycle it found (16 -> 11, -31 %), but 11 is above the loop before
        // trial 1 (8): rejected, judged against trial 1's "before".
        switch_on(&mut m, 16.0, 0.2);
        let st = m.status();
        assert_eq!(st.judged_against_trial, Some(1), "{st:?}");
        assert!(close(st.pv_amp_before, 8.0), "{st:?}");
        assert!(close(st.pv_amp_at_switch_on, 16.0), "{st:?}");
        reject(&mut m, 16.0, 11.0, 100, 16.0);
        let st = m.status();
        assert_eq!(
            (st.state, st.reason, st.rejections),
            (AutoState::Observing, AutoReason::TooLittleReduction, 2)
        );
        assert!(st.reduction().unwrap() < 0.0, "judged 8 -> 11: {st:?}");
        // 8 ≤ 0.8 × 11: grown against the yardstick, so it carries on to trial 3, which gets
        // the cycle below it (16 -> 6 ≤ 0.8 × 8) and is kept.
        let s = switch_on(&mut m, 16.0, 0.2);
        assert!(matches!(s.action, Action::SwitchOn(_)));
        let st = m.status();
        assert_eq!(st.judged_against_trial, Some(1));
        assert!(close(st.pv_amp_before, 8.0), "{st:?}");
        feed(&mut m, 20, 16.0, 0.2);
        assert_eq!(
            feed(&mut m, 40, 6.0, 0.2),
            vec![Step::event(AutoEventKind::Kept)]
        );
    }

    #[test]
    fn a_trial_rejected_without_a_grown_cycle_carries_nothing() {
        let mut m = AutoMachine::new(&cfg(), 1.0, 0);
        // 8 -> 7: rejected (12.5 % < 20 %), the cycle did not grow; the loop then cycles at 16.
        switch_on(&mut m, 8.0, 0.2);
        reject(&mut m, 8.0, 7.0, 50, 16.0);
        switch_on(&mut m, 16.0, 0.2);
        let st = m.status();
        assert_eq!(st.judged_against_trial, Some(2));
        assert_eq!(st.pv_amp_before, st.pv_amp_at_switch_on);
        // 16 -> 10 is kept.
        feed(&mut m, 20, 16.0, 0.2);
        assert_eq!(
            feed(&mut m, 40, 10.0, 0.2),
            vec![Step::event(AutoEventKind::Kept)]
        );
        // Nor does one whose cycle grew less than a kept trial's must fall: 8 -> 9 (8 > 0.8 × 9).
        let mut m = AutoMachine::new(&cfg(), 1.0, 0);
        switch_on(&mut m, 8.0, 0.2);
        reject(&mut m, 8.0, 9.0, 50, 16.0);
        switch_on(&mut m, 16.0, 0.2);
        assert_eq!(m.status().judged_against_trial, Some(2));
        // And an interruption ends a carry: trial 1 grows, the input goes stale, trial 2 is
        // judged against its own "before".
        let mut m = AutoMachine::new(&cfg(), 1.0, 0);
        switch_on(&mut m, 8.0, 0.2);
        reject(&mut m, 8.0, 12.0, 50, 16.0);
        m.on_interruption();
        m.take_reset();
        switch_on(&mut m, 16.0, 0.2);
        assert_eq!(m.status().judged_against_trial, Some(2));
    }

    #[test]
    fn an_interrupted_trial_is_aborted_and_not_counted() {
        let mut m = AutoMachine::new(&cfg(), 1.0, 0);
        switch_on(&mut m, 8.0, 0.2);
        feed(&mut m, 25, 4.0, 0.2);
        assert_eq!(m.state(), AutoState::Evaluating);
        let s = m.on_interruption();
        assert_eq!(s.action, Action::SwitchOff);
        assert_eq!(s.event, Some(AutoEventKind::Aborted));
        let st = m.status();
        assert_eq!(
            (st.state, st.reason, st.trials, st.rejections),
            (AutoState::Observing, AutoReason::InputInterrupted, 1, 0)
        );
        assert!(m.take_reset());
        // Observing again from an empty window.
        feed(&mut m, 199, 8.0, 0.2);
        assert!(!m.wants_assessment());
        feed(&mut m, 1, 8.0, 0.2);
        assert!(m.wants_assessment());
        // While observing, an interruption only restarts the window.
        assert_eq!(m.on_interruption(), Step::NONE);
        assert!(!m.wants_assessment());
    }

    #[test]
    fn derived_parameters_follow_apply_and_are_clipped() {
        let m = AutoMachine::new(
            &AutoConfig {
                max_amplitude: 1.5,
                ..cfg()
            },
            1.0,
            0,
        );
        assert_eq!(
            m.derive(&stiction(T, 5.0)),
            Some(Method::Knocker {
                amplitude: 1.5,
                pulse_width: 2,
                pulse_interval: 5
            })
        );
        let m = AutoMachine::new(
            &AutoConfig {
                apply: AutoApply::Sinusoid,
                ..cfg()
            },
            1.0,
            0,
        );
        let s = m.derive(&stiction(T, 5.0)).unwrap();
        assert_eq!(s.amplitude(), 6.0);
        assert!((s.omega().unwrap() - 8.0 * std::f64::consts::TAU / T).abs() < 1e-12);
        // No recommendation, or a zero stiction estimate and no OP amplitude: nothing to
        // switch on.
        assert_eq!(m.derive(&other(Verdict::Stiction, Reason::Votes)), None);
        let zero = AutoMachine::new(&cfg(), 1.0, 0);
        let mut no_op = stiction(T, 0.0);
        no_op.evidence.op_amplitude = None;
        assert_eq!(zero.derive(&no_op), None);
    }

    #[test]
    fn a_sinusoid_faster_than_nyquist_is_not_derived() {
        // Before: a stiction cycle of 15 samples gave ω = 8·2π/15 rad per sample (> π: aliased),
        // which the config and ctl refuse for a daemon loop (Method::validate_for) but auto mode
        // switched on; now such a period gives no estimate, as any invalid derived method does.
        let m = AutoMachine::new(
            &AutoConfig {
                apply: AutoApply::Sinusoid,
                ..cfg()
            },
            1.0,
            0,
        );
        assert_eq!(m.derive(&stiction(15.0, 5.0)), None);
        let ok = m.derive(&stiction(16.0, 5.0)).expect("ω·h = π is allowed");
        assert!(ok.validate_for(1.0, 100.0).is_ok());
        let mut m = m;
        for _ in 0..cfg().window {
            m.on_sample(0.0, 50.0);
        }
        m.on_assessment(&stiction(15.0, 5.0));
        assert_eq!(m.reason(), AutoReason::NoEstimate);
    }

    #[test]
    fn a_non_finite_control_error_during_a_trial_leaves_the_status_finite() {
        // Before: SP = 1e308 against PV = -1e308 (both finite, SP − PV = inf) during the trial
        // went into the judge's low-pass: pv_amp_after NaN for good, which `stictiond status`
        // prints as null, and a trial that cut the cycle 8 → 2 was rejected; e = 1e200 overflowed
        // its squares (pv_amp_after inf).
        for bad in [f64::INFINITY, f64::NAN, 1e200] {
            let mut m = AutoMachine::new(&cfg(), 1.0, 0);
            assert!(matches!(
                switch_on(&mut m, 8.0, 0.2).action,
                Action::SwitchOn(_)
            ));
            for _ in 0..10 {
                m.on_sample(bad, 50.0);
                m.on_sample(1.0, f64::INFINITY);
            }
            feed(&mut m, 2000, 2.0, 0.2);
            let st = m.status();
            assert_eq!(st.state, AutoState::Kept, "{st:?}");
            for v in [st.pv_amp_after, st.pv_amp_raw_after, st.travel_after] {
                assert!(v.is_some_and(f64::is_finite), "{bad}: {st:?}");
            }
        }
    }

    #[test]
    fn the_knocker_amplitude_is_at_least_half_the_op_cycle_amplitude() {
        // The ellipse width collapses (0.14 %: the fit at a harmonic of the cycle, as on the slow
        // Choudhury loop of tests/it/auto_slow.rs, where it gave a = 0.07) while OP swings ±3 %
        // (half peak-to-peak): a = ½ · 3 = 1.5 (KNOCKER_OP_FRACTION).
        let m = AutoMachine::new(&cfg(), 1.0, 0);
        let amp = |m: &AutoMachine, d: f64, op: Option<f64>| {
            let mut a = stiction(T, d);
            a.evidence.op_amplitude = op;
            m.derive(&a).map(|k| k.amplitude())
        };
        assert_eq!(amp(&m, 0.14, Some(3.0)), Some(1.5));
        assert_eq!(amp(&m, 0.0, Some(3.0)), Some(1.5));
        // A width above the floor is Hägglund's a = d/2, as before.
        assert_eq!(amp(&m, 5.0, Some(3.0)), Some(2.5));
        assert_eq!(amp(&m, 3.0, Some(3.0)), Some(1.5));
        // Without a usable OP amplitude, d/2 as before.
        assert_eq!(amp(&m, 0.14, None), Some(0.07));
        assert_eq!(amp(&m, 0.14, Some(f64::NAN)), Some(0.07));
        assert_eq!(amp(&m, 0.14, Some(-1.0)), Some(0.07));
        // A non-finite estimate stays unusable; the floor is clipped like any amplitude.
        assert_eq!(amp(&m, f64::NAN, Some(3.0)), None);
        let small = AutoMachine::new(
            &AutoConfig {
                max_amplitude: 1.0,
                ..cfg()
            },
            1.0,
            0,
        );
        assert_eq!(amp(&small, 0.14, Some(3.0)), Some(1.0));
        // The interval rule is unchanged by the floor.
        let mut a = stiction(1000.0, 0.14);
        a.evidence.op_amplitude = Some(3.0);
        assert_eq!(
            m.derive(&a),
            Some(Method::Knocker {
                amplitude: 1.5,
                pulse_width: 2,
                pulse_interval: 25
            })
        );
    }

    #[test]
    fn settle_zero_measures_at_once_and_manual_stops_everything() {
        let mut m = AutoMachine::new(
            &AutoConfig {
                settle_periods: 0.0,
                ..cfg()
            },
            1.0,
            0,
        );
        switch_on(&mut m, 8.0, 0.2);
        assert_eq!(m.state(), AutoState::Evaluating);
        m.set_manual();
        assert_eq!(
            (m.state(), m.reason()),
            (AutoState::Manual, AutoReason::OperatorOverride)
        );
        assert!(feed(&mut m, 2000, 8.0, 0.2).is_empty());
        assert_eq!(m.on_interruption(), Step::NONE);
    }

    #[test]
    fn sample_time_scales_periods_to_samples() {
        // h = 0.5 s: a 20 s period is 40 samples; settle 1 period = 40, evaluate 2 = 80; the
        // 200-sample window holds 4 periods.
        let c = AutoConfig {
            window_periods: 4.0,
            ..cfg()
        };
        let mut m = AutoMachine::new(&c, 0.5, 0);
        switch_on(&mut m, 8.0, 0.2);
        assert_eq!(m.status().samples_left, Some(40));
        feed(&mut m, 40, 8.0, 0.2);
        assert_eq!(m.status().samples_left, Some(80));
    }

    fn at_window(mut a: Assessment, window: usize) -> Assessment {
        a.evidence.window = window;
        a
    }

    #[test]
    fn the_window_grows_until_it_holds_window_periods_periods() {
        let c = AutoConfig {
            max_window: Some(1000),
            window_periods: 5.0,
            ..cfg()
        };
        let mut m = AutoMachine::new(&c, 1.0, 0);
        feed(&mut m, 200, 8.0, 0.2);
        assert_eq!(m.assess_window(), 200);
        // Nothing found in 200 samples: the window grows with the data.
        let mut none = other(Verdict::NoStiction, Reason::NoOscillation);
        none.evidence.regularity = None;
        none.evidence.acf_period_s = None;
        none.evidence.period_s = None;
        m.on_assessment(&none);
        let st = m.status();
        assert_eq!(st.reason, AutoReason::NoOscillation);
        assert_eq!(st.no_oscillation, Some(NoOscillation::TooFewPeriods));
        assert_eq!((st.window, st.window_needed), (Some(200), None));
        feed(&mut m, 10, 8.0, 0.2);
        assert_eq!(m.assess_window(), 210);
        // Stiction with T = 60 s in 210 samples: 5 periods need 300; it does not count yet.
        let s = m.on_assessment(&at_window(stiction(60.0, 4.0), 210));
        assert_eq!(s.action, Action::None);
        let st = m.status();
        assert_eq!(st.reason, AutoReason::WindowTooShort);
        assert_eq!((st.window_needed, st.confirmations), (Some(300), 0));
        assert_eq!(st.period_seen_s, Some(60.0));
        assert_eq!(m.assess_window(), 210, "210 samples in");
        feed(&mut m, 90, 8.0, 0.2);
        assert_eq!(m.assess_window(), 300);
        feed(&mut m, 500, 8.0, 0.2);
        assert_eq!(
            m.assess_window(),
            800,
            "the window never shrinks while observing"
        );
        for i in 0..3 {
            let s = m.on_assessment(&at_window(stiction(60.0, 4.0), 300));
            assert_eq!(matches!(s.action, Action::SwitchOn(_)), i == 2, "{i}");
            if i < 2 {
                assert_eq!(m.reason(), AutoReason::Confirming);
                feed(&mut m, 10, 8.0, 0.2);
            }
        }
        // Before and after are measured over evaluate_periods = 2 periods of 60 s.
        assert_eq!(m.status().samples_left, Some(60), "settle 1 period");
    }

    #[test]
    fn a_period_whose_periods_do_not_fit_in_max_window_is_named() {
        let c = AutoConfig {
            max_window: Some(1000),
            ..cfg()
        };
        let mut m = AutoMachine::new(&c, 1.0, 0);
        feed(&mut m, 1000, 8.0, 0.2);
        assert_eq!(m.assess_window(), 200, "the first assessment uses window");
        let s = m.on_assessment(&at_window(stiction(150.0, 4.0), 200));
        assert_eq!(s.action, Action::None);
        assert_eq!(m.reason(), AutoReason::WindowTooShort);
        assert_eq!(m.assess_window(), 900, "6 periods of 150 s");
        m.on_assessment(&at_window(stiction(300.0, 4.0), 900));
        assert_eq!(m.assess_window(), 1000);
        let st = m.status();
        assert_eq!(st.reason, AutoReason::PeriodTooLong);
        assert_eq!((st.window_needed, st.max_window), (Some(1800), 1000));
        // A faster period found later counts at once; the window does not shrink.
        m.on_assessment(&at_window(stiction(20.0, 4.0), 1000));
        assert_eq!(m.reason(), AutoReason::Confirming);
        assert_eq!(m.assess_window(), 1000);
    }

    #[test]
    fn no_oscillation_says_why() {
        assert_eq!(NoOscillation::of(None), NoOscillation::TooFewPeriods);
        assert_eq!(NoOscillation::of(Some(0.6)), NoOscillation::Irregular);
        assert_eq!(NoOscillation::of(Some(3.0)), NoOscillation::BuriedInNoise);
    }

    #[test]
    fn the_knocker_interval_follows_the_period() {
        let m = AutoMachine::new(&cfg(), 1.0, 0);
        let interval = |t: f64| match m.derive(&stiction(t, 4.0)) {
            Some(Method::Knocker {
                pulse_interval,
                pulse_width,
                ..
            }) => {
                assert_eq!(pulse_width, 2);
                pulse_interval
            }
            other => panic!("{other:?}"),
        };
        // The paper loop (T = 83 s) keeps h_k = 5h; slower loops get 40 pulses per period.
        assert_eq!(interval(83.0), 5);
        assert_eq!(interval(200.0), 5);
        assert_eq!(interval(350.0), 8);
        assert_eq!(interval(1000.0), 25);
        let half = AutoMachine::new(&cfg(), 0.5, 0);
        assert!(matches!(
            half.derive(&stiction(1000.0, 4.0)),
            Some(Method::Knocker {
                pulse_interval: 50,
                ..
            })
        ));
    }

    /// A slow noisy loop: T = 400 samples at h = 1 s, a window of 6 periods.
    const SLOW_T: f64 = 400.0;

    /// The test configuration with the default settling (2 periods) and measuring (4 periods).
    fn slow_cfg(lowpass_corner: f64) -> AutoConfig {
        AutoConfig {
            window: 2400,
            settle_periods: 2.0,
            evaluate_periods: 4.0,
            lowpass_corner,
            ..cfg()
        }
    }

    /// A noisy test signal: e = `cycle`·sin(2πk/SLOW_T) + `ripple`·sin(2πk/4) + `sigma`·white
    /// noise, u stepping by 0.2 every sample. Returns the steps that carried an action or event.
    struct Noisy {
        k: u64,
        noise: crate::sim::Noise,
    }

    impl Noisy {
        fn new(seed: u64) -> Noisy {
            Noisy {
                k: 0,
                noise: crate::sim::Noise::new(seed),
            }
        }

        fn feed(
            &mut self,
            m: &mut AutoMachine,
            n: usize,
            (cycle, ripple, sigma): (f64, f64, f64),
        ) -> Vec<Step> {
            let mut out = Vec::new();
            for _ in 0..n {
                self.k += 1;
                let k = self.k as f64;
                let e = cycle * (std::f64::consts::TAU * k / SLOW_T).sin()
                    + ripple * (std::f64::consts::TAU * k / 4.0).sin()
                    + sigma * self.noise.gaussian();
                let u = 50.0 + if self.k.is_multiple_of(2) { 0.0 } else { 0.2 };
                let s = m.on_sample(e, u);
                if s != Step::NONE {
                    out.push(s);
                }
            }
            out
        }

        /// Fills 3000 samples of `sig` and confirms stiction at SLOW_T three times.
        fn switch_on(&mut self, m: &mut AutoMachine, sig: (f64, f64, f64)) {
            self.feed(m, 3000, sig);
            for i in 0..3 {
                assert!(m.wants_assessment());
                let s = m.on_assessment(&at_window(stiction(SLOW_T, 4.0), 3000));
                assert_eq!(matches!(s.action, Action::SwitchOn(_)), i == 2, "{i}");
                if i < 2 {
                    self.feed(m, 10, sig);
                }
            }
            assert_eq!(m.state(), AutoState::Compensating);
        }
    }

    #[test]
    fn the_cycle_amplitude_tracks_a_sine_under_noise_the_raw_one_does_not() {
        // A sine of amplitude A = 1 at T = 400 h plus white noise σ = A and 1.5 A, over the
        // default 4 periods of "before", 20 noise seeds each. The low-passed amplitude reads A
        // within 10 % (σ = A) and 15 % (σ = 1.5 A) in every seed, and within 5 % on average (what
        // is left: the noise inside the pass band, σ × 0.14 at this T, and its projection on the
        // cycle, ≈ σ·√(2/N)); the raw √2·σ reads √(1 + 2σ²) = 1.73 and 2.35.
        for (sigma, tol) in [(1.0, 0.10), (1.5, 0.15)] {
            let (mut low_sum, mut raw_sum) = (0.0, 0.0);
            for seed in 0..20 {
                let mut m = AutoMachine::new(&slow_cfg(5.0), 1.0, 0);
                Noisy::new(seed).switch_on(&mut m, (1.0, 0.0, sigma));
                let st = m.status();
                let (low, raw) = (st.pv_amp_before.unwrap(), st.pv_amp_raw_before.unwrap());
                assert!(
                    (low - 1.0).abs() <= tol,
                    "σ {sigma}, seed {seed}: cycle amplitude {low}"
                );
                assert!(raw >= 1.6, "σ {sigma}, seed {seed}: raw {raw}");
                low_sum += low;
                raw_sum += raw;
            }
            let (low, raw) = (low_sum / 20.0, raw_sum / 20.0);
            assert!(
                (low - 1.0).abs() <= 0.05,
                "σ {sigma}: mean cycle amplitude {low}"
            );
            let want = (1.0f64 + 2.0 * sigma * sigma).sqrt();
            assert!(
                (raw / want - 1.0).abs() <= 0.02,
                "σ {sigma}: mean raw {raw}"
            );
        }
        // Without noise both read the amplitude (the gain at T is divided out).
        let mut m = AutoMachine::new(&slow_cfg(5.0), 1.0, 0);
        Noisy::new(5).switch_on(&mut m, (2.0, 0.0, 0.0));
        let st = m.status();
        assert!((st.pv_amp_before.unwrap() - 2.0).abs() < 1e-3, "{st:?}");
        assert!((st.pv_amp_raw_before.unwrap() - 2.0).abs() < 1e-3, "{st:?}");
    }

    #[test]
    fn a_trial_that_halves_the_cycle_under_heavy_noise_is_kept() {
        // Cycle 1 → 0.5 under noise σ = 1: the cycle amplitude halves, the raw one falls only
        // from √3 to √2.25 (−13 %).
        let run = |corner: f64| {
            let mut m = AutoMachine::new(&slow_cfg(corner), 1.0, 0);
            let mut sig = Noisy::new(11);
            sig.switch_on(&mut m, (1.0, 0.0, 1.0));
            // Settling: 2 periods; measuring: 4 periods.
            assert_eq!(
                sig.feed(&mut m, 800, (0.5, 0.0, 1.0)),
                vec![Step::event(AutoEventKind::Measuring)]
            );
            let s = sig.feed(&mut m, 1600, (0.5, 0.0, 1.0));
            assert_eq!(s.len(), 1, "{s:?}");
            m.status()
        };
        let st = run(5.0);
        assert_eq!(
            (st.state, st.reason),
            (AutoState::Kept, AutoReason::Reduced),
            "{st:?}"
        );
        let r = st.reduction().unwrap();
        assert!((0.4..=0.6).contains(&r), "cycle reduction {r}");
        let raw = st.raw_reduction().unwrap();
        assert!((0.0..0.2).contains(&raw), "raw reduction {raw}");
        // The raw judge of before (lowpass_corner = 0) rejects the same trial.
        let st = run(0.0);
        assert_eq!(
            (st.state, st.reason),
            (AutoState::Backoff, AutoReason::TooLittleReduction),
            "{st:?}"
        );
        assert_eq!(st.pv_amp_before, st.pv_amp_raw_before);
    }

    #[test]
    fn a_trial_that_adds_fast_variability_is_rejected_although_the_cycle_falls() {
        // The slow cycle halves (1 → 0.5), but the compensator adds a ripple of amplitude 1.5 at
        // a period of 4 samples (the low-pass keeps 0.2 % of it): the raw amplitude rises.
        let mut m = AutoMachine::new(&slow_cfg(5.0), 1.0, 0);
        let mut sig = Noisy::new(21);
        sig.switch_on(&mut m, (1.0, 0.0, 0.1));
        sig.feed(&mut m, 800, (0.5, 1.5, 0.1));
        let s = sig.feed(&mut m, 1600, (0.5, 1.5, 0.1));
        assert_eq!(s.len(), 1, "{s:?}");
        assert_eq!(s[0].action, Action::SwitchOff);
        let st = m.status();
        assert_eq!(
            (st.state, st.reason),
            (AutoState::Backoff, AutoReason::RawAmplitudeRose),
            "{st:?}"
        );
        let r = st.reduction().unwrap();
        assert!((0.4..=0.6).contains(&r), "the cycle fell: {r}");
        assert!(st.raw_reduction().unwrap() < -0.3, "{st:?}");
        assert_eq!(AutoReason::RawAmplitudeRose.name(), "raw_amplitude_rose");
    }

    #[test]
    fn amplitudes_of_a_recorded_signal_match_the_trials_before() {
        // The same filter, warm-up and span as measure_history.
        let mut m = AutoMachine::new(&slow_cfg(5.0), 1.0, 0);
        let mut sig = Noisy::new(31);
        let mut x = Vec::new();
        for _ in 0..3000 {
            sig.k += 1;
            let k = sig.k as f64;
            let e = (std::f64::consts::TAU * k / SLOW_T).sin() + sig.noise.gaussian();
            x.push(e);
            m.on_sample(e, 50.0);
        }
        for _ in 0..3 {
            m.on_assessment(&at_window(stiction(SLOW_T, 4.0), 3000));
        }
        let st = m.status();
        let (low, raw) = amplitudes(&x, 3000 - 1600, 5.0, SLOW_T, 1.0);
        assert!(
            (low - st.pv_amp_before.unwrap()).abs() < 1e-12,
            "{low} {st:?}"
        );
        assert!(
            (raw - st.pv_amp_raw_before.unwrap()).abs() < 1e-12,
            "{raw} {st:?}"
        );
    }

    #[test]
    fn review5_a_cycle_too_slow_for_the_window_is_reported_as_too_few_periods() {
        // A sawtooth control error (a sticky valve's OP shape) of period 400 s in 1000 samples
        // at h = 1 s, noise sigma 0.5 (a check-set case): the gate passes its 2nd harmonic
        // (200 s) and the fundamental rule then calls the record too short for the 400 s cycle
        // (too_few_periods). The status must say "too few periods" (it said "buried in noise"
        // while the harmonic's regularity r > 1 was kept).
        let n = 1000;
        let mut fired = 0;
        for rec in 0..12u64 {
            let mut s = 977 + rec;
            let mut uni = || {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (s >> 11) as f64 / (1u64 << 53) as f64
            };
            let phase = uni();
            let e: Vec<f64> = (0..n)
                .map(|k| {
                    let g = (-2.0 * uni().max(1e-300).ln()).sqrt()
                        * (std::f64::consts::TAU * uni()).cos();
                    2.0 * (k as f64 / 400.0 + phase).fract() - 1.0 + 0.5 * g
                })
                .collect();
            let sp = vec![0.0; n];
            let pv: Vec<f64> = e.iter().map(|v| -v).collect();
            let op: Vec<f64> = (0..n).map(|k| 50.0 + (k as f64 / 400.0).fract()).collect();
            let d = diagnosis::diagnose(&sp, &pv, &op, 1.0, &diagnosis::DiagnosisConfig::default());
            let det = d.oscillation.detection.expect("learned design");
            let by_rule = !det.oscillating
                && det.why_not == Some(NotOscillating::TooFewPeriods)
                && det.samples_needed.is_some_and(|s| s > n);
            if !by_rule {
                continue;
            }
            fired += 1;
            let mut m = AutoMachine::new(&cfg(), 1.0, 0);
            feed(&mut m, 200, 8.0, 0.2);
            m.on_assessment(&Assessment::of(&d));
            let st = m.status();
            eprintln!(
                "record {rec}: needs {:?}; status period_seen_s {:?} window_needed {:?} no_oscillation {:?}",
                det.samples_needed, st.period_seen_s, st.window_needed, st.no_oscillation
            );
            assert_eq!(st.reason, AutoReason::NoOscillation);
            assert_eq!(st.no_oscillation, Some(NoOscillation::TooFewPeriods));
            // Not the harmonic's period (≈ 200 s) either.
            assert!(st.period_seen_s.is_none_or(|t| t > 0.85 * 400.0), "{st:?}");
        }
        assert!(
            fired > 0,
            "precondition: the rule fired on none of the 12 records"
        );
    }
}
