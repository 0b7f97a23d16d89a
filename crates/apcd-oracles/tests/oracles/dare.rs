//! docs/derivation.md §3.6 fact 5: for the time-invariant model `F = [A B]`, `K = 0`, `k = 0`,
//! `S⁻¹ = R_c`, `G = [C 0]`, `g = 0`, `R = I` and one demonstration `z_t = 0`, the natural
//! APCD's value Hessian `V2_0` converges, as the horizon grows, to the stabilising solution
//! of the discrete algebraic Riccati equation
//!
//! `X = AᵀXA − AᵀXB(R_c + BᵀXB)⁻¹BᵀXA + CᵀC`,
//!
//! whatever the transition noise `Q` (the natural recursion never uses it).
//!
//! With this model the natural backward step is exactly the Riccati difference map started
//! from `V2_T = CᵀC`, so for a time-invariant model `V2_t` of a horizon-`T` problem is
//! `V2_0` of the horizon-`(T − t)` problem: one run gives the whole sequence of finite
//! horizons, and convergence is checked by the change between horizons `T` and `T/2`
//! (and `T − 1`).
//!
//! Oracles:
//! 1. the published DAREX benchmark cases (with scipy's solutions) in
//!    `tests/data/darex.json`, stored in the repository; the exact
//!    `X_closed_form` is used where the file has it, scipy's `X` otherwise;
//! 2. the DARE residual of the returned `V2_0`, evaluated independently here;
//! 3. seeded random stabilisable/detectable cases solved here by the structure-preserving
//!    doubling algorithm (SDA), an algorithm unrelated to the fixed-horizon recursion, and a
//!    finite-horizon comparison of every `V2_t` against a plain Riccati iteration.
//!
//! Tolerances. The DARE's derivative at its stabilising solution `X` is the Stein operator
//! `L(E) = E − A_clᵀ E A_cl` (`A_cl = A − B(R_c + BᵀXB)⁻¹BᵀXA`), so a symmetric `V` whose
//! DARE residual is `r` lies at `V − X ≈ L⁻¹(r) = Σ_k A_clᵏᵀ r A_clᵏ` (first order). Any
//! `f64` evaluation of the Riccati map perturbs entry `(i, j)` by `O(ε)·S_ij`, `S` the
//! componentwise size of its terms (`|A|ᵀ|X||A| + |AᵀXB||(R_c+BᵀXB)⁻¹||BᵀXA| + |Q| + |X|`),
//! and the reference `X` carries the residual scipy asserts (`scipy_tolerance.atol`,
//! elementwise; zero for a closed form). Hence two bounds, both checked:
//!
//! - normwise: `‖V2_0 − X‖₂ ≤ κ (C_FWD·ε·‖S‖_F + n·atol)`, `κ = ‖L⁻¹(I)‖₂ =
//!   ‖Σ_k A_clᵏᵀ A_clᵏ‖₂` (`L⁻¹` is a positive map, so its norm is attained at `I`);
//! - componentwise: `|V2_0 − X| ≤ Σ_k |A_clᵏ|ᵀ (C_FWD·ε·S + atol·𝟙𝟙ᵀ) |A_clᵏ|` — the
//!   informative one when `κ` is huge for structural reasons (DAREX 12: `κ ≈ 1e12`);
//! - the residual, independently: `|res(V2_0)| ≤ C_RES·ε·S(V2_0)` entrywise.
//!
//! `C_FWD = C_RES = 100`: the observed errors are 1e-2..1e-5 of these bounds (run with
//! `--nocapture` for the table); `sanity_the_dare_checks_can_fail` shows that an error of
//! 1e-7‖X‖ in one entry, or an unconverged horizon, fails them.

use std::collections::BTreeMap;

use apcd::linear::{
    natural, Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior, Transition,
};
use apcd::{Demonstrations, Steps};
use nalgebra::{DMatrix, DVector, SymmetricEigen};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde_json::Value;

const EPS: f64 = f64::EPSILON;
/// Multiple of `κ·ε·s` allowed between `V2_0` and the reference.
const C_FWD: f64 = 100.0;
/// Multiple of `ε·s` allowed for the DARE residual of `V2_0`.
const C_RES: f64 = 100.0;
/// The longest horizon tried (the brief allows ≤ 20000 steps).
const MAX_HORIZON: usize = 16384;
/// The first horizon tried; doubled until converged.
const FIRST_HORIZON: usize = 64;

