//! `chargran reproduce`: the paper's figures and tables from one command. Prepares a packing,
//! runs every protocol of the paper with its parameters (shear to γ = 0.1 at E = 0; field to
//! E^x = 28 at γ = 0; field to E^x = 0.5 then shear to γ = 0.1), analyses every event, measures
//! the moduli of Tables 1 and 2 and the Maxwell relation by relaxed central differences beside
//! the Hessian theory, and writes figures, tables and `report.md`. Every stage is resumable:
//! re-running continues where it stopped (finished stages are skipped, runs resume from their
//! checkpoints).

use crate::control::Control;
use crate::events::bracket::CONSISTENCY_LIMIT;
use crate::events::verdict::{FIT_RMS_LIMIT, RESOLVED_EXPONENT_ERROR};
use crate::events::EVENT_DISPLACEMENT;
use crate::io::{read_extxyz, write_extxyz};
use crate::numerical::{derivatives, FIELD_STEP, STRAIN_STEP};
use crate::observables::{polarization, ForceField};
use crate::protocols::prepare::{prepare, PrepareOptions};
use crate::protocols::ramp::{default_settings, resume, start, RampSettings};
use crate::report::figures::write_paper_figures;
use crate::report::picture::write_configuration_picture;
use crate::report::plot::ArrowView;
use crate::response::LinearResponse;
use crate::rundir::{read_events, stopped_reason, EventRecord};
use crate::{Error, Result};
use std::fmt::Write as _;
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
    /// No progress output.
    pub quiet: bool,
    /// Protocols run at a time (the cores are shared out among them).
    pub jobs: usize,
}

/// The paper's Table 1 fields E^x.
pub const TABLE1_FIELDS: [f64; 10] = [0.5, 3.0, 5.5, 8.0, 10.5, 12.5, 14.0, 18.5, 23.5, 28.0];
/// The paper's Table 2 strains γ (at E^x = 0.5).
pub const TABLE2_STRAINS: [f64; 11] = [0.005, 0.016, 0.027, 0.035, 0.042, 0.048, 0.056, 0.064, 0.074, 0.088, 0.094];
/// The paper's Table 1 (slope, theory) beside each field.
const PAPER_TABLE1: [(f64, f64); 10] = [
    (6.18738e-4, 6.18405e-4),
    (3.57812e-4, 3.57507e-4),
    (3.02051e-4, 3.02004e-4),
    (3.54587e-4, 3.54383e-4),
    (3.65511e-4, 3.65198e-4),
    (3.51213e-4, 3.50964e-4),
    (3.12568e-4, 3.12398e-4),
    (3.45697e-4, 3.45082e-4),
    (3.51897e-4, 3.82520e-4),
    (6.02561e-4, 5.97835e-4),
];
/// The paper's Table 2 (slope, A + B) beside each strain.
const PAPER_TABLE2: [(f64, f64); 11] = [
    (-1.19916e-1, -9.96377e-2),
    (-4.78695e-2, -4.79077e-2),
    (-6.96405e-2, -6.96368e-2),
    (-5.41307e-2, -5.34648e-2),
    (-3.69254e-3, -3.49026e-3),
    (-9.40170e-3, -9.58365e-3),
    (-2.64813e-2, -2.60177e-2),
    (-5.75430e-2, -5.77707e-2),
    (-1.08118e-1, -1.08517e-1),
    (-1.57305e-2, -1.59015e-2),
    (-3.45504e-2, -3.30663e-2),
];

/// One protocol of the pipeline.
struct Plan {
    name: &'static str,
    control: Control,
    step: f64,
    to: f64,
}

fn plans(quick: bool) -> [Plan; 4] {
    if quick {
        [
            Plan { name: "shear", control: Control::StrainXy, step: 2e-4, to: 0.02 },
            Plan { name: "field", control: Control::FieldX, step: 0.02, to: 1.0 },
            Plan { name: "field05", control: Control::FieldX, step: 0.05, to: 0.5 },
            Plan { name: "shear_field", control: Control::StrainXy, step: 2e-4, to: 0.02 },
        ]
    } else {
        [
            Plan { name: "shear", control: Control::StrainXy, step: 1e-4, to: 0.1 },
            Plan { name: "field", control: Control::FieldX, step: 0.01, to: 28.0 },
            Plan { name: "field05", control: Control::FieldX, step: 0.01, to: 0.5 },
            Plan { name: "shear_field", control: Control::StrainXy, step: 1e-4, to: 0.1 },
        ]
    }
}

