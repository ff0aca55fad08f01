//! Hammerstein identification of the loop's OP → PV path with a stiction model in front
//! (Srinivasan, Rengaswamy, Narasimhan & Miller 2005, "Control loop performance assessment. 2.
//! Hammerstein model approach for stiction diagnosis", Ind. Eng. Chem. Res. 44; Jelali 2008,
//! "Estimation of valve stiction in control loops using separable least-squares and global search
//! algorithms", Control Eng. Practice 16). The idea of both papers: a sticky valve is a static
//! (memory) nonlinearity between OP and the valve position MV, followed by the linear process.
//! Fit PV from OP once with a linear model and once with a two-parameter stiction model in front
//! of it; if the stiction model explains much more of PV, the valve is sticky. The nonlinear
//! parameters (S, J) are searched on a grid, the linear part is fitted by least squares for each
//! grid point (separable least squares, as Jelali does; Srinivasan et al. also grid S and J).
//!
//! Our formulation (every choice below is ours, fixed a priori; the index only enters the learned
//! verdict as features, never as a vote):
//!
//! - **Stiction model**: He, Wang, Pottmann & Qin (2007)'s residual-force model (the one in
//!   `crate::valve::he`), f_s = (S+J)/2, f_d = (S−J)/2, driven by the raw OP (a valve sees OP's
//!   increments, which detrending would change), starting at rest with residual force f_d (a
//!   periodic OP of peak-to-peak above S entrains it within half a cycle). Grid: S over
//!   [`S_GRID`] relative to OP's cycle amplitude A (half peak-to-peak), coarse below 0.8 A and in
//!   steps of 0.15 A from 0.8 A to 2 A, then the best point refined by ±0.075 A and ±0.0375 A;
//!   J ∈ {0, S/2, S} (backlash without jump, half, pure stick-slip). The fit is sharply peaked in
//!   S (a wrong S puts the slips at the wrong times and fits worse than the linear model), which
//!   is why the grid is dense where a stick-slip cycle puts S (OP must travel S between
//!   reversals, so S < 2A). A grid point whose valve moves fewer than [`MIN_MOVES`] times in the
//!   fitted stretch is skipped.
//! - **Linear part**: an output-error model linear in its parameters, a bank of four unit-gain
//!   first-order filters of the delayed input with fixed time constants T/32, T/8, T/2 and 2T (T
//!   the gate's period) plus a constant: PV̂[t] = c + Σ θ_k F_k(q) u[t−d]. Fixed-pole bases of
//!   this kind are how Gómez & Baeyens (2004, "Identification of block-oriented nonlinear
//!   systems using orthonormal bases", J. Process Control 14) fit Hammerstein models by plain
//!   least squares. The papers use ARX/ARMAX models fitted by their one-step prediction error
//!   instead; we do not, because on a slow loop sampled fast the one-step error is almost all
//!   measurement noise (PV[t] − a·PV[t−1] with a ≈ 1 − h/τ: a triangle in place of a square wave
//!   at the input changes the equation error by a share of order (h/τ)², invisible under any
//!   noise), while the simulation error sees the whole shape of PV. The 2T filter stands in for
//!   the integrator of an integrating loop (at the cycle's frequency its phase is −85°); no
//!   separate treatment of integrating loops.
//! - **Delay** d: chosen among {T/32, T/16, T/8, T/4} (rounded, at least one averaged sample,
//!   at most an eighth of the window) by the linear fit, then kept for the stiction fits. Never
//!   zero: OP carries the same sample's PV noise through the controller, which a zero-delay fit
//!   would "explain" (the closed-loop bias; with d = 0 allowed, the noisy sticky test loop
//!   gained −0.02, less than its linear twin with a square wave).
//! - **Window**: the newest [`FIT_PERIODS`] periods (at least [`MIN_WINDOW`] samples),
//!   block-averaged to at most [`SAMPLES_PER_PERIOD`] samples a period (the valve runs on the raw
//!   OP, its output is averaged like PV), each signal detrended over the window; the first period
//!   (at most a quarter of the window) after the delay is a warm-up and is not fitted.
//!
//! The index: `gain` = 1 − SSE(best stiction fit)/SSE(linear fit), the share of the linear
//! model's residual the stiction model removes; `band` = the best fit's S over A; `linear_fit` =
//! the linear model's R². Cost: about 50 fits of the at most 8 × 24 averaged samples plus the
//! valve on at most 8 periods of raw samples; no allocation (scratch is the caller's).

