//! Reading a linear-Gaussian policy file in one pass into the library's policy (issue 23
//! item 7, docs/derivation.md §6.1): a `.npz` archive member by member straight into the
//! final arrays, a JSON file streamed step by step (no tree of every number, no copy of the
//! file in memory).
//!
//! What the reader holds at its peak is the policy's own storage (the gains, offsets,
//! covariances and their Cholesky factors, the value functions and, for V-APCD, the
//! smoothing marginals, column-major step after step, as [`LinearGaussianPolicy`],
//! [`ValueFunctions`] and [`Marginals`] keep them) and a few buffers of fixed size: one
//! step's numbers (JSON) or 64 KiB of the file (`.npz`). The checks are those of
//! [`PolicyFile::to_policy`](super::PolicyFile::to_policy), in its order and with its
//! messages (field, step, component; the shapes against the model's): finite numbers,
//! symmetric positive definite `cov`, symmetric positive semidefinite `state_cov`.
//!
//! Arrays grow with the data read (never beyond the sizes the model or the file's header
//! declares), so a short file declaring a huge horizon, or many empty components, costs
//! no more than its own size.

use std::io::{self, BufRead, BufReader, Read, Seek, SeekFrom};
use std::path::Path;

use nalgebra::{DMatrix, DVector, SymmetricEigen};
use serde::de::{self, DeserializeSeed, IgnoredAny, MapAccess, SeqAccess, Visitor};

use apcd::linear::{
    LinearGaussianModel, LinearGaussianPolicy, LinearGaussianStep, Marginals, MixturePolicy,
    ValueFunctions, VanillaComponent,
};

use super::policy::{Back, LoadedPolicy, SYMMETRY_RTOL};
use crate::error::{FormatError, Location, Result};
use crate::npy;
use crate::policy_kind::{self, Context, Reader};

/// The sizes the steps are read into: `T + 1`, `n`, `m`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Dims {
    steps: usize,
    n: usize,
    m: usize,
}

/// A per-step field of a policy file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Field {
    Gain,
    Offset,
    Cov,
    StateMean,
    StateCov,
    ValueHessian,
    ValueGradient,
}

use Field::{Cov, Gain, Offset, StateCov, StateMean, ValueGradient, ValueHessian};

/// The fields of a step in the order [`PolicyFile::to_policy`](super::PolicyFile::to_policy)
/// checks them.
const NATURAL_ORDER: [Field; 5] = [ValueHessian, ValueGradient, Gain, Offset, Cov];
const VANILLA_ORDER: [Field; 7] = [
    Gain,
    Offset,
    Cov,
    ValueHessian,
    ValueGradient,
    StateMean,
    StateCov,
];

/// The fields of a step as the file's layout lists them (serde's order, for messages).
const NATURAL_STEP: [Field; 5] = [Gain, Offset, Cov, ValueHessian, ValueGradient];
const VANILLA_STEP: [Field; 7] = [
    Gain,
    Offset,
    Cov,
    StateMean,
    StateCov,
    ValueHessian,
    ValueGradient,
];
const NATURAL_STEP_NAMES: &[&str] = &["gain", "offset", "cov", "value_hessian", "value_gradient"];
const VANILLA_STEP_NAMES: &[&str] = &[
    "gain",
    "offset",
    "cov",
    "state_mean",
    "state_cov",
    "value_hessian",
    "value_gradient",
];

