//! Two outputs of one command must be two files: [`refuse_same_file`] runs before any
//! work and refuses flags that name one file twice, however they spell it (a relative or
//! absolute path, `.`/`..` components, a symbolic link to the file or to a directory on
//! the way, a link that does not point anywhere yet, or a hard link to the same inode).

use std::fs;
use std::io;
use std::path::{Component, Path, PathBuf};

use anyhow::bail;

/// How many symbolic links are followed at most (the kernel's limit, 40); a longer chain
/// is left as it is (writing to it fails later with the kernel's own error).
const MAX_LINKS: usize = 40;

/// Where a write to `path` lands: its resolved location and, if the file exists, its
/// device and inode (which a hard link shares).
#[derive(Debug, PartialEq, Eq)]
struct Identity {
    /// The canonical existing parent directory joined with the final name, after
    /// following symbolic links at the final name (dangling ones too).
    location: PathBuf,
    /// `(device, inode)` of the existing file.
    inode: Option<(u64, u64)>,
}

/// `path` made absolute against the current directory, without touching the file system.
fn absolute(path: &Path) -> io::Result<PathBuf> {
    Ok(if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir()?.join(path)
    })
}

/// The canonical form of `dir` when it exists; otherwise the canonical form of its
/// nearest existing ancestor followed by the remaining components, with `.` dropped and
/// `..` applied lexically (a directory that does not exist holds no links).
fn canonical_dir(dir: &Path) -> PathBuf {
    if let Ok(c) = fs::canonicalize(dir) {
        return c;
    }
    match (dir.parent(), dir.file_name()) {
        (Some(parent), Some(name)) => canonical_dir(parent).join(name),
        _ => {
            let mut out = PathBuf::new();
            for c in dir.components() {
                match c {
                    Component::CurDir => {}
                    Component::ParentDir => {
                        out.pop();
                    }
                    other => out.push(other),
                }
            }
            out
        }
    }
}

/// The [`Identity`] of an output path: the final name's symbolic links followed (at most
/// [`MAX_LINKS`]), its parent canonicalised ([`canonical_dir`]).
fn identity(path: &Path) -> io::Result<Identity> {
    let mut p = absolute(path)?;
    for _ in 0..MAX_LINKS {
        match fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
                let target = fs::read_link(&p)?;
                p = match p.parent() {
                    Some(parent) => parent.join(target),
                    None => target,
                };
            }
            _ => break,
        }
    }
    let location = match (p.parent(), p.file_name()) {
        (Some(parent), Some(name)) => canonical_dir(parent).join(name),
        _ => canonical_dir(&p),
    };
    Ok(Identity {
        location,
        inode: inode(&p),
    })
}

#[cfg(unix)]
fn inode(path: &Path) -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt;
    fs::metadata(path).ok().map(|m| (m.dev(), m.ino()))
}

#[cfg(not(unix))]
fn inode(_path: &Path) -> Option<(u64, u64)> {
    None
}

/// Refuses, before any work, two of a command's outputs that are the same file: `outputs`
/// holds each output's flag and path (`None`: not given). The error is one line naming
/// both flags and the paths as written.
///
/// # Errors
/// Two outputs with the same resolved location or the same inode; a current directory
/// that cannot be read (relative paths cannot be resolved).
pub fn refuse_same_file(outputs: &[(&str, Option<&Path>)]) -> anyhow::Result<()> {
    let given: Vec<(&str, &Path)> = outputs
        .iter()
        .filter_map(|&(flag, p)| p.map(|p| (flag, p)))
        .collect();
    let ids = given
        .iter()
        .map(|(_, p)| identity(p))
        .collect::<io::Result<Vec<_>>>()?;
    for (i, a) in ids.iter().enumerate() {
        for (j, b) in ids.iter().enumerate().skip(i + 1) {
            let same_inode = matches!((a.inode, b.inode), (Some(x), Some(y)) if x == y);
            if a.location == b.location || same_inode {
                let ((fa, pa), (fb, pb)) = (given[i], given[j]);
                bail!(
                    "{fa} {} and {fb} {} are the same file; give each output its own file",
                    pa.display(),
                    pb.display()
                );
            }
        }
    }
    Ok(())
}
