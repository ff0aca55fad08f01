//! The trainer of the learned verdict's second model kind (issue 15, round 3): gradient-boosted
//! decision trees with the logistic loss (Friedman 2001, "Greedy function approximation: a
//! gradient boosting machine", Ann. Statist. 29(5)), grown with Newton steps as in XGBoost (Chen &
//! Guestrin 2016, KDD: leaf weight −G/(H + λ), split gain G_L²/(H_L + λ) + G_R²/(H_R + λ) −
//! G²/(H + λ), with G, H the sums of the loss's first and second derivatives over a node's rows).
//!
//! Depth-wise trees up to [`BoostParams::depth`], every leaf with at least
//! [`BoostParams::min_leaf`] rows, shrinkage [`BoostParams::learning_rate`]; splits on histogram
//! bins (at most [`BoostParams::bins`] per feature, edges at quantiles of the fitting rows rounded
//! to 5 significant digits, so the committed thresholds are short). No subsampling, no randomness:
//! the same rows give the same trees. Node values are rounded to 6 significant digits *before*
//! they update the fit, so the committed file reproduces the training predictions exactly.
//! Inference (and the per-feature explanation) is in the core: [`crate::diagnosis::model`].
//!
//! Round 6: optional monotone constraints ([`BoostParams::monotone`]), built as XGBoost builds
//! its `monotone_constraints`: a split on a constrained feature is taken only if its two child
//! weights are ordered the constraint's way, every weight is clamped to the bounds its ancestors
//! set, and the children of a constrained split are bounded by the midpoint of their two weights,
//! so each tree, and so the sum, moves the log-odds one way only with that feature.

use crate::diagnosis::model::{Boosted, Node, Tree};
use crate::diagnosis::{Features, FEATURE_NAMES, N_FEATURES};
use serde::Serialize;

/// Settings of one boosted fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BoostParams {
    /// Largest tree depth (splits from root to leaf).
    pub depth: usize,
    /// Boosting rounds (trees).
    pub rounds: usize,
    /// Shrinkage of every node value.
    pub learning_rate: f64,
    /// Fewest fitting rows in a leaf.
    pub min_leaf: usize,
    /// L2 penalty on node values (λ of XGBoost).
    pub lambda: f64,
    /// Most histogram bins per feature.
    pub bins: usize,
    /// Per feature: +1 the log-odds may only rise with it, −1 only fall, 0 free.
    pub monotone: [i8; N_FEATURES],
}

/// Learning rate of round 3 (fixed in advance, docs/diagnosis-history.md, round 3).
pub const LEARNING_RATE: f64 = 0.1;
/// Min leaf size of round 3 (fixed in advance).
pub const MIN_LEAF: usize = 20;
/// λ of round 3 (fixed in advance).
pub const LAMBDA: f64 = 1.0;
/// Histogram bins of round 3 (fixed in advance).
pub const BINS: usize = 64;
/// Depths cross-validated (fixed in advance).
pub const DEPTHS: [usize; 3] = [2, 3, 4];
/// Rounds cross-validated (fixed in advance).
pub const ROUNDS: [usize; 2] = [100, 300];

/// Round 6's monotone constraints (docs/diagnosis-history.md, "Round 6 (issue 15): monotone
/// trees"): the literature indices whose papers give a one-sided rule. +1: more stiction as it
/// rises.
pub const MONOTONE: [(&str, i8); 6] = [
    ("si", 1),
    ("camel_gain", -1),
    ("coupling", 1),
    ("kano_stuck", 1),
    ("yamashita_rho1", 1),
    ("hammer_gain", 1),
];

/// [`MONOTONE`] as a per-feature vector in [`FEATURE_NAMES`] order.
pub fn monotone_vector() -> [i8; N_FEATURES] {
    let mut m = [0i8; N_FEATURES];
    for (name, sign) in MONOTONE {
        if let Some(i) = FEATURE_NAMES.iter().position(|n| *n == name) {
            m[i] = sign;
        }
    }
    m
}

