//! Stiction diagnosis from routine operating data (SP, PV, OP): is the loop oscillating, is the
//! oscillation caused by a sticky valve, how large is the stiction, and which compensator with which
//! parameters to try.
//!
//! **The shipped design is [`Design::Learned`]** (issue 15, docs/diagnosis.md): the band-pass
//! oscillation gate ([`crate::analysis::oscillation::detect`]), then the literature indices below
//! and the other features of [`features`] (Kano's stuck share, Yamashita's shapes, Hammerstein
//! identification, cycle shape and quality), then the committed model ([`model`], boosted trees
//! trained on the simulated corpus) gives P(stiction): *stiction* at ≥ 0.7, *no stiction* at ≤ 0.3,
//! *inconclusive* between, with each feature's contribution.
//!
//! The rule-based designs of issue 7 (`--design coupling-score | ngi-score | choudhury`) build the
//! verdict from the indices' votes, each with thresholds fixed from the literature or from simulated
//! loops before any real data was looked at; the weights of their score were chosen on the
//! simulated set and the SACAC/StictionGPT part of the real data, with ISDB held out
//! (docs/diagnosis-history.md, issue 7, lists all of them and the protocol):
//!
//! 1. **Oscillation gate** — ACF regularity of the control error (Thornhill et al. 2003,
//!    [`crate::analysis::oscillation`]). A loop that does not oscillate has no stiction limit cycle:
//!    verdict *no stiction* (reason `no_oscillation`).
//! 2. **Shape** — curve fitting of He et al. (2007) ([`curve_fit`]): OP for self-regulating loops, PV
//!    for integrating ones, the larger SI of both when the loop type is unknown.
//! 3. **Phase** — Horch's (1999) OP–PV cross-correlation ([`ccf`]) for self-regulating loops;
//!    Horch's second-difference distribution test ([`distribution`]) for integrating loops.
//! 4. **Nonlinearity** — harmonic phase coupling of the control error, after the bicoherence test of
//!    Choudhury et al. (2004) ([`coupling`]).
//! 5. **NGI/NLI** — Choudhury et al.'s (2004) squared bicoherence over the bifrequency plane with
//!    their non-Gaussianity and nonlinearity indices ([`bicoherence`]). Reported for every
//!    oscillating loop; it votes only in the designs [`Design::NgiScore`] and [`Design::Choudhury`],
//!    which lost to the shipped one on the development set (docs/diagnosis-history.md).
//!
//! In those designs each index votes stiction / no stiction / undetermined, and also gives a signed
//! *evidence* in [−1, 1]: linear between its no-stiction threshold (−1) and its stiction threshold
//! (+1), clamped.
//! The verdict is a weighted mean of the evidence of the indices that could be computed
//! ([`EvidenceWeights`]: the curve fit weighs [`SHAPE_WEIGHT`], the loop-type–specific test of
//! Horch [`PHASE_WEIGHT`], the coupling test [`COUPLING_WEIGHT`]): *stiction* if the score is at least
//! [`SCORE_STICTION`], *no stiction* if at most −[`SCORE_STICTION`], *inconclusive* in between or
//! when the computed indices weigh less than [`MIN_EVIDENCE_WEIGHT`]. The apparent stiction comes
//! from the OP–PV ellipse ([`ellipse`], Choudhury et al. 2006).
//!
//! Two entry points share one implementation: [`diagnose`] for a recorded series, and the streaming
//! [`Diagnoser`] for a daemon, which takes one sample at a time (O(1), no allocation) and runs the
//! diagnosis on its window on request (no allocation either: every buffer is sized at construction).

pub mod bicoherence;
pub mod ccf;
pub mod coupling;
pub mod curve_fit;
pub mod distribution;
pub mod ellipse;
pub mod evaluate;
pub mod features;
pub mod hammerstein;
pub mod model;
pub mod qualitative;
pub mod report;
pub mod series;
pub mod stuck;

use crate::analysis::oscillation::{
    characterise, detect, regularity_of, CycleScratch, Cycles, Detection, Estimate, Hagglund,
    HagglundConfig, HagglundStatus, Regularity,
};
use crate::analysis::signal::{detrend_into, noise_std, smooth_into, std_dev, Correlator, Ring};
use crate::compensator::Method;
use serde::{Deserialize, Serialize};

pub use bicoherence::{Bicoherence, Gaussianity};

/// Uniform noise in [−½, ½) from a fixed-seed LCG: the diagnosis tests' shared draw.
#[cfg(test)]
pub(crate) fn uniform_noise(mut seed: u64) -> impl FnMut() -> f64 {
    move || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    }
}
pub use ccf::CrossCorrelation;
pub use coupling::{Coupling, HarmonicCoupling};
pub use curve_fit::CurveFit;
pub use distribution::SecondDifference;
pub use ellipse::ApparentStiction;
pub use features::{Features, FEATURE_NAMES, N_FEATURES};
pub use model::{Explanation, Model};
pub use qualitative::MovementPatterns;
pub use series::{LoopData, SampleTimeError};
pub use stuck::StuckPeriods;

/// Longest series the learned design analyses: longer windows are block-averaged down to at most
/// this many samples (the newest ones), so that one assessment costs the same from 2 000 to
/// 10 000 samples; if the decimated record shows no oscillation with at least
/// [`MIN_DECIMATED_PERIOD`] samples per period, the newest `WORK_LEN` raw samples are used instead.
pub const WORK_LEN: usize = 2048;
/// Fewest samples per period the decimated record must keep (else see [`WORK_LEN`]).
pub const MIN_DECIMATED_PERIOD: f64 = 12.0;

/// Fewest samples a diagnosis is attempted on.
pub const MIN_SAMPLES: usize = 64;

