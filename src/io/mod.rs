//! Input and output: extended XYZ configurations (`extxyz`, MODEL.md "Configuration files:
//! extended XYZ") and numpy `.npy` arrays ([`npy`]), and the rules every output obeys:
//!
//! - a regular file is replaced atomically (a temporary file in the same directory, synced,
//!   then renamed over it), so a crash never leaves a half-written file under the final name;
//! - an existing symbolic link is written through (its target is replaced, the link stays);
//! - an existing special file (a character device such as /dev/null, a FIFO, a socket) is
//!   written into as it is, never replaced by a regular file;
//! - outputs are checked before any long computation (`check_output_path`) and may not be
//!   an input of the same command (`refuse_same_file`).

pub(crate) mod extxyz;
pub mod lammps;
pub mod lammps_aqs;
pub mod npy;

pub use extxyz::{format_extxyz, parse_extxyz, read_extxyz, validate_state, write_extxyz};

use crate::{Error, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Symbolic links followed at most when resolving an output path (as the kernel's ELOOP limit).
const MAX_SYMLINKS: usize = 40;

/// The path a write to `path` lands on: `path` itself, or the final target of a chain of
/// symbolic links (relative targets are taken relative to the link's directory).
fn resolve_links(path: &Path) -> Result<PathBuf> {
    let mut p = path.to_path_buf();
    for _ in 0..MAX_SYMLINKS {
        match std::fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
                let target = std::fs::read_link(&p).map_err(|e| Error::io(&p, e))?;
                p = match p.parent() {
                    Some(dir) if target.is_relative() => dir.join(target),
                    _ => target,
                };
            }
            _ => return Ok(p),
        }
    }
    Err(Error::io(path, std::io::Error::other("too many levels of symbolic links")))
}

/// The directory a file `path` lives in ("." for a bare file name).
fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Check, before any work, that `path` can be an output file: it names a file, is not a
/// directory, and its directory exists. `option` names the command-line option in messages.
pub(crate) fn check_output_path(path: &Path, option: &str) -> Result<()> {
    match std::fs::metadata(path) {
        Ok(m) if m.is_dir() => {
            return Err(Error::InvalidArgument(format!("{option} {}: is a directory, not a file", path.display())))
        }
        // A device, FIFO or socket (e.g. /dev/stdout): written into as it is.
        Ok(m) if !m.is_file() => return Ok(()),
        _ => {}
    }
    let target = output_target(path)?;
    if target.file_name().is_none() {
        return Err(Error::InvalidArgument(format!("{option} {}: the path does not name a file", path.display())));
    }
    let dir = parent_dir(&target);
    if !dir.is_dir() {
        return Err(Error::io(
            path,
            std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("the directory {} does not exist (create it first)", dir.display()),
            ),
        ));
    }
    Ok(())
}

/// Where a regular output `path` is created or replaced: the file a symbolic link (chain) ends
/// at, canonical where it exists (the kernel's resolution, /proc links included), else by
/// following the links by hand (a dangling link is written at its target).
fn output_target(path: &Path) -> Result<PathBuf> {
    match std::fs::canonicalize(path) {
        Ok(p) => Ok(p),
        Err(_) => resolve_links(path),
    }
}

/// `path` made absolute with its symbolic links resolved, for comparing files: the file's own
/// canonical path where it exists, else its directory's joined with its name.
fn canonical(path: &Path) -> Option<PathBuf> {
    std::fs::canonicalize(path).ok().or_else(|| {
        let dir = std::fs::canonicalize(parent_dir(path)).ok()?;
        Some(dir.join(path.file_name()?))
    })
}

/// Refuse two paths of one command that name the same file (an output over an input, or two
/// outputs over each other), comparing canonicalized paths.
pub(crate) fn refuse_same_file(paths: &[(&str, &Path)]) -> Result<()> {
    for (k, (opt_a, a)) in paths.iter().enumerate() {
        for (opt_b, b) in &paths[k + 1..] {
            if let (Some(ca), Some(cb)) = (canonical(a), canonical(b)) {
                if ca == cb {
                    return Err(Error::InvalidArgument(format!(
                        "{opt_a} {} and {opt_b} {} are the same file ({}): give a different output path",
                        a.display(),
                        b.display(),
                        ca.display()
                    )));
                }
            }
        }
    }
    Ok(())
}

