//! Files the tool reads from data and writes for the user, handled so that bad input cannot reach
//! outside the place asked for and no output is ever left half-written.
//!
//! - [`write_atomic`] is the one writer of every output file: whole or absent (a temporary file in the
//!   destination's folder, renamed over it; removed on any failure). A symlink is followed, never
//!   replaced; an existing destination that is not a regular file (a FIFO, a character device,
//!   `/dev/stdout`) is written directly, since renaming over it would replace it.
//! - [`check_output_dir`] / [`check_output_file`] find an unwritable destination before the work starts.
//! - [`safe_file_name`] admits a name from data (a nuScenes sample token, a camera name) as a file name.
//! - [`path_inside`] resolves a relative path from a data file (an image of `frame.json`) and keeps it
//!   inside its folder, symlinks included.

use std::fs;
use std::io::{self, Write};
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};

/// Symlinks followed at most when resolving an output path (Linux's own limit is 40).
const MAX_SYMLINKS: usize = 40;

fn io_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("{}: {e}", path.display()))
}

/// `path` with every symlink of its last component followed, for a path that does not exist (a
/// dangling link's target, so that the file is created where the link points).
fn resolve_symlinks(path: &Path) -> Result<PathBuf> {
    let mut p = path.to_path_buf();
    for _ in 0..MAX_SYMLINKS {
        match fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
                let target = fs::read_link(&p).map_err(|e| io_err(&p, e))?;
                p = match p.parent() {
                    Some(dir) if target.is_relative() => dir.join(target),
                    _ => target,
                };
            }
            _ => return Ok(p),
        }
    }
    Err(io_err(path, format!("more than {MAX_SYMLINKS} levels of symbolic links")))
}

/// The folder a file at `path` lives in (`.` for a bare name).
fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// A fresh temporary name beside `target`: hidden, unique in this process and across processes.
fn temp_path(target: &Path) -> Result<PathBuf> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let name = target.file_name().ok_or_else(|| io_err(target, "not a file name"))?;
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let tmp = format!(".{}.{}-{n}.partial", name.to_string_lossy(), std::process::id());
    Ok(parent_dir(target).join(tmp))
}

/// Writes the file at `path` through `write`, whole or not at all.
///
/// A regular (or not yet existing) destination gets a temporary file beside it (same folder, so the
/// rename is atomic), flushed to disk and renamed over it; the temporary file is removed when `write`,
/// the flush or the rename fails, and an existing file keeps its permissions. A symlink is followed:
/// its target is written, the link stays. An existing destination that is not a regular file (FIFO,
/// character device, `/dev/stdout`) is opened and written directly. Errors name `path`.
pub fn write_atomic(path: &Path, write: impl FnOnce(&mut dyn Write) -> io::Result<()>) -> Result<()> {
    let (target, existing) = match destination(path)? {
        Destination::Direct => {
            let mut f = fs::OpenOptions::new().write(true).open(path).map_err(|e| io_err(path, e))?;
            return write(&mut f).and_then(|()| f.flush()).map_err(|e| io_err(path, e));
        }
        Destination::Replace { target, existing } => (target, existing),
    };
    let tmp = temp_path(&target)?;
    // create_new: never write through something planted at the temporary name.
    let file = fs::OpenOptions::new().write(true).create_new(true).open(&tmp).map_err(|e| io_err(path, e))?;
    let result = (|| -> io::Result<()> {
        let mut w = io::BufWriter::new(file);
        write(&mut w)?;
        let file = w.into_inner().map_err(|e| e.into_error())?;
        if let Some(m) = &existing {
            file.set_permissions(m.permissions())?;
        }
        file.sync_all()?;
        fs::rename(&tmp, &target)
    })();
    result.map_err(|e| {
        let _ = fs::remove_file(&tmp);
        io_err(path, e)
    })
}

/// How [`write_atomic`] writes a path.
enum Destination {
    /// An existing FIFO, device or socket (also through a link such as `/dev/stdout`): opened and written.
    Direct,
    /// A regular file, existing or not, at `target` (symlinks resolved): a temporary file renamed over it.
    Replace { target: PathBuf, existing: Option<fs::Metadata> },
}

