//! Figures 2–4 of the paper (docs/derivation.md §5), as PNG and SVG.
//!
//! The inputs are plain data, so the figures can be drawn from a sweep or from saved
//! results. Each function writes `figureK.png` and `figureK.svg` into a directory
//! (created if missing), each file atomically (drawn to a hidden temporary file in the same
//! directory, then renamed), and returns the two paths.
//!
//! Text is set in DejaVu Sans, embedded in the binary (the `dejavu` crate) and registered
//! with plotters once, so nothing depends on the fonts of the machine.
//!
//! ```no_run
//! # use apcd_experiment::figures::{figure4, SweepFigure};
//! # let sweep = SweepFigure { rows: vec![] };
//! let files = figure4(&sweep, 1.0, std::path::Path::new("out")).unwrap();
//! assert!(files[0].ends_with("figure4.png"));
//! ```

use std::collections::BTreeMap;
use std::error::Error as StdError;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use nalgebra::{DMatrix, DVector};
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::{CoordTranslate, Shift};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::canvas::Canvas;
use crate::report::Row;

/// Figure 2: the teacher.
#[derive(Debug, Clone)]
pub struct TeacherFigure {
    /// `Δt` (s), for the time axis.
    pub dt: f64,
    /// The teacher's gains `L_t` (`2 × 4`), `t = 0..=T`.
    pub gains: Vec<DMatrix<f64>>,
    /// The teacher's feed-forward terms `l_t` (2), `t = 0..=T`.
    pub offsets: Vec<DVector<f64>>,
    /// The reference `r_t` (positions are entries 0 and 1).
    pub reference: Vec<DVector<f64>>,
    /// Per experiment, the tracked positions `(p_x, p_y)` over `t = 0..=T`.
    pub paths: Vec<Vec<[f64; 2]>>,
    /// Per experiment, the recorded features (noisy positions) over `t = 0..=T`.
    pub features: Vec<Vec<[f64; 2]>>,
}

/// Figure 3: one learned policy (one method, `σ² = 10⁴`, `N = 3` in the paper).
#[derive(Debug, Clone)]
pub struct StudentFigure {
    /// `"natural"` or `"vanilla"`.
    pub method: String,
    /// The prior variance.
    pub sigma2: f64,
    /// The demonstrations it learned from (experiment indices).
    pub demos: Vec<usize>,
    /// The reference `r_t`.
    pub reference: Vec<DVector<f64>>,
    /// Per experiment, the student's positions over `t = 0..=T`.
    pub paths: Vec<Vec<[f64; 2]>>,
    /// Per experiment, the student's cost `J`.
    pub student_costs: Vec<f64>,
    /// Per experiment, the teacher's cost `J` under the same noise.
    pub teacher_costs: Vec<f64>,
}

/// Figure 4: the sweep.
#[derive(Debug, Clone)]
pub struct SweepFigure {
    /// The rows of the sweep (both methods).
    pub rows: Vec<Row>,
}

/// Pixel size `(width, height)` of `figure2.png` (three panels side by side).
pub const FIGURE2_SIZE: (u32, u32) = (1800, 600);
/// Pixel size of `figure3.png` (one row of two panels per method).
pub const FIGURE3_SIZE: (u32, u32) = (1400, 1000);
/// Pixel size of `figure4.png` (two panels and a legend column).
pub const FIGURE4_SIZE: (u32, u32) = (1600, 700);

/// Why a figure could not be written.
#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    /// plotters failed while drawing or encoding the file.
    #[error("cannot draw {}: {message}", path.display())]
    Draw {
        /// The file being written.
        path: PathBuf,
        /// plotters' message.
        message: String,
    },
    /// Creating the directory, writing or renaming the file failed.
    #[error("cannot write {}: {source}", path.display())]
    Io {
        /// The file (or directory) concerned.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The embedded font could not be registered with plotters.
    #[error("cannot register the embedded DejaVu Sans font")]
    Font,
    /// The input cannot make the figure (for example no students for figure 3).
    #[error("cannot draw {figure}: {reason}")]
    Input {
        /// `figure2`, `figure3` or `figure4`.
        figure: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// Figure 2: (left) the teacher's gains `L_t` (position and velocity gains, each entry its
/// own colour, dash and marker, coinciding entries said so in the legend) and feed-forward
/// terms `l_t` against time; (middle) the tracked paths with the reference; (right) the
/// feature sequences as a light haze, with the reference and their step-wise mean
/// ([`mean_sequence`]). Writes `figure2.png` and `figure2.svg`.
pub fn figure2(fig: &TeacherFigure, dir: &Path) -> Result<Vec<PathBuf>, FigureError> {
    write_both(&Fig2(fig), dir, "figure2", FIGURE2_SIZE)
}

/// Figure 3: one row per method (vanilla first, then natural, then any other in input
/// order), each headed by the method, `σ²`, `N` and the demonstrations the policy learned
/// from: the student's paths with the reference, and the student's cost against the
/// teacher's per experiment with the diagonal, annotated with this one policy's ratio of
/// mean costs (one subset of demonstrations: the sweep's table averages that ratio over
/// all subsets, see [`figure3_with_rows`]). Writes `figure3.png` and `figure3.svg`.
pub fn figure3(figs: &[StudentFigure], dir: &Path) -> Result<Vec<PathBuf>, FigureError> {
    figure3_with_rows(figs, &[], dir)
}

/// [`figure3`], with the sweep's summary `rows`: each row of the figure also gives the
/// mean ratio over the subsets of its cell (method, `σ²`, `N`, fixed `σ²`) as the table
/// prints it (4 decimals), next to the ratio of the drawn policy.
pub fn figure3_with_rows(
    figs: &[StudentFigure],
    rows: &[Row],
    dir: &Path,
) -> Result<Vec<PathBuf>, FigureError> {
    if figs.is_empty() {
        return Err(FigureError::Input {
            figure: "figure3",
            reason: "no student to draw".into(),
        });
    }
    for f in figs {
        if f.student_costs.len() != f.teacher_costs.len() {
            return Err(FigureError::Input {
                figure: "figure3",
                reason: format!(
                    "{}: {} student costs but {} teacher costs",
                    f.method,
                    f.student_costs.len(),
                    f.teacher_costs.len()
                ),
            });
        }
    }
    let mut order: Vec<&StudentFigure> = figs.iter().collect();
    order.sort_by_key(|f| match f.method.as_str() {
        "vanilla" => 0,
        "natural" => 1,
        _ => 2,
    });
    write_both(&Fig3 { figs: &order, rows }, dir, "figure3", FIGURE3_SIZE)
}

/// The ratio of mean costs `Σ J(student) / Σ J(teacher)` over the experiments where both
/// are finite (the ratio of one policy, as in the sweep's per-subset ratio); `None` if it
/// is not a finite number.
pub fn cost_ratio(s: &StudentFigure) -> Option<f64> {
    let (sum_s, sum_t) = s
        .student_costs
        .iter()
        .zip(&s.teacher_costs)
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .fold((0.0, 0.0), |(x, y), (a, b)| (x + a, y + b));
    let ratio = sum_s / sum_t;
    ratio.is_finite().then_some(ratio)
}

/// Figure 4: per method (V-APCD left, N-APCD right) the mean cost ratio against `σ²` (log
/// axis), one curve per `N` with an outlined ±1 standard deviation band (clipped to the
/// min–max range over the subsets), the teacher as a red line at `teacher_ratio`. Both
/// panels share one y range (every value of both methods), logarithmic when the values
/// span more than a factor of 20. Writes
/// `figure4.png` and `figure4.svg`.
pub fn figure4(
    fig: &SweepFigure,
    teacher_ratio: f64,
    dir: &Path,
) -> Result<Vec<PathBuf>, FigureError> {
    if !(teacher_ratio.is_finite() && teacher_ratio > 0.0) {
        return Err(FigureError::Input {
            figure: "figure4",
            reason: format!("teacher ratio {teacher_ratio} is not a positive number"),
        });
    }
    write_both(&Fig4 { fig, teacher_ratio }, dir, "figure4", FIGURE4_SIZE)
}

// ---------------------------------------------------------------------------------------
// Writing.

type DrawResult<T = ()> = Result<T, Box<dyn StdError>>;

/// A figure that can be drawn on any backend.
trait Figure {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static;
}

fn register_fonts() -> Result<(), FigureError> {
    static FONTS: OnceLock<bool> = OnceLock::new();
    let ok = *FONTS.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
            .is_ok()
            && plotters::style::register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold())
                .is_ok()
            && plotters::style::register_font(
                "sans-serif",
                FontStyle::Oblique,
                dejavu::sans::oblique(),
            )
            .is_ok()
            && plotters::style::register_font(
                "sans-serif",
                FontStyle::Italic,
                dejavu::sans::oblique(),
            )
            .is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(FigureError::Font)
    }
}

