//! The learned verdict: a classifier on the indices and shape features of an oscillating loop,
//! one per loop type, trained on the simulated corpus (`plantsim corpus`, docs/diagnosis.md) and
//! committed as `model.json` (embedded with `include_str!`, parsed once). Two kinds:
//!
//! * [`Logistic`]: P(stiction) = σ(b + Σᵢ wᵢ·(xᵢ − μᵢ)/sᵢ); feature i's contribution to the
//!   log-odds is wᵢ·(xᵢ − μᵢ)/sᵢ.
//! * [`Boosted`]: gradient-boosted decision trees (Friedman 2001; Newton leaf values as in
//!   XGBoost, Chen & Guestrin 2016): log-odds = base + Σ_trees leaf value. Contributions are the
//!   per-feature path contributions of Saabas: walking a tree from its root to the leaf, each
//!   split credits the change of node value (child − parent) to the feature it tests, so
//!   contributions + bias (base + Σ root values) = log-odds exactly.
//!
//! Either way the contributions are what `plantsim diagnose` prints: the verdict is explained by
//! the features that carried it. *Stiction* if P ≥ `p_stiction`, *no stiction* if P ≤
//! `p_no_stiction`, *inconclusive* in between (the band was fixed a priori at 0.3–0.7).
//! Inference is a walk over the committed nodes: no allocation.

use super::features::{Features, FEATURE_NAMES, N_FEATURES};
use super::LoopType;
use serde::{Deserialize, Serialize};
use std::sync::OnceLock;

/// The committed model file.
pub const MODEL_JSON: &str = include_str!("model.json");

/// One logistic regression on standardised features.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Logistic {
    /// Feature means (standardisation).
    pub mean: [f64; N_FEATURES],
    /// Feature scales (standard deviations; 1 where a feature was constant).
    pub scale: [f64; N_FEATURES],
    /// Weights on the standardised features.
    pub weights: [f64; N_FEATURES],
    /// Intercept.
    pub bias: f64,
}

/// Format version of `model.json` this build reads (2: with `kind`).
pub const MODEL_VERSION: u32 = 2;

/// One node of a regression tree. A leaf has `left == 0` (the root is node 0, so no child is).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Node {
    /// Feature tested (index in [`FEATURE_NAMES`]); 0 for a leaf.
    pub feature: u8,
    /// Split: x ≤ threshold goes left.
    pub threshold: f64,
    /// Left child (0: leaf).
    pub left: u32,
    /// Right child (0: leaf).
    pub right: u32,
    /// Node value (log-odds units, shrinkage applied): the leaf's output, or for an inner node
    /// the Newton value of its training rows (used only by the explanation).
    pub value: f64,
}

/// A regression tree: nodes in an order where every child comes after its parent.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Tree {
    /// Nodes; node 0 is the root.
    pub nodes: Vec<Node>,
}

/// Gradient-boosted trees on the raw features (logistic loss).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Boosted {
    /// Initial log-odds (before any tree).
    pub base: f64,
    /// The trees, in boosting order.
    pub trees: Vec<Tree>,
}

/// The classifier for one loop type.
#[derive(Debug, Clone, PartialEq)]
#[allow(clippy::large_enum_variant)] // two per model, built once, never moved in a hot path
pub enum Classifier {
    /// Logistic regression on standardised features.
    Logistic(Logistic),
    /// Gradient-boosted trees.
    Boosted(Boosted),
}

/// The model file: one classifier per loop type (both of one kind) and the decision band.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    /// Format version ([`MODEL_VERSION`]).
    pub version: u32,
    /// For self-regulating (and unknown) loops.
    pub self_regulating: Classifier,
    /// For integrating loops.
    pub integrating: Classifier,
    /// P(stiction) at or above which the verdict is stiction.
    pub p_stiction: f64,
    /// P(stiction) at or below which the verdict is no stiction.
    pub p_no_stiction: f64,
}

/// What the model said about one loop, with each feature's share of the log-odds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Explanation {
    /// P(stiction).
    pub probability: f64,
    /// Log-odds (bias + Σ contributions).
    pub logit: f64,
    /// What the log-odds are before any feature speaks: the logistic's intercept, or the
    /// boosted trees' base score plus their root values.
    pub bias: f64,
    /// The features.
    pub features: Features,
    /// Each feature's contribution to the log-odds, in [`FEATURE_NAMES`] order.
    pub contributions: [f64; N_FEATURES],
}