/// DAREX cases (by `name` in darex.json) the test uses: `Q` positive semidefinite, `R`
/// positive definite, no cross term, `(A, B)` stabilisable and `(A, C)` detectable (so the
/// Riccati recursion started at `CᵀC` converges to the stabilising `X`), and convergence
/// within `MAX_HORIZON` steps.
const USED: &[&str] = &[
    "scipy_TestSolveDiscreteAre_case03", // gh-2251, n = 3, m = 1
    "scipy_TestSolveDiscreteAre_case04_darex01", // A has eigenvalue 1, Q rank 1
    "scipy_TestSolveDiscreteAre_case05_darex02", // m = 2
    "scipy_TestSolveDiscreteAre_case08_darex05", // nilpotent A, Q rank 1
    "scipy_TestSolveDiscreteAre_case09_darex06", // lightly damped oscillators, n = 4
    "scipy_TestSolveDiscreteAre_case10_darex07", // n = 4, m = 2
    "scipy_TestSolveDiscreteAre_case11_darex08", // n = m = 4
    "scipy_TestSolveDiscreteAre_case12_darex09", // n = 5, slow modes
    "scipy_TestSolveDiscreteAre_case13_darex10", // nilpotent A, Q rank 2, n = 6
    "scipy_TestSolveDiscreteAre_case14_darex11", // n = 9, Q rank 2
    "scipy_TestSolveDiscreteAre_case15_darex12", // |X| ~ 1e12, least accurate example
    "scipy_TestSolveDiscreteAre_case16_darex13", // Q = R = 1e6 I
    "scipy_TestSolveDiscreteAre_case18_darex15", // n = 100 shift matrix
];

/// DAREX cases the test skips, with the reason.
const SKIPPED: &[(&str, &str)] = &[
    (
        "scipy_TestSolveDiscreteAre_case06_darex03",
        "R = 0 is singular: the prior covariance S = R⁻¹ does not exist",
    ),
    (
        "scipy_TestSolveDiscreteAre_case07_darex04",
        "Q is indefinite: no C with CᵀC = Q (and the DAREX cross term is dropped)",
    ),
    (
        "scipy_TestSolveDiscreteAre_case17_darex14",
        "closed-loop spectral radius 1 − O(1e-8): the recursion needs ~1e9 steps to converge",
    ),
    (
        "scipy_generalized_dare_case2",
        "cross term S (generalised DARE), not of the form of docs/derivation.md §3.6 fact 5",
    ),
];

// ---------------------------------------------------------------------------------------
// Small linear-algebra helpers (independent of the library).

fn sym(a: &DMatrix<f64>) -> DMatrix<f64> {
    (a + a.transpose()) * 0.5
}

/// Spectral norm of a symmetric matrix.
fn norm2_sym(a: &DMatrix<f64>) -> f64 {
    SymmetricEigen::new(sym(a)).eigenvalues.amax()
}

/// Elementwise absolute value.
fn abs(a: &DMatrix<f64>) -> DMatrix<f64> {
    a.map(f64::abs)
}

fn inverse(a: &DMatrix<f64>) -> DMatrix<f64> {
    a.clone().try_inverse().expect("invertible matrix")
}

/// `C` (`r × n`, `r = rank Q`) with `CᵀC = Q`, from the eigendecomposition of a positive
/// semidefinite `Q`.
fn psd_factor(q: &DMatrix<f64>) -> DMatrix<f64> {
    let n = q.nrows();
    let eig = SymmetricEigen::new(sym(q));
    let tol = 100.0 * n as f64 * EPS * eig.eigenvalues.amax();
    assert!(
        eig.eigenvalues.min() >= -tol,
        "Q is not positive semidefinite (min eigenvalue {})",
        eig.eigenvalues.min()
    );
    let keep: Vec<usize> = (0..n).filter(|&i| eig.eigenvalues[i] > tol).collect();
    DMatrix::from_fn(keep.len(), n, |r, c| {
        eig.eigenvalues[keep[r]].sqrt() * eig.eigenvectors[(c, keep[r])]
    })
}

/// One step of the Riccati map `Ric(V) = AᵀVA − AᵀVB(R + BᵀVB)⁻¹BᵀVA + Q`.
fn riccati_map(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    v: &DMatrix<f64>,
) -> DMatrix<f64> {
    let vb = v * b;
    let h = sym(&(r + b.transpose() * &vb));
    let btva = vb.transpose() * a;
    let gain = h
        .cholesky()
        .expect("R + BᵀVB positive definite")
        .solve(&btva);
    sym(&(a.transpose() * v * a - btva.transpose() * gain + q))
}

