//! The preparation protocol (MODEL.md "prepare"; paper Sect. "The model system"): random
//! non-overlapping placement at L_in, molecular dynamics with global damping to rest, then
//! quasi-static compression to φ by small isotropic rescalings each followed by minimization,
//! and a final relaxation to max|F| ≤ 1e-10 with λ_min > 0.
//!
//! Damped MD: m r̈ = F − κ ṙ with m = 1, integrated by velocity Verlet with the damping treated
//! implicitly in the second half-kick, v(t+dt) = (v(t+dt/2) + dt/2 F(t+dt)) / (1 + κ dt/2), which is
//! stable for any κ dt. Defaults κ = 1 (velocities relax in one time unit) and dt = 0.01: the
//! placement has no overlaps, so the only stiff forces come from contacts formed during the
//! run, whose Hertz stiffness 1.5 K_n sqrt(R_eff) δ^{1/2} at the shallow overlaps δ ≲ 10⁻³ of a
//! dilute gas is ≲ 10³, i.e. ω dt ≲ 0.3 < 2 (the Verlet limit). The MD stops when the kinetic
//! energy per particle falls below 10⁻⁸ q²/d or after t_md time units.
//!
//! Compression: φ rises by dφ = 0.01 per step (box and tracked positions rescaled about the
//! origin), each step followed by FIRE 2.0 to max|F| ≤ 10⁻³ or 1000 iterations, whichever
//! comes first; at φ = 0.9 the auto minimizer (Newton, FIRE fallback) relaxes to
//! max|F| ≤ 10⁻¹⁰ and verifies λ_min > 0.

