//! What the tests of the `apcd` command share: running the binary, reading its output,
//! and checking that a failing run prints one error line and writes nothing.

use std::fs;
use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

/// Runs the `apcd` binary built with these tests in `cwd`.
pub fn apcd(args: &[&str], cwd: &Path) -> Output {
    apcd_with_env(args, cwd, &[])
}

/// [`apcd`] with environment variables set (`(name, value)` pairs).
pub fn apcd_with_env(args: &[&str], cwd: &Path, vars: &[(&str, &str)]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_apcd"))
        .args(args)
        .envs(vars.iter().copied())
        .current_dir(cwd)
        .output()
        .expect("run apcd")
}

/// Standard error as text.
pub fn stderr(out: &Output) -> String {
    String::from_utf8(out.stderr.clone()).unwrap()
}

/// `apcd learn --model model --demos demos --method method` (policy to standard output).
pub fn learn(dir: &Path, model: &str, demos: &str, method: &str) -> Output {
    apcd(
        &[
            "learn", "--model", model, "--demos", demos, "--method", method,
        ],
        dir,
    )
}

/// Runs `learn` and returns the policy written to standard output.
pub fn learn_ok(dir: &Path, model: &str, demos: &str, method: &str) -> String {
    let out = learn(dir, model, demos, method);
    assert!(out.status.success(), "apcd failed: {}", stderr(&out));
    String::from_utf8(out.stdout).unwrap()
}

/// A JSON file.
pub fn read_json(path: &Path) -> Value {
    serde_json::from_slice(&fs::read(path).unwrap()).unwrap()
}

/// Writes `v` as pretty JSON to `dir/name`.
pub fn write_json(dir: &Path, name: &str, v: &Value) {
    fs::write(dir.join(name), serde_json::to_string_pretty(v).unwrap()).unwrap();
}

/// The names in a directory, sorted.
pub fn files_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// A temporary directory holding copies of `names` from `from`.
pub fn copy_of(from: &Path, names: &[&str]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for name in names {
        fs::copy(from.join(name), dir.path().join(name)).unwrap();
    }
    dir
}

/// Checks a failing run once per target in `outs` (`None`: no `--out`) and once more
/// with `--out existing` over a file that is there: the exit code, one line
/// `apcd: error: …` on standard error containing every fragment (the same line every
/// time), nothing on standard output, no output file created, the existing one
/// untouched, and no temporary file left behind. Returns the line.
pub fn check_error(
    dir: &Path,
    args: &[&str],
    code: i32,
    fragments: &[&str],
    outs: &[Option<&str>],
    existing: &str,
) -> String {
    let before = files_in(dir);
    let check = |out: &Output, args: &[&str]| -> String {
        let err = stderr(out);
        assert_eq!(
            out.status.code(),
            Some(code),
            "args {args:?}, stderr: {err}"
        );
        assert!(out.stdout.is_empty(), "stdout not empty for {args:?}");
        assert!(
            err.ends_with('\n') && err.lines().count() == 1,
            "stderr is not one line: {err:?}"
        );
        assert!(err.starts_with("apcd: error: "), "{err}");
        for f in fragments {
            assert!(err.contains(f), "stderr {err:?} does not contain {f:?}");
        }
        err.trim_end().to_string()
    };
    let mut line: Option<String> = None;
    for out in outs.iter().map(Some).chain([Some(&Some(existing))]) {
        let out = out.unwrap();
        let mut a = args.to_vec();
        if let Some(o) = out {
            a.extend(["--out", o]);
        }
        if *out == Some(existing) {
            fs::write(dir.join(existing), "previous contents\n").unwrap();
        }
        let msg = check(&apcd(&a, dir), &a);
        if let Some(l) = &line {
            assert_eq!(&msg, l, "a different error for {a:?}");
        }
        line = Some(msg);
        if *out == Some(existing) {
            assert_eq!(
                fs::read_to_string(dir.join(existing)).unwrap(),
                "previous contents\n"
            );
            fs::remove_file(dir.join(existing)).unwrap();
        }
        assert_eq!(files_in(dir), before, "files left behind by {a:?}");
    }
    line.unwrap()
}