/// Writes `bytes` to `path` through the atomic writer every output of the project uses
/// (a temporary file in the same directory, renamed into place).
fn write_whole(path: &Path, bytes: &[u8]) -> Result<(), FigureError> {
    apcd_formats::write_atomic(path, bytes).map_err(|e| FigureError::Io {
        path: path.to_path_buf(),
        source: match e {
            apcd_formats::FormatError::Write { source, .. } => source,
            other => std::io::Error::other(other.to_string()),
        },
    })
}

/// The figure drawn into an RGB buffer of `size` and encoded as PNG in memory.
fn render_png<F: Figure>(fig: &F, size: (u32, u32)) -> Result<Vec<u8>, String> {
    let mut pixels = vec![0u8; size.0 as usize * size.1 as usize * 3];
    let drawn: DrawResult = (|| {
        let root = Canvas::bitmap(&mut pixels, size).into_drawing_area();
        root.fill(&WHITE)?;
        fig.draw(&root)?;
        root.present()?;
        Ok(())
    })();
    drawn.map_err(|e| e.to_string())?;
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, size.0, size.1);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(|e| e.to_string())?;
    writer
        .write_image_data(&pixels)
        .map_err(|e| e.to_string())?;
    writer.finish().map_err(|e| e.to_string())?;
    Ok(out)
}

/// The figure as SVG text of `size`.
fn render_svg<F: Figure>(fig: &F, size: (u32, u32)) -> Result<String, String> {
    let mut text = String::new();
    let drawn: DrawResult = (|| {
        let root = Canvas::svg(&mut text, size).into_drawing_area();
        root.fill(&WHITE)?;
        fig.draw(&root)?;
        root.present()?;
        Ok(())
    })();
    drawn.map_err(|e| e.to_string())?;
    Ok(text)
}

fn write_both<F: Figure>(
    fig: &F,
    dir: &Path,
    stem: &str,
    size: (u32, u32),
) -> Result<Vec<PathBuf>, FigureError> {
    register_fonts()?;
    std::fs::create_dir_all(dir).map_err(|source| FigureError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let png = dir.join(format!("{stem}.png"));
    let bytes = render_png(fig, size).map_err(|message| FigureError::Draw {
        path: png.clone(),
        message,
    })?;
    write_whole(&png, &bytes)?;
    let svg = dir.join(format!("{stem}.svg"));
    let text = render_svg(fig, size).map_err(|message| FigureError::Draw {
        path: svg.clone(),
        message,
    })?;
    write_whole(&svg, text.as_bytes())?;
    Ok(vec![png, svg])
}

// ---------------------------------------------------------------------------------------
// Style.

const TITLE_SIZE: f64 = 24.0;
const DESC_SIZE: f64 = 20.0;
const SUB_DESC_SIZE: f64 = 18.0;
const TICK_SIZE: f64 = 17.0;
const LEGEND_SIZE: f64 = 17.0;
const NOTE_SIZE: f64 = 15.0;
const MARGIN: u32 = 12;

pub(crate) const BLUE: RGBColor = RGBColor(31, 119, 180);
const LIGHT_BLUE: RGBColor = RGBColor(23, 190, 207);
/// The mean of figure 2's feature sequences (dark orange: apart from the blue reference).
const MEAN_COLOR: RGBColor = RGBColor(213, 94, 0);
pub(crate) const TEACHER_RED: RGBColor = RGBColor(214, 39, 40);
/// A categorical palette without red (red is the teacher's).
pub(crate) const PALETTE: [RGBColor; 9] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

fn text(size: f64) -> TextStyle<'static> {
    FontDesc::new(FontFamily::SansSerif, size, FontStyle::Normal).into()
}

fn title_text() -> TextStyle<'static> {
    FontDesc::new(FontFamily::SansSerif, TITLE_SIZE, FontStyle::Bold).into()
}

fn method_name(method: &str) -> String {
    match method {
        "vanilla" => "V-APCD".into(),
        "natural" => "N-APCD".into(),
        other => other.to_string(),
    }
}

// ---------------------------------------------------------------------------------------
// Number formatting.

fn superscript(n: i64) -> String {
    n.to_string()
        .chars()
        .map(|c| match c {
            '-' => '⁻',
            '0' => '⁰',
            '1' => '¹',
            '2' => '²',
            '3' => '³',
            '4' => '⁴',
            '5' => '⁵',
            '6' => '⁶',
            '7' => '⁷',
            '8' => '⁸',
            _ => '⁹',
        })
        .collect()
}

/// `m×10ᵉ` with up to three significant digits (`10ᵉ` when `m = 1`).
fn scientific(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let mut e = v.abs().log10().floor() as i64;
    let mut m = v / 10f64.powi(e as i32);
    m = (m * 100.0).round() / 100.0;
    if m.abs() >= 10.0 {
        m /= 10.0;
        e += 1;
    }
    let sign = if m < 0.0 { "−" } else { "" };
    let m = m.abs();
    if (m - 1.0).abs() < 1e-9 {
        format!("{sign}10{}", superscript(e))
    } else {
        format!("{sign}{}×10{}", trim(&format!("{m:.2}")), superscript(e))
    }
}

fn trim(s: &str) -> String {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s.to_string()
    }
}

fn with_minus(s: String) -> String {
    match s.strip_prefix('-') {
        Some(rest) => format!("−{rest}"),
        None => s,
    }
}

/// `σ²` for titles and legends: `10ᵏ` for powers of ten.
fn format_sigma2(v: f64) -> String {
    if v > 0.0 && (v.log10() - v.log10().round()).abs() < 1e-9 {
        format!("10{}", superscript(v.log10().round() as i64))
    } else if v.fract() == 0.0 && v.abs() < 1e5 {
        format!("{v}")
    } else {
        scientific(v)
    }
}

// ---------------------------------------------------------------------------------------
// Axes. Everything is drawn on linear plotters axes in "axis units" (`log10 v` on a log
// axis), with tick positions and labels of our own: plotters' log axis puts no tick on
// ranges under a decade, and one coordinate type keeps the drawing code monomorphic.

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<Coord, Coord>>;

/// A linear plotters axis (in axis units) with our ticks: major ones get labels and bold
/// grid lines, minor ones light grid lines.
struct Coord {
    linear: RangedCoordf64,
    range: std::ops::Range<f64>,
    major: Vec<f64>,
    minor: Vec<f64>,
}

impl Ranged for Coord {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.linear.map(value, limit)
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            self.minor.clone()
        } else {
            self.major.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.range.clone()
    }
}

#[derive(Debug, Clone)]
struct Axis {
    /// Range in data units.
    lo: f64,
    hi: f64,
    log: bool,
    /// Label log axes `10ᵏ` even inside `[0.01, 1000]`.
    pow10: bool,
    /// Major and minor ticks, in axis units.
    major: Vec<f64>,
    minor: Vec<f64>,
    /// Linear axes: decimals of the labels, or scientific labels.
    decimals: usize,
    sci: bool,
}

impl Axis {
    fn linear(lo: f64, hi: f64) -> Self {
        let (lo, hi) = if hi > lo {
            (lo, hi)
        } else {
            let d = if lo.abs() > 0.0 { 0.1 * lo.abs() } else { 1.0 };
            (lo - d, lo + d)
        };
        let span = hi - lo;
        let raw = span / 6.0;
        let mag = 10f64.powf(raw.log10().floor());
        let (step, sub) = [(1.0, 5.0), (2.0, 4.0), (5.0, 5.0), (10.0, 5.0)]
            .into_iter()
            .map(|(m, s)| (m * mag, s))
            .find(|(st, _)| *st >= raw * 0.999)
            .unwrap_or((10.0 * mag, 5.0));
        let ticks = |st: f64| -> Vec<f64> {
            let first = (lo / st).ceil() as i64;
            let last = (hi / st).floor() as i64;
            (first..=last)
                .map(|k| if k == 0 { 0.0 } else { k as f64 * st })
                .collect()
        };
        let major = ticks(step);
        let minor = ticks(step / sub);
        let biggest = major.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let sci = biggest >= 1e5 || (biggest > 0.0 && biggest < 1e-2);
        let decimals = (-step.log10().floor()).max(0.0) as usize;
        Self {
            lo,
            hi,
            log: false,
            pow10: false,
            major,
            minor,
            decimals,
            sci,
        }
    }