impl Explanation {
    /// The `k` features with the largest |contribution|, largest first (name, value, contribution).
    pub fn top(&self, k: usize) -> impl Iterator<Item = (&'static str, f64, f64)> + '_ {
        let mut idx = [0usize; N_FEATURES];
        for (i, v) in idx.iter_mut().enumerate() {
            *v = i;
        }
        idx.sort_by(|&a, &b| {
            self.contributions[b]
                .abs()
                .total_cmp(&self.contributions[a].abs())
        });
        idx.into_iter()
            .take(k)
            .map(|i| (FEATURE_NAMES[i], self.features.0[i], self.contributions[i]))
    }
}

/// Model kind in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    /// [`Logistic`].
    Logistic,
    /// [`Boosted`].
    Boosted,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFile {
    version: u32,
    kind: Kind,
    features: Vec<String>,
    self_regulating: serde_json::Value,
    integrating: serde_json::Value,
    p_stiction: f64,
    p_no_stiction: f64,
    /// How the model was trained (documentation for readers of the file; not used).
    #[serde(default)]
    #[allow(dead_code)]
    trained: serde_json::Value,
    #[serde(default)]
    checks: Vec<Check>,
}

/// A tree as stored: one array per node field.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TreeFile {
    feature: Vec<u8>,
    threshold: Vec<f64>,
    left: Vec<u32>,
    right: Vec<u32>,
    value: Vec<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BoostedFile {
    base: f64,
    trees: Vec<TreeFile>,
}

impl TreeFile {
    fn of(t: &Tree) -> TreeFile {
        TreeFile {
            feature: t.nodes.iter().map(|n| n.feature).collect(),
            threshold: t.nodes.iter().map(|n| n.threshold).collect(),
            left: t.nodes.iter().map(|n| n.left).collect(),
            right: t.nodes.iter().map(|n| n.right).collect(),
            value: t.nodes.iter().map(|n| n.value).collect(),
        }
    }

    /// The tree, checked: equal lengths, features in range, finite numbers, every child after
    /// its parent and inside the tree (so a walk ends), both children or none.
    fn tree(self) -> Result<Tree, ModelError> {
        let n = self.value.len();
        if n == 0
            || [
                self.feature.len(),
                self.threshold.len(),
                self.left.len(),
                self.right.len(),
            ]
            .iter()
            .any(|&l| l != n)
        {
            return Err(ModelError::Invalid(
                "tree: empty or node arrays of unequal length",
            ));
        }
        let mut nodes = Vec::with_capacity(n);
        for i in 0..n {
            let (l, r) = (self.left[i] as usize, self.right[i] as usize);
            let leaf = l == 0 && r == 0;
            if !leaf && (l <= i || r <= i || l >= n || r >= n) {
                return Err(ModelError::Invalid(
                    "tree: a child must come after its parent",
                ));
            }
            if self.feature[i] as usize >= N_FEATURES {
                return Err(ModelError::Invalid("tree: feature index out of range"));
            }
            if !self.threshold[i].is_finite() || !self.value[i].is_finite() {
                return Err(ModelError::Invalid("tree: non-finite threshold or value"));
            }
            nodes.push(Node {
                feature: self.feature[i],
                threshold: self.threshold[i],
                left: self.left[i],
                right: self.right[i],
                value: self.value[i],
            });
        }
        Ok(Tree { nodes })
    }
}

/// A corpus loop and the P(stiction) the model gave it when the file was written: a test
/// regenerates the loop and checks that the diagnosis still gives the same probability.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Check {
    /// Corpus seed.
    pub seed: u64,
    /// Loop index.
    pub index: u64,
    /// P(stiction) (None: the gate said not oscillating).
    pub probability: Option<f64>,
}

