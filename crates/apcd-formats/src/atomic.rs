//! Writing a file so that it is either complete or not there at all.
//!
//! What is at the output path decides how it is written:
//!
//! - nothing, or a regular file: the contents go to a temporary file in the same directory,
//!   which is synced and renamed over the path (a reader sees the old file, nothing, or the
//!   complete new one);
//! - a symbolic link: the same, at the file the link points to (the link is kept; a dangling
//!   link gets its target created);
//! - a FIFO, a character device or a socket (`/dev/null`, `/dev/stdout`, a named pipe): the
//!   contents are written to it directly, because renaming would replace the special file;
//! - a directory: an error.
//!
//! Temporary files still open are listed in a process-wide registry, so that a signal handler
//! of the command line can remove them ([`remove_pending_temp_files`]) when the user presses
//! Ctrl-C. A writer killed outright (`kill -9`, a power cut) cannot remove its temporary file
//! `.NAME.PID.K.tmp`: the next write to the same target, on Linux, removes those whose
//! writer is gone ([`remove_stale_temp_files`]).
//!
//! Durability: the temporary file is synced (`fsync`) before the rename and the directory
//! after it, so that once a write has returned, a power cut leaves the new file, complete,
//! not an empty or truncated one. This costs a short `apcd learn` a few milliseconds of
//! waiting on the disk (measured in `BENCHMARKS.md`, "Durable writes").

#[cfg(test)]
use std::cell::RefCell;
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use crate::error::{FormatError, Result};

/// Temporary files and directories that exist now and are not yet renamed into place.
static PENDING: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn pending() -> std::sync::MutexGuard<'static, Vec<PathBuf>> {
    PENDING
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Removes every temporary file (or directory) that an atomic write of this process has
/// created and not yet renamed into place, and returns how many were removed. Meant for a
/// signal handler (SIGINT, SIGTERM) that exits right after: [`exit_removing_temp_files`]
/// does both while holding the registry's lock, so that no new temporary file appears in
/// between.
pub fn remove_pending_temp_files() -> usize {
    let mut list = pending();
    remove_listed(&mut list)
}

/// Removes the pending temporary files and exits the process with `code`, without
/// releasing the registry's lock (a write on another thread cannot create a new one).
pub fn exit_removing_temp_files(code: i32) -> ! {
    let mut list = pending();
    remove_listed(&mut list);
    std::process::exit(code)
}

/// [`remove_pending_temp_files`] for the entries under `dir` only: the tests run in
/// parallel in one process, and removing every pending file would break the other tests'
/// writes under way.
#[cfg(test)]
fn remove_pending_temp_files_under(dir: &Path) -> usize {
    let mut list = pending();
    let (mut under, rest): (Vec<PathBuf>, Vec<PathBuf>) =
        list.drain(..).partition(|p| p.starts_with(dir));
    *list = rest;
    remove_listed(&mut under)
}

fn remove_listed(list: &mut Vec<PathBuf>) -> usize {
    let mut removed = 0;
    for path in list.drain(..) {
        let gone = if path.is_dir() {
            fs::remove_dir_all(&path)
        } else {
            fs::remove_file(&path)
        };
        if gone.is_ok() {
            removed += 1;
        }
    }
    removed
}

/// A temporary file or directory, removed on drop unless it was renamed into place; listed in
/// the registry while it exists.
pub(crate) struct TempGuard {
    path: PathBuf,
    armed: bool,
}

impl TempGuard {
    /// Creates the entry with `create` and registers it, both under the registry's lock, so
    /// that a signal handler (which takes the lock, removes everything listed and exits
    /// without releasing it) never sees a created entry that is not yet listed.
    fn create(path: PathBuf, create: impl FnOnce(&Path) -> io::Result<()>) -> io::Result<Self> {
        let mut list = pending();
        create(&path)?;
        list.push(path.clone());
        Ok(TempGuard { path, armed: true })
    }

    /// The temporary path.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// Renames the temporary path onto `target` (from then on it is no longer removed) and
    /// syncs the directory, so that the new name is on the disk too ([`sync_dir`]).
    pub(crate) fn persist(mut self, target: &Path) -> io::Result<()> {
        fs::rename(&self.path, target)?;
        record(|| Event::Rename(self.path.clone(), target.to_path_buf()));
        self.disarm();
        sync_dir(parent_dir(target))
    }

