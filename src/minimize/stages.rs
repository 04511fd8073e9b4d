//! [`relax`] as a driver over explicit stages (MODEL.md, "The force floor" and "Lagged
//! factorization"): chord iterations on a nearby minimum's factorization, Newton
//! (Levenberg–Marquardt-shifted where the Hessian is indefinite), FIRE 2.0 with hand-offs to
//! Newton at tightening tolerances, the check that the end is a minimum, and the push off a
//! saddle along its unstable mode. The driver's policy (which stage follows which, and with how
//! many iterations) is in [`relax`] and [`Relaxation::minimize`]; each stage is one method. It
//! records the stages it took ([`Stage`]); the report's `path` joins their names with "+".

use super::{
    accelerated_chord, fire, force_floor, mean_displacement, newton_polish, trust_region_newton, Flowed, Method,
    MinReport, NewtonOptions, RelaxOptions, Relaxed, TrustRegionOptions, Warm,
};
use crate::flat::displace;
use crate::hessian::Hessian;
use crate::observables::{Evaluation, ForceField};
use crate::observe::{Observer, Silent};
use crate::response::LinearResponse;
use crate::spectrum::Solver;
use crate::state::State;
use crate::{Error, Result};
use serde::{Serialize, Serializer};
use std::time::Instant;

/// A stage of [`relax`], named in the report's `path` as `Stage::name` says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Accelerated chord iterations on the warm start's factorization ("chord").
    Chord,
    /// Newton, Levenberg–Marquardt-shifted where the Hessian is indefinite under
    /// [`Method::Auto`] ("newton").
    Newton,
    /// FIRE 2.0 down to a hand-off tolerance ("fire").
    Fire,
    /// The flow criterion stopped the FIRE stage before it ("flows").
    Flows,
    /// A step off a saddle along its unstable mode ("saddle-push").
    SaddlePush,
    /// Trust-region Newton–CG, the Newton stage of the preconditioned route under
    /// [`Method::Auto`] ("trust-region").
    TrustRegion,
}

impl Stage {
    /// The stage's name in a relaxation's path.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Stage::Chord => "chord",
            Stage::Newton => "newton",
            Stage::Fire => "fire",
            Stage::Flows => "flows",
            Stage::SaddlePush => "saddle-push",
            Stage::TrustRegion => "trust-region",
        }
    }

    /// The path of a relaxation through `stages`, as [`MinReport::path`] holds it: their names
    /// joined by "+", e.g. "newton+fire+newton".
    pub(crate) fn path(stages: &[Stage]) -> String {
        stages.iter().map(|s| s.name()).collect::<Vec<_>>().join("+")
    }
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A stage is written as its name.
impl Serialize for Stage {
    fn serialize<S: Serializer>(&self, serializer: S) -> std::result::Result<S::Ok, S::Error> {
        serializer.serialize_str(self.name())
    }
}

/// Most accelerated chord iterations of the chord stage: with a warm start from a nearby
/// minimum (a small control step after a linear-response prediction) they converge in a few,
/// and where they do not, Newton takes over.
const CHORD_ITERATIONS: usize = 25;

/// Most iterations of each Newton attempt after a FIRE stage has reached its hand-off
/// tolerance: from there Newton needs only a few where the state is in a minimum's basin.
const HANDOFF_NEWTON_ITERATIONS: usize = 50;

/// FIRE's first hand-off tolerance to Newton where [`SPARSE_FAR_HANDOFF`] does not apply.
const HANDOFF: f64 = 1e-4;

/// Each FIRE stage after a Newton attempt that did not converge hands off at this fraction of
/// the last hand-off tolerance (down to the relaxation's own).
const HANDOFF_TIGHTENING: f64 = 1e-2;

/// Most pushes off a saddle in one relaxation.
const SADDLE_PUSHES: usize = 5;

/// The length of a push off a saddle along its unstable mode (Ψ normalized) [d].
const SADDLE_PUSH: f64 = 1e-2;