/// The DARE residual `AᵀVA − AᵀVB(R + BᵀVB)⁻¹BᵀVA + Q − V` and the componentwise size
/// of its terms, `|A|ᵀ|V||A| + |AᵀVB||(R+BᵀVB)⁻¹||BᵀVA| + |Q| + |V|`: rounding in any
/// `f64` evaluation of the Riccati map perturbs entry `(i, j)` by `O(ε)` times entry
/// `(i, j)` of this matrix.
fn dare_residual(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
    v: &DMatrix<f64>,
) -> (DMatrix<f64>, DMatrix<f64>) {
    let vb = v * b;
    let h = sym(&(r + b.transpose() * &vb));
    let hinv = inverse(&h);
    let btva = vb.transpose() * a;
    let res = a.transpose() * v * a - btva.transpose() * &hinv * &btva + q - v;
    let size = abs(a).transpose() * abs(v) * abs(a)
        + abs(&btva).transpose() * abs(&hinv) * abs(&btva)
        + abs(q)
        + abs(v);
    (sym(&res), size)
}

/// How errors in the DARE residual propagate to the solution at the stabilising `X`.
///
/// The derivative of `X ↦ Ric(X) − X` is `−L`, `L(E) = E − A_clᵀ E A_cl`,
/// `A_cl = A − B(R + BᵀXB)⁻¹BᵀXA`, so a residual `r` moves the solution by
/// `L⁻¹(r) = Σ_k A_clᵏᵀ r A_clᵏ` (to first order).
struct Sensitivity {
    /// `κ = ‖L⁻¹(I)‖₂ = ‖L⁻¹‖` on symmetric matrices in the spectral norm (`L⁻¹` is a
    /// positive map, so its norm is attained at `I`).
    kappa: f64,
    a_cl: DMatrix<f64>,
}

impl Sensitivity {
    fn new(a: &DMatrix<f64>, b: &DMatrix<f64>, r: &DMatrix<f64>, x: &DMatrix<f64>) -> Self {
        let n = a.nrows();
        let h = sym(&(r + b.transpose() * x * b));
        let gain = h
            .cholesky()
            .expect("R + BᵀXB positive definite")
            .solve(&(b.transpose() * x * a));
        let a_cl = a - b * gain;
        // Y = Σ_k A_clᵏᵀ A_clᵏ by doubling: Y ← Y + ΦᵀYΦ, Φ ← Φ².
        let mut phi = a_cl.clone();
        let mut y = DMatrix::<f64>::identity(n, n);
        for _ in 0..64 {
            let add = phi.transpose() * &y * &phi;
            y += &add;
            if add.norm() <= EPS * y.norm() {
                return Self {
                    kappa: norm2_sym(&y),
                    a_cl,
                };
            }
            phi = &phi * &phi;
        }
        panic!("closed loop A − BK is not stable (Stein series does not converge)");
    }

    /// The componentwise bound `Σ_k |A_clᵏ|ᵀ E |A_clᵏ|` on `|L⁻¹(r)|` for `|r| ≤ E`.
    fn componentwise(&self, e: &DMatrix<f64>) -> DMatrix<f64> {
        let n = self.a_cl.nrows();
        let mut power = DMatrix::<f64>::identity(n, n);
        let mut sum = e.clone();
        for _ in 0..1_000_000 {
            power = &power * &self.a_cl;
            let p = abs(&power);
            let add = p.transpose() * e * &p;
            sum += &add;
            if add.amax() <= 1e-3 * EPS * sum.amax() {
                return sum;
            }
        }
        panic!("componentwise Stein series does not converge");
    }
}

// ---------------------------------------------------------------------------------------
// The model of docs/derivation.md §3.6 fact 5 and the library's answer.