impl Field {
    fn name(self) -> &'static str {
        match self {
            Gain => "gain",
            Offset => "offset",
            Cov => "cov",
            StateMean => "state_mean",
            StateCov => "state_cov",
            ValueHessian => "value_hessian",
            ValueGradient => "value_gradient",
        }
    }

    /// Rows and columns (`None` for a vector).
    fn shape(self, d: Dims) -> (usize, Option<usize>) {
        match self {
            Gain => (d.m, Some(d.n)),
            Offset => (d.m, None),
            Cov => (d.m, Some(d.m)),
            StateMean | ValueGradient => (d.n, None),
            StateCov | ValueHessian => (d.n, Some(d.n)),
        }
    }

    /// Entries per step.
    fn len(self, d: Dims) -> usize {
        let (r, c) = self.shape(d);
        r * c.unwrap_or(1)
    }

    /// The model's sizes the shape is made of, for messages.
    fn dims_text(self) -> &'static str {
        match self {
            Gain => "action_dim x state_dim",
            Offset => "action_dim",
            Cov => "action_dim x action_dim",
            StateMean | ValueGradient => "state_dim",
            StateCov | ValueHessian => "state_dim x state_dim",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// One component's arrays (a natural policy's), column-major step after step: what its
/// [`LinearGaussianPolicy`], [`ValueFunctions`] and [`Marginals`] are made of.
#[derive(Debug, Default)]
struct Arrays {
    gains: Vec<f64>,
    offsets: Vec<f64>,
    covs: Vec<f64>,
    chols: Vec<f64>,
    hessians: Vec<f64>,
    gradients: Vec<f64>,
    means: Vec<f64>,
    state_covs: Vec<f64>,
    log_likelihood: f64,
}

impl Arrays {
    fn buf(&mut self, f: Field) -> &mut Vec<f64> {
        match f {
            Gain => &mut self.gains,
            Offset => &mut self.offsets,
            Cov => &mut self.covs,
            StateMean => &mut self.means,
            StateCov => &mut self.state_covs,
            ValueHessian => &mut self.hessians,
            ValueGradient => &mut self.gradients,
        }
    }

    /// Arrays of every step, zero-filled (`.npz`: the sizes are those of the data).
    fn zeroed(d: Dims, vanilla: bool) -> Self {
        let mut a = Self::default();
        let fields: &[Field] = if vanilla {
            &VANILLA_STEP
        } else {
            &NATURAL_STEP
        };
        for &f in fields {
            *a.buf(f) = vec![0.0; d.steps * f.len(d)];
        }
        a.chols = Vec::with_capacity(d.steps * d.m * d.m);
        a
    }
}

/// Makes room in `v` for `add` more entries, growing geometrically but never beyond
/// `total` (the whole array's length): the capacity follows the data read, and ends at
/// `total` exactly for a complete file.
fn grow(v: &mut Vec<f64>, add: usize, total: usize) {
    let need = v.len() + add;
    if v.capacity() < need {
        let want = need.max(total.min(v.capacity().saturating_mul(2).max(64)));
        v.reserve_exact(want - v.len());
    }
}

/// Makes `a` (`r × r`, symmetric to within the checks) exactly symmetric, as
/// `(A + Aᵀ) / 2`.
fn symmetrize(a: &mut [f64], r: usize) {
    for j in 0..r {
        for i in 0..=j {
            let s = (a[j * r + i] + a[i * r + j]) * 0.5;
            a[j * r + i] = s;
            a[i * r + j] = s;
        }
    }
}

/// The checks of [`Back`] on a step's block of a field, column-major.
impl Back<'_> {
    /// Refuses a NaN or an infinity, naming the first in row-major order (the file's).
    fn finite_block(&self, f: Field, t: usize, a: &[f64], d: Dims) -> Result<()> {
        let (r, c) = f.shape(d);
        let at = match c {
            None => a
                .iter()
                .position(|x| !x.is_finite())
                .map(|i| (a[i], format!(" at entry {i}"))),
            Some(c) => (0..r)
                .flat_map(|i| (0..c).map(move |j| (i, j)))
                .find(|&(i, j)| !a[j * r + i].is_finite())
                .map(|(i, j)| (a[j * r + i], format!(" at row {i}, column {j}"))),
        };
        match at {
            None => Ok(()),
            Some((x, at)) => Err(self.err(
                f.name(),
                Some(t),
                format!("not a finite number ({x:?}{at})"),
            )),
        }
    }

    /// Refuses an asymmetric square block (relative tolerance [`SYMMETRY_RTOL`]).
    fn symmetric_block(&self, f: Field, t: usize, a: &[f64], r: usize) -> Result<()> {
        let scale = a.iter().fold(0.0f64, |s, x| s.max(x.abs())).max(1.0);
        for i in 0..r {
            for j in 0..i {
                let d = (a[j * r + i] - a[i * r + j]).abs();
                if d > SYMMETRY_RTOL * scale {
                    return Err(self.err(
                        f.name(),
                        Some(t),
                        format!("not symmetric (largest asymmetry {d:.3e})"),
                    ));
                }
            }
        }
        Ok(())
    }

    /// The shape of a field as read from JSON (`rows`: the length of each row of a
    /// matrix; a vector's length) against the model's.
    fn shape_check(
        &self,
        f: Field,
        t: usize,
        d: Dims,
        values: usize,
        rows: &[usize],
    ) -> Result<()> {
        match f.shape(d) {
            (len, None) => {
                if values != len {
                    return Err(self.err(
                        f.name(),
                        Some(t),
                        format!(
                            "expected {len} entries ({} of the model), found {values}",
                            f.dims_text()
                        ),
                    ));
                }
            }
            (r, Some(c)) => {
                let found_cols = rows.first().copied().unwrap_or(0);
                if let Some(i) = rows.iter().position(|&k| k != found_cols) {
                    return Err(self.err(
                        f.name(),
                        Some(t),
                        format!(
                            "ragged matrix: row {i} has {} entries, row 0 has {found_cols}",
                            rows[i]
                        ),
                    ));
                }
                if rows.len() != r || found_cols != c {
                    return Err(self.err(
                        f.name(),
                        Some(t),
                        format!(
                            "expected {r}x{c} ({} of the model), found {}x{found_cols}",
                            f.dims_text(),
                            rows.len()
                        ),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// The arrays being filled, their checks and the first error the numbers gave.
struct Assembler<'a> {
    path: &'a Path,
    npz: bool,
    vanilla: bool,
    dims: Dims,
    comps: Vec<Arrays>,
    /// The first error of the checks, with its component: reported once the file has been
    /// read whole (an error of the file's structure comes first, as it did).
    error: Option<(usize, FormatError)>,
}

impl<'a> Assembler<'a> {
    fn new(path: &'a Path, npz: bool, vanilla: bool, dims: Dims) -> Self {
        Self {
            path,
            npz,
            vanilla,
            dims,
            comps: Vec::new(),
            error: None,
        }
    }

    fn back(&self, c: usize) -> Back<'a> {
        Back {
            path: self.path,
            component: self.vanilla.then_some(c),
            npz: self.npz,
            n: self.dims.n,
            m: self.dims.m,
        }
    }

    fn order(&self) -> &'static [Field] {
        if self.vanilla {
            &VANILLA_ORDER
        } else {
            &NATURAL_ORDER
        }
    }

    /// Checks field `f` of step `t` of component `c` (its block is in place): finite;
    /// `cov` symmetric, made exactly symmetric, positive definite (its Cholesky factor
    /// appended); `state_cov` symmetric, made exactly symmetric, positive semidefinite.
    fn check(&mut self, c: usize, t: usize, f: Field) -> Result<()> {
        let d = self.dims;
        let b = self.back(c);
        let len = f.len(d);
        let arrays = &mut self.comps[c];
        let block = &mut arrays.buf(f)[t * len..(t + 1) * len];
        b.finite_block(f, t, block, d)?;
        match f {
            Cov => {
                b.symmetric_block(f, t, block, d.m)?;
                symmetrize(block, d.m);
                let cov = DMatrix::from_column_slice(d.m, d.m, block);
                // The factor of the recursions (LinearGaussianStep::new), so that the policy
                // read back draws the actions of the policy written, bit for bit.
                let step = LinearGaussianStep::new(DMatrix::zeros(0, 0), DVector::zeros(0), cov)
                    .ok_or_else(|| b.err("cov", Some(t), "not positive definite"))?;
                arrays
                    .chols
                    .extend_from_slice(step.cov_cholesky().as_slice());
            }
            StateCov => {
                b.symmetric_block(f, t, block, d.n)?;
                symmetrize(block, d.n);
                let n = d.n;
                let eig = SymmetricEigen::new(DMatrix::from_column_slice(n, n, block)).eigenvalues;
                let tol = 100.0 * n as f64 * f64::EPSILON * eig.amax();
                if eig.min() < -tol {
                    return Err(b.err(
                        "state_cov",
                        Some(t),
                        format!(
                            "not positive semidefinite (smallest eigenvalue {:.3e})",
                            eig.min()
                        ),
                    ));
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// Records the first error of the checks.
    fn record(&mut self, c: usize, e: FormatError) {
        if self.error.is_none() {
            self.error = Some((c, e));
        }
    }

    /// Checks every step of every component in the order of
    /// [`PolicyFile::to_policy`](super::PolicyFile::to_policy) (`.npz`: the arrays are
    /// complete).
    fn check_all(&mut self) -> Result<()> {
        for c in 0..self.comps.len() {
            for t in 0..self.dims.steps {
                for &f in self.order() {
                    self.check(c, t, f)?;
                }
            }
            if self.vanilla {
                self.check_log_likelihood(c)?;
            }
        }
        Ok(())
    }

    fn check_log_likelihood(&self, c: usize) -> Result<()> {
        let x = self.comps[c].log_likelihood;
        if x.is_finite() {
            Ok(())
        } else {
            Err(self.back(c).err(
                "log_likelihood",
                None,
                format!("not a finite number ({x:?})"),
            ))
        }
    }

    /// Appends step `t` of component `c` from the numbers of a JSON step (row-major, with
    /// the rows' lengths), checking each field's shape and numbers in the order of
    /// [`PolicyFile::to_policy`](super::PolicyFile::to_policy).
    fn json_step(&mut self, c: usize, t: usize, step: &StepNumbers) -> Result<()> {
        let d = self.dims;
        for &f in self.order() {
            let (values, rows) = (&step.values[f.index()], &step.rows[f.index()]);
            let found = match f.shape(d).1 {
                None => values.len(),
                Some(_) => rows.len(),
            };
            self.back(c).shape_check(f, t, d, found, rows)?;
            let (r, cols) = f.shape(d);
            let cols = cols.unwrap_or(1);
            let buf = self.comps[c].buf(f);
            grow(buf, r * cols, d.steps.saturating_mul(r * cols));
            for j in 0..cols {
                for i in 0..r {
                    buf.push(values[i * cols + j]);
                }
            }
            if f == Cov {
                let chols = &mut self.comps[c].chols;
                grow(chols, d.m * d.m, d.steps.saturating_mul(d.m * d.m));
            }
            self.check(c, t, f)?;
        }
        Ok(())
    }

    /// The library's policy (and the value functions of a natural one, if `value`).
    fn finish(self, value: bool) -> (LoadedPolicy, Option<ValueFunctions>) {
        let Dims { n, m, .. } = self.dims;
        let policy = |a: &mut Arrays| {
            LinearGaussianPolicy::from_column_major(
                n,
                m,
                std::mem::take(&mut a.gains),
                std::mem::take(&mut a.offsets),
                std::mem::take(&mut a.covs),
                std::mem::take(&mut a.chols),
            )
        };
        let values = |a: &mut Arrays| {
            ValueFunctions::from_column_major(
                n,
                std::mem::take(&mut a.hessians),
                std::mem::take(&mut a.gradients),
            )
        };
        let mut comps = self.comps;
        if !self.vanilla {
            let a = &mut comps[0];
            let p = policy(a);
            let v = value.then(|| values(a));
            drop(comps);
            return (LoadedPolicy::Natural(p), v);
        }
        let components: Vec<VanillaComponent> = comps
            .into_iter()
            .map(|mut a| VanillaComponent {
                policy: policy(&mut a),
                value: values(&mut a),
                marginals: Marginals::from_column_major(
                    n,
                    std::mem::take(&mut a.means),
                    std::mem::take(&mut a.state_covs),
                ),
                log_likelihood: a.log_likelihood,
            })
            .collect();
        (LoadedPolicy::Vanilla(MixturePolicy::new(components)), None)
    }
}

/// What a policy file is read for: a model (the sizes are the model's and the file's must
/// agree), or the file alone (the sizes are the file's, checked by the function given).
pub(crate) enum Target<'a> {
    /// Read for a model.
    Model(&'a LinearGaussianModel),
    /// Read by itself: the function checks the file's horizon, `n`, `m` (an error is
    /// reported after the file's structure, as a model built from them would fail).
    File(&'a dyn Fn(usize, usize, usize) -> Result<()>),
}

/// A policy read in one pass: the library's policy and, for a natural policy read with
/// `value`, its value functions.
pub(crate) struct ReadPolicy {
    pub(crate) policy: LoadedPolicy,
    pub(crate) value: Option<ValueFunctions>,
}

/// The model-size check of [`PolicyFile::to_policy`](super::PolicyFile::to_policy).
fn against_model(
    path: &Path,
    model: &LinearGaussianModel,
    horizon: usize,
    n: usize,
    m: usize,
) -> Result<()> {
    for (field, found, want) in [
        ("horizon", horizon, model.horizon()),
        ("state_dim", n, model.state_dim()),
        ("action_dim", m, model.action_dim()),
    ] {
        if found != want {
            return Err(FormatError::invalid(
                path,
                Location::field(field),
                format!(
                    "{found} does not match the model's {field} {want} (a policy for another model?)"
                ),
            ));
        }
    }
    Ok(())
}

fn model_dims(model: &LinearGaussianModel) -> Dims {
    Dims {
        steps: model.horizon() + 1,
        n: model.state_dim(),
        m: model.action_dim(),
    }
}

fn read_err(path: &Path) -> impl Fn(io::Error) -> FormatError + '_ {
    move |source| FormatError::Read {
        path: path.to_path_buf(),
        source,
    }
}

/// Reads the policy file at `path` (`.npz` by its extension, JSON otherwise) in one pass
/// for `target`; `None` for a JSON file read by itself whose sizes come after its steps
/// (the caller then reads it as a tree).
///
/// # Errors
/// Those of [`super::read_policy`] and [`PolicyFile::to_policy`](super::PolicyFile::to_policy),
/// with their messages.
pub(crate) fn read_path(
    path: &Path,
    target: &Target<'_>,
    value: bool,
    context: Context,
) -> Result<Option<ReadPolicy>> {
    let open = || std::fs::File::open(path).map_err(read_err(path));
    if super::is_npz(path) {
        let mut file = BufReader::with_capacity(1 << 16, open()?);
        return read_npz(&mut file, path, target, value).map(Some);
    }
    read_json(&open, path, target, value, context)
}

/// [`read_path`] of the bytes of a file (`path` names it in messages and tells `.npz`).
///
/// # Errors
/// As [`read_path`].
pub(crate) fn read_bytes(
    bytes: &[u8],
    path: &Path,
    target: &Target<'_>,
    value: bool,
    context: Context,
) -> Result<Option<ReadPolicy>> {
    if super::is_npz(path) {
        return read_npz(&mut io::Cursor::new(bytes), path, target, value).map(Some);
    }
    read_json(&|| Ok(bytes), path, target, value, context)
}

// ---------------------------------------------------------------------------------------
// JSON, streamed.
// ---------------------------------------------------------------------------------------

/// The numbers of one JSON step, per field: row-major values and the rows' lengths
/// (reused from step to step).
#[derive(Default)]
struct StepNumbers {
    values: [Vec<f64>; 7],
    rows: [Vec<usize>; 7],
    seen: [bool; 7],
}

impl StepNumbers {
    fn clear(&mut self) {
        for v in &mut self.values {
            v.clear();
        }
        for r in &mut self.rows {
            r.clear();
        }
        self.seen = [false; 7];
    }
}

/// Which method a key or the `"method"` field says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Method {
    Natural,
    Vanilla,
}

const TOP_NATURAL: &[&str] = &["horizon", "state_dim", "action_dim", "cov_scale", "steps"];
const TOP_VANILLA: &[&str] = &[
    "horizon",
    "state_dim",
    "action_dim",
    "cov_scale",
    "components",
];
const COMPONENT: &[&str] = &["log_likelihood", "steps"];

/// The state of a streamed read.
struct Json<'a, 't> {
    target: &'t Target<'t>,
    asm: Assembler<'a>,
    step: StepNumbers,
    /// The file's sizes' check ([`Target::File`]) failed: reported after the structure.
    dims_error: Option<FormatError>,
    /// Whether an error was raised by the reading of `"method"` (serde's tag): such errors
    /// come while the file is read, before the rest is looked at.
    tag_error: bool,
    /// Read by itself, the sizes came after the steps (the read stopped).
    sizes_late: bool,
    /// The file's `"cov_scale"`: not seen, or its value (`null`: none).
    cov_scale: Option<Option<f64>>,
}

/// A key among `names`, as its index; another is serde's "unknown field" error.
struct Key(&'static [&'static str]);

impl<'de> DeserializeSeed<'de> for Key {
    type Value = usize;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<usize, D::Error> {
        d.deserialize_identifier(self)
    }
}

impl<'de> Visitor<'de> for Key {
    type Value = usize;
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("field identifier")
    }
    fn visit_str<E: de::Error>(self, v: &str) -> std::result::Result<usize, E> {
        self.0
            .iter()
            .position(|k| *k == v)
            .ok_or_else(|| E::unknown_field(v, self.0))
    }
}

/// A top-level key (any of both methods' and `"method"`), as a string.
struct AnyKey;

impl<'de> DeserializeSeed<'de> for AnyKey {
    type Value = TopKey;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<TopKey, D::Error> {
        d.deserialize_identifier(self)
    }
}

/// The keys of the top level.
enum TopKey {
    Method,
    Horizon,
    StateDim,
    ActionDim,
    Steps,
    Components,
    CovScale,
    Other(String),
}

impl<'de> Visitor<'de> for AnyKey {
    type Value = TopKey;
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("field identifier")
    }
    fn visit_str<E: de::Error>(self, v: &str) -> std::result::Result<TopKey, E> {
        Ok(match v {
            "method" => TopKey::Method,
            "horizon" => TopKey::Horizon,
            "state_dim" => TopKey::StateDim,
            "action_dim" => TopKey::ActionDim,
            "steps" => TopKey::Steps,
            "components" => TopKey::Components,
            "cov_scale" => TopKey::CovScale,
            other => TopKey::Other(other.to_string()),
        })
    }
}

/// The value of `"method"`.
struct MethodSeed;

impl<'de> DeserializeSeed<'de> for MethodSeed {
    type Value = Method;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<Method, D::Error> {
        d.deserialize_identifier(self)
    }
}

impl<'de> Visitor<'de> for MethodSeed {
    type Value = Method;
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("variant identifier")
    }
    fn visit_str<E: de::Error>(self, v: &str) -> std::result::Result<Method, E> {
        match v {
            "natural" => Ok(Method::Natural),
            "vanilla" => Ok(Method::Vanilla),
            _ => Err(E::unknown_variant(v, &["natural", "vanilla"])),
        }
    }
}

/// The top level of a policy file.
struct TopSeed<'s, 'a, 't>(&'s mut Json<'a, 't>);

impl<'de> DeserializeSeed<'de> for TopSeed<'_, '_, '_> {
    type Value = ();
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

/// Why the read stopped without an error of serde's.
#[derive(Debug)]
enum Stop {
    /// Read by itself, the sizes came after the steps: read as a tree instead.
    Unsized,
}

impl std::fmt::Display for Stop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("the sizes come after the steps")
    }
}