/// On the sparse route, `relax` leaves a state with max|F| above this [qÂ²/dÂ²] to FIRE
/// down to [`SPARSE_FAR_HANDOFF`] before the first Newton attempt. A factorization there costs
/// thousands of force evaluations, and far from a minimum Newton does not get there: from a
/// freshly compressed packing at N = 4000 (max|F| ≈ 18, about half a contact force at φ = 0.9)
/// Levenberg–Marquardt steps drove max|F| up to 170 and held it there for 60 iterations
/// (152 s). The dense route, and every start below this (an AQS step of Δγ = 1e-4 relaxed from
/// its affine state starts at max|F| ≈ 0.4 at N = 1000), keep Newton first.
const SPARSE_FAR_FROM_MINIMUM: f64 = 1.0;

/// FIRE's first hand-off tolerance to Newton on the sparse route after a start far from a
/// minimum ([`SPARSE_FAR_FROM_MINIMUM`]) or a failed first Newton attempt (the affine state of
/// a step past a plastic event); 1e-4 otherwise. At N = 4000 FIRE took 17.6 k iterations from
/// max|F| = 18 to 1e-2 (52 s) and Newton from 1e-2 to 1e-10 took 5 (9 s), where FIRE on to
/// 1e-4 would have cost 7.6 k iterations (22 s) more. After a failed attempt at an event the
/// same holds: at N = 10⁴ such a relaxation took 7.8 k iterations instead of 20.4 k (nearly all
/// of them FIRE's; 394 s instead of 491 s) and reached the same minimum. The preconditioned
/// route hands off there too after its first trust-region attempt has failed: from the
/// compressed packing of `prepare --n 10000` FIRE on to 1e-4 took 53 k iterations.
const SPARSE_FAR_HANDOFF: f64 = 1e-2;

/// The iteration cap of `relax`'s first Newton attempt. Far from a minimum (a packing after
/// compression, a step with no stable state) Newton crawls by Levenberg–Marquardt steps, one
/// factorization or more each, where FIRE would get there by force evaluations alone. On the
/// dense route (N < 2000 under `auto`) a factorization costs about a hundred force evaluations
/// and the cap stays 200, as it always was; on the sparse route it costs 600 (N = 2000) to
/// several thousand, and 200 such iterations took 190 s of a 289 s `prepare --n 2000`, so
/// there the cap is 20 before FIRE takes over (near a minimum Newton needs only a few).
fn first_newton_iterations(state: &State, solver: &Solver) -> usize {
    if solver.uses_sparse(state.n()) {
        20
    } else {
        200
    }
}

/// Where a minimizing stage left the relaxation.
#[derive(Debug, Clone, Copy)]
enum Reached {
    /// No minimum yet: the next stage goes on from the state.
    Not,
    /// max|F| ≤ tol, or within the force floor `floor` where the minimizer stalled above tol
    /// (MODEL.md, "The force floor").
    Minimum {
        /// The force floor where the minimum was accepted above tol.
        floor: Option<f64>,
    },
}

/// A relaxation under way: its settings, what it has spent, and the stages it took.
struct Relaxation<'a, 'w> {
    /// The force field.
    ff: &'a mut ForceField,
    /// How its Hessians are factorized and their modes taken.
    solver: &'a Solver,
    /// The settings.
    opts: &'a RelaxOptions,
    /// The nearby minimum of the chord stage and the warm start of λ_min.
    warm: Option<Warm<'w>>,
    /// Whether the factorizations are sparse (their cost sets the policy).
    sparse: bool,
    /// Whether the route is the preconditioned one (its Newton stage is trust-region
    /// Newton–CG).
    preconditioned: bool,
    /// Chord, Newton and FIRE iterations so far.
    iterations: usize,
    /// Hessian assemblies so far.
    hessians: usize,
    /// Pushes off a saddle so far.
    pushes: usize,
    /// The stages taken.
    stages: Vec<Stage>,
    /// The flat positions at the start, for the flow criterion.
    origin: Vec<f64>,
    /// Where the flow criterion stopped a FIRE stage.
    flowed: Option<Flowed>,
    /// When the relaxation started.
    start: Instant,
    /// The force field's evaluation count at the start.
    evaluations: usize,
    /// Asked for a stop between stages and at FIRE's monitor ([`relax_watched`]).
    observer: &'a dyn Observer,
    /// The reason of a stop the observer asked for inside a FIRE stage.
    interrupted: Option<String>,
}

