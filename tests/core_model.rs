//! System-level checks of the core model (MODEL.md): forces = −∇U, σ^xy = (1/L²) ∂U_pair/∂γ,
//! Newton's third law, translation invariance, neighbour list vs brute force, fast vs exact kernel.

mod common;

use chargran::neighbor::{brute_force_pairs, NeighborList, DEFAULT_SKIN};
use chargran::observables::{evaluate, evaluate_brute_force, polarization, Evaluation, ForceField};
use chargran::potential::{Kernel, Pair, PairPotential};
use chargran::state::State;
use common::*;

fn eval_exact(state: &State) -> Evaluation {
    let mut ff = ForceField::with(state, Kernel::Exact, DEFAULT_SKIN).unwrap();
    ff.evaluate(state).unwrap()
}

/// Central difference with one Richardson step (error O(h⁴)).
fn richardson(f: impl Fn(f64) -> f64, h: f64) -> f64 {
    let d = |h: f64| (f(h) - f(-h)) / (2.0 * h);
    (4.0 * d(h / 2.0) - d(h)) / 3.0
}

/// A jammed-like random state: N = 400 in L = 27 (overlapping disks, large forces), with a field.
fn test_state(strain: f64, seed: u64) -> State {
    let mut s = random_state(400, 27.0, strain, seed);
    s.field = [0.7, -0.3];
    s
}

/// U restricted to the terms that depend on r_i (its pairs and its field energy), summed
/// independently of the library's pair loops from the potential's energy alone.
fn local_energy(state: &State, pot: &PairPotential, i: usize) -> f64 {
    let pi = state.positions[i];
    let mut u = -state.charges[i] * (pi[0] * state.field[0] + pi[1] * state.field[1]);
    for j in 0..state.n() {
        if j == i {
            continue;
        }
        let pj = state.positions[j];
        let (dx, dy) = state.cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
        let r = (dx * dx + dy * dy).sqrt();
        let (h, c) = pot.split_terms(r, &Pair::of(&state.diameters, &state.charges, i, j));
        u += h.energy + c.energy;
    }
    u
}

#[test]
fn forces_are_minus_gradient_of_energy() {
    for &strain in &[0.0, 0.3] {
        let state = test_state(strain, 7);
        let pot = PairPotential::new(&state.params).with_kernel(Kernel::Exact);
        let ev = eval_exact(&state);
        let mut rng = Rng(99);
        for _ in 0..40 {
            let i = (rng.next_u64() % state.n() as u64) as usize;
            for a in 0..2 {
                let u = |h: f64| {
                    let mut s = state.clone();
                    s.positions[i][a] += h;
                    local_energy(&s, &pot, i)
                };
                let fd = -richardson(u, 1e-4);
                let f = ev.forces[i][a];
                assert!(rel(fd, f, f.abs() + 1.0) < 1e-8, "γ={strain} i={i} α={a}: FD {fd} vs {f}");
            }
        }
    }
}

#[test]
fn shear_stress_is_strain_derivative_of_pair_energy() {
    for &strain in &[0.0, -0.4, 1.7] {
        let state = test_state(strain, 11);
        let ev = eval_exact(&state);
        // U_pair at fixed reduced coordinates: affine map x → x + h y with the box.
        let u = |h: f64| {
            let mut s = state.clone();
            s.cell.shear_affinely(&mut s.positions, h);
            eval_exact(&s).energy_pair()
        };
        let fd = richardson(u, 1e-5) / state.cell.area();
        let sxy = ev.stress()[1];
        assert!(rel(fd, sxy, sxy.abs()) < 1e-8, "γ={strain}: FD {fd} vs σxy {sxy}");
    }
}

#[test]
fn newtons_third_law_and_translation_invariance() {
    let state = test_state(0.2, 5);
    let ev = eval_exact(&state);
    let scale: f64 = ev.forces.iter().map(|f| f[0].abs() + f[1].abs()).sum();
    let sum = ev.forces.iter().fold([0.0, 0.0], |a, f| [a[0] + f[0], a[1] + f[1]]);
    // Σ F_i = (Σ q_i) E = 0 for the neutral system.
    assert!(sum[0].abs() < 1e-13 * scale && sum[1].abs() < 1e-13 * scale, "ΣF = {sum:?}");
    let mut shifted = state.clone();
    for p in shifted.positions.iter_mut() {
        p[0] += 3.217;
        p[1] -= 1.5;
    }
    let ev2 = eval_exact(&shifted);
    let e_scale = ev.energy_elastic.abs() + ev.energy_electrostatic.abs();
    assert!(rel(ev2.energy_pair(), ev.energy_pair(), e_scale) < 1e-12);
    // Polarization shifts by (Σq) c / L² = 0.
    let (p1, p2) = (polarization(&state), polarization(&shifted));
    assert!((p1[0] - p2[0]).abs() < 1e-13 && (p1[1] - p2[1]).abs() < 1e-13);
}

#[test]
fn neighbour_list_matches_brute_force_at_large_strains() {
    for (k, &strain) in [0.0, 0.4, -0.4, 1.7, -1.7].iter().enumerate() {
        let state = test_state(strain, 100 + k as u64);
        let pot = PairPotential::new(&state.params).with_kernel(Kernel::Exact);
        let list = NeighborList::new(&state, pot.cutoff(), DEFAULT_SKIN).unwrap();
        assert_list_matches_brute_force(&state, &pot, &list);
    }
}

