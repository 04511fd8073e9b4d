//! The figures of any single run directory (`chargran plot RUN_DIR [--out FIGDIR]`, docs/run-directories.md,
//! "Figures of a run"), drawn with the plotting code of `reproduce` (`write_run_figures`).
//! With c the run's control (`strain` for γ^xy, `field_x`, `field_y`), FIGDIR (default
//! `RUN_DIR/figures`) receives, each as `.png` and `.svg`:
//!
//! | stem | content |
//! |---|---|
//! | `stress_energy_polarization_vs_c` | (a) the stress the control drives (σ^xy under shear, σ^xx for E^x, σ^yy for E^y), events marked; (b) U_elas + U_elec; (c) \|P\|, P^x, P^y |
//! | `energy_terms_vs_c` | U_elas and U_elec, and U_field = −E·P where it is not zero, events marked |
//! | `lambda_min_vs_c` | λ_min of every step, events marked |
//! | `lambda_approach_event_NNN` | λ_min approaching event NNN (index in `events.json`), linear and log–log with the fit |
//! | `nonaffine_u_psi_event_NNN` | u (magenta) and Ψ_min (black) at the last stable state before event NNN |
//!
//! Event NNN is the one `--event NNN` names, by default the one with the largest stress drop at
//! its onset among the events with a λ_min series (`EventChoice::LargestDrop`); its onset is
//! a red dashed line on the figures of `steps.csv`, and events judged not saddle-nodes are
//! circled there. The run may be finished, unfinished (what `steps.csv` holds is drawn) or
//! stopped (`stopped.json`). Nothing in the run directory is written or locked: only FIGDIR is
//! created. FIGDIR also receives [`MANIFEST_FILE`], the figures this plot wrote and the FNV-1a 64
//! of each; a later `plot` into the same folder removes the figures of the earlier manifest
//! that it does not draw again, and only those whose bytes are still the ones listed (a figure
//! edited since is the user's, as is every file no manifest lists).

use super::figures::{
    fig_event_arrows, verdict_note, write_run_figures, ArrowFigureFn, EventChoice, LambdaFigureFn, RunData, RunFigures,
    StepsFigureFn,
};
use super::panels;
use super::plot::{control_symbols, fig_lambda_approach, fig_observables_vs_control, short};
use super::plot::{ArrowView, Panel};
use crate::control::Control;
use crate::rundir::{is_run_directory, json, StepColumn, Steps, Stopped, SETTINGS_FILE, STEPS_FILE, STOPPED_FILE};
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The folder the figures go to by default, inside the run directory.
pub(crate) const FIGURES_DIR: &str = "figures";

/// The manifest `plot` writes in its folder: which figures it wrote, with their bytes' FNV-1a 64.
pub const MANIFEST_FILE: &str = "plot_manifest.json";

/// [`MANIFEST_FILE`]: what the last `plot` into a folder wrote there.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct PlotManifest {
    /// "chargran".
    program: String,
    /// The run directory plotted.
    run: PathBuf,
    /// The figures written, by file name within the folder.
    figures: Vec<ManifestEntry>,
}

/// One figure of a [`PlotManifest`].
#[derive(Debug, Clone, Serialize, Deserialize)]
struct ManifestEntry {
    /// Its file name in the folder.
    file: String,
    /// FNV-1a 64 of its bytes as written.
    fnv1a64: String,
}

/// The manifest an earlier `plot` left in `out`, if any. A file of that name that is not one is
/// refused (exit 2) rather than replaced: it is the user's.
fn read_manifest(out: &Path) -> Result<Option<PlotManifest>> {
    let path = out.join(MANIFEST_FILE);
    if !path.exists() {
        return Ok(None);
    }
    match json::read::<PlotManifest>(&path, "a plot manifest") {
        Ok(m) if m.program == env!("CARGO_PKG_NAME") => Ok(Some(m)),
        other => Err(Error::InvalidArgument(format!(
            "--out {}: its {MANIFEST_FILE} is not the manifest of a chargran plot ({}): move it away or plot into \
             another folder",
            out.display(),
            match other {
                Err(e) => e.to_string(),
                Ok(m) => format!("key 'program' = {:?}", m.program),
            }
        ))),
    }
}

/// FNV-1a 64 of the file at `path`.
fn file_fingerprint(path: &Path) -> Result<String> {
    Ok(crate::rundir::fingerprint_bytes(&std::fs::read(path).map_err(|e| Error::io(path, e))?))
}