impl BoostParams {
    /// Round 3's fixed settings with `depth` and `rounds`.
    pub fn round3(depth: usize, rounds: usize) -> BoostParams {
        BoostParams {
            depth,
            rounds,
            learning_rate: LEARNING_RATE,
            min_leaf: MIN_LEAF,
            lambda: LAMBDA,
            bins: BINS,
            monotone: [0; N_FEATURES],
        }
    }

    /// The trainer's settings with `depth` and `rounds`: round 3's, with round 6's
    /// [`MONOTONE`] constraints.
    pub fn shipped(depth: usize, rounds: usize) -> BoostParams {
        BoostParams {
            monotone: monotone_vector(),
            ..BoostParams::round3(depth, rounds)
        }
    }
}

/// `v` rounded to `digits` significant decimal digits.
fn round_sig(v: f64, digits: usize) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    format!("{:.*e}", digits.max(1) - 1, v).parse().unwrap_or(v)
}

/// Bin edges of one feature: quantiles of `values` (sorted here), rounded, deduplicated.
/// A value x falls in bin b = #{edges < x}, so x ≤ edges[b] ⇔ its bin ≤ b.
fn edges_of(values: &mut [f64], bins: usize) -> Vec<f64> {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    let mut e: Vec<f64> = (1..bins.clamp(2, 256))
        .map(|k| round_sig(values[(k * n / bins.clamp(2, 256)).min(n - 1)], 5))
        .collect();
    e.dedup();
    e
}

/// Sums of gradient, hessian and rows.
#[derive(Debug, Clone, Copy, Default)]
struct Sums {
    g: f64,
    h: f64,
    n: usize,
}

impl Sums {
    fn add(&mut self, g: f64, h: f64) {
        self.g += g;
        self.h += h;
        self.n += 1;
    }
    fn score(&self, lambda: f64) -> f64 {
        self.g * self.g / (self.h + lambda)
    }
    /// Newton weight −G/(H + λ), clamped to `b`.
    fn weight(&self, lambda: f64, b: Bounds) -> f64 {
        (-self.g / (self.h + lambda)).clamp(b.lo, b.hi)
    }
    /// The loss reduction of weight w, −(2·G·w + (H + λ)·w²); G²/(H + λ) (the same expression
    /// as [`Sums::score`]) when the bounds leave the Newton weight alone.
    fn score_in(&self, lambda: f64, b: Bounds) -> f64 {
        if b.is_free() {
            return self.score(lambda);
        }
        let w = self.weight(lambda, b);
        -(2.0 * self.g * w + (self.h + lambda) * w * w)
    }
}

/// Bounds a monotone constraint sets on the weights of a subtree.
#[derive(Debug, Clone, Copy)]
struct Bounds {
    lo: f64,
    hi: f64,
}

impl Bounds {
    const FREE: Bounds = Bounds {
        lo: f64::NEG_INFINITY,
        hi: f64::INFINITY,
    };
    fn is_free(&self) -> bool {
        self.lo == f64::NEG_INFINITY && self.hi == f64::INFINITY
    }
}

/// A split: feature, last bin going left, and the weight bounds of the left and right child.
type SplitAt = (usize, usize, (Bounds, Bounds));

struct Grower<'a> {
    p: &'a BoostParams,
    edges: &'a [Vec<f64>],
    bins: &'a [[u8; N_FEATURES]],
    g: &'a [f64],
    h: &'a [f64],
    f: &'a mut [f64],
    nodes: Vec<Node>,
}