    fn disarm(&mut self) {
        self.armed = false;
        pending().retain(|p| p != &self.path);
    }
}

impl Drop for TempGuard {
    fn drop(&mut self) {
        if self.armed {
            let _ = if self.path.is_dir() {
                fs::remove_dir_all(&self.path)
            } else {
                fs::remove_file(&self.path)
            };
            self.disarm();
        }
    }
}

/// What an atomic write did to the disk, in order, as the tests of this module see it.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(not(test), allow(dead_code))]
pub(crate) enum Event {
    /// The temporary file was synced.
    SyncFile(PathBuf),
    /// The temporary file was renamed onto the target.
    Rename(PathBuf, PathBuf),
    /// The target's directory was synced.
    SyncDir(PathBuf),
}

#[cfg(test)]
thread_local! {
    static EVENTS: RefCell<Vec<Event>> = const { RefCell::new(Vec::new()) };
}

/// Records an event for the tests (nothing outside them).
fn record(_event: impl FnOnce() -> Event) {
    #[cfg(test)]
    EVENTS.with(|e| e.borrow_mut().push(_event()));
}

/// The events recorded on this thread since the last call.
#[cfg(test)]
pub(crate) fn take_events() -> Vec<Event> {
    EVENTS.with(|e| std::mem::take(&mut *e.borrow_mut()))
}

/// Syncs the written temporary file `temp` to the disk (`fsync`), before it is renamed
/// into place: otherwise a power cut soon after the rename can leave the target empty or
/// truncated (the rename may reach the disk before the data).
fn sync_file(file: &File, temp: &Path) -> io::Result<()> {
    file.sync_all()?;
    record(|| Event::SyncFile(temp.to_path_buf()));
    Ok(())
}

/// Syncs a directory (`fsync` of the directory), after a rename into it, so that the new
/// name survives a power cut. File systems that cannot sync a directory (they answer
/// `EINVAL`) are left as they are; any other error is returned.
fn sync_dir(dir: &Path) -> io::Result<()> {
    #[cfg(unix)]
    match File::open(dir)?.sync_all() {
        Err(e) if e.kind() != io::ErrorKind::InvalidInput => return Err(e),
        _ => {}
    }
    record(|| Event::SyncDir(dir.to_path_buf()));
    Ok(())
}

/// A name for a temporary entry next to `name` that is unique in this process.
fn temp_name(name: &str, k: u64) -> String {
    format!(".{name}.{}.{k}.tmp", std::process::id())
}

/// The process id in `entry` if it is exactly the name of a temporary file of a writer of
/// `name` ([`temp_name`]: `.NAME.PID.K.tmp`, PID and K decimal digits).
fn temp_file_pid(entry: &str, name: &str) -> Option<u32> {
    let rest = entry
        .strip_prefix('.')?
        .strip_prefix(name)?
        .strip_prefix('.')?
        .strip_suffix(".tmp")?;
    let (pid, k) = rest.split_once('.')?;
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    if !digits(pid) || !digits(k) {
        return None;
    }
    pid.parse().ok()
}

/// Linux's `USER_HZ`, the unit of the start times in `/proc/PID/stat`: 100 on every
/// architecture Rust builds Linux programs for.
#[cfg(target_os = "linux")]
const USER_HZ: u64 = 100;

/// When process `pid` started, in seconds since the epoch, rounded down (`/proc/stat`'s
/// boot time and the 22nd field of `/proc/PID/stat`); `None` if it cannot be read (the
/// process is gone, or `/proc` is not there).
#[cfg(target_os = "linux")]
fn process_start(pid: u32) -> Option<u64> {
    let stat = fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // `pid (comm) state ppid …`: the command name may hold spaces and parentheses.
    let after = &stat[stat.rfind(')')? + 1..];
    let ticks: u64 = after.split_whitespace().nth(19)?.parse().ok()?;
    let boot: u64 = fs::read_to_string("/proc/stat")
        .ok()?
        .lines()
        .find_map(|l| l.strip_prefix("btime "))?
        .trim()
        .parse()
        .ok()?;
    Some(boot + ticks / USER_HZ)
}