/// Relax `state` in place: with `warm`, chord iterations on the previous factorization first
/// (the fast path after a small control step and a linear-response prediction); then Newton,
/// modified (Levenberg–Marquardt) where the Hessian is indefinite; FIRE 2.0 as the fallback;
/// finally λ_min > 0 is verified and a saddle is pushed off along its unstable mode.
/// Not converging is not an `Err`: the report says so and the state is the last iterate.
/// `solver` factorizes the Hessians of the Newton and chord stages and takes λ_min.
pub fn relax(
    state: &mut State,
    ff: &mut ForceField,
    solver: &Solver,
    opts: &RelaxOptions,
    warm: Option<Warm>,
) -> Result<Relaxed> {
    relax_watched(state, ff, solver, opts, warm, &Silent)
}

/// [`relax`], asking `observer` between its stages and at every FIRE monitor
/// (every `super::fire::MONITOR_EVERY` iterations) whether to stop: a stop it asks for ends
/// the relaxation with [`Error::Interrupted`] (its reason), `state` at the last iterate. Where
/// it never asks, the iterates are those of [`relax`], bit for bit (an interactive session's
/// Ctrl-C; the ramps ask between steps instead).
pub fn relax_watched(
    state: &mut State,
    ff: &mut ForceField,
    solver: &Solver,
    opts: &RelaxOptions,
    warm: Option<Warm>,
    observer: &dyn Observer,
) -> Result<Relaxed> {
    let mut run = Relaxation::new(state, ff, solver, opts, warm, observer);
    // The chord stage runs once, before the first minimization (not after a saddle push).
    let mut chord_first = run.warm.is_some() && opts.method != Method::Fire;
    while let Reached::Minimum { floor } = run.minimize(state, std::mem::take(&mut chord_first))? {
        run.check_stop()?;
        match run.finish(state, floor)? {
            Some(relaxed) => return Ok(relaxed),
            None if run.pushes < SADDLE_PUSHES && run.left() > 0 => run.saddle_push(state)?,
            None => break,
        }
    }
    run.unconverged(state)
}

impl<'a, 'w> Relaxation<'a, 'w> {
    /// A relaxation of `state` starting now.
    fn new(
        state: &State,
        ff: &'a mut ForceField,
        solver: &'a Solver,
        opts: &'a RelaxOptions,
        warm: Option<Warm<'w>>,
        observer: &'a dyn Observer,
    ) -> Self {
        let start = Instant::now();
        let evaluations = ff.evaluations;
        let sparse = solver.uses_sparse(state.n());
        let preconditioned = solver.uses_preconditioned(state.n());
        Relaxation {
            ff,
            solver,
            opts,
            warm,
            sparse,
            preconditioned,
            iterations: 0,
            hessians: 0,
            pushes: 0,
            stages: Vec::new(),
            origin: state.flat_positions(),
            flowed: None,
            start,
            evaluations,
            observer,
            interrupted: None,
        }
    }

    /// An error where the observer asked for a stop (inside a FIRE stage or now).
    fn check_stop(&mut self) -> Result<()> {
        match self.interrupted.take().or_else(|| self.observer.stop_requested()) {
            Some(reason) => Err(Error::Interrupted(format!(
                "{reason}; the relaxation stopped after {} iterations",
                self.iterations
            ))),
            None => Ok(()),
        }
    }