/// Write `bytes` to `path` (see the module's rules): atomically for a regular or new file,
/// through a symbolic link to its target, in place for a special file.
pub(crate) fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    match std::fs::metadata(path) {
        Ok(meta) if meta.is_dir() => return Err(Error::io(path, std::io::Error::other("is a directory, not a file"))),
        Ok(meta) if !meta.is_file() => {
            // A device, FIFO or socket: write into it (through any links, as the kernel resolves
            // them); renaming over it would replace it.
            let mut f = std::fs::OpenOptions::new().write(true).open(path).map_err(|e| Error::io(path, e))?;
            return f.write_all(bytes).and_then(|()| f.flush()).map_err(|e| Error::io(path, e));
        }
        _ => {}
    }
    let target = output_target(path)?;
    let Some(file_name) = target.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return Err(Error::InvalidArgument(format!(
            "cannot write to '{}': the path does not name a file",
            path.display()
        )));
    };
    let dir = parent_dir(&target);
    let tmp = dir.join(format!(".{file_name}.tmp{}", std::process::id()));
    let result = (|| -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        Ok(())
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    if let Err(e) = std::fs::rename(&tmp, &target) {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    Ok(())
}

/// Write `text` to `path` by [`write_atomically`].
pub(crate) fn write_text(path: &Path, text: &str) -> Result<()> {
    write_atomically(path, text.as_bytes())
}

/// Whether `name` is a temporary file [`write_atomically`] makes for the file `of`
/// (`.NAME.tmpPID`), left behind by a process killed mid-write.
pub(crate) fn is_temporary_of(name: &str, of: &str) -> bool {
    name.strip_prefix('.')
        .and_then(|r| r.strip_prefix(of))
        .and_then(|r| r.strip_prefix(".tmp"))
        .is_some_and(|pid| !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()))
}

/// Whether `name` is a temporary file of [`write_atomically`] for any file (`.NAME.tmpPID`).
fn is_temporary(name: &str) -> bool {
    name.strip_prefix('.')
        .and_then(|r| r.rfind(".tmp").map(|at| &r[..at]))
        .is_some_and(|base| !base.is_empty() && is_temporary_of(name, base))
}

/// Remove the temporaries of [`write_atomically`] directly in `dir` (`.NAME.tmpPID`, not
/// recursive): left by a process killed mid-write, they hold a partial copy and are never read.
/// Only a caller that holds `dir`'s lock may call it: a running writer's temporary would go too.
pub(crate) fn remove_stale_temporaries(dir: &Path) -> Result<()> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(Error::io(dir, e)),
    };
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let name = entry.file_name();
        if name.to_str().is_some_and(is_temporary) && entry.file_type().map_err(|e| Error::io(dir, e))?.is_file() {
            std::fs::remove_file(entry.path()).map_err(|e| Error::io(entry.path(), e))?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stale_temporaries_are_removed_and_nothing_else() {
        let d = scratch("stale");
        for name in [".checkpoint.json.tmp123", ".outcome.json.tmp9", "steps.csv", ".tmp5", ".x.tmp", "a.tmp12"] {
            std::fs::write(d.join(name), "x").unwrap();
        }
        remove_stale_temporaries(&d).unwrap();
        let mut left: Vec<String> =
            std::fs::read_dir(&d).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        left.sort();
        assert_eq!(left, [".tmp5", ".x.tmp", "a.tmp12", "steps.csv"]);
        remove_stale_temporaries(&d.join("missing")).unwrap();
        let _ = std::fs::remove_dir_all(&d);
    }

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("chargran_io_{name}_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_symlink_is_written_through_and_stays_a_link() {
        let d = scratch("link");
        let target = d.join("target.txt");
        std::fs::write(&target, "old").unwrap();
        let link = d.join("link.txt");
        std::os::unix::fs::symlink("target.txt", &link).unwrap();
        write_text(&link, "new").unwrap();
        assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "new");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn a_character_device_is_written_into_not_replaced() {
        use std::os::unix::fs::FileTypeExt;
        write_text(Path::new("/dev/null"), "discarded").unwrap();
        assert!(std::fs::metadata("/dev/null").unwrap().file_type().is_char_device());
    }

    #[test]
    fn outputs_are_checked_before_work_and_may_not_be_inputs() {
        let d = scratch("check");
        let missing = d.join("no/such/dir/out.xyz");
        let e = check_output_path(&missing, "-o").unwrap_err().to_string();
        assert!(e.contains("does not exist"), "{e}");
        assert!(check_output_path(&d, "-o").unwrap_err().to_string().contains("is a directory"));
        assert!(check_output_path(&d.join("fresh.xyz"), "-o").is_ok());
        let input = d.join("in.xyz");
        std::fs::write(&input, "x").unwrap();
        let e = refuse_same_file(&[("input", &input), ("--forces", &d.join("./in.xyz"))]).unwrap_err().to_string();
        assert!(e.contains("same file"), "{e}");
        assert!(refuse_same_file(&[("input", &input), ("--forces", &d.join("f.npy"))]).is_ok());
        assert!(is_temporary_of(".steps.csv.tmp123", "steps.csv") && !is_temporary_of(".steps.csv.tmp", "steps.csv"));
        let _ = std::fs::remove_dir_all(&d);
    }
}