/// Remove from `out` the figures of the `earlier` manifest that this plot did not write
/// (`written`), where they are still the bytes the earlier plot wrote; returns their paths.
fn remove_earlier_figures(out: &Path, earlier: &PlotManifest, written: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut removed = Vec::new();
    for entry in &earlier.figures {
        // Only names plot gives its figures: never a path out of the folder.
        let path = out.join(&entry.file);
        if !is_plot_figure(&entry.file) || written.contains(&path) {
            continue;
        }
        let is_file = std::fs::symlink_metadata(&path).is_ok_and(|m| m.is_file());
        if is_file && file_fingerprint(&path)? == entry.fnv1a64 {
            std::fs::remove_file(&path).map_err(|e| Error::io(&path, e))?;
            removed.push(path);
        }
    }
    removed.sort();
    Ok(removed)
}

/// How far a run got.
#[derive(Debug, Clone, PartialEq)]
pub enum RunStatus {
    /// `final.xyz` exists.
    Finished,
    /// Neither `final.xyz` nor `stopped.json`: interrupted (resumable) or still running.
    Unfinished {
        /// The steps `run.toml` asks for, where it says.
        planned_steps: Option<usize>,
    },
    /// `stopped.json`: no mechanically stable state at a step.
    Stopped(Stopped),
}

/// What `plot_run` drew.
#[derive(Debug, Clone)]
pub struct PlotReport {
    /// The run directory.
    pub dir: PathBuf,
    /// The folder the figures went to.
    pub out: PathBuf,
    /// The run's control parameter.
    pub control: Control,
    /// Its protocol in words ("AQS shear at E = 0").
    pub protocol: String,
    /// Rows of `steps.csv` drawn.
    pub rows: usize,
    /// First and last step drawn.
    pub steps: (usize, usize),
    /// Rows with event = 1.
    pub event_rows: usize,
    /// Records in `events.json`.
    pub analysed_events: usize,
    /// The event of the λ_min and arrow figures (index in `events.json`, step).
    pub chosen_event: Option<(usize, usize)>,
    /// How far the run got.
    pub status: RunStatus,
    /// A last line of `steps.csv` left out because it has no newline (being written, or torn).
    pub torn_line: Option<usize>,
    /// The files written (PNG and SVG of each figure), in order.
    pub files: Vec<PathBuf>,
    /// Figures of an earlier `plot` removed from the folder because this one did not draw them.
    pub removed: Vec<PathBuf>,
}

/// The name of a control in file names: `strain`, `field_x`, `field_y`.
pub(crate) fn control_slug(control: Control) -> &'static str {
    match control {
        Control::StrainXy => "strain",
        Control::FieldX => "field_x",
        Control::FieldY => "field_y",
    }
}

/// Stems of the figures of `steps.csv` for a control, in the order they are drawn.
fn steps_stems(control: Control) -> [String; 3] {
    let c = control_slug(control);
    [format!("stress_energy_polarization_vs_{c}"), format!("energy_terms_vs_{c}"), format!("lambda_min_vs_{c}")]
}

/// The stem of the λ_min figure of event `index`.
pub(crate) fn lambda_stem(index: usize) -> String {
    format!("lambda_approach_event_{index:03}")
}

/// The stem of the arrow figure of event `index`.
pub(crate) fn arrows_stem(index: usize) -> String {
    format!("nonaffine_u_psi_event_{index:03}")
}

/// Whether `name` (a file name) is a figure that [`plot_run`] writes, for any run.
fn is_plot_figure(name: &str) -> bool {
    let Some(stem) = name.strip_suffix(".png").or_else(|| name.strip_suffix(".svg")) else {
        return false;
    };
    let numbered =
        |prefix: &str| stem.strip_prefix(prefix).is_some_and(|d| d.len() >= 3 && d.bytes().all(|b| b.is_ascii_digit()));
    [Control::StrainXy, Control::FieldX, Control::FieldY].into_iter().any(|c| steps_stems(c).iter().any(|s| s == stem))
        || numbered("lambda_approach_event_")
        || numbered("nonaffine_u_psi_event_")
}

/// A short name of the run for titles: its directory and the one above (`runs/shear`,
/// `kn20000_seed3/2-shear`: a study unit's hash is left out), shortened from the left past 32
/// characters.
fn run_label(dir: &Path) -> String {
    let full = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
    let mut parts: Vec<String> = full.iter().rev().take(2).map(|p| p.to_string_lossy().into_owned()).collect();
    parts.reverse();
    if parts.len() == 2 {
        // A unit's directory name ends in "-" and the 12 hex digits of its hash.
        let name = parts[0].as_bytes();
        let n = name.len();
        if n > 13 && name[n - 13] == b'-' && name[n - 12..].iter().all(u8::is_ascii_hexdigit) {
            parts[0].truncate(n - 13);
        }
    }
    let label = parts.join("/");
    let chars: Vec<char> = label.chars().collect();
    if chars.len() > 32 {
        format!("…{}", chars[chars.len() - 31..].iter().collect::<String>())
    } else {
        label
    }
}

