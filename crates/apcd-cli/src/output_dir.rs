//! An output directory written whole or not at all (`apcd reproduce --out DIR`).
//!
//! [`OutputDir::prepare`] runs before the computation: it checks that `--out` is a
//! directory, or a name that can become one, and creates a temporary directory that the
//! files are written into — inside `--out` if it exists (so the final moves stay on its
//! file system and prove it writable), beside it otherwise. [`OutputDir::commit`] moves
//! the files into place and removes the outputs of an earlier run that this run did not
//! produce; dropping an uncommitted [`OutputDir`] (an error part-way), or an interrupt
//! ([`exit_removing_unfinished`]), removes the temporary directory and any parent
//! directories created for it, leaving `--out` as it was.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard, PoisonError};

use anyhow::{bail, Context};

/// What an unfinished [`OutputDir`] has created: the temporary directory and the missing
/// parents of `--out` (outermost first).
struct Unfinished {
    temp: PathBuf,
    created: Vec<PathBuf>,
}

impl Unfinished {
    /// Removes the temporary directory, then the created parents (innermost first; only
    /// if they are empty).
    fn remove(&self) {
        let _ = fs::remove_dir_all(&self.temp);
        for dir in self.created.iter().rev() {
            let _ = fs::remove_dir(dir);
        }
    }
}

/// The unfinished output directory of this process, if any (at most one).
static UNFINISHED: Mutex<Option<Unfinished>> = Mutex::new(None);

fn unfinished() -> MutexGuard<'static, Option<Unfinished>> {
    UNFINISHED.lock().unwrap_or_else(PoisonError::into_inner)
}

/// For the interrupt handler: removes the unfinished output directory (if any) and the
/// temporary files of unfinished atomic writes, and exits with `code`. The registry stays
/// locked until the process exits, so a commit under way finishes first and no new
/// directory appears.
pub fn exit_removing_unfinished(code: i32) -> ! {
    let guard = unfinished();
    if let Some(u) = guard.as_ref() {
        u.remove();
    }
    apcd_formats::exit_removing_temp_files(code)
}

/// A directory of outputs being assembled; see the module documentation.
pub struct OutputDir {
    /// `--out` without a trailing slash or `.` components.
    out: PathBuf,
    /// The temporary directory the files are written into.
    temp: PathBuf,
    /// Whether `--out` existed (the files are moved into it one by one; otherwise the
    /// temporary directory is renamed onto `--out`).
    existed: bool,
    /// Set by [`OutputDir::commit`].
    finished: bool,
}

/// The nearest existing ancestor of `path` that is not a directory, if any (why a path
/// below it cannot be created).
fn file_in_the_way(path: &Path) -> Option<PathBuf> {
    path.ancestors()
        .skip(1)
        .filter(|a| !a.as_os_str().is_empty())
        .find_map(|a| fs::metadata(a).ok().map(|m| (a, m)))
        .and_then(|(a, m)| (!m.is_dir()).then(|| a.to_path_buf()))
}

/// Creates a new temporary directory `dir/.{stem}.{pid}.{k}.tmp`, registered as
/// unfinished together with `created`, both under the registry's lock.
fn create_temp(
    dir: &Path,
    stem: &str,
    created: Vec<PathBuf>,
    slot: &mut Option<Unfinished>,
) -> io::Result<PathBuf> {
    for k in 0..100 {
        let temp = dir.join(format!(".{stem}.{}.{k}.tmp", std::process::id()));
        match fs::create_dir(&temp) {
            Ok(()) => {
                *slot = Some(Unfinished {
                    temp: temp.clone(),
                    created,
                });
                return Ok(temp);
            }
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
            Err(e) => {
                Unfinished {
                    temp: PathBuf::new(),
                    created,
                }
                .remove();
                return Err(e);
            }
        }
    }
    Err(io::Error::other("cannot find a free temporary name"))
}