    fn log(lo: f64, hi: f64, pow10: bool) -> Self {
        // Within the doubles: a padded range past 10³⁰⁸ is `inf`, whose decades never end.
        let (lo, hi) = (
            lo.clamp(f64::MIN_POSITIVE, f64::MAX),
            hi.clamp(f64::MIN_POSITIVE, f64::MAX),
        );
        let (lo, hi) = if hi > lo {
            (lo, hi)
        } else {
            (lo / 2.0, lo * 2.0)
        };
        let (a, b) = (lo.log10(), hi.log10());
        let (k0, k1) = (a.ceil() as i64, b.floor() as i64);
        let decades = (k1 - k0 + 1).max(0) as usize;
        let stride = decades.div_ceil(10).max(1) as i64;
        let inside = |u: f64| u >= a - 1e-12 && u <= b + 1e-12;
        let mut major: Vec<f64> = (k0..=k1)
            .filter(|k| k.rem_euclid(stride) == 0)
            .map(|k| k as f64)
            .collect();
        let mut minor = Vec::new();
        for k in (a.floor() as i64)..=(b.ceil() as i64) {
            for d in 2..=9 {
                let u = k as f64 + (d as f64).log10();
                if inside(u) {
                    minor.push(u);
                }
            }
            if inside(k as f64) {
                minor.push(k as f64);
            }
        }
        if major.len() < 3 {
            // Under about two decades: label 2× and 5× too (and 3× under a factor of 5).
            let mults: &[f64] = if b - a < 0.7 {
                &[1.0, 2.0, 3.0, 5.0]
            } else {
                &[1.0, 2.0, 5.0]
            };
            major = ((a.floor() as i64)..=(b.ceil() as i64))
                .flat_map(|k| mults.iter().map(move |m| k as f64 + m.log10()))
                .filter(|u| inside(*u))
                .collect();
        }
        Self {
            lo,
            hi,
            log: true,
            pow10,
            major,
            minor,
            decimals: 0,
            sci: false,
        }
    }

    /// An axis around `values` (non-finite ones, and non-positive ones on a log axis,
    /// ignored), padded by `pad` of the span on each side; logarithmic when `log_over` is
    /// given and the positive values span more than that factor.
    fn fit(
        values: impl IntoIterator<Item = f64>,
        pad: f64,
        log_over: Option<f64>,
        pow10: bool,
    ) -> Self {
        let vals: Vec<f64> = values.into_iter().filter(|v| v.is_finite()).collect();
        let pos: Vec<f64> = vals.iter().copied().filter(|v| *v > 0.0).collect();
        let (lo, hi) = min_max(&vals).unwrap_or((0.0, 1.0));
        if let (Some(factor), Some((plo, phi))) = (log_over, min_max(&pos)) {
            if pos.len() == vals.len() && phi / plo > factor {
                let (a, b) = (plo.log10(), phi.log10());
                let d = pad * (b - a);
                return Self::log(10f64.powf(a - d), 10f64.powf(b + d), pow10);
            }
        }
        let d = pad * (hi - lo);
        Self::linear(lo - d, hi + d)
    }

    /// Data → axis units (NaN where a log axis cannot show the value).
    fn t(&self, v: f64) -> f64 {
        if self.log {
            if v > 0.0 {
                v.log10()
            } else {
                f64::NAN
            }
        } else {
            v
        }
    }

    fn t_lo(&self) -> f64 {
        self.t(self.lo)
    }

    fn t_hi(&self) -> f64 {
        self.t(self.hi)
    }

    fn coord(&self) -> Coord {
        let range = self.t_lo()..self.t_hi();
        Coord {
            linear: range.clone().into(),
            range,
            major: self.major.clone(),
            minor: self.minor.clone(),
        }
    }

    /// The tick label at `u` (axis units).
    fn label(&self, u: f64) -> String {
        if self.log {
            let v = 10f64.powf(u);
            if !self.pow10 && (0.01..1000.5).contains(&v) {
                let digits = (-(v.log10().floor()) as i64).max(0) as usize;
                trim(&format!("{v:.digits$}"))
            } else {
                scientific(v)
            }
        } else if self.sci {
            scientific(u)
        } else {
            let u = if u.abs() < 1e-12 * (self.hi - self.lo) {
                0.0
            } else {
                u
            };
            with_minus(format!("{u:.*}", self.decimals))
        }
    }

    fn labels(&self) -> Vec<String> {
        self.major.iter().map(|u| self.label(*u)).collect()
    }
}

fn min_max(v: &[f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    Some(
        v.iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(*x), b.max(*x))
            }),
    )
}

/// Data ranges `(x, y)` widened so that one metre is as long on both axes of a plotting
/// area of `pw × ph` pixels.
fn equal_aspect(xs: (f64, f64), ys: (f64, f64), pw: u32, ph: u32) -> (Axis, Axis) {
    let (pw, ph) = (pw.max(1) as f64, ph.max(1) as f64);
    let (mut w, mut h) = ((xs.1 - xs.0).max(1e-9), (ys.1 - ys.0).max(1e-9));
    let scale = (w / pw).max(h / ph) * 1.08;
    w = scale * pw;
    h = scale * ph;
    let (cx, cy) = (0.5 * (xs.0 + xs.1), 0.5 * (ys.0 + ys.1));
    (
        Axis::linear(cx - 0.5 * w, cx + 0.5 * w),
        Axis::linear(cy - 0.5 * h, cy + 0.5 * h),
    )
}

fn bounds<'a>(curves: impl IntoIterator<Item = &'a [[f64; 2]]>) -> ((f64, f64), (f64, f64)) {
    let (mut x, mut y) = (
        (f64::INFINITY, f64::NEG_INFINITY),
        (f64::INFINITY, f64::NEG_INFINITY),
    );
    for c in curves {
        for p in c {
            if p[0].is_finite() && p[1].is_finite() {
                x = (x.0.min(p[0]), x.1.max(p[0]));
                y = (y.0.min(p[1]), y.1.max(p[1]));
            }
        }
    }
    if x.0 > x.1 {
        ((-1.0, 1.0), (-1.0, 1.0))
    } else {
        (x, y)
    }
}

/// The reference's positions.
fn reference_points(reference: &[DVector<f64>]) -> Vec<[f64; 2]> {
    reference
        .iter()
        .filter(|r| r.len() >= 2)
        .map(|r| [r[0], r[1]])
        .collect()
}

/// A polyline in axis units, split where a point cannot be drawn.
fn segments(
    points: impl IntoIterator<Item = (f64, f64)>,
    x: &Axis,
    y: &Axis,
) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
    for (a, b) in points {
        let (u, v) = (x.t(a), y.t(b));
        if u.is_finite() && v.is_finite() {
            out.last_mut().expect("non-empty").push((u, v));
        } else if !out.last().expect("non-empty").is_empty() {
            out.push(Vec::new());
        }
    }
    out.retain(|s| !s.is_empty());
    out
}

/// The label area sizes `(left, bottom)` for an axis pair.
fn label_areas<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    y_labels: &[String],
    x_labels: bool,
) -> DrawResult<(u32, u32)>
where
    DB::ErrorType: 'static,
{
    let style = text(TICK_SIZE);
    let mut w = 0;
    for l in y_labels {
        w = w.max(area.estimate_text_size(l, &style)?.0);
    }
    let left = w + 14 + (DESC_SIZE * 1.5) as u32;
    let bottom = if x_labels {
        (TICK_SIZE * 1.4 + DESC_SIZE * 1.6) as u32 + 8
    } else {
        8
    };
    Ok((left, bottom))
}

/// Plot area size in pixels of a chart on `area` with the given label areas.
fn plot_size<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    left: u32,
    bottom: u32,
    right: u32,
) -> (u32, u32) {
    let (w, h) = area.dim_in_pixel();
    (
        w.saturating_sub(left + right + 2 * MARGIN),
        h.saturating_sub(bottom + 2 * MARGIN),
    )
}