/// The control of the run: `run.toml`'s `control` key (read leniently, as `verify-events`
/// does, so that runs of earlier formats plot too); without `run.toml` (a directory that holds
/// only `checkpoint.json`), the column of γ, E^x, E^y that varies most in `steps.csv`.
fn run_control(dir: &Path, steps: &Steps) -> Result<(Control, Option<usize>)> {
    let path = dir.join(SETTINGS_FILE);
    if !path.exists() {
        let range = |control: Control| {
            let (lo, hi) = steps
                .column(StepColumn::of_control(control))
                .into_iter()
                .filter(|x| x.is_finite())
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
            if hi >= lo {
                hi - lo
            } else {
                0.0
            }
        };
        let control = [Control::FieldX, Control::FieldY]
            .into_iter()
            .filter(|&c| range(c) > range(Control::StrainXy))
            .max_by(|&a, &b| range(a).total_cmp(&range(b)))
            .unwrap_or(Control::StrainXy);
        return Ok((control, None));
    }
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let table: toml::Table =
        toml::from_str(&text).map_err(|e| Error::in_file(&path, format!("not a TOML file: {e}")))?;
    let control: Control = table
        .get("control")
        .and_then(|v| v.as_str())
        .and_then(|v| toml::Value::String(v.into()).try_into().ok())
        .ok_or_else(|| Error::in_file(&path, "key 'control' is missing or not strain_xy, field_x or field_y"))?;
    let planned = table.get("steps").and_then(|v| v.as_integer()).and_then(|v| usize::try_from(v).ok());
    Ok((control, planned))
}

/// The protocol in words, from the last row: "AQS shear at E = 0", "AQS shear at Eˣ = 0.5",
/// "field ramp in Eˣ at γ = 0".
fn protocol_text(control: Control, steps: &Steps) -> String {
    let last = steps.rows().last().expect("a table with rows");
    match control {
        Control::StrainXy => {
            let mut at: Vec<String> = Vec::new();
            if last.field_x != 0.0 {
                at.push(format!("Eˣ = {}", short(last.field_x)));
            }
            if last.field_y != 0.0 {
                at.push(format!("Eʸ = {}", short(last.field_y)));
            }
            if at.is_empty() {
                "AQS shear at E = 0".into()
            } else {
                format!("AQS shear at {}", at.join(", "))
            }
        }
        Control::FieldX | Control::FieldY => {
            let component = if control == Control::FieldX { "Eˣ" } else { "Eʸ" };
            format!("field ramp in {component} at γ = {}", short(last.strain_xy))
        }
    }
}

/// How far the run got: `stopped.json` (one that cannot be read counts as none, as in
/// `reproduce`), `final.xyz`, or neither.
fn run_status(dir: &Path, planned_steps: Option<usize>) -> RunStatus {
    if let Ok(stopped) = json::read::<Stopped>(&dir.join(STOPPED_FILE), "a stopped-run record") {
        return RunStatus::Stopped(stopped);
    }
    if dir.join("final.xyz").is_file() {
        RunStatus::Finished
    } else {
        RunStatus::Unfinished { planned_steps }
    }
}

/// The note on the run's state in titles.
fn status_note(status: &RunStatus, steps: (usize, usize), control: Control) -> String {
    match status {
        RunStatus::Finished => String::new(),
        RunStatus::Unfinished { planned_steps: Some(n) } => {
            format!("  (unfinished: step {} of {n})", steps.1)
        }
        RunStatus::Unfinished { planned_steps: None } => format!("  (unfinished: step {})", steps.1),
        RunStatus::Stopped(s) => {
            let symbol = control_symbols(control).axis.split(' ').nth(1).unwrap_or("c");
            format!("  (no stable state at {symbol} = {})", short(s.value))
        }
    }
}