use crate::analysis::signal::detrend_in_place;
use serde::Serialize;

/// The S grid, relative to OP's cycle amplitude A (half peak-to-peak; ours): coarse below A,
/// in steps of [`S_STEP`] from 0.8 A to 2 A, where a stick-slip limit cycle puts it (OP must
/// travel at least S between reversals for the valve to move, so S < 2A; the fit is sharply
/// peaked in S, a coarser grid there misses the peak). A grid point whose valve never moves is
/// skipped ([`MIN_MOVES`]).
pub const S_GRID: [f64; 13] = [
    0.1, 0.2, 0.4, 0.6, 0.8, 0.95, 1.1, 1.25, 1.4, 1.55, 1.7, 1.85, 2.0,
];
/// Step of the fine part of [`S_GRID`]; the best grid point is refined by ± half and ± a quarter
/// of it.
pub const S_STEP: f64 = 0.15;
/// J of the grid, relative to S (ours).
pub const J_GRID: [f64; 3] = [0.0, 0.5, 1.0];
/// Fewest valve movements (stuck → moving) a grid point must make in the fitted stretch (ours).
pub const MIN_MOVES: usize = 2;
/// Time constants of the linear part's filter bank, relative to the period (ours).
pub const FILTER_TAUS: [f64; 4] = [1.0 / 32.0, 1.0 / 8.0, 0.5, 2.0];
/// Delays tried, relative to the period (ours; at least one averaged sample: OP carries the
/// same sample's PV noise through the controller, which a zero-delay fit would "explain").
pub const DELAYS: [f64; 4] = [1.0 / 32.0, 1.0 / 16.0, 1.0 / 8.0, 0.25];

/// Periods fitted, the newest (ours).
pub const FIT_PERIODS: f64 = 8.0;
/// Fewest samples in the fitted window when [`FIT_PERIODS`] periods are shorter (ours).
pub const MIN_WINDOW: usize = 256;
/// Samples a period is block-averaged down to, at most (ours).
pub const SAMPLES_PER_PERIOD: f64 = 24.0;
/// Fewest samples fitted.
const MIN_FIT: usize = 32;
/// Parameters of the linear part: the filters and a constant.
const NP: usize = FILTER_TAUS.len() + 1;

/// The Hammerstein stiction index of one window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Hammerstein {
    /// 1 − SSE(best stiction model)/SSE(linear model), clamped to [−1, 1].
    pub gain: f64,
    /// S of the best stiction model over OP's cycle amplitude.
    pub band: f64,
    /// J of the best stiction model over its S.
    pub jump: f64,
    /// R² of the linear model, clamped to [−1, 1].
    pub linear_fit: f64,
    /// Delay of the linear part, samples.
    pub delay: usize,
}