/// Weight of He et al.'s (2007) curve fit in the verdict score: the largest, because it is the
/// test built to tell a sinusoidal (linear or external) cycle from a triangular (stiction) one,
/// which is exactly where Horch's tests are weak (a slow external disturbance also gives an odd
/// CCF, Horch 1999; on the simulated set sinusoidal disturbances at 80–300 s gave |Δφ| 0.7–1.5).
pub const SHAPE_WEIGHT: f64 = 1.5;
/// Weight of the loop-type–specific test of Horch in the verdict score: the OP–PV cross-correlation
/// (1999) for self-regulating loops, the second-difference distribution (2002) for integrating ones.
pub const PHASE_WEIGHT: f64 = 1.0;
/// Weight of the harmonic-coupling test in the verdict score: the smallest, because it is our
/// formulation (not validated in the literature in this form) and loses power on noisy, irregular
/// cycles.
pub const COUPLING_WEIGHT: f64 = 0.5;
/// Weight of Choudhury et al.'s (2004) NGI/NLI bicoherence test in the verdict score of design
/// [`Design::NgiScore`] (pre-declared: 1, the weight of a literature test).
pub const NGI_WEIGHT: f64 = 1.0;
/// Score at or above which the verdict is *stiction* (at or below its negative: *no stiction*): a
/// quarter of full agreement, fixed a priori.
pub const SCORE_STICTION: f64 = 0.25;
/// Least total weight of computed indices for a decided verdict: the curve fit and at least one
/// other index.
pub const MIN_EVIDENCE_WEIGHT: f64 = 2.0;

/// Knocker pulse width recommended, samples (Hägglund 2002 / the seed paper: τ = 2h).
pub const KNOCKER_PULSE_WIDTH: u32 = 2;
/// Knocker pulse interval recommended, samples (h_k = 5h).
pub const KNOCKER_PULSE_INTERVAL: u32 = 5;
/// Sinusoid frequency multiplier recommended: ω = 8·2π/T, as the seed paper writes it.
pub const SINUSOID_MULTIPLIER: f64 = 8.0;

/// Dynamics of the loop, which decides which signal carries the stiction signature.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum LoopType {
    /// Self-regulating (flow, pressure, temperature…): OP is triangular under stiction.
    #[default]
    SelfRegulating,
    /// Integrating (level): PV is triangular under stiction.
    Integrating,
    /// Not known: loop-type–specific tests are skipped or run on both signals.
    Unknown,
}

impl LoopType {
    /// Name as on the command line and in reports.
    pub fn name(self) -> &'static str {
        crate::names::serde_name(&self)
    }
}

/// One index's opinion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Vote {
    /// The index points to stiction.
    Stiction,
    /// The index points to another cause.
    NoStiction,
    /// The index is between its thresholds or could not be computed.
    Undetermined,
}

impl Vote {
    /// Short name for tables.
    pub fn name(self) -> &'static str {
        // Table marks ("no", "?"), not the serde names ("no_stiction", "undetermined").
        match self {
            Vote::Stiction => "stiction",
            Vote::NoStiction => "no",
            Vote::Undetermined => "?",
        }
    }
}

/// The combined verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// The oscillation is caused by valve stiction.
    Stiction,
    /// No stiction-induced oscillation (no oscillation, or one with another cause).
    NoStiction,
    /// The indices disagree or are undetermined, or the data cannot be used.
    Inconclusive,
}

impl Verdict {
    /// Name as in reports.
    pub fn name(self) -> &'static str {
        // Report words ("no stiction"), not the serde name ("no_stiction") of the JSON output.
        match self {
            Verdict::Stiction => "stiction",
            Verdict::NoStiction => "no stiction",
            Verdict::Inconclusive => "inconclusive",
        }
    }
}

/// Why the verdict is what it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reason {
    /// Fewer than [`MIN_SAMPLES`] samples.
    TooShort,
    /// A NaN or infinite value in SP, PV or OP, or values so large that SP − PV or the spread of
    /// a signal overflows.
    NonFinite,
    /// PV or OP never moves.
    ConstantSignal,
    /// The control error does not oscillate regularly.
    NoOscillation,
    /// The oscillating loop's indices were scored.
    Votes,
}

/// Every threshold of the diagnosis (defaults: see each module and docs/diagnosis.md).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Thresholds {
    /// He et al.: SI ≤ this is no stiction.
    pub si_no_stiction: f64,
    /// He et al.: SI ≥ this is stiction.
    pub si_stiction: f64,
    /// Horch CCF: |Δφ| ≥ this (rad) is stiction.
    pub ccf_odd: f64,
    /// Horch CCF: |Δφ| ≤ this (rad) is no stiction.
    pub ccf_even: f64,
    /// Second-difference test: camel gain ≤ this is stiction.
    pub gaussian_gain: f64,
    /// Second-difference test: camel gain ≥ this is no stiction.
    pub camel_gain: f64,
    /// Verdict score at or above this is stiction, at or below its negative no stiction.
    pub score_stiction: f64,
}

impl Default for Thresholds {
    fn default() -> Self {
        Thresholds {
            si_no_stiction: curve_fit::SI_NO_STICTION,
            si_stiction: curve_fit::SI_STICTION,
            ccf_odd: ccf::ODD_PHASE,
            ccf_even: ccf::EVEN_PHASE,
            gaussian_gain: distribution::GAUSSIAN_GAIN,
            camel_gain: distribution::CAMEL_GAIN,
            score_stiction: SCORE_STICTION,
        }
    }
}

/// How the indices are combined into a verdict (the designs compared in
/// docs/diagnosis-history.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Design {
    /// Evidence score with our harmonic-coupling test (weights 1.5 / 1 / 0.5; commit bd7db83).
    CouplingScore,
    /// (B) Evidence score with Choudhury et al.'s NGI/NLI test in place of the coupling test
    /// (+1 nonlinear, −1 linear, 0 non-Gaussian but NLI ≤ 0.01; weight [`NGI_WEIGHT`]).
    NgiScore,
    /// (A) Choudhury et al.'s own rule: *stiction* if the oscillating loop's control error is
    /// nonlinear (NGI > 0.001 and NLI > 0.01), *no stiction* if it is linear (NGI ≤ 0.001) or does
    /// not oscillate, *inconclusive* otherwise.
    Choudhury,
    /// The learned verdict (issue 15): band-pass oscillation detection (Thornhill et al. 2003),
    /// then a logistic regression trained on the simulated corpus ([`model`]) over the indices
    /// and shape features ([`features`]).
    Learned,
}

/// The design the defaults use (docs/diagnosis.md).
pub const SHIPPED_DESIGN: Design = Design::Learned;