fn say(quiet: bool, msg: &str) {
    if !quiet {
        eprintln!("{msg}");
    }
}

/// Steps of a ramp from `start` that land on the table values within range.
fn table_steps(values: &[f64], start: f64, step: f64, steps: usize) -> Vec<(f64, usize)> {
    values
        .iter()
        .filter_map(|&v| {
            let k = ((v - start) / step).round();
            (k >= 1.0 && k as usize <= steps && ((start + k * step) - v).abs() < 1e-9).then_some((v, k as usize))
        })
        .collect()
}

fn run_stage(dir: &Path, settings: &RampSettings, quiet: bool) -> Result<()> {
    if dir.join("final.xyz").exists() || stopped_reason(dir).is_some() {
        return Ok(());
    }
    if crate::rundir::is_run_directory(dir) {
        resume(dir, quiet, Some(&settings.protocol))?;
    } else {
        start(settings, dir, true, quiet)?;
    }
    Ok(())
}

/// "N events: S saddle-node (K with β within 3σ of ½), M not (code ×n, ...)".
fn event_counts(events: &[EventRecord]) -> String {
    let judged: Vec<&EventRecord> = events.iter().filter(|e| e.saddle_node.is_some()).collect();
    let saddle: Vec<&&EventRecord> = judged.iter().filter(|e| e.saddle_node == Some(true)).collect();
    let within = saddle.iter().filter(|e| (e.exponent - 0.5).abs() <= 3.0 * e.exponent_error).count();
    let mut codes: std::collections::BTreeMap<String, usize> = std::collections::BTreeMap::new();
    for e in judged.iter().filter(|e| e.saddle_node == Some(false)) {
        *codes.entry(e.verdict_code_name().unwrap_or_else(|| "unknown".into())).or_default() += 1;
    }
    let reasons: Vec<String> = codes.iter().map(|(c, n)| format!("{} ×{n}", c.replace('_', " "))).collect();
    let mut text = format!(
        "{} events: {} saddle-node ({within} with β within 3σ of ½), {} not",
        events.len(),
        saddle.len(),
        judged.len() - saddle.len()
    );
    if !reasons.is_empty() {
        text.push_str(&format!(" ({})", reasons.join(", ")));
    }
    if judged.len() < events.len() {
        text.push_str(&format!(", {} without a verdict", events.len() - judged.len()));
    }
    text
}

/// Whether the numeric stencil around `c` (±2δ₀) meets an event onset of `events`.
fn near_event(events: &[EventRecord], c: f64, reach: f64) -> Option<f64> {
    events.iter().map(|e| e.onset).find(|&o| (o - c).abs() <= reach)
}

/// Run one protocol of the pipeline (resuming it where it stopped); returns its name, wall time
/// and the (table value, step) pairs of its table snapshots.
fn run_plan(
    plan: &Plan,
    runs: &Path,
    packing: &Path,
    opts: &ReproduceOptions,
) -> Result<(String, f64, Vec<(f64, usize)>)> {
    let t = Instant::now();
    let dir = runs.join(plan.name);
    let input = if plan.name == "shear_field" { runs.join("field05/final.xyz") } else { packing.to_path_buf() };
    let start_state = read_extxyz(&input)?;
    let c0 = plan.control.value(&start_state);
    let steps = ((plan.to - c0) / plan.step).round() as usize;
    let mut settings = default_settings(input, plan.control, c0, plan.step, steps);
    if opts.quick {
        // One analysed event per protocol fills the figures; later events are still flagged.
        settings.analyse_first = 1;
    }
    let table = match plan.name {
        "field" => table_steps(&TABLE1_FIELDS, c0, plan.step, steps),
        "shear_field" => table_steps(&TABLE2_STRAINS, c0, plan.step, steps),
        _ => Vec::new(),
    };
    settings.snapshots_at = table.iter().map(|x| x.1).collect();
    say(opts.quiet, &format!("  {}: {} steps of {} to {}", plan.name, steps, plan.step, plan.to));
    // Concurrent runs would garble each other's progress bars: report per run instead.
    match run_stage(&dir, &settings, opts.quiet || opts.jobs > 1) {
        // A run that found no stable state past some point is kept as far as it got (the
        // report says where and why); a run that depends on its end state cannot start.
        Err(e) if stopped_reason(&dir).is_some() && plan.name != "field05" => {
            say(opts.quiet, &format!("  {} stopped early: {e}", plan.name));
        }
        other => other?,
    }
    let elapsed = t.elapsed().as_secs_f64();
    say(opts.quiet, &format!("  {} done in {elapsed:.0} s", plan.name));
    Ok((plan.name.to_string(), elapsed, table))
}