/// Hammerstein fit of `pv` from `op` (equal length; `op` raw: it drives the stiction model, and
/// a valve sees OP's increments, which detrending would change; `pv` raw or detrended), `period`
/// the oscillation period in samples, `a_op` OP's cycle amplitude (half peak-to-peak); `sa`, `sb`
/// scratch of at least `2·op.len()` each (`ws.a`, `ws.b` of the diagnosis). The newest [`FIT_PERIODS`] periods (at least
/// [`MIN_WINDOW`] samples) are block-averaged to at most [`SAMPLES_PER_PERIOD`] samples a period
/// and each signal is detrended over that window. `None` if the series is too short, not finite,
/// constant, or no fit can be made.
pub fn hammerstein(
    op: &[f64],
    pv: &[f64],
    period: f64,
    a_op: f64,
    sa: &mut [f64],
    sb: &mut [f64],
) -> Option<Hammerstein> {
    let n = op.len().min(pv.len()).min(sa.len() / 2).min(sb.len() / 2);
    if !(period.is_finite() && period > 0.0 && a_op.is_finite() && a_op > 0.0) {
        return None;
    }
    let k = ((period / SAMPLES_PER_PERIOD) as usize).max(1);
    let len = n.min(((FIT_PERIODS * period) as usize).max(MIN_WINDOW));
    let len = len - len % k;
    let (op, pv) = (&op[n - len..n], &pv[n - len..n]);
    if !op.iter().chain(pv).all(|v| v.is_finite()) {
        return None;
    }
    let (u_d, mv) = sa.split_at_mut(len);
    let (y, mv_raw) = sb.split_at_mut(len);
    let mv_raw = &mut mv_raw[..len];
    let m = crate::analysis::signal::decimate_into(op, k, u_d);
    crate::analysis::signal::decimate_into(pv, k, y);
    let (u_d, y, mv) = (&mut u_d[..m], &mut y[..m], &mut mv[..m]);
    detrend_in_place(u_d);
    detrend_in_place(y);
    let period = period / k as f64;
    let poles = FILTER_TAUS.map(|k| (-1.0 / (k * period).max(0.5)).exp());
    let warm = (period.round() as usize).min(m / 4);
    // The delay: the best linear fit among the candidates.
    let mut best_lin: Option<(f64, f64, usize)> = None; // (sse, r2, d)
    let mut last = usize::MAX;
    for f in DELAYS {
        let d = ((f * period).round() as usize).clamp(1, (m / 8).max(1));
        if d == last {
            continue;
        }
        last = d;
        if let Some((sse, r2)) = fit(u_d, y, d, warm, &poles) {
            if best_lin.is_none_or(|b| sse < b.0) {
                best_lin = Some((sse, r2, d));
            }
        }
    }
    let (sse_lin, r2_lin, d) = best_lin?;
    if sse_lin <= 0.0 {
        return None;
    }
    let start = d + warm;
    let y: &[f64] = y;
    // The valve runs on the raw OP (its slips fall between the averaged samples), its output is
    // block-averaged like PV.
    let mut eval = |rel: f64, jr: f64| -> Option<f64> {
        let s = rel * a_op;
        if he_valve(op, s, jr * s, start * k, mv_raw) < MIN_MOVES {
            return None;
        }
        crate::analysis::signal::decimate_into(mv_raw, k, mv);
        detrend_in_place(mv);
        fit(mv, y, d, warm, &poles).map(|f| f.0)
    };
    let mut best: Option<(f64, f64, f64)> = None; // (sse, S/A, J/S)
    for rel in S_GRID {
        for jr in J_GRID {
            if let Some(sse) = eval(rel, jr) {
                if best.is_none_or(|b| sse < b.0) {
                    best = Some((sse, rel, jr));
                }
            }
        }
    }
    // Refine S around the best grid point (its J kept): half, then a quarter of the fine step.
    let (mut sse, mut band, jump) = best?;
    for step in [0.5, 0.25] {
        let centre = band;
        for sign in [-1.0, 1.0] {
            let rel = centre + sign * step * S_STEP;
            if let Some(e) = eval(rel, jump).filter(|&e| e < sse) {
                (sse, band) = (e, rel);
            }
        }
    }
    Some(Hammerstein {
        gain: (1.0 - sse / sse_lin).clamp(-1.0, 1.0),
        band,
        jump,
        linear_fit: r2_lin.clamp(-1.0, 1.0),
        delay: d * k,
    })
}

