//! `chargran reproduce`: the paper's figures and tables from one command. Prepares a packing,
//! runs every protocol of the paper with its parameters (shear to γ = 0.1 at E = 0; field to
//! E^x = 28 at γ = 0; field to E^x = 0.5 then shear to γ = 0.1), analyses every event, measures
//! the moduli of Tables 1 and 2 and the Maxwell relation by relaxed central differences beside
//! the Hessian theory, and writes figures, tables and `report.md`. Every stage is resumable:
//! re-running continues where it stopped (finished stages are skipped, runs resume from their
//! checkpoints).
//!
//! - [`plan`]: the runs as data ([`Study`], [`RunPlan`]: parameters and what each starts from);
//! - [`schedule`]: runs the chains of dependent runs side by side;
//! - [`tables`]: Tables 1, 2 and the Maxwell relation;
//! - [`markdown`]: the text of `report.md`.

pub mod markdown;
pub mod plan;
pub mod schedule;
pub mod tables;

pub use plan::{RunPlan, Start, Study, TableKind};
pub use tables::{TABLE1_FIELDS, TABLE2_STRAINS};

use crate::io::{read_extxyz, write_extxyz};
use crate::observe::Observer;
use crate::protocols::prepare::{prepare, PrepareOptions};
use crate::report::figures::write_figures_of;
use crate::report::picture::write_configuration_picture;
use crate::report::plot::ArrowView;
use crate::rundir::{read_events, stopped_reason, EVENTS_FILE};
use crate::{Error, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Options of `reproduce`.
#[derive(Debug, Clone)]
pub struct ReproduceOptions {
    /// Output directory.
    pub out: PathBuf,
    /// Seed of the packing.
    pub seed: u64,
    /// Shortened ranges (CI, a first look).
    pub quick: bool,
    /// Protocols run at a time (the cores are shared out among them).
    pub jobs: usize,
}

// Progress messages of `reproduce` go to the caller's observer as log lines; the runs'
// progress bars too, except when runs proceed side by side (`LogOnly`).

/// Stage 1: the packing (Fig. 1), prepared unless `packing` exists; its picture is drawn.
fn prepare_packing(
    study: &Study,
    packing: &Path,
    figs: &Path,
    opts: &ReproduceOptions,
    observer: &dyn Observer,
) -> Result<()> {
    if !packing.exists() {
        let p = &study.packing;
        observer.log(&format!("[1/7] preparing the packing (N = {}, φ = {:.2})", p.n, p.phi));
        let popts = PrepareOptions { seed: opts.seed, ..p.prepare_options() };
        let (state, _) = prepare(&popts, |_, _| {})?;
        write_extxyz(packing, &state)?;
    }
    let state0 = read_extxyz(packing)?;
    for ext in ["png", "svg"] {
        write_configuration_picture(
            &figs.join(format!("fig01_configuration.{ext}")),
            &state0,
            "Initial configuration",
        )?;
    }
    Ok(())
}

/// Stage 6: the tables from the runs that the plan measures them at, written to `tables/`.
fn measure_tables(
    study: &Study,
    runs: &Path,
    tables: &Path,
    outcomes: &[schedule::RunOutcome],
) -> Result<tables::Measured> {
    let mut measured = tables::Measured::default();
    let steps_of =
        |run: &RunPlan| outcomes.iter().find(|o| o.name == run.name).map(|o| o.table_steps.clone()).unwrap_or_default();
    let table_run = |kind| -> Result<Option<(&RunPlan, Vec<crate::rundir::EventRecord>)>> {
        let Some(run) = study.table_run(kind) else { return Ok(None) };
        Ok(Some((run, read_events(&runs.join(&run.name).join(EVENTS_FILE))?)))
    };
    let (polarizability, piezoelectric) = (table_run(TableKind::Polarizability)?, table_run(TableKind::Piezoelectric)?);
    if let Some((run, events)) = &polarizability {
        measured.measure_polarizability(&runs.join(&run.name), &steps_of(run), events)?;
    }
    crate::io::write_text(&tables.join("table1_polarizability.csv"), &measured.polarizability.csv)?;
    if let Some((run, events)) = &piezoelectric {
        measured.measure_piezoelectric(&runs.join(&run.name), &steps_of(run), events)?;
    }
    crate::io::write_text(&tables.join("table2_piezoelectric.csv"), &measured.piezoelectric.csv)?;
    crate::io::write_text(&tables.join("maxwell.csv"), &measured.maxwell.csv)?;
    Ok(measured)
}

/// The `*.png` files of `figs`, sorted.
fn figure_files(figs: &Path) -> Result<Vec<String>> {
    let mut all: Vec<String> = std::fs::read_dir(figs)
        .map_err(|e| Error::io(figs, e))?
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|f| f.ends_with(".png"))
        .collect();
    all.sort();
    Ok(all)
}