/// The natural APCD's `V2_t`, `t = 0..=horizon`, for the model of docs/derivation.md §3.6 fact 5.
fn natural_v2(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DMatrix<f64>,
    rc: &DMatrix<f64>,
    noise: &DMatrix<f64>,
    horizon: usize,
) -> Vec<DMatrix<f64>> {
    let n = a.nrows();
    let m = b.ncols();
    let p = c.nrows();
    let mut f = DMatrix::zeros(n, n + m);
    f.view_mut((0, 0), (n, n)).copy_from(a);
    f.view_mut((0, n), (n, m)).copy_from(b);
    let mut g = DMatrix::zeros(p, n + m);
    g.view_mut((0, 0), (p, n)).copy_from(c);
    let model = LinearGaussianModel::new(LinearGaussianParams {
        horizon,
        state_dim: n,
        action_dim: m,
        feature_dim: p,
        initial: InitialState {
            mean: DVector::zeros(n),
            cov: DMatrix::identity(n, n),
        },
        transition: Transition {
            matrix: Steps::Constant(f),
            offset: Steps::Constant(DVector::zeros(n)),
            cov: Steps::Constant(noise.clone()),
        },
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(m, n)),
            offset: Steps::Constant(DVector::zeros(m)),
            cov: Steps::Constant(sym(&inverse(rc))),
        },
        emission: Emission {
            matrix: Steps::Constant(g),
            offset: Steps::Constant(DVector::zeros(p)),
            cov: Steps::Constant(DMatrix::identity(p, p)),
        },
    })
    .expect("valid model");
    let demos = Demonstrations::new(p, vec![vec![vec![Some(0.0); p]; horizon + 1]]).expect("demos");
    let sol = natural(&model, &demos).expect("natural APCD");
    assert_eq!(sol.value.len(), horizon + 1);
    (0..sol.value.len())
        .map(|t| sol.value.at(t).hessian)
        .collect()
}

/// The result of running the natural APCD to convergence.
struct Converged {
    v2: DMatrix<f64>,
    horizon: usize,
    /// `‖V2_0 − V2_{T/2}‖₂` (horizons `T` and `T/2`).
    change_half: f64,
    /// `‖V2_0 − V2_1‖₂` (horizons `T` and `T − 1`).
    change_one: f64,
}

/// Doubles the horizon from `FIRST_HORIZON` until `V2_0` changes by at most `conv_tol`
/// between horizons `T/2` and `T`.
fn natural_to_convergence(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DMatrix<f64>,
    rc: &DMatrix<f64>,
    noise: &DMatrix<f64>,
    conv_tol: f64,
) -> Converged {
    let mut horizon = FIRST_HORIZON;
    loop {
        let v = natural_v2(a, b, c, rc, noise, horizon);
        let change_half = norm2_sym(&(&v[0] - &v[horizon / 2]));
        let change_one = norm2_sym(&(&v[0] - &v[1]));
        if change_half <= conv_tol {
            return Converged {
                v2: v[0].clone(),
                horizon,
                change_half,
                change_one,
            };
        }
        assert!(
            horizon * 2 <= MAX_HORIZON,
            "V2_0 has not converged at horizon {horizon}: change {change_half:e} > {conv_tol:e}"
        );
        horizon *= 2;
    }
}

/// A random positive semidefinite `n × n` matrix of the given rank.
fn random_psd(rng: &mut ChaCha8Rng, n: usize, rank: usize, scale: f64) -> DMatrix<f64> {
    let l = random_matrix(rng, n, rank, 1.0);
    sym(&(&l * l.transpose() * scale))
}

fn random_matrix(rng: &mut ChaCha8Rng, r: usize, c: usize, scale: f64) -> DMatrix<f64> {
    DMatrix::from_fn(r, c, |_, _| {
        scale * <StandardNormal as Distribution<f64>>::sample(&StandardNormal, rng)
    })
}

/// The noise matrices each case is run with: `Q = 0`, a singular `Q ≠ 0` and a positive
/// definite `Q`.
fn noises(rng: &mut ChaCha8Rng, n: usize) -> Vec<(&'static str, DMatrix<f64>)> {
    vec![
        ("Q=0", DMatrix::zeros(n, n)),
        ("Q singular", random_psd(rng, n, n.div_ceil(2), 0.1)),
        (
            "Q pd",
            random_psd(rng, n, n, 1.0) + DMatrix::identity(n, n) * 0.01,
        ),
    ]
}

// ---------------------------------------------------------------------------------------
// DAREX cases.

fn json_matrix(v: &Value, what: &str) -> DMatrix<f64> {
    let rows = v
        .as_array()
        .unwrap_or_else(|| panic!("{what}: not an array"));
    let r = rows.len();
    let c = rows.first().and_then(|x| x.as_array()).map_or(0, Vec::len);
    DMatrix::from_fn(r, c, |i, j| {
        rows[i][j]
            .as_f64()
            .unwrap_or_else(|| panic!("{what}[{i}][{j}]: not a number"))
    })
}

fn darex_cases() -> Vec<Value> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/darex.json");
    let text = std::fs::read_to_string(path).expect("tests/data/darex.json");
    let v: Value = serde_json::from_str(&text).expect("valid JSON");
    v["cases"].as_array().expect("cases").clone()
}

