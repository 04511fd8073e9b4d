//! Observables of MODEL.md: energies, forces, virial stress, pressure, polarization.
//!
//! Sign conventions: d = r_j − r_i (minimum image); Φ'(r) d/r is ∂Φ/∂r_j, so the pair force on
//! j is −Φ' d/r and on i is +Φ' d/r. Stress is the pair virial with tension positive,
//! σ^{αβ} = (1/L²) Σ_{i<j} Φ'(r) d^α d^β / r, which equals (1/L²) ∂U_pair/∂γ for αβ = xy.

use crate::neighbor::{NeighborList, DEFAULT_SKIN};
use crate::potential::{Hertz, Kernel, PairPotential};
use crate::state::State;
use crate::Result;
use rayon::prelude::*;

/// Energies, forces and virial of one state.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// U_elas = Σ_{i<j} Φ_elas [energy].
    pub energy_elastic: f64,
    /// U_elec = Σ_{i<j} Φ_elec [energy].
    pub energy_electrostatic: f64,
    /// U_field = −Σ_i q_i r_i · E over tracked positions [energy].
    pub energy_field: f64,
    /// Total forces F_i = −∂U/∂r_i, field included [energy/length].
    pub forces: Vec<[f64; 2]>,
    /// Pair virial W^{αβ} = Σ_{i<j} Φ'(r) d^α d^β / r as [xx, xy, yy] [energy].
    pub virial: [f64; 3],
    /// Box area L² used for the stress [length²].
    pub area: f64,
}

impl Evaluation {
    /// U = U_elas + U_elec + U_field.
    pub fn energy_total(&self) -> f64 {
        self.energy_elastic + self.energy_electrostatic + self.energy_field
    }
    /// U_pair = U_elas + U_elec (what the paper's figures plot as "U").
    pub fn energy_pair(&self) -> f64 {
        self.energy_elastic + self.energy_electrostatic
    }
    /// Stress [σ^xx, σ^xy, σ^yy] = W/L², tension positive [energy/length²].
    pub fn stress(&self) -> [f64; 3] {
        [self.virial[0] / self.area, self.virial[1] / self.area, self.virial[2] / self.area]
    }
    /// Pressure p = −(σ^xx + σ^yy)/2, positive for a compressed packing.
    pub fn pressure(&self) -> f64 {
        let s = self.stress();
        -0.5 * (s[0] + s[2])
    }
    /// max_i |F_i| (Euclidean norm per particle).
    pub fn max_force(&self) -> f64 {
        self.forces.iter().map(|f| (f[0] * f[0] + f[1] * f[1]).sqrt()).fold(0.0, f64::max)
    }
}

/// Polarization P^α = (1/L²) Σ_i q_i r_i^α over tracked positions [q/length].
pub fn polarization(state: &State) -> [f64; 2] {
    let mut p = [0.0; 2];
    for (r, q) in state.positions.iter().zip(&state.charges) {
        p[0] += q * r[0];
        p[1] += q * r[1];
    }
    [p[0] / state.cell.area(), p[1] / state.cell.area()]
}

/// U_field = −Σ_i q_i r_i · E.
pub fn field_energy(state: &State) -> f64 {
    -state
        .positions
        .iter()
        .zip(&state.charges)
        .map(|(r, q)| q * (r[0] * state.field[0] + r[1] * state.field[1]))
        .sum::<f64>()
}

/// Accumulators of one block of pairs.
#[derive(Clone)]
struct Partial {
    elastic: f64,
    electrostatic: f64,
    virial: [f64; 3],
    forces: Vec<f64>,
}

impl Partial {
    fn new(n: usize) -> Self {
        Self { elastic: 0.0, electrostatic: 0.0, virial: [0.0; 3], forces: vec![0.0; 2 * n] }
    }

