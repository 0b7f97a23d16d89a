//! Writing the three arrays of a rollout (`states`, `actions`, `features`) block of runs
//! by block of runs, so that the memory needed does not grow with the number of runs:
//! [`write_rollout_blocks`].
//!
//! Every array is run-major, of shape `(R, T+1, ...)`, so the runs `r0..r1` of an array
//! are one contiguous stretch of its `.npy` data, right after the header, which is known
//! from the shape before any run is simulated. The files are those the whole arrays would
//! give ([`crate::linear::write_rollout`] writes a simulated rollout through the same code
//! as one block): the same `.npy` headers ([`crate::npy::header`]), the same zip records.

use std::fs;
use std::io::{self, Seek, SeekFrom, Write};
use std::path::Path;

use crate::atomic::AtomicFile;
use crate::error::{FormatError, Location, Result};
use crate::linear::{RolloutLayout, ROLLOUT_ARRAYS};
use crate::npy::{self, NpyElement};
use crate::npz::{fits_zip, local_header, local_header_len, zip_trailer, LOCAL_HEADER_CRC_OFFSET};

/// The shapes of the three arrays of a rollout: `(runs, steps, tail...)` each, with the
/// `tails` of `states`, `actions`, `features` in that order (`[n]`, `[m]`, `[p]` for a
/// linear-Gaussian rollout; empty for a discrete one, whose arrays are `(R, T+1)`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RolloutSpec {
    /// `R`.
    pub runs: usize,
    /// `T + 1`.
    pub steps: usize,
    /// The trailing dimensions of `states`, `actions`, `features`.
    pub tails: [Vec<usize>; 3],
}

impl RolloutSpec {
    /// The shape of array `i` (0 states, 1 actions, 2 features).
    fn shape(&self, i: usize) -> Vec<usize> {
        let mut s = vec![self.runs, self.steps];
        s.extend_from_slice(&self.tails[i]);
        s
    }

    /// The number of entries of one run in array `i`: `steps · Π tail`, `None` on overflow.
    fn per_run(&self, i: usize) -> Option<usize> {
        self.tails[i]
            .iter()
            .try_fold(self.steps, |a, &d| a.checked_mul(d))
    }
}

/// The runs `first..first + count` of the three arrays (run-major, as the whole arrays
/// hold them): `states`, `actions`, `features`, each `count · per-run` entries.
pub type RolloutBlock<T> = [Vec<T>; 3];

fn write_err(path: &Path) -> impl Fn(io::Error) -> FormatError + '_ {
    move |source| FormatError::Write {
        path: path.to_path_buf(),
        source,
    }
}

/// One array being written: its header, how many entries a run has, how many bytes of data
/// were written so far and, for an `.npz` member, where the data start and the running
/// CRC-32 of the member (header and data).
struct Member {
    header: Vec<u8>,
    per_run: usize,
    /// The offset of the array's `.npy` header in its file.
    start: u64,
    written: u64,
    crc: crc32fast::Hasher,
}