/// Parse or check error of a model file.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// Not valid JSON for a model.
    #[error("model file: {0}")]
    Json(#[from] serde_json::Error),
    /// Feature list differs from this build's.
    #[error("model file: features {0:?} do not match this build's")]
    Features(Vec<String>),
    /// A parameter is not finite or the decision band is empty.
    #[error("model file: {0}")]
    Invalid(&'static str),
}

impl Model {
    /// Parses and checks a model file (version [`MODEL_VERSION`] only).
    pub fn parse(s: &str) -> Result<Model, ModelError> {
        let f: ModelFile = serde_json::from_str(s)?;
        if f.version != MODEL_VERSION {
            return Err(ModelError::Invalid("model file: version must be 2"));
        }
        if f.features.len() != N_FEATURES
            || f.features.iter().zip(FEATURE_NAMES).any(|(a, b)| a != b)
        {
            return Err(ModelError::Features(f.features));
        }
        let classifier = |v: serde_json::Value| -> Result<Classifier, ModelError> {
            match f.kind {
                Kind::Logistic => {
                    let l: Logistic = serde_json::from_value(v)?;
                    let ok = l.bias.is_finite()
                        && l.mean.iter().chain(&l.weights).all(|v| v.is_finite())
                        && l.scale.iter().all(|v| v.is_finite() && *v > 0.0);
                    if !ok {
                        return Err(ModelError::Invalid("non-finite or non-positive parameter"));
                    }
                    Ok(Classifier::Logistic(l))
                }
                Kind::Boosted => {
                    let b: BoostedFile = serde_json::from_value(v)?;
                    if !b.base.is_finite() {
                        return Err(ModelError::Invalid("non-finite base score"));
                    }
                    let trees = b
                        .trees
                        .into_iter()
                        .map(TreeFile::tree)
                        .collect::<Result<Vec<_>, _>>()?;
                    Ok(Classifier::Boosted(Boosted {
                        base: b.base,
                        trees,
                    }))
                }
            }
        };
        let self_regulating = classifier(f.self_regulating)?;
        let integrating = classifier(f.integrating)?;
        if !(0.0 < f.p_no_stiction && f.p_no_stiction <= f.p_stiction && f.p_stiction < 1.0) {
            return Err(ModelError::Invalid(
                "need 0 < p_no_stiction <= p_stiction < 1",
            ));
        }
        Ok(Model {
            version: f.version,
            self_regulating,
            integrating,
            p_stiction: f.p_stiction,
            p_no_stiction: f.p_no_stiction,
        })
    }

    /// The check loops of a model file.
    pub fn checks(s: &str) -> Result<Vec<Check>, ModelError> {
        Ok(serde_json::from_str::<ModelFile>(s)?.checks)
    }

    /// The kind of the model (that of its self-regulating classifier).
    pub fn kind(&self) -> Kind {
        match self.self_regulating {
            Classifier::Logistic(_) => Kind::Logistic,
            Classifier::Boosted(_) => Kind::Boosted,
        }
    }

    /// The model file as JSON (with the feature names), how it was trained, and check loops.
    /// Trees are written one per line (the file stays small and readable).
    pub fn to_json_with(&self, trained: serde_json::Value, checks: &[Check]) -> String {
        let head = serde_json::json!({
            "version": self.version,
            "kind": self.kind(),
            "features": FEATURE_NAMES,
            "trained": trained,
            "checks": checks,
            "p_stiction": self.p_stiction,
            "p_no_stiction": self.p_no_stiction,
        });
        let head = serde_json::to_string_pretty(&head).unwrap_or_default();
        let head = head.trim_end().trim_end_matches('}').trim_end();
        let part = |c: &Classifier| match c {
            Classifier::Logistic(l) => serde_json::to_string_pretty(l)
                .unwrap_or_default()
                .replace('\n', "\n  "),
            Classifier::Boosted(b) => {
                let trees: Vec<String> = b
                    .trees
                    .iter()
                    .map(|t| serde_json::to_string(&TreeFile::of(t)).unwrap_or_default())
                    .collect();
                format!(
                    "{{\n    \"base\": {},\n    \"trees\": [\n      {}\n    ]\n  }}",
                    serde_json::to_string(&b.base).unwrap_or_default(),
                    trees.join(",\n      ")
                )
            }
        };
        format!(
            "{head},\n  \"self_regulating\": {},\n  \"integrating\": {}\n}}\n",
            part(&self.self_regulating),
            part(&self.integrating)
        )
    }

    /// The model file as JSON without training notes or checks.
    pub fn to_json(&self) -> String {
        self.to_json_with(serde_json::Value::Null, &[])
    }

    /// The committed model (parsed on first use; panics only if the committed file is broken,
    /// which `cargo test` checks).
    pub fn shipped() -> &'static Model {
        static M: OnceLock<Model> = OnceLock::new();
        M.get_or_init(|| Model::parse(MODEL_JSON).expect("committed model.json is valid"))
    }

    /// The classifier for a loop type.
    pub fn for_loop(&self, t: LoopType) -> &Classifier {
        match t {
            LoopType::Integrating => &self.integrating,
            LoopType::SelfRegulating | LoopType::Unknown => &self.self_regulating,
        }
    }

    /// Explains features `x` of a loop of type `t`.
    pub fn explain(&self, t: LoopType, x: &Features) -> Explanation {
        match self.for_loop(t) {
            Classifier::Logistic(l) => l.explain(x),
            Classifier::Boosted(b) => b.explain(x),
        }
    }
}

