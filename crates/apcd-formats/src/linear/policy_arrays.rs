//! A linear-Gaussian policy file's contents as flat arrays, one per field: what `apcd
//! learn` writes (streamed as JSON, or as a `.npz` archive) without building a tree of
//! small vectors, and what a `.npz` policy file is read into.
//!
//! The `.npz` layout (float64, row-major, `T+1` steps, `N` components):
//!
//! ```text
//! meta            |S16 (2,)        [b"natural" or b"vanilla", b"linear_gaussian"]
//! gain            (T+1, m, n)      natural; vanilla (N, T+1, m, n)
//! offset          (T+1, m)                          (N, T+1, m)
//! cov             (T+1, m, m)                       (N, T+1, m, m)
//! value_hessian   (T+1, n, n)                       (N, T+1, n, n)
//! value_gradient  (T+1, n)                          (N, T+1, n)
//! state_mean                        vanilla only    (N, T+1, n)
//! state_cov                                         (N, T+1, n, n)
//! log_likelihood                                    (N,)
//! ```

use std::io::{self, Write};
use std::path::Path;

use nalgebra::{DMatrixView, DVectorView};

use apcd::linear::{
    LinearGaussianPolicy, Marginals, NaturalSolution, ValueFunctions, VanillaComponent,
    VanillaSolution,
};

use super::cov_scale::COV_SCALE_FIELD;
use super::policy::{
    NaturalPolicyFile, NaturalStep, PolicyFile, VanillaComponentFile, VanillaPolicyFile,
    VanillaStep,
};
use crate::error::{FormatError, Location, Result};
use crate::model::KIND_LINEAR_GAUSSIAN;
use crate::npy;
use crate::npz::{npy_strings, write_npz_atomic, zip_stored, NpzMember, NpzReader};

/// The message for a policy beyond the 4 GiB limit of a zip file without zip64.
const TOO_LARGE: &str = "the policy is too large for a .npz file (4 GiB limit); write JSON instead";

/// Which APCD a policy file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PolicyMethod {
    /// The N-APCD: one linear-Gaussian policy and its value.
    Natural,
    /// The V-APCD: one component per demonstration.
    Vanilla,
}

impl PolicyMethod {
    /// `"natural"` or `"vanilla"`.
    pub fn name(self) -> &'static str {
        match self {
            PolicyMethod::Natural => "natural",
            PolicyMethod::Vanilla => "vanilla",
        }
    }
}

/// A linear-Gaussian policy file as flat row-major arrays. For a natural policy
/// `components == 1` and the arrays of the vanilla marginals and log-likelihoods are
/// empty. As a `.npz` archive (float64, row-major, `T+1` steps, `N` components):
///
/// ```text
/// meta            |S16 (2,)        [b"natural" or b"vanilla", b"linear_gaussian"]
/// gain            (T+1, m, n)      natural; vanilla (N, T+1, m, n)
/// offset          (T+1, m)                          (N, T+1, m)
/// cov             (T+1, m, m)                       (N, T+1, m, m)
/// value_hessian   (T+1, n, n)                       (N, T+1, n, n)
/// value_gradient  (T+1, n)                          (N, T+1, n)
/// state_mean                        vanilla only    (N, T+1, n)
/// state_cov                                         (N, T+1, n, n)
/// log_likelihood                                    (N,)
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyArrays {
    /// Natural or vanilla.
    pub method: PolicyMethod,
    /// `T`.
    pub horizon: usize,
    /// `n`.
    pub state_dim: usize,
    /// `m`.
    pub action_dim: usize,
    /// `N` (1 for a natural policy).
    pub components: usize,
    /// `K*_t`, `(N,) T+1, m, n`.
    pub gain: Vec<f64>,
    /// `k*_t`, `(N,) T+1, m`.
    pub offset: Vec<f64>,
    /// `Σ*_t`, `(N,) T+1, m, m`.
    pub cov: Vec<f64>,
    /// `μ_t` of the smoothing marginals, `N, T+1, n` (vanilla).
    pub state_mean: Vec<f64>,
    /// `C_t`, `N, T+1, n, n` (vanilla).
    pub state_cov: Vec<f64>,
    /// `V2`, `(N,) T+1, n, n`.
    pub value_hessian: Vec<f64>,
    /// `V1`, `(N,) T+1, n`.
    pub value_gradient: Vec<f64>,
    /// `log p(Z^n)`, `N` (vanilla).
    pub log_likelihood: Vec<f64>,
    /// The factor a reader applies to every `Σ*_t` (docs/derivation.md §8.6); `None`
    /// (not written) for an uncalibrated policy. In `.npz` the array `cov_scale`, `(1,)`.
    pub cov_scale: Option<f64>,
}

