//! `chargran bench scaling`: the cost of an AQS step's stages against N (issue "Large
//! systems"). One packing per N (prepared, or read from `DIR/packings/`), each measured in a
//! child process of its own (`bench scaling-point`) so that its peak resident memory is that
//! N's alone; `DIR/scaling.csv` is rewritten after every N, so a killed run keeps what it has
//! measured and a second run skips the N already there; `DIR/scaling.png` and `.svg` show the
//! costs on log–log axes with fitted exponents.

use super::median_time;
use crate::branch::{regular_step, Point};
use crate::commands::LinearAlgebraArg;
use crate::control::Control;
use crate::events::EVENT_DISPLACEMENT;
use crate::hessian::Hessian;
use crate::io::{read_extxyz, write_extxyz, write_text};
use crate::minimize::{relax, RelaxOptions};
use crate::observables::ForceField;
use crate::protocols::prepare::{default_l_in, prepare, validate, PrepareOptions, MAX_PARTICLES};
use crate::sparse::LinearAlgebra;
use crate::spectrum::Solver;
use crate::state::State;
use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The header of `scaling.csv`.
pub(crate) const SCALING_HEADER: &str =
    "n,force_ms,hessian_ms,factor_ms,lambda_min_ms,step_s,peak_rss_mb,nnz_hessian,nnz_factor";

/// The strain step of the timed AQS steps.
pub(crate) const STEP_STRAIN: f64 = 1e-4;

/// Time the stages of an AQS step against N: one packing per N (prepared with --seed, or
/// read from DIR/packings/nN.xyz), each measured in a process of its own; writes
/// DIR/scaling.csv (rewritten after every N; N already there are skipped), DIR/prepare.csv
/// and DIR/scaling.png/.svg.
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct ScalingArgs {
    /// The system sizes, comma-separated (each a multiple of 4).
    #[arg(long = "n", value_name = "N,N,...", default_value = "1000,2000,5000,10000")]
    pub sizes: String,
    /// The output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Regular AQS steps (Δγ = 1e-4) timed per N; their median is step_s.
    #[arg(long, default_value_t = 3)]
    pub steps: usize,
    /// The seed of the packings prepared here.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The route of every measurement's factorizations.
    #[command(flatten)]
    pub linear_algebra: LinearAlgebraArg,
    /// No progress lines.
    #[arg(long)]
    pub quiet: bool,
}

/// One N of `bench scaling`, measured in this process: one JSON line.
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct ScalingPointArgs {
    /// A relaxed packing.
    pub config: PathBuf,
    /// Regular AQS steps timed.
    #[arg(long, default_value_t = 3)]
    pub steps: usize,
    /// The route of the factorizations.
    #[command(flatten)]
    pub linear_algebra: LinearAlgebraArg,
}

/// One N's measurement (a row of `scaling.csv`, and the JSON line of `bench scaling-point`).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub(crate) struct ScalingPoint {
    /// Particles.
    pub n: usize,
    /// One evaluation of energy, forces and stress, the list reused [ms] (median).
    pub force_ms: f64,
    /// Assembly of the Hessian's blocks [ms] (median).
    pub hessian_ms: f64,
    /// The factorization of the restricted Hessian, its symbolic analysis reused [ms] (median);
    /// on the preconditioned route the factor of the contact network and the Davidson check,
    /// which gives λ_min and Ψ_min.
    pub factor_ms: f64,
    /// λ_min and Ψ_min by shift-invert Lanczos from a cold start, given the factorization [ms]
    /// (median); NaN on the preconditioned route, where the factorization found them.
    pub lambda_min_ms: f64,
    /// An AQS step of the shear protocol (Δγ = 1e-4: affine step, linear-response predictor,
    /// minimum to max|F| ≤ 1e-10 or the force floor, its factorization and λ_min; a step that
    /// meets an event is timed too, without its analysis) [s] (median).
    pub step_s: f64,
    /// Peak resident memory of the measuring process [MB] (NaN where the system does not say).
    pub peak_rss_mb: f64,
    /// Scalar nonzeros of H (both triangles).
    pub nnz_hessian: usize,
    /// Stored entries of the Cholesky factor.
    pub nnz_factor: usize,
}

impl ScalingPoint {
    fn csv_row(&self) -> String {
        format!(
            "{},{:.4},{:.4},{:.4},{:.4},{:.6},{:.1},{},{}",
            self.n,
            self.force_ms,
            self.hessian_ms,
            self.factor_ms,
            self.lambda_min_ms,
            self.step_s,
            self.peak_rss_mb,
            self.nnz_hessian,
            self.nnz_factor
        )
    }