#[test]
fn every_darex_case_is_used_or_skipped_with_a_reason() {
    let names: Vec<String> = darex_cases()
        .iter()
        .map(|c| c["name"].as_str().expect("name").to_string())
        .collect();
    let mut listed: BTreeMap<&str, usize> = BTreeMap::new();
    for n in USED.iter().copied().chain(SKIPPED.iter().map(|s| s.0)) {
        *listed.entry(n).or_default() += 1;
    }
    for n in &names {
        assert_eq!(
            listed.get(n.as_str()),
            Some(&1),
            "case {n} must be listed exactly once in USED or SKIPPED"
        );
    }
    assert_eq!(listed.len(), names.len(), "USED/SKIPPED name unknown cases");
    // The skip reasons are facts of the data; check the checkable ones.
    for case in darex_cases() {
        let name = case["name"].as_str().unwrap();
        let q = json_matrix(&case["Q"], "Q");
        let r = json_matrix(&case["R"], "R");
        let has_s = case.get("S").is_some_and(|s| !s.is_null());
        let q_min = SymmetricEigen::new(sym(&q)).eigenvalues.min();
        let r_min = SymmetricEigen::new(sym(&r)).eigenvalues.min();
        if USED.contains(&name) {
            assert!(!has_s, "{name}: used but has a cross term");
            assert!(q_min >= -1e-12 * q.amax(), "{name}: used but Q indefinite");
            assert!(r_min > 0.0, "{name}: used but R not positive definite");
        }
        match name {
            "scipy_TestSolveDiscreteAre_case06_darex03" => assert!(r_min <= 0.0),
            "scipy_TestSolveDiscreteAre_case07_darex04" => assert!(q_min < 0.0),
            "scipy_generalized_dare_case2" => assert!(has_s),
            "scipy_TestSolveDiscreteAre_case17_darex14" => {
                // ρ(A_cl)² per step: ~|ln ε| / (1 − ρ²) steps to converge.
                let a = json_matrix(&case["A"], "A");
                let b = json_matrix(&case["B"], "B");
                let x = json_matrix(&case["X"], "X");
                let a_cl = Sensitivity::new(&a, &b, &r, &x).a_cl;
                let rho = a_cl
                    .complex_eigenvalues()
                    .iter()
                    .map(|z| z.norm())
                    .fold(0.0, f64::max);
                let steps = 36.0 / (1.0 - rho * rho);
                eprintln!(
                    "{name}: ρ(A_cl) = 1 − {:.2e}, ~{steps:.1e} steps",
                    1.0 - rho
                );
                assert!(
                    steps > 100.0 * MAX_HORIZON as f64,
                    "{name}: ρ(A_cl) = {rho}, ~{steps:e} steps"
                );
            }
            _ => {}
        }
    }
}

/// Tolerances for comparing a computed `V` with a reference `X` (see the module docs).
struct Tolerances {
    kappa: f64,
    /// `s`: Frobenius norm of the componentwise size of the residual's terms at `X`.
    size: f64,
    /// Normwise: `‖V − X‖₂ ≤ κ (C_FWD·ε·s + n·atol_ref)`.
    norm: f64,
    /// Componentwise: `|V − X| ≤ Σ_k |A_clᵏ|ᵀ (C_FWD·ε·|size| + atol_ref) |A_clᵏ|`.
    comp: DMatrix<f64>,
    /// What a converged recursion may still change between horizons: `0.1·C_FWD·κ·ε·s`.
    convergence: f64,
}

impl Tolerances {
    /// `computations` is the number of `f64` computations the error combines (1 against a
    /// published reference, 2 against a solver run here).
    fn new(
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        q: &DMatrix<f64>,
        rc: &DMatrix<f64>,
        x_ref: &DMatrix<f64>,
        atol_ref: f64,
        computations: f64,
    ) -> Self {
        let n = a.nrows();
        let sens = Sensitivity::new(a, b, rc, x_ref);
        let (_, size_m) = dare_residual(a, b, q, rc, x_ref);
        let size = size_m.norm();
        let unit = computations * C_FWD * EPS;
        let e = &size_m * unit + DMatrix::from_element(n, n, atol_ref);
        Self {
            kappa: sens.kappa,
            size,
            norm: sens.kappa * (unit * size + n as f64 * atol_ref),
            comp: sens.componentwise(&e),
            convergence: 0.1 * C_FWD * sens.kappa * EPS * size,
        }
    }
}

