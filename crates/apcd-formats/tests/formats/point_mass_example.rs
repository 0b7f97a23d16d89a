//! The shipped example `examples/point_mass/` is exactly what
//! `examples/make_point_mass.rs` writes, and its three demonstration files hold the same
//! demonstrations.

use std::fs;

use apcd_formats::linear::{
    read_demonstrations, read_demonstrations_for, read_model as read_linear_gaussian_model,
};

#[allow(dead_code)]
#[path = "../../examples/make_point_mass.rs"]
mod make_point_mass;

#[test]
fn shipped_files_are_what_the_generator_writes() {
    let dir = make_point_mass::default_dir();
    for (name, bytes) in make_point_mass::files() {
        let shipped =
            fs::read(dir.join(name)).unwrap_or_else(|e| panic!("examples/point_mass/{name}: {e}"));
        assert!(
            shipped == bytes,
            "examples/point_mass/{name} differs from the generator's output; \
             regenerate with `cargo run -p apcd-formats --example make_point_mass`"
        );
    }
}

#[test]
fn the_example_reads_back_the_same_in_every_format() {
    let dir = make_point_mass::default_dir();
    let model = read_linear_gaussian_model(&dir.join("model.json")).unwrap();
    assert_eq!(model.params(), &make_point_mass::model_params());
    assert_eq!(
        (
            model.horizon(),
            model.state_dim(),
            model.action_dim(),
            model.feature_dim()
        ),
        (50, 4, 2, 2)
    );
    let want = make_point_mass::demonstrations();
    for name in ["demos.json", "demos.npy", "demos.csv"] {
        let path = dir.join(name);
        assert_eq!(read_demonstrations(&path).unwrap(), want, "{name}");
        assert_eq!(
            read_demonstrations_for(&path, 2, 50).unwrap(),
            want,
            "{name}"
        );
    }
    // A few missing entries and one fully missing step.
    assert_eq!(want.len(), 3);
    assert_eq!(want.get(0, 10, 1), None);
    assert!(want.get(0, 10, 0).is_some());
    assert!(want.observed(1, 25).is_empty());
    let missing: usize = (0..3)
        .flat_map(|n| (0..51).map(move |t| (n, t)))
        .map(|(n, t)| 2 - want.observed(n, t).len())
        .sum();
    assert_eq!(missing, 6);
}