/// The figures of one run ([`RunFigures`]): the three figures of `steps.csv` (titled `heading`
/// and `status`; their axis labels say what they show) and, for the chosen event, λ_min approaching it and its arrows
/// (titled `label` and the event).
fn single_run_figures(
    run: &RunData,
    control: Control,
    label: &str,
    heading: &str,
    status: &str,
) -> RunFigures<'static> {
    let symbols = control_symbols(control);
    let (column, axis) = (StepColumn::of_control(control), symbols.axis);
    let stacked = |panels: Vec<Panel<'static>>, title: String| -> StepsFigureFn<'static> {
        Box::new(move |stem: &Path, steps: &Steps, highlight: &[f64], not_saddle_node: &[usize]| {
            fig_observables_vs_control(stem, steps, column, axis, &panels, &title, highlight, not_saddle_node)
        })
    };
    let observables = vec![panels::stress(control), panels::ENERGY, panels::POLARIZATION];
    let mut energies = vec![panels::ENERGY_ELASTIC, panels::ENERGY_ELECTROSTATIC];
    if run.steps.rows().iter().any(|r| r.energy_field != 0.0) {
        energies.push(panels::ENERGY_FIELD);
    }
    let lambda = vec![panels::LAMBDA_MIN];
    let [s0, s1, s2] = steps_stems(control);
    let steps = vec![
        (s0, stacked(observables, format!("{heading}{status}"))),
        (s1, stacked(energies, format!("{heading}{status}"))),
        (s2, stacked(lambda, format!("{heading}{status}"))),
    ];
    let chosen = run.chosen_event().map(|(i, _)| i);
    let label = label.to_string();
    let lambda = chosen.map(|i| {
        let label = label.clone();
        let f: LambdaFigureFn = Box::new(move |stem, event| {
            let s = control_symbols(event.analysis.control);
            let title = format!(
                "{label}  λ_min before event {i} (step {}), {} = {}{}",
                event.analysis.step,
                s.onset,
                short(event.analysis.bracketing.onset),
                verdict_note(event)
            );
            fig_lambda_approach(stem, event, &title)
        });
        (lambda_stem(i), f)
    });
    let arrows = chosen.map(|i| {
        let f: ArrowFigureFn = Box::new(move |stem, dir, event, view| {
            let s = control_symbols(event.analysis.control);
            let title =
                format!("{label}  u and Ψ_min, event {i}, {} = {}", s.onset, short(event.analysis.bracketing.onset));
            fig_event_arrows(stem, dir, event, &title, view)
        });
        (arrows_stem(i), f)
    });
    RunFigures { steps, lambda, arrows }
}

/// Check that `--event k` names an event of `run` that can be drawn.
fn check_event(run: &RunData, k: usize) -> Result<()> {
    let path = run.dir.join(crate::rundir::EVENTS_FILE);
    let Some(event) = run.events.get(k) else {
        let held = match run.events.len() {
            0 => "no analysed event".to_string(),
            n => format!("{n} analysed events (0 to {})", n - 1),
        };
        return Err(Error::InvalidArgument(format!("--event {k}: {} holds {held}", path.display())));
    };
    let points = event.analysis.lambda_series.iter().filter(|p| p[0].is_finite() && p[1].is_finite()).count();
    if points < 3 {
        return Err(Error::InvalidArgument(format!(
            "--event {k}: the event at step {} in {} has {points} finite λ_min points, fewer than the 3 its figures need",
            event.analysis.step,
            path.display()
        )));
    }
    Ok(())
}

/// Check that `dir` is a run directory, refusing with its path (and, for a folder that holds
/// run directories, such as a study unit's, their names).
fn check_run_directory(dir: &Path) -> Result<()> {
    match std::fs::metadata(dir) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(Error::io(dir, std::io::Error::new(std::io::ErrorKind::NotFound, "no such directory")))
        }
        Err(e) => return Err(Error::io(dir, e)),
        Ok(m) if !m.is_dir() => {
            return Err(Error::InvalidArgument(format!(
                "{}: not a directory: plot takes a run directory of `chargran shear` or `chargran field`",
                dir.display()
            )))
        }
        Ok(_) => {}
    }
    if is_run_directory(dir) {
        return Ok(());
    }
    let mut inner: Vec<String> = std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .flatten()
                .filter(|e| is_run_directory(&e.path()))
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    inner.sort();
    let hint = if inner.is_empty() {
        String::new()
    } else {
        format!("; it holds the run directories {}: plot one of them", inner.join(", "))
    };
    Err(Error::InvalidArgument(format!(
        "{}: not a chargran run directory (no {SETTINGS_FILE} or checkpoint.json): plot takes a directory written \
         by `chargran shear` or `chargran field`{hint}",
        dir.display()
    )))
}

