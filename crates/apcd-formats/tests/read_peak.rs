//! Issue 23 item 7: reading a policy costs at most 1.5 times its arrays.
//!
//! The peak of the bytes allocated while `read_policy_for` reads a policy of T = 2000
//! steps (the point-mass sizes, n = 4, m = 2, three demonstrations) of each method and
//! format, counted by a global allocator (this binary holds this one test, so nothing
//! else allocates meanwhile), against the bytes of the policy's arrays: the float64
//! numbers of the file (`gain`, `offset`, `cov`, `value_hessian`, `value_gradient` and,
//! vanilla, `state_mean`, `state_cov`, `log_likelihood`: the data of its `.npz` members).
//!
//! The bound is 1.5 × the arrays + [`FIXED`]: the reader's buffers of fixed size (a
//! 64 KiB read buffer of the file, and for `.npz` a 64 KiB block buffer and the archive's
//! directory; for JSON one step's numbers and serde's scratch) do not grow with the policy.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use apcd::linear::{
    natural, vanilla, Emission, InitialState, LinearGaussianModel, LinearGaussianParams, Prior,
    Transition,
};
use apcd::{Demonstrations, Steps};
use apcd_formats::linear::{read_policy, read_policy_for, write_policy, PolicyArrays};
use nalgebra::{dmatrix, DMatrix, DVector};

/// Counts the bytes allocated now and their peak.
struct Counting;

static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

fn add(n: usize) {
    let now = CURRENT.fetch_add(n, Ordering::SeqCst) + n;
    PEAK.fetch_max(now, Ordering::SeqCst);
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            add(layout.size());
        }
        p
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            add(layout.size());
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        CURRENT.fetch_sub(layout.size(), Ordering::SeqCst);
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            // Counted as the new block allocated before the old one is freed (the worst
            // case of a copying realloc).
            add(new_size);
            CURRENT.fetch_sub(layout.size(), Ordering::SeqCst);
        }
        p
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// The bytes `f` allocates at its peak above what was allocated before it, and its result
/// (dropped after the count).
fn peak_of<T>(f: impl FnOnce() -> T) -> (usize, T) {
    let base = CURRENT.load(Ordering::SeqCst);
    PEAK.store(base, Ordering::SeqCst);
    let out = f();
    (PEAK.load(Ordering::SeqCst) - base, out)
}

/// The reader's buffers of fixed size (see the module's doc): 3 × 64 KiB and room for the
/// small allocations of a step.
const FIXED: usize = 256 << 10;

/// The point-mass model of `examples/point_mass` (n = 4, m = 2, two position features)
/// with horizon `horizon`.
fn point_mass(horizon: usize) -> LinearGaussianModel {
    let dt = 0.02;
    let f = dmatrix![
        1.0, 0.0, dt, 0.0, 0.5 * dt * dt, 0.0;
        0.0, 1.0, 0.0, dt, 0.0, 0.5 * dt * dt;
        0.0, 0.0, 1.0, 0.0, dt, 0.0;
        0.0, 0.0, 0.0, 1.0, 0.0, dt
    ];
    LinearGaussianModel::new(LinearGaussianParams {
        horizon,
        state_dim: 4,
        action_dim: 2,
        feature_dim: 2,
        initial: InitialState {
            mean: DVector::zeros(4),
            cov: DMatrix::identity(4, 4) * 0.01,
        },
        transition: Transition {
            matrix: Steps::Constant(f),
            offset: Steps::Constant(DVector::zeros(4)),
            cov: Steps::Constant(DMatrix::identity(4, 4) * 1e-4),
        },
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(2, 4)),
            offset: Steps::Constant(DVector::zeros(2)),
            cov: Steps::Constant(DMatrix::identity(2, 2) * 10.0),
        },
        emission: Emission {
            matrix: Steps::Constant(DMatrix::identity(2, 6)),
            offset: Steps::Constant(DVector::zeros(2)),
            cov: Steps::Constant(DMatrix::identity(2, 2) * 1e-4),
        },
    })
    .unwrap()
}

/// Three demonstrations of a circle, positions observed every 50 steps.
fn circles(horizon: usize) -> Demonstrations {
    let seqs = (0..3)
        .map(|k| {
            (0..=horizon)
                .map(|t| {
                    let a = std::f64::consts::TAU * t as f64 / horizon as f64;
                    let r = 1.0 + 0.1 * k as f64;
                    if t % 50 == 0 {
                        vec![Some(r * a.cos()), Some(r * a.sin())]
                    } else {
                        vec![None, None]
                    }
                })
                .collect()
        })
        .collect();
    Demonstrations::new(2, seqs).unwrap()
}

/// The bytes of the policy's float64 arrays.
fn array_bytes(a: &PolicyArrays) -> usize {
    8 * [
        &a.gain,
        &a.offset,
        &a.cov,
        &a.state_mean,
        &a.state_cov,
        &a.value_hessian,
        &a.value_gradient,
        &a.log_likelihood,
    ]
    .iter()
    .map(|v| v.len())
    .sum::<usize>()
}

#[test]
fn reading_a_policy_peaks_below_one_and_a_half_times_its_arrays() {
    let horizon = 2000;
    let (model, demos) = (point_mass(horizon), circles(horizon));
    let dir = tempfile::tempdir().unwrap();
    let policies = [
        (
            "natural",
            PolicyArrays::natural(&natural(&model, &demos).unwrap()).unwrap(),
        ),
        (
            "vanilla",
            PolicyArrays::vanilla(&vanilla(&model, &demos).unwrap()).unwrap(),
        ),
    ];
    let mut failures = Vec::new();
    for (method, arrays) in &policies {
        let bytes = array_bytes(arrays);
        for ext in ["json", "npz"] {
            let path = dir.path().join(format!("{method}.{ext}"));
            write_policy(&path, arrays).unwrap();
            let (peak, policy) = peak_of(|| read_policy_for(&path, &model).unwrap());
            drop(policy);
            // The tree reader, for the report (not checked).
            let (tree, policy) = peak_of(|| {
                read_policy(&path)
                    .unwrap()
                    .to_policy(&model, &path)
                    .unwrap()
            });
            drop(policy);
            let ratio = peak as f64 / bytes as f64;
            eprintln!(
                "{method}.{ext}: arrays {bytes} bytes, peak {peak} ({ratio:.2}x), the tree reader {tree} ({:.2}x)",
                tree as f64 / bytes as f64
            );
            if peak as f64 > 1.5 * bytes as f64 + FIXED as f64 {
                failures.push(format!("{method}.{ext}: {ratio:.2}x"));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "peaks above 1.5 x the arrays + {FIXED} bytes: {failures:?}"
    );
}