/// Writes a matrix row by row into `out` (of `rows · cols` entries), refusing non-finite
/// numbers.
fn put_matrix(
    out: &mut [f64],
    a: DMatrixView<'_, f64>,
    fail: impl Fn() -> FormatError,
) -> Result<()> {
    let cols = a.ncols();
    for (r, row) in out.chunks_exact_mut(cols).enumerate() {
        for (c, o) in row.iter_mut().enumerate() {
            let x = a[(r, c)];
            if !x.is_finite() {
                return Err(fail());
            }
            *o = x;
        }
    }
    Ok(())
}

/// Writes a vector into `out` (of its length), refusing non-finite numbers.
fn put_vector(
    out: &mut [f64],
    v: DVectorView<'_, f64>,
    fail: impl Fn() -> FormatError,
) -> Result<()> {
    if !v.iter().all(|x| x.is_finite()) {
        return Err(fail());
    }
    out.copy_from_slice(v.as_slice());
    Ok(())
}

fn non_finite(field: &'static str, component: Option<usize>, step: usize) -> FormatError {
    FormatError::NonFinitePolicy {
        field,
        component,
        step,
    }
}

/// One component's share of a [`PolicyArrays`]: its part of every array, filled by
/// [`ComponentSlots::fill`] (natural: [`ComponentSlots::fill_natural`]). The slots of
/// different components are disjoint, so components can be filled on different threads
/// ([`PolicyArrays::component_slots`]).
#[derive(Debug)]
pub struct ComponentSlots<'a> {
    /// The component's index (`None` for a natural policy), for messages.
    index: Option<usize>,
    steps: usize,
    gain: &'a mut [f64],
    offset: &'a mut [f64],
    cov: &'a mut [f64],
    value_hessian: &'a mut [f64],
    value_gradient: &'a mut [f64],
    /// Empty for a natural policy.
    state_mean: &'a mut [f64],
    /// Empty for a natural policy.
    state_cov: &'a mut [f64],
    /// `None` for a natural policy.
    log_likelihood: Option<&'a mut f64>,
}

