//! The executed paths of `apcd evaluate --paths` (docs/path_metrics.md §4): one float64
//! array `paths` of shape `(N, T+1, p)` in an uncompressed `.npz` archive, written
//! atomically.

use std::path::Path;

use crate::error::{FormatError, Location, Result};
use crate::npz::{write_npz_atomic, NpzMember};

/// Writes `paths`, `N` sequences of `T+1` points of dimension `p` (`N·(T+1)·p` entries,
/// row-major), to `path` as a `.npz` archive with the one member `paths.npy`
/// (`numpy.load(path)["paths"]`), atomically: a failed write leaves `path` as it was.
///
/// # Errors
/// [`FormatError::Invalid`] when `data` does not have `N·(T+1)·p` entries or the array
/// exceeds the 4 GiB limit of a zip file; [`FormatError::Write`].
pub fn write_paths_npz(path: &Path, shape: [usize; 3], data: &[f64]) -> Result<()> {
    let expected = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
    if expected != Some(data.len()) {
        return Err(FormatError::invalid(
            path,
            Location::File,
            format!(
                "paths of shape ({}, {}, {}) need as many entries, found {}",
                shape[0],
                shape[1],
                shape[2],
                data.len()
            ),
        ));
    }
    let members = [(
        "paths.npy".to_string(),
        NpzMember::F64(shape.to_vec(), data),
    )];
    write_npz_atomic(
        path,
        &members,
        "the paths are too large for a .npz file (4 GiB limit)",
    )
}