/// Run the whole pipeline; returns a short summary.
pub fn reproduce(opts: &ReproduceOptions, observer: &dyn Observer) -> Result<String> {
    let t_all = Instant::now();
    let study = Study::paper(opts.quick);
    study.check()?;
    let out = &opts.out;
    let (runs, figs, tables) = (out.join("runs"), out.join("figures"), out.join("tables"));
    for d in [out, &runs, &figs, &tables] {
        std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
    }
    let mut stages: Vec<(String, f64)> = Vec::new();
    // 1. The packing (Fig. 1).
    let packing = out.join("packing.xyz");
    let t = Instant::now();
    prepare_packing(&study, &packing, &figs, opts, observer)?;
    stages.push(("prepare".into(), t.elapsed().as_secs_f64()));
    // 2–5. The protocols: the plan's chains, `jobs` at a time.
    let t_protocols = Instant::now();
    let outcomes = schedule::run_chains(&study, &runs, &packing, opts, observer)?;
    stages.extend(outcomes.iter().map(|o| (o.name.clone(), o.wall_s)));
    stages.push(("protocols (wall, concurrent)".into(), t_protocols.elapsed().as_secs_f64()));
    // 6. Tables.
    let t = Instant::now();
    observer.log("[6/7] tables: moduli by relaxed central differences vs H⁺");
    let measured = measure_tables(&study, &runs, &tables, &outcomes)?;
    stages.push(("tables".into(), t.elapsed().as_secs_f64()));
    // 7. Figures and the report.
    let t = Instant::now();
    observer.log("[7/7] figures and report.md");
    let figure_dirs: Vec<_> = study.runs.iter().filter_map(|r| Some((r.figures?, runs.join(&r.name)))).collect();
    let figure_runs: Vec<_> = figure_dirs.iter().map(|(f, d)| (*f, d.as_path())).collect();
    write_figures_of(&figs, &figure_runs, ArrowView::FullBox)?;
    stages.push(("figures".into(), t.elapsed().as_secs_f64()));
    let mut events = Vec::new();
    for r in &study.runs {
        if let Some(section) = &r.events {
            events.push((section, read_events(&runs.join(&r.name).join(EVENTS_FILE))?));
        }
    }
    let stopped: Vec<(String, String)> =
        study.runs.iter().filter_map(|r| Some((r.name.clone(), stopped_reason(&runs.join(&r.name))?))).collect();
    let all_figs = figure_files(&figs)?;
    let md = markdown::report(&markdown::ReportInput {
        quick: opts.quick,
        seed: opts.seed,
        stopped: &stopped,
        figures: &all_figs,
        tables: &measured,
        events: &events.iter().map(|(s, e)| (s.heading.as_str(), e.as_slice())).collect::<Vec<_>>(),
        stages: &stages,
        total_s: t_all.elapsed().as_secs_f64(),
    });
    crate::io::write_text(&out.join("report.md"), &md)?;
    let counts: Vec<String> = events.iter().map(|(s, e)| format!("{} {}", s.label, e.len())).collect();
    Ok(format!(
        "wrote {}/report.md, {} figures, 3 tables; events: {}; worst table rel. diff {:.1e}; {:.1} s\n",
        out.display(),
        all_figs.len(),
        counts.join(", "),
        measured.worst,
        t_all.elapsed().as_secs_f64()
    ))
}