/// Whether the temporary file `meta` of process `pid` can no longer be written by its
/// writer: no process has that id (`/proc/PID` is not there), or the one that has it now
/// started more than 2 s after the file was last written to (an id used again; the
/// margin covers the whole seconds of the boot time). This process's own files are
/// never stale.
#[cfg(target_os = "linux")]
fn writer_is_gone(pid: u32, meta: &fs::Metadata) -> bool {
    if pid == std::process::id() {
        return false;
    }
    if !Path::new(&format!("/proc/{pid}")).exists() {
        return true;
    }
    let written = meta
        .modified()
        .ok()
        .and_then(|m| m.duration_since(std::time::UNIX_EPOCH).ok());
    match (process_start(pid), written) {
        (Some(start), Some(written)) => start > written.as_secs().saturating_add(2),
        _ => false,
    }
}

/// Removes from `dir` the temporary files of earlier writes to `name` whose writer is
/// gone ([`writer_is_gone`]), left by a process killed outright (`kill -9`, an
/// out-of-memory kill) while it wrote: only regular files named exactly as this module
/// names them for `name` and owned by this process's user; another writer's live file is
/// kept. Best effort: an entry that cannot be read or removed is left as it is, and
/// nothing happens where `/proc` is not mounted (or off Linux).
pub(crate) fn remove_stale_temp_files(dir: &Path, name: &str) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::fs::MetadataExt;
        // `/proc/self` belongs to this process's effective user.
        let Ok(me) = fs::metadata("/proc/self") else {
            return;
        };
        let Ok(entries) = fs::read_dir(dir) else {
            return;
        };
        for entry in entries.flatten() {
            let file_name = entry.file_name();
            let Some(pid) = file_name
                .to_str()
                .and_then(|entry| temp_file_pid(entry, name))
            else {
                continue;
            };
            let Ok(meta) = entry.metadata() else {
                continue;
            };
            if meta.file_type().is_file() && meta.uid() == me.uid() && writer_is_gone(pid, &meta) {
                let _ = fs::remove_file(entry.path());
            }
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (dir, name);
}

static COUNTER: AtomicU64 = AtomicU64::new(0);

/// Creates a new, uniquely named temporary file in `dir`, next to `name`, after removing
/// the temporary files that killed writers of `name` left there
/// ([`remove_stale_temp_files`]).
fn create_temp(dir: &Path, name: &str) -> io::Result<(File, TempGuard)> {
    remove_stale_temp_files(dir, name);
    let mut last = None;
    for _ in 0..100 {
        let path = dir.join(temp_name(name, COUNTER.fetch_add(1, Ordering::Relaxed)));
        let mut file = None;
        let made = TempGuard::create(path, |p| {
            file = Some(
                OpenOptions::new()
                    .read(true)
                    .write(true)
                    .create_new(true)
                    .open(p)?,
            );
            Ok(())
        });
        match made {
            Ok(guard) => return Ok((file.expect("created"), guard)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => last = Some(e),
            Err(e) => return Err(e),
        }
    }
    Err(last.unwrap_or_else(|| io::Error::other("cannot create a temporary file")))
}

/// How a path is to be written.
#[derive(Debug, PartialEq)]
enum Target {
    /// Temporary file + rename onto this path (a regular file, or nothing yet).
    Replace(PathBuf),
    /// Written in place: a FIFO, a character device, a socket, a `/proc` or `/dev` entry.
    Direct(PathBuf),
}

/// Follows symbolic links from `path` (at most 40, like the kernel) and decides how to write.
fn resolve(path: &Path) -> io::Result<Target> {
    if path.as_os_str().to_string_lossy().ends_with('/') {
        return Err(io::Error::new(
            io::ErrorKind::IsADirectory,
            "names a directory (it ends in /), not a file",
        ));
    }
    let mut path = path.to_path_buf();
    for _ in 0..40 {
        let meta = match fs::symlink_metadata(&path) {
            Ok(m) => m,
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                missing_parent(&path)?;
                return Ok(Target::Replace(path));
            }
            Err(e) if e.kind() == io::ErrorKind::NotADirectory => {
                missing_parent(&path)?;
                return Err(e);
            }
            Err(e) => return Err(e),
        };
        let kind = meta.file_type();
        if kind.is_symlink() {
            let link = fs::read_link(&path)?;
            // `/dev/stdout` -> `/proc/self/fd/1` -> `pipe:[…]`: not a file to replace.
            if link.starts_with("/proc") || link.starts_with("/dev") || !is_plain(&link) {
                return Ok(Target::Direct(path));
            }
            path = match path.parent() {
                Some(dir) if link.is_relative() => dir.join(link),
                _ => link,
            };
        } else if kind.is_file() {
            return Ok(Target::Replace(path));
        } else if kind.is_dir() {
            return Err(io::Error::new(
                io::ErrorKind::IsADirectory,
                "is a directory, not a file",
            ));
        } else {
            return Ok(Target::Direct(path));
        }
    }
    Err(io::Error::other("too many levels of symbolic links"))
}