struct ChartSpec<'s> {
    x: &'s Axis,
    y: &'s Axis,
    x_desc: Option<&'s str>,
    y_desc: &'s str,
    left: u32,
    bottom: u32,
    right: u32,
    /// Top and bottom margins (pixels).
    vmargin: u32,
    /// Extra space, split above and below the plot (pixels).
    top: u32,
    /// Font size of the axis descriptions.
    desc_size: f64,
}

fn build_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    s: &ChartSpec,
) -> DrawResult<Chart<'a, DB>>
where
    DB::ErrorType: 'static,
{
    let mut chart = ChartBuilder::on(area)
        .margin(MARGIN)
        .margin_top(s.vmargin + s.top / 2)
        .margin_bottom(s.vmargin + s.top - s.top / 2)
        .margin_right(MARGIN + s.right)
        .x_label_area_size(s.bottom)
        .y_label_area_size(s.left)
        .build_cartesian_2d(s.x.coord(), s.y.coord())?;
    let xf = |u: &f64| s.x.label(*u);
    let yf = |u: &f64| s.y.label(*u);
    let none = |_: &f64| String::new();
    let mut mesh = chart.configure_mesh();
    mesh.label_style(text(TICK_SIZE))
        .axis_desc_style(text(s.desc_size))
        .y_label_formatter(&yf)
        .y_desc(s.y_desc)
        .bold_line_style(BLACK.mix(0.13))
        .light_line_style(BLACK.mix(0.045))
        .axis_style(BLACK.stroke_width(1));
    match s.x_desc {
        Some(d) => mesh.x_label_formatter(&xf).x_desc(d),
        None => mesh.x_label_formatter(&none),
    };
    mesh.draw()?;
    Ok(chart)
}

fn draw_legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    pos: SeriesLabelPosition,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    chart
        .configure_series_labels()
        .position(pos)
        .margin(10)
        .label_font(text(LEGEND_SIZE))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.5))
        .draw()?;
    Ok(())
}

fn line_legend(color: RGBAColor, width: u32) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(width))
}

/// Draws curves of one style; the first gets `label`. Returns whether any was drawn.
fn draw_curves<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    curves: impl IntoIterator<Item = Vec<(f64, f64)>>,
    style: ShapeStyle,
    label: Option<(&str, ShapeStyle)>,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let mut labelled = false;
    for c in curves {
        let series = chart.draw_series(LineSeries::new(c, style))?;
        if let (false, Some((l, legend_style))) = (labelled, label) {
            series
                .label(l)
                .legend(line_legend(legend_style.color, legend_style.stroke_width));
            labelled = true;
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Figure 2.

struct Fig2<'a>(&'a TeacherFigure);

impl Figure for Fig2<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let fig = self.0;
        let panels = root.split_evenly((1, 3));
        draw_policy_panel(&panels[0], fig)?;

        let reference = reference_points(&fig.reference);
        let with_reference = |curves: &[Vec<[f64; 2]>]| {
            bounds(
                curves
                    .iter()
                    .map(|p| p.as_slice())
                    .chain(std::iter::once(reference.as_slice())),
            )
        };
        let n_paths = fig.paths.len();
        let n_feat = fig.features.len();

        let area = titled(
            &panels[1],
            &format!("{n_paths} tracked paths about the reference"),
        )?;
        let (xs, ys) = with_reference(&fig.paths);
        let (mut chart, x, y) = plane_chart(&area, xs, ys)?;
        let thin = BLACK
            .mix(if n_paths > 20 { 0.16 } else { 0.5 })
            .stroke_width(1);
        draw_curves(
            &mut chart,
            fig.paths
                .iter()
                .flat_map(|p| segments(p.iter().map(|q| (q[0], q[1])), &x, &y)),
            thin,
            Some(("tracked paths", BLACK.mix(0.6).stroke_width(2))),
        )?;
        draw_curves(
            &mut chart,
            segments(reference.iter().map(|q| (q[0], q[1])), &x, &y),
            BLUE.stroke_width(3),
            Some(("reference", BLUE.stroke_width(3))),
        )?;
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;

        let area = titled(
            &panels[2],
            &format!("{n_feat} feature sequences and their mean"),
        )?;
        let (xs, ys) = with_reference(&fig.features);
        let (mut chart, x, y) = plane_chart(&area, xs, ys)?;
        // The noisy readings as a light grey haze (thin lines, very transparent: their
        // density shows), the reference and the mean over the sequences on top.
        let haze = BLACK
            .mix(if n_feat > 20 { 0.012 } else { 0.15 })
            .stroke_width(1);
        draw_curves(
            &mut chart,
            fig.features
                .iter()
                .flat_map(|p| segments(p.iter().map(|q| (q[0], q[1])), &x, &y)),
            haze,
            Some(("feature sequences", BLACK.mix(0.3).stroke_width(1))),
        )?;
        // The mean still zig-zags a little: drawn as separate two-point pieces, since
        // plotters' mitred joins of a wide zig-zag polyline spike.
        let mean = mean_sequence(&fig.features);
        let pieces = segments(mean.iter().map(|q| (q[0], q[1])), &x, &y)
            .into_iter()
            .flat_map(|seg| seg.windows(2).map(|w| w.to_vec()).collect::<Vec<_>>());
        draw_curves(
            &mut chart,
            pieces,
            MEAN_COLOR.stroke_width(3),
            Some((
                &format!("mean of the {n_feat} at each step"),
                MEAN_COLOR.stroke_width(3),
            )),
        )?;
        // The reference on top of the mean (they nearly coincide).
        draw_curves(
            &mut chart,
            segments(reference.iter().map(|q| (q[0], q[1])), &x, &y),
            BLUE.stroke_width(2),
            Some(("reference", BLUE.stroke_width(2))),
        )?;
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        Ok(())
    }
}

/// The step-wise mean of equally long sequences of points (non-finite points left out
/// of their step's mean; a step with none is NaN, a gap in the drawn line).
pub fn mean_sequence(seqs: &[Vec<[f64; 2]>]) -> Vec<[f64; 2]> {
    let steps = seqs.iter().map(Vec::len).max().unwrap_or(0);
    (0..steps)
        .map(|t| {
            let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
            for p in seqs.iter().filter_map(|s| s.get(t)) {
                if p[0].is_finite() && p[1].is_finite() {
                    sx += p[0];
                    sy += p[1];
                    n += 1;
                }
            }
            if n == 0 {
                [f64::NAN; 2]
            } else {
                [sx / n as f64, sy / n as f64]
            }
        })
        .collect()
}