impl<'de> Visitor<'de> for TopSeed<'_, '_, '_> {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("internally tagged enum PolicyFile")
    }

    /// serde's internally tagged enum also took an array whose first element is the
    /// method: read the method as it did (its errors come first), then refuse the array.
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<(), A::Error> {
        let json = self.0;
        json.tag_error = true;
        let method = seq
            .next_element_seed(MethodSeed)?
            .ok_or_else(|| de::Error::missing_field("method"))?;
        json.tag_error = false;
        let name = match method {
            Method::Natural => "struct NaturalPolicyFile",
            Method::Vanilla => "struct VanillaPolicyFile",
        };
        Err(de::Error::invalid_type(de::Unexpected::Seq, &name))
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> std::result::Result<(), A::Error> {
        let json = self.0;
        let mut method: Option<Method> = None;
        // The method the layout key (steps, components) showed, and that key.
        let mut layout: Option<(Method, &'static str)> = None;
        let mut sizes: [Option<usize>; 3] = [None; 3];
        let fields = |m: Option<Method>| match m {
            Some(Method::Vanilla) => TOP_VANILLA,
            _ => TOP_NATURAL,
        };
        while let Some(key) = map.next_key_seed(AnyKey)? {
            let which = |k: &TopKey| match k {
                TopKey::Horizon => Some(0),
                TopKey::StateDim => Some(1),
                TopKey::ActionDim => Some(2),
                _ => None,
            };
            match key {
                TopKey::Method => {
                    if method.is_some() {
                        json.tag_error = true;
                        return Err(de::Error::duplicate_field("method"));
                    }
                    let m = map.next_value_seed(MethodSeed).inspect_err(|_| {
                        json.tag_error = true;
                    })?;
                    if let Some((l, key)) = layout {
                        if l != m {
                            return Err(de::Error::unknown_field(key, fields(Some(m))));
                        }
                    }
                    method = Some(m);
                }
                k @ (TopKey::Horizon | TopKey::StateDim | TopKey::ActionDim) => {
                    let i = which(&k).expect("a size");
                    if sizes[i].is_some() {
                        return Err(de::Error::duplicate_field(TOP_NATURAL[i]));
                    }
                    sizes[i] = Some(map.next_value::<usize>()?);
                }
                k @ (TopKey::Steps | TopKey::Components) => {
                    let (m, name) = match k {
                        TopKey::Steps => (Method::Natural, "steps"),
                        _ => (Method::Vanilla, "components"),
                    };
                    if method.is_some_and(|x| x != m) {
                        return Err(de::Error::unknown_field(name, fields(method)));
                    }
                    if layout.is_some() {
                        return Err(de::Error::duplicate_field(name));
                    }
                    layout = Some((m, name));
                    if json.begin(m, sizes).is_err() {
                        json.sizes_late = true;
                        return Err(de::Error::custom(Stop::Unsized));
                    }
                    if m == Method::Natural {
                        json.asm.comps.push(Arrays::default());
                        map.next_value_seed(StepsSeed { json, c: 0 })?;
                    } else {
                        map.next_value_seed(ComponentsSeed { json })?;
                    }
                }
                TopKey::CovScale => {
                    if json.cov_scale.is_some() {
                        return Err(de::Error::duplicate_field("cov_scale"));
                    }
                    json.cov_scale = Some(map.next_value::<Option<f64>>()?);
                }
                TopKey::Other(k) => return Err(de::Error::unknown_field(&k, fields(method))),
            }
        }
        let Some(method) = method else {
            json.tag_error = true;
            return Err(de::Error::missing_field("method"));
        };
        for (i, s) in sizes.iter().enumerate() {
            if s.is_none() {
                return Err(de::Error::missing_field(TOP_NATURAL[i]));
            }
        }
        if layout.is_none() {
            return Err(de::Error::missing_field(match method {
                Method::Natural => "steps",
                Method::Vanilla => "components",
            }));
        }
        let [Some(horizon), Some(n), Some(m)] = sizes else {
            unreachable!("checked above")
        };
        json.end(horizon, n, m);
        Ok(())
    }
}

impl Json<'_, '_> {
    /// The steps begin: the sizes to read them into (the model's, or the file's if they
    /// came first).
    fn begin(
        &mut self,
        method: Method,
        sizes: [Option<usize>; 3],
    ) -> std::result::Result<(), Stop> {
        self.asm.vanilla = method == Method::Vanilla;
        match self.target {
            Target::Model(model) => {
                self.asm.dims = model_dims(model);
            }
            Target::File(check) => {
                let [Some(h), Some(n), Some(m)] = sizes else {
                    return Err(Stop::Unsized);
                };
                if let Err(e) = check(h, n, m) {
                    self.dims_error = Some(e);
                }
                self.asm.dims = Dims {
                    steps: h.saturating_add(1),
                    n,
                    m,
                };
            }
        }
        Ok(())
    }

    /// Whether the checks still run (no error yet).
    fn checking(&self) -> bool {
        self.asm.error.is_none() && self.dims_error.is_none()
    }

    /// The file's sizes, checked against the model's once the file is read.
    fn end(&mut self, horizon: usize, n: usize, m: usize) {
        if let Target::Model(model) = self.target {
            if let Err(e) = against_model(self.asm.path, model, horizon, n, m) {
                self.dims_error = Some(e);
            }
        }
    }
}

/// The `"steps"` of component `c`.
struct StepsSeed<'s, 'a, 't> {
    json: &'s mut Json<'a, 't>,
    c: usize,
}