/// For a `path` that does not exist: an error naming the ancestor that keeps it from being
/// created (a directory that does not exist, or a file where a directory should be), or
/// `Ok` if its directory exists.
fn missing_parent(path: &Path) -> io::Result<()> {
    let dir = parent_dir(path);
    let mut missing = None;
    for a in dir.ancestors().filter(|a| !a.as_os_str().is_empty()) {
        match fs::metadata(a) {
            Ok(m) if m.is_dir() => break,
            Ok(_) => {
                return Err(io::Error::new(
                    io::ErrorKind::NotADirectory,
                    format!("{} is not a directory", a.display()),
                ))
            }
            Err(_) => missing = Some(a),
        }
    }
    match missing {
        Some(_) => Err(io::Error::new(
            io::ErrorKind::NotFound,
            format!("the directory {} does not exist", dir.display()),
        )),
        None => Ok(()),
    }
}

/// Whether a link target reads like a path (`pipe:[123]`, `socket:[9]` do not).
fn is_plain(link: &Path) -> bool {
    let s = link.to_string_lossy();
    !(s.contains(":[") && s.ends_with(']'))
}

fn write_replace(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> io::Result<()> {
    let name = file_name(path)?;
    let (file, guard) = create_temp(parent_dir(path), &name)?;
    let mut w = BufWriter::new(file);
    write(&mut w)?;
    let file = w.into_inner().map_err(io::IntoInnerError::into_error)?;
    // Keep the permissions of a file that is replaced.
    if let Ok(meta) = fs::metadata(path) {
        if meta.is_file() {
            let _ = fs::set_permissions(guard.path(), meta.permissions());
        }
    }
    sync_file(&file, guard.path())?;
    drop(file);
    guard.persist(path)
}

fn write_direct(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> io::Result<()> {
    let file = OpenOptions::new().write(true).open(path)?;
    let mut w = BufWriter::new(file);
    write(&mut w)?;
    w.flush()
}

fn write_inner(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> io::Result<()> {
    match resolve(path)? {
        Target::Replace(p) => write_replace(&p, write),
        Target::Direct(p) => write_direct(&p, write),
    }
}

/// A file being written atomically piece by piece (for outputs too large to assemble in
/// memory): [`AtomicFile::create`] opens a temporary file, [`AtomicFile::file`] gives it
/// for writing (seeking is allowed), [`AtomicFile::commit`] puts it in place; dropping it
/// uncommitted removes the temporary file and leaves the target as it was.
///
/// The target is resolved as [`write_atomic_with`] does. A regular file (or nothing) is
/// replaced by renaming the temporary file, written next to it, over it; a FIFO, a
/// character device or a socket gets its temporary file in the system's temporary directory
/// and receives its contents only at [`AtomicFile::commit`], so that nothing reaches it if
/// the writing fails part-way.
pub(crate) struct AtomicFile {
    file: File,
    guard: TempGuard,
    target: Target,
}

impl AtomicFile {
    /// Opens the temporary file for `path` (see [`AtomicFile`]).
    ///
    /// # Errors
    /// The I/O error: `path` is a directory, its directory is missing or not writable.
    pub(crate) fn create(path: &Path) -> io::Result<Self> {
        let target = resolve(path)?;
        let (dir, name) = match &target {
            Target::Replace(p) => (parent_dir(p).to_path_buf(), file_name(p)?),
            Target::Direct(p) => (std::env::temp_dir(), file_name(p)?),
        };
        let (file, guard) = create_temp(&dir, &name)?;
        Ok(Self {
            file,
            guard,
            target,
        })
    }

    /// The temporary file.
    pub(crate) fn file(&mut self) -> &mut File {
        &mut self.file
    }

    /// Puts the written file in place: renamed over the target (keeping a replaced file's
    /// permissions), or copied into a FIFO or device.
    ///
    /// # Errors
    /// The I/O error; the temporary file is then removed.
    pub(crate) fn commit(mut self) -> io::Result<()> {
        match &self.target {
            Target::Replace(p) => {
                if let Ok(meta) = fs::metadata(p) {
                    if meta.is_file() {
                        let _ = fs::set_permissions(self.guard.path(), meta.permissions());
                    }
                }
                sync_file(&self.file, self.guard.path())?;
                drop(self.file);
                self.guard.persist(p)
            }
            Target::Direct(p) => {
                use std::io::{Seek, SeekFrom};
                self.file.seek(SeekFrom::Start(0))?;
                let mut out = OpenOptions::new().write(true).open(p)?;
                io::copy(&mut self.file, &mut out)?;
                out.flush()
            }
        }
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.file.write(buf)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.file.flush()
    }
}

impl io::Seek for AtomicFile {
    fn seek(&mut self, pos: io::SeekFrom) -> io::Result<u64> {
        self.file.seek(pos)
    }
}

fn file_name(path: &Path) -> io::Result<String> {
    Ok(path
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "not a file name"))?
        .to_string_lossy()
        .into_owned())
}

fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// Writes `path` atomically through `write`: the contents go to a temporary file in the
/// same directory, which is flushed, synced to the disk (`fsync`) and renamed over
/// `path`, and the directory is synced after the rename. On any error before the rename
/// (including one returned by `write`) the temporary file is removed and `path` is left as
/// it was, so a reader sees either the old file, or nothing, or the complete new one; once
/// the call has returned `Ok`, a power cut does not undo or truncate the new file.
/// A symbolic link is followed (the file it points to is replaced, the link kept); a FIFO,
/// character device or socket is written directly, without syncing (see the module
/// documentation). Temporary files of earlier writes to `path` whose writer was killed
/// are removed ([`remove_stale_temp_files`]).
///
/// The syncs were left out for a while (they made a short `apcd learn` wait on the disk):
/// they are what the atomic rename needs to mean anything after a power cut, so they are
/// back, and their cost is in `BENCHMARKS.md` ("Durable writes").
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

    #[test]
    fn messages_name_what_keeps_the_file_from_being_written() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let msg = |p: &Path| write_atomic(p, b"x").unwrap_err().to_string();
        fs::create_dir(d.join("sub")).unwrap();
        fs::write(d.join("file"), b"old").unwrap();
        let shown = |rel: &str| d.join(rel).display().to_string();
        for (path, want) in [
            ("sub", "is a directory, not a file".to_string()),
            (
                "sub/",
                "names a directory (it ends in /), not a file".into(),
            ),
            (
                "new/",
                "names a directory (it ends in /), not a file".into(),
            ),
            (
                "nope/a.json",
                format!("the directory {} does not exist", shown("nope")),
            ),
            (
                "nope/deeper/a.json",
                format!("the directory {} does not exist", shown("nope/deeper")),
            ),
            (
                "file/a.json",
                format!("{} is not a directory", shown("file")),
            ),
            (
                "file/x/a.json",
                format!("{} is not a directory", shown("file")),
            ),
        ] {
            let p = d.join(path);
            let m = msg(&p);
            assert_eq!(
                m,
                format!("{}: cannot write: {want}", p.display()),
                "{path}"
            );
        }
        assert_eq!(fs::read(d.join("file")).unwrap(), b"old");
        assert_eq!(entries(d), vec!["file", "sub"]);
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

    #[cfg(unix)]
    #[test]
    fn a_symlink_is_kept_and_its_target_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let real = dir.path().join("real.json");
        fs::write(&real, b"old").unwrap();
        let link = dir.path().join("link.json");
        std::os::unix::fs::symlink("real.json", &link).unwrap();
        write_atomic(&link, b"new").unwrap();
        assert!(fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(fs::read(&real).unwrap(), b"new");
        assert_eq!(entries(dir.path()), vec!["link.json", "real.json"]);
        // A dangling link gets its target created.
        let dangling = dir.path().join("d.json");
        std::os::unix::fs::symlink("made.json", &dangling).unwrap();
        write_atomic(&dangling, b"x").unwrap();
        assert!(fs::symlink_metadata(&dangling)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(fs::read(dir.path().join("made.json")).unwrap(), b"x");
    }

    #[cfg(unix)]
    #[test]
    fn a_fifo_is_written_in_place() {
        use std::os::unix::fs::FileTypeExt;
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("f");
        let made = std::process::Command::new("mkfifo").arg(&fifo).status();
        if !made.is_ok_and(|s| s.success()) {
            eprintln!("skipped: mkfifo is not available");
            return;
        }
        let reader = {
            let fifo = fifo.clone();
            std::thread::spawn(move || fs::read(&fifo).unwrap())
        };
        write_atomic(&fifo, b"through the pipe").unwrap();
        assert_eq!(reader.join().unwrap(), b"through the pipe");
        assert!(fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo());
        assert_eq!(entries(dir.path()), vec!["f"]);
    }

    #[cfg(unix)]
    #[test]
    fn a_character_device_is_written_in_place() {
        use std::os::unix::fs::FileTypeExt;
        let dir = tempfile::tempdir().unwrap();
        let dev = dir.path().join("null");
        // The same device as /dev/null (1, 3); needs the right to create device nodes.
        let made = std::process::Command::new("mknod")
            .arg(&dev)
            .args(["c", "1", "3"])
            .stderr(std::process::Stdio::null())
            .status();
        if !made.is_ok_and(|s| s.success()) {
            eprintln!("skipped: cannot create a device node here");
            return;
        }
        write_atomic(&dev, b"discarded").unwrap();
        assert!(fs::symlink_metadata(&dev)
            .unwrap()
            .file_type()
            .is_char_device());
        assert_eq!(entries(dir.path()), vec!["null"]);
    }

    #[test]
    fn links_into_dev_and_proc_are_written_directly() {
        assert_eq!(
            resolve(Path::new("/dev/stdout")).unwrap(),
            Target::Direct(PathBuf::from("/dev/stdout"))
        );
        assert!(is_plain(Path::new("a/b.json")));
        assert!(!is_plain(Path::new("pipe:[1234]")));
    }

    #[test]
    fn pending_temp_files_are_listed_and_removed() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("big.json");
        let e = write_atomic_with(&p, |w| {
            w.write_all(b"partial")?;
            let listed: Vec<PathBuf> = pending()
                .iter()
                .filter(|q| q.starts_with(dir.path()))
                .cloned()
                .collect();
            assert_eq!(listed.len(), 1, "{listed:?}");
            // What a signal handler does while the write is under way (for this test's
            // directory only: the other tests, in this process, are writing too).
            assert_eq!(remove_pending_temp_files_under(dir.path()), 1);
            assert!(!listed[0].exists());
            Err(io::Error::other("interrupted"))
        });
        assert!(e.is_err());
        assert!(entries(dir.path()).is_empty());
        assert!(pending().iter().all(|q| !q.starts_with(dir.path())));
    }

    /// Issue 23, item 15: the temporary files a killed writer left next to the target
    /// (`.NAME.PID.K.tmp`) are removed by the next write to that target, if their writer
    /// is gone; a live writer's, this process's, other targets' and other names are kept.
    #[cfg(target_os = "linux")]
    #[test]
    fn temp_files_of_writers_that_are_gone_are_removed_by_the_next_write() {
        use std::process::Command;
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        // A writer that is gone: a child that has exited and been waited for.
        let mut gone = Command::new("true").spawn().unwrap();
        let dead = gone.id();
        gone.wait().unwrap();
        // A writer still running.
        let mut live = Command::new("sleep").arg("60").spawn().unwrap();
        let alive = live.id();
        let me = std::process::id();
        let stale = [
            format!(".p.json.{dead}.0.tmp"),
            format!(".p.json.{dead}.17.tmp"),
        ];
        let kept = [
            format!(".p.json.{alive}.0.tmp"),
            format!(".p.json.{me}.999999.tmp"),
            format!(".q.json.{dead}.0.tmp"),
            format!(".p.json.{dead}.0.tmp.bak"),
            format!("p.json.{dead}.0.tmp"),
            format!(".p.json.{dead}.x.tmp"),
            format!(".p.json.{dead}..tmp"),
            format!(".p.json.+{dead}.0.tmp"),
            "other".to_string(),
        ];
        for name in stale.iter().chain(&kept) {
            fs::write(d.join(name), b"partial").unwrap();
        }
        // A directory of that name is not a temporary file of this writer.
        fs::create_dir(d.join(format!(".p.json.{dead}.5.tmp"))).unwrap();
        write_atomic(&d.join("p.json"), b"done").unwrap();
        let mut want: Vec<String> = kept.to_vec();
        want.push(format!(".p.json.{dead}.5.tmp"));
        want.push("p.json".into());
        want.sort();
        assert_eq!(entries(d), want);
        // The streaming writer (`.npz` policies, rollouts) does the same.
        fs::write(d.join(format!(".p.json.{dead}.3.tmp")), b"partial").unwrap();
        let mut f = AtomicFile::create(&d.join("p.json")).unwrap();
        f.write_all(b"again").unwrap();
        f.commit().unwrap();
        assert_eq!(entries(d), want);
        assert_eq!(fs::read(d.join("p.json")).unwrap(), b"again");
        // Once the live writer is gone too, its file goes with the next write.
        live.kill().unwrap();
        live.wait().unwrap();
        write_atomic(&d.join("p.json"), b"done").unwrap();
        want.retain(|n| *n != format!(".p.json.{alive}.0.tmp"));
        assert_eq!(entries(d), want);
    }

    /// A process id in use again by a process that started after the temporary file was
    /// last written to cannot be its writer: the file is removed.
    #[cfg(target_os = "linux")]
    #[test]
    fn a_temp_file_older_than_the_process_that_has_its_pid_now_is_removed() {
        use std::process::Command;
        use std::time::{Duration, SystemTime};
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let mut live = Command::new("sleep").arg("60").spawn().unwrap();
        let alive = live.id();
        let old = d.join(format!(".p.json.{alive}.0.tmp"));
        let f = File::create(&old).unwrap();
        f.set_modified(SystemTime::now() - Duration::from_secs(3600))
            .unwrap();
        drop(f);
        let recent = d.join(format!(".p.json.{alive}.1.tmp"));
        fs::write(&recent, b"being written").unwrap();
        write_atomic(&d.join("p.json"), b"done").unwrap();
        live.kill().unwrap();
        live.wait().unwrap();
        assert!(!old.exists());
        assert!(recent.exists());
    }

    /// Issue 23, item 16: a replaced file is synced before the rename and its directory
    /// after it (both writers); a FIFO written in place is not synced.
    #[test]
    fn files_are_synced_before_the_rename_and_the_directory_after() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let p = d.join("a.json");
        let temp_of = |events: &[Event]| match events.first() {
            Some(Event::SyncFile(t)) => t.clone(),
            other => panic!("{other:?}"),
        };
        for round in 0..2 {
            take_events();
            write_atomic(&p, b"x").unwrap();
            let events = take_events();
            let temp = temp_of(&events);
            assert!(temp.starts_with(d) && temp != p, "{temp:?}");
            assert_eq!(
                events,
                vec![
                    Event::SyncFile(temp.clone()),
                    Event::Rename(temp, p.clone()),
                    Event::SyncDir(d.to_path_buf()),
                ],
                "round {round}"
            );
            take_events();
            let mut f = AtomicFile::create(&p).unwrap();
            f.write_all(b"y").unwrap();
            f.commit().unwrap();
            let events = take_events();
            let temp = temp_of(&events);
            assert_eq!(
                events,
                vec![
                    Event::SyncFile(temp.clone()),
                    Event::Rename(temp, p.clone()),
                    Event::SyncDir(d.to_path_buf()),
                ]
            );
        }
        // A relative path in the working directory syncs ".".
        assert_eq!(parent_dir(Path::new("a.json")), Path::new("."));
        // A failing writer syncs and renames nothing.
        take_events();
        let _ = write_atomic_with(&p, |_| Err(io::Error::other("boom")));
        assert_eq!(take_events(), vec![]);
    }

    #[test]
    fn a_directory_is_refused_with_a_clear_message() {
        let dir = tempfile::tempdir().unwrap();
        let e = write_atomic(dir.path(), b"x").unwrap_err();
        assert!(e.to_string().contains("is a directory"), "{e}");
    }
}
