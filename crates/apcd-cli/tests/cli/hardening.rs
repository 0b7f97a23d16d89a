//! What `--out` does with paths that are not regular files, and what an interrupt leaves.

use std::fs;
use std::os::unix::fs::FileTypeExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use crate::common::files_in;

fn example(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../examples/point_mass")
        .join(name)
}

fn learn_to(out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_apcd"))
        .arg("learn")
        .arg("--model")
        .arg(example("model.json"))
        .arg("--demos")
        .arg(example("demos.json"))
        .args(["--method", "natural", "--out"])
        .arg(out)
        .output()
        .expect("run apcd")
}

#[test]
fn out_into_a_fifo_writes_through_it() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("policy.json");
    if !Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .is_ok_and(|s| s.success())
    {
        eprintln!("skipped: mkfifo is not available");
        return;
    }
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || fs::read_to_string(&fifo).unwrap())
    };
    let out = learn_to(&fifo);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = reader.join().unwrap();
    let policy: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(policy["method"], "natural");
    assert!(fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo());
    assert_eq!(files_in(dir.path()), vec!["policy.json"]);
}

#[test]
fn out_through_a_symlink_keeps_the_link() {
    let dir = tempfile::tempdir().unwrap();
    let real = dir.path().join("real.json");
    fs::write(&real, "old").unwrap();
    let link = dir.path().join("policy.json");
    std::os::unix::fs::symlink(&real, &link).unwrap();
    let out = learn_to(&link);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    let policy: serde_json::Value = serde_json::from_slice(&fs::read(&real).unwrap()).unwrap();
    assert_eq!(policy["method"], "natural");
    assert_eq!(files_in(dir.path()), vec!["policy.json", "real.json"]);
}

#[test]
fn out_to_a_device_node_writes_to_the_device() {
    let dir = tempfile::tempdir().unwrap();
    let dev = dir.path().join("null");
    let made = Command::new("mknod")
        .arg(&dev)
        .args(["c", "1", "3"])
        .stderr(Stdio::null())
        .status();
    if !made.is_ok_and(|s| s.success()) {
        eprintln!("skipped: cannot create a device node here");
        return;
    }
    let out = learn_to(&dev);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(fs::symlink_metadata(&dev)
        .unwrap()
        .file_type()
        .is_char_device());
    assert_eq!(files_in(dir.path()), vec!["null"]);
}

