//! Run directories (README, "Run directories"): which files chargran writes there, the lock that
//! keeps a second process out, and the rules for reusing a directory.
//!
//! - A directory is a *run directory* when it holds `run.toml` (written first, before any work)
//!   or `checkpoint.json`.
//! - `--out DIR` accepts a new directory, an empty one, or one that holds only what a start
//!   writes before `run.toml` (the lock); any other directory is refused, with or without
//!   `--force`.
//! - `--force` replaces a run directory: after the input has been read and validated, it
//!   removes the files chargran writes there ([`is_run_file`]) and nothing else.
//! - While a process works in a run directory it holds an exclusive lock on `run.lock` (which
//!   holds its PID); a second process refuses with "run directory in use by PID …".

use crate::{Error, Result};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

/// The lock file.
pub const LOCK_FILE: &str = "run.lock";

/// Files chargran writes at the top of a run directory.
const TOP_FILES: [&str; 8] =
    ["run.toml", "input.xyz", "steps.csv", "events.json", "checkpoint.json", "final.xyz", "stopped.json", LOCK_FILE];

/// Temporary names of earlier versions (`path.with_extension("tmp")`), left by a kill mid-write.
const LEGACY_TEMPORARIES: [&str; 5] = ["run.tmp", "steps.tmp", "events.tmp", "checkpoint.tmp", "stopped.tmp"];

/// `name` is `prefix` + at least `digits` decimal digits + `suffix`.
fn numbered(name: &str, prefix: &str, digits: usize, suffix: &str) -> bool {
    name.strip_prefix(prefix)
        .and_then(|r| r.strip_suffix(suffix))
        .is_some_and(|d| d.len() >= digits && d.bytes().all(|b| b.is_ascii_digit()))
}

/// A file written by [`crate::io::write_atomically`] or its temporary (`.NAME.tmpPID`).
fn is_or_temporary(name: &str, is: impl Fn(&str) -> bool) -> bool {
    if is(name) {
        return true;
    }
    // ".NAME.tmpPID" → NAME
    name.strip_prefix('.')
        .and_then(|r| r.rfind(".tmp").map(|at| &r[..at]))
        .is_some_and(|base| is(base) && crate::io::is_temporary_of(name, base))
}

/// Whether `relative` (a path inside a run directory, e.g. `events/event_003_u.npy`) is a file
/// that chargran writes there.
pub fn is_run_file(relative: &Path) -> bool {
    let parts: Vec<&str> = relative.iter().filter_map(|c| c.to_str()).collect();
    match parts.as_slice() {
        [name] => is_or_temporary(name, |n| TOP_FILES.contains(&n)) || LEGACY_TEMPORARIES.contains(name),
        ["events", name] => is_or_temporary(name, |n| {
            numbered(n, "event_", 3, "_u.npy")
                || numbered(n, "event_", 3, "_psi.npy")
                || numbered(n, "event_", 3, "_state.xyz")
        }),
        ["snapshots", name] => is_or_temporary(name, |n| numbered(n, "step_", 6, ".xyz")),
        _ => false,
    }
}

/// The number of an event file or snapshot (or its temporary): `event_NNN_…`, `step_NNNNNN.xyz`.
pub(super) fn run_file_number(name: &str) -> Option<usize> {
    // The number after the first '_'.
    name.trim_start_matches('.').split('_').nth(1).and_then(|d| d.split('.').next()).and_then(|d| d.parse().ok())
}

/// Remove the files chargran writes in `dir`, except those in `keep` (top-level names) and
/// the lock; the `events/` and `snapshots/` folders go too where that leaves them empty.
pub fn remove_run_files(dir: &Path, keep: &[&str]) -> Result<()> {
    for sub in ["events", "snapshots"] {
        let d = dir.join(sub);
        if !d.is_dir() {
            continue;
        }
        for entry in std::fs::read_dir(&d).map_err(|e| Error::io(&d, e))? {
            let entry = entry.map_err(|e| Error::io(&d, e))?;
            let rel = Path::new(sub).join(entry.file_name());
            if entry.file_type().map_err(|e| Error::io(entry.path(), e))?.is_file() && is_run_file(&rel) {
                std::fs::remove_file(entry.path()).map_err(|e| Error::io(entry.path(), e))?;
            }
        }
        // Fails (and is left alone) where foreign files remain.
        let _ = std::fs::remove_dir(&d);
    }
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let name = entry.file_name();
        let name_str = name.to_string_lossy();
        if name_str == LOCK_FILE || keep.contains(&name_str.as_ref()) {
            continue;
        }
        if entry.file_type().map_err(|e| Error::io(entry.path(), e))?.is_file() && is_run_file(Path::new(&name)) {
            std::fs::remove_file(entry.path()).map_err(|e| Error::io(entry.path(), e))?;
        }
    }
    Ok(())
}

/// Whether `dir` holds a run (its `run.toml` or `checkpoint.json`).
pub fn is_run_directory(dir: &Path) -> bool {
    dir.join("run.toml").is_file() || dir.join("checkpoint.json").is_file()
}

/// An exclusive lock on a run directory, held while the value lives (the operating system
/// releases it when the process ends, however it ends).
#[derive(Debug)]
pub struct RunLock {
    file: std::fs::File,
}

impl Drop for RunLock {
    /// Unlock explicitly rather than only closing the descriptor: an `flock` belongs to the open
    /// file description, and a child forked by another thread holds a copy of that description
    /// until it execs. Closing ours alone would leave the directory locked in that window, and a
    /// resume in the same process would be refused as busy; `LOCK_UN` releases it for every copy.
    fn drop(&mut self) {
        let _ = self.file.unlock();
    }
}

