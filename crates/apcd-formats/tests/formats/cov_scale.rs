//! The optional `cov_scale` of a policy file (docs/derivation.md §8.6): written by the
//! writers of both formats, read back and applied by the one-pass reader and by the tree
//! reader alike (the covariances `c Σ*_t`, the same bits as the policy scaled in memory),
//! refused when it is not a finite positive number (naming the field), and absent in the
//! files written before it, which read as they did.

use std::path::Path;

use apcd::linear::{
    natural, scale_mixture_cov, scale_policy_cov, vanilla, Emission, InitialState,
    LinearGaussianModel, LinearGaussianParams, LinearGaussianPolicy, Prior, Transition,
};
use apcd::{Demonstrations, Steps};
use apcd_formats::linear::{
    read_policy, read_policy_for, write_policy, LoadedPolicy, PolicyArrays,
};
use nalgebra::{dmatrix, dvector};

fn model() -> LinearGaussianModel {
    LinearGaussianModel::new(LinearGaussianParams {
        horizon: 3,
        state_dim: 2,
        action_dim: 2,
        feature_dim: 1,
        initial: InitialState {
            mean: dvector![0.0, 0.0],
            cov: dmatrix![0.1, 0.0; 0.0, 0.1],
        },
        transition: Transition {
            matrix: Steps::Constant(dmatrix![1.0, 0.1, 0.0, 0.05; 0.0, 1.0, 0.1, 0.0]),
            offset: Steps::Constant(dvector![0.0, 0.0]),
            cov: Steps::Constant(dmatrix![1e-3, 0.0; 0.0, 1e-3]),
        },
        prior: Prior {
            gain: Steps::Constant(dmatrix![0.0, 0.0; 0.0, 0.0]),
            offset: Steps::Constant(dvector![0.0, 0.0]),
            cov: Steps::Constant(dmatrix![10.0, 1.0; 1.0, 3.0]),
        },
        emission: Emission {
            matrix: Steps::Constant(dmatrix![1.0, 0.0, 0.0, 0.0]),
            offset: Steps::Constant(dvector![0.0]),
            cov: Steps::Constant(dmatrix![0.01]),
        },
    })
    .unwrap()
}

fn demos() -> Demonstrations {
    let seq = |a: f64| (0..4).map(|t| vec![Some(a * t as f64)]).collect::<Vec<_>>();
    Demonstrations::new(1, vec![seq(0.1), seq(0.2), seq(-0.1)]).unwrap()
}

/// The covariance and its factor at every step, `c` times the learned one by hand.
fn assert_scaled(read: &LinearGaussianPolicy, learned: &LinearGaussianPolicy, c: f64) {
    let want = scale_policy_cov(learned, c).unwrap();
    for t in 0..=learned.horizon() {
        assert_eq!(read.gain(t), learned.gain(t));
        assert_eq!(read.offset(t), learned.offset(t));
        assert_eq!(read.cov(t).into_owned(), learned.cov(t) * c, "step {t}");
        assert_eq!(read.cov_cholesky(t), want.cov_cholesky(t), "step {t}");
    }
}

fn check(
    read: &LoadedPolicy,
    natural_policy: &LinearGaussianPolicy,
    mixture: &apcd::linear::MixturePolicy,
    c: f64,
) {
    match read {
        LoadedPolicy::Natural(p) => assert_scaled(p, natural_policy, c),
        LoadedPolicy::Vanilla(m) => {
            let want = scale_mixture_cov(mixture, c).unwrap();
            for (i, (r, l)) in m.components().iter().zip(mixture.components()).enumerate() {
                assert_scaled(&r.policy, &l.policy, c);
                assert_eq!(r.policy, want.components()[i].policy);
                assert_eq!(r.marginals, l.marginals);
            }
        }
    }
}