/// Run the whole pipeline; returns a short summary.
pub fn reproduce(opts: &ReproduceOptions) -> Result<String> {
    let t_all = Instant::now();
    let out = &opts.out;
    let runs = out.join("runs");
    let figs = out.join("figures");
    let tables = out.join("tables");
    for d in [out, &runs, &figs, &tables] {
        std::fs::create_dir_all(d).map_err(|e| Error::io(d, e))?;
    }
    let mut stages: Vec<(String, f64)> = Vec::new();
    // 1. The packing (Fig. 1).
    let packing = out.join("packing.xyz");
    let t = Instant::now();
    if !packing.exists() {
        say(opts.quiet, "[1/7] preparing the packing (N = 1000, φ = 0.90)");
        let popts = PrepareOptions { seed: opts.seed, ..Default::default() };
        let (state, _) = prepare(&popts, |_, _| {})?;
        write_extxyz(&packing, &state)?;
    }
    let state0 = read_extxyz(&packing)?;
    for ext in ["png", "svg"] {
        write_configuration_picture(
            &figs.join(format!("fig01_configuration.{ext}")),
            &state0,
            "Initial configuration",
        )?;
    }
    stages.push(("prepare".into(), t.elapsed().as_secs_f64()));
    let t_protocols = Instant::now();
    // 2–5. The protocols: three independent chains (shear; field; field to 0.5 then shear),
    // run `jobs` at a time, each on its share of the cores.
    let p = plans(opts.quick);
    let chains: Vec<Vec<&Plan>> = vec![vec![&p[2], &p[3]], vec![&p[1]], vec![&p[0]]];
    let jobs = opts.jobs.clamp(1, chains.len());
    let threads_per_job = (rayon::current_num_threads() / jobs).max(1);
    say(
        opts.quiet,
        &format!("[2–5/7] protocols: {} chains, {jobs} at a time, {threads_per_job} thread(s) each", chains.len()),
    );
    let queue = std::sync::Mutex::new(std::collections::VecDeque::from(chains));
    let results: std::sync::Mutex<Vec<(String, f64, Vec<(f64, usize)>)>> = std::sync::Mutex::new(Vec::new());
    let first_error: std::sync::Mutex<Option<Error>> = std::sync::Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                let pool = match rayon::ThreadPoolBuilder::new().num_threads(threads_per_job).build() {
                    Ok(pool) => pool,
                    Err(e) => {
                        *first_error.lock().expect("lock") = Some(Error::InvalidArgument(format!("thread pool: {e}")));
                        return;
                    }
                };
                // A chain that fails stops (its later runs need its output); the others go on,
                // so a re-run only has the failed part to redo.
                loop {
                    let Some(chain) = queue.lock().expect("lock").pop_front() else { break };
                    for plan in chain {
                        match pool.install(|| run_plan(plan, &runs, &packing, opts)) {
                            Ok(r) => results.lock().expect("lock").push(r),
                            Err(e) => {
                                eprintln!("  {} failed: {e}", plan.name);
                                first_error.lock().expect("lock").get_or_insert(e);
                                break;
                            }
                        }
                    }
                }
            });
        }
    });
    if let Some(e) = first_error.into_inner().expect("lock") {
        return Err(e);
    }
    let mut table1_steps = Vec::new();
    let mut table2_steps = Vec::new();
    let mut results = results.into_inner().expect("lock");
    results.sort_by_key(|r| p.iter().position(|q| q.name == r.0));
    for (name, time, table) in results {
        match name.as_str() {
            "field" => table1_steps = table,
            "shear_field" => table2_steps = table,
            _ => {}
        }
        stages.push((name, time));
    }
    stages.push(("protocols (wall, concurrent)".into(), t_protocols.elapsed().as_secs_f64()));
    // 6. Tables.
    let t = Instant::now();
    say(opts.quiet, "[6/7] tables: moduli by relaxed central differences vs H⁺");
    let field_events = read_events(&runs.join("field/events.json"))?;
    let sf_events = read_events(&runs.join("shear_field/events.json"))?;
    let mut t1 = String::from("field_x,slope_numeric,theory,rel_diff\n");
    let mut t1_md = String::from(
        "| E^x | slope (numeric) | theory χ^xx | rel. diff | paper slope | paper theory |\n|---|---|---|---|---|---|\n",
    );
    let mut skipped = Vec::new();
    let mut worst: f64 = 0.0;
    for &(e, k) in &table1_steps {
        if let Some(o) = near_event(&field_events, e, 2.0 * FIELD_STEP) {
            skipped.push(format!(
                "Table 1: E^x = {e} skipped (event onset at {o:.9} within the stencil ±{})",
                2.0 * FIELD_STEP
            ));
            continue;
        }
        let snap = runs.join(format!("field/snapshots/step_{k:06}.xyz"));
        if !snap.exists() {
            skipped.push(format!("Table 1: E^x = {e} skipped (the field run stopped before it)"));
            continue;
        }
        let s = read_extxyz(&snap)?;
        let mut ff = ForceField::new(&s)?;
        let lr = LinearResponse::new(&s, &mut ff)?;
        let m = lr.moduli(&s, f64::NAN);
        let [dpx, _, _] = derivatives(&s, &mut ff, &lr, Control::FieldX, FIELD_STEP, true)?;
        let scale = m.chi.xx.abs().max(m.chi.xy.abs()).max(m.chi.yy.abs());
        let rel = (dpx.value - m.chi.xx).abs() / scale;
        worst = worst.max(rel);
        writeln!(t1, "{e:?},{:?},{:?},{:?}", dpx.value, m.chi.xx, rel).ok();
        let idx = TABLE1_FIELDS.iter().position(|&v| v == e).expect("listed");
        writeln!(
            t1_md,
            "| {e} | {:.6e} | {:.6e} | {:.1e} | {:.5e} | {:.5e} |",
            dpx.value, m.chi.xx, rel, PAPER_TABLE1[idx].0, PAPER_TABLE1[idx].1
        )
        .ok();
    }
    crate::io::write_text(&tables.join("table1_polarizability.csv"), &t1)?;
    let mut t2 = String::from("strain_xy,slope_numeric,affine_Py,nonaffine,theory_total,rel_diff\n");
    let mut mx = String::from("strain_xy,field_x,e_numeric,rhs_numeric,e_theory,rhs_theory,residual\n");
    let mut t2_md = String::from("| γ | slope (numeric) | P^y (A) | non-affine (B) | A + B | rel. diff | paper slope | paper A + B |\n|---|---|---|---|---|---|---|---|\n");
    let mut mx_md = String::from("| γ | e numeric | P^y + E^x χ^yx − Σ (numeric) | e theory | rhs theory | residual |\n|---|---|---|---|---|---|\n");
    for &(g, k) in &table2_steps {
        if let Some(o) = near_event(&sf_events, g, 2.0 * STRAIN_STEP) {
            skipped.push(format!(
                "Table 2: γ = {g} skipped (event onset at {o:.9} within the stencil ±{})",
                2.0 * STRAIN_STEP
            ));
            continue;
        }
        let snap = runs.join(format!("shear_field/snapshots/step_{k:06}.xyz"));
        if !snap.exists() {
            skipped.push(format!("Table 2: γ = {g} skipped (the run stopped before it)"));
            continue;
        }
        let s = read_extxyz(&snap)?;
        let mut ff = ForceField::new(&s)?;
        let lr = LinearResponse::new(&s, &mut ff)?;
        let m = lr.moduli(&s, f64::NAN);
        let [sig, _, _] = derivatives(&s, &mut ff, &lr, Control::StrainXy, STRAIN_STEP, true)?;
        let [_, chi_yx, e_num] = derivatives(&s, &mut ff, &lr, Control::FieldX, FIELD_STEP, true)?;
        let (a, b) = (m.piezo.affine, m.piezo.nonaffine);
        let scale = a.abs().max(b.abs()).max((a + b).abs());
        let rel = (sig.value - m.piezo.total).abs() / scale;
        worst = worst.max(rel);
        writeln!(t2, "{g:?},{:?},{a:?},{b:?},{:?},{rel:?}", sig.value, m.piezo.total).ok();
        let idx = TABLE2_STRAINS.iter().position(|&v| v == g).expect("listed");
        writeln!(
            t2_md,
            "| {g} | {:.6e} | {a:.6e} | {b:.6e} | {:.6e} | {rel:.1e} | {:.5e} | {:.5e} |",
            sig.value, m.piezo.total, PAPER_TABLE2[idx].0, PAPER_TABLE2[idx].1
        )
        .ok();
        let py = polarization(&s)[1];
        let ex = s.field[0];
        let rhs_num = py + ex * chi_yx.value - sig.value;
        let rhs_th = py + ex * m.chi.xy - m.piezo.total;
        let residual = (e_num.value - rhs_num).abs() / e_num.value.abs().max(py.abs()).max(sig.value.abs());
        worst = worst.max(residual);
        writeln!(mx, "{g:?},{ex:?},{:?},{rhs_num:?},{:?},{rhs_th:?},{residual:?}", e_num.value, m.electrostriction)
            .ok();
        writeln!(
            mx_md,
            "| {g} | {:.6e} | {rhs_num:.6e} | {:.6e} | {rhs_th:.6e} | {residual:.1e} |",
            e_num.value, m.electrostriction
        )
        .ok();
    }
    crate::io::write_text(&tables.join("table2_piezoelectric.csv"), &t2)?;
    crate::io::write_text(&tables.join("maxwell.csv"), &mx)?;
    stages.push(("tables".into(), t.elapsed().as_secs_f64()));
    // 7. Figures and the report.
    let t = Instant::now();
    say(opts.quiet, "[7/7] figures and report.md");
    let written = write_paper_figures(
        &figs,
        Some(&runs.join("shear")),
        Some(&runs.join("field")),
        Some(&runs.join("shear_field")),
        ArrowView::FullBox,
    )?;
    stages.push(("figures".into(), t.elapsed().as_secs_f64()));
    let shear_events = read_events(&runs.join("shear/events.json"))?;
    let mut md = String::new();
    writeln!(md, "# Reproduction of Das, Hentschel & Procaccia, *Plastic instabilities in charged granular systems*\n")
        .ok();
    writeln!(md, "Generated by `chargran reproduce{}` (seed {}). N = 1000, φ = 0.90, K_n = 2×10⁴, α = 0.1, R_c = 12.5; every minimization to max|F_i| ≤ 10⁻¹⁰ with λ_min > 0.\n", if opts.quick { " --quick" } else { "" }, opts.seed).ok();
    if opts.quick {
        writeln!(md, "**Quick mode:** shortened ranges (shear to γ = 0.02 with Δγ = 2×10⁻⁴, field to E^x = 1 with ΔE = 0.02, field to 0.5 in steps of 0.05 then shear to γ = 0.02), and only the first event of each run analysed (all are flagged in steps.csv); the full run uses the paper's ranges and steps and analyses every event.\n").ok();
    }
    for plan in plans(opts.quick) {
        if let Some(reason) = stopped_reason(&runs.join(plan.name)) {
            writeln!(
                md,
                "**The {} run stopped early:** {reason}. Its figures and table rows cover the range it reached.\n",
                plan.name
            )
            .ok();
        }
    }
    writeln!(md, "## Figures\n").ok();
    let _ = written;
    let mut all_figs: Vec<String> = std::fs::read_dir(&figs)
        .map_err(|e| Error::io(&figs, e))?
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|f| f.ends_with(".png"))
        .collect();
    all_figs.sort();
    for f in &all_figs {
        writeln!(md, "![{f}](figures/{f})\n").ok();
    }
    writeln!(md, "## Table 1: polarizability χ^xx = dP^x/dE^x at γ = 0\n\n{t1_md}").ok();
    writeln!(md, "## Table 2: piezoelectric coefficient Σ = dP^x/dγ at E^x = 0.5\n\nrel. diff = |numeric − (A + B)| / max(|A|, |B|, |A + B|).\n\n{t2_md}").ok();
    writeln!(md, "## Maxwell relation e = P^y + E^x χ^yx − Σ at the states of Table 2\n\nresidual = |e − rhs| / max(|e|, |P^y|, |Σ|), all from relaxed central differences.\n\n{mx_md}").ok();
    for s in &skipped {
        writeln!(md, "- {s}").ok();
    }
    writeln!(md, "\nLargest rel. diff / residual over all tables: **{worst:.1e}** (the paper's agreement is ~1e-3).\n")
        .ok();
    writeln!(md, "## Plastic events\n\nThe paper: λ_min → 0 as a square root (β = 1/2); overlaps |u·Ψ_min| = 0.994 (shear), 0.998 (field), 0.999 (shear under field). Event criterion: a step whose branch does not continue (neither the fast path within the displacement limit nor guarded Newton from the previous minimum reaches a minimum) and whose AQS relaxation moves some particle non-affinely by more than {EVENT_DISPLACEMENT} d. The onset is bracketed from the last stable state by trials aimed at the onset that λ_min and dλ_min/dc predict; a trial rejected by the fast path is retried by guarded Newton before it becomes the upper end, and a bracket whose lower end predicts the onset more than {CONSISTENCY_LIMIT} bracket widths ahead (consistency) is re-examined by continuation. β is fitted on the points closest to the onset (fit range shown) with c_P profiled over the bracket; overlap = last stable step of the approach; regular = the last protocol step; across = the displacement through the event. An event is a saddle-node when its bracket is consistent, the fit has at least five points on one mode, an rms residual ≤ {FIT_RMS_LIMIT} in ln λ_min and resolves β to ≤ {RESOLVED_EXPONENT_ERROR}; the others are listed with the reason (`events.json`: `saddle_node`, `verdict_code`, `verdict_reason`) and circled in Figs. 2–5.\n").ok();
    for (name, evs) in
        [("shear (E = 0)", &shear_events), ("field (γ = 0)", &field_events), ("shear at E^x = 0.5", &sf_events)]
    {
        writeln!(md, "### {name}: {}\n\n| step | onset | bracket width | consistency | β ± err | fit range | saddle-node | overlap | regular | across | Δσ^xy | ΔU |\n|---|---|---|---|---|---|---|---|---|---|---|---|", event_counts(evs)).ok();
        for e in evs.iter() {
            let verdict = match (e.saddle_node, e.verdict_code_name()) {
                (Some(true), _) => "yes".to_string(),
                (Some(false), Some(code)) => format!("no: {}", code.replace('_', " ")),
                (Some(false), None) => "no".to_string(),
                (None, _) => "—".to_string(),
            };
            writeln!(
                md,
                "| {} | {:.10} | {:.1e} | {:.2} | {:.4} ± {:.4} | [{:.0e}, {:.0e}] | {verdict} | {:.4} | {:.3} | {:.3} | {:.3e} | {:.3e} |",
                e.step,
                e.onset,
                e.bracket[1] - e.bracket[0],
                e.onset_consistency,
                e.exponent,
                e.exponent_error,
                e.fit_range[0],
                e.fit_range[1],
                e.overlap,
                e.overlap_regular_step,
                e.overlap_across_event,
                e.stress_drop,
                e.energy_drop
            )
            .ok();
        }
        writeln!(md).ok();
        for e in evs.iter().filter(|e| e.saddle_node == Some(false)) {
            writeln!(md, "- step {}: {}", e.step, e.verdict_reason.as_deref().unwrap_or("not a saddle-node")).ok();
        }
        writeln!(md).ok();
    }
    writeln!(md, "## Wall time per stage (this machine)\n\n| stage | s |\n|---|---|").ok();
    for (s, t) in &stages {
        writeln!(md, "| {s} | {t:.1} |").ok();
    }
    writeln!(md, "| total (this invocation) | {:.1} |", t_all.elapsed().as_secs_f64()).ok();
    crate::io::write_text(&out.join("report.md"), &md)?;
    Ok(format!(
        "wrote {}/report.md, {} figures, 3 tables; events: shear {}, field {}, shear under field {}; worst table rel. diff {:.1e}; {:.1} s\n",
        out.display(),
        all_figs.len(),
        shear_events.len(),
        field_events.len(),
        sf_events.len(),
        worst,
        t_all.elapsed().as_secs_f64()
    ))
}