impl Tree {
    /// Walks the tree for `x`: adds each split's change of node value to the contribution of
    /// the feature it tests; returns (root value, leaf value).
    pub fn walk(&self, x: &Features, contributions: &mut [f64; N_FEATURES]) -> (f64, f64) {
        let Some(root) = self.nodes.first() else {
            return (0.0, 0.0);
        };
        let mut n = root;
        while let Some(c) = self.child(n, x) {
            contributions[n.feature as usize] += c.value - n.value;
            n = c;
        }
        (root.value, n.value)
    }

    /// The leaf value for `x`.
    pub fn predict(&self, x: &Features) -> f64 {
        let Some(mut n) = self.nodes.first() else {
            return 0.0;
        };
        while let Some(c) = self.child(n, x) {
            n = c;
        }
        n.value
    }

    /// The child of inner node `n` that `x` goes to (x ≤ threshold: left); `None` at a leaf.
    /// Checked at load: children come after their parent and inside the tree.
    fn child(&self, n: &Node, x: &Features) -> Option<&Node> {
        if n.left == 0 {
            return None;
        }
        let next = if x.0[n.feature as usize] <= n.threshold {
            n.left
        } else {
            n.right
        };
        self.nodes.get(next as usize)
    }
}

impl Boosted {
    /// Log-odds of stiction for `x` (base + Σ leaf values, in tree order).
    pub fn logit(&self, x: &Features) -> f64 {
        self.trees
            .iter()
            .fold(self.base, |acc, t| acc + t.predict(x))
    }

    /// P(stiction) with Saabas path contributions: bias = base + Σ root values, and bias +
    /// Σ contributions = log-odds (up to rounding).
    pub fn explain(&self, x: &Features) -> Explanation {
        let mut c = [0.0; N_FEATURES];
        let (mut bias, mut logit) = (self.base, self.base);
        for t in &self.trees {
            let (root, leaf) = t.walk(x, &mut c);
            bias += root;
            logit += leaf;
        }
        Explanation {
            probability: sigmoid(logit),
            logit,
            bias,
            features: *x,
            contributions: c,
        }
    }
}

fn sigmoid(z: f64) -> f64 {
    1.0 / (1.0 + (-z).exp())
}

impl Logistic {
    /// Standardised feature vector.
    #[allow(clippy::needless_range_loop)] // index arithmetic over fixed-size arrays
    pub fn standardise(&self, x: &Features) -> [f64; N_FEATURES] {
        let mut z = [0.0; N_FEATURES];
        for i in 0..N_FEATURES {
            z[i] = (x.0[i] - self.mean[i]) / self.scale[i];
        }
        z
    }

    /// P(stiction) with each feature's contribution.
    pub fn explain(&self, x: &Features) -> Explanation {
        let z = self.standardise(x);
        let mut c = [0.0; N_FEATURES];
        let mut logit = self.bias;
        for i in 0..N_FEATURES {
            c[i] = self.weights[i] * z[i];
            logit += c[i];
        }
        Explanation {
            probability: sigmoid(logit),
            logit,
            bias: self.bias,
            features: *x,
            contributions: c,
        }
    }