impl Grower<'_> {
    /// Grows the subtree of `rows` at `depth` with its weights within `b`; returns its node
    /// index.
    fn grow(&mut self, rows: &mut [u32], depth: usize, b: Bounds) -> u32 {
        let mut all = Sums::default();
        for &i in rows.iter() {
            all.add(self.g[i as usize], self.h[i as usize]);
        }
        let raw = if b.is_free() {
            -all.g / (all.h + self.p.lambda)
        } else {
            all.weight(self.p.lambda, b)
        };
        let value = round_sig(raw * self.p.learning_rate, 6);
        let me = self.nodes.len() as u32;
        self.nodes.push(Node {
            feature: 0,
            threshold: 0.0,
            left: 0,
            right: 0,
            value,
        });
        let split = if depth < self.p.depth && rows.len() >= 2 * self.p.min_leaf {
            self.best_split(rows, all, b)
        } else {
            None
        };
        let Some((feat, bin, (lb, rb))) = split else {
            for &i in rows.iter() {
                self.f[i as usize] += value;
            }
            return me;
        };
        let (l, r): (Vec<u32>, Vec<u32>) = rows
            .iter()
            .partition(|&&i| self.bins[i as usize][feat] as usize <= bin);
        let nl = l.len();
        rows[..nl].copy_from_slice(&l);
        rows[nl..].copy_from_slice(&r);
        let (lrows, rrows) = rows.split_at_mut(nl);
        let left = self.grow(lrows, depth + 1, lb);
        let right = self.grow(rrows, depth + 1, rb);
        let n = &mut self.nodes[me as usize];
        n.feature = feat as u8;
        n.threshold = self.edges[feat][bin];
        n.left = left;
        n.right = right;
        me
    }

    /// The split (feature, last bin going left, the bounds of the two children) of largest gain
    /// with both sides ≥ min leaf and the child weights ordered as a monotone constraint on the
    /// feature asks, if any gains (ties: the first feature, then the first edge).
    fn best_split(&self, rows: &[u32], all: Sums, b: Bounds) -> Option<SplitAt> {
        let lambda = self.p.lambda;
        let parent = all.score_in(lambda, b);
        let mut best: Option<SplitAt> = None;
        let mut best_gain = 1e-9;
        let mut hist = vec![Sums::default(); 256];
        for feat in 0..N_FEATURES {
            let ne = self.edges[feat].len();
            if ne == 0 {
                continue;
            }
            hist[..=ne].fill(Sums::default());
            for &i in rows {
                let i = i as usize;
                hist[self.bins[i][feat] as usize].add(self.g[i], self.h[i]);
            }
            let mut left = Sums::default();
            for (bin, s) in hist[..ne].iter().enumerate() {
                left.g += s.g;
                left.h += s.h;
                left.n += s.n;
                let right = Sums {
                    g: all.g - left.g,
                    h: all.h - left.h,
                    n: all.n - left.n,
                };
                if left.n < self.p.min_leaf || right.n < self.p.min_leaf {
                    continue;
                }
                let sign = self.p.monotone[feat];
                let children = if sign == 0 {
                    (b, b)
                } else {
                    let (wl, wr) = (left.weight(lambda, b), right.weight(lambda, b));
                    if (sign > 0 && wl > wr) || (sign < 0 && wl < wr) {
                        continue;
                    }
                    let mid = 0.5 * (wl + wr);
                    let (low, high) = (Bounds { hi: mid, ..b }, Bounds { lo: mid, ..b });
                    if sign > 0 {
                        (low, high)
                    } else {
                        (high, low)
                    }
                };
                let gain = left.score_in(lambda, b) + right.score_in(lambda, b) - parent;
                if gain > best_gain {
                    best_gain = gain;
                    best = Some((feat, bin, children));
                }
            }
        }
        best
    }
}

fn sigmoid(z: f64) -> f64 {
    1.0 / (1.0 + (-z).exp())
}

