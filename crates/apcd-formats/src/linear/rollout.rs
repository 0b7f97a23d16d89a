//! Rollout files, as written by `apcd rollout`: the states, actions and features of `R`
//! simulated runs as float64 NumPy arrays of shapes `(R, T+1, n)`, `(R, T+1, m)` and
//! `(R, T+1, p)`, named `states`, `actions` and `features`.
//!
//! Two layouts, by the name of the target ([`RolloutLayout::of`]):
//!
//! - a path ending in `.npz`: one NumPy `.npz` archive (a zip file of `states.npy`,
//!   `actions.npy`, `features.npy`, stored uncompressed, as `numpy.savez` writes it;
//!   `numpy.load(path)["states"]`), written atomically by this crate's own zip writer.
//!   Each array must be under 4 GiB (no zip64);
//! - any other path: a directory holding `states.npy`, `actions.npy` and `features.npy`
//!   (created if missing; each file written atomically; other files left alone).
//!
//! The bytes depend only on the arrays (fixed zip timestamps), so the same rollout gives
//! the same file.

use std::path::Path;

use std::ops::Index;

use apcd::linear::Rollout;

use crate::blocks::{write_rollout_blocks, RolloutSpec};
use crate::error::{FormatError, Location, Result};
use crate::npy;
use crate::npz::{unzip_stored, zip_stored};
#[cfg(test)]
use std::fs;

/// The array names, in the order they are written.
pub const ROLLOUT_ARRAYS: [&str; 3] = ["states", "actions", "features"];

/// One array of a rollout file: float64 of shape `(R, T+1, d)`, run-major (C order):
/// entry `[r, t, i]` is `data[(r·(T+1) + t)·d + i]`.
///
/// ```
/// use apcd_formats::linear::RolloutArray;
///
/// let a = RolloutArray::new([2, 3, 1], (0..6).map(f64::from).collect());
/// assert_eq!(a[[1, 2, 0]], 5.0);
/// assert_eq!(a.step(1, 0), &[3.0]);
/// assert_eq!(a.run(0), &[0.0, 1.0, 2.0]);
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct RolloutArray {
    shape: [usize; 3],
    data: Vec<f64>,
}

impl RolloutArray {
    /// The array of `shape` `(R, T+1, d)` holding `data` in C order.
    ///
    /// # Panics
    /// If `data` does not have `R·(T+1)·d` entries.
    pub fn new(shape: [usize; 3], data: Vec<f64>) -> Self {
        assert_eq!(
            shape.iter().product::<usize>(),
            data.len(),
            "a rollout array's data fit its shape"
        );
        Self { shape, data }
    }

    /// `(R, T+1, d)`.
    pub fn shape(&self) -> [usize; 3] {
        self.shape
    }

    /// The entries in C order.
    pub fn data(&self) -> &[f64] {
        &self.data
    }

    /// The entries in C order, by value.
    pub fn into_data(self) -> Vec<f64> {
        self.data
    }

    /// Run `r`: its `T+1` steps of `d` entries, step-major.
    ///
    /// # Panics
    /// If `r ≥ R`.
    pub fn run(&self, r: usize) -> &[f64] {
        let len = self.shape[1] * self.shape[2];
        &self.data[r * len..(r + 1) * len]
    }

    /// Step `t` of run `r`: `d` entries.
    ///
    /// # Panics
    /// If `r ≥ R` or `t > T`.
    pub fn step(&self, r: usize, t: usize) -> &[f64] {
        assert!(t < self.shape[1], "step {t} of {} steps", self.shape[1]);
        let d = self.shape[2];
        &self.run(r)[t * d..(t + 1) * d]
    }
}

impl Index<[usize; 3]> for RolloutArray {
    type Output = f64;

    fn index(&self, [r, t, i]: [usize; 3]) -> &f64 {
        assert!(i < self.shape[2], "entry {i} of {}", self.shape[2]);
        &self.step(r, t)[i]
    }
}

/// The three arrays of a rollout file, each `(R, T+1, dim)`.
#[derive(Debug, Clone, PartialEq)]
pub struct RolloutArrays {
    /// `x_t` of run `r` at `[r, t, ..]`, shape `(R, T+1, n)`.
    pub states: RolloutArray,
    /// `u_t`, shape `(R, T+1, m)`.
    pub actions: RolloutArray,
    /// `z_t`, shape `(R, T+1, p)`.
    pub features: RolloutArray,
}

impl RolloutArrays {
    /// The arrays of a simulated rollout (run-major, see [`Rollout::states_by_run`]).
    pub fn from_rollout(r: &Rollout) -> Self {
        let s = r.shape();
        let array =
            |dim: usize, data: Vec<f64>| RolloutArray::new([s.runs, s.horizon + 1, dim], data);
        Self {
            states: array(s.state_dim, r.states_by_run()),
            actions: array(s.action_dim, r.actions_by_run()),
            features: array(s.feature_dim, r.features_by_run()),
        }
    }

