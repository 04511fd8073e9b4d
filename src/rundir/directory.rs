//! Run directories (docs/run-directories.md, "Run directories"): which files chargran writes there, the lock that
//! keeps a second process out, and the rules for reusing a directory.
//!
//! - A directory is a *run directory* when it holds `run.toml` (written first, before any work)
//!   or `checkpoint.json` (what `plot` and the readers take).
//! - `--out DIR` accepts a new directory, an empty one, or one that holds only what a start
//!   writes before `run.toml` (the lock); any other directory is refused, with or without
//!   `--force`.
//! - `--force` replaces a run directory: after the input has been read and validated, and once
//!   the directory has proven itself one (its `run.toml` of this format with chargran's
//!   provenance, a checkpoint of the same settings, and every file named as a run file shown to
//!   be the run's: [`prepare_new_run`]), it removes those files and nothing else.
//! - While a process works in a run directory it holds an exclusive lock on `run.lock` (which
//!   holds its PID); a second process refuses with "run directory in use by PID …".

use super::checkpoint::{Checkpoint, CHECKPOINT_FILE};
use super::events::{EventsFile, Stopped, EVENTS_FILE, STOPPED_FILE};
use super::settings::{parse_settings, RampSettings, INPUT_FILE, RUN_FORMAT, SETTINGS_FILE};
use super::steps::STEPS_FILE;
use crate::{Error, Result};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

/// The lock file.
pub(crate) const LOCK_FILE: &str = "run.lock";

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
pub(crate) fn is_run_file(relative: &Path) -> bool {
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

/// The entries of `dir` and of its `events/` and `snapshots/` that bear the names of files
/// chargran writes there ([`is_run_file`]), as paths relative to `dir`, each with whether it is
/// a plain file.
fn named_run_files(dir: &Path) -> Result<Vec<(PathBuf, bool)>> {
    let mut named = Vec::new();
    for sub in [None, Some("events"), Some("snapshots")] {
        let d = sub.map_or_else(|| dir.to_path_buf(), |s| dir.join(s));
        if sub.is_some() && !d.is_dir() {
            continue;
        }
        for entry in std::fs::read_dir(&d).map_err(|e| Error::io(&d, e))? {
            let entry = entry.map_err(|e| Error::io(&d, e))?;
            let rel = sub.map_or_else(PathBuf::new, PathBuf::from).join(entry.file_name());
            if is_run_file(&rel) {
                named.push((rel, entry.file_type().map_err(|e| Error::io(entry.path(), e))?.is_file()));
            }
        }
    }
    Ok(named)
}

/// Remove the files chargran writes in `dir`, except those in `keep` (top-level names) and
/// the lock; the `events/` and `snapshots/` folders go too where that leaves them empty.
pub(crate) fn remove_run_files(dir: &Path, keep: &[&str]) -> Result<()> {
    for (rel, is_file) in named_run_files(dir)? {
        let name = rel.to_string_lossy();
        if !is_file || name == LOCK_FILE || keep.contains(&name.as_ref()) {
            continue;
        }
        let path = dir.join(&rel);
        std::fs::remove_file(&path).map_err(|e| Error::io(&path, e))?;
    }
    remove_empty_run_folders(dir);
    Ok(())
}

/// Remove `events/` and `snapshots/` of `dir` where they are empty.
fn remove_empty_run_folders(dir: &Path) {
    for sub in ["events", "snapshots"] {
        // Fails (and is left alone) where other files remain, or where there is none.
        let _ = std::fs::remove_dir(dir.join(sub));
    }
}

/// Whether `dir` holds a run (its `run.toml` or `checkpoint.json`).
pub(crate) fn is_run_directory(dir: &Path) -> bool {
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

/// Make `dir` ready for a new run and lock it (docs/run-directories.md, "Run directories"): create it if it does
/// not exist; accept it empty or holding only what a start writes before `run.toml`; replace a
/// run directory only with `force`, and only once it has proven itself one ([`proven_run_files`]),
/// removing only the files it shows chargran wrote; refuse anything else. `input` (already read
/// and validated) may not be one of the files `force` would remove.
pub(crate) fn prepare_new_run(dir: &Path, force: bool, input: &Path) -> Result<RunLock> {
    if dir.exists() && !dir.is_dir() {
        return Err(Error::InvalidArgument(format!("--out {}: exists and is not a directory", dir.display())));
    }
    if !dir.exists() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        return RunLock::acquire(dir);
    }
    // run.toml is written first: a directory without it holds no run. Only what a start writes
    // before it may be there (the lock, run.toml's temporary): a user's own steps.csv or
    // checkpoint.json is not chargran's.
    if !dir.join(SETTINGS_FILE).exists() {
        let foreign: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| Error::io(dir, e))?
            .flatten()
            .map(|e| PathBuf::from(e.file_name()))
            .filter(|n| {
                let n = n.to_string_lossy();
                !(n == LOCK_FILE || crate::io::is_temporary_of(&n, SETTINGS_FILE))
            })
            .collect();
        if !foreign.is_empty() {
            let shown: Vec<String> = foreign.iter().take(5).map(|p| p.display().to_string()).collect();
            return Err(Error::InvalidArgument(format!(
                "--out {}: the directory exists and is not a chargran run directory (it has no run.toml and holds \
                 {}{}): give --out a new or empty directory{}",
                dir.display(),
                shown.join(", "),
                if foreign.len() > 5 { ", …" } else { "" },
                if force { " (--force replaces only chargran run directories)" } else { "" }
            )));
        }
        return RunLock::acquire(dir);
    }
    // Its run.toml first (before the lock writes anything there).
    let settings = match proven_settings(dir) {
        Ok(s) => s,
        Err(what) if force => return Err(not_proven(dir, what)),
        Err(what) => {
            return Err(Error::InvalidArgument(format!(
                "--out {}: not a chargran run directory, {what}: give --out a new or empty directory",
                dir.display()
            )))
        }
    };
    if !force {
        let finished = dir.join("final.xyz").exists();
        return Err(Error::InvalidArgument(format!(
            "{} already holds a {} run: use --resume {} to continue it, or --force to replace it",
            dir.display(),
            if finished { "finished" } else { "unfinished" },
            dir.display()
        )));
    }
    let lock = RunLock::acquire(dir)?;
    // Under the lock, no run works there any more: the files are as it left them.
    let files = proven_run_files(dir, &settings)?;
    // The input must survive the removal.
    if let (Ok(input), Ok(cdir)) = (std::fs::canonicalize(input), std::fs::canonicalize(dir)) {
        if let Ok(rel) = input.strip_prefix(&cdir) {
            if files.iter().any(|f| f == rel) {
                return Err(Error::InvalidArgument(format!(
                    "the input {} is a file of the run directory {} that --force would replace: copy it elsewhere \
                     first",
                    input.display(),
                    dir.display()
                )));
            }
        }
    }
    for f in &files {
        let path = dir.join(f);
        std::fs::remove_file(&path).map_err(|e| Error::io(&path, e))?;
    }
    remove_empty_run_folders(dir);
    Ok(lock)
}

