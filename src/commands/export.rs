//! `chargran export IN.xyz --lammps DIR [--max-overlap D] [--tolerance T] [--force] [--json]`:
//! write a state as a LAMMPS data file, pair tables of the exact potential and an input script
//! (`io::lammps`, which documents the units and signs).
//!
//! DIR is created if it does not exist. An existing directory must be empty, unless `--force`:
//! then the export's four files are replaced and nothing else in DIR is touched.

use crate::control::Control;
use crate::io::lammps::{export, write_export, ExportOptions, ExportReport, EXPORT_FILES, FORCES_FILE, INPUT_FILE};
use crate::io::lammps_aqs::{format_protocol_input, AqsRamp, INPUT_COPY, RAMP_FILE, STEPS_FILE};
use crate::io::read_extxyz;
use crate::protocols::request::RampRequest;
use crate::rundir::RampSettings;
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
    /// Write in.lammps as an AQS loop of this ramp (io::lammps_aqs), with the options of
    /// `chargran shear` or `chargran field`, rather than one evaluation.
    #[arg(long, value_name = "shear|field")]
    pub protocol: Option<String>,
    /// Number of steps (--protocol).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Shear until this strain (--protocol shear).
    #[arg(allow_hyphen_values = true, long = "to-strain", value_name = "G")]
    pub to_strain: Option<f64>,
    /// Strain step, its magnitude [default: 1e-4] (--protocol shear).
    #[arg(allow_hyphen_values = true, long)]
    pub dgamma: Option<f64>,
    /// Ramp the field component to this value [q/d²] (--protocol field).
    #[arg(allow_hyphen_values = true, long = "to-field", value_name = "E")]
    pub to_field: Option<f64>,
    /// Field step, its magnitude [default: 0.01] [q/d²] (--protocol field).
    #[arg(allow_hyphen_values = true, long)]
    pub de: Option<f64>,
    /// Field component ramped: x or y [default: x] (--protocol field).
    #[arg(long)]
    pub direction: Option<String>,
    /// Force tolerance max_i |F_i| of every minimization [default: 1e-10] [q²/d²] (--protocol).
    #[arg(allow_hyphen_values = true, long)]
    pub tol: Option<f64>,
}

/// The ramp `--protocol` asks for, its settings resolved from `state` as `shear` and `field`
/// resolve theirs; None without `--protocol` (whose options are then refused).
fn protocol_settings(cmd: &ExportArgs, state: &crate::state::State) -> Result<Option<RampSettings>> {
    let control = match (cmd.protocol.as_deref(), cmd.direction.as_deref()) {
        (None, _) => {
            let given = [cmd.steps.is_some(), cmd.to_strain.is_some(), cmd.dgamma.is_some(), cmd.to_field.is_some()];
            let more = [cmd.de.is_some(), cmd.direction.is_some(), cmd.tol.is_some()];
            if given.iter().chain(&more).any(|&g| g) {
                return Err(Error::InvalidArgument(
                    "--steps, --to-strain, --dgamma, --to-field, --de, --direction and --tol set the ramp of \
                     --protocol shear|field; give --protocol"
                        .into(),
                ));
            }
            return Ok(None);
        }
        (Some("shear"), None) => Control::StrainXy,
        (Some("shear"), Some(_)) => {
            return Err(Error::InvalidArgument("--direction: --protocol shear has none (a field ramp's)".into()))
        }
        (Some("field"), direction) => super::ramp::field_control(direction)?,
        (Some(p), _) => return Err(Error::InvalidArgument(format!("--protocol {p}: expected shear or field"))),
    };
    let (to, step, other) = match control {
        Control::StrainXy => {
            (cmd.to_strain, cmd.dgamma, [("--to-field", cmd.to_field.is_some()), ("--de", cmd.de.is_some())])
        }
        _ => (cmd.to_field, cmd.de, [("--to-strain", cmd.to_strain.is_some()), ("--dgamma", cmd.dgamma.is_some())]),
    };
    if let Some((name, _)) = other.iter().find(|o| o.1) {
        return Err(Error::InvalidArgument(format!("{name} does not set a {} ramp", control.protocol().name())));
    }
    let input = std::path::absolute(&cmd.input).unwrap_or_else(|_| cmd.input.clone());
    let request = RampRequest {
        step,
        steps: cmd.steps,
        to,
        tol: cmd.tol,
        analyse_events: false,
        ..RampRequest::new(control, input)
    };
    let mut settings = request.resolve(state)?;
    if !(settings.tol.is_finite() && settings.tol > 0.0) {
        return Err(Error::InvalidArgument(format!("--tol {}: must be a positive number", settings.tol)));
    }
    settings.save_every = 1;
    settings.input_fnv1a64 = crate::rundir::input_fingerprint(state);
    Ok(Some(settings))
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
    let ramp = protocol_settings(cmd, &state)?;
    let options = ExportOptions { max_overlap: cmd.max_overlap, tolerance: cmd.tolerance };
    let exported = export(&state, &options).map_err(|e| match e {
        Error::InvalidState(message) => Error::Input { path: cmd.input.clone(), line: None, message },
        e => e,
    })?;
    if !cmd.lammps.exists() {
        std::fs::create_dir_all(&cmd.lammps).map_err(|e| Error::io(&cmd.lammps, e))?;
    }
    let mut exported = exported;
    if let Some(ramp) = &ramp {
        let aqs =
            AqsRamp { control: ramp.control, start: ramp.start, step: ramp.step, steps: ramp.steps, tol: ramp.tol };
        exported.input = format_protocol_input(&state, &exported, &aqs);
    }
    write_export(&cmd.lammps, &exported)?;
    if let Some(ramp) = &ramp {
        crate::io::write_extxyz(&cmd.lammps.join(INPUT_COPY), &state)?;
        let text = toml::to_string(ramp)
            .map_err(|e| Error::InvalidArgument(format!("the ramp's settings cannot be recorded: {e}")))?;
        crate::io::write_text(&cmd.lammps.join(RAMP_FILE), &text)?;
        if !cmd.json {
            return Ok(format_report(&cmd.lammps, &exported.report).replace(
                &format!("(thermo: pe pxx pyy pxy press; forces in {FORCES_FILE})"),
                &format!(
                    "(an AQS {} ramp of {} steps: {STEPS_FILE} and step_K.dump; then chargran import-lammps {} -o RUN)",
                    ramp.control.protocol().name(),
                    ramp.steps,
                    cmd.lammps.display()
                ),
            ));
        }
    }
    Ok(if cmd.json {
        serde_json::to_string(&exported.report).expect("report serializes") + "\n"
    } else {
        format_report(&cmd.lammps, &exported.report)
    })
}
