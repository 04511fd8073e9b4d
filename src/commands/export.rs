//! `chargran export IN.xyz --lammps DIR [--max-overlap D] [--tolerance T] [--force] [--json]`:
//! write a state as a LAMMPS data file, pair tables of the exact potential and an input script
//! (`io::lammps`, which documents the units and signs).
//!
//! DIR is created if it does not exist. An existing directory must be empty, unless `--force`:
//! then the export's four files are replaced and nothing else in DIR is touched.

use crate::io::lammps::{export, write_export, ExportOptions, ExportReport, EXPORT_FILES, FORCES_FILE, INPUT_FILE};
use crate::io::read_extxyz;
use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// Write a configuration for LAMMPS: data file, pair tables of the exact potential, input script.
#[derive(Debug, Clone, clap::Args)]
pub struct ExportArgs {
    /// Input extended XYZ configuration.
    pub input: PathBuf,
    /// Output directory for data.lammps, hertz.table, coulomb.table and in.lammps (created if missing).
    #[arg(long, value_name = "DIR", required = true)]
    pub lammps: PathBuf,
    /// Largest overlap the Hertz tables cover [d] (default: twice the state's largest, at least 1e-3).
    #[arg(allow_hyphen_values = true, long = "max-overlap", value_name = "D")]
    pub max_overlap: Option<f64>,
    /// Bound on each table's interpolation error, relative to its largest force and energy
    /// (the library's `io::lammps::DEFAULT_TOLERANCE`; 1e-8 makes the Hertz table 8× shorter).
    #[arg(allow_hyphen_values = true, long, default_value = "1e-9")]
    pub tolerance: f64,
    /// Replace the export's files in a non-empty directory (other files are left as they are).
    #[arg(long)]
    pub force: bool,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Refuse, before any work, a `--lammps` path that is not a directory, or a non-empty
/// directory without `--force`.
fn check_directory(dir: &Path, force: bool) -> Result<()> {
    match std::fs::metadata(dir) {
        Ok(m) if !m.is_dir() => {
            Err(Error::InvalidArgument(format!("--lammps {}: exists and is not a directory", dir.display())))
        }
        Ok(_) => {
            let mut entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
            if entries.next().is_some() && !force {
                return Err(Error::InvalidArgument(format!(
                    "--lammps {}: the directory is not empty; give a new or empty directory, or --force to replace \
                     the files of an export there ({}; other files are left as they are)",
                    dir.display(),
                    EXPORT_FILES.join(", ")
                )));
            }
            Ok(())
        }
        Err(_) => Ok(()),
    }
}

/// The summary `export` prints.
fn format_report(dir: &Path, r: &ExportReport) -> String {
    let mut s = format!(
        "wrote {} ({}) for N = {}\nlargest overlap       {:.6e} [d] in the state, tables cover {:.6e} [d]\n\
         tilt                  xy = {:?} L\n",
        dir.display(),
        EXPORT_FILES.join(", "),
        r.n,
        r.max_overlap_state,
        r.max_overlap_table,
        r.reduced_strain
    );
    for t in r.hertz.iter().chain(&r.coulomb) {
        s.push_str(&format!(
            "table {:<11} N = {:>8}  r ∈ [{:.6}, {:.6}]  force error {:.2e}  energy error {:.2e} (relative)\n",
            t.keyword, t.points, t.r_lo, t.r_hi, t.force_error, t.energy_error
        ));
    }
    s.push_str(&format!(
        "run: cd {} && lmp -in {INPUT_FILE}   (thermo: pe pxx pyy pxy press; forces in {FORCES_FILE})\n",
        dir.display()
    ));
    s
}

/// Run `export`; returns what it prints.
pub fn run(cmd: &ExportArgs) -> Result<String> {
    check_directory(&cmd.lammps, cmd.force)?;
    let targets: Vec<PathBuf> = EXPORT_FILES.iter().map(|f| cmd.lammps.join(f)).collect();
    let mut paths: Vec<(&str, &Path)> = vec![("input", &cmd.input)];
    paths.extend(targets.iter().map(|p| ("--lammps", p.as_path())));
    crate::io::refuse_same_file(&paths)?;
    let state = read_extxyz(&cmd.input)?;
    let options = ExportOptions { max_overlap: cmd.max_overlap, tolerance: cmd.tolerance };
    let exported = export(&state, &options).map_err(|e| match e {
        Error::InvalidState(message) => Error::Input { path: cmd.input.clone(), line: None, message },
        e => e,
    })?;
    if !cmd.lammps.exists() {
        std::fs::create_dir_all(&cmd.lammps).map_err(|e| Error::io(&cmd.lammps, e))?;
    }
    write_export(&cmd.lammps, &exported)?;
    Ok(if cmd.json {
        serde_json::to_string(&exported.report).expect("report serializes") + "\n"
    } else {
        format_report(&cmd.lammps, &exported.report)
    })
}