/// Why `--force` leaves `dir` alone: `what` failed to prove it a chargran run directory.
fn not_proven(dir: &Path, what: String) -> Error {
    Error::InvalidArgument(format!(
        "--out {} --force: not replaced, {what}; --force replaces only a directory that proves itself a chargran \
         run directory, and removes only files it shows chargran wrote (nothing was removed: move the files away, or \
         give --out another directory)",
        dir.display()
    ))
}

/// The run.toml of `dir`, where it is one chargran wrote: it reads as the run settings of this
/// format, every key known, and its provenance names chargran; else what is not.
fn proven_settings(dir: &Path) -> std::result::Result<RampSettings, String> {
    let path = dir.join(SETTINGS_FILE);
    let settings = parse_settings(&path).map_err(|e| format!("its run.toml is not a run's: {e}"))?;
    if settings.format != RUN_FORMAT {
        return Err(format!(
            "its run.toml has format {} (key 'format'), not {RUN_FORMAT}: a run of another version, or no run",
            settings.format
        ));
    }
    let p = &settings.provenance;
    if p.program != env!("CARGO_PKG_NAME") || p.version.is_empty() || p.command_line.is_empty() {
        return Err(format!(
            "its run.toml's provenance (key 'provenance': program {:?}, version {:?}) is not chargran's",
            p.program, p.version
        ));
    }
    Ok(settings)
}