    /// Iterations still allowed: `max_iter` bounds the whole relaxation (chord, Newton and FIRE
    /// iterations together), whatever path it takes.
    fn left(&self) -> usize {
        self.opts.max_iter.saturating_sub(self.iterations)
    }

    /// The stages toward a minimum, in the order of the policy: the chord stage where
    /// `chord_first`; Newton, unless the method is FIRE or the sparse route's factorizations
    /// would crawl (see `SPARSE_FAR_FROM_MINIMUM`); FIRE with hand-offs to Newton where Newton
    /// did not converge.
    fn minimize(&mut self, state: &mut State, chord_first: bool) -> Result<Reached> {
        if chord_first {
            if let reached @ Reached::Minimum { .. } = self.chord(state)? {
                return Ok(reached);
            }
        }
        let method = self.opts.method;
        let far =
            self.sparse && method == Method::Auto && self.ff.evaluate(state)?.max_force() > SPARSE_FAR_FROM_MINIMUM;
        let newton_first = method != Method::Fire && !far && self.left() > 0;
        self.check_stop()?;
        if newton_first {
            let max_iter = first_newton_iterations(state, self.solver).min(self.left());
            match self.newton(state, max_iter)? {
                Some(reached @ Reached::Minimum { .. }) => return Ok(reached),
                Some(Reached::Not) => {}
                // A failed first attempt counts the one Hessian it assembled (a failed
                // attempt after FIRE counts none).
                None => self.hessians += 1,
            }
            if method == Method::Newton {
                return Ok(Reached::Not);
            }
        }
        // FIRE runs only where Newton did not converge, so on the sparse and preconditioned
        // routes a Newton attempt before it has failed (see `SPARSE_FAR_HANDOFF`).
        let handoff = if method == Method::Fire {
            self.opts.tol
        } else {
            let early = (self.sparse || self.preconditioned) && (far || newton_first);
            self.opts.tol.max(if early { SPARSE_FAR_HANDOFF } else { HANDOFF })
        };
        self.fire_with_handoffs(state, handoff)
    }

    /// The chord stage: accelerated chord iterations on the warm start's factorization, from a
    /// copy of `state` that replaces it where they reach a minimum.
    fn chord(&mut self, state: &mut State) -> Result<Reached> {
        self.stages.push(Stage::Chord);
        let left = self.left();
        let w = self.warm.as_ref().expect("the chord stage runs with a warm start");
        let mut trial = state.clone();
        let rep = accelerated_chord(
            &mut trial,
            self.ff,
            w.response.factor(),
            self.opts.tol,
            CHORD_ITERATIONS.min(left),
            false,
        )?;
        self.iterations += rep.iterations;
        // A chord run that stalls above tol but within the force floor (from the nearby
        // state's Hessian) is at a minimum as well as f64 positions can tell: refactorizing
        // for Newton would only stall there again.
        if !rep.at_minimum(&trial, &w.response.hessian) {
            return Ok(Reached::Not);
        }
        let floor = (!rep.converged).then(|| force_floor(&trial, &w.response.hessian));
        *state = trial;
        Ok(Reached::Minimum { floor })
    }

    /// A Newton stage of at most `max_iter` iterations (LM-shifted where indefinite under
    /// `Method::Auto`, converged at the force floor where it stalls there): where it reached,
    /// with `state` moved to its last iterate, or None where Newton failed (`state`
    /// unchanged). Non-finite numbers are an error, not a reason to try another minimizer.
    fn newton(&mut self, state: &mut State, max_iter: usize) -> Result<Option<Reached>> {
        if self.preconditioned && self.opts.method == Method::Auto {
            return self.trust_region(state, max_iter);
        }
        self.stages.push(Stage::Newton);
        let opts = NewtonOptions::to_tolerance(self.opts.tol, max_iter)
            .allowing_indefinite(self.opts.method == Method::Auto)
            .accepting_force_floor();
        let mut trial = state.clone();
        let rep = match newton_polish(&mut trial, self.ff, self.solver, &opts) {
            Ok(rep) => rep,
            Err(e @ Error::Numerical(_)) => return Err(e),
            Err(_) => return Ok(None),
        };
        *state = trial;
        self.iterations += rep.iterations;
        self.hessians += rep.iterations;
        Ok(Some(if rep.converged { Reached::Minimum { floor: rep.force_floor } } else { Reached::Not }))
    }