/// A chart of the plane, in metres, with equal aspect ratio.
fn plane_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    xs: (f64, f64),
    ys: (f64, f64),
) -> DrawResult<(Chart<'a, DB>, Axis, Axis)>
where
    DB::ErrorType: 'static,
{
    // The left label area is sized for a first guess of the y labels; the plot size then
    // follows exactly, and the ranges are widened to make the scales equal.
    let guess = Axis::linear(ys.0 - 0.5 * (xs.1 - xs.0), ys.1 + 0.5 * (xs.1 - xs.0));
    let (left, bottom) = label_areas(area, &guess.labels(), true)?;
    let (pw, ph) = plot_size(area, left, bottom, 0);
    let (x, y) = equal_aspect(xs, ys, pw, ph);
    let chart = build_chart(
        area,
        &ChartSpec {
            x: &x,
            y: &y,
            x_desc: Some("position p_x (m)"),
            y_desc: "position p_y (m)",
            left,
            bottom,
            right: 0,
            vmargin: MARGIN,
            top: 0,
            desc_size: DESC_SIZE,
        },
    )?;
    Ok((chart, x, y))
}

fn draw_policy_panel<DB: DrawingBackend>(
    panel: &DrawingArea<DB, Shift>,
    fig: &TeacherFigure,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let area = titled(panel, "Teacher (LQER): uₜ = Lₜ xₜ + lₜ")?;
    let time: Vec<f64> = (0..fig.gains.len().max(fig.offsets.len()))
        .map(|t| t as f64 * fig.dt)
        .collect();
    let t_end = time.last().copied().unwrap_or(1.0).max(fig.dt);
    let x = Axis::linear(0.0, t_end);

    // Gains: rows are the force components, columns the state (p_x, p_y, v_x, v_y); the
    // position and the velocity gains differ by an order of magnitude, so each gets its
    // own sub-panel, and the feed-forward terms a third.
    let (rows, cols) = fig.gains.first().map(|g| g.shape()).unwrap_or((0, 0));
    let half = if cols >= 2 { cols / 2 } else { cols };
    let entry = |t: usize, i: usize, j: usize| {
        fig.gains
            .get(t)
            .filter(|g| g.shape() == (rows, cols))
            .map(|g| g[(i, j)])
    };
    let group = |js: std::ops::Range<usize>| -> Vec<(usize, usize)> {
        (0..rows)
            .flat_map(|i| js.clone().map(move |j| (i, j)))
            .collect()
    };
    let pos_entries = group(0..half);
    let vel_entries = group(half..cols);
    let values = |es: &[(usize, usize)]| -> Vec<f64> {
        es.iter()
            .flat_map(|&(i, j)| (0..time.len()).filter_map(move |t| entry(t, i, j)))
            .collect()
    };
    let y_pos = Axis::fit(values(&pos_entries), 0.08, None, false);
    let y_vel = Axis::fit(values(&vel_entries), 0.08, None, false);
    let y_off = Axis::fit(
        fig.offsets.iter().flat_map(|o| o.iter().copied()),
        0.08,
        None,
        false,
    );

    // One left label area for all three, so the time axes line up, and a legend column.
    let mut left = 0;
    for y in [&y_pos, &y_vel, &y_off] {
        left = left.max(label_areas(&area, &y.labels(), false)?.0);
    }
    let legend_w = 150;
    let (_, x_area) = label_areas(&area, &[], true)?;
    let h = area.dim_in_pixel().1;
    let (vm, gap) = (5, 6);
    let sub = (h.saturating_sub(x_area + 3 * gap + 6 * vm)) / 3;
    let (top, rest) = area.split_vertically(sub + gap + 2 * vm);
    let (middle, bottom) = rest.split_vertically(sub + gap + 2 * vm);

    let names = ["p_x", "p_y", "v_x", "v_y"];
    let forces = ["u_x", "u_y"];
    let gain_name = |i: usize, j: usize| {
        format!(
            "∂{}/∂{}",
            forces.get(i).copied().unwrap_or("u"),
            names.get(j).copied().unwrap_or("x")
        )
    };
    for (sub_area, y, entries, desc) in [
        (&top, &y_pos, &pos_entries, "gain (N/m)"),
        (&middle, &y_vel, &vel_entries, "gain (N·s/m)"),
    ] {
        let mut chart = build_chart(
            sub_area,
            &ChartSpec {
                x: &x,
                y,
                x_desc: None,
                y_desc: desc,
                left,
                bottom: gap,
                right: legend_w,
                vmargin: vm,
                top: 0,
                desc_size: SUB_DESC_SIZE,
            },
        )?;
        let curves: Vec<Vec<(f64, f64)>> = entries
            .iter()
            .map(|&(i, j)| {
                (0..time.len())
                    .filter_map(|t| entry(t, i, j).map(|v| (time[t], v)))
                    .collect()
            })
            .collect();
        let styles: Vec<GainStyle> = (0..entries.len()).map(GainStyle::of).collect();
        for (k, (c, st)) in curves.iter().zip(&styles).enumerate() {
            draw_gain_curve(&mut chart, c, st, k, &x, y)?;
        }
        let same = coinciding(&curves, y.hi - y.lo);
        // Coinciding entries together, the later ones as "= name", then the note.
        let mut legend: Vec<GainLegendRow> = Vec::new();
        for k in 0..entries.len() {
            let members: Vec<usize> = match same[k] {
                None => vec![k],
                Some(first) if first == k => {
                    (k..entries.len()).filter(|&m| same[m] == Some(k)).collect()
                }
                Some(_) => continue,
            };
            for (r, &m) in members.iter().enumerate() {
                let (i, j) = entries[m];
                legend.push(GainLegendRow {
                    label: if r == 0 {
                        gain_name(i, j)
                    } else {
                        format!("= {}", gain_name(i, j))
                    },
                    style: styles[m],
                    note: members.len() > 1 && r + 1 == members.len(),
                });
            }
        }
        gain_legend(&chart, sub_area, &legend)?;
    }

    let mut chart = build_chart(
        &bottom,
        &ChartSpec {
            x: &x,
            y: &y_off,
            x_desc: Some("time t·Δt (s)"),
            y_desc: "lₜ (N)",
            left,
            bottom: x_area,
            right: legend_w,
            vmargin: vm,
            top: 0,
            desc_size: SUB_DESC_SIZE,
        },
    )?;
    let dims = fig.offsets.first().map(|o| o.len()).unwrap_or(0);
    let mut legend = Vec::new();
    for k in 0..dims {
        let color = if k == 0 { BLUE } else { LIGHT_BLUE };
        let name = format!("lₜ ({})", ["x", "y"].get(k).copied().unwrap_or("·"));
        let pts = fig
            .offsets
            .iter()
            .enumerate()
            .filter(|(_, o)| o.len() == dims)
            .map(|(t, o)| (time[t], o[k]));
        draw_curves(
            &mut chart,
            segments(pts, &x, &y_off),
            color.stroke_width(2),
            None,
        )?;
        legend.push((name, color.stroke_width(3)));
    }
    side_legend(&chart, &bottom, &legend)?;
    Ok(())
}

/// The look of one gain curve: a colour, solid or dashed, and a marker placed every
/// [`MARKER_EVERY`]-th of the horizon (each curve at its own phase, so that curves drawn
/// on top of each other still show every marker).
#[derive(Debug, Clone, Copy)]
struct GainStyle {
    color: RGBColor,
    dashed: bool,
    marker: Marker,
}

/// A curve's marker shape.
#[derive(Debug, Clone, Copy)]
enum Marker {
    Circle,
    Triangle,
    Square,
    Cross,
}

/// Four colours that differ in hue and lightness (colour-blind safe: blue, orange,
/// bluish green, vermilion-purple), for the entries of a gain sub-panel.
const GAIN_COLORS: [RGBColor; 4] = [
    RGBColor(0, 114, 178),
    RGBColor(230, 159, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
];
/// A marker every `1/MARKER_EVERY` of the horizon.
const MARKER_EVERY: usize = 8;

impl GainStyle {
    /// The style of the `k`-th entry of a sub-panel (row-major over `(force, state)`):
    /// entries `0` and `3` of a `2 × 2` block (the diagonal) solid, the others dashed.
    fn of(k: usize) -> Self {
        Self {
            color: GAIN_COLORS[k % GAIN_COLORS.len()],
            dashed: k % 4 == 1 || k % 4 == 2,
            marker: [
                Marker::Circle,
                Marker::Triangle,
                Marker::Square,
                Marker::Cross,
            ][k % 4],
        }
    }
}

/// For each curve, the index of the first curve it coincides with (itself included) if
/// it coincides with another one, else `None`. Two curves coincide when they are within
/// 0.5 % of the axis span `span` at every step: drawn on top of each other.
fn coinciding(curves: &[Vec<(f64, f64)>], span: f64) -> Vec<Option<usize>> {
    let tol = 0.005 * span.abs().max(f64::MIN_POSITIVE);
    let close = |a: &[(f64, f64)], b: &[(f64, f64)]| {
        a.len() == b.len() && a.iter().zip(b).all(|(p, q)| (p.1 - q.1).abs() <= tol)
    };
    let mut out = vec![None; curves.len()];
    for a in 0..curves.len() {
        if out[a].is_some() {
            continue;
        }
        for b in a + 1..curves.len() {
            if out[b].is_none() && close(&curves[a], &curves[b]) {
                out[a] = Some(a);
                out[b] = Some(a);
            }
        }
    }
    out
}

/// One gain curve `k`: its line (solid or dashed) and its markers.
fn draw_gain_curve<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    curve: &[(f64, f64)],
    st: &GainStyle,
    k: usize,
    x: &Axis,
    y: &Axis,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let line = st.color.stroke_width(2);
    for seg in segments(curve.iter().copied(), x, y) {
        if st.dashed {
            chart.draw_series(DashedLineSeries::new(seg, 9, 6, line))?;
        } else {
            chart.draw_series(LineSeries::new(seg, line))?;
        }
    }
    let every = (curve.len() / MARKER_EVERY).max(1);
    let phase = (every * (k % 4)) / 4 + every / 8;
    let marks = curve
        .iter()
        .skip(phase)
        .step_by(every)
        .map(|&(a, b)| (x.t(a), y.t(b)))
        .filter(|(u, v)| u.is_finite() && v.is_finite());
    for p in marks {
        draw_marker(chart.plotting_area(), p, st.marker, st.color)?;
    }
    Ok(())
}

/// Draws a marker of `shape` and `color` centred at `p` (in the area's coordinates).
fn draw_marker<DB: DrawingBackend, CT: CoordTranslate>(
    area: &DrawingArea<DB, CT>,
    p: CT::From,
    shape: Marker,
    color: RGBColor,
) -> DrawResult
where
    DB::ErrorType: 'static,
    CT::From: Clone + 'static,
{
    const R: i32 = 5;
    let at = || EmptyElement::<CT::From, DB>::at(p.clone());
    match shape {
        Marker::Circle => area.draw(&(at() + Circle::new((0, 0), R, color.filled())))?,
        Marker::Square => {
            area.draw(&(at() + Rectangle::new([(1 - R, 1 - R), (R - 1, R - 1)], color.filled())))?
        }
        Marker::Triangle => area.draw(
            &(at() + Polygon::new(vec![(0, -R - 1), (-R, R - 1), (R, R - 1)], color.filled())),
        )?,
        Marker::Cross => {
            let st = color.stroke_width(2);
            area.draw(
                &(at()
                    + PathElement::new(vec![(-R, -R), (R, R)], st)
                    + PathElement::new(vec![(-R, R), (R, -R)], st)),
            )?
        }
    }
    Ok(())
}

/// A row of a gain legend: the curve's sample and label, and whether a note that the
/// curves above coincide follows it.
struct GainLegendRow {
    label: String,
    style: GainStyle,
    note: bool,
}

/// The legend of a gain sub-panel, right of its plot: a sample (line, dashes, marker) and
/// the name of every entry; coinciding entries are listed together, the later ones as
/// `= name`, followed by "(curves coincide)".
fn gain_legend<DB: DrawingBackend>(
    chart: &Chart<'_, DB>,
    area: &DrawingArea<DB, Shift>,
    rows: &[GainLegendRow],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let (bx, by) = chart.plotting_area().get_base_pixel();
    let (pw, ph) = chart.plotting_area().dim_in_pixel();
    let (ax, ay) = area.get_base_pixel();
    let row = (LEGEND_SIZE * 1.3) as i32;
    let lines = rows.len() as i32 + rows.iter().filter(|r| r.note).count() as i32;
    let x0 = bx - ax + pw as i32 + 10;
    let mut yy = by - ay + ph as i32 / 2 - row * (lines - 1) / 2;
    for r in rows {
        let c = r.style.color;
        if r.style.dashed {
            for (a, b) in [(0, 9), (15, 24)] {
                area.draw(&PathElement::new(
                    vec![(x0 + a, yy), (x0 + b, yy)],
                    c.stroke_width(2),
                ))?;
            }
        } else {
            area.draw(&PathElement::new(
                vec![(x0, yy), (x0 + 24, yy)],
                c.stroke_width(2),
            ))?;
        }
        draw_marker(area, (x0 + 12, yy), r.style.marker, c)?;
        area.draw_text(
            &r.label,
            &text(LEGEND_SIZE).pos(Pos::new(HPos::Left, VPos::Center)),
            (x0 + 30, yy),
        )?;
        yy += row;
        if r.note {
            area.draw_text(
                "(curves coincide)",
                &text(NOTE_SIZE)
                    .color(&BLACK.mix(0.75))
                    .pos(Pos::new(HPos::Left, VPos::Center)),
                (x0 + 4, yy),
            )?;
            yy += row;
        }
    }
    Ok(())
}

/// A legend right of a chart's plotting area (in the space reserved by `right`),
/// vertically centred on it.
fn side_legend<DB: DrawingBackend>(
    chart: &Chart<'_, DB>,
    area: &DrawingArea<DB, Shift>,
    entries: &[(String, ShapeStyle)],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let (bx, by) = chart.plotting_area().get_base_pixel();
    let (pw, ph) = chart.plotting_area().dim_in_pixel();
    let (ax, ay) = area.get_base_pixel();
    let row = (LEGEND_SIZE * 1.35) as i32;
    let x0 = bx - ax + pw as i32 + 12;
    let y0 = by - ay + ph as i32 / 2 - row * (entries.len() as i32 - 1) / 2;
    for (k, (label, style)) in entries.iter().enumerate() {
        let y = y0 + k as i32 * row;
        area.draw(&PathElement::new(vec![(x0, y), (x0 + 24, y)], *style))?;
        area.draw_text(
            label,
            &text(LEGEND_SIZE).pos(Pos::new(HPos::Left, VPos::Center)),
            (x0 + 30, y),
        )?;
    }
    Ok(())
}

/// A panel's title, a little below the top edge; returns the area under it.
fn titled<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
) -> DrawResult<DrawingArea<DB, Shift>>
where
    DB::ErrorType: 'static,
{
    Ok(area.margin(8, 0, 0, 0).titled(title, title_text())?)
}