use crate::geometry::LeesEdwardsBox;
use crate::minimize::{fire, relax, FireParams, MinReport, RelaxOptions};
use crate::neighbor::CellGrid;
use crate::observables::ForceField;
use crate::sparse::LinearAlgebra;
use crate::spectrum::Solver;
use crate::state::{PotentialParams, State, LARGE_DIAMETER, SMALL_DIAMETER};
use crate::{Error, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Instant;

/// Settings of `prepare` (all defaults are the paper's or documented above).
#[derive(Debug, Clone, Serialize)]
pub struct PrepareOptions {
    /// Number of particles (multiple of 4).
    pub n: usize,
    /// Target packing fraction φ.
    pub phi: f64,
    /// Initial box side L_in \[d\] ([`default_l_in`] of N unless given).
    pub l_in: f64,
    /// Seed of the placement.
    pub seed: u64,
    /// Potential parameters.
    pub params: PotentialParams,
    /// MD damping κ [1/time].
    pub kappa: f64,
    /// MD time step \[time\].
    pub dt: f64,
    /// Longest MD run \[time\].
    pub md_time: f64,
    /// Packing-fraction increment of one compression step.
    pub dphi: f64,
    /// Force tolerance of the FIRE minimization after each compression step.
    pub compression_tol: f64,
    /// Iteration budget of the FIRE minimization after each compression step.
    pub compression_max_iter: usize,
    /// Final force tolerance.
    pub tol: f64,
    /// The linear algebra of the final relaxation (its Newton stages): on the preconditioned
    /// route trust-region Newton–CG, with no factor of H. The compression steps are FIRE's on
    /// every route: trust-region steps below jamming stay on a radius of ~10⁻² d (the contact
    /// network needs a shift of 10–100 to be positive definite there, and the model holds only
    /// until the next contact forms), and at N = 4000 they took 215 s for the compression where
    /// FIRE takes 79 s, none of their steps reaching 10⁻³ in 100 iterations.
    pub linear_algebra: LinearAlgebra,
}

impl Default for PrepareOptions {
    fn default() -> Self {
        Self {
            n: 1000,
            phi: 0.9,
            l_in: default_l_in(1000),
            seed: 1,
            params: PotentialParams::default(),
            kappa: 1.0,
            dt: 0.01,
            md_time: 50.0,
            dphi: 0.01,
            compression_tol: 1e-3,
            compression_max_iter: 1000,
            tol: 1e-10,
            linear_algebra: LinearAlgebra::Auto,
        }
    }
}

/// Summary of a prepared packing.
#[derive(Debug, Clone, Serialize)]
pub struct PrepareSummary {
    /// N.
    pub n: usize,
    /// Final L \[d\].
    pub box_length: f64,
    /// Final φ.
    pub phi: f64,
    /// Pressure [q²/d³].
    pub pressure: f64,
    /// max_i |F_i|.
    pub max_force: f64,
    /// λ_min.
    pub lambda_min: f64,
    /// Particles with fewer than 3 Hertz contacts (held only electrostatically).
    pub rattlers: usize,
    /// Mean number of Hertz contacts per particle.
    pub mean_contacts: f64,
    /// MD steps run.
    pub md_steps: usize,
    /// Compression steps.
    pub compression_steps: usize,
    /// FIRE iterations of the compression, all steps together.
    pub compression_iterations: usize,
    /// Compression steps whose FIRE run reached its iteration budget before the tolerance.
    pub compression_steps_at_budget: usize,
    /// Seed.
    pub seed: u64,
    /// Wall time \[s\].
    pub wall_time_s: f64,
    /// Wall time of each stage \[s\]: placement, damped MD, compression, final relaxation.
    pub stage_times_s: StageTimes,
    /// The final relaxation's report.
    pub final_relaxation: MinReport,
}

/// Wall time of each stage of `prepare` \[s\].
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct StageTimes {
    /// Random sequential addition.
    pub placement: f64,
    /// Damped molecular dynamics.
    pub damped_md: f64,
    /// Quasi-static compression.
    pub compression: f64,
    /// Final relaxation, its λ_min check included.
    pub final_relaxation: f64,
}

/// The default initial box side for N particles: L_in = 50 √(N/1000), the paper's L_in = 50 at
/// N = 1000 scaled so that the initial packing fraction (≈ 0.465, below random sequential
/// addition's jamming near 0.55) is the same at every N.
pub fn default_l_in(n: usize) -> f64 {
    50.0 * (n as f64 / 1000.0).sqrt()
}

/// Most compression steps `prepare` takes (φ from L_in to the target in steps of --dphi).
pub(crate) const MAX_COMPRESSION_STEPS: usize = 10_000;

/// The largest N prepared (and the largest a study or `bench scaling` asks for): preparing
/// N = 10⁴ takes 24 min on 2 cores, so 10⁶ is far beyond any run, while 10⁹ would only abort
/// allocating its arrays.
pub(crate) const MAX_PARTICLES: usize = 1_000_000;

/// Check the options, with messages naming the option.
pub fn validate(opts: &PrepareOptions) -> Result<()> {
    State::check_count(opts.n).map_err(|m| Error::InvalidArgument(format!("--n {}: {m}", opts.n)))?;
    if opts.n > MAX_PARTICLES {
        return Err(Error::InvalidArgument(format!("--n {}: at most N = {MAX_PARTICLES} particles", opts.n)));
    }
    if !(opts.phi > 0.0 && opts.phi < 1.0) {
        return Err(Error::InvalidArgument(format!("--phi {}: the packing fraction must lie in (0, 1)", opts.phi)));
    }
    if !(opts.l_in > 0.0 && opts.l_in.is_finite()) {
        return Err(Error::InvalidArgument(format!("--l-in {} must be positive", opts.l_in)));
    }
    opts.params.validate().map_err(|e| Error::InvalidArgument(format!("--kn/--alpha/--rc: {e}")))?;
    let area = disk_area(opts.n);
    let phi_in = area / (opts.l_in * opts.l_in);
    // Random sequential addition of disks jams near φ ≈ 0.55; refuse well before.
    if phi_in > 0.5 {
        return Err(Error::InvalidArgument(format!(
            "--l-in {}: the initial packing fraction would be {phi_in:.3}, too dense for random non-overlapping \
             placement (≤ 0.5); use L_in ≥ {:.2}",
            opts.l_in,
            (area / 0.5).sqrt()
        )));
    }
    if phi_in > opts.phi {
        return Err(Error::InvalidArgument(format!(
            "--l-in {}: the initial packing fraction {phi_in:.3} is above the target --phi {}",
            opts.l_in, opts.phi
        )));
    }
    let l_final = (area / opts.phi).sqrt();
    let range = crate::potential::PairPotential::cutoff_of(&opts.params) + crate::neighbor::DEFAULT_SKIN;
    if range >= 0.5 * l_final {
        return Err(Error::InvalidArgument(format!(
            "--n {} at --phi {} gives L = {l_final:.3}, too small for the cutoff: rc + skin = {range} must be below L/2",
            opts.n, opts.phi
        )));
    }
    for (name, v) in [("--dphi", opts.dphi), ("--dt", opts.dt), ("--tol", opts.tol)] {
        if !(v > 0.0 && v.is_finite()) {
            return Err(Error::InvalidArgument(format!("{name} {v} must be a positive number")));
        }
    }
    // Bounded work: each compression step is a minimization.
    let steps = (opts.phi - phi_in) / opts.dphi;
    if steps > MAX_COMPRESSION_STEPS as f64 {
        return Err(Error::InvalidArgument(format!(
            "--dphi {}: compressing from φ = {phi_in:.3} to {} would take {steps:.3e} steps, more than {MAX_COMPRESSION_STEPS}",
            opts.dphi, opts.phi
        )));
    }
    let flag = |key: &str| match key {
        "kn" => "--kn",
        "alpha" => "--alpha",
        _ => "--rc",
    };
    opts.params.check_range().map_err(|m| {
        let key = ["kn", "alpha", "rc"].into_iter().find(|k| m.contains(&format!("'{k}'"))).unwrap_or("rc");
        Error::InvalidArgument(format!("{}: {m}", flag(key)))
    })?;
    Ok(())
}

fn disk_area(n: usize) -> f64 {
    let h = (n / 2) as f64;
    std::f64::consts::PI / 4.0 * h * (SMALL_DIAMETER * SMALL_DIAMETER + LARGE_DIAMETER * LARGE_DIAMETER)
}

/// Random sequential addition without overlap at side `l` (large disks first), seeded.
pub(crate) fn random_placement(n: usize, l: f64, seed: u64, params: PotentialParams) -> Result<State> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cell = LeesEdwardsBox::new(l, 0.0);
    // Overlaps are searched among the disks already placed in the adjacent cells of a grid
    // whose cells are at least one large diameter (the longest contact distance) wide.
    let grid = CellGrid::new(&cell, LARGE_DIAMETER, n);
    let mut placed_in: Vec<Vec<usize>> = vec![Vec::new(); grid.len()];
    let diameters: Vec<f64> = (0..n).map(|i| if i < n / 2 { SMALL_DIAMETER } else { LARGE_DIAMETER }).collect();
    // Within each size class, alternate + and −: exactly neutral per class.
    let charges: Vec<f64> = (0..n).map(|i| if i % 2 == 0 { 1.0 } else { -1.0 }).collect();
    let mut positions = vec![[0.0; 2]; n];
    let order: Vec<usize> = (n / 2..n).chain(0..n / 2).collect();
    for &i in &order {
        let mut placed = false;
        for _ in 0..200_000 {
            let p = [rng.gen::<f64>() * l, rng.gen::<f64>() * l];
            let home = grid.cell_of(p);
            let overlaps = grid.adjacent(home).iter().flat_map(|&c| &placed_in[c]).any(|&j| {
                let q = positions[j];
                let (dx, dy) = cell.minimum_image(q[0] - p[0], q[1] - p[1]);
                let contact = 0.5 * (diameters[i] + diameters[j]);
                dx * dx + dy * dy < contact * contact
            });
            if !overlaps {
                positions[i] = p;
                placed_in[home].push(i);
                placed = true;
                break;
            }
        }
        if !placed {
            return Err(Error::InvalidArgument(format!(
                "could not place particle {i} without overlap in L_in = {l}: use a larger --l-in"
            )));
        }
    }
    Ok(State { positions, diameters, charges, cell, field: [0.0, 0.0], params })
}