impl ComponentSlots<'_> {
    /// Writes a policy, its value functions and (vanilla) the smoothing marginals, row-major,
    /// step by step; per step the fields in the order of the file (gain, offset, cov,
    /// state_mean, state_cov, value_hessian, value_gradient), so the first non-finite
    /// number met is the one named.
    fn put(
        &mut self,
        p: &LinearGaussianPolicy,
        val: &ValueFunctions,
        marginals: Option<&Marginals>,
    ) -> Result<()> {
        let steps = self.steps;
        let (m, n) = (p.action_dim(), p.state_dim());
        assert_eq!(
            p.horizon() + 1,
            steps,
            "the policy's horizon differs from the arrays'"
        );
        assert_eq!(
            self.gain.len(),
            steps * m * n,
            "the policy's dimensions differ from the arrays'"
        );
        let index = self.index;
        for t in 0..steps {
            let f = |field| move || non_finite(field, index, t);
            let (mn, mm, nn) = (m * n, m * m, n * n);
            put_matrix(&mut self.gain[t * mn..(t + 1) * mn], p.gain(t), f("gain"))?;
            put_vector(
                &mut self.offset[t * m..(t + 1) * m],
                p.offset(t),
                f("offset"),
            )?;
            put_matrix(&mut self.cov[t * mm..(t + 1) * mm], p.cov(t), f("cov"))?;
            if let Some(g) = marginals {
                let mean = &mut self.state_mean[t * n..(t + 1) * n];
                put_vector(mean, g.mean(t), f("state_mean"))?;
                let cov = &mut self.state_cov[t * nn..(t + 1) * nn];
                put_matrix(cov, g.cov(t), f("state_cov"))?;
            }
            let hessian = &mut self.value_hessian[t * nn..(t + 1) * nn];
            put_matrix(hessian, val.hessian(t), f("value_hessian"))?;
            let gradient = &mut self.value_gradient[t * n..(t + 1) * n];
            put_vector(gradient, val.gradient(t), f("value_gradient"))?;
        }
        Ok(())
    }

    /// Writes an N-APCD solution into the slots of a natural [`PolicyArrays`].
    ///
    /// # Errors
    /// [`FormatError::NonFinitePolicy`] naming the field and step of a NaN or infinity.
    ///
    /// # Panics
    /// If the solution's horizon or dimensions differ from the arrays'.
    pub fn fill_natural(&mut self, sol: &NaturalSolution) -> Result<()> {
        self.put(&sol.policy, &sol.value, None)
    }

    /// Writes one V-APCD component (policy, smoothing marginals, value, `log p(Z^n)`) into
    /// its slots of a vanilla [`PolicyArrays`].
    ///
    /// # Errors
    /// [`FormatError::NonFinitePolicy`] naming the field, step and component of a NaN or
    /// infinity.
    ///
    /// # Panics
    /// If the component's horizon or dimensions differ from the arrays', or the slots are
    /// a natural policy's.
    pub fn fill(&mut self, comp: &VanillaComponent) -> Result<()> {
        let ll = self
            .log_likelihood
            .take()
            .expect("the slots of a vanilla policy");
        self.put(&comp.policy, &comp.value, Some(&comp.marginals))?;
        if !comp.log_likelihood.is_finite() {
            return Err(non_finite("log_likelihood", self.index, 0));
        }
        *ll = comp.log_likelihood;
        Ok(())
    }
}

/// The sizes of a policy's arrays: `N` (1 for a natural policy), `T + 1`, `m`, `n`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Sizes {
    comps: usize,
    steps: usize,
    m: usize,
    n: usize,
}

/// One of the sizes of [`Sizes`], as a dimension of an array names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Dim {
    /// `N`, the components (vanilla).
    Comps,
    /// `T + 1`, the steps.
    Steps,
    /// `m`, the action dimension.
    M,
    /// `n`, the state dimension.
    N,
}

/// One array of a `.npz` policy as read: its name, the size each dimension stands for,
/// its shape and its data.
struct ReadArray {
    name: &'static str,
    dims: Vec<Dim>,
    shape: Vec<usize>,
    data: Vec<f64>,
}

/// The arrays of a `.npz` policy in the documented order (gain, offset, cov,
/// value_hessian, value_gradient; vanilla: state_mean, state_cov, log_likelihood).
struct ReadArrays {
    arrays: Vec<ReadArray>,
}

/// The arrays of a `.npz` policy, in the documented order, each with the sizes its
/// dimensions stand for (`vanilla`: a leading component axis, and the marginals and
/// log-likelihoods).
fn array_dims(vanilla: bool) -> Vec<(&'static str, Vec<Dim>)> {
    use Dim::{Comps, Steps, M, N};
    let lead = |rest: &[Dim]| -> Vec<Dim> {
        let mut d = if vanilla {
            vec![Comps, Steps]
        } else {
            vec![Steps]
        };
        d.extend_from_slice(rest);
        d
    };
    let mut v = vec![
        ("gain", lead(&[M, N])),
        ("offset", lead(&[M])),
        ("cov", lead(&[M, M])),
        ("value_hessian", lead(&[N, N])),
        ("value_gradient", lead(&[N])),
    ];
    if vanilla {
        v.push(("state_mean", lead(&[N])));
        v.push(("state_cov", lead(&[N, N])));
        v.push(("log_likelihood", vec![Comps]));
    }
    v
}

/// Reads every float64 array of the policy with its number of dimensions checked (the
/// first array in the documented order that is not float64 or has another number of
/// dimensions is named).
fn read_sizes(r: &NpzReader<'_>, vanilla: bool) -> Result<ReadArrays> {
    let mut arrays = Vec::new();
    for (name, dims) in array_dims(vanilla) {
        let (shape, data) = r.f64(name, &vec![None; dims.len()])?;
        arrays.push(ReadArray {
            name,
            dims,
            shape,
            data,
        });
    }
    Ok(ReadArrays { arrays })
}

