//! Figures 2–4 from synthetic inputs shaped like the paper's (T = 1000, 100 experiments,
//! a 7 σ² × 7 N × 2 methods sweep): each writes a valid PNG of the advertised size and an
//! SVG with its title, atomically (no temporary file left behind).

use std::path::{Path, PathBuf};

use apcd_experiment::figures::{
    cost_ratio, figure2, figure3, figure3_with_rows, figure4, mean_sequence, FigureError,
    StudentFigure, SweepFigure, FIGURE2_SIZE, FIGURE3_SIZE, FIGURE4_SIZE,
};
use apcd_experiment::report::{Results, TeacherSummary};

// The example's generators (its `main` is unused here).
#[allow(dead_code)]
#[path = "../../examples/figures_demo.rs"]
mod demo;

/// Width and height from the IHDR chunk, after checking the PNG signature.
fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert!(bytes.len() > 33, "PNG too short: {} bytes", bytes.len());
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "not a PNG signature");
    assert_eq!(&bytes[12..16], b"IHDR", "first chunk is not IHDR");
    let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
    (w, h)
}

/// Decoded RGB(A) pixels: (width, height, channels, data).
fn decode(path: &Path) -> (u32, u32, usize, Vec<u8>) {
    let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.width, info.height, info.color_type.samples(), buf)
}

/// Dark pixels in a rectangle: text and lines are black-ish on white.
fn dark_pixels(path: &Path, x: std::ops::Range<u32>, y: std::ops::Range<u32>) -> usize {
    let (w, _, c, data) = decode(path);
    let mut n = 0;
    for yy in y {
        for xx in x.clone() {
            let i = (yy * w + xx) as usize * c;
            if data[i] < 100 && data[i + 1] < 100 && data[i + 2] < 100 {
                n += 1;
            }
        }
    }
    n
}