/// Damped-MD steps between two progress reports of [`damped_md`].
const MD_PROGRESS_EVERY: usize = 500;

/// Damped molecular dynamics until the kinetic energy per particle is below `ke_stop` or
/// `t_max` elapses, reporting the share of the step cap done to `progress` every
/// [`MD_PROGRESS_EVERY`] steps (an error from it ends the stage); returns the number of steps.
pub(crate) fn damped_md(
    state: &mut State,
    ff: &mut ForceField,
    kappa: f64,
    dt: f64,
    t_max: f64,
    ke_stop: f64,
    progress: &mut dyn FnMut(f64) -> Result<()>,
) -> Result<usize> {
    let n = state.n();
    let mut v = vec![[0.0f64; 2]; n];
    let mut f = ff.evaluate(state)?.forces;
    let steps = (t_max / dt).ceil() as usize;
    for step in 1..=steps {
        // The stage can last a minute at N = 1000: a report (and a chance to stop) as it goes;
        // the share of the step cap `t_max / dt` is an upper bound (it may stop earlier).
        if step % MD_PROGRESS_EVERY == 0 {
            progress(step as f64 / steps as f64)?;
        }
        for i in 0..n {
            for a in 0..2 {
                v[i][a] += 0.5 * dt * (f[i][a] - kappa * v[i][a]);
                state.positions[i][a] += dt * v[i][a];
            }
        }
        f = ff.evaluate(state)?.forces;
        let mut ke = 0.0;
        for i in 0..n {
            for a in 0..2 {
                v[i][a] = (v[i][a] + 0.5 * dt * f[i][a]) / (1.0 + 0.5 * kappa * dt);
                ke += 0.5 * v[i][a] * v[i][a];
            }
        }
        if step > 10 && ke / (n as f64) < ke_stop {
            return Ok(step);
        }
    }
    Ok(steps)
}