impl Design {
    /// Name as on the command line.
    pub fn name(self) -> &'static str {
        crate::names::serde_name(&self)
    }

    /// Parses [`Design::name`].
    pub fn parse(s: &str) -> Option<Design> {
        [
            Design::CouplingScore,
            Design::NgiScore,
            Design::Choudhury,
            Design::Learned,
        ]
        .into_iter()
        .find(|d| d.name() == s)
    }

    /// The evidence weights of the design ([`Design::Choudhury`] does not use them; it reports
    /// the score of [`Design::NgiScore`]).
    pub fn weights(self) -> EvidenceWeights {
        match self {
            Design::CouplingScore | Design::Learned => EvidenceWeights::default(),
            Design::NgiScore | Design::Choudhury => EvidenceWeights {
                coupling: 0.0,
                nonlinearity: NGI_WEIGHT,
                ..EvidenceWeights::default()
            },
        }
    }
}

/// How to diagnose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DiagnosisConfig {
    /// Loop dynamics.
    pub loop_type: LoopType,
    /// Thresholds of the indices.
    pub thresholds: Thresholds,
    /// How the verdict is formed.
    pub design: Design,
    /// Weights of the indices in the verdict score.
    pub weights: EvidenceWeights,
    /// Hägglund's load detector on the control error, if its parameters are known (it is
    /// reported, not voted: its limits depend on the signal range and tuning).
    pub hagglund: Option<HagglundConfig>,
}

impl DiagnosisConfig {
    /// The default configuration with design `design` and its weights.
    pub fn with_design(design: Design) -> DiagnosisConfig {
        DiagnosisConfig {
            design,
            weights: design.weights(),
            ..DiagnosisConfig::default()
        }
    }
}

impl Default for DiagnosisConfig {
    fn default() -> Self {
        DiagnosisConfig {
            loop_type: LoopType::SelfRegulating,
            thresholds: Thresholds::default(),
            design: SHIPPED_DESIGN,
            weights: SHIPPED_DESIGN.weights(),
            hagglund: None,
        }
    }
}

/// Oscillation found in the window, in seconds and signal units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct OscillationReport {
    /// ACF regularity test of the control error the gate used (period in samples of the series
    /// analysed; for the learned design: of the band-filtered ACF).
    pub regularity: Option<Regularity>,
    /// The gate's verdict (r > 1 and a significant ACF; for the learned design see
    /// [`crate::analysis::oscillation::detect`]).
    pub oscillating: bool,
    /// Band-pass detection (learned design): spectral peak, power shares, why not oscillating.
    pub detection: Option<Detection>,
    /// Period from the ACF, s: mean and spread of the period estimates.
    pub period_s: Option<Estimate>,
    /// PV amplitude (PV units) and period (s), cycle by cycle.
    pub pv: Option<Cycles>,
    /// OP amplitude (%) and period (s), cycle by cycle.
    pub op: Option<Cycles>,
    /// Hägglund's load detector, if configured.
    pub hagglund: Option<HagglundStatus>,
}

/// One index: its value, vote and signed evidence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Index<T> {
    /// The index's numbers.
    pub result: T,
    /// Its vote.
    pub vote: Vote,
    /// Signed evidence in [−1, 1]: −1 at or beyond the no-stiction threshold, +1 at or beyond the
    /// stiction threshold, linear in between (see [`evidence_between`]).
    pub evidence: f64,
}

/// Curve-fit index with the signal it was computed on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ShapeIndex {
    /// Which signal: "op" or "pv".
    pub signal: &'static str,
    /// The fit.
    pub fit: CurveFit,
}

/// The indices of one diagnosis (None: not applicable to the loop type, or not computable).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Indices {
    /// He et al. (2007) curve fit.
    pub curve_fit: Option<Index<ShapeIndex>>,
    /// Horch (1999) OP–PV cross-correlation (self-regulating loops).
    pub cross_correlation: Option<Index<CrossCorrelation>>,
    /// Horch's second-difference distribution test (integrating loops).
    pub second_difference: Option<Index<SecondDifference>>,
    /// Harmonic phase coupling of the control error.
    pub coupling: Option<Index<HarmonicCoupling>>,
    /// Choudhury et al. (2004) squared bicoherence of the control error: NGI and NLI.
    pub nonlinearity: Option<Index<Bicoherence>>,
    /// Kano et al. (2004) stuck periods (learned design; a feature, no vote).
    pub stuck: Option<StuckPeriods>,
    /// Yamashita (2006) OP–MV movement patterns (learned design; a feature, no vote).
    pub movement: Option<MovementPatterns>,
}

/// Weights of the indices in the verdict score.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EvidenceWeights {
    /// He et al. curve fit.
    pub curve_fit: f64,
    /// Horch CCF (self-regulating loops).
    pub cross_correlation: f64,
    /// Horch second difference (integrating loops).
    pub second_difference: f64,
    /// Harmonic coupling.
    pub coupling: f64,
    /// NGI/NLI bicoherence test.
    pub nonlinearity: f64,
}

impl Default for EvidenceWeights {
    fn default() -> Self {
        EvidenceWeights {
            curve_fit: SHAPE_WEIGHT,
            cross_correlation: PHASE_WEIGHT,
            second_difference: PHASE_WEIGHT,
            coupling: COUPLING_WEIGHT,
            nonlinearity: 0.0,
        }
    }
}

impl Indices {
    /// Weighted mean evidence of the computed indices and their total weight (`(0, 0)` if none).
    pub fn score(&self, w: &EvidenceWeights) -> (f64, f64) {
        let items = [
            (self.curve_fit.map(|i| i.evidence), w.curve_fit),
            (
                self.cross_correlation.map(|i| i.evidence),
                w.cross_correlation,
            ),
            (
                self.second_difference.map(|i| i.evidence),
                w.second_difference,
            ),
            (self.coupling.map(|i| i.evidence), w.coupling),
            (self.nonlinearity.map(|i| i.evidence), w.nonlinearity),
        ];
        let (mut sum, mut total) = (0.0, 0.0);
        for (e, wt) in items {
            if let Some(e) = e.filter(|_| wt > 0.0) {
                sum += wt * e;
                total += wt;
            }
        }
        if total > 0.0 {
            (sum / total, total)
        } else {
            (0.0, 0.0)
        }
    }

    fn votes(&self) -> [Vote; 5] {
        [
            self.curve_fit.map_or(Vote::Undetermined, |i| i.vote),
            self.cross_correlation
                .map_or(Vote::Undetermined, |i| i.vote),
            self.second_difference
                .map_or(Vote::Undetermined, |i| i.vote),
            self.coupling.map_or(Vote::Undetermined, |i| i.vote),
            self.nonlinearity.map_or(Vote::Undetermined, |i| i.vote),
        ]
    }
}