    /// Fits an L2-regularised logistic regression (penalty `l2` on the standardised weights, not
    /// the intercept) by Newton's method (IRLS). Training only (allocates).
    #[allow(clippy::needless_range_loop)] // index arithmetic over fixed-size arrays
    pub fn fit(x: &[Features], y: &[bool], l2: f64) -> Logistic {
        let n = x.len().min(y.len());
        let mut mean = [0.0; N_FEATURES];
        let mut scale = [1.0; N_FEATURES];
        if n > 0 {
            for i in 0..N_FEATURES {
                let m = x[..n].iter().map(|f| f.0[i]).sum::<f64>() / n as f64;
                let v = x[..n].iter().map(|f| (f.0[i] - m).powi(2)).sum::<f64>() / n as f64;
                mean[i] = m;
                scale[i] = if v.sqrt() > 1e-12 { v.sqrt() } else { 1.0 };
            }
        }
        let mut l = Logistic {
            mean,
            scale,
            weights: [0.0; N_FEATURES],
            bias: 0.0,
        };
        const P: usize = N_FEATURES + 1;
        let zs: Vec<[f64; N_FEATURES]> = x[..n].iter().map(|f| l.standardise(f)).collect();
        for _ in 0..50 {
            let mut g = [0.0; P];
            let mut hm = [[0.0; P]; P];
            for (z, &yi) in zs.iter().zip(y) {
                let mut row = [1.0; P];
                row[1..].copy_from_slice(z);
                let eta = l.bias + (0..N_FEATURES).map(|i| l.weights[i] * z[i]).sum::<f64>();
                let p = sigmoid(eta);
                let r = p - if yi { 1.0 } else { 0.0 };
                let w = (p * (1.0 - p)).max(1e-9);
                for a in 0..P {
                    g[a] += r * row[a];
                    for b in 0..=a {
                        hm[a][b] += w * row[a] * row[b];
                    }
                }
            }
            for a in 0..P {
                for b in 0..a {
                    hm[b][a] = hm[a][b];
                }
            }
            for a in 1..P {
                g[a] += l2 * n as f64 * l.weights[a - 1];
                hm[a][a] += l2 * n as f64;
            }
            hm[0][0] += 1e-9;
            let step = solve(hm, g);
            let mut biggest = 0.0f64;
            l.bias -= step[0];
            for i in 0..N_FEATURES {
                l.weights[i] -= step[i + 1];
                biggest = biggest.max(step[i + 1].abs());
            }
            if biggest.max(step[0].abs()) < 1e-8 {
                break;
            }
        }
        l
    }
}