fn files_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// The common checks: the two paths, the PNG's size, white corners and rendered title text,
/// the SVG's title, and nothing else in the directory.
fn check(files: &[PathBuf], dir: &Path, stem: &str, size: (u32, u32), titles: &[&str]) {
    assert_eq!(
        files,
        [
            dir.join(format!("{stem}.png")),
            dir.join(format!("{stem}.svg"))
        ]
    );
    let png = std::fs::read(&files[0]).unwrap();
    assert!(png.len() > 10_000, "{stem}.png is only {} bytes", png.len());
    assert_eq!(png_size(&png), size);
    let (w, h, c, data) = decode(&files[0]);
    assert_eq!((w, h), size);
    assert!(
        data[..c].iter().take(3).all(|&v| v == 255),
        "background is not white"
    );
    // The titles are dark text in the top strip.
    assert!(
        dark_pixels(&files[0], 0..w, 0..40) > 500,
        "{stem}: no title text drawn"
    );
    let svg = std::fs::read_to_string(&files[1]).unwrap();
    assert!(svg.contains("<svg"), "{stem}.svg is not SVG");
    // Text content as written, before XML escaping.
    let svg = svg
        .replace("&apos;", "'")
        .replace("&quot;", "\"")
        .replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&amp;", "&");
    assert!(
        svg.trim_end().ends_with("</svg>"),
        "{stem}.svg is truncated"
    );
    for t in titles {
        assert!(svg.contains(t), "{stem}.svg lacks {t:?}");
    }
    let mut expected: Vec<String> = files
        .iter()
        .map(|f| f.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    expected.sort();
    let present: Vec<String> = files_in(dir)
        .into_iter()
        .filter(|f| f.starts_with(stem) || f.starts_with('.'))
        .collect();
    assert_eq!(present, expected, "temporary files left behind");
}

#[test]
fn synthetic_inputs_have_the_papers_shapes() {
    let (teacher, costs) = demo::synthetic_teacher();
    assert_eq!(teacher.gains.len(), 1001);
    assert_eq!(teacher.gains[0].shape(), (2, 4));
    assert_eq!(
        (teacher.offsets.len(), teacher.reference.len()),
        (1001, 1001)
    );
    assert_eq!(
        (teacher.paths.len(), teacher.features.len(), costs.len()),
        (100, 100, 100)
    );
    assert!(teacher
        .paths
        .iter()
        .chain(&teacher.features)
        .all(|p| p.len() == 1001));
    let students = demo::synthetic_students(&costs);
    assert_eq!(students.len(), 2);
    let sweep = demo::synthetic_sweep();
    assert_eq!(sweep.rows.len(), 2 * 7 * 7);
}

#[test]
fn figure2_writes_png_and_svg() {
    let dir = tempfile::tempdir().unwrap();
    let (teacher, _) = demo::synthetic_teacher();
    let files = figure2(&teacher, dir.path()).unwrap();
    check(
        &files,
        dir.path(),
        "figure2",
        FIGURE2_SIZE,
        &[
            "Teacher (LQER)",
            "100 tracked paths",
            "100 feature sequences and their mean",
            "mean of the 100 at each step",
            "time t·Δt (s)",
            "position p_x (m)",
        ],
    );
    assert_eq!(files_in(dir.path()).len(), 2);
    // Drawing again replaces the files.
    let again = figure2(&teacher, dir.path()).unwrap();
    assert_eq!(again, files);
    assert_eq!(files_in(dir.path()).len(), 2);
}

#[test]
fn figure3_writes_png_and_svg() {
    let dir = tempfile::tempdir().unwrap();
    let (_, costs) = demo::synthetic_teacher();
    let students = demo::synthetic_students(&costs);
    // Given natural first, it still draws vanilla on top.
    assert_eq!(students[0].method, "natural");
    let files = figure3(&students, dir.path()).unwrap();
    check(
        &files,
        dir.path(),
        "figure3",
        FIGURE3_SIZE,
        &[
            "V-APCD, σ² = 10⁴, N = 3",
            "N-APCD, σ² = 10⁴, N = 3",
            "teacher's cost J",
            "student's cost J",
        ],
    );
    let svg = std::fs::read_to_string(&files[1]).unwrap();
    assert!(
        svg.find("V-APCD").unwrap() < svg.find("N-APCD").unwrap(),
        "vanilla is not the first row"
    );
}

#[test]
fn figure3_log_axes_and_one_student() {
    let dir = tempfile::tempdir().unwrap();
    let (_, costs) = demo::synthetic_teacher();
    let mut s: StudentFigure = demo::synthetic_students(&costs).remove(1);
    // Costs over two decades: logarithmic axes, labelled in powers of ten.
    s.student_costs = s
        .teacher_costs
        .iter()
        .enumerate()
        .map(|(i, c)| c * 10f64.powf(i as f64 / 50.0))
        .collect();
    s.student_costs[7] = f64::NAN; // a failed run is left out, not fatal
    let files = figure3(std::slice::from_ref(&s), dir.path()).unwrap();
    check(
        &files,
        dir.path(),
        "figure3",
        FIGURE3_SIZE,
        &["V-APCD", "10⁶"],
    );
}

#[test]
fn figure4_writes_png_and_svg() {
    let dir = tempfile::tempdir().unwrap();
    let sweep = demo::synthetic_sweep();
    let files = figure4(&sweep, 1.0, dir.path()).unwrap();
    let mut titles = vec![
        "V-APCD",
        "N-APCD",
        "prior variance σ²",
        "mean cost / teacher's mean cost",
        "LQER",
        "10⁶",
    ];
    let legends: Vec<String> = [1, 2, 3, 5, 10, 20, 50]
        .iter()
        .map(|n| format!("N = {n}"))
        .collect();
    titles.extend(legends.iter().map(|s| s.as_str()));
    check(&files, dir.path(), "figure4", FIGURE4_SIZE, &titles);
    // The legend column shows every N: its text is drawn.
    let (w, h) = FIGURE4_SIZE;
    assert!(dark_pixels(&files[0], w - 200..w, 40..h / 2) > 1000);
}

#[test]
fn figure4_with_missing_methods_and_odd_rows() {
    let dir = tempfile::tempdir().unwrap();
    let mut sweep = demo::synthetic_sweep();
    sweep.rows.retain(|r| r.method == "natural" && r.n <= 3);
    sweep.rows[0].ratio_mean = f64::NAN;
    sweep.rows[1].ratio_std = f64::INFINITY;
    let files = figure4(&sweep, 1.0, dir.path()).unwrap();
    check(
        &files,
        dir.path(),
        "figure4",
        FIGURE4_SIZE,
        &["no data", "N = 2"],
    );
    let empty = SweepFigure { rows: vec![] };
    figure4(&empty, 1.0, dir.path()).unwrap();
}

#[test]
fn errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    assert!(matches!(
        figure3(&[], dir.path()),
        Err(FigureError::Input {
            figure: "figure3",
            ..
        })
    ));
    assert!(matches!(
        figure4(&SweepFigure { rows: vec![] }, 0.0, dir.path()),
        Err(FigureError::Input {
            figure: "figure4",
            ..
        })
    ));
    let (_, costs) = demo::synthetic_teacher();
    let mut s = demo::synthetic_students(&costs).remove(0);
    s.teacher_costs.pop();
    assert!(matches!(
        figure3(&[s], dir.path()),
        Err(FigureError::Input { .. })
    ));
    // A directory that cannot be made: a file stands in the way.
    let blocker = dir.path().join("blocker");
    std::fs::write(&blocker, b"x").unwrap();
    let target = blocker.join("figures");
    let e = figure4(&demo::synthetic_sweep(), 1.0, &target).unwrap_err();
    assert!(matches!(e, FigureError::Io { .. }), "{e:?}");
    assert!(e.to_string().contains("blocker"), "{e}");
    assert_eq!(files_in(dir.path()), ["blocker"]);
}