/// A compensator to try, with parameters from the diagnosis.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Recommendation {
    /// Knocker (Hägglund 2002): a = d/2 with d the apparent stiction, τ = 2h, h_k = 5h.
    pub knocker: Method,
    /// Sinusoid (the seed paper): A = 2a with a the OP amplitude of the oscillation,
    /// ω = 8·2π/T with T its period.
    pub sinusoid: Method,
}

/// Everything the diagnosis found about one window of one loop.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Diagnosis {
    /// Samples used.
    pub samples: usize,
    /// Sample time, s.
    pub sample_time: f64,
    /// Loop type assumed.
    pub loop_type: LoopType,
    /// The verdict.
    pub verdict: Verdict,
    /// Why.
    pub reason: Reason,
    /// Indices voting stiction and no stiction (reported; the verdict uses [`Diagnosis::score`]).
    pub votes: [usize; 2],
    /// Weighted mean evidence of the computed indices, in [−1, 1] (None unless the loop
    /// oscillates).
    pub score: Option<f64>,
    /// The oscillation.
    pub oscillation: OscillationReport,
    /// The indices (empty unless the loop oscillates).
    pub indices: Indices,
    /// Apparent stiction from the OP–PV ellipse (only computed for an oscillating loop).
    pub apparent_stiction: Option<ApparentStiction>,
    /// Compensator to try (only for a stiction verdict).
    pub recommendation: Option<Recommendation>,
    /// Block-averaging factor of the analysed series (learned design; 1: raw samples).
    pub decimation: usize,
    /// The learned verdict's probability and per-feature contributions (learned design,
    /// oscillating loops).
    pub model: Option<Explanation>,
}

/// Buffers for one diagnosis of up to `capacity` samples, allocated once.
#[derive(Debug, Clone)]
pub struct Workspace {
    capacity: usize,
    e: Vec<f64>,
    pv: Vec<f64>,
    op: Vec<f64>,
    a: Vec<f64>,
    b: Vec<f64>,
    acf: Vec<f64>,
    c: Vec<f64>,
    corr: Correlator,
    cycles: CycleScratch,
    coupling: coupling::CouplingScratch,
    bicoherence: bicoherence::BicoherenceScratch,
    dec: [Vec<f64>; 3],
    model: std::borrow::Cow<'static, Model>,
}

impl Workspace {
    /// Buffers for windows of up to `capacity` samples.
    pub fn new(capacity: usize) -> Workspace {
        let c = capacity.max(MIN_SAMPLES);
        distribution::prepare();
        Workspace {
            capacity: c,
            e: vec![0.0; c],
            pv: vec![0.0; c],
            op: vec![0.0; c],
            a: vec![0.0; 2 * c + 1],
            b: vec![0.0; 2 * c + 1],
            acf: vec![0.0; c],
            c: vec![0.0; c],
            corr: Correlator::new(c),
            cycles: CycleScratch::new(c),
            coupling: coupling::CouplingScratch::new(c),
            bicoherence: bicoherence::BicoherenceScratch::new(),
            dec: [
                vec![0.0; WORK_LEN],
                vec![0.0; WORK_LEN],
                vec![0.0; WORK_LEN],
            ],
            model: std::borrow::Cow::Borrowed(Model::shipped()),
        }
    }

    /// The longest window this workspace takes.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Uses model `m` for the learned verdict instead of the committed one (training and tests).
    pub fn set_model(&mut self, m: Model) {
        self.model = std::borrow::Cow::Owned(m);
    }
}

/// Signed evidence of an index value `v` with no-stiction threshold `no_max` and stiction
/// threshold `yes_min` (`no_max < yes_min`): −1 at or below `no_max`, +1 at or above `yes_min`,
/// linear in between. 0 for a non-finite value.
pub fn evidence_between(v: f64, no_max: f64, yes_min: f64) -> f64 {
    if !v.is_finite() || yes_min <= no_max {
        return 0.0;
    }
    let mid = 0.5 * (no_max + yes_min);
    let half = 0.5 * (yes_min - no_max);
    ((v - mid) / half).clamp(-1.0, 1.0)
}

fn vote_between(v: f64, no_max: f64, yes_min: f64) -> Vote {
    if v >= yes_min {
        Vote::Stiction
    } else if v <= no_max {
        Vote::NoStiction
    } else {
        Vote::Undetermined
    }
}

fn seconds(c: Cycles, h: f64) -> Cycles {
    Cycles {
        amplitude: c.amplitude,
        period: c.period.scaled(h),
    }
}

/// Diagnoses a recorded series (equal-length `sp`, `pv`, `op`, sample time `h` s). Allocates a
/// [`Workspace`] for it; use [`diagnose_with`] to reuse one.
pub fn diagnose(sp: &[f64], pv: &[f64], op: &[f64], h: f64, cfg: &DiagnosisConfig) -> Diagnosis {
    let n = sp.len().min(pv.len()).min(op.len());
    let mut ws = Workspace::new(n);
    diagnose_with(sp, pv, op, h, cfg, &mut ws)
}