/// The list's pairs, and energies, forces and virial over it, against the O(N²) double loop.
fn assert_list_matches_brute_force(state: &State, pot: &PairPotential, list: &NeighborList) {
    let strain = state.cell.strain_xy;
    let mut listed: Vec<(usize, usize)> = list.pairs().collect();
    listed.sort_unstable();
    let brute = brute_force_pairs(state, list.range());
    assert_eq!(listed, brute, "γ={strain}: pair sets differ");
    let a = evaluate(state, pot, list);
    let b = evaluate_brute_force(state, pot);
    let fscale = b.forces.iter().map(|f| f[0].abs().max(f[1].abs())).fold(0.0, f64::max);
    assert!(rel(a.energy_elastic, b.energy_elastic, b.energy_elastic.abs()) < 1e-13);
    assert!(rel(a.energy_electrostatic, b.energy_electrostatic, b.energy_electrostatic.abs()) < 1e-12);
    for i in 0..state.n() {
        for c in 0..2 {
            assert!(rel(a.forces[i][c], b.forces[i][c], fscale) < 1e-13, "γ={strain} F[{i}][{c}]");
        }
    }
    let vscale = b.virial.iter().map(|v| v.abs()).fold(0.0, f64::max);
    for c in 0..3 {
        assert!(rel(a.virial[c], b.virial[c], vscale) < 1e-13, "γ={strain} virial {c}");
    }
}

/// The cell list with many cells per side: R_c = 2.5 (range 3.0 with the skin) in L = 27 gives
/// 8 × 9 tilted cells at these strains, so the sheared-frame binning decides which cells are
/// neighbours (with R_c = 12.5 every cell neighbours every other). Pairs, forces, energies and
/// the virial against the O(N²) double loop.
#[test]
fn neighbour_list_with_many_cells_matches_brute_force_under_large_shear() {
    for (k, &strain) in [1.7, -2.3, 3.2].iter().enumerate() {
        let mut state = test_state(strain, 300 + k as u64);
        state.params.rc = 2.5;
        let pot = PairPotential::new(&state.params).with_kernel(Kernel::Exact);
        let list = NeighborList::new(&state, pot.cutoff(), DEFAULT_SKIN).unwrap();
        let cells_x = state.cell.face_distance_x() / list.range();
        assert!(cells_x >= 8.0 && state.cell.length / list.range() >= 9.0, "γ={strain}: {cells_x} cells");
        assert!(brute_force_pairs(&state, list.range()).len() > 5 * state.n(), "γ={strain}: too few pairs");
        assert_list_matches_brute_force(&state, &pot, &list);
    }
}

#[test]
fn list_stays_valid_until_rebuild_criterion_fires() {
    // Move particles and shear in small increments; whenever the list says it is still valid,
    // the energy over the list equals the brute-force energy exactly in the pair set.
    let mut state = test_state(0.0, 21);
    let pot = PairPotential::new(&state.params).with_kernel(Kernel::Exact);
    let mut list = NeighborList::new(&state, pot.cutoff(), DEFAULT_SKIN).unwrap();
    let mut rng = Rng(3);
    let mut rebuilds = 0;
    for _ in 0..40 {
        let dg = 2e-3;
        state.cell.shear_affinely(&mut state.positions, dg);
        for p in state.positions.iter_mut() {
            p[0] += (rng.uniform() - 0.5) * 0.02;
            p[1] += (rng.uniform() - 0.5) * 0.02;
        }
        if list.update(&state).unwrap() {
            rebuilds += 1;
        }
        let within: Vec<(usize, usize)> = brute_force_pairs(&state, pot.cutoff());
        let listed: std::collections::HashSet<(usize, usize)> = list.pairs().collect();
        for p in within {
            assert!(listed.contains(&p), "pair {p:?} inside the cutoff is missing from a valid list");
        }
    }
    assert!(rebuilds >= 1 && rebuilds < 40, "rebuilds {rebuilds}");
}

#[test]
fn tabulated_kernel_matches_exact_on_a_packing() {
    let state = test_state(0.1, 77);
    let exact = PairPotential::new(&state.params).with_kernel(Kernel::Exact);
    let fast = PairPotential::new(&state.params).with_kernel(Kernel::Tabulated);
    let list = NeighborList::new(&state, exact.cutoff(), DEFAULT_SKIN).unwrap();
    let a = evaluate(&state, &exact, &list);
    let b = evaluate(&state, &fast, &list);
    assert_eq!(a.energy_elastic, b.energy_elastic);
    assert!(rel(b.energy_electrostatic, a.energy_electrostatic, a.energy_electrostatic.abs()) < 1e-12);
    for i in 0..state.n() {
        let fa = a.forces[i];
        let norm = (fa[0] * fa[0] + fa[1] * fa[1]).sqrt();
        for c in 0..2 {
            assert!(rel(b.forces[i][c], fa[c], norm) < 1e-12, "F[{i}][{c}] {} vs {}", b.forces[i][c], fa[c]);
        }
    }
    for c in 0..3 {
        assert!(rel(b.virial[c], a.virial[c], a.virial[c].abs()) < 1e-12);
    }
}

#[test]
fn results_are_bit_identical_for_any_thread_count() {
    let state = test_state(0.05, 8);
    let pot = PairPotential::new(&state.params);
    let list = NeighborList::new(&state, pot.cutoff(), DEFAULT_SKIN).unwrap();
    let run = |t: usize| {
        rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap().install(|| evaluate(&state, &pot, &list))
    };
    let one = run(1);
    assert_eq!(one, run(2));
    assert_eq!(one, run(5));
}

#[test]
fn box_too_small_for_the_cutoff_is_refused() {
    let state = random_state(8, 20.0, 0.0, 1);
    let err = ForceField::new(&state).unwrap_err().to_string();
    assert!(err.contains("L/2") && err.contains("13"), "{err}");
}