/// He et al.'s (2007) residual-force model driven by `op` into `mv` (starting at rest at the
/// first input, residual force f_d); returns the number of stuck → moving transitions at or after sample `from`.
fn he_valve(op: &[f64], s: f64, j: f64, from: usize, mv: &mut [f64]) -> usize {
    let (f_s, f_d) = ((s + j) / 2.0, (s - j) / 2.0);
    let Some(&first) = op.first() else {
        return 0;
    };
    // At rest as if it had last moved up: a periodic OP of peak-to-peak above S entrains it
    // within half a cycle, whichever way OP goes first.
    let (mut y, mut u_prev, mut residual) = (first, first, f_d);
    let mut moving = false;
    let mut moves = 0;
    for (t, (&u, out)) in op.iter().zip(mv.iter_mut()).enumerate() {
        let cum = residual + (u - u_prev);
        if cum.abs() > f_s {
            let dir = cum.signum();
            residual = dir * f_d;
            y = u - dir * f_d;
            if !moving && t >= from {
                moves += 1;
            }
            moving = true;
        } else {
            residual = cum;
            moving = false;
        }
        u_prev = u;
        *out = y;
    }
    moves
}

/// Least-squares fit of `y` by the filter bank (poles `poles`) of `u` delayed by `d` samples plus
/// a constant, over samples `d + warm..`: (SSE, R²). `None` for too few samples, a constant
/// target or a singular system.
#[allow(clippy::needless_range_loop)] // symmetric matrix filled by index
fn fit(u: &[f64], y: &[f64], d: usize, warm: usize, poles: &[f64; NP - 1]) -> Option<(f64, f64)> {
    let n = u.len().min(y.len());
    let start = d + warm;
    if n < start + MIN_FIT {
        return None;
    }
    let [p0, p1, p2, p3] = *poles;
    let (g0, g1, g2, g3) = (1.0 - p0, 1.0 - p1, 1.0 - p2, 1.0 - p3);
    let (mut x0, mut x1, mut x2, mut x3) = (u[0], u[0], u[0], u[0]);
    // Warm-up: the filters run, nothing is accumulated (u[t − d] is u[0] before the record).
    for t in 0..start {
        let ut = u[t.saturating_sub(d)];
        x0 = p0 * x0 + g0 * ut;
        x1 = p1 * x1 + g1 * ut;
        x2 = p2 * x2 + g2 * ut;
        x3 = p3 * x3 + g3 * ut;
    }
    // Cross products of the regressors (x0..x3, 1) and with y.
    let mut g = [0.0f64; 15];
    let mut b = [0.0f64; NP];
    let mut yy = 0.0;
    for (&ut, &yt) in u[start - d..n - d].iter().zip(&y[start..n]) {
        x0 = p0 * x0 + g0 * ut;
        x1 = p1 * x1 + g1 * ut;
        x2 = p2 * x2 + g2 * ut;
        x3 = p3 * x3 + g3 * ut;
        g[0] += x0 * x0;
        g[1] += x0 * x1;
        g[2] += x0 * x2;
        g[3] += x0 * x3;
        g[4] += x0;
        g[5] += x1 * x1;
        g[6] += x1 * x2;
        g[7] += x1 * x3;
        g[8] += x1;
        g[9] += x2 * x2;
        g[10] += x2 * x3;
        g[11] += x2;
        g[12] += x3 * x3;
        g[13] += x3;
        b[0] += x0 * yt;
        b[1] += x1 * yt;
        b[2] += x2 * yt;
        b[3] += x3 * yt;
        b[4] += yt;
        yy += yt * yt;
    }
    let m = (n - start) as f64;
    g[14] = m;
    let ys = b[4];
    let syy = yy - ys * ys / m;
    if syy.is_nan() || syy <= 0.0 {
        return None;
    }
    let mut full = [[0.0f64; NP]; NP];
    let mut idx = 0;
    for i in 0..NP {
        for j in i..NP {
            full[i][j] = g[idx];
            full[j][i] = g[idx];
            idx += 1;
        }
    }
    let theta = solve(full, b)?;
    let explained: f64 = theta.iter().zip(&b).map(|(t, b)| t * b).sum();
    // SSE = y'y − θ'X'y at the least-squares solution; floored against rounding.
    let sse = (yy - explained).max(1e-12 * syy);
    Some((sse, 1.0 - sse / syy))
}