/// Solves `a·x = b` by Gaussian elimination with partial pivoting (zero step where singular).
#[allow(clippy::needless_range_loop)] // index arithmetic over fixed-size arrays
fn solve<const P: usize>(mut a: [[f64; P]; P], mut b: [f64; P]) -> [f64; P] {
    for c in 0..P {
        let piv = (c..P)
            .max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))
            .unwrap_or(c);
        if a[piv][c].abs() < 1e-14 {
            continue;
        }
        a.swap(c, piv);
        b.swap(c, piv);
        for r in c + 1..P {
            let f = a[r][c] / a[c][c];
            for k in c..P {
                a[r][k] -= f * a[c][k];
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = [0.0; P];
    for c in (0..P).rev() {
        if a[c][c].abs() < 1e-14 {
            continue;
        }
        let s: f64 = (c + 1..P).map(|k| a[c][k] * x[k]).sum();
        x[c] = (b[c] - s) / a[c][c];
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_committed_model_loads() {
        let m = Model::parse(MODEL_JSON).unwrap();
        assert!(m.p_no_stiction <= m.p_stiction);
        let back = Model::parse(&m.to_json()).unwrap();
        assert_eq!(back, m);
        assert!(
            MODEL_JSON.len() <= 1 << 20,
            "model.json is {} bytes",
            MODEL_JSON.len()
        );
    }

    #[test]
    fn fit_separates_a_separable_feature_and_explains_it() {
        let mut x = Vec::new();
        let mut y = Vec::new();
        for i in 0..200 {
            let mut f = Features([0.0; N_FEATURES]);
            let yes = i % 2 == 0;
            f.0[0] = if yes { 1.0 } else { -1.0 } + 0.3 * ((i * 37 % 11) as f64 / 11.0 - 0.5);
            f.0[1] = (i * 13 % 7) as f64;
            x.push(f);
            y.push(yes);
        }
        let l = Logistic::fit(&x, &y, 1e-3);
        assert!(l.weights[0] > 1.0, "{:?}", l.weights);
        let e = l.explain(&x[0]);
        assert!(e.probability > 0.9);
        assert!(e.contributions[0].abs() > e.contributions[1].abs());
        assert!(l.explain(&x[1]).probability < 0.1);
    }

    /// A hand-made two-tree ensemble: the Saabas contributions plus the bias give the log-odds
    /// exactly, each split credits its own feature, and the file form reads back the same.
    #[test]
    fn boosted_contributions_sum_to_the_logit_and_round_trip() {
        let node = |feature: u8, threshold: f64, left: u32, right: u32, value: f64| Node {
            feature,
            threshold,
            left,
            right,
            value,
        };
        let t1 = Tree {
            nodes: vec![
                node(0, 0.5, 1, 2, 0.1),
                node(3, 1.0, 3, 4, -0.4),
                node(0, 0.0, 0, 0, 0.7),
                node(0, 0.0, 0, 0, -0.9),
                node(0, 0.0, 0, 0, 0.2),
            ],
        };
        let t2 = Tree {
            nodes: vec![
                node(11, 0.25, 1, 2, -0.05),
                node(0, 0.0, 0, 0, 0.3),
                node(0, 0.0, 0, 0, -0.2),
            ],
        };
        let b = Boosted {
            base: 0.2,
            trees: vec![t1, t2],
        };
        let mut x = Features::neutral();
        x.0[0] = 0.3; // t1: left (−0.4 − 0.1 to si)
        x.0[3] = 2.0; // then right (0.2 + 0.4 to coupling)
        x.0[11] = 0.1; // t2: left (0.3 + 0.05 to band_fraction)
        let e = b.explain(&x);
        assert!((e.logit - (0.2 + 0.2 + 0.3)).abs() < 1e-12, "{}", e.logit);
        assert!((e.logit - b.logit(&x)).abs() < 1e-12);
        let sum: f64 = e.bias + e.contributions.iter().sum::<f64>();
        assert!((sum - e.logit).abs() < 1e-12, "{sum} vs {}", e.logit);
        assert!((e.bias - (0.2 + 0.1 - 0.05)).abs() < 1e-12);
        assert!((e.contributions[0] + 0.5).abs() < 1e-12);
        assert!((e.contributions[3] - 0.6).abs() < 1e-12);
        assert!((e.contributions[11] - 0.35).abs() < 1e-12);
        assert!((e.probability - 1.0 / (1.0 + (-0.7f64).exp())).abs() < 1e-12);
        let m = Model {
            version: MODEL_VERSION,
            self_regulating: Classifier::Boosted(b.clone()),
            integrating: Classifier::Boosted(b),
            p_stiction: 0.7,
            p_no_stiction: 0.3,
        };
        let back = Model::parse(&m.to_json()).unwrap();
        assert_eq!(back, m);
        assert_eq!(back.kind(), Kind::Boosted);
    }

    #[test]
    fn a_tree_whose_child_points_back_is_rejected() {
        let good = Model::parse(MODEL_JSON).unwrap();
        let bad = Model {
            self_regulating: Classifier::Boosted(Boosted {
                base: 0.0,
                trees: vec![Tree {
                    nodes: vec![Node {
                        feature: 0,
                        threshold: 0.0,
                        left: 0,
                        right: 1,
                        value: 0.0,
                    }],
                }],
            }),
            ..good.clone()
        };
        let bad = Model {
            integrating: bad.self_regulating.clone(),
            ..bad
        };
        assert!(matches!(
            Model::parse(&bad.to_json()),
            Err(ModelError::Invalid(_))
        ));
        let old = good.to_json().replace("\"version\": 2", "\"version\": 1");
        assert!(Model::parse(&old).is_err());
    }
}