/// Draw the figures of the run directory `dir` into `out` (default `dir/figures`); see the
/// module's documentation for the files. Only `out` is written to.
///
/// Errors: [`Error::Io`] for a `dir` that does not exist or a file that cannot be read or
/// written; [`Error::InvalidArgument`] for a `dir` that is not a run directory (named) or an
/// `out` that exists and is not a directory; [`Error::Input`] (file and line) for a
/// `steps.csv` that is missing, empty, without rows or malformed, or a malformed `run.toml` or
/// `events.json`; [`Error::InvalidArgument`] for an `event` that `events.json` does not hold
/// or that has no λ_min series to plot.
pub(crate) fn plot_run(dir: &Path, out: Option<&Path>, event: Option<usize>) -> Result<PlotReport> {
    check_run_directory(dir)?;
    let out = out.map_or_else(|| dir.join(FIGURES_DIR), Path::to_path_buf);
    if out.exists() && !out.is_dir() {
        return Err(Error::InvalidArgument(format!("--out {}: exists and is not a directory", out.display())));
    }
    let steps_path = dir.join(STEPS_FILE);
    if !steps_path.exists() {
        return Err(Error::in_file(
            &steps_path,
            "no such file: the run has no rows yet (it was stopped, or is still, in its initial relaxation)",
        ));
    }
    let mut run = RunData::read(dir)?;
    if run.steps.is_empty() {
        return Err(Error::in_file(&steps_path, "no rows to plot: the file holds only its header"));
    }
    run.choice = match event {
        None => EventChoice::LargestDrop,
        Some(k) => {
            check_event(&run, k)?;
            EventChoice::Index(k)
        }
    };
    let (control, planned_steps) = run_control(dir, &run.steps)?;
    let rows = run.steps.rows();
    let span = (rows[0].step, rows[rows.len() - 1].step);
    let status = run_status(dir, planned_steps);
    let protocol = protocol_text(control, &run.steps);
    let label = run_label(dir);
    let heading = format!("{label}  {protocol}");
    let figures = single_run_figures(&run, control, &label, &heading, &status_note(&status, span, control));
    let earlier = read_manifest(&out)?;
    std::fs::create_dir_all(&out).map_err(|e| Error::io(&out, e))?;
    let stems = write_run_figures(&out, &run, &figures, ArrowView::FullBox)?;
    let files: Vec<PathBuf> =
        stems.iter().flat_map(|s| ["png", "svg"].map(|ext| PathBuf::from(format!("{}.{ext}", s.display())))).collect();
    let removed = match &earlier {
        Some(m) => remove_earlier_figures(&out, m, &files)?,
        None => Vec::new(),
    };
    let mut manifest =
        PlotManifest { program: env!("CARGO_PKG_NAME").into(), run: dir.to_path_buf(), figures: Vec::new() };
    for f in &files {
        let file = f.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        manifest.figures.push(ManifestEntry { file, fnv1a64: file_fingerprint(f)? });
    }
    crate::io::write_text(&out.join(MANIFEST_FILE), &json::to_pretty_text(&manifest))?;
    Ok(PlotReport {
        dir: dir.to_path_buf(),
        out,
        control,
        protocol,
        rows: rows.len(),
        steps: span,
        event_rows: run.steps.event_rows().len(),
        analysed_events: run.events.len(),
        chosen_event: run.chosen_event().map(|(i, e)| (i, e.analysis.step)),
        status,
        torn_line: run.torn_line,
        files,
        removed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_labels_name_the_run_and_its_parent_without_a_unit_hash() {
        assert_eq!(run_label(Path::new("/no/such/report/runs/shear")), "runs/shear");
        assert_eq!(run_label(Path::new("/x/units/kn20000_seed3-64d677e18695/2-shear")), "kn20000_seed3/2-shear");
        assert_eq!(run_label(Path::new("/x/units/näme-64d677e1869g/1-field")), "näme-64d677e1869g/1-field");
        let long = run_label(Path::new("/x/a_very_long_directory_name_of_a_run/2-shear"));
        assert!(long.starts_with('…') && long.ends_with("run/2-shear") && long.chars().count() == 32, "{long}");
    }

    #[test]
    fn plot_figure_names_are_recognized_and_nothing_else() {
        for name in [
            "stress_energy_polarization_vs_strain.png",
            "energy_terms_vs_field_x.svg",
            "lambda_min_vs_field_y.png",
            "lambda_approach_event_007.svg",
            "nonaffine_u_psi_event_1234.png",
        ] {
            assert!(is_plot_figure(name), "{name}");
        }
        for name in [
            "fig02_stress_energy_polarization.png",
            "lambda_min_vs_strain.pdf",
            "lambda_approach_event_7.png",
            "notes.svg",
            "energy_terms_vs_gamma.png",
        ] {
            assert!(!is_plot_figure(name), "{name}");
        }
    }
}