/// Writes a rollout of `spec.runs` runs to `path` in the layout its name asks for
/// ([`RolloutLayout::of`]), asking `block(first, count)` for the arrays of the runs
/// `first..first + count` in turn (`count ≤ block_runs`, the blocks in order), so that at
/// most one block is in memory. Returns the layout.
///
/// - `.npz`: one archive written to a temporary file: every member's zip record and
///   `.npy` header first (their sizes follow from the shapes), each block's data at its
///   place in each member, then the CRC-32s and the central directory; renamed into place
///   at the end. The bytes are those of [`crate::linear::encode_rollout_npz`] on the whole
///   arrays.
/// - a directory (created if missing): `states.npy`, `actions.npy`, `features.npy`, each
///   to its own temporary file (header, then the blocks appended), renamed into place
///   after the last block.
///
/// A path ending in `.npy` is refused (it would become a directory of that name).
///
/// On any error — from `block` (e.g. a simulation that diverged) or from writing —
/// nothing is left: the temporary files are removed, a directory this call created is
/// removed again, and existing files are untouched. The size of an `.npz` is checked
/// before `block` is first called.
///
/// # Errors
/// The error of `block`; [`FormatError::Write`] if a file cannot be written;
/// [`FormatError::Invalid`] for arrays too large for an `.npz` file (4 GiB, no zip64), a
/// directory target that is not a directory, or sizes that overflow.
///
/// # Panics
/// If `block` returns arrays of the wrong length, or `block_runs` is 0.
pub fn write_rollout_blocks<T, E>(
    path: &Path,
    spec: &RolloutSpec,
    block_runs: usize,
    mut block: impl FnMut(usize, usize) -> std::result::Result<RolloutBlock<T>, E>,
) -> std::result::Result<RolloutLayout, E>
where
    T: NpyElement,
    E: From<FormatError>,
{
    assert!(block_runs > 0, "a block has at least one run");
    if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("npy"))
    {
        return Err(FormatError::invalid(
            path,
            Location::File,
            "a rollout is three arrays, not one .npy file: give a name ending in .npz (one archive) or a directory (states.npy, actions.npy, features.npy)",
        )
        .into());
    }
    let too_large = || {
        FormatError::invalid(
            path,
            Location::File,
            "the rollout is too large to address (fewer runs)",
        )
    };
    let mut members = Vec::with_capacity(3);
    for i in 0..3 {
        let per_run = spec.per_run(i).ok_or_else(too_large)?;
        spec.runs
            .checked_mul(per_run)
            .and_then(|e| e.checked_mul(std::mem::size_of::<T>()))
            .ok_or_else(too_large)?;
        members.push(Member {
            header: npy::header(T::DESCR, &spec.shape(i)),
            per_run,
            start: 0,
            written: 0,
            crc: crc32fast::Hasher::new(),
        });
    }
    let layout = RolloutLayout::of(path);
    match layout {
        RolloutLayout::Npz => write_npz(path, spec, block_runs, members, &mut block)?,
        RolloutLayout::Directory => write_dir(path, spec, block_runs, members, &mut block)?,
    }
    Ok(layout)
}

/// The bytes of `count` runs of a member's data, checked against its length.
fn block_bytes<T: NpyElement>(data: &[T], m: &Member, count: usize, buf: &mut Vec<u8>) {
    assert_eq!(
        data.len(),
        m.per_run * count,
        "a block of {count} runs of an array with {} entries per run",
        m.per_run
    );
    buf.clear();
    T::extend_le_bytes(data, buf);
}

/// Calls `block` for every block of runs in order and hands each array's bytes to `put`.
fn for_each_block<T, E>(
    spec: &RolloutSpec,
    block_runs: usize,
    members: &mut [Member],
    block: &mut dyn FnMut(usize, usize) -> std::result::Result<RolloutBlock<T>, E>,
    mut put: impl FnMut(usize, &mut Member, &[u8]) -> Result<()>,
) -> std::result::Result<(), E>
where
    T: NpyElement,
    E: From<FormatError>,
{
    let mut buf = Vec::new();
    let mut first = 0;
    while first < spec.runs {
        let count = block_runs.min(spec.runs - first);
        let arrays = block(first, count)?;
        for (i, (data, m)) in arrays.iter().zip(members.iter_mut()).enumerate() {
            block_bytes(data, m, count, &mut buf);
            put(i, m, &buf)?;
            m.written += buf.len() as u64;
        }
        first += count;
    }
    Ok(())
}