/// The errors of a computed `V` against `X`, each as found and as a fraction of its
/// tolerance (≤ 1 passes).
struct Errors {
    norm: f64,
    norm_ratio: f64,
    /// `max_ij |V − X|_ij / comp_ij`.
    comp_ratio: f64,
    /// `‖res(V)‖₂`.
    residual: f64,
    /// `max_ij |res(V)|_ij / (C_RES·ε·size(V)_ij)`.
    residual_ratio: f64,
}

fn ratio(err: f64, tol: f64) -> f64 {
    if err == 0.0 {
        0.0
    } else {
        err / tol
    }
}

fn errors(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    rc: &DMatrix<f64>,
    x_ref: &DMatrix<f64>,
    v: &DMatrix<f64>,
    tols: &Tolerances,
) -> Errors {
    let diff = v - x_ref;
    let norm = norm2_sym(&diff);
    let comp_ratio = diff
        .iter()
        .zip(tols.comp.iter())
        .map(|(d, t)| ratio(d.abs(), *t))
        .fold(0.0, f64::max);
    let (res, size) = dare_residual(a, b, q, rc, v);
    let residual_ratio = res
        .iter()
        .zip(size.iter())
        .map(|(r, s)| ratio(r.abs(), C_RES * EPS * s))
        .fold(0.0, f64::max);
    Errors {
        norm,
        norm_ratio: ratio(norm, tols.norm),
        comp_ratio,
        residual: norm2_sym(&res),
        residual_ratio,
    }
}

#[test]
fn natural_v2_converges_to_darex_solutions() {
    let mut rng = ChaCha8Rng::seed_from_u64(0xDA4E);
    let cases = darex_cases();
    let mut report = Vec::new();
    for name in USED {
        let case = cases
            .iter()
            .find(|c| c["name"].as_str() == Some(name))
            .unwrap_or_else(|| panic!("case {name} missing from darex.json"));
        let a = json_matrix(&case["A"], "A");
        let b = json_matrix(&case["B"], "B");
        let q = json_matrix(&case["Q"], "Q");
        let rc = json_matrix(&case["R"], "R");
        let scipy_atol = case["scipy_tolerance"]["atol"].as_f64().expect("atol");
        let (x_ref, atol_ref, which) = match case.get("X_closed_form") {
            Some(x) if !x.is_null() => (json_matrix(x, "X_closed_form"), 0.0, "closed form"),
            _ => (json_matrix(&case["X"], "X"), scipy_atol, "scipy"),
        };
        let n = a.nrows();
        let c = psd_factor(&q);
        let tols = Tolerances::new(&a, &b, &q, &rc, &x_ref, atol_ref, 1.0);
        let x_norm = norm2_sym(&x_ref);

        let mut first: Option<DMatrix<f64>> = None;
        for (label, noise) in noises(&mut rng, n) {
            let conv = natural_to_convergence(&a, &b, &c, &rc, &noise, tols.convergence);
            let e = errors(&a, &b, &q, &rc, &x_ref, &conv.v2, &tols);
            report.push(format!(
                "{name} [{label}] n={n} m={} p={} T={} ref={which} κ={:.2e} s={:.2e} ‖X‖={x_norm:.2e} \
                 ‖V−X‖={:.2e} (rel {:.2e}) tol={:.2e} (rel {:.2e}) ratio={:.1e} | comp ratio={:.1e} \
                 | ‖res‖={:.2e} res ratio={:.1e} (scipy atol {scipy_atol:.1e}) | change(T,T/2)={:.1e} change(T,T-1)={:.1e}",
                b.ncols(),
                c.nrows(),
                conv.horizon,
                tols.kappa,
                tols.size,
                e.norm,
                e.norm / x_norm,
                tols.norm,
                tols.norm / x_norm,
                e.norm_ratio,
                e.comp_ratio,
                e.residual,
                e.residual_ratio,
                conv.change_half,
                conv.change_one,
            ));
            assert!(
                e.norm_ratio <= 1.0,
                "{name} [{label}]: ‖V2_0 − X‖₂ = {:e} > {:e}",
                e.norm,
                tols.norm
            );
            assert!(
                e.comp_ratio <= 1.0,
                "{name} [{label}]: componentwise error {} × tolerance",
                e.comp_ratio
            );
            assert!(
                e.residual_ratio <= 1.0,
                "{name} [{label}]: DARE residual of V2_0 is {} × its tolerance (‖res‖ = {:e})",
                e.residual_ratio,
                e.residual
            );
            // The natural recursion does not depend on the transition noise.
            match &first {
                None => first = Some(conv.v2.clone()),
                Some(v0) => {
                    let d = norm2_sym(&(&conv.v2 - v0));
                    assert!(
                        d <= tols.convergence,
                        "{name}: V2_0 depends on Q ({label}): {d:e}"
                    );
                }
            }
        }
    }
    eprintln!("{}", report.join("\n"));
}

