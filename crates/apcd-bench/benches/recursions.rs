//! Benchmarks of the linear-Gaussian recursions (targets and results in BENCHMARKS.md).
//!
//! `cargo bench -p apcd-bench --bench recursions`
//!
//! With `APCD_BENCH_CLOCK=cpu` the benches measure the thread's CPU time
//! (`CLOCK_THREAD_CPUTIME_ID`, Linux) instead of wall time, which is what to compare on a
//! machine loaded by other processes.

use apcd::linear::{
    natural, vanilla_component, Emission, InitialState, LinearGaussianModel, LinearGaussianParams,
    Prior, Transition,
};
use apcd::{Demonstrations, Steps};
use criterion::measurement::{Measurement, ValueFormatter};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use nalgebra::{DMatrix, DVector};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use std::time::Instant;

/// Wall time, or with `APCD_BENCH_CLOCK=cpu` the CPU time of the benchmarking thread, in
/// nanoseconds.
struct Clock {
    cpu: bool,
    origin: Instant,
}

impl Clock {
    fn from_env() -> Self {
        Self {
            cpu: std::env::var("APCD_BENCH_CLOCK").is_ok_and(|v| v == "cpu"),
            origin: Instant::now(),
        }
    }

    fn now_ns(&self) -> f64 {
        if self.cpu {
            thread_cpu_ns()
        } else {
            self.origin.elapsed().as_nanos() as f64
        }
    }
}

/// The CPU time of the calling thread (`clock_gettime(CLOCK_THREAD_CPUTIME_ID)`).
#[cfg(target_os = "linux")]
fn thread_cpu_ns() -> f64 {
    #[repr(C)]
    struct Timespec {
        sec: i64,
        nsec: i64,
    }
    extern "C" {
        fn clock_gettime(clock: i32, tp: *mut Timespec) -> i32;
    }
    const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
    let mut ts = Timespec { sec: 0, nsec: 0 };
    // SAFETY: `ts` is a valid, writable `struct timespec` (two 64-bit fields on 64-bit Linux).
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed");
    ts.sec as f64 * 1e9 + ts.nsec as f64
}

#[cfg(not(target_os = "linux"))]
fn thread_cpu_ns() -> f64 {
    panic!("APCD_BENCH_CLOCK=cpu needs Linux's CLOCK_THREAD_CPUTIME_ID")
}

impl Measurement for Clock {
    type Intermediate = f64;
    type Value = f64;
    fn start(&self) -> f64 {
        self.now_ns()
    }
    fn end(&self, start: f64) -> f64 {
        self.now_ns() - start
    }
    fn add(&self, a: &f64, b: &f64) -> f64 {
        a + b
    }
    fn zero(&self) -> f64 {
        0.0
    }
    fn to_f64(&self, v: &f64) -> f64 {
        *v
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        self
    }
}

impl ValueFormatter for Clock {
    fn scale_values(&self, ns: f64, values: &mut [f64]) -> &'static str {
        let (factor, unit) = match ns {
            x if x < 1e3 => (1.0, "ns"),
            x if x < 1e6 => (1e-3, "µs"),
            x if x < 1e9 => (1e-6, "ms"),
            _ => (1e-9, "s"),
        };
        values.iter_mut().for_each(|v| *v *= factor);
        unit
    }
    fn scale_throughputs(&self, _ns: f64, t: &Throughput, values: &mut [f64]) -> &'static str {
        let per = match t {
            Throughput::Elements(n) | Throughput::Bytes(n) | Throughput::BytesDecimal(n) => {
                *n as f64
            }
            _ => 1.0,
        };
        values.iter_mut().for_each(|v| *v = per * 1e9 / *v);
        "/s"
    }
    fn scale_for_machines(&self, _values: &mut [f64]) -> &'static str {
        "ns"
    }
}