/// Diagnoses the last `ws.capacity()` samples of `sp`, `pv`, `op` with the buffers of `ws`. No
/// allocation. The learned design analyses at most [`WORK_LEN`] (block-averaged) samples.
#[allow(clippy::needless_range_loop)] // parallel index over three decimated series
pub fn diagnose_with(
    sp: &[f64],
    pv: &[f64],
    op: &[f64],
    h: f64,
    cfg: &DiagnosisConfig,
    ws: &mut Workspace,
) -> Diagnosis {
    let len = sp.len().min(pv.len()).min(op.len());
    let n = len.min(ws.capacity);
    let (sp, pv, op) = (&sp[len - n..len], &pv[len - n..len], &op[len - n..len]);
    if cfg.design != Design::Learned || n <= WORK_LEN {
        return diagnose_series(sp, pv, op, h, cfg, ws, 1, None);
    }
    let finite = sp.iter().chain(pv).chain(op).all(|v| v.is_finite());
    let m = n.div_ceil(WORK_LEN);
    let nd = n / m;
    let start = n - nd * m;
    let mut dec = std::mem::take(&mut ws.dec);
    for (src, dst) in [sp, pv, op].into_iter().zip(dec.iter_mut()) {
        crate::analysis::signal::decimate_into(&src[start..], m, dst);
    }
    let mut use_dec = true;
    // The decimated record's detection, while ws.e still holds its detrended error.
    let mut known = None;
    if finite {
        // Is the cycle still visible after block averaging?
        for i in 0..nd {
            ws.a[i] = dec[0][i] - dec[1][i];
        }
        detrend_into(&ws.a[..nd], &mut ws.e);
        let det = detect(&ws.e[..nd], &mut ws.acf, &mut ws.corr);
        let fast = det
            .regularity
            .is_none_or(|r| r.period < MIN_DECIMATED_PERIOD);
        if !det.oscillating || fast {
            // Look at the newest raw samples for a fast cycle.
            let k = n - WORK_LEN;
            for i in 0..WORK_LEN {
                ws.a[i] = sp[k + i] - pv[k + i];
            }
            detrend_into(&ws.a[..WORK_LEN], &mut ws.e);
            let raw = detect(&ws.e[..WORK_LEN], &mut ws.acf, &mut ws.corr);
            if raw.oscillating && (fast || !det.oscillating) {
                use_dec = false;
            }
        } else {
            known = Some(det);
        }
    }
    let mut d = if use_dec {
        diagnose_series(
            &dec[0][..nd],
            &dec[1][..nd],
            &dec[2][..nd],
            h * m as f64,
            cfg,
            ws,
            m,
            known,
        )
    } else {
        let k = n - WORK_LEN;
        diagnose_series(&sp[k..], &pv[k..], &op[k..], h, cfg, ws, 1, None)
    };
    ws.dec = dec;
    d.samples = n;
    d.sample_time = h;
    d
}

/// The diagnosis of one (possibly decimated) series. `known`: the detection of this very series
/// (learned design), already run by [`diagnose_with`] with its detrended error in `ws.e`; it is
/// then not run again. Phases: screen the input, detect the oscillation, compute the indices,
/// then the learned or the voted verdict.
#[allow(clippy::too_many_arguments)]
fn diagnose_series(
    sp: &[f64],
    pv: &[f64],
    op: &[f64],
    h: f64,
    cfg: &DiagnosisConfig,
    ws: &mut Workspace,
    decimation: usize,
    known: Option<Detection>,
) -> Diagnosis {
    let n = sp.len().min(pv.len()).min(op.len());
    let mut d = empty_diagnosis(n, h, cfg.loop_type, decimation);
    if let Some(reason) = screen(n, sp, pv, op) {
        d.reason = reason;
        return d;
    }
    let Some((period, fits)) = oscillation_of(&mut d, sp, pv, op, h, cfg, ws, known) else {
        d.verdict = Verdict::NoStiction;
        d.reason = Reason::NoOscillation;
        return d;
    };
    let learned = cfg.design == Design::Learned;
    shape_indices(&mut d, n, period, fits, cfg, ws);
    nonlinearity_indices(&mut d, n, period, learned, ws);
    let integrating = cfg.loop_type == LoopType::Integrating;
    d.apparent_stiction = ellipse::apparent_stiction(&ws.op[..n], &ws.pv[..n], period, integrating);
    if learned {
        learned_verdict(&mut d, op, n, period, cfg, ws);
    } else {
        voted_verdict(&mut d, cfg);
    }
    if d.verdict == Verdict::Stiction {
        d.recommendation = recommend(&d);
    }
    d
}

/// A diagnosis with nothing found yet: inconclusive, reason [`Reason::TooShort`].
fn empty_diagnosis(n: usize, h: f64, loop_type: LoopType, decimation: usize) -> Diagnosis {
    Diagnosis {
        samples: n,
        sample_time: h,
        loop_type,
        verdict: Verdict::Inconclusive,
        reason: Reason::TooShort,
        votes: [0, 0],
        score: None,
        oscillation: OscillationReport {
            regularity: None,
            oscillating: false,
            period_s: None,
            pv: None,
            op: None,
            hagglund: None,
            detection: None,
        },
        indices: Indices {
            curve_fit: None,
            cross_correlation: None,
            second_difference: None,
            coupling: None,
            nonlinearity: None,
            stuck: None,
            movement: None,
        },
        apparent_stiction: None,
        recommendation: None,
        decimation,
        model: None,
    }
}

/// Why the series (`n` samples long) cannot be diagnosed at all (too short, not finite, a
/// constant signal), if so.
fn screen(n: usize, sp: &[f64], pv: &[f64], op: &[f64]) -> Option<Reason> {
    if n < MIN_SAMPLES {
        return Some(Reason::TooShort);
    }
    if !sp.iter().chain(pv).chain(op).all(|v| v.is_finite()) {
        return Some(Reason::NonFinite);
    }
    // Values so large that SP − PV or a spread overflows (beyond about 1e154) leave every
    // correlation NaN: as unusable as an infinite value, not a loop that does not oscillate.
    let (pv_sd, op_sd) = (std_dev(pv), std_dev(op));
    if !(pv_sd.is_finite() && op_sd.is_finite() && error_spread(sp, pv).is_finite()) {
        return Some(Reason::NonFinite);
    }
    if pv_sd <= 0.0 || op_sd <= 0.0 {
        return Some(Reason::ConstantSignal);
    }
    None
}

/// Population standard deviation of the control error SP − PV (not finite if an error or its
/// spread overflows).
fn error_spread(sp: &[f64], pv: &[f64]) -> f64 {
    let n = sp.len().min(pv.len());
    if n < 2 {
        return 0.0;
    }
    let m = sp.iter().zip(pv).map(|(s, p)| s - p).sum::<f64>() / n as f64;
    let ss: f64 = sp.iter().zip(pv).map(|(s, p)| (s - p - m).powi(2)).sum();
    (ss / n as f64).sqrt()
}

/// He et al.'s curve fits of OP and of PV (each where the loop type asks for it).
#[derive(Clone, Copy)]
struct CurveFits {
    op: Option<CurveFit>,
    pv: Option<CurveFit>,
}