impl OutputDir {
    /// Checks `out` and creates the temporary directory (and any missing parents of `out`).
    /// `names` are the files that may be written: none of them may be a directory in an
    /// existing `out`.
    ///
    /// # Errors
    /// One line naming `--out` and the reason: a file (or a file among its parents) in
    /// the way, a dangling symbolic link, no permission to create or write it.
    pub fn prepare(out: &Path, names: &[&str]) -> anyhow::Result<Self> {
        let shown = out.display();
        let clean: PathBuf = out.components().collect();
        if clean.as_os_str().is_empty() {
            bail!("--out is empty (give a directory)");
        }
        let existed = match fs::metadata(&clean) {
            Ok(m) if m.is_dir() => true,
            Ok(_) => bail!(
                "--out {shown}: exists and is not a directory (reproduce writes a directory of files)"
            ),
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                if fs::symlink_metadata(&clean).is_ok() {
                    bail!("--out {shown}: a symbolic link to nothing (give a directory, or a new name)");
                }
                false
            }
            Err(e) if e.kind() == io::ErrorKind::NotADirectory => match file_in_the_way(&clean) {
                Some(f) => bail!("--out {shown}: {} is a file, not a directory", f.display()),
                None => bail!("--out {shown}: {e}"),
            },
            Err(e) => return Err(e).with_context(|| format!("--out {shown}: cannot look it up")),
        };
        let mut slot = unfinished();
        assert!(slot.is_none(), "one output directory at a time");
        let temp = if existed {
            for name in names {
                if fs::metadata(clean.join(name)).is_ok_and(|m| m.is_dir()) {
                    bail!("--out {shown}: {name} in it is a directory, where reproduce writes a file of that name");
                }
            }
            create_temp(&clean, "apcd-reproduce", Vec::new(), &mut slot)
                .with_context(|| format!("--out {shown}: cannot write into this directory"))?
        } else {
            let parent = match clean.parent() {
                Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
                _ => PathBuf::from("."),
            };
            let stem = clean
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .with_context(|| format!("--out {shown}: not a directory name"))?;
            // The missing parents, outermost first.
            let mut missing: Vec<PathBuf> = parent
                .ancestors()
                .filter(|a| !a.as_os_str().is_empty())
                .take_while(|a| fs::symlink_metadata(a).is_err())
                .map(Path::to_path_buf)
                .collect();
            missing.reverse();
            let mut created = Vec::new();
            for dir in &missing {
                if let Err(e) = fs::create_dir(dir) {
                    Unfinished {
                        temp: PathBuf::new(),
                        created,
                    }
                    .remove();
                    return Err(e).with_context(|| {
                        format!(
                            "--out {shown}: cannot create the directory {}",
                            dir.display()
                        )
                    });
                }
                created.push(dir.clone());
            }
            create_temp(&parent, &stem, created, &mut slot).with_context(|| {
                format!(
                    "--out {shown}: cannot create a directory in {}",
                    parent.display()
                )
            })?
        };
        Ok(Self {
            out: clean,
            temp,
            existed,
            finished: false,
        })
    }

    /// The temporary directory to write the files into.
    pub fn path(&self) -> &Path {
        &self.temp
    }

    /// Moves the files `names` (written into [`OutputDir::path`]) into `--out`, removes
    /// the regular files among `known` that this run did not write (the outputs of an
    /// earlier run), and returns the names of those removed. An existing file is replaced
    /// by a rename; a symbolic link, FIFO or device in its place is written through (as
    /// `apcd_formats::write_atomic` does), never replaced.
    ///
    /// # Errors
    /// A move or removal that fails (the files moved so far stay moved).
    pub fn commit(mut self, names: &[String], known: &[&str]) -> anyhow::Result<Vec<String>> {
        let mut slot = unfinished();
        let shown = self.out.display().to_string();
        if !self.existed && fs::symlink_metadata(&self.out).is_err() {
            fs::rename(&self.temp, &self.out)
                .with_context(|| format!("--out {shown}: cannot move the results into place"))?;
            self.finished = true;
            *slot = None;
            return Ok(Vec::new());
        }
        for name in names {
            let (from, to) = (self.temp.join(name), self.out.join(name));
            let special = fs::symlink_metadata(&to).is_ok_and(|m| !m.is_file());
            if special {
                let bytes =
                    fs::read(&from).with_context(|| format!("{}: cannot read", from.display()))?;
                apcd_formats::write_atomic(&to, &bytes)?;
            } else {
                fs::rename(&from, &to)
                    .with_context(|| format!("{}: cannot move into place", to.display()))?;
            }
        }
        let mut removed = Vec::new();
        for name in known.iter().filter(|k| !names.iter().any(|n| n == *k)) {
            let path = self.out.join(name);
            if fs::symlink_metadata(&path).is_ok_and(|m| m.is_file()) {
                fs::remove_file(&path).with_context(|| {
                    format!(
                        "{}: cannot remove this output of an earlier run",
                        path.display()
                    )
                })?;
                removed.push(name.to_string());
            }
        }
        let _ = fs::remove_dir_all(&self.temp);
        self.finished = true;
        *slot = None;
        Ok(removed)
    }
}

impl Drop for OutputDir {
    fn drop(&mut self) {
        if !self.finished {
            let mut slot = unfinished();
            if let Some(u) = slot.take() {
                u.remove();
            }
        }
    }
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

    // One test, since the registry holds one directory at a time.
    #[test]
    fn new_existing_and_abandoned_directories() {
        let root = tempfile::tempdir().unwrap();
        // A new directory below missing parents: abandoned, nothing is left.
        let deep = root.path().join("a/b/out");
        let d = OutputDir::prepare(&deep, &["x"]).unwrap();
        fs::write(d.path().join("x"), "1").unwrap();
        drop(d);
        assert!(entries(root.path()).is_empty());
        // Committed: the directory appears whole.
        let d = OutputDir::prepare(&deep, &["x"]).unwrap();
        fs::write(d.path().join("x"), "1").unwrap();
        assert!(!deep.exists());
        assert!(d.commit(&["x".into()], &["x", "y"]).unwrap().is_empty());
        assert_eq!(entries(&deep), ["x"]);
        // Existing: files replaced, a stale known output removed, an unknown file kept.
        fs::write(deep.join("y"), "old").unwrap();
        fs::write(deep.join("mine.txt"), "keep").unwrap();
        let d = OutputDir::prepare(&deep, &["x", "y"]).unwrap();
        fs::write(d.path().join("x"), "2").unwrap();
        assert_eq!(fs::read_to_string(deep.join("x")).unwrap(), "1");
        let removed = d.commit(&["x".into()], &["x", "y"]).unwrap();
        assert_eq!(removed, ["y"]);
        assert_eq!(entries(&deep), ["mine.txt", "x"]);
        assert_eq!(fs::read_to_string(deep.join("x")).unwrap(), "2");
        // Abandoned in an existing directory: unchanged.
        let d = OutputDir::prepare(&deep, &["x"]).unwrap();
        fs::write(d.path().join("x"), "3").unwrap();
        drop(d);
        assert_eq!(entries(&deep), ["mine.txt", "x"]);
        assert_eq!(fs::read_to_string(deep.join("x")).unwrap(), "2");
        // A file in the way, with and without a trailing slash, and below it.
        let f = root.path().join("f");
        fs::write(&f, "").unwrap();
        for p in [f.clone(), root.path().join("f/"), f.join("sub")] {
            let e = OutputDir::prepare(&p, &[]).err().unwrap().to_string();
            assert!(e.contains("not a directory"), "{e}");
        }
        assert!(unfinished().is_none());
    }
}
