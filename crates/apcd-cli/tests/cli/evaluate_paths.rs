//! `apcd evaluate`'s path metrics and `--paths` (docs/path_metrics.md §4) on the shipped
//! point-mass example with missing entries: the paths file against the report's own RMSE
//! (an independent consumer of the same path), the metrics against a full-matrix dynamic
//! programme and the shoelace loop written here, `null` for a sequence with fewer than two
//! fully observed steps, and refusals that write nothing.

use std::fs;
use std::path::Path;

use serde_json::{json, Value};

use crate::common::{apcd, files_in, read_json, stderr, write_json};

fn example(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../examples/point_mass")
        .join(name)
}

/// The float64 array of the only `.npy` member of a stored `.npz` archive, with its shape.
fn read_npz_array(bytes: &[u8]) -> (Vec<usize>, Vec<f64>) {
    let magic = b"\x93NUMPY";
    let at = bytes
        .windows(6)
        .position(|w| w == magic)
        .expect("an .npy member");
    let npy = &bytes[at..];
    let hlen = u16::from_le_bytes([npy[8], npy[9]]) as usize;
    let header = std::str::from_utf8(&npy[10..10 + hlen]).unwrap();
    assert!(header.contains("'descr': '<f8'"), "{header}");
    assert!(header.contains("'fortran_order': False"), "{header}");
    let inside = header
        .split("'shape': (")
        .nth(1)
        .unwrap()
        .split(')')
        .next()
        .unwrap();
    let shape: Vec<usize> = inside
        .split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|s| s.trim().parse().unwrap())
        .collect();
    let count: usize = shape.iter().product();
    let data = npy[10 + hlen..10 + hlen + 8 * count]
        .chunks(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    (shape, data)
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// DTW and Fréchet by the full (n × m) table.
fn table_dtw_frechet(a: &[Vec<f64>], b: &[Vec<f64>]) -> (f64, f64) {
    let (n, m) = (a.len(), b.len());
    let mut d = vec![vec![f64::INFINITY; m + 1]; n + 1];
    let mut f = d.clone();
    d[0][0] = 0.0;
    f[0][0] = 0.0;
    for i in 1..=n {
        for j in 1..=m {
            let c = dist(&a[i - 1], &b[j - 1]);
            d[i][j] = c + d[i - 1][j].min(d[i][j - 1]).min(d[i - 1][j - 1]);
            f[i][j] = c.max(f[i - 1][j].min(f[i][j - 1]).min(f[i - 1][j - 1]));
        }
    }
    (d[n][m], f[n][m])
}

fn shoelace(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    (0..a.len() - 1)
        .map(|t| {
            let q = [&a[t], &a[t + 1], &b[t + 1], &b[t]];
            let s: f64 = (0..4)
                .map(|k| q[k][0] * q[(k + 1) % 4][1] - q[(k + 1) % 4][0] * q[k][1])
                .sum();
            s.abs() / 2.0
        })
        .sum()
}

fn setup() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    fs::copy(example("model.json"), dir.path().join("model.json")).unwrap();
    let mut demos = read_json(&example("demos.json"));
    let seqs = demos["sequences"].as_array_mut().unwrap();
    // Sequence 0: every 3rd step loses its y, steps 10..20 are missing whole.
    for (t, row) in seqs[0].as_array_mut().unwrap().iter_mut().enumerate() {
        if (10..20).contains(&t) {
            *row = Value::Null;
        } else if t % 3 == 0 {
            row[1] = Value::Null;
        }
    }
    // Sequence 2: only step 4 fully observed.
    for (t, row) in seqs[2].as_array_mut().unwrap().iter_mut().enumerate() {
        if t != 4 {
            row[0] = Value::Null;
        }
    }
    write_json(dir.path(), "demos.json", &demos);
    let out = apcd(
        &[
            "learn",
            "--model",
            "model.json",
            "--demos",
            "demos.json",
            "--method",
            "natural",
            "--out",
            "pol.json",
        ],
        dir.path(),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    dir
}

#[test]
fn evaluate_reports_path_metrics_and_writes_the_executed_paths() {
    let dir = setup();
    let p = dir.path();
    let out = apcd(
        &[
            "evaluate",
            "--model",
            "model.json",
            "--policy",
            "pol.json",
            "--demos",
            "demos.json",
            "--out",
            "rep.json",
            "--paths",
            "paths.npz",
        ],
        p,
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("sequence 2 of demos.json has fewer than 2 fully observed steps"),
        "{err}"
    );
    let rep = read_json(&p.join("rep.json"));
    let (shape, data) = read_npz_array(&fs::read(p.join("paths.npz")).unwrap());
    let demos = read_json(&p.join("demos.json"));
    let seqs = demos["sequences"].as_array().unwrap();
    let steps = seqs[0].as_array().unwrap().len();
    assert_eq!(shape, vec![3, steps, 2]);
    let (mut dtws, mut frechets, mut areas) = (vec![], vec![], vec![]);
    for (n, seq) in seqs.iter().enumerate() {
        let path: Vec<Vec<f64>> = (0..steps)
            .map(|t| data[(n * steps + t) * 2..(n * steps + t) * 2 + 2].to_vec())
            .collect();
        let entry = |t: usize, i: usize| seq[t].get(i).and_then(Value::as_f64);
        // The report's RMSE from the start, recomputed from the written path.
        let (mut sq, mut count) = (0.0, 0);
        for (t, z) in path.iter().enumerate() {
            for (i, zi) in z.iter().enumerate() {
                if let Some(v) = entry(t, i) {
                    sq += (zi - v).powi(2);
                    count += 1;
                }
            }
        }
        let d = &rep["demos"][n];
        let rmse = d["rmse_from_start"].as_f64().unwrap();
        assert!(
            ((sq / count as f64).sqrt() - rmse).abs() <= 1e-12 * rmse,
            "sequence {n}"
        );
        // The metrics over the fully observed steps.
        let full: Vec<usize> = (0..steps)
            .filter(|&t| entry(t, 0).is_some() && entry(t, 1).is_some())
            .collect();
        if full.len() < 2 {
            assert_eq!(n, 2);
            for k in ["dtw", "frechet", "swept_area"] {
                assert_eq!(d[k], Value::Null, "{k}");
            }
            continue;
        }
        let a: Vec<Vec<f64>> = full.iter().map(|&t| path[t].clone()).collect();
        let b: Vec<Vec<f64>> = full
            .iter()
            .map(|&t| vec![entry(t, 0).unwrap(), entry(t, 1).unwrap()])
            .collect();
        let (dt, fr) = table_dtw_frechet(&a, &b);
        let area = shoelace(&a, &b);
        for (k, v) in [("dtw", dt), ("frechet", fr), ("swept_area", area)] {
            let got = d[k].as_f64().unwrap();
            assert!(
                (got - v).abs() <= 1e-12 * v,
                "sequence {n} {k}: {got} vs {v}"
            );
        }
        dtws.push(dt);
        frechets.push(fr);
        areas.push(area);
    }
    assert_eq!(dtws.len(), 2);
    for (k, v) in [
        ("mean_dtw", &dtws),
        ("mean_frechet", &frechets),
        ("mean_swept_area", &areas),
    ] {
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        assert!(
            (rep[k].as_f64().unwrap() - mean).abs() <= 1e-12 * mean,
            "{k}"
        );
    }
}

#[test]
fn a_paths_name_without_npz_or_a_failing_evaluation_writes_nothing() {
    let dir = setup();
    let p = dir.path();
    let before = files_in(p);
    let out = apcd(
        &[
            "evaluate",
            "--model",
            "model.json",
            "--policy",
            "pol.json",
            "--demos",
            "demos.json",
            "--out",
            "rep.json",
            "--paths",
            "paths.npy",
        ],
        p,
    );
    assert_eq!(out.status.code(), Some(1));
    let err = stderr(&out);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("--paths paths.npy") && err.contains(".npz"),
        "{err}"
    );
    assert_eq!(files_in(p), before);
    // Demonstrations that do not fit the model: no report, no paths.
    write_json(p, "bad.json", &json!({"sequences": [[[0.0, 0.0, 0.0]]]}));
    let before = files_in(p);
    let out = apcd(
        &[
            "evaluate",
            "--model",
            "model.json",
            "--policy",
            "pol.json",
            "--demos",
            "bad.json",
            "--out",
            "rep.json",
            "--paths",
            "paths.npz",
        ],
        p,
    );
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert_eq!(files_in(p), before);
}
