//! The arm experiment's figure (docs/nonlinear.md §9.8), as PNG and SVG: `arm.png`,
//! `arm.svg`.
//!
//! Four panels: (top left) the reference circle, the iLQR teacher's hand paths on the
//! experiments and the demonstrated (noisy) hand positions of one experiment; (top right)
//! the hand paths of the two students kept at the highlighted `(σ², N)`; (bottom) per
//! method (V-APCD left, N-APCD right) the mean cost ratio against `σ²` (log axis), one
//! curve per `N` with bars from the smallest to the largest ratio over the subsets, the
//! same method linearised about the teacher's nominal as squares on dashed curves, the
//! teacher as a red line at 1. Each file is written whole (temporary file, then rename).

use std::collections::BTreeMap;
use std::error::Error as StdError;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::arm::{ArmOutput, ArmRow, HandPaths};
use crate::canvas::Canvas;
use crate::figures::{FigureError, BLUE, PALETTE, TEACHER_RED};

/// Pixel size of `arm.png`.
pub const ARM_FIGURE_SIZE: (u32, u32) = (1600, 1300);
/// At most this many runs are drawn per hand-path panel.
const MAX_RUNS: usize = 20;

const GREY: RGBColor = RGBColor(110, 110, 110);
const ORANGE: RGBColor = RGBColor(255, 127, 14);
/// One colour per `N`: the first six of the figures' palette (no red: red is the
/// teacher's).
const N_COLOURS: usize = 6;

type DrawResult<T = ()> = Result<T, Box<dyn StdError>>;

fn register_fonts() -> Result<(), FigureError> {
    static FONTS: OnceLock<bool> = OnceLock::new();
    let ok = *FONTS.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
            .is_ok()
            && plotters::style::register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold())
                .is_ok()
    });
    ok.then_some(()).ok_or(FigureError::Font)
}

fn io_error(path: &Path, e: apcd_formats::FormatError) -> FigureError {
    FigureError::Io {
        path: path.to_path_buf(),
        source: match e {
            apcd_formats::FormatError::Write { source, .. } => source,
            other => std::io::Error::other(other.to_string()),
        },
    }
}

/// Draws the figure of `out` into `dir` (created if missing) as `arm.png` and `arm.svg`
/// and returns the two paths.
///
/// # Errors
/// No rows to draw ([`FigureError::Input`]); drawing, encoding or writing failed.
pub fn arm_figure(out: &ArmOutput, dir: &Path) -> Result<Vec<PathBuf>, FigureError> {
    if out.results.rows.is_empty() {
        return Err(FigureError::Input {
            figure: "arm",
            reason: "no rows to draw".into(),
        });
    }
    register_fonts()?;
    std::fs::create_dir_all(dir).map_err(|source| FigureError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let size = ARM_FIGURE_SIZE;
    let png = dir.join("arm.png");
    let mut pixels = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = Canvas::bitmap(&mut pixels, size).into_drawing_area();
        draw(out, &root)
            .and_then(|()| root.present().map_err(Into::into))
            .map_err(|e| FigureError::Draw {
                path: png.clone(),
                message: e.to_string(),
            })?;
    }
    let bytes = encode_png(&pixels, size).map_err(|message| FigureError::Draw {
        path: png.clone(),
        message,
    })?;
    apcd_formats::write_atomic(&png, &bytes).map_err(|e| io_error(&png, e))?;
    let svg = dir.join("arm.svg");
    let mut text = String::new();
    {
        let root = Canvas::svg(&mut text, size).into_drawing_area();
        draw(out, &root)
            .and_then(|()| root.present().map_err(Into::into))
            .map_err(|e| FigureError::Draw {
                path: svg.clone(),
                message: e.to_string(),
            })?;
    }
    apcd_formats::write_atomic(&svg, text.as_bytes()).map_err(|e| io_error(&svg, e))?;
    Ok(vec![png, svg])
}

fn encode_png(pixels: &[u8], size: (u32, u32)) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, size.0, size.1);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(|e| e.to_string())?;
    writer.write_image_data(pixels).map_err(|e| e.to_string())?;
    writer.finish().map_err(|e| e.to_string())?;
    Ok(out)
}

fn font(size: f64, bold: bool) -> TextStyle<'static> {
    let style = if bold {
        FontStyle::Bold
    } else {
        FontStyle::Normal
    };
    FontDesc::new(FontFamily::SansSerif, size, style).into()
}