impl<'de> DeserializeSeed<'de> for StepsSeed<'_, '_, '_> {
    type Value = ();
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<(), D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for StepsSeed<'_, '_, '_> {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a sequence")
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<(), A::Error> {
        let (json, c) = (self.json, self.c);
        let mut t = 0usize;
        while seq
            .next_element_seed(StepSeed {
                json: &mut *json,
                c,
                t,
            })?
            .is_some()
        {
            t += 1;
        }
        let steps = json.asm.dims.steps;
        if t != steps {
            // Checked before the component's steps: replaces an error of its steps.
            let e = json.asm.back(c).step_count(t, steps - 1).unwrap_err();
            match &json.asm.error {
                Some((k, _)) if *k != c => {}
                _ => json.asm.error = Some((c, e)),
            }
        }
        Ok(())
    }
}

/// Step `t` of component `c`.
struct StepSeed<'s, 'a, 't> {
    json: &'s mut Json<'a, 't>,
    c: usize,
    t: usize,
}

impl<'de> DeserializeSeed<'de> for StepSeed<'_, '_, '_> {
    type Value = ();
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<(), D::Error> {
        let name = if self.json.asm.vanilla {
            "VanillaStep"
        } else {
            "NaturalStep"
        };
        let fields = if self.json.asm.vanilla {
            VANILLA_STEP_NAMES
        } else {
            NATURAL_STEP_NAMES
        };
        d.deserialize_struct(name, fields, self)
    }
}

impl<'de> Visitor<'de> for StepSeed<'_, '_, '_> {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.json.asm.vanilla {
            "struct VanillaStep"
        } else {
            "struct NaturalStep"
        })
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> std::result::Result<(), A::Error> {
        let (json, c, t) = (self.json, self.c, self.t);
        let (names, fields): (&'static [&'static str], &[Field]) = if json.asm.vanilla {
            (VANILLA_STEP_NAMES, &VANILLA_STEP)
        } else {
            (NATURAL_STEP_NAMES, &NATURAL_STEP)
        };
        json.step.clear();
        while let Some(k) = map.next_key_seed(Key(names))? {
            let f = fields[k];
            let i = f.index();
            if json.step.seen[i] {
                return Err(de::Error::duplicate_field(names[k]));
            }
            json.step.seen[i] = true;
            let (values, rows) = (&mut json.step.values[i], &mut json.step.rows[i]);
            if f.shape(json.asm.dims).1.is_some() {
                map.next_value_seed(MatrixSeed { values, rows })?;
            } else {
                map.next_value_seed(VectorSeed { values })?;
            }
        }
        for (k, f) in fields.iter().enumerate() {
            if !json.step.seen[f.index()] {
                return Err(de::Error::missing_field(names[k]));
            }
        }
        if json.checking() && t < json.asm.dims.steps {
            if let Err(e) = json.asm.json_step(c, t, &json.step) {
                json.asm.record(c, e);
            }
        }
        Ok(())
    }
}

/// A matrix as rows of numbers (`values` row after row, `rows` their lengths).
struct MatrixSeed<'s> {
    values: &'s mut Vec<f64>,
    rows: &'s mut Vec<usize>,
}

impl<'de> DeserializeSeed<'de> for MatrixSeed<'_> {
    type Value = ();
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<(), D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for MatrixSeed<'_> {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a sequence")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<(), A::Error> {
        loop {
            let before = self.values.len();
            if seq
                .next_element_seed(VectorSeed {
                    values: &mut *self.values,
                })?
                .is_none()
            {
                return Ok(());
            }
            self.rows.push(self.values.len() - before);
        }
    }
}

/// A vector of numbers, appended to `values`.
struct VectorSeed<'s> {
    values: &'s mut Vec<f64>,
}

impl<'de> DeserializeSeed<'de> for VectorSeed<'_> {
    type Value = ();
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<(), D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for VectorSeed<'_> {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a sequence")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<(), A::Error> {
        while let Some(x) = seq.next_element::<f64>()? {
            self.values.push(x);
        }
        Ok(())
    }
}

/// The `"components"` of a vanilla file.
struct ComponentsSeed<'s, 'a, 't> {
    json: &'s mut Json<'a, 't>,
}

impl<'de> DeserializeSeed<'de> for ComponentsSeed<'_, '_, '_> {
    type Value = ();
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<(), D::Error> {
        d.deserialize_seq(self)
    }
}

impl<'de> Visitor<'de> for ComponentsSeed<'_, '_, '_> {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("a sequence")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<(), A::Error> {
        let json = self.json;
        loop {
            let c = json.asm.comps.len();
            json.asm.comps.push(Arrays::default());
            if seq
                .next_element_seed(ComponentSeed {
                    json: &mut *json,
                    c,
                })?
                .is_none()
            {
                json.asm.comps.pop();
                return Ok(());
            }
            if !json.checking() {
                // Nothing of this component is needed any more.
                json.asm.comps[c] = Arrays::default();
            }
        }
    }
}

/// Component `c`.
struct ComponentSeed<'s, 'a, 't> {
    json: &'s mut Json<'a, 't>,
    c: usize,
}

impl<'de> DeserializeSeed<'de> for ComponentSeed<'_, '_, '_> {
    type Value = ();
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<(), D::Error> {
        d.deserialize_struct("VanillaComponentFile", COMPONENT, self)
    }
}