// ---------------------------------------------------------------------------------------
// Random cases with an independent solver.

/// The stabilising DARE solution by the structure-preserving doubling algorithm
/// (Chu, Fan, Lin 2005): with `G = B R⁻¹ Bᵀ`, `W_k = I + G_k H_k`,
/// `A_{k+1} = A_k W_k⁻¹ A_k`, `G_{k+1} = G_k + A_k W_k⁻¹ G_k A_kᵀ`,
/// `H_{k+1} = H_k + A_kᵀ H_k W_k⁻¹ A_k`, and `H_k → X` quadratically.
fn dare_sda(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    q: &DMatrix<f64>,
    r: &DMatrix<f64>,
) -> DMatrix<f64> {
    let n = a.nrows();
    let mut ak = a.clone();
    let mut gk = sym(&(b * inverse(r) * b.transpose()));
    let mut hk = q.clone();
    for _ in 0..100 {
        let w = DMatrix::identity(n, n) + &gk * &hk;
        let lu = w.lu();
        let winv_a = lu.solve(&ak).expect("I + GH invertible");
        let winv_g = lu.solve(&gk).expect("I + GH invertible");
        let h_next = sym(&(&hk + ak.transpose() * &hk * &winv_a));
        let g_next = sym(&(&gk + &ak * winv_g * ak.transpose()));
        ak = &ak * winv_a;
        let change = (&h_next - &hk).norm();
        hk = h_next;
        gk = g_next;
        if change <= EPS * hk.norm() {
            return hk;
        }
    }
    panic!("SDA did not converge");
}

#[test]
fn natural_v2_converges_to_random_dare_solutions() {
    let mut report = Vec::new();
    for (seed, n, m, p) in [
        (11u64, 3, 1, 1),
        (12, 4, 2, 2),
        (13, 3, 2, 3),
        (14, 4, 1, 2),
    ] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // Unstable A, generic B and C: (A, B) controllable and (A, C) observable with
        // probability one (Sensitivity::new checks that the closed loop is stable).
        let a = random_matrix(&mut rng, n, n, 0.8);
        let b = random_matrix(&mut rng, n, m, 1.0);
        let c = random_matrix(&mut rng, p, n, 1.0);
        let rc = random_psd(&mut rng, m, m, 1.0) + DMatrix::identity(m, m) * 0.5;
        let q = sym(&(c.transpose() * &c));
        let rho_a = a
            .complex_eigenvalues()
            .iter()
            .map(|z| z.norm())
            .fold(0.0, f64::max);

        let x = dare_sda(&a, &b, &q, &rc);
        // Both V2_0 and the SDA solution are computed in f64 here.
        let tols = Tolerances::new(&a, &b, &q, &rc, &x, 0.0, 2.0);
        let (res_x, size_x) = dare_residual(&a, &b, &q, &rc, &x);
        let sda_res_ratio = res_x
            .iter()
            .zip(size_x.iter())
            .map(|(r, s)| ratio(r.abs(), C_RES * EPS * s))
            .fold(0.0, f64::max);
        assert!(
            sda_res_ratio <= 1.0,
            "seed {seed}: SDA residual {sda_res_ratio} × tolerance"
        );

        let mut first: Option<DMatrix<f64>> = None;
        for (label, noise) in noises(&mut rng, n) {
            let conv = natural_to_convergence(&a, &b, &c, &rc, &noise, tols.convergence);
            let e = errors(&a, &b, &q, &rc, &x, &conv.v2, &tols);
            report.push(format!(
                "seed {seed} [{label}] n={n} m={m} p={p} ρ(A)={rho_a:.2} T={} κ={:.2e} s={:.2e} \
                 ‖V−X‖={:.2e} tol={:.2e} ratio={:.1e} | comp ratio={:.1e} | ‖res‖={:.2e} res ratio={:.1e} \
                 (SDA res ratio {sda_res_ratio:.1e}) | change(T,T/2)={:.1e}",
                conv.horizon,
                tols.kappa,
                tols.size,
                e.norm,
                tols.norm,
                e.norm_ratio,
                e.comp_ratio,
                e.residual,
                e.residual_ratio,
                conv.change_half
            ));
            assert!(
                e.norm_ratio <= 1.0,
                "seed {seed} [{label}]: ‖V2_0 − X‖₂ = {:e} > {:e}",
                e.norm,
                tols.norm
            );
            assert!(
                e.comp_ratio <= 1.0,
                "seed {seed} [{label}]: componentwise {}",
                e.comp_ratio
            );
            assert!(
                e.residual_ratio <= 1.0,
                "seed {seed} [{label}]: residual {}",
                e.residual_ratio
            );
            match &first {
                None => first = Some(conv.v2.clone()),
                Some(v0) => {
                    let d = norm2_sym(&(&conv.v2 - v0));
                    assert!(
                        d <= tols.convergence,
                        "seed {seed}: V2_0 depends on Q ({label}): {d:e}"
                    );
                }
            }
        }

        // Finite horizon: V2_{T−j} of the library equals j Riccati steps from CᵀC.
        let horizon = 40;
        let v = natural_v2(&a, &b, &c, &rc, &DMatrix::identity(n, n), horizon);
        let mut own = q.clone();
        let mut worst: f64 = 0.0;
        for j in 0..=horizon {
            let t = horizon - j;
            let d = norm2_sym(&(&v[t] - &own));
            worst = worst.max(d / tols.norm);
            assert!(
                d <= tols.norm,
                "seed {seed}: V2_{t} (horizon {horizon}) differs from {j} Riccati steps by {d:e} > {:e}",
                tols.norm
            );
            own = riccati_map(&a, &b, &q, &rc, &own);
        }
        report.push(format!("seed {seed}: finite horizon {horizon}, worst ‖V2_t − Ric^(T−t)(CᵀC)‖/tol = {worst:.1e}"));
    }
    eprintln!("{}", report.join("\n"));
}