// ---------------------------------------------------------------------------------------
// Figure 3.

struct Fig3<'a> {
    figs: &'a [&'a StudentFigure],
    rows: &'a [Row],
}

/// The summary row of a student's cell (method, fixed `σ²`, `N`), if given.
fn row_of<'a>(rows: &'a [Row], s: &StudentFigure) -> Option<&'a Row> {
    rows.iter().find(|r| {
        !r.is_auto()
            && r.method == s.method
            && r.n == s.demos.len()
            && (r.sigma2 - s.sigma2).abs() <= 1e-12 * s.sigma2.abs()
    })
}

/// `"demonstrations 3, 17 and 42"`, or `"N = 20 demonstrations"` for more than 5.
fn demos_text(demos: &[usize]) -> String {
    match demos {
        [] => "no demonstration".into(),
        [one] => format!("demonstration {one}"),
        d if d.len() <= 5 => {
            let head: Vec<String> = d[..d.len() - 1].iter().map(|k| k.to_string()).collect();
            format!("demonstrations {} and {}", head.join(", "), d[d.len() - 1])
        }
        d => format!("N = {} demonstrations", d.len()),
    }
}

impl Figure for Fig3<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let rows = root.split_evenly((self.figs.len(), 1));
        for (s, row) in self.figs.iter().zip(rows.iter()) {
            let head = format!(
                "{}, σ² = {}, N = {}: the policy learned from {}",
                method_name(&s.method),
                format_sigma2(s.sigma2),
                s.demos.len(),
                demos_text(&s.demos)
            );
            let row = titled(row, &head)?;
            let (w, _) = row.dim_in_pixel();
            let (left, right) = row.split_horizontally(w / 2);

            let reference = reference_points(&s.reference);
            let (xs, ys) = bounds(
                s.paths
                    .iter()
                    .map(|p| p.as_slice())
                    .chain(std::iter::once(reference.as_slice())),
            );
            let area = subtitled(
                &left,
                &format!("its paths on the {} experiments", s.paths.len()),
            )?;
            let (mut chart, x, y) = plane_chart(&area, xs, ys)?;
            let thin = BLACK
                .mix(if s.paths.len() > 20 { 0.16 } else { 0.5 })
                .stroke_width(1);
            draw_curves(
                &mut chart,
                s.paths
                    .iter()
                    .flat_map(|p| segments(p.iter().map(|q| (q[0], q[1])), &x, &y)),
                thin,
                Some(("student's paths", BLACK.mix(0.6).stroke_width(2))),
            )?;
            draw_curves(
                &mut chart,
                segments(reference.iter().map(|q| (q[0], q[1])), &x, &y),
                BLUE.stroke_width(3),
                Some(("reference", BLUE.stroke_width(3))),
            )?;
            draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;

            // Right of the square plot, where no point can be.
            let mut notes = Vec::new();
            if let Some(ratio) = cost_ratio(s) {
                notes.push("this policy's ratio".to_string());
                notes.push(format!("of mean costs: {ratio:.4}"));
            }
            if let Some(r) = row_of(self.rows, s) {
                notes.push(String::new());
                notes.push("the table's mean over".to_string());
                notes.push(format!("{} subsets: {:.4}", r.subsets, r.ratio_mean));
            }
            let area = subtitled(&right, "its cost against the teacher's, per experiment")?;
            cost_scatter(&area, s, &notes)?;
        }
        Ok(())
    }
}