impl<'de> Visitor<'de> for ComponentSeed<'_, '_, '_> {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("struct VanillaComponentFile")
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> std::result::Result<(), A::Error> {
        let (json, c) = (self.json, self.c);
        let (mut ll, mut steps) = (None, false);
        while let Some(k) = map.next_key_seed(Key(COMPONENT))? {
            if k == 0 {
                if ll.is_some() {
                    return Err(de::Error::duplicate_field("log_likelihood"));
                }
                ll = Some(map.next_value::<f64>()?);
            } else {
                if steps {
                    return Err(de::Error::duplicate_field("steps"));
                }
                steps = true;
                map.next_value_seed(StepsSeed {
                    json: &mut *json,
                    c,
                })?;
            }
        }
        let Some(ll) = ll else {
            return Err(de::Error::missing_field("log_likelihood"));
        };
        if !steps {
            return Err(de::Error::missing_field("steps"));
        }
        json.asm.comps[c].log_likelihood = ll;
        if json.checking() {
            if let Err(e) = json.asm.check_log_likelihood(c) {
                json.asm.record(c, e);
            }
        }
        Ok(())
    }
}

/// Skips a UTF-8 byte-order mark at the start of `r` (as [`crate::io::without_bom`]).
fn skip_bom<R: BufRead>(r: &mut R) -> io::Result<()> {
    let buf = r.fill_buf()?;
    if buf.starts_with(b"\xEF\xBB\xBF") {
        r.consume(3);
    }
    Ok(())
}

/// The JSON error of serde's, or the file's read error.
fn json_error(path: &Path, e: serde_json::Error) -> FormatError {
    if e.is_io() {
        return FormatError::Read {
            path: path.to_path_buf(),
            source: e.into(),
        };
    }
    FormatError::Json {
        path: path.to_path_buf(),
        location: Location::File,
        message: e.to_string(),
    }
}

/// A streamed read of the JSON file `open` gives (opened again only after an error, to
/// look at the whole file as the tree reader did).
fn read_json<R: Read>(
    open: &dyn Fn() -> Result<R>,
    path: &Path,
    target: &Target<'_>,
    value: bool,
    context: Context,
) -> Result<Option<ReadPolicy>> {
    let dims = match target {
        Target::Model(model) => model_dims(model),
        Target::File(_) => Dims {
            steps: 0,
            n: 0,
            m: 0,
        },
    };
    let mut json = Json {
        target,
        asm: Assembler::new(path, false, false, dims),
        step: StepNumbers::default(),
        dims_error: None,
        tag_error: false,
        sizes_late: false,
        cov_scale: None,
    };
    let result = {
        let mut r = io::BufReader::with_capacity(1 << 16, open()?);
        skip_bom(&mut r).map_err(read_err(path))?;
        let mut de = serde_json::Deserializer::from_reader(r);
        TopSeed(&mut json)
            .deserialize(&mut de)
            .and_then(|()| de.end())
    };
    if let Err(e) = result {
        if json.sizes_late {
            return Ok(None);
        }
        let mut e = e;
        if e.is_data() && !json.tag_error {
            // The tree reader read the whole top-level value, and its `"method"`, before it
            // looked at the other fields: an error of the syntax anywhere in it, or of the
            // method, comes first.
            let mut r = io::BufReader::with_capacity(1 << 16, open()?);
            skip_bom(&mut r).map_err(read_err(path))?;
            let mut de = serde_json::Deserializer::from_reader(r);
            if let Err(syntax) = TagScan.deserialize(&mut de) {
                e = syntax;
            } else {
                e = without_position(e);
            }
        }
        let error = json_error(path, e);
        if matches!(error, FormatError::Read { .. }) {
            return Err(error);
        }
        let mut r = io::BufReader::with_capacity(1 << 16, open()?);
        skip_bom(&mut r).map_err(read_err(path))?;
        return Err(
            policy_kind::diagnose_reader(r, path, Reader::LinearGaussian, context).unwrap_or(error),
        );
    }
    if let Some(e) = json.dims_error {
        return Err(e);
    }
    if json.asm.vanilla && json.asm.comps.is_empty() {
        return Err(FormatError::invalid(
            path,
            Location::field("components"),
            "a vanilla policy needs at least one component",
        ));
    }
    if let Some((_, e)) = json.asm.error {
        return Err(e);
    }
    let (policy, value) = json.asm.finish(value);
    let policy = super::cov_scale::apply(path, policy, json.cov_scale.flatten())?;
    Ok(Some(ReadPolicy { policy, value }))
}

/// The first phase of the tree reader (serde's internally tagged enum): the whole
/// top-level object read, and its `"method"` (once, a known one).
struct TagScan;

impl<'de> DeserializeSeed<'de> for TagScan {
    type Value = ();
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for TagScan {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("internally tagged enum PolicyFile")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<(), A::Error> {
        seq.next_element_seed(MethodSeed)?
            .ok_or_else(|| de::Error::missing_field("method"))?;
        while seq.next_element_seed(Skip)?.is_some() {}
        Ok(())
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> std::result::Result<(), A::Error> {
        let mut method = false;
        while let Some(key) = map.next_key_seed(AnyKey)? {
            if matches!(key, TopKey::Method) {
                if method {
                    return Err(de::Error::duplicate_field("method"));
                }
                map.next_value_seed(MethodSeed)?;
                method = true;
            } else {
                map.next_value_seed(Skip)?;
            }
        }
        if !method {
            return Err(de::Error::missing_field("method"));
        }
        Ok(())
    }
}

/// Any JSON value read as the tree reader buffered it (numbers parsed, so that one out of
/// range is an error), keeping nothing.
struct Skip;

impl<'de> DeserializeSeed<'de> for Skip {
    type Value = ();
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Skip {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("any value")
    }
    fn visit_bool<E>(self, _: bool) -> std::result::Result<(), E> {
        Ok(())
    }
    fn visit_i64<E>(self, _: i64) -> std::result::Result<(), E> {
        Ok(())
    }
    fn visit_u64<E>(self, _: u64) -> std::result::Result<(), E> {
        Ok(())
    }
    fn visit_f64<E>(self, _: f64) -> std::result::Result<(), E> {
        Ok(())
    }
    fn visit_str<E>(self, _: &str) -> std::result::Result<(), E> {
        Ok(())
    }
    fn visit_unit<E>(self) -> std::result::Result<(), E> {
        Ok(())
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<(), A::Error> {
        while seq.next_element_seed(Skip)?.is_some() {}
        Ok(())
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> std::result::Result<(), A::Error> {
        while map.next_key::<IgnoredAny>()?.is_some() {
            map.next_value_seed(Skip)?;
        }
        Ok(())
    }
}

/// serde's error of a field without the position in the file (the tree reader's errors
/// of the fields had none).
fn without_position(e: serde_json::Error) -> serde_json::Error {
    let text = e.to_string();
    let suffix = format!(" at line {} column {}", e.line(), e.column());
    let text = text.strip_suffix(&suffix).unwrap_or(&text).to_string();
    <serde_json::Error as de::Error>::custom(text)
}

// ---------------------------------------------------------------------------------------
// `.npz`, member by member.
// ---------------------------------------------------------------------------------------

/// A stored member of a zip archive: its name, where its data start and their size.
struct Member {
    name: String,
    start: u64,
    size: u64,
}

/// The largest read of the CRC pass and of the decoding, in bytes.
const CHUNK: usize = 1 << 16;

fn u16_at(b: &[u8], o: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(o..o + 2)?.try_into().ok()?))
}

fn u32_at(b: &[u8], o: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(o..o + 4)?.try_into().ok()?))
}

/// Reads `len` bytes at `offset` of `r`, `None` past its end.
fn read_at<R: Read + Seek>(
    r: &mut R,
    offset: u64,
    len: usize,
    size: u64,
) -> io::Result<Option<Vec<u8>>> {
    if offset.checked_add(len as u64).is_none_or(|e| e > size) {
        return Ok(None);
    }
    r.seek(SeekFrom::Start(offset))?;
    let mut b = vec![0; len];
    r.read_exact(&mut b)?;
    Ok(Some(b))
}