impl ReadArrays {
    /// The sizes most of the arrays' dimensions agree on (a tie goes to the size met
    /// first in the documented order), and an error naming the first array, in that
    /// order, whose shape is not theirs.
    fn agreed(&self, r: &NpzReader<'_>) -> Result<Sizes> {
        let vote = |want: Dim| -> usize {
            let mut counts: Vec<(usize, usize)> = Vec::new();
            for a in &self.arrays {
                for (d, &k) in a.dims.iter().zip(&a.shape) {
                    if *d == want {
                        match counts.iter_mut().find(|(v, _)| *v == k) {
                            Some((_, c)) => *c += 1,
                            None => counts.push((k, 1)),
                        }
                    }
                }
            }
            // The first of the most frequent: `max_by_key` keeps the last maximum.
            counts
                .iter()
                .rev()
                .max_by_key(|(_, c)| *c)
                .map_or(1, |(v, _)| *v)
        };
        let sizes = Sizes {
            comps: vote(Dim::Comps),
            steps: vote(Dim::Steps),
            m: vote(Dim::M),
            n: vote(Dim::N),
        };
        let size = |d: &Dim| match d {
            Dim::Comps => sizes.comps,
            Dim::Steps => sizes.steps,
            Dim::M => sizes.m,
            Dim::N => sizes.n,
        };
        for a in &self.arrays {
            let want: Vec<usize> = a.dims.iter().map(size).collect();
            if a.shape != want {
                let want: Vec<String> = want.iter().map(usize::to_string).collect();
                return Err(r.err(
                    a.name,
                    format!("expected shape ({}), found {:?}", want.join(", "), a.shape),
                ));
            }
        }
        Ok(sizes)
    }
}

impl PolicyArrays {
    /// Arrays of the given sizes, zero-filled, to be filled through
    /// [`PolicyArrays::component_slots`] (`components` is 1 for a natural policy).
    pub fn zeroed(
        method: PolicyMethod,
        horizon: usize,
        state_dim: usize,
        action_dim: usize,
        components: usize,
    ) -> Self {
        let (n, m) = (state_dim, action_dim);
        let s = components * (horizon + 1);
        let vanilla = method == PolicyMethod::Vanilla;
        Self {
            method,
            horizon,
            state_dim,
            action_dim,
            components,
            gain: vec![0.0; s * m * n],
            offset: vec![0.0; s * m],
            cov: vec![0.0; s * m * m],
            state_mean: vec![0.0; if vanilla { s * n } else { 0 }],
            state_cov: vec![0.0; if vanilla { s * n * n } else { 0 }],
            value_hessian: vec![0.0; s * n * n],
            value_gradient: vec![0.0; s * n],
            log_likelihood: vec![0.0; if vanilla { components } else { 0 }],
            cov_scale: None,
        }
    }