#[test]
fn creates_missing_directories() {
    let dir = tempfile::tempdir().unwrap();
    let nested = dir.path().join("a").join("b");
    let files = figure4(&demo::synthetic_sweep(), 1.0, &nested).unwrap();
    assert!(files.iter().all(|f| f.exists() && f.starts_with(&nested)));
}

// ---------------------------------------------------------------------------------------
// What the figures say, read back from the SVG (element by element, in drawing order).

/// One SVG element: its tag, its attributes (raw) and, for `<text>`, its unescaped text.
#[derive(Debug)]
struct El {
    tag: String,
    attrs: String,
    text: String,
}

impl El {
    fn attr(&self, name: &str) -> Option<&str> {
        let key = format!(" {name}=\"");
        let i = self.attrs.find(&key)? + key.len();
        let j = self.attrs[i..].find('"')? + i;
        Some(&self.attrs[i..j])
    }

    fn num(&self, name: &str) -> f64 {
        self.attr(name).unwrap().parse().unwrap()
    }
}

fn unescape(s: &str) -> String {
    s.replace("&apos;", "'")
        .replace("&quot;", "\"")
        .replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&amp;", "&")
}

/// The `<polyline>`, `<polygon>` and `<text>` elements of an SVG file, in order.
fn elements(path: &Path) -> Vec<El> {
    let svg = std::fs::read_to_string(path).unwrap();
    let mut out = Vec::new();
    let mut rest = svg.as_str();
    while let Some(i) = rest.find('<') {
        rest = &rest[i + 1..];
        let end = rest.find('>').unwrap();
        let head = &rest[..end];
        let tag: String = head
            .chars()
            .take_while(|c| c.is_ascii_alphabetic())
            .collect();
        let mut text = String::new();
        if tag == "text" {
            let close = rest.find("</text>").unwrap();
            text = unescape(rest[end + 1..close].trim());
        }
        if ["polyline", "polygon", "text"].contains(&tag.as_str()) {
            out.push(El {
                tag,
                attrs: head.to_string(),
                text,
            });
        }
        rest = &rest[end + 1..];
    }
    out
}

/// The legend rows of figure 2's gain sub-panels: (label, colour of the nearest sample
/// line drawn before it, its y position).
fn gain_legend(els: &[El]) -> Vec<(String, String, f64)> {
    let mut out = Vec::new();
    for (k, e) in els.iter().enumerate() {
        if e.tag == "text" && e.text.trim_start_matches("= ").starts_with('∂') {
            let sample = els[..k].iter().rev().find(|p| p.tag == "polyline").unwrap();
            out.push((
                e.text.clone(),
                sample.attr("stroke").unwrap().to_string(),
                e.num("y"),
            ));
        }
    }
    out
}