/// The members of a zip archive of stored entries, as [`crate::npz::unzip_stored`] finds
/// them (the same checks, in the same order, with the same messages), their CRC-32s checked
/// by reading each member through a buffer of [`CHUNK`] bytes (nothing of the data kept).
fn members<R: Read + Seek>(r: &mut R) -> io::Result<std::result::Result<Vec<Member>, String>> {
    let bad = || Err("not a valid .npz (zip) file".to_string());
    let size = r.seek(SeekFrom::End(0))?;
    // The end-of-central-directory record: the last signature within 22 + 65 535 bytes of
    // the end.
    let tail_len = size.min(22 + u16::MAX as u64 + 21) as usize;
    let tail_start = size - tail_len as u64;
    let Some(tail) = read_at(r, tail_start, tail_len, size)? else {
        return Ok(bad());
    };
    let last = tail_len.saturating_sub(22);
    let Some(eocd) = (0..=last)
        .rev()
        .take(22 + u16::MAX as usize)
        .find(|&o| u32_at(&tail, o) == Some(0x0605_4b50))
    else {
        return Ok(bad());
    };
    let (Some(count), Some(cd)) = (u16_at(&tail, eocd + 10), u32_at(&tail, eocd + 16)) else {
        return Ok(bad());
    };
    if cd == u32::MAX {
        return Ok(Err("zip64 archives are not supported".into()));
    }
    let mut o = cd as u64;
    let mut out = Vec::with_capacity(count as usize);
    let mut buf = vec![0u8; CHUNK];
    for _ in 0..count {
        let Some(h) = read_at(r, o, 46, size)? else {
            return Ok(bad());
        };
        if u32_at(&h, 0) != Some(0x0201_4b50) {
            return Ok(bad());
        }
        let field16 = |k: usize| u16_at(&h, k).expect("46 bytes") as u64;
        let field32 = |k: usize| u32_at(&h, k).expect("46 bytes");
        let (method, crc, csize, usize_) = (field16(10), field32(16), field32(20), field32(24));
        let (name_len, extra_len, comment_len) = (field16(28), field16(30), field16(32));
        let local = field32(42);
        let Some(name) = read_at(r, o + 46, name_len as usize, size)? else {
            return Ok(bad());
        };
        let name = String::from_utf8_lossy(&name).into_owned();
        if method != 0 || csize != usize_ {
            return Ok(Err(format!(
                "entry '{}' is compressed; only uncompressed .npz files (numpy.savez) are supported",
                crate::npz::shown(&name)
            )));
        }
        if csize == u32::MAX || local == u32::MAX {
            return Ok(Err("zip64 archives are not supported".into()));
        }
        let Some(lh) = read_at(
            r,
            local as u64,
            30.min(size.saturating_sub(local as u64)) as usize,
            size,
        )?
        else {
            return Ok(bad());
        };
        if u32_at(&lh, 0) != Some(0x0403_4b50) {
            return Ok(bad());
        }
        let (Some(ln), Some(le)) = (u16_at(&lh, 26), u16_at(&lh, 28)) else {
            return Ok(bad());
        };
        let start = local as u64 + 30 + ln as u64 + le as u64;
        if start + csize as u64 > size {
            return Ok(bad());
        }
        r.seek(SeekFrom::Start(start))?;
        let mut hasher = crc32fast::Hasher::new();
        let mut left = csize as usize;
        while left > 0 {
            let k = left.min(CHUNK);
            r.read_exact(&mut buf[..k])?;
            hasher.update(&buf[..k]);
            left -= k;
        }
        if hasher.finalize() != crc {
            return Ok(Err(format!(
                "entry '{}' is corrupt (CRC mismatch)",
                crate::npz::shown(&name)
            )));
        }
        out.push(Member {
            name,
            start,
            size: csize as u64,
        });
        o += 46 + name_len + extra_len + comment_len;
    }
    Ok(Ok(out))
}

/// One float64 array of the archive as its header declares it.
struct NpyArray {
    name: &'static str,
    dims: Vec<NpzDim>,
    shape: Vec<usize>,
    /// Where the data start in the archive.
    data: u64,
    big_endian: bool,
    fortran: bool,
}

/// The size a dimension of an array stands for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum NpzDim {
    Comps,
    Steps,
    M,
    N,
}

/// The arrays of a policy archive in the documented order, with the sizes their
/// dimensions stand for, and the field each is (`None`: `log_likelihood`).
fn npz_arrays(vanilla: bool) -> Vec<(&'static str, Vec<NpzDim>, Option<Field>)> {
    use NpzDim::{Comps, Steps, M, N};
    let lead = |rest: &[NpzDim]| -> Vec<NpzDim> {
        let mut d = if vanilla {
            vec![Comps, Steps]
        } else {
            vec![Steps]
        };
        d.extend_from_slice(rest);
        d
    };
    let mut v = vec![
        ("gain", lead(&[M, N]), Some(Gain)),
        ("offset", lead(&[M]), Some(Offset)),
        ("cov", lead(&[M, M]), Some(Cov)),
        ("value_hessian", lead(&[N, N]), Some(ValueHessian)),
        ("value_gradient", lead(&[N]), Some(ValueGradient)),
    ];
    if vanilla {
        v.push(("state_mean", lead(&[N]), Some(StateMean)));
        v.push(("state_cov", lead(&[N, N]), Some(StateCov)));
        v.push(("log_likelihood", vec![Comps], None));
    }
    v
}

/// The archive being read: its members and the file.
struct Archive<'r, 'p, R> {
    r: &'r mut R,
    path: &'p Path,
    members: Vec<Member>,
}

impl<R: Read + Seek> Archive<'_, '_, R> {
    fn err(&self, name: &str, message: impl Into<String>) -> FormatError {
        FormatError::invalid(self.path, Location::field(name), message)
    }

    fn io(&self) -> impl Fn(io::Error) -> FormatError + '_ {
        read_err(self.path)
    }

    /// The first member `name.npy`.
    fn member(&self, name: &str) -> Result<&Member> {
        let file = format!("{name}.npy");
        self.members.iter().find(|m| m.name == file).ok_or_else(|| {
            FormatError::invalid(self.path, Location::File, format!("no array '{name}'"))
        })
    }

    /// The whole of member `name` (the small `meta`).
    fn bytes(&mut self, name: &str) -> Result<Vec<u8>> {
        let m = self.member(name)?;
        let (start, size) = (m.start, m.size as usize);
        self.r
            .seek(SeekFrom::Start(start))
            .map_err(read_err(self.path))?;
        let mut b = vec![0; size];
        self.r.read_exact(&mut b).map_err(read_err(self.path))?;
        Ok(b)
    }

    /// The header of the float64 array `name` of `ndim` dimensions, its declared size
    /// checked against the member's before anything of that size exists.
    fn header(&mut self, name: &'static str, dims: Vec<NpzDim>) -> Result<NpyArray> {
        let m = self.member(name)?;
        let (start, size) = (m.start, m.size);
        let not_f64 = |e: npy::NpyError| format!("not a float64 array: {e}");
        // Magic (6), version (2), the header's length (2 or 4).
        let mut prefix = vec![0u8; size.min(12) as usize];
        self.r
            .seek(SeekFrom::Start(start))
            .map_err(read_err(self.path))?;
        self.r
            .read_exact(&mut prefix)
            .map_err(read_err(self.path))?;
        let header_end = npy::header_end(&prefix).min(size);
        let mut head = vec![0u8; header_end as usize];
        self.r
            .seek(SeekFrom::Start(start))
            .map_err(read_err(self.path))?;
        self.r.read_exact(&mut head).map_err(read_err(self.path))?;
        let h = npy::parse_header(&head).map_err(|e| self.err(name, not_f64(e)))?;
        let big_endian = match h.kind {
            Some((npy::Kind::F64, big)) => big,
            _ => {
                return Err(self.err(
                    name,
                    not_f64(npy::NpyError::Dtype(format!("'{}'", h.descr))),
                ))
            }
        };
        let shape = npy::checked_shape_held(&h, size - h.data_start as u64)
            .map_err(|e| self.err(name, not_f64(e)))?;
        if shape.len() != dims.len() {
            let want = vec!["_"; dims.len()].join(", ");
            return Err(self.err(name, format!("expected shape ({want}), found {shape:?}")));
        }
        Ok(NpyArray {
            name,
            dims,
            shape,
            data: start + h.data_start as u64,
            big_endian,
            fortran: h.fortran_order,
        })
    }
}