/// Solves the symmetric positive semi-definite system `g θ = b` by Cholesky with a small ridge
/// (10⁻⁹ of the mean diagonal) against a rank-deficient filter bank.
#[allow(clippy::needless_range_loop)] // Cholesky by index
fn solve(mut g: [[f64; NP]; NP], b: [f64; NP]) -> Option<[f64; NP]> {
    let ridge = 1e-9 * (0..NP).map(|i| g[i][i]).sum::<f64>() / NP as f64;
    for (i, row) in g.iter_mut().enumerate() {
        row[i] += ridge;
    }
    // In-place Cholesky: lower triangle L with g = L Lᵀ.
    for j in 0..NP {
        let mut s = g[j][j];
        for k in 0..j {
            s -= g[j][k] * g[j][k];
        }
        if s.is_nan() || s <= 0.0 {
            return None;
        }
        let l = s.sqrt();
        g[j][j] = l;
        for i in j + 1..NP {
            let mut s = g[i][j];
            for k in 0..j {
                s -= g[i][k] * g[j][k];
            }
            g[i][j] = s / l;
        }
    }
    let mut z = [0.0; NP];
    for i in 0..NP {
        let mut s = b[i];
        for k in 0..i {
            s -= g[i][k] * z[k];
        }
        z[i] = s / g[i][i];
    }
    let mut x = [0.0; NP];
    for i in (0..NP).rev() {
        let mut s = z[i];
        for k in i + 1..NP {
            s -= g[k][i] * x[k];
        }
        x[i] = s / g[i][i];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic Gaussian-ish noise (sum of uniforms from an LCG), unit variance.
    struct Noise(u64);
    impl Noise {
        fn next(&mut self) -> f64 {
            let mut s = 0.0;
            for _ in 0..12 {
                self.0 = self
                    .0
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                s += (self.0 >> 11) as f64 / (1u64 << 53) as f64;
            }
            s - 6.0
        }
    }

    /// A closed loop sampled at 1 s: FOPDT K = 1.5, τ = 40 s, θ = 6 s, PI Kc = 0.6, Ti = 40 s,
    /// setpoint 1, valve `sticky` (He model S = 4, J = 2) or linear; `disturbance(t)` is added
    /// to PV; PV noise σ `noise`. Returns (OP, PV) of samples 1000..5000.
    fn simulate(
        sticky: bool,
        disturbance: impl Fn(f64) -> f64,
        noise: f64,
    ) -> (Vec<f64>, Vec<f64>) {
        let (k, tau, theta, kc, ti) = (1.5, 40.0, 6usize, 0.6, 40.0);
        let a = (-1.0f64 / tau).exp();
        let (f_s, f_d) = (3.0, 1.0);
        let mut rng = Noise(7);
        let (mut x, mut integral) = (0.0, 0.0);
        let (mut mv, mut u_prev, mut residual) = (0.0, 0.0, 0.0f64);
        let mut delay = vec![0.0; theta + 1];
        let (mut ops, mut pvs) = (Vec::new(), Vec::new());
        for t in 0..5000 {
            let pv = x + disturbance(t as f64) + noise * rng.next();
            let e = 1.0 - pv;
            integral += e / ti;
            let op = kc * (e + integral);
            if sticky {
                let cum = residual + (op - u_prev);
                if cum.abs() > f_s {
                    residual = cum.signum() * f_d;
                    mv = op - cum.signum() * f_d;
                } else {
                    residual = cum;
                }
                u_prev = op;
            } else {
                mv = op;
            }
            delay.rotate_right(1);
            delay[0] = mv;
            x = a * x + (1.0 - a) * k * delay[theta];
            if t >= 1000 {
                ops.push(op);
                pvs.push(pv);
            }
        }
        (ops, pvs)
    }

    /// Period (samples, from mean crossings) and half peak-to-peak of `x`.
    fn period_and_amplitude(x: &[f64]) -> (f64, f64) {
        let m = x.iter().sum::<f64>() / x.len() as f64;
        let (lo, hi) = x
            .iter()
            .fold((f64::MAX, f64::MIN), |(l, h), &v| (l.min(v), h.max(v)));
        let band = (hi - lo) / 4.0;
        // Upward crossings of the mean with a hysteresis of a quarter of the peak-to-peak.
        let (mut ups, mut below) = (Vec::new(), false);
        for (i, &v) in x.iter().enumerate() {
            if v < m - band / 2.0 {
                below = true;
            } else if below && v > m + band / 2.0 {
                below = false;
                ups.push(i);
            }
        }
        let period = (ups[ups.len() - 1] - ups[0]) as f64 / (ups.len() - 1) as f64;
        (period, (hi - lo) / 2.0)
    }

    fn index(op: &[f64], pv: &[f64]) -> Hammerstein {
        let n = op.len();
        let (mut sa, mut sb) = (vec![0.0; 2 * n], vec![0.0; 2 * n]);
        let (period, a_op) = period_and_amplitude(op);
        hammerstein(op, pv, period, a_op, &mut sa, &mut sb).unwrap()
    }

    #[test]
    fn a_sticky_loop_gains_much_more_than_a_linear_loop_with_an_external_cycle() {
        for noise in [0.0, 0.2] {
            let (op, pv) = simulate(true, |_| 0.0, noise);
            let (period, a_pv) = period_and_amplitude(&pv);
            assert!(
                period > 60.0 && a_pv > 0.5,
                "no limit cycle: {period} {a_pv}"
            );
            let sticky = index(&op, &pv);
            // A linear valve with an external sinusoid of the same period and PV amplitude.
            let w = 2.0 * std::f64::consts::PI / period;
            let (op_l, pv_l) = simulate(false, |t| 2.0 * a_pv * (w * t).sin(), noise);
            let linear = index(&op_l, &pv_l);
            // And with a square wave.
            let (op_q, pv_q) = simulate(false, |t| a_pv * (w * t).sin().signum(), noise);
            let square = index(&op_q, &pv_q);
            assert!(
                sticky.gain > 0.3
                    && sticky.gain > linear.gain + 0.25
                    && sticky.gain > square.gain + 0.25,
                "noise {noise}: sticky {sticky:?}, sine {linear:?}, square {square:?}"
            );
        }
    }

    #[test]
    fn non_finite_constant_or_degenerate_input_gives_none() {
        let n = 500;
        let op: Vec<f64> = (0..n).map(|i| (i as f64 * 0.05).sin()).collect();
        let pv: Vec<f64> = (0..n).map(|i| (i as f64 * 0.05 - 0.3).sin()).collect();
        let (mut sa, mut sb) = (vec![0.0; 2 * n], vec![0.0; 2 * n]);
        let mut h = |op: &[f64], pv: &[f64], period: f64, a: f64| {
            hammerstein(op, pv, period, a, &mut sa, &mut sb)
        };
        assert!(h(&op, &pv, 125.0, 1.0).is_some());
        let mut bad = pv.clone();
        bad[7] = f64::NAN;
        assert_eq!(h(&op, &bad, 125.0, 1.0), None);
        assert_eq!(h(&op, &[0.5; 500], 125.0, 1.0), None);
        assert_eq!(h(&op, &pv, f64::NAN, 1.0), None);
        assert_eq!(h(&op, &pv, 125.0, 0.0), None);
        assert_eq!(h(&op[..20], &pv[..20], 125.0, 1.0), None);
    }

    #[test]
    fn the_he_valve_sticks_and_slips_by_its_band() {
        // A ramp up and down of ±1 through a valve with S = J = 0.5 (pure stick-slip).
        let op: Vec<f64> = (0..400)
            .map(|i| {
                let t = (i % 200) as f64 / 50.0;
                if t < 2.0 {
                    t - 1.0
                } else {
                    3.0 - t
                }
            })
            .collect();
        let mut mv = vec![0.0; op.len()];
        let moves = he_valve(&op, 0.5, 0.5, 0, &mut mv);
        assert!(moves >= 6, "{moves}");
        // The output is piecewise constant and never more than S from the input.
        assert!(op
            .iter()
            .zip(&mv)
            .all(|(u, y)| (u - y).abs() <= 0.5 + 1e-12));
        assert_eq!(he_valve(&op, 10.0, 10.0, 0, &mut mv), 0);
    }
}