fn draw<DB: DrawingBackend>(out: &ArmOutput, root: &DrawingArea<DB, Shift>) -> DrawResult
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE)?;
    let (top, bottom) = root.split_vertically(ARM_FIGURE_SIZE.1 / 2);
    let tops = top.split_evenly((1, 2));
    let bottoms = bottom.split_evenly((1, 2));
    let mut all: Vec<&HandPaths> = vec![&out.teacher_hands];
    all.extend(out.highlight.iter().map(|h| &h.hands));
    let bounds = hand_bounds(&all, &out.reference);
    // Teacher.
    let demo = out.demo_features.first().cloned().unwrap_or_default();
    hand_panel(
        &tops[0],
        &format!(
            "iLQR teacher: {} hand paths, demonstration 0",
            out.teacher_hands.len().min(MAX_RUNS)
        ),
        bounds,
        &out.reference,
        &[("teacher", GREY, &out.teacher_hands)],
        &demo,
    )?;
    // Students.
    let title = match out.highlight.first() {
        Some(h) => format!(
            "students, σ² = {:e}, N = {} (demos {:?})",
            h.sigma2,
            h.demos.len(),
            h.demos
        ),
        None => "students (highlighted cell not in the sweep)".into(),
    };
    let students: Vec<(&str, RGBColor, &HandPaths)> = out
        .highlight
        .iter()
        .map(|h| {
            let (name, colour) = if h.method == "natural" {
                ("N-APCD", BLUE)
            } else {
                ("V-APCD", ORANGE)
            };
            (name, colour, &h.hands)
        })
        .collect();
    hand_panel(&tops[1], &title, bounds, &out.reference, &students, &[])?;
    for (area, (method, name)) in bottoms
        .iter()
        .zip([("vanilla", "V-APCD"), ("natural", "N-APCD")])
    {
        let of = |m: &str| -> Vec<&ArmRow> {
            out.results.rows.iter().filter(|r| r.method == m).collect()
        };
        ratio_panel(
            area,
            name,
            &of(method),
            &of(&format!("{method}_linearised")),
        )?;
    }
    Ok(())
}

type Bounds = ((f64, f64), (f64, f64));

/// The range of every hand path and the reference, with a margin, the x span widened to
/// the panels' aspect so that the axes have equal scales.
fn hand_bounds(paths: &[&HandPaths], reference: &[[f64; 2]]) -> Bounds {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let points = paths
        .iter()
        .flat_map(|p| p.iter().take(MAX_RUNS).flatten())
        .chain(reference);
    for p in points.filter(|p| p[0].is_finite() && p[1].is_finite()) {
        x0 = x0.min(p[0]);
        x1 = x1.max(p[0]);
        y0 = y0.min(p[1]);
        y1 = y1.max(p[1]);
    }
    // Plot area about 700 × 520 pixels.
    let aspect = 700.0 / 520.0;
    let sy = ((y1 - y0).max((x1 - x0) / aspect) * 1.15).max(1e-3);
    let sx = sy * aspect;
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    (
        (cx - sx / 2.0, cx + sx / 2.0),
        (cy - sy / 2.0, cy + sy / 2.0),
    )
}

fn hand_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
    ((x0, x1), (y0, y1)): Bounds,
    reference: &[[f64; 2]],
    groups: &[(&str, RGBColor, &HandPaths)],
    demo: &[[f64; 2]],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let mut chart = ChartBuilder::on(area)
        .caption(title, font(22.0, true))
        .margin(14)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("hand x (m)")
        .y_desc("hand y (m)")
        .label_style(font(16.0, false))
        .axis_desc_style(font(18.0, false))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for &(name, colour, paths) in groups {
        for (i, p) in paths.iter().take(MAX_RUNS).enumerate() {
            let s = chart.draw_series(LineSeries::new(
                p.iter().map(|q| (q[0], q[1])),
                colour.mix(0.45).stroke_width(2),
            ))?;
            if i == 0 {
                s.label(format!("{name}: hand h(q_t)"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
                    });
            }
        }
    }
    if !demo.is_empty() {
        chart
            .draw_series(
                demo.iter()
                    .map(|q| Circle::new((q[0], q[1]), 2, BLACK.mix(0.6).filled())),
            )?
            .label("demonstration: noisy hand positions")
            .legend(|(x, y)| Circle::new((x + 10, y), 3, BLACK.filled()));
    }
    chart
        .draw_series(LineSeries::new(
            reference.iter().map(|q| (q[0], q[1])),
            TEACHER_RED.stroke_width(2),
        ))?
        .label("reference circle")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], TEACHER_RED.stroke_width(3)));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(font(16.0, false))
        .draw()?;
    Ok(())
}

