//! An index of a mixture's components at one step by the means of their marginals, with
//! bounds that hold for the *computed* log-densities: the components that cannot carry
//! weight at a state are skipped in groups, without touching them (docs/derivation.md
//! §3.5 "Index").
//!
//! In coordinates scaled by `W = diag(w)` (`w_k` one over the root of the components'
//! mean variance of coordinate `k`), every component `i` has
//! `(x − μ)ᵀ C_i⁻¹ (x − μ) ≥ ‖W (x − μ)‖² / λ_i` with `λ_i ≥ λ_max(W C_i W)` (Gershgorin),
//! so its log-density is at most `c_i − h_i ‖W (x − μ_i)‖²`, `h_i = 1 / (2 λ_i)`. A k-d
//! tree over the scaled means (median splits along the widest coordinate, leaves of at
//! most [`LEAF`] components) keeps per node the box of its scaled means, the largest `c_i`
//! and the smallest `h_i` below it. A query visits the nodes nearest first, so the first
//! leaves set a high running maximum, and skips every node whose bound ([`upper_bound`],
//! with margins for every rounding of the computed log-density) is below the cut.

use super::mixture::tri;

/// Components per leaf.
const LEAF: usize = 8;

/// The largest state dimension the index is built for (its preparation costs `O(n³)` per
/// component and step; the rounding margins are sized for it).
pub(crate) const MAX_INDEX_DIM: usize = 64;

/// The factor by which the proved curvature term is shrunk to absorb the relative
/// roundings of the forward substitution, the sum of squares, the scaled distance and the
/// bound's own arithmetic (each `O(n u)`, far below it for `n ≤ 64`).
const CURVATURE_MARGIN: f64 = 1e-8;

/// The relative margin on the density constant and the comparison with the cut.
const RELATIVE_MARGIN: f64 = 1e-10;

/// The relative and absolute margins of `λ_i` over the computed Gershgorin bound (the
/// rounding of `W L Lᵀ W`, bounded by `n γ_{2n+2} ‖W L‖_F²`, and of the bound itself).
const GERSHGORIN_MARGIN: f64 = 1e-9;

/// The unit roundoff `u = 2⁻⁵³`.
const UNIT: f64 = f64::EPSILON / 2.0;

/// The smallest double, `2⁻¹⁰⁷⁴`: the absolute error of one operation that underflows.
const TINY: f64 = f64::from_bits(1);

/// A curvature is used only if `λ_i` is at least this (a normal number far from the
/// subnormals, so its relative rounding holds); else `h_i = 0` (no distance information).
const SMALLEST_LAMBDA: f64 = 1e-290;

/// One component's marginal at the step as the index reads it: `μ`, the factors of the
/// forward substitution (the entries of `L` below its diagonal, column by column, and
/// `1 / diag L`) and the constant `c = −½ (log det C + n log 2π)`.
pub(crate) struct Marginal<'a> {
    /// `μ`.
    pub mean: &'a [f64],
    /// `L_ji` (`j > i`), column by column.
    pub lower: &'a [f64],
    /// `1 / L_ii`.
    pub inv_diag: &'a [f64],
    /// `c`.
    pub constant: f64,
}

/// A node of the tree: the positions `start..end` of its components and its children.
#[derive(Debug, Clone)]
struct Node {
    start: usize,
    end: usize,
    /// The children's node numbers, `None` for a leaf.
    children: Option<(usize, usize)>,
    /// `max c_i` and `min h_i` over the node's components.
    c_max: f64,
    h_min: f64,
}

/// The index of one step (see the module's documentation).
#[derive(Debug, Clone)]
pub(crate) struct StepIndex {
    n: usize,
    /// The scale `w` of each coordinate.
    scale: Vec<f64>,
    /// The component at each position of the tree.
    order: Vec<usize>,
    /// The scaled mean `w ∘ μ` (as computed) of the component at each position.
    means: Vec<f64>,
    /// `(c_i, h_i)` at each position.
    bounds: Vec<(f64, f64)>,
    nodes: Vec<Node>,
    /// Per node, the lower then the upper corner of its box (`2n` each).
    boxes: Vec<f64>,
    /// `max_k w_k ε` with `ε` the bound on the norm of the absolute (underflow) errors of
    /// one forward substitution ([`underflow_bound`]).
    underflow: f64,
}