#[test]
fn figure2_gain_curves_differ_and_coinciding_ones_are_said_to() {
    let (mut teacher, _) = demo::synthetic_teacher();
    // As the paper's LQER gains do: ∂u_x/∂p_y = ∂u_y/∂p_x (a symmetric position block).
    for g in &mut teacher.gains {
        g[(1, 0)] = g[(0, 1)];
    }
    for (case, symmetric) in [(&demo::synthetic_teacher().0, false), (&teacher, true)] {
        let dir = tempfile::tempdir().unwrap();
        let files = figure2(case, dir.path()).unwrap();
        let els = elements(&files[1]);
        let legend = gain_legend(&els);
        let names: Vec<String> = legend
            .iter()
            .map(|(l, _, _)| l.trim_start_matches("= ").to_string())
            .collect();
        let mut want = vec![];
        for d in ["p", "v"] {
            for f in ["x", "y"] {
                for s in ["x", "y"] {
                    want.push(format!("∂u_{f}/∂{d}_{s}"));
                }
            }
        }
        let mut sorted = names.clone();
        sorted.sort();
        want.sort();
        assert_eq!(sorted, want, "symmetric: {symmetric}");
        // Within each sub-panel (position: the upper four rows), four different colours,
        // and every legend colour is drawn as a curve too.
        let mut rows = legend.clone();
        rows.sort_by(|a, b| a.2.total_cmp(&b.2));
        for panel in rows.chunks(4) {
            let mut colours: Vec<&str> = panel.iter().map(|(_, c, _)| c.as_str()).collect();
            colours.sort();
            colours.dedup();
            assert_eq!(colours.len(), 4, "{panel:?}");
            for c in colours {
                let drawn = els
                    .iter()
                    .filter(|e| e.tag == "polyline" && e.attr("stroke") == Some(c))
                    .count();
                assert!(drawn > 2, "colour {c} has no curve ({drawn} polylines)");
            }
        }
        let notes = els
            .iter()
            .filter(|e| e.tag == "text" && e.text == "(curves coincide)")
            .count();
        let merged: Vec<&String> = legend
            .iter()
            .map(|(l, _, _)| l)
            .filter(|l| l.starts_with("= "))
            .collect();
        if symmetric {
            assert_eq!(notes, 1);
            assert_eq!(merged.len(), 1);
            // The two coinciding entries are listed together, the second as "= name".
            let i = legend
                .iter()
                .position(|(l, _, _)| l.starts_with("= "))
                .unwrap();
            let pair = [&legend[i - 1].0, &legend[i].0];
            assert!(
                pair == [&"∂u_x/∂p_y".to_string(), &"= ∂u_y/∂p_x".to_string()],
                "{pair:?}"
            );
        } else {
            assert_eq!((notes, merged.len()), (0, 0), "{legend:?}");
        }
    }
}

#[test]
fn figure2_draws_the_mean_of_the_features() {
    let seqs = vec![
        vec![[0.0, 1.0], [2.0, 2.0], [f64::NAN, 0.0]],
        vec![[2.0, 3.0], [4.0, -2.0], [1.0, 5.0]],
    ];
    let m = mean_sequence(&seqs);
    assert_eq!(m[0], [1.0, 2.0]);
    assert_eq!(m[1], [3.0, 0.0]);
    assert_eq!(m[2], [1.0, 5.0]);
    // The features are drawn light, the mean in a colour of its own and wide.
    let dir = tempfile::tempdir().unwrap();
    let (teacher, _) = demo::synthetic_teacher();
    let files = figure2(&teacher, dir.path()).unwrap();
    let els = elements(&files[1]);
    let thin: Vec<&El> = els
        .iter()
        .filter(|e| e.tag == "polyline" && e.attr("stroke") == Some("#000000"))
        .filter(|e| e.attr("points").unwrap().split(' ').count() > 500)
        .collect();
    // 100 paths and 100 feature sequences of 1001 points.
    assert!(thin.len() >= 200, "{}", thin.len());
    let features = &thin[thin.len() - 100..];
    assert!(features
        .iter()
        .all(|e| e.num("opacity") <= 0.05 && e.num("stroke-width") <= 1.0));
    let mean: Vec<&El> = els
        .iter()
        .filter(|e| e.tag == "polyline" && e.attr("stroke") == Some("#D55E00"))
        .collect();
    assert!(mean.len() >= 1000, "{}", mean.len());
    assert!(mean
        .iter()
        .all(|e| e.num("stroke-width") >= 3.0 && e.num("opacity") == 1.0));
}

/// The table's ratio column of the fixed-`σ²` row `(method, sigma2 as printed, n)`.
fn table_ratio(table: &str, method: &str, sigma2: &str, n: usize) -> String {
    for line in table.lines() {
        let cols: Vec<&str> = line.split_whitespace().collect();
        if cols.len() >= 5 && cols[0] == method && cols[1] == sigma2 && cols[2] == n.to_string() {
            return cols[4].to_string();
        }
    }
    panic!("no row {method} {sigma2} {n} in\n{table}");
}