/// A chain of `n/2` unit masses in `n/2` dimensions driven by `m` forces, `p` position
/// features: the paper's planar mass for `n = 4, m = 2, p = 2`.
fn mass_model(n: usize, m: usize, p: usize, horizon: usize) -> LinearGaussianModel {
    let dt: f64 = 2e-3;
    let k = n / 2;
    let mut f = DMatrix::zeros(n, n + m);
    for i in 0..k {
        f[(i, i)] = 1.0;
        f[(i, k + i)] = dt;
        f[(k + i, k + i)] = 1.0;
    }
    for j in 0..m {
        let i = j % k;
        f[(i, n + j)] = dt * dt / 2.0;
        f[(k + i, n + j)] = dt;
    }
    let mut q = DMatrix::zeros(n, n);
    for i in 0..k {
        q[(i, i)] = dt.powi(3) / 3.0;
        q[(i, k + i)] = dt * dt / 2.0;
        q[(k + i, i)] = dt * dt / 2.0;
        q[(k + i, k + i)] = dt;
    }
    let mut g = DMatrix::zeros(p, n + m);
    for i in 0..p {
        g[(i, i % n)] = 1.0;
    }
    LinearGaussianModel::new(LinearGaussianParams {
        horizon,
        state_dim: n,
        action_dim: m,
        feature_dim: p,
        initial: InitialState {
            mean: DVector::zeros(n),
            cov: DMatrix::identity(n, n) * 0.1,
        },
        transition: Transition {
            matrix: Steps::Constant(f),
            offset: Steps::Constant(DVector::zeros(n)),
            cov: Steps::Constant(q),
        },
        prior: Prior {
            gain: Steps::Constant(DMatrix::zeros(m, n)),
            offset: Steps::Constant(DVector::zeros(m)),
            cov: Steps::Constant(DMatrix::identity(m, m) * 1e4),
        },
        emission: Emission {
            matrix: Steps::Constant(g),
            offset: Steps::Constant(DVector::zeros(p)),
            cov: Steps::Constant(DMatrix::identity(p, p) * 0.1),
        },
    })
    .unwrap()
}

fn demos(seqs: usize, horizon: usize, p: usize) -> Demonstrations {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let data: Vec<f64> = (0..seqs * (horizon + 1) * p)
        .map(|_| <StandardNormal as Distribution<f64>>::sample(&StandardNormal, &mut rng))
        .collect();
    Demonstrations::from_nan_array(seqs, horizon + 1, p, &data).unwrap()
}

fn bench(c: &mut Criterion<Clock>) {
    let mut g = c.benchmark_group("paper_size_T1000_n4_m2_p2");
    let model = mass_model(4, 2, 2, 1000);
    for seqs in [1usize, 50] {
        let d = demos(seqs, 1000, 2);
        g.bench_with_input(BenchmarkId::new("natural", seqs), &d, |b, d| {
            b.iter(|| natural(&model, d).unwrap())
        });
    }
    let d1 = demos(1, 1000, 2);
    g.bench_function("vanilla_per_sequence", |b| {
        b.iter(|| vanilla_component(&model, &d1, 0).unwrap())
    });
    // The square-root form of docs/derivation.md §3.7, which `vanilla_component` uses
    // only where the standard form loses precision (never at this size).
    g.bench_function("vanilla_square_root_per_sequence", |b| {
        b.iter(|| apcd::linear::vanilla_component_square_root(&model, &d1, 0).unwrap())
    });
    g.finish();

    let mut g = c.benchmark_group("large_T1000_n20_m5_p10");
    let model = mass_model(20, 5, 10, 1000);
    let d = demos(1, 1000, 10);
    g.bench_function("natural_1", |b| b.iter(|| natural(&model, &d).unwrap()));
    g.bench_function("vanilla_per_sequence", |b| {
        b.iter(|| vanilla_component(&model, &d, 0).unwrap())
    });
    g.finish();

    let mut g = c.benchmark_group("long_T100000_n4_m2_p2");
    g.sample_size(10);
    let model = mass_model(4, 2, 2, 100_000);
    let d = demos(1, 100_000, 2);
    g.bench_function("natural_1", |b| b.iter(|| natural(&model, &d).unwrap()));
    g.bench_function("vanilla_per_sequence", |b| {
        b.iter(|| vanilla_component(&model, &d, 0).unwrap())
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(Clock::from_env());
    targets = bench
}
criterion_main!(benches);