    fn named(&self) -> [(&'static str, &RolloutArray); 3] {
        [
            ("states", &self.states),
            ("actions", &self.actions),
            ("features", &self.features),
        ]
    }
}

/// How a rollout is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RolloutLayout {
    /// One `.npz` archive.
    Npz,
    /// A directory of three `.npy` files.
    Directory,
}

impl RolloutLayout {
    /// [`RolloutLayout::Npz`] for a path ending in `.npz` (any case), otherwise
    /// [`RolloutLayout::Directory`].
    pub fn of(path: &Path) -> Self {
        match path.extension() {
            Some(e) if e.eq_ignore_ascii_case("npz") => RolloutLayout::Npz,
            _ => RolloutLayout::Directory,
        }
    }
}

/// A float64 `.npy` file of the array.
pub fn encode_npy(a: &RolloutArray) -> Vec<u8> {
    npy::encode(&a.shape, &a.data)
}

/// The `.npz` archive of the arrays: a zip file of `states.npy`, `actions.npy` and
/// `features.npy`, stored uncompressed with fixed timestamps (see [`write_rollout`]).
///
/// # Errors
/// [`FormatError::Invalid`] naming `path` if an array or the archive exceeds the 4 GiB
/// limits of a zip file without zip64.
pub fn encode_rollout_npz(arrays: &RolloutArrays, path: &Path) -> Result<Vec<u8>> {
    let entries: Vec<(String, Vec<u8>)> = arrays
        .named()
        .iter()
        .map(|(name, a)| (format!("{name}.npy"), encode_npy(a)))
        .collect();
    zip_stored(&entries).ok_or_else(|| {
        FormatError::invalid(
            path,
            Location::File,
            "the arrays are too large for a .npz file (4 GiB limit); write to a directory instead",
        )
    })
}

/// Writes a rollout to `path` in the layout its name asks for ([`RolloutLayout::of`]) and
/// returns that layout: the float64 arrays `states` `(R, T+1, n)`, `actions`
/// `(R, T+1, m)` and `features` `(R, T+1, p)`, run-major.
///
/// - A path ending in `.npz`: one NumPy `.npz` archive (`numpy.load(path)["states"]`),
///   entries stored uncompressed as `numpy.savez` writes them, written atomically by this
///   crate's own zip writer; each array must be under 4 GiB (no zip64).
/// - A path ending in `.npy`: refused (a rollout is three arrays).
/// - Any other path: a directory (created if missing) receiving `states.npy`,
///   `actions.npy` and `features.npy`, each written atomically; other files in it are
///   left alone.
///
/// The bytes depend only on the arrays, so the same rollout gives the same files. To
/// write more runs than fit in memory, simulate and write them block by block with
/// [`crate::write_rollout_blocks`] (the same files).
///
/// # Errors
/// [`FormatError::Write`] if a file cannot be written (nothing is left behind: a
/// directory this call created is removed again); [`FormatError::Invalid`] if the arrays
/// are too large for a `.npz` file, the path ends in `.npy`, or a directory target exists
/// and is not a directory.
pub fn write_rollout(path: &Path, rollout: &Rollout) -> Result<RolloutLayout> {
    write_rollout_arrays(path, &RolloutArrays::from_rollout(rollout))
}

/// [`write_rollout`] for the arrays of a rollout.
///
/// # Errors
/// As [`write_rollout`].
///
/// # Panics
/// If the arrays' run or step counts differ.
pub fn write_rollout_arrays(path: &Path, arrays: &RolloutArrays) -> Result<RolloutLayout> {
    let s = arrays.states.shape;
    let spec = RolloutSpec {
        runs: s[0],
        steps: s[1],
        tails: [
            vec![s[2]],
            vec![arrays.actions.shape[2]],
            vec![arrays.features.shape[2]],
        ],
    };
    let whole = |a: &RolloutArray| -> Vec<f64> {
        assert_eq!(a.shape[..2], s[..2], "the arrays of one rollout");
        a.data.clone()
    };
    write_rollout_blocks(path, &spec, spec.runs.max(1), |_, _| {
        Ok::<_, FormatError>([
            whole(&arrays.states),
            whole(&arrays.actions),
            whole(&arrays.features),
        ])
    })
}