/// A panel's smaller title (under a row's title); returns the area under it.
fn subtitled<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    title: &str,
) -> DrawResult<DrawingArea<DB, Shift>>
where
    DB::ErrorType: 'static,
{
    Ok(area.margin(4, 0, 0, 0).titled(title, text(DESC_SIZE))?)
}

/// The cost scatter of figure 3, with `notes` (lines) right of its square plot.
fn cost_scatter<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    s: &StudentFigure,
    notes: &[String],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    // One axis for both, so the diagonal is y = x at 45° on a square plot.
    let ax = Axis::fit(
        s.student_costs.iter().chain(&s.teacher_costs).copied(),
        0.06,
        Some(20.0),
        false,
    );
    let (left, bottom) = label_areas(area, &ax.labels(), true)?;
    let (pw, ph) = plot_size(area, left, bottom, 0);
    // A square plot: trim the longer side.
    let (right, top) = (pw.saturating_sub(ph), ph.saturating_sub(pw));
    let mut chart = build_chart(
        area,
        &ChartSpec {
            x: &ax,
            y: &ax,
            x_desc: Some("teacher's cost J"),
            y_desc: "student's cost J",
            left,
            bottom,
            right,
            vmargin: MARGIN,
            top,
            desc_size: DESC_SIZE,
        },
    )?;
    chart
        .draw_series(LineSeries::new(
            vec![(ax.t_lo(), ax.t_lo()), (ax.t_hi(), ax.t_hi())],
            BLACK.stroke_width(2),
        ))?
        .label("y = x (same cost)")
        .legend(line_legend(BLACK.to_rgba(), 2));
    let demos: std::collections::HashSet<usize> = s.demos.iter().copied().collect();
    let point = |i: usize| {
        let (u, v) = (ax.t(s.teacher_costs[i]), ax.t(s.student_costs[i]));
        (u.is_finite() && v.is_finite()).then_some((u, v))
    };
    let others: Vec<(f64, f64)> = (0..s.teacher_costs.len())
        .filter(|i| !demos.contains(i))
        .filter_map(point)
        .collect();
    let marked: Vec<(f64, f64)> = (0..s.teacher_costs.len())
        .filter(|i| demos.contains(i))
        .filter_map(point)
        .collect();
    chart
        .draw_series(
            others
                .iter()
                .map(|p| Circle::new(*p, 4, BLACK.stroke_width(1))),
        )?
        .label("experiment")
        .legend(|(x, y)| Circle::new((x + 12, y), 4, BLACK.stroke_width(1)));
    if !marked.is_empty() {
        chart
            .draw_series(
                marked
                    .iter()
                    .map(|p| Circle::new(*p, 5, TEACHER_RED.filled())),
            )?
            .label("demonstration")
            .legend(|(x, y)| Circle::new((x + 12, y), 5, TEACHER_RED.filled()));
    }
    draw_legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    // Which side is which, in the upper-left corner.
    let (x0, y0) = chart.plotting_area().get_base_pixel();
    let (ax, ay) = area.get_base_pixel();
    area.draw_text(
        "above the diagonal: teacher better",
        &text(LEGEND_SIZE).color(&BLACK.mix(0.7)),
        (x0 - ax + 10, y0 - ay + 8),
    )?;
    let (pw, _) = chart.plotting_area().dim_in_pixel();
    let line_h = (LEGEND_SIZE * 1.3) as i32;
    for (k, note) in notes.iter().enumerate() {
        area.draw_text(
            note,
            &text(LEGEND_SIZE),
            (x0 - ax + pw as i32 + 14, y0 - ay + 4 + k as i32 * line_h),
        )?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Figure 4.

struct Fig4<'a> {
    fig: &'a SweepFigure,
    teacher_ratio: f64,
}

impl Figure for Fig4<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let ns = self.sample_sizes();
        let x = self.sigma2_axis();
        let y = self.ratio_axis();
        let (w, _) = root.dim_in_pixel();
        let (plots, legend) = root.split_horizontally(w - 210);
        let panels = plots.split_evenly((1, 2));
        for (method, panel) in [("vanilla", &panels[0]), ("natural", &panels[1])] {
            self.draw_panel(panel, method, &x, &y, &ns)?;
        }
        let auto = self.fig.rows.iter().any(|r| r.is_auto());
        draw_fig4_legend(&legend, &ns, auto)
    }
}

/// The colour of the curve of `N = n` among the sample sizes `ns`.
fn color_of(ns: &[usize], n: usize) -> RGBColor {
    PALETTE[ns.iter().position(|m| *m == n).unwrap_or(0) % PALETTE.len()]
}

/// The band of a row: ±1 s.d. around the mean ratio, within its min–max.
fn ratio_band(r: &Row) -> (f64, f64) {
    let lo = (r.ratio_mean - r.ratio_std).max(r.ratio_min);
    let hi = (r.ratio_mean + r.ratio_std).min(r.ratio_max);
    (
        if lo.is_finite() { lo } else { r.ratio_mean },
        if hi.is_finite() { hi } else { r.ratio_mean },
    )
}

impl Fig4<'_> {
    /// The numbers of demonstrations `N` of the sweep, ascending.
    fn sample_sizes(&self) -> Vec<usize> {
        let mut ns: Vec<usize> = self.fig.rows.iter().map(|r| r.n).collect();
        ns.sort_unstable();
        ns.dedup();
        ns
    }

    /// The shared logarithmic `σ²` axis of both panels.
    fn sigma2_axis(&self) -> Axis {
        let x = Axis::fit(
            self.fig.rows.iter().map(|r| r.sigma2).filter(|v| *v > 0.0),
            0.06,
            Some(1.0),
            true,
        );
        if x.log {
            x
        } else {
            Axis::log(x.lo.max(1e-12), x.hi.max(1e-12), true)
        }
    }

    /// The ratio axis both panels share (so that the methods compare at a glance): every
    /// mean and band of either method and the teacher's line; logarithmic over a factor
    /// of 20.
    fn ratio_axis(&self) -> Axis {
        let values = self
            .fig
            .rows
            .iter()
            .filter(|r| r.method == "vanilla" || r.method == "natural")
            .flat_map(|r| {
                let (lo, hi) = ratio_band(r);
                [r.ratio_mean, lo, hi]
            })
            .chain(std::iter::once(self.teacher_ratio));
        Axis::fit(values, 0.06, Some(20.0), false)
    }

    /// One method's panel: the bands, the teacher's line, one curve per `N`.
    fn draw_panel<DB: DrawingBackend>(
        &self,
        panel: &DrawingArea<DB, Shift>,
        method: &str,
        x: &Axis,
        y: &Axis,
        ns: &[usize],
    ) -> DrawResult
    where
        DB::ErrorType: 'static,
    {
        let mine: Vec<&Row> = self
            .fig
            .rows
            .iter()
            .filter(|r| r.method == method)
            .collect();
        let area = titled(
            panel,
            &format!("{}: cost relative to the teacher", method_name(method)),
        )?;
        let (left, bottom) = label_areas(&area, &y.labels(), true)?;
        let mut chart = build_chart(
            &area,
            &ChartSpec {
                x,
                y,
                x_desc: Some("prior variance σ²"),
                y_desc: "mean cost / teacher's mean cost",
                left,
                bottom,
                right: 0,
                vmargin: MARGIN,
                top: 0,
                desc_size: DESC_SIZE,
            },
        )?;
        let mut by_n: BTreeMap<usize, Vec<&Row>> = BTreeMap::new();
        for r in mine.iter().filter(|r| !r.is_auto()) {
            by_n.entry(r.n).or_default().push(r);
        }
        for list in by_n.values_mut() {
            list.sort_by(|a, b| a.sigma2.total_cmp(&b.sigma2));
        }
        // Bands first, under every curve.
        draw_ratio_bands(&mut chart, &by_n, x, y, ns)?;
        chart.draw_series(LineSeries::new(
            vec![
                (x.t_lo(), y.t(self.teacher_ratio)),
                (x.t_hi(), y.t(self.teacher_ratio)),
            ],
            TEACHER_RED.stroke_width(3),
        ))?;
        draw_ratio_curves(&mut chart, &by_n, x, y, ns)?;
        draw_auto_marks(&mut chart, &mine, x, y, ns)?;
        if mine.is_empty() {
            let (pw, ph) = chart.plotting_area().dim_in_pixel();
            let (bx, by) = chart.plotting_area().get_base_pixel();
            let (ax, ay) = area.get_base_pixel();
            area.draw_text(
                "no data",
                &text(DESC_SIZE).pos(Pos::new(HPos::Center, VPos::Center)),
                (bx - ax + pw as i32 / 2, by - ay + ph as i32 / 3),
            )?;
        }
        Ok(())
    }
}