/// Fits boosted trees to rows `x` with labels `y` (true: stiction). Training only (allocates).
pub fn fit(x: &[Features], y: &[bool], p: &BoostParams) -> Boosted {
    let n = x.len().min(y.len());
    let pos = y[..n].iter().filter(|&&v| v).count() as f64;
    let share = (pos + 0.5) / (n as f64 + 1.0);
    let base = round_sig((share / (1.0 - share)).ln(), 9);
    let mut out = Boosted {
        base,
        trees: Vec::with_capacity(p.rounds),
    };
    if n == 0 {
        return out;
    }
    let edges: Vec<Vec<f64>> = (0..N_FEATURES)
        .map(|k| {
            let mut v: Vec<f64> = x[..n].iter().map(|r| r.0[k]).collect();
            edges_of(&mut v, p.bins)
        })
        .collect();
    let bins: Vec<[u8; N_FEATURES]> = x[..n]
        .iter()
        .map(|r| {
            let mut b = [0u8; N_FEATURES];
            for k in 0..N_FEATURES {
                b[k] = edges[k].partition_point(|e| *e < r.0[k]) as u8;
            }
            b
        })
        .collect();
    let mut f = vec![base; n];
    let (mut g, mut h) = (vec![0.0; n], vec![0.0; n]);
    let mut rows: Vec<u32> = (0..n as u32).collect();
    for _ in 0..p.rounds {
        for i in 0..n {
            let q = sigmoid(f[i]);
            g[i] = q - if y[i] { 1.0 } else { 0.0 };
            h[i] = (q * (1.0 - q)).max(1e-16);
        }
        rows.iter_mut().enumerate().for_each(|(k, r)| *r = k as u32);
        let mut gr = Grower {
            p,
            edges: &edges,
            bins: &bins,
            g: &g,
            h: &h,
            f: &mut f,
            nodes: Vec::new(),
        };
        gr.grow(&mut rows, 0, Bounds::FREE);
        out.trees.push(Tree { nodes: gr.nodes });
    }
    out
}