    fn parse_row(line: &str, path: &Path, line_no: usize) -> Result<Self> {
        let f: Vec<&str> = line.split(',').collect();
        let bad = |what: &str| Error::at_line(path, line_no, format!("{what} (expected the columns {SCALING_HEADER})"));
        if f.len() != 9 {
            return Err(bad(&format!("{} columns", f.len())));
        }
        let num = |k: usize| f[k].trim().parse::<f64>().map_err(|_| bad(&format!("column {} is '{}'", k + 1, f[k])));
        let int = |k: usize| f[k].trim().parse::<usize>().map_err(|_| bad(&format!("column {} is '{}'", k + 1, f[k])));
        Ok(Self {
            n: int(0)?,
            force_ms: num(1)?,
            hessian_ms: num(2)?,
            factor_ms: num(3)?,
            lambda_min_ms: num(4)?,
            step_s: num(5)?,
            peak_rss_mb: num(6)?,
            nnz_hessian: int(7)?,
            nnz_factor: int(8)?,
        })
    }
}

/// The rows of an existing `scaling.csv` (none where it does not exist).
pub(crate) fn read_scaling_csv(path: &Path) -> Result<Vec<ScalingPoint>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut lines = text.lines();
    match lines.next() {
        Some(h) if h.trim() == SCALING_HEADER => {}
        _ => {
            return Err(Error::at_line(
                path,
                1,
                format!("not a scaling table: the header must be {SCALING_HEADER} (give another --out)"),
            ))
        }
    }
    lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(k, l)| ScalingPoint::parse_row(l, path, k + 2))
        .collect()
}

fn write_scaling_csv(path: &Path, rows: &[ScalingPoint]) -> Result<()> {
    let mut text = format!("{SCALING_HEADER}\n");
    for r in rows {
        text += &r.csv_row();
        text.push('\n');
    }
    write_text(path, &text)
}

/// The peak resident memory of this process [MB], from /proc/self/status (VmHWM); NaN where
/// it cannot be read.
pub(crate) fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|kb| kb.parse::<f64>().ok()))
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// Parse `--n 1000,2000,5000`.
pub(crate) fn parse_sizes(text: &str) -> Result<Vec<usize>> {
    let mut sizes = Vec::new();
    for part in text.split(',') {
        let n: usize = part.trim().parse().map_err(|_| {
            Error::InvalidArgument(format!(
                "--n {text}: '{part}' is not a number of particles (e.g. --n 1000,2000,5000)"
            ))
        })?;
        State::check_count(n).map_err(|m| Error::InvalidArgument(format!("--n {text}: {m}")))?;
        if !(8..=MAX_PARTICLES).contains(&n) {
            return Err(Error::InvalidArgument(format!("--n {text}: N = {n} must lie in 8..={MAX_PARTICLES}")));
        }
        if sizes.contains(&n) {
            return Err(Error::InvalidArgument(format!("--n {text}: N = {n} is listed twice")));
        }
        sizes.push(n);
    }
    Ok(sizes)
}

/// The packing of N under `DIR/packings/`.
pub(crate) fn packing_path(out: &Path, n: usize) -> PathBuf {
    out.join("packings").join(format!("n{n}.xyz"))
}

/// Run `bench scaling`, each measurement on `threads` threads (None: the core count); returns
/// what it prints.
pub(crate) fn run(opts: &ScalingArgs, threads: Option<usize>) -> Result<String> {
    let sizes = parse_sizes(&opts.sizes)?;
    if sizes.is_empty() {
        return Err(Error::InvalidArgument("--n: give at least one N".into()));
    }
    super::check_repeat("--steps", opts.steps)?;
    // Everything is checked before anything is created: a --out holding a table that is not
    // ours, or an N that cannot be prepared, leaves --out as it was.
    let csv = opts.out.join("scaling.csv");
    let mut rows = read_scaling_csv(&csv)?;
    for &n in &sizes {
        if !rows.iter().any(|r| r.n == n) && !packing_path(&opts.out, n).exists() {
            validate(&prepare_options(opts, n))?;
        }
    }
    std::fs::create_dir_all(opts.out.join("packings")).map_err(|e| Error::io(&opts.out, e))?;
    for &n in &sizes {
        if rows.iter().any(|r| r.n == n) {
            say(opts, format!("N = {n}: in {}, kept", csv.display()));
            continue;
        }
        let packing = packing_path(&opts.out, n);
        if !packing.exists() {
            prepare_packing(opts, n, &packing)?;
        }
        let held = read_extxyz(&packing)?.n();
        if held != n {
            return Err(Error::in_file(&packing, format!("holds N = {held} particles, not N = {n}")));
        }
        say(opts, format!("N = {n}: measuring ..."));
        let point = measure_in_child(&packing, opts, threads)?;
        say(
            opts,
            format!(
                "N = {n}: step {:.3} s, factor {:.1} ms, λ_min {:.1} ms, forces {:.2} ms, Hessian {:.1} ms, peak {:.0} MB",
                point.step_s, point.factor_ms, point.lambda_min_ms, point.force_ms, point.hessian_ms, point.peak_rss_mb
            ),
        );
        rows.push(point);
        rows.sort_by_key(|r| r.n);
        write_scaling_csv(&csv, &rows)?;
    }
    let figure = write_scaling_figure(&opts.out, &rows)?;
    let mut report = format!("{}\n", csv.display());
    report += &format!(
        "{:>8} {:>10} {:>10} {:>10} {:>10} {:>9} {:>9}\n",
        "N", "force_ms", "hessian_ms", "factor_ms", "lambda_ms", "step_s", "rss_MB"
    );
    for r in &rows {
        report += &format!(
            "{:>8} {:>10.2} {:>10.1} {:>10.1} {:>10.1} {:>9.3} {:>9.0}\n",
            r.n, r.force_ms, r.hessian_ms, r.factor_ms, r.lambda_min_ms, r.step_s, r.peak_rss_mb
        );
    }
    if let Some(f) = figure {
        report += &format!("{}\n", f.display());
    }
    Ok(report)
}