/// The files of the run directory `dir` (relative paths) that chargran can show it wrote there,
/// given its proven run.toml `settings` (docs/run-directories.md, "Run directories"), or the refusal naming the
/// first file that is named as a run file but cannot be shown to be the run's:
///
/// - `run.toml`, and `checkpoint.json` where there is one: it reads as a checkpoint of this
///   format recording the hash of these settings;
/// - `steps.csv`: it begins with the bytes the checkpoint describes (without a checkpoint: the
///   header and at most step 0's row);
/// - `input.xyz`: its bytes hash to the settings' `input_fnv1a64`;
/// - `events.json` and `stopped.json`: they read as such, with the run's provenance and the
///   step after the checkpoint's;
/// - `final.xyz`: the checkpoint is finished and it holds the checkpoint's state, byte for byte;
/// - event files of the events the checkpoint holds and of the one after them, snapshots of
///   the steps the settings snapshot up to the one after the checkpoint's; and the temporaries
///   of chargran's atomic writer (`.NAME.tmpPID`) of these names.
///
/// The lock, the temporaries of earlier versions and the user's own files stay.
fn proven_run_files(dir: &Path, settings: &RampSettings) -> Result<Vec<PathBuf>> {
    let fail = |what: String| not_proven(dir, what);
    let checkpoint: Option<Checkpoint> = match Checkpoint::read(dir) {
        Ok(cp) => cp,
        Err(e) => return Err(fail(format!("its checkpoint.json is not a run's: {e}"))),
    };
    if let Some(cp) = &checkpoint {
        if cp.format != RUN_FORMAT {
            return Err(fail(format!("its checkpoint.json has format {} (key 'format'), not {RUN_FORMAT}", cp.format)));
        }
        // A checkpoint of an earlier version records no settings hash: the rest must do.
        if !cp.settings_fnv1a64.is_empty() && cp.settings_fnv1a64 != settings.fingerprint() {
            return Err(fail(
                "its checkpoint.json is not of the run its run.toml describes (key 'settings_fnv1a64')".into(),
            ));
        }
    }
    let mut files = Vec::new();
    for (rel, is_file) in named_run_files(dir)? {
        let name = rel.to_string_lossy().into_owned();
        let top = |n: &str| TOP_FILES.contains(&n);
        if name == LOCK_FILE || LEGACY_TEMPORARIES.contains(&name.as_str()) {
            // The lock is taken; a temporary of an earlier version is no name a run writes now.
            continue;
        }
        if !is_file {
            return Err(fail(format!("its {name} is not a plain file")));
        }
        let shown = match rel.parent().and_then(|p| p.to_str()) {
            // A temporary of chargran's writer (left by a kill mid-write), or a file of the run.
            Some("") if !top(&name) => true,
            Some("") => {
                proven_top_file(dir, &name, settings, checkpoint.as_ref()).map_err(fail)?;
                true
            }
            sub => checkpoint.as_ref().is_some_and(|cp| {
                let number = rel.file_name().and_then(|n| run_file_number(&n.to_string_lossy()));
                match (sub, number) {
                    // The checkpoint's events, and the one whose files a kill left after it.
                    (Some("events"), Some(k)) => k <= cp.events.len(),
                    // The steps the settings snapshot, up to the one after the checkpoint's.
                    (_, Some(k)) => {
                        k <= cp.step + 1
                            && ((settings.save_every > 0 && k % settings.save_every == 0)
                                || settings.snapshots_at.contains(&k))
                    }
                    _ => false,
                }
            }),
        };
        if !shown {
            return Err(fail(format!("its {name} is not a file of the run its checkpoint.json describes")));
        }
        files.push(rel);
    }
    files.sort();
    Ok(files)
}

/// Whether the top-level run file `name` of `dir` is the one the run of `settings` (with its
/// `checkpoint`) wrote; else what is not.
fn proven_top_file(
    dir: &Path,
    name: &str,
    settings: &RampSettings,
    checkpoint: Option<&Checkpoint>,
) -> std::result::Result<(), String> {
    let path = dir.join(name);
    let bytes = std::fs::read(&path).map_err(|e| format!("its {name} cannot be read: {e}"))?;
    let not_of_run = |why: &str| Err(format!("its {name} is not the run's ({why})"));
    match (name, checkpoint) {
        (SETTINGS_FILE, _) | (CHECKPOINT_FILE, Some(_)) => Ok(()),
        (STEPS_FILE, Some(cp)) => match cp.steps_csv().check(&path, &bytes, cp.step) {
            Ok(_) => Ok(()),
            Err(_) => not_of_run("it does not begin with the rows checkpoint.json describes"),
        },
        (STEPS_FILE, None) => {
            let header = super::steps::header_line();
            let lines = bytes.iter().filter(|&&b| b == b'\n').count();
            if bytes.starts_with(header.as_bytes()) && lines <= 2 {
                Ok(())
            } else {
                not_of_run("without a checkpoint, only the header and step 0's row can be there")
            }
        }
        (INPUT_FILE, _) if settings.input_fnv1a64.is_empty() => {
            match crate::io::parse_extxyz(&String::from_utf8_lossy(&bytes), &path) {
                // An earlier version recorded no hash of it: that it is a configuration must do.
                Ok(_) => Ok(()),
                Err(_) => not_of_run("not an extended XYZ configuration"),
            }
        }
        (INPUT_FILE, _) if super::fingerprint_bytes(&bytes) == settings.input_fnv1a64 => Ok(()),
        (INPUT_FILE, _) => not_of_run("its bytes do not hash to run.toml's input_fnv1a64"),
        (EVENTS_FILE, _) => match super::json::read::<EventsFile>(&path, "an events file") {
            Ok(f) if f.provenance.as_ref() == Some(&settings.provenance) => Ok(()),
            _ => not_of_run("it does not read as an events file with the provenance of run.toml"),
        },
        ("final.xyz", Some(cp)) if cp.finished && bytes == cp.current.as_bytes() => Ok(()),
        (STOPPED_FILE, Some(cp)) => match super::json::read::<Stopped>(&path, "a stopped-run record") {
            Ok(s) if s.step == cp.step + 1 && s.control == settings.control => Ok(()),
            _ => not_of_run("it does not read as the stop of the step after the checkpoint's"),
        },
        _ => not_of_run("the run's checkpoint.json does not account for it"),
    }
}

/// FNV-1a (64 bit) of `bytes`, as 16 hex digits: the checkpoint's fingerprint of `steps.csv`.
pub(crate) fn fingerprint(hasher: &fnv::FnvHasher) -> String {
    use std::hash::Hasher;
    format!("{:016x}", hasher.finish())
}

/// [`fingerprint`] of `bytes`.
pub(crate) fn fingerprint_bytes(bytes: &[u8]) -> String {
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