fn write_npz<T, E>(
    path: &Path,
    spec: &RolloutSpec,
    block_runs: usize,
    mut members: Vec<Member>,
    block: &mut dyn FnMut(usize, usize) -> std::result::Result<RolloutBlock<T>, E>,
) -> std::result::Result<(), E>
where
    T: NpyElement,
    E: From<FormatError>,
{
    let names: Vec<String> = ROLLOUT_ARRAYS.iter().map(|n| format!("{n}.npy")).collect();
    let sizes: Vec<usize> = members
        .iter()
        .map(|m| m.header.len() + spec.runs * m.per_run * std::mem::size_of::<T>())
        .collect();
    if !fits_zip(names.iter().map(String::len).zip(sizes.iter().copied())) {
        return Err(FormatError::invalid(
            path,
            Location::File,
            "the arrays are too large for a .npz file (4 GiB limit); write to a directory instead",
        )
        .into());
    }
    let err = write_err(path);
    let mut out = AtomicFile::create(path).map_err(&err)?;
    // Each member: the local header (CRC filled in at the end), then the .npy header.
    let mut offset = 0u64;
    for ((m, name), size) in members.iter_mut().zip(&names).zip(&sizes) {
        m.start = offset + local_header_len(name) as u64;
        let f = out.file();
        f.seek(SeekFrom::Start(offset)).map_err(&err)?;
        f.write_all(&local_header(name, 0, *size as u32))
            .map_err(&err)?;
        f.write_all(&m.header).map_err(&err)?;
        m.crc.update(&m.header);
        m.written = m.header.len() as u64;
        offset = m.start + *size as u64;
    }
    let cd_offset = offset;
    for_each_block(spec, block_runs, &mut members, block, |_, m, bytes| {
        let f = out.file();
        f.seek(SeekFrom::Start(m.start + m.written))
            .and_then(|_| f.write_all(bytes))
            .map_err(&err)?;
        m.crc.update(bytes);
        Ok(())
    })?;
    let mut index = Vec::with_capacity(3);
    let mut local = 0u64;
    for ((m, name), size) in members.into_iter().zip(&names).zip(&sizes) {
        let crc = m.crc.finalize();
        let f = out.file();
        f.seek(SeekFrom::Start(local + LOCAL_HEADER_CRC_OFFSET as u64))
            .and_then(|_| f.write_all(&crc.to_le_bytes()))
            .map_err(&err)?;
        index.push((name.as_str(), crc, *size as u32, local as u32));
        local = m.start + *size as u64;
    }
    let f = out.file();
    f.seek(SeekFrom::Start(cd_offset))
        .and_then(|_| f.write_all(&zip_trailer(&index, cd_offset as u32)))
        .map_err(&err)?;
    out.commit().map_err(&err)?;
    Ok(())
}

fn write_dir<T, E>(
    path: &Path,
    spec: &RolloutSpec,
    block_runs: usize,
    mut members: Vec<Member>,
    block: &mut dyn FnMut(usize, usize) -> std::result::Result<RolloutBlock<T>, E>,
) -> std::result::Result<(), E>
where
    T: NpyElement,
    E: From<FormatError>,
{
    // `dir/` names the same thing as `dir` (and `file/` the file, not an error of its own).
    let clean: std::path::PathBuf = path.components().collect();
    let created = match fs::metadata(&clean) {
        Ok(m) if m.is_dir() => false,
        Ok(_) => {
            return Err(FormatError::invalid(
                path,
                Location::File,
                "exists and is not a directory (give a directory, or a name ending in .npz)",
            )
            .into())
        }
        Err(_) => {
            if let Err(e) = fs::create_dir(path) {
                let parent = clean.parent().filter(|p| !p.as_os_str().is_empty());
                let why = match parent.map(fs::metadata) {
                    Some(Ok(m)) if !m.is_dir() => {
                        "a file stands where its parent directory should be"
                    }
                    Some(Err(_)) => "its parent directory does not exist",
                    _ => return Err(write_err(path)(e).into()),
                };
                return Err(FormatError::invalid(
                    path,
                    Location::File,
                    format!("cannot create the directory: {why}"),
                )
                .into());
            }
            true
        }
    };
    let result = write_dir_files(path, spec, block_runs, &mut members, block);
    if result.is_err() && created {
        let _ = fs::remove_dir_all(path);
    }
    result
}

