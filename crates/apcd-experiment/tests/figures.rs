//! Figures 2–4 from synthetic inputs shaped like the paper's (T = 1000, 100 experiments,
//! a 7 σ² × 7 N × 2 methods sweep): each writes a valid PNG of the advertised size and an
//! SVG with its title, atomically (no temporary file left behind).

use std::path::{Path, PathBuf};

use apcd_experiment::figures::{
    figure2, figure3, figure4, FigureError, StudentFigure, SweepFigure, FIGURE2_SIZE, FIGURE3_SIZE,
    FIGURE4_SIZE,
};

// The example's generators (its `main` is unused here).
#[allow(dead_code)]
#[path = "../examples/figures_demo.rs"]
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
            "100 feature sequences",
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
