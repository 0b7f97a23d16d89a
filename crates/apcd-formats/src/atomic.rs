//! Writing a file so that it is either complete or not there at all.

use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{FormatError, Result};

/// Removes the temporary file unless it was renamed into place.
struct TempGuard {
    path: PathBuf,
    armed: bool,
}

impl Drop for TempGuard {
    fn drop(&mut self) {
        if self.armed {
            let _ = fs::remove_file(&self.path);
        }
    }
}

/// Creates a new, uniquely named temporary file next to `target`.
fn create_temp(dir: &Path, name: &str) -> io::Result<(File, TempGuard)> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let pid = std::process::id();
    let mut last = None;
    for _ in 0..100 {
        let k = COUNTER.fetch_add(1, Ordering::Relaxed);
        let path = dir.join(format!(".{name}.{pid}.{k}.tmp"));
        match OpenOptions::new().write(true).create_new(true).open(&path) {
            Ok(f) => return Ok((f, TempGuard { path, armed: true })),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => last = Some(e),
            Err(e) => return Err(e),
        }
    }
    Err(last.unwrap_or_else(|| io::Error::other("cannot create a temporary file")))
}

fn write_inner(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> io::Result<()> {
    let name = path
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "not a file name"))?
        .to_string_lossy()
        .into_owned();
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let (file, mut guard) = create_temp(dir, &name)?;
    let mut w = BufWriter::new(file);
    write(&mut w)?;
    let file = w.into_inner().map_err(io::IntoInnerError::into_error)?;
    // Keep the permissions of a file that is replaced.
    if let Ok(meta) = fs::metadata(path) {
        if meta.is_file() {
            let _ = fs::set_permissions(&guard.path, meta.permissions());
        }
    }
    drop(file);
    fs::rename(&guard.path, path)?;
    guard.armed = false;
    Ok(())
}

/// Writes `path` atomically through `write`: the contents go to a temporary file in the
/// same directory, which is flushed and renamed over `path`. On any error
/// (including one returned by `write`) the temporary file is removed and `path` is left as
/// it was, so a reader sees either the old file, or nothing, or the complete new one.
///
/// The file is not synced to disk (`fsync`): that protects against a power failure, not
/// against a failing or interrupted process, and it made a short `apcd learn` wait tens of
/// milliseconds on the disk.
///
/// # Errors
/// [`FormatError::Write`] naming `path`.
pub fn write_atomic_with(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<()> {
    write_inner(path, write).map_err(|source| FormatError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// Writes `bytes` to `path` atomically (see [`write_atomic_with`]).
///
/// ```
/// # let dir = tempfile::tempdir().unwrap();
/// let path = dir.path().join("out.json");
/// apcd_formats::write_atomic(&path, b"{}\n")?;
/// assert_eq!(std::fs::read(&path).unwrap(), b"{}\n");
/// # Ok::<(), apcd_formats::FormatError>(())
/// ```
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entries(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn writes_and_replaces() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.json");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"two");
        assert_eq!(entries(dir.path()), vec!["a.json"]);
    }

    #[test]
    fn a_failing_writer_leaves_nothing_behind() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.json");
        let e = write_atomic_with(&p, |w| {
            w.write_all(b"partial")?;
            Err(io::Error::other("boom"))
        })
        .unwrap_err();
        assert!(e.to_string().ends_with("a.json: cannot write: boom"), "{e}");
        assert!(entries(dir.path()).is_empty());
        // An existing file is left untouched.
        fs::write(&p, b"old").unwrap();
        let _ = write_atomic_with(&p, |_| Err(io::Error::other("boom")));
        assert_eq!(fs::read(&p).unwrap(), b"old");
        assert_eq!(entries(dir.path()), vec!["a.json"]);
    }

    #[test]
    fn bad_targets_fail_cleanly() {
        let dir = tempfile::tempdir().unwrap();
        // A directory in the way.
        let sub = dir.path().join("sub");
        fs::create_dir(&sub).unwrap();
        assert!(write_atomic(&sub, b"x").is_err());
        assert_eq!(entries(dir.path()), vec!["sub"]);
        assert!(entries(&sub).is_empty());
        // A missing directory.
        let e = write_atomic(&dir.path().join("nope/a.json"), b"x").unwrap_err();
        assert!(matches!(e, FormatError::Write { .. }));
    }

    #[cfg(unix)]
    #[test]
    fn keeps_permissions_of_a_replaced_file() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a");
        fs::write(&p, b"old").unwrap();
        fs::set_permissions(&p, fs::Permissions::from_mode(0o640)).unwrap();
        write_atomic(&p, b"new").unwrap();
        assert_eq!(
            fs::metadata(&p).unwrap().permissions().mode() & 0o777,
            0o640
        );
    }
}