fn write_dir_files<T, E>(
    path: &Path,
    spec: &RolloutSpec,
    block_runs: usize,
    members: &mut [Member],
    block: &mut dyn FnMut(usize, usize) -> std::result::Result<RolloutBlock<T>, E>,
) -> std::result::Result<(), E>
where
    T: NpyElement,
    E: From<FormatError>,
{
    let targets: Vec<_> = ROLLOUT_ARRAYS
        .iter()
        .map(|n| path.join(format!("{n}.npy")))
        .collect();
    let mut files = Vec::with_capacity(3);
    for (target, m) in targets.iter().zip(members.iter_mut()) {
        let mut f = AtomicFile::create(target).map_err(write_err(target))?;
        f.file().write_all(&m.header).map_err(write_err(target))?;
        files.push(io::BufWriter::with_capacity(1 << 16, f));
    }
    for_each_block(spec, block_runs, members, block, |i, _, bytes| {
        files[i].write_all(bytes).map_err(write_err(&targets[i]))
    })?;
    for (f, target) in files.into_iter().zip(&targets) {
        let f = f
            .into_inner()
            .map_err(|e| write_err(target)(e.into_error()))?;
        f.commit().map_err(write_err(target))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linear::{
        encode_npy, encode_rollout_npz, read_rollout, RolloutArray, RolloutArrays,
    };

    fn arrays(runs: usize) -> RolloutArrays {
        let a = |d: usize, s: f64| {
            let data = (0..runs)
                .flat_map(|r| (0..6).flat_map(move |t| (0..d).map(move |i| (r, t, i))))
                .map(|(r, t, i)| s * (r * 100 + t * 10 + i) as f64 + 0.1)
                .collect();
            RolloutArray::new([runs, 6, d], data)
        };
        RolloutArrays {
            states: a(4, 1.0),
            actions: a(2, -0.5),
            features: a(3, 0.25),
        }
    }

    fn spec(a: &RolloutArrays) -> RolloutSpec {
        let s = a.states.shape();
        RolloutSpec {
            runs: s[0],
            steps: s[1],
            tails: [
                vec![s[2]],
                vec![a.actions.shape()[2]],
                vec![a.features.shape()[2]],
            ],
        }
    }

    /// The runs `first..first + count` of the arrays, as a block.
    fn slice(a: &RolloutArrays, first: usize, count: usize) -> RolloutBlock<f64> {
        let rows = |x: &RolloutArray| {
            let per_run = x.shape()[1] * x.shape()[2];
            x.data()[first * per_run..(first + count) * per_run].to_vec()
        };
        [rows(&a.states), rows(&a.actions), rows(&a.features)]
    }

    fn write(path: &Path, a: &RolloutArrays, block_runs: usize) -> Vec<(usize, usize)> {
        let mut calls = Vec::new();
        write_rollout_blocks(path, &spec(a), block_runs, |first, count| {
            calls.push((first, count));
            Ok::<_, FormatError>(slice(a, first, count))
        })
        .unwrap();
        calls
    }

    #[test]
    fn blocks_give_the_bytes_of_the_whole_arrays() {
        let a = arrays(7);
        let dir = tempfile::tempdir().unwrap();
        let whole = encode_rollout_npz(&a, Path::new("x.npz")).unwrap();
        for block_runs in [1, 2, 3, 7, 100] {
            let p = dir.path().join(format!("b{block_runs}.npz"));
            let calls = write(&p, &a, block_runs);
            assert_eq!(calls[0], (0, block_runs.min(7)));
            assert_eq!(calls.iter().map(|c| c.1).sum::<usize>(), 7);
            assert_eq!(fs::read(&p).unwrap(), whole, "block of {block_runs} runs");
            let d = dir.path().join(format!("d{block_runs}"));
            write(&d, &a, block_runs);
            for (name, x) in ROLLOUT_ARRAYS
                .iter()
                .zip([&a.states, &a.actions, &a.features])
            {
                assert_eq!(
                    fs::read(d.join(format!("{name}.npy"))).unwrap(),
                    encode_npy(x)
                );
            }
            assert_eq!(read_rollout(&d).unwrap(), a);
        }
    }

    #[test]
    fn int64_arrays_of_two_dimensions_read_back_with_numpy_headers() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.npz");
        let s = RolloutSpec {
            runs: 5,
            steps: 3,
            tails: [vec![], vec![], vec![]],
        };
        let at = |k: i64, first: usize, count: usize| -> Vec<i64> {
            (first * 3..(first + count) * 3)
                .map(|j| k * j as i64)
                .collect()
        };
        write_rollout_blocks(&p, &s, 2, |f, c| {
            Ok::<_, FormatError>([at(1, f, c), at(-2, f, c), at(7, f, c)])
        })
        .unwrap();
        let bytes = fs::read(&p).unwrap();
        let entries = crate::npz::unzip_stored(&bytes).unwrap();
        let (shape, states) = npy::read_i64(entries[0].1).unwrap();
        assert_eq!(shape, [5, 3]);
        assert_eq!(states[4 * 3 + 2], 14);
        let (_, actions) = npy::read_i64(entries[1].1).unwrap();
        assert_eq!(actions[3], -6);
        // The header, spelled out: the dictionary, padded to 128 bytes; then the data.
        let dict = "{'descr': '<i8', 'fortran_order': False, 'shape': (5, 3)}";
        let mut want = b"\x93NUMPY\x01\x00\x76\x00".to_vec();
        want.extend_from_slice(dict.as_bytes());
        want.resize(127, b' ');
        want.push(b'\n');
        want.extend((0..15i64).flat_map(i64::to_le_bytes));
        assert_eq!(entries[0].1, &want[..]);
    }

    #[test]
    fn an_error_in_a_block_leaves_nothing() {
        let a = arrays(7);
        let dir = tempfile::tempdir().unwrap();
        for name in ["r.npz", "r"] {
            let p = dir.path().join(name);
            let e = write_rollout_blocks(&p, &spec(&a), 3, |first, count| {
                if first >= 3 {
                    Err(FormatError::invalid(&p, Location::File, "diverged"))
                } else {
                    Ok(slice(&a, first, count))
                }
            })
            .unwrap_err();
            assert!(e.to_string().ends_with("diverged"), "{e}");
            assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0, "{name}");
        }
        // An existing archive or directory is untouched.
        let p = dir.path().join("r.npz");
        fs::write(&p, b"old").unwrap();
        let d = dir.path().join("r");
        write(&d, &a, 7);
        for target in [&p, &d] {
            let _ = write_rollout_blocks(target, &spec(&a), 2, |_, _| {
                Err::<RolloutBlock<f64>, _>(FormatError::invalid(target, Location::File, "no"))
            });
        }
        assert_eq!(fs::read(&p).unwrap(), b"old");
        assert_eq!(read_rollout(&d).unwrap(), a);
        let mut names: Vec<_> = fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        names.sort();
        assert_eq!(names, ["r", "r.npz"]);
        assert_eq!(fs::read_dir(&d).unwrap().count(), 3);
    }

    #[test]
    fn too_large_for_a_zip_is_refused_before_simulating() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("big.npz");
        let s = RolloutSpec {
            runs: 1 << 20,
            steps: 1001,
            tails: [vec![4], vec![2], vec![2]],
        };
        let e = write_rollout_blocks(&p, &s, 10, |_, _| -> Result<RolloutBlock<f64>> {
            panic!("not called")
        })
        .unwrap_err();
        assert!(e.to_string().contains("too large for a .npz file"), "{e}");
        let s = RolloutSpec {
            runs: usize::MAX / 2,
            steps: 1001,
            tails: [vec![4], vec![2], vec![2]],
        };
        let e = write_rollout_blocks(&p, &s, 10, |_, _| -> Result<RolloutBlock<f64>> {
            panic!("not called")
        })
        .unwrap_err();
        assert!(e.to_string().contains("too large"), "{e}");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