/// The mean ratio against `σ²` per `N`, with min–max bars, log x, log y when the values
/// span more than a factor of 20; the same method linearised about the teacher's nominal
/// (`linearised`, docs/nonlinear.md §9.8) as squares of the same colours on thin dashed
/// black curves (where the two agree, the squares frame the dots).
fn ratio_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    name: &str,
    rows: &[&ArmRow],
    linearised: &[&ArmRow],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let (by_n, lin_by_n) = (by_n(rows), by_n(linearised));
    let finite: Vec<&ArmRow> = rows
        .iter()
        .chain(linearised)
        .copied()
        .filter(|r| r.ratio_mean.is_some())
        .collect();
    let (mut s0, mut s1) = (f64::MAX, f64::MIN);
    for r in rows {
        s0 = s0.min(r.sigma2);
        s1 = s1.max(r.sigma2);
    }
    let (s0, s1) = if s0 < s1 {
        (s0 / 2.0, s1 * 2.0)
    } else {
        (s0 / 10.0, s0 * 10.0)
    };
    let (mut y0, mut y1) = (1.0f64, 1.0f64);
    for r in &finite {
        y0 = y0.min(r.ratio_min.unwrap_or(1.0));
        y1 = y1.max(r.ratio_max.unwrap_or(1.0));
    }
    let log_y = y1 / y0 > 20.0;
    let caption = format!("{name}: cost / teacher's cost");
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(caption, font(22.0, true))
        .margin(14)
        .x_label_area_size(48)
        .y_label_area_size(72);
    if log_y {
        let mut chart =
            builder.build_cartesian_2d((s0..s1).log_scale(), (y0 / 1.3..y1 * 4.0).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("prior variance σ²")
            .y_desc("mean cost ratio")
            .x_label_formatter(&|v| format!("{v:.0e}"))
            .label_style(font(16.0, false))
            .axis_desc_style(font(18.0, false))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        draw_curves(&mut chart, &by_n, &lin_by_n, s0, s1)?;
    } else {
        let pad = (y1 - y0).max(0.05) * 0.08;
        let mut chart = builder
            .build_cartesian_2d((s0..s1).log_scale(), (y0 - pad).max(0.0)..y1 + 5.0 * pad)?;
        chart
            .configure_mesh()
            .x_desc("prior variance σ²")
            .y_desc("mean cost ratio")
            .x_label_formatter(&|v| format!("{v:.0e}"))
            .label_style(font(16.0, false))
            .axis_desc_style(font(18.0, false))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        draw_curves(&mut chart, &by_n, &lin_by_n, s0, s1)?;
    }
    Ok(())
}

/// `rows` grouped by `N`, in their order.
fn by_n<'r>(rows: &[&'r ArmRow]) -> BTreeMap<usize, Vec<&'r ArmRow>> {
    let mut by_n: BTreeMap<usize, Vec<&ArmRow>> = BTreeMap::new();
    for r in rows {
        by_n.entry(r.n).or_default().push(*r);
    }
    by_n
}

fn draw_curves<'a, DB, X, Y>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<X, Y>>,
    by_n: &BTreeMap<usize, Vec<&ArmRow>>,
    linearised: &BTreeMap<usize, Vec<&ArmRow>>,
    s0: f64,
    s1: f64,
) -> DrawResult
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    X: plotters::coord::ranged1d::Ranged<ValueType = f64>,
    Y: plotters::coord::ranged1d::Ranged<ValueType = f64>,
{
    chart
        .draw_series(LineSeries::new(
            [(s0, 1.0), (s1, 1.0)],
            TEACHER_RED.stroke_width(2),
        ))?
        .label("teacher (iLQR)")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], TEACHER_RED.stroke_width(3)));
    for (i, (n, rows)) in by_n.iter().enumerate() {
        let colour = PALETTE[i % N_COLOURS];
        let pts: Vec<(f64, f64)> = rows
            .iter()
            .filter_map(|r| r.ratio_mean.map(|m| (r.sigma2, m)))
            .collect();
        let p = rows.first().map_or(0, |r| r.subsets);
        chart
            .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(3)))?
            .label(format!("N = {n} ({p} subsets)"))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
            });
        chart.draw_series(pts.iter().map(|&q| Circle::new(q, 5, colour.filled())))?;
        for r in rows.iter() {
            if let (Some(lo), Some(hi)) = (r.ratio_min, r.ratio_max) {
                chart.draw_series(LineSeries::new(
                    [(r.sigma2, lo), (r.sigma2, hi)],
                    colour.mix(0.6).stroke_width(2),
                ))?;
            }
        }
        if let Some(lin) = linearised.get(n) {
            let pts: Vec<(f64, f64)> = lin
                .iter()
                .filter_map(|r| r.ratio_mean.map(|m| (r.sigma2, m)))
                .collect();
            chart.draw_series(DashedLineSeries::new(
                pts.clone(),
                6,
                5,
                BLACK.mix(0.8).stroke_width(1),
            ))?;
            chart.draw_series(pts.iter().map(|&(x, y)| {
                EmptyElement::at((x, y))
                    + Rectangle::new([(-8, -8), (8, 8)], colour.stroke_width(2))
            }))?;
        }
    }
    if !linearised.is_empty() {
        chart
            .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
            .label("squares, dashed: linearised about the teacher")
            .legend(|(x, y)| {
                EmptyElement::at((x + 10, y))
                    + Rectangle::new([(-6, -6), (6, 6)], BLACK.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperMiddle)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(font(16.0, false))
        .draw()?;
    Ok(())
}