/// Sanity: the tolerances are tight enough to catch an error. The checks must reject `X`
/// with one off-diagonal pair perturbed by one part in 10⁷ of its norm, and the value of a
/// horizon far too short.
#[test]
fn sanity_the_dare_checks_can_fail() {
    let cases = darex_cases();
    for name in [
        "scipy_TestSolveDiscreteAre_case03",
        "scipy_TestSolveDiscreteAre_case04_darex01",
        "scipy_TestSolveDiscreteAre_case15_darex12",
    ] {
        let case = cases
            .iter()
            .find(|c| c["name"].as_str() == Some(name))
            .unwrap();
        let a = json_matrix(&case["A"], "A");
        let b = json_matrix(&case["B"], "B");
        let q = json_matrix(&case["Q"], "Q");
        let rc = json_matrix(&case["R"], "R");
        let (x, atol) = match case.get("X_closed_form") {
            Some(x) if !x.is_null() => (json_matrix(x, "X_closed_form"), 0.0),
            _ => (
                json_matrix(&case["X"], "X"),
                case["scipy_tolerance"]["atol"].as_f64().unwrap(),
            ),
        };
        let n = a.nrows();
        let tols = Tolerances::new(&a, &b, &q, &rc, &x, atol, 1.0);
        let mut wrong = x.clone();
        let bump = 1e-7 * norm2_sym(&x);
        wrong[(n - 1, n - 1)] += bump;
        let e = errors(&a, &b, &q, &rc, &x, &wrong, &tols);
        assert!(
            e.comp_ratio > 1.0 && e.residual_ratio > 1.0,
            "{name}: a 1e-7 error passes (comp {}, residual {})",
            e.comp_ratio,
            e.residual_ratio
        );
        // The normwise bound is only informative where κ·ε·s ≪ ‖X‖ (not for DAREX 12,
        // κ ≈ 1e12, where the componentwise bound does the work).
        if tols.norm < 1e-9 * norm2_sym(&x) {
            assert!(
                e.norm_ratio > 1.0,
                "{name}: normwise check passes a 1e-7 error"
            );
        }
        eprintln!(
            "{name}: X + 1e-7‖X‖ e_n e_nᵀ: norm ratio {:.1e}, comp ratio {:.1e}, residual ratio {:.1e}",
            e.norm_ratio, e.comp_ratio, e.residual_ratio
        );
        // A horizon of 1 step is far from converged (except for DAREX 12, whose nilpotent
        // A makes one Riccati step from Q exact).
        if name.ends_with("darex12") {
            continue;
        }
        let c = psd_factor(&q);
        let v = natural_v2(&a, &b, &c, &rc, &DMatrix::zeros(n, n), 1);
        let e = errors(&a, &b, &q, &rc, &x, &v[0], &tols);
        assert!(
            e.comp_ratio > 1.0 && e.residual_ratio > 1.0,
            "{name}: horizon 1 passes"
        );
    }
}
