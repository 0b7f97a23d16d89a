//! Writes the paper's student model and demonstrations as files, for timing `apcd learn`
//! as a whole process at the paper's size (`T = 1000`, `n = 4`, `m = 2`, `p = 2`):
//!
//!     cargo run --release -p apcd-cli --example paper_files -- DIR [SIGMA2]
//!
//! `DIR/model.json` is the student model with prior variance `σ²` (default `10³`);
//! `DIR/demos.{json,npy,csv}` are the noisy positions of the LQER teacher on the first
//! 50 of the experiments (seed 1), as `apcd reproduce` draws them.

use std::path::PathBuf;

use apcd::linear::{ActionMode, Noise, PerColumn, Rollout, Simulator};
use apcd::lqr::lqer;
use apcd_experiment::setup::PaperSetup;
use apcd_formats::linear::{encode_demonstrations, encode_model, DemoFormat};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().ok_or("usage: paper_files DIR [SIGMA2]")?);
    let sigma2: f64 = args.next().map_or(Ok(1e3), |s| s.parse())?;
    let setup = PaperSetup::default();
    let teacher = lqer(&setup.teacher_problem())?;
    let model = setup.student_model(sigma2)?;
    let noise = Noise::for_model(&model, setup.demo_pool, 1);
    let mut rollout = Rollout::new();
    Simulator::new(&model).run_into(
        &PerColumn(&teacher),
        &noise,
        ActionMode::Mean,
        &mut rollout,
    )?;
    let pool: Vec<usize> = (0..setup.demo_pool).collect();
    let demos = rollout.feature_demonstrations(&pool)?;
    std::fs::create_dir_all(&dir)?;
    let description = format!("the paper's student model, prior variance {sigma2}");
    apcd_formats::write_atomic(
        &dir.join("model.json"),
        encode_model(model.params(), Some(&description)).as_bytes(),
    )?;
    for format in [DemoFormat::Json, DemoFormat::Npy, DemoFormat::Csv] {
        let path = dir.join(format!("demos.{}", format.extension()));
        apcd_formats::write_atomic(&path, &encode_demonstrations(&demos, format))?;
    }
    println!(
        "wrote {}/model.json and demos.{{json,npy,csv}}",
        dir.display()
    );
    Ok(())
}
