//! Times the sweep: `cargo run --release -p apcd-experiment --example sweep_timing [quick|full] [threads]`.

use std::time::Instant;

use apcd_experiment::setup::PaperSetup;
use apcd_experiment::sweep::{run, SweepConfig};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.get(1).map(|s| s == "quick").unwrap_or(true);
    let threads: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    let mut cfg = if quick {
        SweepConfig::quick(1)
    } else {
        SweepConfig::full(1)
    };
    if let Some(s) = args.get(3) {
        // Optional third argument: a single σ² (for profiling).
        cfg.sigma2 = vec![s.parse().expect("σ²")];
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let start = Instant::now();
    let out = pool
        .install(|| run(&PaperSetup::default(), &cfg, &|_, _| {}))
        .unwrap();
    let secs = start.elapsed().as_secs_f64();
    print!("{}", out.results.table());
    println!(
        "\n{} sweep: {secs:.2} s on {} threads",
        if quick { "quick" } else { "full" },
        pool.current_num_threads()
    );
}