/// The sizes most of the arrays' dimensions agree on (a tie goes to the size met first in
/// the documented order), and an error naming the first array, in that order, whose shape
/// is not theirs (as [`super::PolicyArrays::from_npz`]).
fn agreed<R: Read + Seek>(a: &Archive<'_, '_, R>, arrays: &[NpyArray]) -> Result<[usize; 4]> {
    let all = [NpzDim::Comps, NpzDim::Steps, NpzDim::M, NpzDim::N];
    let vote = |want: NpzDim| -> usize {
        let mut counts: Vec<(usize, usize)> = Vec::new();
        for x in arrays {
            for (d, &k) in x.dims.iter().zip(&x.shape) {
                if *d == want {
                    match counts.iter_mut().find(|(v, _)| *v == k) {
                        Some((_, c)) => *c += 1,
                        None => counts.push((k, 1)),
                    }
                }
            }
        }
        counts
            .iter()
            .rev()
            .max_by_key(|(_, c)| *c)
            .map_or(1, |(v, _)| *v)
    };
    let sizes = all.map(vote);
    for x in arrays {
        let want: Vec<usize> = x
            .dims
            .iter()
            .map(|d| sizes[all.iter().position(|a| a == d).expect("a size")])
            .collect();
        if x.shape != want {
            let want: Vec<String> = want.iter().map(usize::to_string).collect();
            return Err(a.err(
                x.name,
                format!("expected shape ({}), found {:?}", want.join(", "), x.shape),
            ));
        }
    }
    Ok(sizes)
}

/// Reads a `.npz` policy for `target`: the checks of
/// [`super::PolicyArrays::from_npz`] on the archive's directory and the arrays' headers
/// (nothing of the data's size allocated before the sizes are checked against the
/// members), then each member decoded straight into the policy's arrays, then the checks
/// of the numbers.
fn read_npz<R: Read + Seek>(
    r: &mut R,
    path: &Path,
    target: &Target<'_>,
    value: bool,
) -> Result<ReadPolicy> {
    let members = members(r)
        .map_err(read_err(path))?
        .map_err(|m| FormatError::invalid(path, Location::File, m))?;
    let mut a = Archive { r, path, members };
    let meta = crate::npz::parse_npy_strings(&a.bytes("meta")?)
        .ok_or_else(|| a.err("meta", "not a one-dimensional array of byte strings"))?;
    let method = match meta.first().map(String::as_str) {
        Some("natural") => Method::Natural,
        Some("vanilla") => Method::Vanilla,
        other => {
            return Err(a.err(
                "meta",
                format!(
                    "expected the method \"natural\" or \"vanilla\", found {:?}",
                    other.unwrap_or("nothing")
                ),
            ))
        }
    };
    match meta.get(1).map(String::as_str) {
        Some(crate::model::KIND_LINEAR_GAUSSIAN) => {}
        other => {
            return Err(a.err(
                "meta",
                format!(
                    "expected the kind \"{}\", found {:?} (a policy of another kind?)",
                    crate::model::KIND_LINEAR_GAUSSIAN,
                    other.unwrap_or("nothing")
                ),
            ))
        }
    }
    let vanilla = method == Method::Vanilla;
    let layout = npz_arrays(vanilla);
    let mut allowed = vec!["meta"];
    allowed.extend(layout.iter().map(|(n, _, _)| *n));
    allowed.push(super::COV_SCALE_FIELD);
    // The member names, as `NpzReader::only` checks them.
    for m in &a.members {
        let known = m
            .name
            .strip_suffix(".npy")
            .is_some_and(|n| allowed.contains(&n));
        if !known {
            let expected: Vec<String> = allowed.iter().map(|x| format!("'{x}'")).collect();
            return Err(FormatError::invalid(
                path,
                Location::File,
                format!(
                    "unknown array '{}' (expected {})",
                    crate::npz::shown(m.name.strip_suffix(".npy").unwrap_or(&m.name)),
                    expected.join(", ")
                ),
            ));
        }
    }
    let mut arrays = Vec::with_capacity(layout.len());
    for (name, dims, _) in &layout {
        arrays.push(a.header(name, dims.clone())?);
    }
    let [comps, steps, m, n] = agreed(&a, &arrays)?;
    if m == 0 || n == 0 {
        return Err(a.err(
            "gain",
            format!(
                "a policy needs action_dim and state_dim of at least 1, found shape {:?}",
                arrays[0].shape
            ),
        ));
    }
    if steps == 0 {
        return Err(a.err("gain", "no steps"));
    }
    if vanilla && comps == 0 {
        return Err(a.err("gain", "a vanilla policy needs at least one component"));
    }
    match target {
        Target::Model(model) => against_model(path, model, steps - 1, n, m)?,
        Target::File(check) => check(steps - 1, n, m)?,
    }
    let comps = if vanilla { comps } else { 1 };
    let dims = Dims { steps, n, m };
    let mut asm = Assembler::new(path, true, vanilla, dims);
    asm.comps = (0..comps).map(|_| Arrays::zeroed(dims, vanilla)).collect();
    let mut buf = vec![0u8; CHUNK];
    for (x, (_, _, field)) in arrays.iter().zip(&layout) {
        decode_into(&mut a, x, *field, &mut asm, &mut buf)?;
    }
    asm.check_all()?;
    let cov_scale = npz_cov_scale(&mut a)?;
    let (policy, value) = asm.finish(value);
    let policy = super::cov_scale::apply(path, policy, cov_scale)?;
    Ok(ReadPolicy { policy, value })
}

/// The archive's optional `cov_scale` (a float64 array of shape `(1,)`), with the
/// messages of [`super::PolicyArrays::from_npz`].
fn npz_cov_scale<R: Read + Seek>(a: &mut Archive<'_, '_, R>) -> Result<Option<f64>> {
    let name = super::COV_SCALE_FIELD;
    let file = format!("{name}.npy");
    if !a.members.iter().any(|m| m.name == file) {
        return Ok(None);
    }
    let bytes = a.bytes(name)?;
    let (shape, data) = npy::read_f64(&bytes, false)
        .map_err(|e| a.err(name, format!("not a float64 array: {e}")))?;
    if shape != [1] {
        return Err(a.err(name, format!("expected shape (1), found {shape:?}")));
    }
    Ok(Some(data[0]))
}