/// A progress line on stderr, unless `--quiet`.
fn say(opts: &ScalingArgs, line: String) {
    if !opts.quiet {
        eprintln!("{line}");
    }
}

/// The preparation of N's packing: the defaults, with `--seed`.
fn prepare_options(opts: &ScalingArgs, n: usize) -> PrepareOptions {
    PrepareOptions { n, seed: opts.seed, l_in: default_l_in(n), ..Default::default() }
}

/// Prepare N's packing into `packing`, and add its line to `DIR/prepare.csv`.
fn prepare_packing(opts: &ScalingArgs, n: usize, packing: &Path) -> Result<()> {
    let prep_csv = opts.out.join("prepare.csv");
    say(opts, format!("N = {n}: preparing {} (seed {}) ...", packing.display(), opts.seed));
    let t = Instant::now();
    // Progress: each stage as it starts, the compression every tenth.
    let mut last = (String::new(), -1i64);
    let (state, summary) = prepare(&prepare_options(opts, n), |stage, fraction| {
        let tenth = (fraction * 10.0).floor() as i64;
        if stage != last.0 || tenth != last.1 {
            say(opts, format!("N = {n}: prepare: {stage} {:.0} %", 100.0 * fraction));
            last = (stage.to_string(), tenth);
        }
    })?;
    let secs = t.elapsed().as_secs_f64();
    write_extxyz(packing, &state)?;
    let mut text = if prep_csv.exists() {
        std::fs::read_to_string(&prep_csv).map_err(|e| Error::io(&prep_csv, e))?
    } else {
        "n,seed,prepare_s,final_max_force,final_lambda_min\n".to_string()
    };
    text += &format!(
        "{n},{},{secs:.2},{:.3e},{:.6}\n",
        opts.seed, summary.final_relaxation.max_force, summary.final_relaxation.lambda_min
    );
    write_text(&prep_csv, &text)?;
    say(opts, format!("N = {n}: prepared in {secs:.1} s"));
    Ok(())
}

/// `scaling.png`/`.svg` where there is a row to plot.
fn write_scaling_figure(out: &Path, rows: &[ScalingPoint]) -> Result<Option<PathBuf>> {
    use crate::report::plot::scaling::{fig_scaling, Series};
    if rows.is_empty() {
        return Ok(None);
    }
    let series = |name: &str, f: &dyn Fn(&ScalingPoint) -> f64| Series {
        name: name.into(),
        points: rows.iter().map(|r| (r.n as f64, f(r))).collect(),
    };
    let times = vec![
        series("AQS step", &|r| r.step_s * 1e3),
        // On the preconditioned route the "factorization" is P_c's and the Davidson check, which
        // finds λ_min: the λ_min series has points only where a direct route was measured.
        series("factorization", &|r| r.factor_ms),
        series("λ_min (Lanczos)", &|r| r.lambda_min_ms),
        series("Hessian assembly", &|r| r.hessian_ms),
        series("forces", &|r| r.force_ms),
    ];
    let memory = vec![series("peak resident memory", &|r| r.peak_rss_mb)];
    let stem = out.join("scaling");
    fig_scaling(&stem, "Cost of an AQS step against N", times, memory)?;
    Ok(Some(stem.with_extension("png")))
}