/// Count Hertz contacts per particle.
pub(crate) fn contact_numbers(state: &State, ff: &ForceField) -> Vec<usize> {
    let mut z = vec![0usize; state.n()];
    for (i, j) in ff.list.pairs() {
        let (a, b) = (state.positions[i], state.positions[j]);
        let (dx, dy) = state.cell.minimum_image(b[0] - a[0], b[1] - a[1]);
        let contact = 0.5 * (state.diameters[i] + state.diameters[j]);
        if dx * dx + dy * dy < contact * contact {
            z[i] += 1;
            z[j] += 1;
        }
    }
    z
}

/// Run the protocol; `progress(stage, fraction)` is called as it goes.
pub fn prepare(opts: &PrepareOptions, progress: impl FnMut(&str, f64)) -> Result<(State, PrepareSummary)> {
    prepare_until(opts, progress, || None)
}

/// [`prepare`], asking `stop_requested` at each progress report (after each compression step
/// among them): `Some(reason)` ends it there with [`Error::Interrupted`]. Nothing is written
/// before the packing is complete, so a stopped preparation loses only its computing time.
pub fn prepare_until(
    opts: &PrepareOptions,
    mut progress: impl FnMut(&str, f64),
    stop_requested: impl Fn() -> Option<String>,
) -> Result<(State, PrepareSummary)> {
    let mut progress = |stage: &str, fraction: f64| -> Result<()> {
        progress(stage, fraction);
        match stop_requested() {
            Some(reason) => Err(Error::Interrupted(format!("{reason}; prepare stopped during its {stage}"))),
            None => Ok(()),
        }
    };
    validate(opts)?;
    let start = Instant::now();
    let mut times = StageTimes::default();
    let mut lap = Instant::now();
    let mut split = |slot: &mut f64| {
        *slot = lap.elapsed().as_secs_f64();
        lap = Instant::now();
    };
    progress("placement", 0.0)?;
    let mut state = random_placement(opts.n, opts.l_in, opts.seed, opts.params)?;
    let mut ff = ForceField::new(&state)?;
    split(&mut times.placement);
    progress("damped MD", 0.0)?;
    let md_steps =
        damped_md(&mut state, &mut ff, opts.kappa, opts.dt, opts.md_time, 1e-8, &mut |f| progress("damped MD", f))?;
    split(&mut times.damped_md);
    let (n_steps, compression_iterations, compression_steps_at_budget) = compress(&mut state, opts, &mut progress)?;
    // Positions into [0, L)² at γ = 0 (wrapping is a lattice translation: it changes no pair term).
    wrap_into_box(&mut state);
    ff = ForceField::new(&state)?;
    split(&mut times.compression);
    progress("final relaxation", 0.0)?;
    let solver = Solver::new(opts.linear_algebra);
    let relaxed = relax(&mut state, &mut ff, &solver, &RelaxOptions { tol: opts.tol, ..Default::default() }, None)?;
    relaxed.report.ensure_converged()?;
    wrap_into_box(&mut state);
    split(&mut times.final_relaxation);
    let ev = ff.evaluate(&state)?;
    let z = contact_numbers(&state, &ff);
    let summary = PrepareSummary {
        n: state.n(),
        box_length: state.cell.length,
        phi: state.packing_fraction(),
        pressure: ev.pressure(),
        max_force: ev.max_force(),
        lambda_min: relaxed.report.lambda_min,
        rattlers: z.iter().filter(|&&c| c < 3).count(),
        mean_contacts: z.iter().sum::<usize>() as f64 / z.len() as f64,
        md_steps,
        compression_steps: n_steps,
        compression_iterations,
        compression_steps_at_budget,
        seed: opts.seed,
        wall_time_s: start.elapsed().as_secs_f64(),
        stage_times_s: times,
        final_relaxation: relaxed.report,
    };
    Ok((state, summary))
}

