//! `chargran reproduce`: the paper's figures and tables from one command. It runs the bundled
//! study `paper` (`studies/paper.toml`; `paper-quick` with `--quick`, its packing seed replaced
//! by `--seed`) as a study, in `OUT/study/` ([`crate::study::run`]: the packing, every protocol
//! of the paper with its parameters, shear to γ = 0.1 at E = 0, field to E^x = 28 at γ = 0,
//! field to E^x = 0.5 then shear to γ = 0.1, every event analysed, and the moduli at the
//! tables' values by relaxed central differences beside the Hessian theory), then draws the
//! figures and writes the tables and `report.md` from the units' run directories and moduli
//! files. Re-running continues where it stopped: the study resumes its units from their
//! checkpoints, and finished units are skipped.
//!
//! - [`plan`]: which run of the study feeds which figure, table and event section;
//! - [`tables`]: Tables 1, 2 and the Maxwell relation from the study's moduli files;
//! - [`markdown`]: the text of `report.md`.

pub(crate) mod markdown;
pub(crate) mod plan;
pub(crate) mod tables;

pub(crate) use plan::{paper_study, Plan, ReportRun, TableKind};

use crate::io::read_extxyz;
use crate::observe::Observer;
use crate::report::figures::write_figures_of;
use crate::report::picture::write_configuration_picture;
use crate::report::plot::ArrowView;
use crate::rundir::{read_events, stopped_reason, EventRecord, EVENTS_FILE};
use crate::study::run::STUDY_COPY;
use crate::study::{open_study, run_study, ResolvedStudy};
use crate::{Error, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The study directory under the output directory.
pub(crate) const STUDY_DIR: &str = "study";

/// Options of `reproduce`.
#[derive(Debug, Clone)]
pub(crate) struct ReproduceOptions {
    /// Output directory.
    pub out: PathBuf,
    /// Seed of the packing.
    pub seed: u64,
    /// Shortened ranges (CI, a first look).
    pub quick: bool,
    /// Units (protocol chains) run at a time (the cores are shared out among them).
    pub jobs: usize,
}

/// Refuse an output directory that a run of another layout or another study made: runs of an
/// earlier version lay under `runs/` beside `packing.xyz` (not a study's units: continuing them
/// beside a study would mix two sets of runs), and a study of another seed or of the other
/// mode (`--quick` or not) is not continued with this one.
fn check_output(out: &Path, file: &crate::study::StudyFile) -> Result<()> {
    let earlier: Vec<&str> = ["runs", "packing.xyz"].into_iter().filter(|f| out.join(f).exists()).collect();
    if !earlier.is_empty() {
        return Err(Error::InvalidArgument(format!(
            "--out {}: a report of an earlier version of `reproduce` ({} there; its runs are now the units of a \
             study in {STUDY_DIR}/): give a new --out, or remove {} to run the report afresh",
            out.display(),
            earlier.join(", "),
            earlier.join(" and ")
        )));
    }
    let copy = out.join(STUDY_DIR).join(STUDY_COPY);
    if copy.exists() {
        let before = std::fs::read_to_string(&copy).map_err(|e| Error::io(&copy, e))?;
        if before != file.text {
            let made_quick = before.contains("\nname = \"paper-quick\"");
            let how = match (made_quick, file.name == "paper-quick") {
                (true, false) => "with `--quick`",
                (false, true) => "without `--quick`",
                _ => "with another seed (or by a version with another paper study)",
            };
            return Err(Error::InvalidArgument(format!(
                "--out {}: made {how} ({} is not this run's {}): give a new --out, or the options it was made with",
                out.display(),
                copy.display(),
                file.path.display()
            )));
        }
    }
    Ok(())
}

/// Run the study's units that are not done (resuming those that stopped), `jobs` at a time.
/// The report needs every unit: a failed one is an error (the next `reproduce` retries it).
fn run_units(dir: &Path, study: &ResolvedStudy, jobs: usize, observer: &dyn Observer) -> Result<()> {
    let jobs = jobs.clamp(1, study.unit.len().max(1));
    let threads = (rayon::current_num_threads() / jobs).max(1);
    let tally = run_study(dir, study, jobs, threads, observer)?;
    if let Some((index, _, reason)) = &tally.first_failure {
        return Err(Error::InvalidArgument(format!(
            "{}: unit {} ({}) failed: {reason} (re-run `reproduce` to retry it)",
            dir.display(),
            index,
            study.unit[*index].name
        )));
    }
    if let Some(&index) = tally.damaged.first() {
        let udir = crate::study::run::unit_dir(dir, &study.unit[index]);
        return Err(Error::InvalidArgument(format!(
            "{}: results of a done unit are missing: remove it to run it again",
            udir.display()
        )));
    }
    if tally.elsewhere > 0 {
        return Err(Error::Busy(format!("{}: {} unit(s) run by another process", dir.display(), tally.elsewhere)));
    }
    Ok(())
}

/// The run directory of `run` in the study directory `dir`, where the study ran it: a run
/// that a stop earlier in its chain left out has none, and the report cannot be drawn.
fn run_dir(dir: &Path, run: &ReportRun) -> Result<PathBuf> {
    let path = dir.join(&run.dir);
    if !path.join("final.xyz").exists() && stopped_reason(&path).is_none() {
        return Err(Error::InvalidArgument(format!(
            "{}: the {} run did not run: its chain stopped before it (see {})",
            path.display(),
            run.name,
            dir.join(&run.unit_dir).join(crate::study::run::OUTCOME_FILE).display()
        )));
    }
    Ok(path)
}

/// The tables from the runs that the plan measures them at, written to `tables/`.
fn write_tables(plan: &Plan, dir: &Path, tables: &Path) -> Result<tables::Measured> {
    let mut measured = tables::Measured::default();
    let table_run = |kind| -> Result<Option<(&ReportRun, Vec<EventRecord>)>> {
        let Some(run) = plan.table_run(kind) else { return Ok(None) };
        Ok(Some((run, read_events(&run_dir(dir, run)?.join(EVENTS_FILE))?)))
    };
    let (polarizability, piezoelectric) = (table_run(TableKind::Polarizability)?, table_run(TableKind::Piezoelectric)?);
    if let Some((run, events)) = &polarizability {
        measured.polarizability(dir, run, events)?;
    }
    crate::io::write_text(&tables.join("table1_polarizability.csv"), &measured.polarizability.csv)?;
    if let Some((run, events)) = &piezoelectric {
        measured.piezoelectric(dir, run, events)?;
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
pub(crate) fn reproduce(opts: &ReproduceOptions, observer: &dyn Observer) -> Result<String> {
    let t_all = Instant::now();
    let file = paper_study(opts.quick, opts.seed)?;
    let plan = Plan::of_paper_file(&file)?;
    let out = &opts.out;
    if out.exists() && !out.is_dir() {
        return Err(Error::InvalidArgument(format!("--out {}: exists and is not a directory", out.display())));
    }
    check_output(out, &file)?;
    let (dir, figs, tables) = (out.join(STUDY_DIR), out.join("figures"), out.join("tables"));
    let study = open_study(&file, &dir, false)?;
    for d in [&figs, &tables] {
        std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
    }
    let mut stages: Vec<(String, f64)> = Vec::new();
    // 1. The study: the packing, the protocols, their events and moduli.
    let t = Instant::now();
    observer.log(&format!("[1/3] the study {} in {}", study.name, dir.display()));
    run_units(&dir, &study, opts.jobs, observer)?;
    stages.push(("study: packing, protocols, events, moduli (wall, concurrent)".into(), t.elapsed().as_secs_f64()));
    // 2. Tables.
    let t = Instant::now();
    observer.log("[2/3] tables: the study's moduli (relaxed central differences vs H⁺)");
    let measured = write_tables(&plan, &dir, &tables)?;
    stages.push(("tables".into(), t.elapsed().as_secs_f64()));
    // 3. Figures and the report.
    let t = Instant::now();
    observer.log("[3/3] figures and report.md");
    let packing = dir.join("packings").join(study.unit[0].packing.file_name());
    let state0 = read_extxyz(&packing)?;
    for ext in ["png", "svg"] {
        write_configuration_picture(
            &figs.join(format!("fig01_configuration.{ext}")),
            &state0,
            "Initial configuration",
        )?;
    }
    let figure_dirs: Vec<_> = plan
        .runs
        .iter()
        .filter_map(|r| Some((r.figures?, r)))
        .map(|(f, r)| Ok((f, run_dir(&dir, r)?)))
        .collect::<Result<_>>()?;
    let figure_runs: Vec<_> = figure_dirs.iter().map(|(f, d)| (*f, d.as_path())).collect();
    write_figures_of(&figs, &figure_runs, ArrowView::FullBox)?;
    stages.push(("figures".into(), t.elapsed().as_secs_f64()));
    let mut events = Vec::new();
    for r in &plan.runs {
        if let Some(section) = &r.events {
            events.push((section, read_events(&run_dir(&dir, r)?.join(EVENTS_FILE))?));
        }
    }
    let stopped: Vec<(String, String)> =
        plan.runs.iter().filter_map(|r| Some((r.name.clone(), stopped_reason(&dir.join(&r.dir))?))).collect();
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