/// Reads a rollout written by [`write_rollout`]: a `.npz` archive with uncompressed
/// entries (as `numpy.savez` also writes), or a directory of `states.npy`,
/// `actions.npy`, `features.npy`.
///
/// # Errors
/// [`FormatError::Read`] for an unreadable file; [`FormatError::Invalid`] for a file that
/// is not such an archive, a missing array, an array that is not float64 of three
/// dimensions, or arrays whose run or step counts differ.
pub fn read_rollout(path: &Path) -> Result<RolloutArrays> {
    let read = crate::io::read_file;
    let mut arrays = Vec::with_capacity(3);
    match RolloutLayout::of(path) {
        RolloutLayout::Npz => {
            let bytes = read(path)?;
            let entries =
                unzip_stored(&bytes).map_err(|m| FormatError::invalid(path, Location::File, m))?;
            for name in ROLLOUT_ARRAYS {
                let file = format!("{name}.npy");
                let (_, data) = entries.iter().find(|(n, _)| *n == file).ok_or_else(|| {
                    FormatError::invalid(path, Location::File, format!("no array '{name}'"))
                })?;
                arrays.push(parse_npy(data, path, name)?);
            }
        }
        RolloutLayout::Directory => {
            for name in ROLLOUT_ARRAYS {
                let file = path.join(format!("{name}.npy"));
                arrays.push(parse_npy(&read(&file)?, &file, name)?);
            }
        }
    }
    let features = arrays.pop().expect("three arrays");
    let actions = arrays.pop().expect("three arrays");
    let states = arrays.pop().expect("three arrays");
    let (r, s) = (states.shape[0], states.shape[1]);
    for (name, a) in [("actions", &actions), ("features", &features)] {
        if a.shape[..2] != [r, s] {
            return Err(FormatError::invalid(
                path,
                Location::field(name),
                format!(
                    "shape {:?} does not match the states' ({r}, {s}, ..)",
                    a.shape
                ),
            ));
        }
    }
    Ok(RolloutArrays {
        states,
        actions,
        features,
    })
}

fn parse_npy(bytes: &[u8], path: &Path, name: &str) -> Result<RolloutArray> {
    let bad = |e: String| {
        FormatError::invalid(
            path,
            Location::field(name),
            format!("not a float64 array of 3 dimensions: {e}"),
        )
    };
    let (shape, data) = npy::read_f64(bytes, false).map_err(|e| bad(e.to_string()))?;
    let &[runs, steps, d] = shape.as_slice() else {
        return Err(bad(format!("found shape {}", npy::shape_text(&shape))));
    };
    Ok(RolloutArray::new([runs, steps, d], data))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arrays() -> RolloutArrays {
        let a = |d: usize, s: f64| {
            let data = (0..3)
                .flat_map(|r| (0..5).flat_map(move |t| (0..d).map(move |i| (r, t, i))))
                .map(|(r, t, i)| s * (r * 100 + t * 10 + i) as f64)
                .collect();
            RolloutArray::new([3, 5, d], data)
        };
        RolloutArrays {
            states: a(4, 1.0),
            actions: a(2, -0.5),
            features: a(2, 0.25),
        }
    }

    #[test]
    fn npz_round_trips_and_is_deterministic() {
        let a = arrays();
        let bytes = encode_rollout_npz(&a, Path::new("r.npz")).unwrap();
        assert_eq!(bytes, encode_rollout_npz(&a, Path::new("r.npz")).unwrap());
        assert_eq!(&bytes[..4], b"PK\x03\x04");
        let entries = unzip_stored(&bytes).unwrap();
        let names: Vec<&str> = entries.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["states.npy", "actions.npy", "features.npy"]);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.npz");
        fs::write(&p, &bytes).unwrap();
        assert_eq!(read_rollout(&p).unwrap(), a);
        // Corruption is detected.
        let mut broken = bytes.clone();
        broken[200] ^= 1;
        fs::write(&p, &broken).unwrap();
        let e = read_rollout(&p).unwrap_err().to_string();
        assert!(
            e.contains("CRC mismatch") || e.contains("not a float64"),
            "{e}"
        );
        fs::write(&p, b"not a zip").unwrap();
        assert!(read_rollout(&p)
            .unwrap_err()
            .to_string()
            .ends_with("r.npz: not a valid .npz (zip) file"));
    }

    #[test]
    fn directories_hold_three_npy_files() {
        let a = arrays();
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("run");
        write_rollout_arrays(&out, &a).unwrap();
        let mut names: Vec<String> = fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names, ["actions.npy", "features.npy", "states.npy"]);
        assert_eq!(read_rollout(&out).unwrap(), a);
        // Rewriting an existing directory replaces the arrays.
        write_rollout_arrays(&out, &a).unwrap();
        assert_eq!(read_rollout(&out).unwrap(), a);
        // A file in the way is an error.
        let file = dir.path().join("file");
        fs::write(&file, b"x").unwrap();
        let e = write_rollout_arrays(&file, &a).unwrap_err().to_string();
        assert!(
            e.ends_with(
                "file: exists and is not a directory (give a directory, or a name ending in .npz)"
            ),
            "{e}"
        );
        // A missing parent: an error and nothing created.
        assert!(write_rollout_arrays(&dir.path().join("no/such"), &a).is_err());
        assert!(!dir.path().join("no").exists());
    }

    #[test]
    fn layout_follows_the_name() {
        assert_eq!(RolloutLayout::of(Path::new("a/b.npz")), RolloutLayout::Npz);
        assert_eq!(RolloutLayout::of(Path::new("b.NPZ")), RolloutLayout::Npz);
        assert_eq!(RolloutLayout::of(Path::new("b")), RolloutLayout::Directory);
        let dir = tempfile::tempdir().unwrap();
        let e = write_rollout_arrays(&dir.path().join("b.npy"), &arrays()).unwrap_err();
        assert!(e.to_string().contains("not one .npy file"), "{e}");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