/// Detects and characterises the oscillation of the control error into `d.oscillation`; leaves
/// the detrended error in `ws.e` and the detrended PV and OP in `ws.pv`, `ws.op`. Returns the
/// period in samples if the loop oscillates, and the curve fits of PV and OP: each is fitted right
/// after its characterisation, from the same smoothing and half cycles.
#[allow(clippy::too_many_arguments)]
fn oscillation_of(
    d: &mut Diagnosis,
    sp: &[f64],
    pv: &[f64],
    op: &[f64],
    h: f64,
    cfg: &DiagnosisConfig,
    ws: &mut Workspace,
    known: Option<Detection>,
) -> Option<(f64, CurveFits)> {
    let n = d.samples;
    for i in 0..n {
        ws.a[i] = sp[i] - pv[i];
    }
    if let Some(hc) = cfg.hagglund {
        let mut hg = Hagglund::new(hc, h);
        ws.a[..n].iter().for_each(|&e| {
            hg.push(e);
        });
        d.oscillation.hagglund = Some(hg.status());
    }
    let reg = if cfg.design == Design::Learned {
        let det = match known {
            Some(det) => det,
            None => {
                detrend_into(&ws.a[..n], &mut ws.e);
                detect(&ws.e[..n], &mut ws.acf, &mut ws.corr)
            }
        };
        d.oscillation.detection = Some(det);
        det.regularity
            .filter(|_| det.oscillating)
            .or(det.regularity)
    } else {
        regularity_of(&ws.a[..n], &mut ws.e, &mut ws.acf, &mut ws.corr)
    };
    // ws.e now holds the detrended error.
    detrend_into(pv, &mut ws.pv);
    detrend_into(op, &mut ws.op);
    d.oscillation.regularity = reg;
    d.oscillation.oscillating = match d.oscillation.detection {
        Some(det) => det.oscillating,
        None => reg.is_some_and(|r| r.is_oscillating()),
    };
    let reg = reg.filter(|_| d.oscillation.oscillating)?;
    let period = reg.period;
    d.oscillation.period_s = Some(
        Estimate {
            value: period,
            std: reg.period_std,
            n: reg.estimates,
        }
        .scaled(h),
    );
    let (fit_op, fit_pv) = match cfg.loop_type {
        LoopType::SelfRegulating => (true, false),
        LoopType::Integrating => (false, true),
        LoopType::Unknown => (true, true),
    };
    let mut fits = CurveFits { op: None, pv: None };
    d.oscillation.pv = characterise(&ws.pv[..n], period, &mut ws.cycles).map(|c| seconds(c, h));
    if fit_pv {
        fits.pv = curve_fit::curve_fit_characterised(&ws.cycles);
    }
    d.oscillation.op = characterise(&ws.op[..n], period, &mut ws.cycles).map(|c| seconds(c, h));
    if fit_op {
        fits.op = curve_fit::curve_fit_characterised(&ws.cycles);
    }
    Some((period, fits))
}

/// The shape and correlation indices: He et al.'s curve fit (from `fits`), Horch's
/// cross-correlation and the second-difference test (each where the loop type or the learned
/// design asks for it).
fn shape_indices(
    d: &mut Diagnosis,
    n: usize,
    period: f64,
    fits: CurveFits,
    cfg: &DiagnosisConfig,
    ws: &mut Workspace,
) {
    let learned = cfg.design == Design::Learned;
    let t = &cfg.thresholds;
    let shape = |fit: CurveFit, signal: &'static str| Index {
        result: ShapeIndex { signal, fit },
        vote: vote_between(fit.si, t.si_no_stiction, t.si_stiction),
        evidence: evidence_between(fit.si, t.si_no_stiction, t.si_stiction),
    };
    let (fit_op, fit_pv) = (
        fits.op.map(|f| shape(f, "op")),
        fits.pv.map(|f| shape(f, "pv")),
    );
    d.indices.curve_fit = match cfg.loop_type {
        LoopType::SelfRegulating => fit_op,
        LoopType::Integrating => fit_pv,
        LoopType::Unknown => match (fit_op, fit_pv) {
            (Some(a), Some(b)) => Some(if b.result.fit.si > a.result.fit.si {
                b
            } else {
                a
            }),
            (a, b) => a.or(b),
        },
    };
    if cfg.loop_type == LoopType::SelfRegulating || learned {
        d.indices.cross_correlation = ccf::cross_correlation(
            &ws.op[..n],
            &ws.pv[..n],
            period,
            &mut ws.corr,
            &mut ws.b,
            &mut ws.a,
        )
        .map(|c| Index {
            result: c,
            vote: vote_between(c.phase.abs(), t.ccf_even, t.ccf_odd),
            evidence: evidence_between(c.phase.abs(), t.ccf_even, t.ccf_odd),
        });
    }
    if cfg.loop_type == LoopType::Integrating || learned {
        d.indices.second_difference =
            distribution::second_difference(&ws.pv[..n], period, &mut ws.a, &mut ws.b).map(|s| {
                // A small camel gain (Gaussian) means stiction: invert the scale.
                let noisy = s.signal_to_noise < distribution::NOISE_FACTOR;
                Index {
                    result: s,
                    vote: if noisy {
                        Vote::Undetermined
                    } else {
                        vote_between(-s.camel_gain, -t.camel_gain, -t.gaussian_gain)
                    },
                    evidence: if noisy {
                        0.0
                    } else {
                        evidence_between(-s.camel_gain, -t.camel_gain, -t.gaussian_gain)
                    },
                }
            });
    }
}

/// The nonlinearity indices of the detrended error in `ws.e`: harmonic coupling, and (not for
/// the learned design) the bicoherence test.
fn nonlinearity_indices(
    d: &mut Diagnosis,
    n: usize,
    period: f64,
    learned: bool,
    ws: &mut Workspace,
) {
    d.indices.coupling =
        coupling::harmonic_coupling(&ws.e[..n], period, &mut ws.coupling).map(|c| {
            let (vote, evidence) = match c.outcome {
                Coupling::Nonlinear => (Vote::Stiction, 1.0),
                Coupling::Linear => (Vote::NoStiction, -1.0),
                Coupling::Undetermined => (Vote::Undetermined, 0.0),
            };
            Index {
                result: c,
                vote,
                evidence,
            }
        });

    d.indices.nonlinearity = if learned {
        None
    } else {
        bicoherence::bicoherence(&ws.e[..n], &mut ws.bicoherence)
    }
    .map(|b| {
        let (vote, evidence) = match b.outcome {
            Gaussianity::Nonlinear => (Vote::Stiction, 1.0),
            Gaussianity::Linear => (Vote::NoStiction, -1.0),
            Gaussianity::NonGaussian => (Vote::Undetermined, 0.0),
        };
        Index {
            result: b,
            vote,
            evidence,
        }
    });
}