/// The first `rounds` trees of `b` (boosting is sequential: the same as a fit with fewer rounds).
pub fn truncated(b: &Boosted, rounds: usize) -> Boosted {
    Boosted {
        base: b.base,
        trees: b.trees[..rounds.min(b.trees.len())].to_vec(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A target that depends on an interaction (xor of two features) no linear model can fit:
    /// depth-2 trees learn it, the training log-odds equal the committed form's, and the
    /// explanation credits the two features that matter.
    #[test]
    fn boosted_trees_learn_an_interaction_and_explain_it() {
        let mut x = Vec::new();
        let mut y = Vec::new();
        for i in 0..800u64 {
            let mut f = Features([0.0; N_FEATURES]);
            let a = ((i * 7919) % 1000) as f64 / 1000.0;
            let b = ((i * 104_729) % 997) as f64 / 997.0;
            f.0[0] = a;
            f.0[5] = b;
            f.0[9] = ((i * 31) % 13) as f64; // noise feature
            x.push(f);
            y.push((a > 0.5) != (b > 0.5));
        }
        let p = BoostParams::round3(2, 100);
        let m = fit(&x, &y, &p);
        assert_eq!(m.trees.len(), 100);
        assert!(m.trees.iter().all(|t| t.nodes.len() <= 7));
        let right = x
            .iter()
            .zip(&y)
            .filter(|(f, &t)| (m.logit(f) > 0.0) == t)
            .count();
        assert!(right > 760, "{right} of 800");
        // Same rows, same trees.
        assert_eq!(fit(&x, &y, &p), m);
        let e = m.explain(&x[3]);
        let sum = e.bias + e.contributions.iter().sum::<f64>();
        assert!((sum - e.logit).abs() < 1e-9);
        let top: Vec<&str> = e.top(2).map(|t| t.0).collect();
        assert!(
            top.contains(&"si") && top.contains(&"yamashita_rho1"),
            "{top:?}"
        );
        // Every leaf holds at least min_leaf fitting rows.
        for t in &m.trees {
            let mut count = vec![0usize; t.nodes.len()];
            for f in &x {
                let mut i = 0usize;
                while t.nodes[i].left != 0 {
                    let n = &t.nodes[i];
                    i = if f.0[n.feature as usize] <= n.threshold {
                        n.left
                    } else {
                        n.right
                    } as usize;
                }
                count[i] += 1;
            }
            for (i, n) in t.nodes.iter().enumerate() {
                if n.left == 0 {
                    assert!(count[i] >= MIN_LEAF, "leaf {i}: {} rows", count[i]);
                }
            }
        }
        assert_eq!(truncated(&m, 10).trees[..], m.trees[..10]);
    }

    /// A label that falls and then rises with feature 0 (a U): unconstrained trees follow the
    /// U; with feature 0 constrained to +1 (and feature 5 to −1) the log-odds never fall as
    /// feature 0 rises (never rise as feature 5 does), whatever the other features; the free
    /// feature 9 still carries its own signal.
    #[test]
    fn monotone_constraints_hold_for_every_input() {
        let mut x = Vec::new();
        let mut y = Vec::new();
        for i in 0..2000u64 {
            let mut f = Features([0.0; N_FEATURES]);
            let a = ((i * 7919) % 1000) as f64 / 1000.0;
            let b = ((i * 104_729) % 997) as f64 / 997.0;
            let c = ((i * 31) % 13) as f64 / 13.0;
            f.0[0] = a;
            f.0[5] = b;
            f.0[9] = c;
            x.push(f);
            y.push((a - 0.4).abs() > 0.3 || (b < 0.3 && c > 0.5) || c > 0.9);
        }
        let free = fit(&x, &y, &BoostParams::round3(3, 60));
        let mut p = BoostParams::round3(3, 60);
        p.monotone[0] = 1;
        p.monotone[5] = -1;
        let m = fit(&x, &y, &p);
        let sweep = |m: &Boosted, k: usize, base: &Features| -> Vec<f64> {
            (0..=50)
                .map(|j| {
                    let mut f = *base;
                    f.0[k] = j as f64 / 50.0;
                    m.logit(&f)
                })
                .collect()
        };
        // The unconstrained fit learns the U in feature 0 (falls, then rises).
        let u = sweep(&free, 0, &x[0]);
        assert!(u[0] > u[25] && u[50] > u[25], "{u:?}");
        for base in x.iter().step_by(97) {
            let s0 = sweep(&m, 0, base);
            assert!(s0.windows(2).all(|w| w[1] >= w[0]), "feature 0: {s0:?}");
            let s5 = sweep(&m, 5, base);
            assert!(s5.windows(2).all(|w| w[1] <= w[0]), "feature 5: {s5:?}");
        }
        // The free feature 9 still moves the log-odds (c > 0.9 is stiction).
        let mut quiet = Features([0.0; N_FEATURES]);
        (quiet.0[0], quiet.0[5]) = (0.4, 0.6);
        let s9 = sweep(&m, 9, &quiet);
        assert!(s9[50] > s9[0] + 1.0, "{s9:?}");
        // With no constraint set the constrained code path is the round-3 fit.
        assert_eq!(fit(&x, &y, &BoostParams::round3(3, 60)), free);
        assert_eq!(
            monotone_vector().iter().filter(|&&v| v != 0).count(),
            MONOTONE.len()
        );
    }

    #[test]
    fn bin_edges_split_where_x_le_edge() {
        let mut v: Vec<f64> = (0..100).map(|i| i as f64 * 0.123_456_7).collect();
        let e = edges_of(&mut v, 8);
        assert!(e.len() <= 7 && e.windows(2).all(|w| w[0] < w[1]));
        for &x in &v {
            let b = e.partition_point(|t| *t < x);
            for (k, t) in e.iter().enumerate() {
                assert_eq!(x <= *t, b <= k);
            }
        }
        assert_eq!(round_sig(0.123_456_789, 5), 0.12346);
    }
}