    /// The Newton stage of the preconditioned route: trust-region Newton–CG on the contact
    /// network, through indefinite states without any factor of H (Levenberg–Marquardt shifts
    /// there each need a Davidson check of H + μ1, and the direct sparse factor where it does not
    /// converge). Where it reached, as [`Relaxation::newton`].
    fn trust_region(&mut self, state: &mut State, max_iter: usize) -> Result<Option<Reached>> {
        self.stages.push(Stage::TrustRegion);
        let opts = TrustRegionOptions { tol: self.opts.tol, max_iter, accept_force_floor: true };
        let mut trial = state.clone();
        let rep = match trust_region_newton(&mut trial, self.ff, &opts) {
            Ok(rep) => rep,
            Err(e @ Error::Numerical(_)) => return Err(e),
            Err(_) => return Ok(None),
        };
        *state = trial;
        self.iterations += rep.iterations;
        self.hessians += rep.assemblies;
        Ok(Some(if rep.converged { Reached::Minimum { floor: rep.force_floor } } else { Reached::Not }))
    }

    /// FIRE down to the hand-off tolerance `handoff`, then Newton; where Newton does not
    /// converge, FIRE again to a tighter hand-off, until FIRE itself reaches tol.
    fn fire_with_handoffs(&mut self, state: &mut State, mut handoff: f64) -> Result<Reached> {
        while self.left() > 0 {
            let reached = self.fire(state, handoff)?;
            self.check_stop()?;
            if !reached {
                return Ok(Reached::Not);
            }
            if handoff <= self.opts.tol {
                return Ok(Reached::Minimum { floor: None });
            }
            if self.left() == 0 {
                return Ok(Reached::Not);
            }
            if let Some(reached @ Reached::Minimum { .. }) =
                self.newton(state, HANDOFF_NEWTON_ITERATIONS.min(self.left()))?
            {
                return Ok(reached);
            }
            handoff = (handoff * HANDOFF_TIGHTENING).max(self.opts.tol);
        }
        Ok(Reached::Not)
    }

    /// A FIRE stage down to `tol`, asking the flow criterion (FIRE is the only minimizer that
    /// can wander far): whether it reached `tol`.
    fn fire(&mut self, state: &mut State, tol: f64) -> Result<bool> {
        self.stages.push(Stage::Fire);
        let left = self.left();
        let (origin, flowed, criterion) = (&self.origin, &mut self.flowed, self.opts.flow_displacement);
        let (observer, interrupted) = (self.observer, &mut self.interrupted);
        let flows = |x: &[f64]| {
            if let Some(reason) = observer.stop_requested() {
                *interrupted = Some(reason);
                return true;
            }
            match criterion {
                Some(criterion) => {
                    let moved = mean_displacement(x, origin);
                    if moved > criterion {
                        *flowed = Some(Flowed { mean_displacement: moved, criterion });
                    }
                    moved > criterion
                }
                None => false,
            }
        };
        let rep = fire(state, self.ff, &self.opts.fire, tol, left, flows)?;
        self.iterations += rep.iterations;
        if !rep.converged && rep.stopped && self.interrupted.is_none() {
            self.stages.push(Stage::Flows);
        }
        Ok(rep.converged)
    }