/// The learned design's verdict: the stuck-period and movement-pattern tests on the MV proxy,
/// then the model's probability of stiction against its two thresholds.
fn learned_verdict(
    d: &mut Diagnosis,
    op: &[f64],
    n: usize,
    period: f64,
    cfg: &DiagnosisConfig,
    ws: &mut Workspace,
) {
    let integrating = cfg.loop_type == LoopType::Integrating;
    // MV proxy into c (PV, or its rate of change for an integrating loop).
    stuck::mv_proxy(&ws.pv[..n], period, integrating, &mut ws.a, &mut ws.c);
    d.indices.stuck = stuck::stuck_periods(&ws.op[..n], &ws.c[..n], period, &mut ws.a, &mut ws.b);
    d.indices.movement =
        qualitative::movement_patterns(&ws.op[..n], &ws.c[..n], period, &mut ws.a, &mut ws.b);
    let f = features_of(d, op, ws, n, period, integrating);
    let ex = ws.model.explain(cfg.loop_type, &f);
    d.score = Some(2.0 * ex.probability - 1.0);
    d.verdict = if ex.probability >= ws.model.p_stiction {
        Verdict::Stiction
    } else if ex.probability <= ws.model.p_no_stiction {
        Verdict::NoStiction
    } else {
        Verdict::Inconclusive
    };
    d.model = Some(ex);
    count_votes(d);
}

/// The earlier designs' verdict: the weighted evidence score, or Choudhury et al.'s NGI/NLI
/// outcome alone.
fn voted_verdict(d: &mut Diagnosis, cfg: &DiagnosisConfig) {
    let t = &cfg.thresholds;
    count_votes(d);
    let (score, weight) = d.indices.score(&cfg.weights);
    d.score = Some(score);
    d.verdict = if cfg.design == Design::Choudhury {
        match d.indices.nonlinearity.map(|i| i.result.outcome) {
            Some(Gaussianity::Nonlinear) => Verdict::Stiction,
            Some(Gaussianity::Linear) => Verdict::NoStiction,
            Some(Gaussianity::NonGaussian) | None => Verdict::Inconclusive,
        }
    } else if weight < MIN_EVIDENCE_WEIGHT {
        Verdict::Inconclusive
    } else if score >= t.score_stiction {
        Verdict::Stiction
    } else if score <= -t.score_stiction {
        Verdict::NoStiction
    } else {
        Verdict::Inconclusive
    };
}

/// The indices' votes for and against stiction into `d.votes`; reason [`Reason::Votes`].
fn count_votes(d: &mut Diagnosis) {
    let votes = d.indices.votes();
    d.votes = [
        votes.iter().filter(|&&v| v == Vote::Stiction).count(),
        votes.iter().filter(|&&v| v == Vote::NoStiction).count(),
    ];
    d.reason = Reason::Votes;
}

/// The learned verdict's features of an oscillating loop (detrended PV and OP in `ws`, the MV
/// proxy in `ws.c`, the raw OP in `op`); uses `ws.a` and `ws.b` as scratch.
fn features_of(
    d: &Diagnosis,
    op: &[f64],
    ws: &mut Workspace,
    n: usize,
    period: f64,
    integrating: bool,
) -> Features {
    use features::kurtosis;
    let mut f = Features::neutral();
    let ix = &d.indices;
    f.set(0, ix.curve_fit.map(|i| i.result.fit.si));
    f.set(1, ix.cross_correlation.map(|i| i.result.phase.abs()));
    f.set(
        2,
        ix.second_difference
            .map(|i| i.result.camel_gain.clamp(-0.5, 0.5)),
    );
    f.set(3, ix.coupling.map(|i| i.evidence));
    f.set(4, ix.stuck.map(|s| s.travel_share));
    f.set(5, ix.movement.map(|m| m.rho1));
    f.set(6, ix.movement.map(|m| m.stick_slip));
    let light = ((period / 60.0).round() as usize).max(1);
    let (tri, sq) = if integrating {
        (&ws.pv[..n], &ws.c[..n])
    } else {
        (&ws.op[..n], &ws.pv[..n])
    };
    smooth_into(tri, light, &mut ws.a);
    f.set(7, kurtosis(&ws.a[..n]).map(|k| k.min(10.0)));
    smooth_into(sq, light, &mut ws.a);
    f.set(8, kurtosis(&ws.a[..n]).map(|k| k.min(10.0)));
    if let Some(det) = d.oscillation.detection {
        f.set(9, det.regularity.map(|r| r.r.max(0.1).log10()));
        f.set(10, det.regularity.map(|r| r.acf_at_period));
        f.set(11, det.peak.map(|p| p.band_fraction));
    }
    f.set(
        12,
        d.oscillation
            .pv
            .map(|c| (noise_std(&ws.pv[..n]) / c.amplitude.value.max(1e-12)).min(5.0)),
    );
    f.set(
        13,
        d.oscillation
            .pv
            .filter(|c| c.period.n > 1 && c.period.value > 0.0)
            .map(|c| (c.period.std / c.period.value).min(2.0)),
    );
    f.set(
        14,
        d.apparent_stiction
            .filter(|s| s.op_fundamental > 0.0)
            .map(|s| (s.width / (2.0 * s.op_fundamental)).min(2.0)),
    );
    let a_op = d.oscillation.op.map_or(0.0, |c| c.amplitude.value);
    let h = hammerstein::hammerstein(&op[..n], &ws.pv[..n], period, a_op, &mut ws.a, &mut ws.b);
    f.set(15, h.map(|h| h.gain));
    f.set(16, h.map(|h| h.band));
    f.set(17, h.map(|h| h.linear_fit));
    f
}

/// The compensators to try for a diagnosed loop: needs an apparent stiction, an OP amplitude and a
/// period.
pub fn recommend(d: &Diagnosis) -> Option<Recommendation> {
    let s = d.apparent_stiction?;
    let a_op = d.oscillation.op?.amplitude.value;
    let period = d.oscillation.period_s?.value;
    Some(Recommendation {
        knocker: Method::Knocker {
            amplitude: s.width / 2.0,
            pulse_width: KNOCKER_PULSE_WIDTH,
            pulse_interval: KNOCKER_PULSE_INTERVAL,
        },
        sinusoid: Method::Sinusoid {
            amplitude: 2.0 * a_op,
            omega: None,
            multiplier: Some(SINUSOID_MULTIPLIER),
            period: Some(period),
        },
    })
}