#[test]
fn a_policy_file_with_cov_scale_reads_back_scaled_in_both_formats() {
    let (model, demos) = (model(), demos());
    let nat = natural(&model, &demos).unwrap();
    let van = vanilla(&model, &demos).unwrap();
    let dir = tempfile::tempdir().unwrap();
    for (method, arrays) in [
        ("natural", PolicyArrays::natural(&nat).unwrap()),
        ("vanilla", PolicyArrays::vanilla(&van).unwrap()),
    ] {
        for ext in ["json", "npz"] {
            for c in [None, Some(2.5), Some(1e-3)] {
                let mut a = arrays.clone();
                a.cov_scale = c;
                let path = dir.path().join(format!("{method}.{ext}"));
                write_policy(&path, &a).unwrap();
                let scale = c.unwrap_or(1.0);
                // The one-pass reader and the tree reader.
                let one = read_policy_for(&path, &model).unwrap();
                check(&one, &nat.policy, &van.policy, scale);
                if ext == "json" {
                    let tree = read_policy(&path)
                        .unwrap()
                        .to_policy(&model, &path)
                        .unwrap();
                    check(&tree, &nat.policy, &van.policy, scale);
                    let text = std::fs::read_to_string(&path).unwrap();
                    assert_eq!(text.contains("\"cov_scale\""), c.is_some());
                } else {
                    let back =
                        PolicyArrays::from_npz(&std::fs::read(&path).unwrap(), &path).unwrap();
                    assert_eq!(back.cov_scale, c);
                    assert_eq!(back.cov, a.cov, "the file keeps the learned covariances");
                }
            }
        }
    }
}

/// The bytes of a file without `cov_scale` are those written before the field existed:
/// the writer adds nothing for an uncalibrated policy.
#[test]
fn an_uncalibrated_policy_file_has_no_cov_scale() {
    let nat = natural(&model(), &demos()).unwrap();
    let a = PolicyArrays::natural(&nat).unwrap();
    assert_eq!(a.cov_scale, None);
    assert!(!a.to_json().contains("cov_scale"));
    assert_eq!(a.to_json(), a.to_file().to_json());
    let mut b = a.clone();
    b.cov_scale = Some(3.0);
    assert_eq!(b.to_json(), b.to_file().to_json());
}

fn refused(path: &Path, model: &LinearGaussianModel) -> String {
    let e = read_policy_for(path, model).unwrap_err().to_string();
    assert!(e.contains("cov_scale"), "{e}");
    if path.extension().is_some_and(|e| e == "json") {
        let tree = read_policy(path).and_then(|f| f.to_policy(model, path).map(|_| ()));
        let t = tree.unwrap_err().to_string();
        assert_eq!(t, e, "the tree reader says the same");
    }
    e
}

#[test]
fn a_bad_cov_scale_is_refused_naming_the_field() {
    let model = model();
    let nat = natural(&model, &demos()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut a = PolicyArrays::natural(&nat).unwrap();
    a.cov_scale = Some(2.0);
    let json = a.to_json();
    let path = dir.path().join("p.json");
    for bad in ["-1", "0", "-0.0", "1e999"] {
        std::fs::write(
            &path,
            json.replace("\"cov_scale\":2.0", &format!("\"cov_scale\":{bad}")),
        )
        .unwrap();
        let e = if bad == "1e999" {
            read_policy_for(&path, &model).unwrap_err().to_string()
        } else {
            refused(&path, &model)
        };
        assert!(e.contains("p.json"), "{e}");
    }
    std::fs::write(
        &path,
        json.replace("\"cov_scale\":2.0", "\"cov_scale\":\"x\""),
    )
    .unwrap();
    let e = read_policy_for(&path, &model).unwrap_err().to_string();
    assert!(e.contains("p.json"), "{e}");
    // `.npz`: NaN, negative, and a shape other than (1,).
    let npz = dir.path().join("p.npz");
    for c in [f64::NAN, -2.0, f64::INFINITY] {
        let mut b = a.clone();
        b.cov_scale = Some(c);
        std::fs::write(&npz, b.to_npz(&npz).unwrap()).unwrap();
        let e = refused(&npz, &model);
        assert!(e.contains("finite positive"), "{e}");
        let e = PolicyArrays::from_npz(&std::fs::read(&npz).unwrap(), &npz).unwrap_err();
        assert!(e.to_string().contains("cov_scale"), "{e}");
    }
}