#[test]
fn figure3_titles_name_the_subset_and_give_the_tables_mean() {
    let (_, costs) = demo::synthetic_teacher();
    let students = demo::synthetic_students(&costs);
    let sweep = demo::synthetic_sweep();
    let results = Results {
        teacher: TeacherSummary {
            mean_cost: 1.0,
            certainty_equivalent: 1.0,
        },
        rows: sweep.rows.clone(),
    };
    let table = results.table();
    let dir = tempfile::tempdir().unwrap();
    let files = figure3_with_rows(&students, &sweep.rows, dir.path()).unwrap();
    let texts: Vec<String> = elements(&files[1]).into_iter().map(|e| e.text).collect();
    for s in &students {
        // This policy's own ratio of mean costs, from the costs themselves.
        let own = s.student_costs.iter().sum::<f64>() / s.teacher_costs.iter().sum::<f64>();
        assert!((cost_ratio(s).unwrap() - own).abs() <= 1e-12 * own);
        let p = sweep
            .rows
            .iter()
            .find(|r| r.method == s.method && r.n == 3 && r.sigma2 == 1e4)
            .unwrap()
            .subsets;
        let name = if s.method == "vanilla" {
            "V-APCD"
        } else {
            "N-APCD"
        };
        let want = [
            format!("{name}, σ² = 10⁴, N = 3: the policy learned from demonstrations 3, 17 and 41"),
            "this policy's ratio".to_string(),
            format!("of mean costs: {own:.4}"),
            "the table's mean over".to_string(),
            format!("{p} subsets: {}", table_ratio(&table, &s.method, "1e4", 3)),
        ];
        for w in &want {
            assert!(texts.contains(w), "{w:?} not in {texts:?}");
        }
    }
    // Without the table's rows it gives the policy's own ratio only, labelled as such.
    let files = figure3(&students, dir.path()).unwrap();
    let texts: Vec<String> = elements(&files[1]).into_iter().map(|e| e.text).collect();
    assert!(texts.iter().any(|t| t.starts_with("of mean costs: ")));
    assert!(!texts
        .iter()
        .any(|t| t.contains("mean over") || t.contains("mean ratio")));
}

/// Tick labels with their heights.
type Ticks = Vec<(String, i64)>;

/// The y tick labels (right-aligned text) of figure 4 left of `x_split` and right of it
/// (up to `x_legend`), as (label, y) pairs.
fn y_ticks(els: &[El], x_split: f64, x_legend: f64) -> (Ticks, Ticks) {
    let mut left = Vec::new();
    let mut right = Vec::new();
    for e in els.iter().filter(|e| e.tag == "text") {
        if e.attr("text-anchor") != Some("end") {
            continue;
        }
        let item = (e.text.clone(), e.num("y") as i64);
        if e.num("x") < x_split {
            left.push(item);
        } else if e.num("x") < x_legend {
            right.push(item);
        }
    }
    (left, right)
}

#[test]
fn figure4_panels_share_the_y_range_and_outline_their_bands() {
    let sweep = demo::synthetic_sweep();
    let dir = tempfile::tempdir().unwrap();
    let files = figure4(&sweep, 1.0, dir.path()).unwrap();
    let els = elements(&files[1]);
    let (w, _) = FIGURE4_SIZE;
    let x_legend = (w - 210) as f64;
    let (left, right) = y_ticks(&els, x_legend / 2.0, x_legend);
    assert!(left.len() >= 3, "{left:?}");
    // The methods differ by two decades here, yet both panels have the same ticks at the
    // same heights, reaching the vanilla maximum.
    assert_eq!(left, right);
    let max = sweep.rows.iter().map(|r| r.ratio_mean).fold(0.0, f64::max);
    assert!(max > 100.0);
    assert!(right.iter().any(|(l, _)| l == "100"), "{right:?}");
    // 7 bands per panel, each filled at a visible opacity and outlined in its colour.
    let bands: Vec<&El> = els
        .iter()
        .filter(|e| e.tag == "polygon" && e.attr("points").unwrap().split(' ').count() > 10)
        .collect();
    assert_eq!(bands.len(), 14);
    for b in &bands {
        assert!(b.num("opacity") >= 0.2, "{}", b.attrs);
        let fill = b.attr("fill").unwrap();
        assert!(
            els.iter().any(|e| e.tag == "polyline"
                && e.attr("stroke") == Some(fill)
                && e.attr("points").map(|p| p.split(' ').count() > 10) == Some(true)
                && e.num("opacity") < 1.0),
            "band {fill} has no outline"
        );
    }
}