impl RunLock {
    /// Lock `dir` (which must exist), or refuse with the PID of the process that holds it.
    pub fn acquire(dir: &Path) -> Result<RunLock> {
        let path = dir.join(LOCK_FILE);
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| Error::io(&path, e))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut pid = String::new();
                let _ = file.read_to_string(&mut pid);
                let pid = pid.trim();
                return Err(Error::Busy(format!(
                    "{}: run directory in use by PID {}: wait for that process to finish (or stop it)",
                    dir.display(),
                    if pid.is_empty() { "?" } else { pid }
                )));
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(Error::io(&path, e)),
        }
        let write_pid = |f: &mut std::fs::File| -> std::io::Result<()> {
            f.set_len(0)?;
            f.rewind()?;
            writeln!(f, "{}", std::process::id())?;
            f.flush()
        };
        write_pid(&mut file).map_err(|e| Error::io(&path, e))?;
        Ok(RunLock { file })
    }
}

/// Make `dir` ready for a new run and lock it (README, "Run directories"): create it if it does
/// not exist; accept it empty or holding only files chargran writes; replace a run directory
/// only with `force` (removing only chargran's files); refuse anything else. `input` (already
/// read and validated) may not be one of the files `force` would remove.
pub fn prepare_new_run(dir: &Path, force: bool, input: &Path) -> Result<RunLock> {
    if dir.exists() && !dir.is_dir() {
        return Err(Error::InvalidArgument(format!("--out {}: exists and is not a directory", dir.display())));
    }
    if !dir.exists() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        return RunLock::acquire(dir);
    }
    let holds_run = is_run_directory(dir);
    // Without run.toml only what a start writes before it may be there (the lock, run.toml's
    // temporary): a user's own steps.csv is not chargran's.
    let foreign: Vec<PathBuf> = if holds_run {
        Vec::new()
    } else {
        std::fs::read_dir(dir)
            .map_err(|e| Error::io(dir, e))?
            .flatten()
            .map(|e| PathBuf::from(e.file_name()))
            .filter(|n| {
                let n = n.to_string_lossy();
                !(n == LOCK_FILE || crate::io::is_temporary_of(&n, "run.toml"))
            })
            .collect()
    };
    if !foreign.is_empty() {
        let shown: Vec<String> = foreign.iter().take(5).map(|p| p.display().to_string()).collect();
        return Err(Error::InvalidArgument(format!(
            "--out {}: the directory exists and is not a chargran run directory (it holds {}{}): give --out a new \
             or empty directory{}",
            dir.display(),
            shown.join(", "),
            if foreign.len() > 5 { ", …" } else { "" },
            if force { " (--force replaces only chargran run directories)" } else { "" }
        )));
    }
    if holds_run && !force {
        let finished = dir.join("final.xyz").exists();
        return Err(Error::InvalidArgument(format!(
            "{} already holds a {} run: use --resume {} to continue it, or --force to replace it",
            dir.display(),
            if finished { "finished" } else { "unfinished" },
            dir.display()
        )));
    }
    let lock = RunLock::acquire(dir)?;
    // The input must survive the removal.
    if let (Ok(input), Ok(cdir)) = (std::fs::canonicalize(input), std::fs::canonicalize(dir)) {
        if let Ok(rel) = input.strip_prefix(&cdir) {
            if is_run_file(rel) {
                return Err(Error::InvalidArgument(format!(
                    "the input {} is a file of the run directory {} that --force would replace: copy it elsewhere \
                     first",
                    input.display(),
                    dir.display()
                )));
            }
        }
    }
    remove_run_files(dir, &[])?;
    Ok(lock)
}

/// FNV-1a (64 bit) of `bytes`, as 16 hex digits: the checkpoint's fingerprint of `steps.csv`.
pub fn fingerprint(hasher: &fnv::FnvHasher) -> String {
    use std::hash::Hasher;
    format!("{:016x}", hasher.finish())
}

/// [`fingerprint`] of `bytes`.
pub fn fingerprint_bytes(bytes: &[u8]) -> String {
    use std::hash::Hasher;
    let mut h = fnv::FnvHasher::default();
    h.write(bytes);
    fingerprint(&h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dropped_lock_is_released_even_where_a_copy_of_its_descriptor_lives() {
        // The copy stands for a child that another thread forked and that has not exec'd yet.
        let dir = std::env::temp_dir().join(format!("chargran-lock-copy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let lock = RunLock::acquire(&dir).unwrap();
        let copy = lock.file.try_clone().unwrap();
        assert!(matches!(RunLock::acquire(&dir), Err(Error::Busy(_))), "a held lock must refuse a second holder");
        drop(lock);
        let again = RunLock::acquire(&dir);
        assert!(again.is_ok(), "released lock refused: {again:?}");
        drop((again, copy));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn run_files_are_recognized_and_nothing_else() {
        for f in [
            "run.toml",
            "steps.csv",
            ".steps.csv.tmp42",
            "checkpoint.tmp",
            "events/event_000_u.npy",
            "events/event_1234_state.xyz",
            "events/.event_002_psi.npy.tmp7",
            "snapshots/step_000050.xyz",
        ] {
            assert!(is_run_file(Path::new(f)), "{f}");
        }
        for f in [
            "notes.txt",
            "steps.csv.bak",
            ".steps.csv.tmp",
            "events/event_0_u.npy",
            "events/mine.npy",
            "snapshots/step_50.xyz",
            "other/steps.csv",
        ] {
            assert!(!is_run_file(Path::new(f)), "{f}");
        }
    }

    #[test]
    fn fnv_matches_the_published_test_vector() {
        use std::hash::Hasher;
        // FNV-1a 64 of "a" (the reference implementation's test suite).
        let mut h = fnv::FnvHasher::default();
        h.write(b"a");
        assert_eq!(fingerprint(&h), "af63dc4c8601ec8c");
    }
}