/// Measure `packing` in a child process (`chargran bench scaling-point`), for its own peak
/// memory.
fn measure_in_child(packing: &Path, opts: &ScalingArgs, threads: Option<usize>) -> Result<ScalingPoint> {
    let exe = std::env::current_exe().map_err(|e| Error::InvalidState(format!("cannot find this program: {e}")))?;
    let mut cmd = std::process::Command::new(exe);
    if let Some(t) = threads {
        cmd.arg("--threads").arg(t.to_string());
    }
    cmd.args(["bench", "scaling-point"]).arg(packing).args([
        "--steps",
        &opts.steps.to_string(),
        "--linear-algebra",
        opts.linear_algebra.route().name(),
    ]);
    let out = cmd.stderr(std::process::Stdio::inherit()).output().map_err(|e| Error::io(packing, e))?;
    if !out.status.success() {
        return Err(Error::InvalidState(format!("the measurement of {} failed ({})", packing.display(), out.status)));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().last().unwrap_or("");
    // Read as the run files are: a NaN (λ_min on the preconditioned route) comes as `null`.
    crate::rundir::json::from_text(line, packing, "a measurement").map_err(|e| {
        Error::InvalidState(format!("the measurement of {} gave no result ({e}): {line}", packing.display()))
    })
}

/// Run `bench scaling-point`: measure one relaxed packing in this process, as one JSON line.
pub(crate) fn run_point(opts: &ScalingPointArgs) -> Result<String> {
    let point = measure_point(&opts.config, opts.steps, opts.linear_algebra.route())?;
    Ok(serde_json::to_string(&point).expect("serializes") + "\n")
}

/// The measurement of one packing (see [`ScalingPoint`]).
pub(crate) fn measure_point(config: &Path, steps: usize, linear_algebra: LinearAlgebra) -> Result<ScalingPoint> {
    let base = read_extxyz(config)?;
    let mut ff = ForceField::new(&base)?;
    let solver = Solver::new(linear_algebra);
    let force_ms = 1e3
        * median_time(5, || {
            std::hint::black_box(ff.evaluate(&base).expect("evaluate"));
        });
    let h = Hessian::assemble(&base, &ff.potential, &ff.list);
    let hessian_ms = 1e3
        * median_time(3, || {
            std::hint::black_box(Hessian::assemble(&base, &ff.potential, &ff.list));
        });
    // The first factorization also analyses the pattern; the timed ones reuse it, as the
    // steps between two list rebuilds do.
    let factor = solver
        .factorize(&h, 0.0, &ff.list)
        .map_err(|e| Error::in_file(config, format!("not a stable packing: {e}")))?;
    let factor_ms = 1e3
        * median_time(3, || {
            std::hint::black_box(solver.factorize(&h, 0.0, &ff.list).ok());
        });
    // On the preconditioned route λ_min and Ψ_min are the factorization's own Davidson check
    // (timed in factor_ms), and asking for them again only reads them back: no separate time.
    let lambda_min_ms = if factor.is_preconditioned() {
        f64::NAN
    } else {
        1e3 * median_time(3, || {
            std::hint::black_box(factor.lowest_modes(1, None, solver.eigen_tolerance).expect("lowest mode"));
        })
    };
    let nnz_factor = factor.nnz().1;
    drop(factor);
    // Regular AQS steps as the shear protocol takes them (`branch::regular_step`: predictor,
    // chord on the last factorization, the new factorization and λ_min), each from the last.
    let ropts = RelaxOptions::default();
    let mut state = base.clone();
    let relaxed = relax(&mut state, &mut ff, &solver, &ropts, None)?;
    relaxed.report.ensure_converged()?;
    let mut point = Point::from_relaxed(state, relaxed, &mut ff)?
        .ok_or_else(|| Error::in_file(config, "not a stable packing (λ_min ≤ 0 after relaxation)"))?;
    let mut times = Vec::with_capacity(steps);
    for _ in 0..steps {
        let t = Instant::now();
        let step = regular_step(&point, &mut ff, &solver, Control::StrainXy, STEP_STRAIN, &ropts, EVENT_DISPLACEMENT)?;
        times.push(t.elapsed().as_secs_f64());
        point = step.point;
    }
    times.sort_by(f64::total_cmp);
    Ok(ScalingPoint {
        n: base.n(),
        force_ms,
        hessian_ms,
        factor_ms,
        lambda_min_ms,
        step_s: times[times.len() / 2],
        peak_rss_mb: peak_rss_mb(),
        nnz_hessian: 4 * h.n + 8 * h.pairs.len(),
        nnz_factor,
    })
}