    /// The end of a minimization at `state` (`floor` as in [`Reached::Minimum`]): a minimum,
    /// not a saddle, has λ_min > 0 on the translation complement. The relaxation's result where
    /// the Hessian factorizes there (converged or not by λ_min and max|F|), None where it does
    /// not (a saddle, or next to one).
    fn finish(&mut self, state: &State, floor: Option<f64>) -> Result<Option<Relaxed>> {
        self.hessians += 1;
        let lr = match LinearResponse::new(state, self.ff, self.solver) {
            Ok(lr) => lr,
            Err(e @ Error::Numerical(_)) => return Err(e),
            Err(_) => return Ok(None),
        };
        let (lambda_min, psi) = lr.softest_mode(self.warm.as_ref().and_then(|w| w.psi_min))?;
        let ev = self.ff.evaluate(state)?;
        let tol = self.opts.tol;
        let within = ev.max_force() <= tol || floor.is_some_and(|f| ev.max_force() <= f);
        let floor = floor.filter(|_| ev.max_force() > tol);
        let report = self.report(&ev, lambda_min > 0.0 && within, lambda_min, None, floor);
        Ok(Some(Relaxed { report, response: Some(lr), psi_min: Some(psi) }))
    }

    /// At (or next to) a saddle: step along the unstable mode, the way that lowers U.
    fn saddle_push(&mut self, state: &mut State) -> Result<()> {
        self.pushes += 1;
        self.stages.push(Stage::SaddlePush);
        let h = Hessian::assemble(state, &self.ff.potential, &self.ff.list);
        let modes = self.solver.restricted_modes(&h, 1, &self.ff.list)?;
        let psi = &modes.vectors[0];
        let mut best: Option<(State, f64)> = None;
        for sign in [1.0, -1.0] {
            let mut s = state.clone();
            displace(&mut s, psi, sign * SADDLE_PUSH);
            let e = self.ff.evaluate(&s)?.energy_total();
            if best.as_ref().is_none_or(|b| e < b.1) {
                best = Some((s, e));
            }
        }
        *state = best.expect("two candidates").0;
        Ok(())
    }

    /// The result where no minimum was reached: the last iterate's report.
    fn unconverged(self, state: &State) -> Result<Relaxed> {
        let ev = self.ff.evaluate(state)?;
        let report = self.report(&ev, false, f64::NAN, self.flowed, None);
        Ok(Relaxed { report, response: None, psi_min: None })
    }

    /// The report at the final evaluation `ev`.
    fn report(
        &self,
        ev: &Evaluation,
        converged: bool,
        lambda_min: f64,
        flowed: Option<Flowed>,
        force_floor: Option<f64>,
    ) -> MinReport {
        MinReport {
            converged,
            iterations: self.iterations,
            force_evaluations: self.ff.evaluations - self.evaluations,
            hessian_evaluations: self.hessians,
            max_force: ev.max_force(),
            energy: ev.energy_total(),
            lambda_min,
            path: Stage::path(&self.stages),
            stages: self.stages.clone(),
            wall_time_s: self.start.elapsed().as_secs_f64(),
            flowed,
            force_floor,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The report's `path` and a serialized stage are the names the relaxation reports have
    /// always carried.
    #[test]
    fn stages_are_written_as_their_names() {
        let all = [Stage::Chord, Stage::Newton, Stage::Fire, Stage::Flows, Stage::SaddlePush, Stage::TrustRegion];
        let names: Vec<String> = all.iter().map(|s| serde_json::to_string(s).unwrap()).collect();
        assert_eq!(names, ["\"chord\"", "\"newton\"", "\"fire\"", "\"flows\"", "\"saddle-push\"", "\"trust-region\""]);
        assert_eq!(Stage::path(&[Stage::Newton, Stage::Fire, Stage::Newton]), "newton+fire+newton");
        assert_eq!(Stage::path(&[Stage::Fire, Stage::Flows]), "fire+flows");
        assert_eq!(Stage::path(&[]), "");
        assert_eq!(Stage::SaddlePush.to_string(), "saddle-push");
    }
}
