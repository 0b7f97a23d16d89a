//! `apcd learn`'s output path: the V-APCD components computed in parallel and the `.npz`
//! streamed into the file give the bytes of the serial library solution written in one
//! piece, for any number of threads.

use std::fs;
use std::path::PathBuf;
use std::process::Command;

use apcd_formats::linear::{read_demonstrations_for, read_model, PolicyArrays};

use crate::common::copy_of;

#[test]
fn parallel_vanilla_and_streamed_npz_are_the_serial_bytes() {
    let ex = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/point_mass");
    let dir = copy_of(&ex, &["model.json", "demos.json"]);
    let d = dir.path();
    let model = read_model(&d.join("model.json")).unwrap();
    let demos = read_demonstrations_for(&d.join("demos.json"), 2, model.horizon()).unwrap();
    assert!(
        demos.len() >= 2,
        "the parallel path needs several sequences"
    );
    let serial = PolicyArrays::vanilla(&apcd::linear::vanilla(&model, &demos).unwrap()).unwrap();
    let want_npz = serial.to_npz(&d.join("x.npz")).unwrap();
    let want_json = serial.to_json();
    for threads in ["1", "2", "3"] {
        for out in ["v.npz", "v.json"] {
            let o = Command::new(env!("CARGO_BIN_EXE_apcd"))
                .args([
                    "learn",
                    "--model",
                    "model.json",
                    "--demos",
                    "demos.json",
                    "--method",
                    "vanilla",
                    "--out",
                    out,
                ])
                .env("RAYON_NUM_THREADS", threads)
                .current_dir(d)
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            let got = fs::read(d.join(out)).unwrap();
            if out.ends_with(".npz") {
                assert!(got == want_npz, "{threads} threads: {out} differs");
            } else {
                assert!(
                    got == want_json.as_bytes(),
                    "{threads} threads: {out} differs"
                );
            }
        }
    }
}
