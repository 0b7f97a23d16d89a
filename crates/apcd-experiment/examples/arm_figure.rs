//! Draws `examples/arm/arm.png`: the demonstrated hand paths of the 2-link arm example and
//! the hand paths of the learned policies' rollouts (N-APCD and V-APCD, one panel each).
//!
//! ```text
//! # in examples/arm/, after the commands of its README:
//! cargo run -p apcd-experiment --example arm_figure            # reads and writes examples/arm/
//! cargo run -p apcd-experiment --example arm_figure -- DIR     # reads and writes DIR/
//! ```
//!
//! Reads `model.json`, `demos.json`, `natural_rollout.npz` and `vanilla_rollout.npz` from
//! the directory; the rollout hand is the noise-free forward kinematics `h(x_t)` of the
//! simulated states.

use std::path::{Path, PathBuf};

use apcd_formats::linear::{read_demonstrations, read_rollout};
use apcd_formats::read_model;
use plotters::prelude::*;

type Path2 = Vec<(f64, f64)>;

/// The panels' size in pixels.
const SIZE: (u32, u32) = (1400, 720);
/// At most this many rollout runs are drawn per panel.
const MAX_RUNS: usize = 20;

fn register_fonts() {
    let _ =
        plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
    let _ = plotters::style::register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold());
}

/// The demonstrated hand positions (missing steps left out).
fn demo_paths(dir: &Path) -> Vec<Path2> {
    let demos = read_demonstrations(&dir.join("demos.json")).expect("read demos.json");
    (0..demos.len())
        .map(|n| {
            (0..demos.steps())
                .filter_map(|t| match (demos.get(n, t, 0), demos.get(n, t, 1)) {
                    (Some(x), Some(y)) => Some((x, y)),
                    _ => None,
                })
                .collect()
        })
        .collect()
}

/// The noise-free hand `h(x_t)` of every simulated state of a rollout file.
fn rollout_paths(dir: &Path, file: &str) -> Vec<Path2> {
    let model = read_model(&dir.join("model.json")).expect("read model.json");
    let model = model.as_nonlinear().expect("a planar_arm model");
    let rollout = read_rollout(&dir.join(file)).unwrap_or_else(|e| panic!("{e}"));
    let [runs, steps, n] = rollout.states.shape();
    let m = model.action_dim();
    (0..runs.min(MAX_RUNS))
        .map(|r| {
            (0..steps)
                .map(|t| {
                    let x: Vec<f64> = (0..n).map(|i| rollout.states[[r, t, i]]).collect();
                    let mut z = [0.0; 2];
                    model.functions().feature(t, &x, &vec![0.0; m], &mut z);
                    (z[0], z[1])
                })
                .collect()
        })
        .collect()
}

fn bounds(paths: &[&[Path2]]) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for p in paths.iter().flat_map(|v| v.iter()).flatten() {
        x0 = x0.min(p.0);
        x1 = x1.max(p.0);
        y0 = y0.min(p.1);
        y1 = y1.max(p.1);
    }
    // Equal aspect: the same span on both axes, with a margin.
    let span = (x1 - x0).max(y1 - y0) * 1.1;
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    (
        (cx - span / 2.0, cx + span / 2.0),
        (cy - span / 2.0, cy + span / 2.0),
    )
}

fn draw(
    root: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    demos: &[Path2],
    panels: &[(&str, Vec<Path2>)],
) -> Result<(), Box<dyn std::error::Error>> {
    root.fill(&WHITE)?;
    let mut all: Vec<&[Path2]> = panels.iter().map(|(_, p)| p.as_slice()).collect();
    all.push(demos);
    let ((x0, x1), (y0, y1)) = bounds(&all);
    let areas = root.split_evenly((1, panels.len()));
    let demo_color = RGBColor(120, 120, 120);
    let roll_color = RGBColor(214, 39, 40);
    for (area, (name, paths)) in areas.iter().zip(panels) {
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!("{name}: {} rollouts (mean actions)", paths.len()),
                ("sans-serif", 26).into_font().style(FontStyle::Bold),
            )
            .margin(14)
            .x_label_area_size(50)
            .y_label_area_size(64)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc("hand x (m)")
            .y_desc("hand y (m)")
            .label_style(("sans-serif", 18))
            .axis_desc_style(("sans-serif", 20))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        for (i, d) in demos.iter().enumerate() {
            let s = chart.draw_series(
                d.iter()
                    .map(|&p| Circle::new(p, 2, demo_color.mix(0.6).filled())),
            )?;
            if i == 0 {
                s.label(format!(
                    "demonstrated hand positions ({} demos)",
                    demos.len()
                ))
                .legend(move |(x, y)| Circle::new((x + 10, y), 4, demo_color.filled()));
            }
        }
        for (i, p) in paths.iter().enumerate() {
            let s = chart.draw_series(LineSeries::new(
                p.iter().copied(),
                roll_color.mix(0.5).stroke_width(2),
            ))?;
            if i == 0 {
                s.label("learned policy: hand path in the nonlinear arm")
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], roll_color.stroke_width(3))
                    });
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::MiddleMiddle)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 18))
            .draw()?;
    }
    root.present()?;
    Ok(())
}

fn main() {
    let dir = std::env::args_os()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../examples/arm"));
    register_fonts();
    let demos = demo_paths(&dir);
    let panels = vec![
        ("N-APCD", rollout_paths(&dir, "natural_rollout.npz")),
        ("V-APCD", rollout_paths(&dir, "vanilla_rollout.npz")),
    ];
    let mut pixels = vec![0u8; SIZE.0 as usize * SIZE.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, SIZE).into_drawing_area();
        draw(&root, &demos, &panels).expect("draw the figure");
    }
    let mut png_bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut png_bytes, SIZE.0, SIZE.1);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().expect("PNG header");
        writer.write_image_data(&pixels).expect("PNG data");
    }
    let out = dir.join("arm.png");
    apcd_formats::write_atomic(&out, &png_bytes).expect("write arm.png");
    println!("wrote {}", out.display());
}