/// Decodes array `x` of the archive into the arrays of `asm` (`field`: the per-step field,
/// `None` for the log-likelihoods), block by block (one step of one component), each block
/// transposed into the column-major order of the library. A Fortran-order array (which
/// `apcd learn` does not write) is read whole and put in C order first.
fn decode_into<R: Read + Seek>(
    a: &mut Archive<'_, '_, R>,
    x: &NpyArray,
    field: Option<Field>,
    asm: &mut Assembler<'_>,
    buf: &mut [u8],
) -> Result<()> {
    let d = asm.dims;
    let count: usize = x.shape.iter().product();
    let (block, rows, cols) = match field {
        Some(f) => {
            let (r, c) = f.shape(d);
            (f.len(d), r, c.unwrap_or(1))
        }
        None => (1, 1, 1),
    };
    a.r.seek(SeekFrom::Start(x.data)).map_err(a.io())?;
    let from = |b: &[u8]| {
        let b: [u8; 8] = b.try_into().expect("8 bytes");
        if x.big_endian {
            f64::from_be_bytes(b)
        } else {
            f64::from_le_bytes(b)
        }
    };
    let mut put = |k: usize, values: &[f64]| match field {
        Some(f) => {
            let (c, t) = (k / d.steps, k % d.steps);
            let out = &mut asm.comps[c].buf(f)[t * block..(t + 1) * block];
            for i in 0..rows {
                for j in 0..cols {
                    out[j * rows + i] = values[i * cols + j];
                }
            }
        }
        None => asm.comps[k].log_likelihood = values[0],
    };
    let blocks = count / block;
    if x.fortran && x.shape.len() >= 2 && count > 0 {
        let mut raw = vec![0u8; count * 8];
        a.r.read_exact(&mut raw).map_err(a.io())?;
        let values: Vec<f64> = raw.chunks_exact(8).map(from).collect();
        drop(raw);
        let values = npy::c_order(&x.shape, values, true);
        for (k, v) in values.chunks_exact(block).enumerate() {
            put(k, v);
        }
        return Ok(());
    }
    let per_read = (buf.len() / (8 * block)).max(1);
    let mut scratch = vec![0.0; block];
    let mut big = Vec::new();
    let buf: &mut [u8] = if per_read * 8 * block > buf.len() {
        big.resize(8 * block, 0);
        &mut big
    } else {
        buf
    };
    let mut k = 0;
    while k < blocks {
        let now = per_read.min(blocks - k);
        let bytes = &mut buf[..now * 8 * block];
        a.r.read_exact(bytes).map_err(read_err(a.path))?;
        for b in bytes.chunks_exact(8 * block) {
            for (s, e) in scratch.iter_mut().zip(b.chunks_exact(8)) {
                *s = from(e);
            }
            put(k, &scratch);
            k += 1;
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// What routes a JSON policy file, streamed.
// ---------------------------------------------------------------------------------------

/// The fields of a JSON policy file that tell which reader it needs, read without keeping
/// the file or a tree of it ([`peek_policy_file`]).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PolicyPeek {
    /// The top-level `"kind"`, if it is a string (`"discrete"` for a discrete policy).
    pub kind: Option<String>,
    /// Whether the file records `"iterations"`, at the top level or in its first
    /// component: a nonlinear model's policy file.
    pub nonlinear: bool,
}

/// [`PolicyPeek`] of the top-level value.
struct PeekTop;

impl<'de> Visitor<'de> for PeekTop {
    type Value = PolicyPeek;
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("any value")
    }
    fn visit_bool<E>(self, _: bool) -> std::result::Result<PolicyPeek, E> {
        Ok(PolicyPeek::default())
    }
    fn visit_i64<E>(self, _: i64) -> std::result::Result<PolicyPeek, E> {
        Ok(PolicyPeek::default())
    }
    fn visit_u64<E>(self, _: u64) -> std::result::Result<PolicyPeek, E> {
        Ok(PolicyPeek::default())
    }
    fn visit_f64<E>(self, _: f64) -> std::result::Result<PolicyPeek, E> {
        Ok(PolicyPeek::default())
    }
    fn visit_str<E>(self, _: &str) -> std::result::Result<PolicyPeek, E> {
        Ok(PolicyPeek::default())
    }
    fn visit_unit<E>(self) -> std::result::Result<PolicyPeek, E> {
        Ok(PolicyPeek::default())
    }
    fn visit_seq<A: SeqAccess<'de>>(self, seq: A) -> std::result::Result<PolicyPeek, A::Error> {
        Skip.visit_seq(seq).map(|()| PolicyPeek::default())
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> std::result::Result<PolicyPeek, A::Error> {
        let (mut kind, mut top_iterations, mut first_iterations) = (None, false, false);
        while let Some(key) = map.next_key::<String>()? {
            // A key given twice counts as its last value, as in a JSON object read whole.
            match key.as_str() {
                "kind" => kind = map.next_value_seed(StringOrSkip)?,
                "iterations" => {
                    map.next_value_seed(Skip)?;
                    top_iterations = true;
                }
                "components" => first_iterations = map.next_value_seed(FirstIterations)?,
                _ => map.next_value_seed(Skip)?,
            }
        }
        Ok(PolicyPeek {
            kind,
            nonlinear: top_iterations || first_iterations,
        })
    }
}

/// A string value, or `None` for any other (read through).
struct StringOrSkip;

impl<'de> DeserializeSeed<'de> for StringOrSkip {
    type Value = Option<String>;
    fn deserialize<D: de::Deserializer<'de>>(
        self,
        d: D,
    ) -> std::result::Result<Self::Value, D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for StringOrSkip {
    type Value = Option<String>;
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("any value")
    }
    fn visit_str<E>(self, v: &str) -> std::result::Result<Self::Value, E> {
        Ok(Some(v.to_string()))
    }
    fn visit_bool<E>(self, _: bool) -> std::result::Result<Self::Value, E> {
        Ok(None)
    }
    fn visit_i64<E>(self, _: i64) -> std::result::Result<Self::Value, E> {
        Ok(None)
    }
    fn visit_u64<E>(self, _: u64) -> std::result::Result<Self::Value, E> {
        Ok(None)
    }
    fn visit_f64<E>(self, _: f64) -> std::result::Result<Self::Value, E> {
        Ok(None)
    }
    fn visit_unit<E>(self) -> std::result::Result<Self::Value, E> {
        Ok(None)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, seq: A) -> std::result::Result<Self::Value, A::Error> {
        Skip.visit_seq(seq).map(|()| None)
    }
    fn visit_map<A: MapAccess<'de>>(self, map: A) -> std::result::Result<Self::Value, A::Error> {
        Skip.visit_map(map).map(|()| None)
    }
}

/// Whether a `"components"` value is an array whose first element is an object with
/// `"iterations"` (read through).
struct FirstIterations;

impl<'de> DeserializeSeed<'de> for FirstIterations {
    type Value = bool;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<bool, D::Error> {
        d.deserialize_any(self)
    }
}

/// Whether an object has `"iterations"` (`false` for any other value; read through).
struct HasIterations;

impl<'de> DeserializeSeed<'de> for HasIterations {
    type Value = bool;
    fn deserialize<D: de::Deserializer<'de>>(self, d: D) -> std::result::Result<bool, D::Error> {
        d.deserialize_any(self)
    }
}

macro_rules! scalars_false {
    () => {
        fn visit_bool<E>(self, _: bool) -> std::result::Result<bool, E> {
            Ok(false)
        }
        fn visit_i64<E>(self, _: i64) -> std::result::Result<bool, E> {
            Ok(false)
        }
        fn visit_u64<E>(self, _: u64) -> std::result::Result<bool, E> {
            Ok(false)
        }
        fn visit_f64<E>(self, _: f64) -> std::result::Result<bool, E> {
            Ok(false)
        }
        fn visit_str<E>(self, _: &str) -> std::result::Result<bool, E> {
            Ok(false)
        }
        fn visit_unit<E>(self) -> std::result::Result<bool, E> {
            Ok(false)
        }
    };
}

impl<'de> Visitor<'de> for FirstIterations {
    type Value = bool;
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("any value")
    }
    scalars_false!();
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> std::result::Result<bool, A::Error> {
        let first = seq.next_element_seed(HasIterations)?.unwrap_or(false);
        while seq.next_element_seed(Skip)?.is_some() {}
        Ok(first)
    }
    fn visit_map<A: MapAccess<'de>>(self, map: A) -> std::result::Result<bool, A::Error> {
        Skip.visit_map(map).map(|()| false)
    }
}

impl<'de> Visitor<'de> for HasIterations {
    type Value = bool;
    fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("any value")
    }
    scalars_false!();
    fn visit_seq<A: SeqAccess<'de>>(self, seq: A) -> std::result::Result<bool, A::Error> {
        Skip.visit_seq(seq).map(|()| false)
    }
    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> std::result::Result<bool, A::Error> {
        let mut has = false;
        while let Some(key) = map.next_key::<String>()? {
            map.next_value_seed(Skip)?;
            has |= key == "iterations";
        }
        Ok(has)
    }
}

/// The fields of the JSON file at `path` that route it to a reader ([`PolicyPeek`]),
/// streamed (a leading byte-order mark skipped); `None` if it is not valid JSON (as a
/// JSON value read whole would be: numbers out of range included) or cannot be read.
pub fn peek_policy_file(path: &Path) -> Option<PolicyPeek> {
    let mut r = BufReader::with_capacity(1 << 16, std::fs::File::open(path).ok()?);
    skip_bom(&mut r).ok()?;
    let mut de = serde_json::Deserializer::from_reader(r);
    let peek = de::Deserializer::deserialize_any(&mut de, PeekTop).ok()?;
    de.end().ok()?;
    Some(peek)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What routes a policy file is what a JSON value read whole says (the reference: the
    /// `serde_json::Value` the Python binding read before).
    #[test]
    fn a_peek_tells_what_the_whole_value_tells() {
        let dir = tempfile::tempdir().unwrap();
        let whole = |text: &str| -> Option<PolicyPeek> {
            let v: serde_json::Value = serde_json::from_str(text).ok()?;
            let iterations = |v: &serde_json::Value| v.get("iterations").is_some();
            Some(PolicyPeek {
                kind: v.get("kind").and_then(|k| k.as_str()).map(str::to_string),
                nonlinear: iterations(&v)
                    || v.get("components")
                        .and_then(|c| c.as_array())
                        .and_then(|c| c.first())
                        .is_some_and(iterations),
            })
        };
        for text in [
            r#"{"method": "natural", "kind": "discrete", "steps": []}"#,
            r#"{"kind": 3, "iterations": null}"#,
            r#"{"components": [{"iterations": 4, "steps": [[1e300]]}, {}], "kind": "x", "kind": "y"}"#,
            r#"{"components": [{}, {"iterations": 4}]}"#,
            r#"{"components": {"iterations": 4}}"#,
            r#"[{"iterations": 4}]"#,
            "\u{feff}{\"horizon\": 1}",
            r#"{"horizon": 1e999}"#,
            r#"{"horizon": 1} x"#,
            r#"{"horizon": "#,
        ] {
            let p = dir.path().join("p.json");
            std::fs::write(&p, text).unwrap();
            let want = whole(text.trim_start_matches('\u{feff}'));
            assert_eq!(peek_policy_file(&p), want, "{text}");
        }
        assert_eq!(peek_policy_file(&dir.path().join("missing.json")), None);
    }
}