/// Streaming diagnosis for a daemon: push one (SP, PV, OP) sample per tick, ask for a diagnosis
/// when wanted. Holds the last `capacity` samples; every buffer is allocated in [`Diagnoser::new`],
/// so neither [`Diagnoser::push`] (O(1)) nor [`Diagnoser::diagnose`] (O(N log N) plus the curve fit)
/// allocates: the returned [`Diagnosis`] holds no heap data (tests/it/alloc_free.rs checks this with a
/// counting allocator).
#[derive(Debug, Clone)]
pub struct Diagnoser {
    cfg: DiagnosisConfig,
    h: f64,
    sp: Ring,
    pv: Ring,
    op: Ring,
    snap: [Vec<f64>; 3],
    ws: Workspace,
    hagglund: Option<Hagglund>,
    pushed: u64,
}

impl Diagnoser {
    /// A diagnoser over the last `capacity` samples at sample time `h` s.
    pub fn new(capacity: usize, h: f64, cfg: DiagnosisConfig) -> Diagnoser {
        let c = capacity.max(MIN_SAMPLES);
        Diagnoser {
            cfg,
            h,
            sp: Ring::new(c),
            pv: Ring::new(c),
            op: Ring::new(c),
            snap: [vec![0.0; c], vec![0.0; c], vec![0.0; c]],
            ws: Workspace::new(c),
            hagglund: cfg.hagglund.map(|hc| Hagglund::new(hc, h)),
            pushed: 0,
        }
    }

    /// Feeds one sample. Samples with a non-finite value are dropped (counted in
    /// [`Diagnoser::pushed`] only if accepted). O(1), no allocation.
    #[inline]
    pub fn push(&mut self, sp: f64, pv: f64, op: f64) {
        if !(sp.is_finite() && pv.is_finite() && op.is_finite()) {
            return;
        }
        self.sp.push(sp);
        self.pv.push(pv);
        self.op.push(op);
        if let Some(hg) = &mut self.hagglund {
            hg.push(sp - pv);
        }
        self.pushed += 1;
    }

    /// Samples accepted since construction or the last [`Diagnoser::reset`].
    pub fn pushed(&self) -> u64 {
        self.pushed
    }

    /// Samples in the window.
    pub fn len(&self) -> usize {
        self.pv.len()
    }

    /// True if the window is empty.
    pub fn is_empty(&self) -> bool {
        self.pv.is_empty()
    }

    /// Forgets the window (e.g. after compensation was switched on, a mode change or a setpoint
    /// step: the diagnosis should only see data of one operating regime).
    pub fn reset(&mut self) {
        self.sp.clear();
        self.pv.clear();
        self.op.clear();
        self.hagglund = self.cfg.hagglund.map(|hc| Hagglund::new(hc, self.h));
        self.pushed = 0;
    }

    /// Current state of Hägglund's detector (cheap; every sample since the last reset).
    pub fn hagglund(&self) -> Option<HagglundStatus> {
        self.hagglund.as_ref().map(|h| h.status())
    }

    /// Diagnoses the current window.
    pub fn diagnose(&mut self) -> Diagnosis {
        let n = self.sp.copy_into(&mut self.snap[0]);
        self.pv.copy_into(&mut self.snap[1]);
        self.op.copy_into(&mut self.snap[2]);
        let cfg = DiagnosisConfig {
            hagglund: None,
            ..self.cfg
        };
        let mut d = diagnose_with(
            &self.snap[0][..n],
            &self.snap[1][..n],
            &self.snap[2][..n],
            self.h,
            &cfg,
            &mut self.ws,
        );
        d.oscillation.hagglund = self.hagglund();
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evidence_is_linear_between_the_thresholds_and_clamped() {
        assert_eq!(evidence_between(0.4, 0.4, 0.6), -1.0);
        assert_eq!(evidence_between(0.6, 0.4, 0.6), 1.0);
        assert!(evidence_between(0.5, 0.4, 0.6).abs() < 1e-12);
        assert_eq!(evidence_between(0.05, 0.4, 0.6), -1.0);
        assert_eq!(evidence_between(0.95, 0.4, 0.6), 1.0);
        assert_eq!(evidence_between(f64::NAN, 0.4, 0.6), 0.0);
        assert_eq!(evidence_between(0.5, 0.6, 0.4), 0.0);
    }

    #[test]
    fn designs_parse_and_only_the_ngi_designs_let_ngi_vote() {
        for d in [Design::CouplingScore, Design::NgiScore, Design::Choudhury] {
            assert_eq!(Design::parse(d.name()), Some(d));
        }
        assert_eq!(Design::parse("bogus"), None);
        let shipped = DiagnosisConfig::default();
        assert_eq!(shipped.design, SHIPPED_DESIGN);
        assert_eq!(shipped.weights.nonlinearity, 0.0);
        let b = Design::NgiScore.weights();
        assert_eq!((b.coupling, b.nonlinearity), (0.0, NGI_WEIGHT));
        assert_eq!(b.curve_fit, SHAPE_WEIGHT);
    }

    #[test]
    fn score_is_the_weighted_mean_of_the_computed_indices() {
        let ix = Indices {
            curve_fit: None,
            cross_correlation: None,
            second_difference: None,
            coupling: None,
            nonlinearity: None,
            stuck: None,
            movement: None,
        };
        assert_eq!(ix.score(&EvidenceWeights::default()), (0.0, 0.0));
        let fit = CurveFit {
            si: 0.7,
            mse_sine: 1.0,
            mse_triangle: 0.4,
            half_cycles: 10,
        };
        let ix = Indices {
            curve_fit: Some(Index {
                result: ShapeIndex { signal: "op", fit },
                vote: Vote::Stiction,
                evidence: 1.0,
            }),
            ..ix
        };
        let (s, w) = ix.score(&EvidenceWeights::default());
        assert_eq!((s, w), (1.0, SHAPE_WEIGHT));
        // The curve fit alone weighs less than a decided verdict needs.
        assert!(w < MIN_EVIDENCE_WEIGHT);
    }
}