    /// Every component's share of the arrays, in order (one for a natural policy).
    pub fn component_slots(&mut self) -> Vec<ComponentSlots<'_>> {
        let (steps, n, m, k) = (
            self.horizon + 1,
            self.state_dim,
            self.action_dim,
            self.components,
        );
        let vanilla = self.method == PolicyMethod::Vanilla;
        // `chunks_mut` of an empty slice yields nothing: the natural policy's (empty)
        // marginal arrays give every slot an empty slice instead.
        fn chunks(v: &mut [f64], len: usize, k: usize) -> Vec<&mut [f64]> {
            if v.is_empty() {
                (0..k).map(|_| <&mut [f64]>::default()).collect()
            } else {
                v.chunks_mut(len).collect()
            }
        }
        let mut gain = chunks(&mut self.gain, steps * m * n, k).into_iter();
        let mut offset = chunks(&mut self.offset, steps * m, k).into_iter();
        let mut cov = chunks(&mut self.cov, steps * m * m, k).into_iter();
        let mut value_hessian = chunks(&mut self.value_hessian, steps * n * n, k).into_iter();
        let mut value_gradient = chunks(&mut self.value_gradient, steps * n, k).into_iter();
        let mut state_mean = chunks(&mut self.state_mean, steps * n, k).into_iter();
        let mut state_cov = chunks(&mut self.state_cov, steps * n * n, k).into_iter();
        let mut log_likelihood = self.log_likelihood.iter_mut();
        (0..k)
            .map(|i| ComponentSlots {
                index: vanilla.then_some(i),
                steps,
                gain: gain.next().expect("one chunk per component"),
                offset: offset.next().expect("one chunk per component"),
                cov: cov.next().expect("one chunk per component"),
                value_hessian: value_hessian.next().expect("one chunk per component"),
                value_gradient: value_gradient.next().expect("one chunk per component"),
                state_mean: state_mean.next().expect("one chunk per component"),
                state_cov: state_cov.next().expect("one chunk per component"),
                log_likelihood: log_likelihood.next(),
            })
            .collect()
    }

    /// The arrays of an N-APCD solution.
    ///
    /// # Errors
    /// [`FormatError::NonFinitePolicy`] naming the field and step of a NaN or infinity.
    pub fn natural(sol: &NaturalSolution) -> Result<Self> {
        let p = &sol.policy;
        let mut a = Self::zeroed(
            PolicyMethod::Natural,
            p.horizon(),
            p.state_dim(),
            p.action_dim(),
            1,
        );
        a.component_slots()[0].fill_natural(sol)?;
        Ok(a)
    }

    /// The arrays of a V-APCD solution: per component the policy, the smoothing marginals,
    /// the value and `log p(Z^n)`.
    ///
    /// # Errors
    /// [`FormatError::NonFinitePolicy`] naming the field, step and component of a NaN or
    /// infinity.
    pub fn vanilla(sol: &VanillaSolution) -> Result<Self> {
        let comps = sol.components();
        let first = &comps[0].policy;
        let mut a = Self::zeroed(
            PolicyMethod::Vanilla,
            first.horizon(),
            first.state_dim(),
            first.action_dim(),
            comps.len(),
        );
        for (slots, comp) in a.component_slots().iter_mut().zip(comps) {
            slots.fill(comp)?;
        }
        Ok(a)
    }

    /// The arrays, each with its name and shape, in the order they are written.
    fn named(&self) -> Vec<(&'static str, Vec<usize>, &[f64])> {
        let (s, n, m) = (self.horizon + 1, self.state_dim, self.action_dim);
        let lead = |rest: &[usize]| -> Vec<usize> {
            let mut shape = match self.method {
                PolicyMethod::Natural => vec![s],
                PolicyMethod::Vanilla => vec![self.components, s],
            };
            shape.extend_from_slice(rest);
            shape
        };
        let mut v = vec![
            ("gain", lead(&[m, n]), &self.gain[..]),
            ("offset", lead(&[m]), &self.offset[..]),
            ("cov", lead(&[m, m]), &self.cov[..]),
            ("value_hessian", lead(&[n, n]), &self.value_hessian[..]),
            ("value_gradient", lead(&[n]), &self.value_gradient[..]),
        ];
        if self.method == PolicyMethod::Vanilla {
            v.push(("state_mean", lead(&[n]), &self.state_mean[..]));
            v.push(("state_cov", lead(&[n, n]), &self.state_cov[..]));
            v.push((
                "log_likelihood",
                vec![self.components],
                &self.log_likelihood[..],
            ));
        }
        v
    }

    /// The `.npz` archive (see [`PolicyArrays`] for its layout).
    ///
    /// # Errors
    /// [`FormatError::Invalid`] naming `path` beyond the 4 GiB limit of a zip file.
    pub fn to_npz(&self, path: &Path) -> Result<Vec<u8>> {
        let mut entries = vec![(
            "meta.npy".to_string(),
            npy_strings(&[self.method.name(), KIND_LINEAR_GAUSSIAN]),
        )];
        for (name, shape, data) in self.named() {
            entries.push((format!("{name}.npy"), npy::encode(&shape, data)));
        }
        if let Some(c) = self.cov_scale {
            entries.push((
                format!("{COV_SCALE_FIELD}.npy"),
                npy::encode(&[1], &[c][..]),
            ));
        }
        zip_stored(&entries).ok_or_else(|| FormatError::invalid(path, Location::File, TOO_LARGE))
    }

    /// Writes the `.npz` archive of [`PolicyArrays::to_npz`] to `path` atomically,
    /// streaming every array from its field into the file (no copy of the archive in
    /// memory): the same bytes.
    ///
    /// # Errors
    /// As [`PolicyArrays::to_npz`]; [`FormatError::Write`].
    pub fn write_npz(&self, path: &Path) -> Result<()> {
        let mut members = vec![(
            "meta.npy".to_string(),
            NpzMember::Bytes(npy_strings(&[self.method.name(), KIND_LINEAR_GAUSSIAN])),
        )];
        for (name, shape, data) in self.named() {
            members.push((format!("{name}.npy"), NpzMember::F64(shape, data)));
        }
        let scale = self.cov_scale.map(|c| [c]);
        if let Some(c) = &scale {
            members.push((
                format!("{COV_SCALE_FIELD}.npy"),
                NpzMember::F64(vec![1], &c[..]),
            ));
        }
        write_npz_atomic(path, &members, TOO_LARGE)
    }

    /// Reads the arrays of a `.npz` policy file (`path` is only used in messages).
    ///
    /// # Errors
    /// [`FormatError::Invalid`], one line naming the file and the array: not an
    /// uncompressed zip archive, a missing or malformed `meta`, a method or kind other
    /// than a linear-Gaussian `natural` or `vanilla`, a missing array, an array that is
    /// not one of the method's (unknown members are refused, as unknown JSON fields are),
    /// one that is not float64, shapes that disagree, no steps, no components, or an
    /// `action_dim` or `state_dim` of 0. The sizes (`N`, `T+1`, `m`, `n`)
    /// are those most of the arrays' dimensions have (a tie goes to the size met first);
    /// the array named is the first, in the order gain, offset, cov, value_hessian,
    /// value_gradient, state_mean, state_cov, log_likelihood, that is not of those sizes.
    /// The numbers are checked (finite, covariances definite) when the policy is
    /// converted for a model ([`PolicyFile::to_policy`]), as those of a JSON file.
    pub fn from_npz(bytes: &[u8], path: &Path) -> Result<Self> {
        let r = NpzReader::new(bytes, path)?;
        let meta = r.strings("meta")?;
        let method = match meta.first().map(String::as_str) {
            Some("natural") => PolicyMethod::Natural,
            Some("vanilla") => PolicyMethod::Vanilla,
            other => {
                return Err(r.err(
                    "meta",
                    format!(
                        "expected the method \"natural\" or \"vanilla\", found {:?}",
                        other.unwrap_or("nothing")
                    ),
                ))
            }
        };
        match meta.get(1).map(String::as_str) {
            Some(KIND_LINEAR_GAUSSIAN) => {}
            other => {
                return Err(r.err(
                    "meta",
                    format!(
                        "expected the kind \"{KIND_LINEAR_GAUSSIAN}\", found {:?} (a policy of another kind?)",
                        other.unwrap_or("nothing")
                    ),
                ))
            }
        }
        let vanilla = method == PolicyMethod::Vanilla;
        let mut members = vec![
            "meta",
            "gain",
            "offset",
            "cov",
            "value_hessian",
            "value_gradient",
        ];
        if vanilla {
            members.extend(["state_mean", "state_cov", "log_likelihood"]);
        }
        members.push(COV_SCALE_FIELD);
        r.only(&members)?;
        let cov_scale = match r.f64(COV_SCALE_FIELD, &[Some(1)]) {
            Ok((_, v)) => Some(super::cov_scale::checked(path, v[0])?),
            Err(_) if !r.has(COV_SCALE_FIELD) => None,
            Err(e) => return Err(e),
        };
        let sizes = read_sizes(&r, vanilla)?;
        let Sizes { comps, steps, m, n } = sizes.agreed(&r)?;
        if m == 0 || n == 0 {
            // The library has no policies of no actions or no states; and with empty arrays
            // the number of steps would be bounded by nothing (to_file makes one per step).
            return Err(r.err(
                "gain",
                format!(
                    "a policy needs action_dim and state_dim of at least 1, found shape {:?}",
                    sizes.arrays[0].shape
                ),
            ));
        }
        if steps == 0 {
            return Err(r.err("gain", "no steps"));
        }
        if vanilla && comps == 0 {
            return Err(r.err("gain", "a vanilla policy needs at least one component"));
        }
        let mut arrays = sizes.arrays.into_iter().map(|a| a.data);
        let mut next = || arrays.next().expect("one array per member");
        let mut a = Self {
            method,
            horizon: steps - 1,
            state_dim: n,
            action_dim: m,
            components: comps,
            gain: next(),
            offset: next(),
            cov: next(),
            state_mean: Vec::new(),
            state_cov: Vec::new(),
            value_hessian: next(),
            value_gradient: next(),
            log_likelihood: Vec::new(),
            cov_scale,
        };
        if vanilla {
            a.state_mean = next();
            a.state_cov = next();
            a.log_likelihood = next();
        }
        Ok(a)
    }

    /// The arrays as a [`PolicyFile`] (the layout of a JSON policy file).
    pub fn to_file(&self) -> PolicyFile {
        let (n, m) = (self.state_dim, self.action_dim);
        let steps = self.horizon + 1;
        let rows = |d: &[f64], k: usize, r: usize, c: usize| -> Vec<Vec<f64>> {
            d[k * r * c..(k + 1) * r * c]
                .chunks(c.max(1))
                .take(r)
                .map(<[f64]>::to_vec)
                .collect()
        };
        let vec = |d: &[f64], k: usize, len: usize| d[k * len..(k + 1) * len].to_vec();
        match self.method {
            PolicyMethod::Natural => PolicyFile::Natural(NaturalPolicyFile {
                horizon: self.horizon,
                state_dim: n,
                action_dim: m,
                cov_scale: self.cov_scale,
                steps: (0..steps)
                    .map(|t| NaturalStep {
                        gain: rows(&self.gain, t, m, n),
                        offset: vec(&self.offset, t, m),
                        cov: rows(&self.cov, t, m, m),
                        value_hessian: rows(&self.value_hessian, t, n, n),
                        value_gradient: vec(&self.value_gradient, t, n),
                    })
                    .collect(),
            }),
            PolicyMethod::Vanilla => PolicyFile::Vanilla(VanillaPolicyFile {
                horizon: self.horizon,
                state_dim: n,
                action_dim: m,
                cov_scale: self.cov_scale,
                components: (0..self.components)
                    .map(|c| VanillaComponentFile {
                        log_likelihood: self.log_likelihood[c],
                        steps: (0..steps)
                            .map(|t| {
                                let k = c * steps + t;
                                VanillaStep {
                                    gain: rows(&self.gain, k, m, n),
                                    offset: vec(&self.offset, k, m),
                                    cov: rows(&self.cov, k, m, m),
                                    state_mean: vec(&self.state_mean, k, n),
                                    state_cov: rows(&self.state_cov, k, n, n),
                                    value_hessian: rows(&self.value_hessian, k, n, n),
                                    value_gradient: vec(&self.value_gradient, k, n),
                                }
                            })
                            .collect(),
                    })
                    .collect(),
            }),
        }
    }

    /// Streams the policy as compact JSON on one line, ending with a newline: exactly the
    /// bytes of [`PolicyFile::to_json`] of the same policy (numbers as the shortest
    /// decimals that read back exactly).
    ///
    /// # Errors
    /// Those of `w`.
    pub fn write_json(&self, w: &mut dyn Write) -> io::Result<()> {
        let mut j = JsonOut::new(w);
        let (n, m) = (self.state_dim, self.action_dim);
        j.raw(&format!(
            "{{\"method\":\"{}\",\"horizon\":{},\"state_dim\":{n},\"action_dim\":{m},",
            self.method.name(),
            self.horizon
        ))?;
        if let Some(c) = self.cov_scale {
            j.raw(&format!("\"{COV_SCALE_FIELD}\":"))?;
            j.number(c)?;
            j.raw(",")?;
        }
        let steps = self.horizon + 1;
        match self.method {
            PolicyMethod::Natural => {
                j.raw("\"steps\":[")?;
                for t in 0..steps {
                    if t > 0 {
                        j.raw(",")?;
                    }
                    j.raw("{\"gain\":")?;
                    j.matrix(&self.gain, t, m, n)?;
                    j.raw(",\"offset\":")?;
                    j.vector(&self.offset, t, m)?;
                    j.raw(",\"cov\":")?;
                    j.matrix(&self.cov, t, m, m)?;
                    j.raw(",\"value_hessian\":")?;
                    j.matrix(&self.value_hessian, t, n, n)?;
                    j.raw(",\"value_gradient\":")?;
                    j.vector(&self.value_gradient, t, n)?;
                    j.raw("}")?;
                }
            }
            PolicyMethod::Vanilla => {
                j.raw("\"components\":[")?;
                for c in 0..self.components {
                    if c > 0 {
                        j.raw(",")?;
                    }
                    j.raw("{\"log_likelihood\":")?;
                    j.number(self.log_likelihood[c])?;
                    j.raw(",\"steps\":[")?;
                    for t in 0..steps {
                        let k = c * steps + t;
                        if t > 0 {
                            j.raw(",")?;
                        }
                        j.raw("{\"gain\":")?;
                        j.matrix(&self.gain, k, m, n)?;
                        j.raw(",\"offset\":")?;
                        j.vector(&self.offset, k, m)?;
                        j.raw(",\"cov\":")?;
                        j.matrix(&self.cov, k, m, m)?;
                        j.raw(",\"state_mean\":")?;
                        j.vector(&self.state_mean, k, n)?;
                        j.raw(",\"state_cov\":")?;
                        j.matrix(&self.state_cov, k, n, n)?;
                        j.raw(",\"value_hessian\":")?;
                        j.matrix(&self.value_hessian, k, n, n)?;
                        j.raw(",\"value_gradient\":")?;
                        j.vector(&self.value_gradient, k, n)?;
                        j.raw("}")?;
                    }
                    j.raw("]}")?;
                }
            }
        }
        j.raw("]}\n")
    }

    /// The JSON of [`PolicyArrays::write_json`] as a string.
    pub fn to_json(&self) -> String {
        let mut out = Vec::new();
        self.write_json(&mut out)
            .expect("writing to memory does not fail");
        String::from_utf8(out).expect("JSON is UTF-8")
    }
}