/// The opacity of figure 4's bands (outlined in the curve's colour as well).
const BAND_ALPHA: f64 = 0.25;

/// The ±1 s.d. band of every `N` as a filled, outlined polygon over `σ²`.
fn draw_ratio_bands<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    by_n: &BTreeMap<usize, Vec<&Row>>,
    x: &Axis,
    y: &Axis,
    ns: &[usize],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    for (n, list) in by_n {
        let upper = list.iter().map(|r| (x.t(r.sigma2), y.t(ratio_band(r).1)));
        let lower = list
            .iter()
            .rev()
            .map(|r| (x.t(r.sigma2), y.t(ratio_band(r).0)));
        let poly: Vec<(f64, f64)> = upper
            .chain(lower)
            .filter(|(a, b)| a.is_finite() && b.is_finite())
            .collect();
        if poly.len() >= 3 {
            let c = color_of(ns, *n);
            chart.draw_series(std::iter::once(Polygon::new(
                poly.clone(),
                c.mix(BAND_ALPHA).filled(),
            )))?;
            // Outlined, so that overlapping bands stay apart.
            let mut outline = poly;
            outline.push(outline[0]);
            chart.draw_series(LineSeries::new(outline, c.mix(0.7).stroke_width(1)))?;
        }
    }
    Ok(())
}

/// The mean ratio of every `N` against `σ²`, a line with a dot per prior variance.
fn draw_ratio_curves<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    by_n: &BTreeMap<usize, Vec<&Row>>,
    x: &Axis,
    y: &Axis,
    ns: &[usize],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    for (n, list) in by_n {
        let c = color_of(ns, *n);
        let pts: Vec<(f64, f64)> = list
            .iter()
            .map(|r| (x.t(r.sigma2), y.t(r.ratio_mean)))
            .filter(|(a, b)| a.is_finite() && b.is_finite())
            .collect();
        chart.draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))?;
        chart.draw_series(pts.iter().map(|p| Circle::new(*p, 5, c.filled())))?;
    }
    Ok(())
}

/// The evidence-tuned rows (`"sigma2": "auto"`): a triangle per `N` at the geometric mean
/// of the tuned `σ²` and the row's mean ratio, in the colour of its `N`, edged in black.
fn draw_auto_marks<'a, DB: DrawingBackend + 'a>(
    chart: &mut Chart<'a, DB>,
    rows: &[&Row],
    x: &Axis,
    y: &Axis,
    ns: &[usize],
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    for r in rows.iter().filter(|r| r.is_auto()) {
        let p = (x.t(r.sigma2), y.t(r.ratio_mean));
        if !(p.0.is_finite() && p.1.is_finite()) {
            continue;
        }
        chart.draw_series(std::iter::once(TriangleMarker::new(p, 13, BLACK.filled())))?;
        chart.draw_series(std::iter::once(TriangleMarker::new(
            p,
            9,
            color_of(ns, r.n).filled(),
        )))?;
    }
    Ok(())
}

/// One legend for both panels, in its own column: the `N`s, the teacher, the bands and
/// (if `auto`) the evidence-tuned marks.
fn draw_fig4_legend<DB: DrawingBackend>(
    legend: &DrawingArea<DB, Shift>,
    ns: &[usize],
    auto: bool,
) -> DrawResult
where
    DB::ErrorType: 'static,
{
    let top = 60;
    let row_h = 30;
    let label = |s: &str, yy: i32| {
        legend.draw_text(
            s,
            &text(LEGEND_SIZE).pos(Pos::new(HPos::Left, VPos::Center)),
            (54, yy),
        )
    };
    for (k, n) in ns.iter().enumerate() {
        let c = color_of(ns, *n);
        let yy = top + k as i32 * row_h;
        legend.draw(&PathElement::new(
            vec![(10, yy), (44, yy)],
            c.stroke_width(2),
        ))?;
        legend.draw(&Circle::new((27, yy), 5, c.filled()))?;
        label(&format!("N = {n}"), yy)?;
    }
    let yy = top + ns.len() as i32 * row_h;
    legend.draw(&PathElement::new(
        vec![(10, yy), (44, yy)],
        TEACHER_RED.stroke_width(3),
    ))?;
    label("LQER (teacher)", yy)?;
    let yy = yy + row_h;
    legend.draw(&Rectangle::new(
        [(10, yy - 8), (44, yy + 8)],
        BLACK.mix(BAND_ALPHA).filled(),
    ))?;
    legend.draw(&Rectangle::new(
        [(10, yy - 8), (44, yy + 8)],
        BLACK.mix(0.7).stroke_width(1),
    ))?;
    label("±1 s.d. over", yy)?;
    label("the subsets", yy + 22)?;
    label("(within min–max)", yy + 44)?;
    if auto {
        let yy = yy + 44 + row_h + 8;
        legend.draw(&TriangleMarker::new((27, yy), 13, BLACK.filled()))?;
        legend.draw(&TriangleMarker::new((27, yy), 9, WHITE.filled()))?;
        label("σ² tuned per subset", yy)?;
        label("by the evidence", yy + 22)?;
        label("(at the geom. mean)", yy + 44)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels() {
        assert_eq!(superscript(-12), "⁻¹²");
        assert_eq!(scientific(2.0e5), "2×10⁵");
        assert_eq!(scientific(1.0e4), "10⁴");
        assert_eq!(scientific(-1.5e-3), "−1.5×10⁻³");
        assert_eq!(format_sigma2(1e4), "10⁴");
        assert_eq!(format_sigma2(1.0), "10⁰");
        let a = Axis::linear(-3.2, 7.9);
        assert_eq!(a.labels(), ["−2", "0", "2", "4", "6"]);
        let l = Axis::log(0.5, 3000.0, false);
        assert_eq!(l.labels(), ["1", "10", "100", "1000"]);
        assert_eq!(
            Axis::log(0.5, 30000.0, false).labels(),
            ["1", "10", "100", "1000", "10⁴"]
        );
        let l = Axis::log(1.1, 3.9, false);
        assert_eq!(l.labels(), ["2", "3"]);
        let l = Axis::log(1e-1, 1e7, true);
        assert_eq!(l.major.len(), 9);
        assert_eq!(l.label(4.0), "10⁴");
        assert_eq!(
            Axis::log(1e-10, 1e10, true).labels(),
            ["10⁻⁹", "10⁻⁶", "10⁻³", "10⁰", "10³", "10⁶", "10⁹"]
        );
    }

    #[test]
    /// A range that pads past the largest double (σ² up to 1e300 in a sweep) gives a
    /// finite axis with its dozens of ticks, not an endless loop over decades.
    fn log_axis_of_an_extreme_range_is_finite() {
        let x = Axis::fit([1e4, 1e300], 0.06, Some(1.0), true);
        assert!(x.log && x.hi.is_finite() && x.hi >= 1e300);
        let y = Axis::log(1e4, f64::INFINITY, true);
        assert!(y.hi.is_finite() && y.lo == 1e4);
    }

    #[test]
    fn fit_and_aspect() {
        assert!(Axis::fit([1.0, 100.0], 0.0, Some(20.0), false).log);
        assert!(!Axis::fit([1.0, 10.0], 0.0, Some(20.0), false).log);
        assert!(!Axis::fit([-1.0, 100.0], 0.0, Some(20.0), false).log);
        let (x, y) = equal_aspect((-1.0, 1.0), (-0.5, 0.5), 400, 400);
        assert!(((x.hi - x.lo) - (y.hi - y.lo)).abs() < 1e-12);
        assert!(x.lo <= -1.0 && y.lo <= -1.0);
    }
}