#[test]
fn out_to_dev_stdout_writes_to_standard_output() {
    let out = learn_to(Path::new("/dev/stdout"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let policy: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(policy["method"], "natural");
}

#[test]
fn out_to_a_directory_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let out = learn_to(dir.path());
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("is a directory"), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
}

/// A model whose vanilla policy file is large (n = 12, T = 3000, 12 sequences: ~200 MB of
/// JSON), so that the write takes long enough to be interrupted part-way.
pub(crate) fn write_large_problem(dir: &Path) -> (PathBuf, PathBuf) {
    let (n, m, p, horizon, seqs) = (12usize, 2usize, 2usize, 3000usize, 12usize);
    let eye = |k: usize, s: f64| -> Vec<Vec<f64>> {
        (0..k)
            .map(|i| (0..k).map(|j| if i == j { s } else { 0.0 }).collect())
            .collect()
    };
    let f: Vec<Vec<f64>> = (0..n)
        .map(|i| {
            (0..n + m)
                .map(|j| if i == j || j == n + (i % m) { 1.0 } else { 0.0 })
                .collect()
        })
        .collect();
    let g: Vec<Vec<f64>> = (0..p)
        .map(|i| (0..n + m).map(|j| if i == j { 1.0 } else { 0.0 }).collect())
        .collect();
    let model = serde_json::json!({
        "horizon": horizon, "state_dim": n, "action_dim": m, "feature_dim": p,
        "initial": {"mean": vec![0.0; n], "cov": eye(n, 0.1)},
        "transition": {"F": f, "Q": eye(n, 1e-3)},
        "prior": {"S": eye(m, 1.0)},
        "emission": {"G": g, "R": eye(p, 0.1)},
    });
    let demos: Vec<Vec<Vec<f64>>> = (0..seqs)
        .map(|s| {
            (0..=horizon)
                .map(|t| vec![(t as f64 * 1e-3).sin() + s as f64 * 0.01; p])
                .collect()
        })
        .collect();
    let model_path = dir.join("model.json");
    let demos_path = dir.join("demos.json");
    fs::write(&model_path, model.to_string()).unwrap();
    fs::write(
        &demos_path,
        serde_json::json!({ "sequences": demos }).to_string(),
    )
    .unwrap();
    (model_path, demos_path)
}

#[test]
fn an_interrupted_write_leaves_no_temporary_file() {
    let dir = tempfile::tempdir().unwrap();
    let (model, demos) = write_large_problem(dir.path());
    let outdir = dir.path().join("out");
    fs::create_dir(&outdir).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_apcd"))
        .arg("learn")
        .arg("--model")
        .arg(&model)
        .arg("--demos")
        .arg(&demos)
        .args(["--method", "vanilla", "--out"])
        .arg(outdir.join("policy.json"))
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for the temporary file to appear, then interrupt.
    let start = Instant::now();
    let mut seen = false;
    while start.elapsed() < Duration::from_secs(120) {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if files_in(&outdir).iter().any(|e| e.ends_with(".tmp")) {
            seen = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(seen, "the write finished before it could be interrupted");
    let pid = child.id().to_string();
    assert!(Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .unwrap()
        .success());
    let out = child.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("interrupted"));
    assert!(files_in(&outdir).is_empty(), "{:?}", files_in(&outdir));
}

fn learn_with(dir: &Path, model: &Path, demos: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_apcd"))
        .arg("learn")
        .arg("--model")
        .arg(model)
        .arg("--demos")
        .arg(demos)
        .args(["--method", "natural"])
        .current_dir(dir)
        .output()
        .expect("run apcd")
}

/// One line on standard error, exit status 1, nothing on standard output.
fn assert_one_line_error(out: &Output, expected: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains(expected), "{err}");
    assert!(out.stdout.is_empty());
}

#[test]
fn absurd_declared_sizes_are_errors_not_aborts() {
    let dir = tempfile::tempdir().unwrap();
    // An .npy header claiming (3, 10⁹, 2) float64 in a 212-byte file.
    let mut npy = crate::npy::bytes_of("<f8", &[3, 1_000_000_000, 2], &[]);
    npy.resize(212, 0);
    let demos = dir.path().join("huge.npy");
    fs::write(&demos, &npy).unwrap();
    let out = learn_with(dir.path(), &example("model.json"), &demos);
    assert_one_line_error(&out, "the header declares shape (3, 1000000000, 2)");

    // A model declaring 10^15 states.
    let mut model: serde_json::Value =
        serde_json::from_slice(&fs::read(example("model.json")).unwrap()).unwrap();
    model["state_dim"] = serde_json::json!(1_000_000_000_000_000u64);
    let path = dir.path().join("big.json");
    fs::write(&path, model.to_string()).unwrap();
    let out = learn_with(dir.path(), &path, &example("demos.json"));
    assert_one_line_error(&out, "initial.mean: expected 1000000000000000x1, found 4x1");

    // A discrete model declaring 10^15 states.
    let grid = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/grid_world");
    let mut model: serde_json::Value =
        serde_json::from_slice(&fs::read(grid.join("model.json")).unwrap()).unwrap();
    model["states"] = serde_json::json!(1_000_000_000_000_000u64);
    let path = dir.path().join("dbig.json");
    fs::write(&path, model.to_string()).unwrap();
    let out = learn_with(dir.path(), &path, &grid.join("demos.csv"));
    assert_one_line_error(&out, "expected 1000000000000000 entries");
}

/// `apcd rollout` of the point-mass example's natural policy (learned into `dir`) to `out`.
fn rollout_to(dir: &Path, out: &Path) -> Output {
    let policy = dir.join("natural.json");
    if !policy.exists() {
        let learned = learn_to(&policy);
        assert!(learned.status.success(), "{learned:?}");
    }
    Command::new(env!("CARGO_BIN_EXE_apcd"))
        .arg("rollout")
        .arg("--model")
        .arg(example("model.json"))
        .arg("--policy")
        .arg(&policy)
        .args(["--runs", "3", "--seed", "1", "--out"])
        .arg(out)
        .output()
        .expect("run apcd")
}

#[test]
fn rollout_out_through_a_symlink_or_into_a_fifo() {
    let dir = tempfile::tempdir().unwrap();
    // A symlink: the target is written, the link stays.
    let real = dir.path().join("real.npz");
    let link = dir.path().join("runs.npz");
    std::os::unix::fs::symlink(&real, &link).unwrap();
    let out = rollout_to(dir.path(), &link);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    let written = fs::read(&real).unwrap();
    assert_eq!(&written[..2], b"PK", "an .npz (zip) archive");
    // A FIFO: the same bytes go through it and it stays a FIFO.
    let fifo = dir.path().join("pipe.npz");
    if !Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .is_ok_and(|s| s.success())
    {
        eprintln!("skipped: mkfifo is not available");
        return;
    }
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || fs::read(&fifo).unwrap())
    };
    let out = rollout_to(dir.path(), &fifo);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(reader.join().unwrap(), written);
    assert!(fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo());
    assert_eq!(
        files_in(dir.path()),
        vec!["natural.json", "pipe.npz", "real.npz", "runs.npz"]
    );
}

#[test]
fn reproduce_out_through_a_symlink_keeps_the_link() {
    let dir = tempfile::tempdir().unwrap();
    let real = dir.path().join("real");
    fs::create_dir(&real).unwrap();
    let link = dir.path().join("results");
    std::os::unix::fs::symlink(&real, &link).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_apcd"))
        .args(["reproduce", "--quick", "--out"])
        .arg(&link)
        .output()
        .expect("run apcd");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    assert!(files_in(&real).contains(&"results.json".to_string()));
    assert_eq!(files_in(dir.path()), vec!["real", "results"]);
}