impl StepIndex {
    /// The index of the marginals of components `0..` at one step (dimension `n`, finite
    /// means, positive definite).
    pub fn build(n: usize, marginals: &[Marginal<'_>]) -> Self {
        let count = marginals.len();
        let scale = coordinate_scale(n, marginals);
        let w_max = scale.iter().copied().fold(0.0, f64::max);
        let mut bounds = Vec::with_capacity(count);
        let mut largest_factor: f64 = 1.0;
        let mut b = vec![0.0; n * n];
        for m in marginals {
            let (h, frobenius) = curvature(n, &scale, m, &mut b);
            if h > 0.0 {
                largest_factor = largest_factor.max(frobenius);
            }
            let c = if m.constant.is_finite() {
                m.constant
            } else {
                f64::INFINITY
            };
            bounds.push((c, h));
        }
        let scaled: Vec<f64> = marginals
            .iter()
            .flat_map(|m| m.mean.iter().zip(&scale).map(|(v, w)| v * w))
            .collect();
        let mut index = Self {
            n,
            scale,
            order: (0..count).collect(),
            means: Vec::new(),
            bounds: Vec::new(),
            nodes: Vec::with_capacity(2 * count / LEAF + 2),
            boxes: Vec::with_capacity((2 * count / LEAF + 2) * 2 * n),
            underflow: w_max * underflow_bound(n, largest_factor),
        };
        index.split(&scaled, &bounds, 0, count);
        index.means = index
            .order
            .iter()
            .flat_map(|&i| scaled[i * n..(i + 1) * n].iter().copied())
            .collect();
        index.bounds = index.order.iter().map(|&i| bounds[i]).collect();
        index
    }

    /// Builds the node of positions `start..end` (and below it), returning its number:
    /// above [`LEAF`] components the median split along the coordinate of the widest
    /// extent, then its box and bound factors (from its children's, or its components').
    fn split(&mut self, means: &[f64], bounds: &[(f64, f64)], start: usize, end: usize) -> usize {
        let n = self.n;
        let id = self.nodes.len();
        self.nodes.push(Node {
            start,
            end,
            children: None,
            c_max: f64::NEG_INFINITY,
            h_min: f64::INFINITY,
        });
        self.boxes.extend(std::iter::repeat_n(f64::INFINITY, n));
        self.boxes.extend(std::iter::repeat_n(f64::NEG_INFINITY, n));
        let (lo, hi) = (2 * n * id, 2 * n * id + n);
        if end - start <= LEAF {
            let node = &mut self.nodes[id];
            for &i in &self.order[start..end] {
                for (k, &v) in means[i * n..(i + 1) * n].iter().enumerate() {
                    self.boxes[lo + k] = self.boxes[lo + k].min(v);
                    self.boxes[hi + k] = self.boxes[hi + k].max(v);
                }
                node.c_max = node.c_max.max(bounds[i].0);
                node.h_min = node.h_min.min(bounds[i].1);
            }
            return id;
        }
        // The widest coordinate, from a sample of at most 64 of the node's means.
        let step = ((end - start) / 64).max(1);
        let (mut widest, mut extent) = (0, f64::NEG_INFINITY);
        for k in 0..n {
            let (mut l, mut h) = (f64::INFINITY, f64::NEG_INFINITY);
            for &i in self.order[start..end].iter().step_by(step) {
                l = l.min(means[i * n + k]);
                h = h.max(means[i * n + k]);
            }
            if h - l > extent {
                (widest, extent) = (k, h - l);
            }
        }
        let mid = start + (end - start) / 2;
        self.order[start..end].select_nth_unstable_by(mid - start, |&a, &b| {
            means[a * n + widest].total_cmp(&means[b * n + widest])
        });
        let left = self.split(means, bounds, start, mid);
        let right = self.split(means, bounds, mid, end);
        for k in 0..n {
            let (a, b) = (2 * n * left, 2 * n * right);
            self.boxes[lo + k] = self.boxes[a + k].min(self.boxes[b + k]);
            self.boxes[hi + k] = self.boxes[a + n + k].max(self.boxes[b + n + k]);
        }
        let (l, r) = (&self.nodes[left], &self.nodes[right]);
        let (c_max, h_min) = (l.c_max.max(r.c_max), l.h_min.min(r.h_min));
        let node = &mut self.nodes[id];
        node.children = Some((left, right));
        node.c_max = c_max;
        node.h_min = h_min;
        id
    }

    /// A lower bound on `‖W (x − μ)‖²` (exact) over every mean `μ` whose scaled mean (as
    /// computed) lies in the box `lo..hi`, from the scaled state `sx = w ∘ x` (as computed):
    /// per coordinate the gap to the box less `4u (|sx_k| + max(|lo_k|, |hi_k|))` (the
    /// roundings of both scalings and of the gap), clamped at 0, squared and summed.
    fn distance2(sx: &[f64], lo: &[f64], hi: &[f64]) -> f64 {
        let mut d = 0.0;
        for ((&x, &l), &h) in sx.iter().zip(lo).zip(hi) {
            let gap = if x < l {
                l - x
            } else if x > h {
                x - h
            } else {
                continue;
            };
            let slack = 4.0 * UNIT * (x.abs() + l.abs().max(h.abs()));
            let g = gap - slack;
            if g > 0.0 {
                d += g * g;
            }
        }
        d
    }

    /// The components that may carry weight at `x` (finite, of length `n`), with their
    /// log-densities, in the order of the components: the nodes are visited nearest first
    /// and skipped when [`upper_bound`] proves every computed log-density below them under
    /// the running cut `θ = cut_of(max)` (`max` the largest log-density computed so far);
    /// the remaining components are given to `eval(i, θ)`, which returns their computed
    /// log-density or `None` when it proves it below `θ` (docs/derivation.md §3.5
    /// "Index").
    pub fn carriers(
        &self,
        x: &[f64],
        cut_of: impl Fn(f64) -> f64,
        mut eval: impl FnMut(usize, f64) -> Option<f64>,
    ) -> Vec<(usize, f64)> {
        let n = self.n;
        let sx: Vec<f64> = x.iter().zip(&self.scale).map(|(v, w)| v * w).collect();
        let mut max = f64::NEG_INFINITY;
        let mut bar = f64::NEG_INFINITY;
        let mut carriers = Vec::new();
        let mut stack = vec![(0usize, f64::INFINITY)];
        while let Some((id, bound)) = stack.pop() {
            if bound < bar {
                continue;
            }
            let node = &self.nodes[id];
            match node.children {
                Some((a, b)) => {
                    let ua = self.node_bound(a, &sx);
                    let ub = self.node_bound(b, &sx);
                    // The nearer child is popped first.
                    let (near, far) = if ua >= ub {
                        ((a, ua), (b, ub))
                    } else {
                        ((b, ub), (a, ua))
                    };
                    if far.1 >= bar {
                        stack.push(far);
                    }
                    if near.1 >= bar {
                        stack.push(near);
                    }
                }
                None => {
                    for pos in node.start..node.end {
                        let mean = &self.means[pos * n..(pos + 1) * n];
                        let (c, h) = self.bounds[pos];
                        let d2 = Self::distance2(&sx, mean, mean);
                        if upper_bound(c, h, d2, n, self.underflow) < bar {
                            continue;
                        }
                        let i = self.order[pos];
                        if let Some(l) = eval(i, bar) {
                            if l > max {
                                max = l;
                                bar = cut_of(max);
                            }
                            carriers.push((i, l));
                        }
                    }
                }
            }
        }
        carriers.sort_unstable_by_key(|&(i, _)| i);
        carriers
    }

    /// [`upper_bound`] of node `id` at the scaled state `sx`.
    fn node_bound(&self, id: usize, sx: &[f64]) -> f64 {
        let n = self.n;
        let node = &self.nodes[id];
        let b = &self.boxes[2 * n * id..2 * n * (id + 1)];
        let (lo, hi) = b.split_at(n);
        upper_bound(
            node.c_max,
            node.h_min,
            Self::distance2(sx, lo, hi),
            n,
            self.underflow,
        )
    }
}

/// `w_k = 1 / √(mean_i (C_i)_kk)`, `(C_i)_kk = Σ_l (L_i)_kl²` (with `L_kk = 1 / (1/L_kk)`):
/// the scale that makes the components' mean variance of every coordinate 1. Any positive
/// scale gives valid bounds; this one makes them tight when the components' covariances
/// differ mostly in their coordinates' scales. A scale that is not a positive finite
/// double is 1.
fn coordinate_scale(n: usize, marginals: &[Marginal<'_>]) -> Vec<f64> {
    let mut variance = vec![0.0; n];
    for m in marginals {
        for (k, v) in variance.iter_mut().enumerate() {
            let diag = 1.0 / m.inv_diag[k];
            let mut s = diag * diag;
            for l in 0..k {
                let lkl = m.lower[tri(n, l) + k - l - 1];
                s += lkl * lkl;
            }
            *v += s;
        }
    }
    variance
        .iter()
        .map(|&v| {
            let w = 1.0 / (v / marginals.len() as f64).sqrt();
            if w.is_finite() && w > 0.0 {
                w
            } else {
                1.0
            }
        })
        .collect()
}

/// `h_i = (1 − 10⁻⁸) / (2 λ_i)` and `‖L_i‖_F` of one marginal, with `λ_i` an upper bound
/// on `λ_max(W L̃ L̃ᵀ W)` for every `L̃` within the forward substitution's backward error
/// of `L` (docs/derivation.md §3.5 "Index"):
///
/// ```text
/// λ_i = (√(G (1 + δ) + δ n ‖W L‖_F²) + δ max_k w_k ‖L‖_F)² (1 + δ),   δ = 10⁻⁹,
/// ```
///
/// `G = max_j Σ_k |(W L Lᵀ W)_jk|` the Gershgorin bound of the computed product. `h_i = 0`
/// when `λ_i` is not a finite double of at least [`SMALLEST_LAMBDA`].
fn curvature(n: usize, scale: &[f64], m: &Marginal<'_>, b: &mut [f64]) -> (f64, f64) {
    // B = W L, row by row (n × n, lower triangular; `b` of length n², its upper part 0).
    let mut frobenius_l = 0.0;
    for j in 0..n {
        for k in 0..j {
            let v = m.lower[tri(n, k) + j - k - 1];
            frobenius_l += v * v;
            b[j * n + k] = scale[j] * v;
        }
        let d = 1.0 / m.inv_diag[j];
        frobenius_l += d * d;
        b[j * n + j] = scale[j] * d;
    }
    let frobenius_b: f64 = b.iter().map(|v| v * v).sum();
    let mut gershgorin: f64 = 0.0;
    for j in 0..n {
        let bj = &b[j * n..j * n + j + 1];
        let mut row = 0.0;
        for k in 0..n {
            let bk = &b[k * n..k * n + k.min(j) + 1];
            let mut dot = 0.0;
            for (x, y) in bj.iter().zip(bk) {
                dot += x * y;
            }
            row += f64::abs(dot);
        }
        gershgorin = gershgorin.max(row);
    }
    let w_max = scale.iter().copied().fold(0.0, f64::max);
    let delta = GERSHGORIN_MARGIN;
    let root = (gershgorin * (1.0 + delta) + delta * n as f64 * frobenius_b).sqrt()
        + delta * w_max * frobenius_l.sqrt();
    let lambda = root * root * (1.0 + delta);
    let h = if lambda.is_finite() && lambda >= SMALLEST_LAMBDA {
        (1.0 - CURVATURE_MARGIN) * 0.5 / lambda
    } else {
        0.0
    };
    (h, frobenius_l.sqrt())
}

/// `ε = 8 (n + 1) √n 2⁻¹⁰⁷⁴ max(1, max_i ‖L_i‖_F)` over the components with `h_i > 0`
/// (`largest_factor` the maximum): a bound on the norm of the absolute errors that
/// underflow adds to one forward substitution, as an error of its right-hand side
/// (docs/derivation.md §3.5 "Index").
pub(crate) fn underflow_bound(n: usize, largest_factor: f64) -> f64 {
    8.0 * (n as f64 + 1.0) * (n as f64).sqrt() * TINY * largest_factor.max(1.0)
}

/// A value `U` such that `U < θ` proves `ℓ̂ < θ` for the computed log-density `ℓ̂` of
/// every component with constant at most `c`, curvature at least `h` and a lower bound
/// `d2` on its `‖W (x − μ)‖²` (docs/derivation.md §3.5 "Index"):
///
/// ```text
/// U = A − B + 10⁻¹⁰ (|A| + B),   A = c + 10⁻¹⁰ |c|,
/// B = (1 − 10⁻⁸) h (max(0, √(max(0, d2 − n 2⁻¹⁰⁷⁴)) (1 − 10⁻¹²) − ε_W))²
/// ```
///
/// with `ε_W` the scaled bound on the substitution's underflow errors and `d2` capped at
/// the largest double (an overflowed distance is at least that). `+∞` where `c` is
/// (nothing is proved); `−∞` where `B` overflows (then the substitution's sum of squares
/// overflows too, and the computed log-density is `−∞`). A NaN `d2` is read as 0.
#[inline]
pub(crate) fn upper_bound(c: f64, h: f64, d2: f64, n: usize, underflow: f64) -> f64 {
    if c == f64::INFINITY {
        return f64::INFINITY;
    }
    let d2 = if d2.is_nan() { 0.0 } else { d2.min(f64::MAX) };
    let root = ((d2 - n as f64 * TINY).max(0.0)).sqrt() * (1.0 - 1e-12) - underflow;
    let b = if h > 0.0 && root > 0.0 {
        (1.0 - CURVATURE_MARGIN) * h * root * root
    } else {
        0.0
    };
    if b == f64::INFINITY {
        return f64::NEG_INFINITY;
    }
    let a = c + RELATIVE_MARGIN * c.abs();
    a - b + RELATIVE_MARGIN * (a.abs() + b)
}

#[cfg(test)]
impl StepIndex {
    /// [`upper_bound`] of one marginal of the index's components at `x` (the test of the
    /// bound itself).
    pub(crate) fn bound_at(&self, component: usize, x: &[f64]) -> f64 {
        let pos = self.order.iter().position(|&i| i == component).unwrap();
        let sx: Vec<f64> = x.iter().zip(&self.scale).map(|(v, w)| v * w).collect();
        let mean = &self.means[pos * self.n..(pos + 1) * self.n];
        let (c, h) = self.bounds[pos];
        upper_bound(
            c,
            h,
            Self::distance2(&sx, mean, mean),
            self.n,
            self.underflow,
        )
    }
}