fn destination(path: &Path) -> Result<Destination> {
    // fs::metadata follows links the way the kernel does (also /proc/self/fd links to pipes).
    match fs::metadata(path) {
        Ok(m) if m.is_dir() => Err(io_err(path, "is a directory")),
        Ok(m) if !m.is_file() => Ok(Destination::Direct),
        Ok(m) => {
            let target = fs::canonicalize(path).map_err(|e| io_err(path, e))?;
            Ok(Destination::Replace { target, existing: Some(m) })
        }
        // A new file, or a dangling link: created where the link points.
        Err(e) if e.kind() == io::ErrorKind::NotFound => {
            Ok(Destination::Replace { target: resolve_symlinks(path)?, existing: None })
        }
        Err(e) => Err(io_err(path, e)),
    }
}

/// [`write_atomic`] of a byte string.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic(path, |w| w.write_all(bytes))
}

/// Creates `dir` if needed and checks that a file can be made in it (by making and removing an empty
/// temporary file), so that an unwritable output folder is found before any work is done.
pub fn check_output_dir(dir: &Path) -> Result<()> {
    fs::create_dir_all(dir).map_err(|e| io_err(dir, format!("cannot create the output folder: {e}")))?;
    let probe = temp_path(&dir.join("write-check"))?;
    match fs::OpenOptions::new().write(true).create_new(true).open(&probe) {
        Ok(_) => {
            let _ = fs::remove_file(&probe);
            Ok(())
        }
        Err(e) => Err(io_err(dir, format!("the output folder is not writable: {e}"))),
    }
}

/// Checks that [`write_atomic`] could write `path`: an existing non-regular destination is written
/// directly (nothing to check without opening it, which would block on a FIFO), anything else needs
/// a writable existing folder (not created here: a mistyped folder is reported, not made).
pub fn check_output_file(path: &Path) -> Result<()> {
    let target = match destination(path)? {
        Destination::Direct => return Ok(()),
        Destination::Replace { target, .. } => target,
    };
    let dir = parent_dir(&target);
    if !dir.is_dir() {
        return Err(io_err(path, format!("the folder {} does not exist", dir.display())));
    }
    let probe = temp_path(&target)?;
    match fs::OpenOptions::new().write(true).create_new(true).open(&probe) {
        Ok(_) => {
            let _ = fs::remove_file(&probe);
            Ok(())
        }
        Err(e) => Err(io_err(path, format!("cannot write in {}: {e}", dir.display()))),
    }
}

/// The longest name [`safe_file_name`] admits (file systems allow 255 bytes, the caller adds a suffix).
pub const MAX_FILE_NAME: usize = 200;

/// `name` when it is safe as a file name taken from data: 1 to [`MAX_FILE_NAME`] characters of
/// `A-Z a-z 0-9 _ - .`, not starting with `.` (so never `.`, `..` or hidden), no path separator. Else an
/// error naming `what` and the name.
pub fn safe_file_name<'a>(name: &'a str, what: &str) -> Result<&'a str> {
    let ok = !name.is_empty()
        && name.len() <= MAX_FILE_NAME
        && !name.starts_with('.')
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.');
    if ok {
        Ok(name)
    } else {
        Err(Error::Invalid(format!(
            "{what} {name:?} cannot be a file name: it must be 1 to {MAX_FILE_NAME} characters of A-Z a-z 0-9 _ - . \
             not starting with a dot"
        )))
    }
}

/// `dir/rel` for a path `rel` read from a data file in `dir`, confined to `dir`: `rel` must be relative
/// without `..`, and the file it names (symlinks resolved) must lie inside `dir` (symlinks resolved).
/// `what` names the field in errors.
pub fn path_inside(dir: &Path, rel: &str, what: &str) -> Result<PathBuf> {
    let p = Path::new(rel);
    if rel.is_empty() || !p.components().all(|c| matches!(c, Component::Normal(_) | Component::CurDir)) {
        return Err(Error::Invalid(format!(
            "{what} {rel:?} must be a relative path inside the folder {} (no absolute path, no `..`)",
            dir.display()
        )));
    }
    let joined = dir.join(p);
    let real_dir = fs::canonicalize(dir).map_err(|e| io_err(dir, e))?;
    let real = fs::canonicalize(&joined).map_err(|e| io_err(&joined, e))?;
    if !real.starts_with(&real_dir) {
        return Err(Error::Invalid(format!(
            "{what} {rel:?} resolves to {}, outside the folder {}",
            real.display(),
            real_dir.display()
        )));
    }
    Ok(joined)
}