/// The quasi-static compression from the MD state to φ = `opts.phi`: φ_k increases by dφ, box
/// and tracked positions rescaled isotropically about the origin, then relaxed by FIRE with a
/// fixed budget; at the end the box is set to the exact target. Returns the number of steps,
/// their FIRE iterations, and how many ended at the budget.
fn compress(
    state: &mut State,
    opts: &PrepareOptions,
    progress: &mut impl FnMut(&str, f64) -> Result<()>,
) -> Result<(usize, usize, usize)> {
    // Quasi-static compression: φ_k increases by dφ, box and tracked positions rescaled
    // isotropically about the origin, then minimized.
    let area = state.disk_area();
    let phi0 = state.packing_fraction();
    let n_steps = ((opts.phi - phi0) / opts.dphi).ceil().max(1.0) as usize;
    let mut compression_iterations = 0;
    let mut compression_steps_at_budget = 0;
    for k in 1..=n_steps {
        let phi = if k == n_steps { opts.phi } else { phi0 + k as f64 * opts.dphi };
        rescale_box(state, (area / phi).sqrt());
        let mut ff = ForceField::new(state)?;
        // Below jamming the packing is floppy (λ_min ~ 10⁻³, held only by the screened Coulomb
        // forces) and a full minimization per step costs minutes; FIRE with a fixed budget
        // removes the overlaps the rescaling created and keeps the compression free of inertia.
        // These intermediate states need not be minima (no λ_min is computed: at N = 10⁴ that
        // check would cost a sparse factorization per step); the jammed end state is relaxed
        // fully and checked.
        let rep =
            fire(state, &mut ff, &FireParams::default(), opts.compression_tol, opts.compression_max_iter, |_| false)?;
        compression_iterations += rep.iterations;
        compression_steps_at_budget += usize::from(!rep.converged);
        progress("compression", k as f64 / n_steps as f64)?;
    }
    // Exact target box (no accumulated rounding of the scale factors).
    rescale_box(state, (area / opts.phi).sqrt());
    Ok((n_steps, compression_iterations, compression_steps_at_budget))
}

/// Set the box length to `l_new`, the positions scaled by the same factor about the origin.
fn rescale_box(state: &mut State, l_new: f64) {
    let s = l_new / state.cell.length;
    for p in state.positions.iter_mut() {
        p[0] *= s;
        p[1] *= s;
    }
    state.cell.length = l_new;
}

/// Map every position into [0, L)² (valid at γ = 0 only, where the lattice is square).
fn wrap_into_box(state: &mut State) {
    debug_assert_eq!(state.cell.strain_xy, 0.0);
    let l = state.cell.length;
    for p in state.positions.iter_mut() {
        for c in p.iter_mut() {
            *c -= (*c / l).floor() * l;
            if *c >= l {
                *c -= l;
            }
        }
    }
}
