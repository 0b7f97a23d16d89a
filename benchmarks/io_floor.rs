//! The floor under `apcd learn`'s whole-process time: a program that does only the
//! input and output of a natural `learn`, and no learning. It reads the model and the
//! demonstrations whole, writes as many bytes as the policy file to a temporary file beside
//! the output and renames it over the output, and prints one line on standard error — the
//! essential system calls of `apcd learn --model model.json --demos demos.npy --out p.npz`
//! (a subset: `learn`'s atomic writer also checks the target, creates the temporary file
//! exclusively, copies the permissions and writes in several calls) — with nothing parsed
//! or computed. Whatever this takes on a machine, no implementation of `learn` can beat.
//!
//! Standard library only, so it builds without cargo:
//!
//! ```text
//! rustc -O --edition 2021 benchmarks/io_floor.rs -o /tmp/io_floor
//! ./target/release/examples/paper_files /tmp/paper          # the paper's files
//! cd /tmp/paper
//! /tmp/io_floor model.json demos.npy p.npz 273686           # 273 686 = the size of p.npz
//! ```
//!
//! With no arguments it does nothing at all (the cost of starting a process).
//! Measurements: BENCHMARKS.md, "The floor: the same input and output with no learning".

use std::io::Write;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.is_empty() {
        return;
    }
    let [model, demos, out, size] = &args[..] else {
        eprintln!("usage: io_floor MODEL DEMOS OUT BYTES");
        std::process::exit(2);
    };
    let model = std::fs::read(model).expect("read the model");
    let demos = std::fs::read(demos).expect("read the demonstrations");
    let size: usize = size.parse().expect("BYTES is a number");
    // Touch every cache line of the input once, as a reader would.
    let mut bytes = vec![0u8; size.max(1)];
    let mut acc = model.len() as u8;
    for (i, b) in demos.iter().enumerate().step_by(64) {
        acc ^= *b;
        bytes[i % size.max(1)] = acc;
    }
    let tmp = format!("{out}.{}.tmp", std::process::id());
    let mut f = std::fs::File::create(&tmp).expect("create the temporary file");
    f.write_all(&bytes).expect("write");
    drop(f);
    std::fs::rename(&tmp, out).expect("rename over the output");
    eprintln!("io_floor: {} + {} bytes read -> {out}", model.len(), demos.len());
}