/// A compact JSON writer for numbers, vectors and matrices (rows) of a flat array.
pub(crate) struct JsonOut<'w> {
    w: &'w mut dyn Write,
    buf: ryu::Buffer,
}

impl<'w> JsonOut<'w> {
    pub fn new(w: &'w mut dyn Write) -> Self {
        Self {
            w,
            buf: ryu::Buffer::new(),
        }
    }

    pub fn raw(&mut self, s: &str) -> io::Result<()> {
        self.w.write_all(s.as_bytes())
    }

    /// A finite number as serde_json writes it (the shortest decimal that reads back
    /// exactly, with `.0` for an integer), `null` otherwise.
    pub fn number(&mut self, x: f64) -> io::Result<()> {
        if x.is_finite() {
            self.w.write_all(self.buf.format_finite(x).as_bytes())
        } else {
            self.w.write_all(b"null")
        }
    }

    /// `[d[k·len], …, d[k·len + len − 1]]`.
    pub fn vector(&mut self, d: &[f64], k: usize, len: usize) -> io::Result<()> {
        self.w.write_all(b"[")?;
        for (i, &x) in d[k * len..(k + 1) * len].iter().enumerate() {
            if i > 0 {
                self.w.write_all(b",")?;
            }
            self.number(x)?;
        }
        self.w.write_all(b"]")
    }

    /// Matrix `k` of `r × c` matrices stored row-major one after the other, as rows.
    pub fn matrix(&mut self, d: &[f64], k: usize, r: usize, c: usize) -> io::Result<()> {
        self.w.write_all(b"[")?;
        for i in 0..r {
            if i > 0 {
                self.w.write_all(b",")?;
            }
            self.vector(d, k * r + i, c)?;
        }
        self.w.write_all(b"]")
    }
}