    /// Add the pair (i, j) at minimum-image separation d = (dx, dy), if within range.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn add_pair(&mut self, pot: &PairPotential, i: usize, j: usize, dx: f64, dy: f64, di: f64, dj: f64, qq: f64) {
        let r2 = dx * dx + dy * dy;
        let rc = pot.coulomb.rc;
        let contact = Hertz::contact(di, dj);
        if r2 >= rc * rc && r2 >= contact * contact {
            return;
        }
        let r = r2.sqrt();
        let (ue, ud1) = match pot.kernel {
            Kernel::Tabulated => pot.table.unit_energy_d1(r),
            Kernel::Exact => {
                let t = pot.coulomb.unit_terms(r);
                (t.energy, t.d1)
            }
        };
        let mut d1 = qq * ud1;
        self.electrostatic += qq * ue;
        if r < contact {
            let h = Hertz::terms_at_overlap(pot.hertz.kn * Hertz::sqrt_reff(di, dj), contact - r);
            self.elastic += h.energy;
            d1 += h.d1;
        }
        let s = d1 / r;
        let (fx, fy) = (s * dx, s * dy);
        self.forces[2 * i] += fx;
        self.forces[2 * i + 1] += fy;
        self.forces[2 * j] -= fx;
        self.forces[2 * j + 1] -= fy;
        self.virial[0] += fx * dx;
        self.virial[1] += fx * dy;
        self.virial[2] += fy * dy;
    }

    /// Sum partials in their fixed order and add the field.
    fn finish(parts: Vec<Partial>, state: &State) -> Evaluation {
        let n = state.n();
        let mut forces = vec![[0.0; 2]; n];
        let (mut el, mut co, mut vir) = (0.0, 0.0, [0.0; 3]);
        for p in &parts {
            el += p.elastic;
            co += p.electrostatic;
            for k in 0..3 {
                vir[k] += p.virial[k];
            }
            for i in 0..n {
                forces[i][0] += p.forces[2 * i];
                forces[i][1] += p.forces[2 * i + 1];
            }
        }
        for i in 0..n {
            forces[i][0] += state.charges[i] * state.field[0];
            forces[i][1] += state.charges[i] * state.field[1];
        }
        Evaluation {
            energy_elastic: el,
            energy_electrostatic: co,
            energy_field: field_energy(state),
            forces,
            virial: vir,
            area: state.cell.area(),
        }
    }
}

/// Energies, forces and stress over the neighbour list (which must be valid for `state`),
/// in parallel over the list's fixed blocks; bit-identical for any thread count.
pub fn evaluate(state: &State, pot: &PairPotential, list: &NeighborList) -> Evaluation {
    let n = state.n();
    let cell = state.cell;
    let parts: Vec<Partial> = list
        .blocks
        .par_iter()
        .map(|&(begin, end)| {
            let mut part = Partial::new(n);
            for i in begin..end {
                let pi = state.positions[i];
                let (di, qi) = (state.diameters[i], state.charges[i]);
                for &j in list.row(i) {
                    let j = j as usize;
                    let pj = state.positions[j];
                    let (dx, dy) = cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
                    part.add_pair(pot, i, j, dx, dy, di, state.diameters[j], qi * state.charges[j]);
                }
            }
            part
        })
        .collect();
    Partial::finish(parts, state)
}

/// The same observables by the O(N²) double loop over all pairs (the reference).
pub fn evaluate_brute_force(state: &State, pot: &PairPotential) -> Evaluation {
    let n = state.n();
    let mut part = Partial::new(n);
    for i in 0..n {
        let pi = state.positions[i];
        for j in i + 1..n {
            let pj = state.positions[j];
            let (dx, dy) = state.cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
            part.add_pair(pot, i, j, dx, dy, state.diameters[i], state.diameters[j], state.charges[i] * state.charges[j]);
        }
    }
    Partial::finish(vec![part], state)
}

/// The potential and its neighbour list: what a minimizer or protocol evaluates a state with.
#[derive(Debug, Clone)]
pub struct ForceField {
    /// The pair potential.
    pub potential: PairPotential,
    /// The Verlet list, kept valid by [`ForceField::evaluate`].
    pub list: NeighborList,
    /// Number of evaluations done.
    pub evaluations: usize,
}

impl ForceField {
    /// A force field for `state` with the default kernel and skin.
    pub fn new(state: &State) -> Result<Self> {
        Self::with(state, Kernel::default(), DEFAULT_SKIN)
    }

    /// A force field with a chosen kernel and skin.
    pub fn with(state: &State, kernel: Kernel, skin: f64) -> Result<Self> {
        let potential = PairPotential::new(&state.params).with_kernel(kernel);
        let list = NeighborList::new(state, potential.cutoff(), skin)?;
        Ok(Self { potential, list, evaluations: 0 })
    }

    /// Evaluate `state`, rebuilding the list first if the state moved too far.
    pub fn evaluate(&mut self, state: &State) -> Result<Evaluation> {
        self.list.update(state)?;
        self.evaluations += 1;
        Ok(evaluate(state, &self.potential, &self.list))
    }
}
