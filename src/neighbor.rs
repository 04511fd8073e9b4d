//! Neighbour lists: a cell list in the sheared (reduced) frame builds a Verlet list with a skin.
//!
//! Cells are laid out in reduced coordinates (s, t) of the Lees–Edwards lattice with the least
//! tilt γ' = γ − round(γ), so they are parallelograms whose face distances are
//! L/(n_x sqrt(1 + γ'²)) and L/n_y; both are kept ≥ cutoff + skin, so every pair within range
//! sits in the same or an adjacent cell. With few cells per side (the paper's R_c = 12.5 in
//! L = 35.9 gives 2 × 2) the adjacent cells are de-duplicated so no pair is visited twice.
//!
//! The list is rebuilt when the displacements since the last build could bring an unlisted pair
//! inside the cutoff: with δ_i the non-affine displacement of particle i since the build and
//! Δγ the strain change, a separation changes by at most 2 max|δ| + |Δγ| (cutoff + skin), and
//! the list stays valid while that is ≤ skin (derivation in `needs_rebuild`).

use crate::geometry::LeesEdwardsBox;
use crate::state::State;
use crate::Result;

/// Default Verlet skin \[d\]: pairs within cutoff + skin are listed.
pub const DEFAULT_SKIN: f64 = 0.5;

/// Number of row blocks the pair loops are split into. Fixed (not the thread count), and the
/// block boundaries depend on N alone (not on the list), so sums are taken in the same order
/// whatever the number of threads and whenever the list was last rebuilt: results are
/// bit-identical for 1, 2 or 16 threads, and a resumed run repeats an uninterrupted one exactly.
pub(crate) const N_BLOCKS: usize = 16;

/// The one cell grid of the code (neighbour lists, the coincidence check of input files, the
/// random placement of `prepare`): cells in the reduced coordinates of the least-tilted lattice
/// (module documentation), at least `width` wide in the face-distance sense, so that every pair
/// closer than `width` sits in the same or an adjacent cell. At most 2⌈√N⌉ cells per side: more
/// would only hold empty cells (a huge box with few particles).
#[derive(Debug, Clone)]
pub(crate) struct CellGrid {
    binning: LeesEdwardsBox,
    nx: usize,
    ny: usize,
    /// The cells adjacent to each cell (itself included), ascending and de-duplicated: with
    /// fewer than 3 cells per side a neighbour is listed once.
    adjacency: Vec<Vec<usize>>,
}

impl CellGrid {
    /// The layout for `n` particles in `cell` with cells at least `width` wide.
    pub(crate) fn new(cell: &LeesEdwardsBox, width: f64, n: usize) -> Self {
        let binning = LeesEdwardsBox::new(cell.length, cell.binning_strain());
        let most = (2.0 * (n as f64).sqrt().ceil()).max(1.0);
        let per_side = |extent: f64| -> usize { (extent / width).floor().min(most).max(1.0) as usize };
        let (nx, ny) = (per_side(binning.face_distance_x()), per_side(cell.length));
        let adjacency = (0..nx * ny)
            .map(|c| {
                let (cx, cy) = ((c % nx) as i64, (c / nx) as i64);
                let mut v = Vec::with_capacity(9);
                for oy in -1..=1i64 {
                    for ox in -1..=1i64 {
                        let x = (cx + ox).rem_euclid(nx as i64) as usize;
                        let y = (cy + oy).rem_euclid(ny as i64) as usize;
                        v.push(y * nx + x);
                    }
                }
                v.sort_unstable();
                v.dedup();
                v
            })
            .collect();
        Self { binning, nx, ny, adjacency }
    }

    /// Number of cells.
    pub(crate) fn len(&self) -> usize {
        self.nx * self.ny
    }

    /// The cell holding the point `p` (any image).
    pub(crate) fn cell_of(&self, p: [f64; 2]) -> usize {
        let (s, t) = self.binning.reduced_wrapped(p);
        let cx = ((s * self.nx as f64) as usize).min(self.nx - 1);
        let cy = ((t * self.ny as f64) as usize).min(self.ny - 1);
        cy * self.nx + cx
    }

    /// The cells adjacent to cell `c`, itself included.
    pub(crate) fn adjacent(&self, c: usize) -> &[usize] {
        &self.adjacency[c]
    }

    /// The particles of `positions` binned: the cell of each, and the members of each cell in
    /// CSR form (ascending particle index within a cell).
    pub(crate) fn bin(&self, positions: &[[f64; 2]]) -> CellMembers {
        let cell_of: Vec<usize> = positions.iter().map(|&p| self.cell_of(p)).collect();
        let mut start = vec![0usize; self.len() + 1];
        for &c in &cell_of {
            start[c + 1] += 1;
        }
        for c in 0..self.len() {
            start[c + 1] += start[c];
        }
        let mut members = vec![0u32; positions.len()];
        let mut fill = start.clone();
        for (i, &c) in cell_of.iter().enumerate() {
            members[fill[c]] = i as u32;
            fill[c] += 1;
        }
        CellMembers { cell_of, start, members }
    }
}

/// Particles binned on a [`CellGrid`].
#[derive(Debug, Clone)]
pub(crate) struct CellMembers {
    /// The cell of each particle.
    pub cell_of: Vec<usize>,
    start: Vec<usize>,
    members: Vec<u32>,
}

impl CellMembers {
    /// The particles in cell `c`, ascending.
    pub(crate) fn of(&self, c: usize) -> &[u32] {
        &self.members[self.start[c]..self.start[c + 1]]
    }
}

/// A half Verlet list in CSR form: row i lists the j > i within cutoff + skin at build time.
#[derive(Debug, Clone)]
pub struct NeighborList {
    /// The interaction cutoff the list serves \[d\].
    pub cutoff: f64,
    /// The Verlet skin \[d\].
    pub skin: f64,
    /// Row starts into `neighbors` (length N + 1).
    pub row_start: Vec<usize>,
    /// Column indices j (> i), ascending within a row.
    pub neighbors: Vec<u32>,
    /// Row ranges [start, end) of the fixed blocks (a function of N only).
    pub blocks: Vec<(usize, usize)>,
    /// How many times the list was built.
    pub builds: usize,
    reference_positions: Vec<[f64; 2]>,
    reference_strain: f64,
    reference_length: f64,
}

impl NeighborList {
    /// Build a list for `state` that serves pairs within `cutoff`, with `skin`.
    /// Refuses boxes where cutoff + skin ≥ L/2 (the minimum image would be ambiguous).
    pub fn new(state: &State, cutoff: f64, skin: f64) -> Result<Self> {
        if !(skin >= 0.0 && skin.is_finite()) {
            return Err(crate::Error::InvalidArgument(format!("skin {skin} must be ≥ 0")));
        }
        let mut list = Self {
            cutoff,
            skin,
            row_start: Vec::new(),
            neighbors: Vec::new(),
            blocks: Vec::new(),
            builds: 0,
            reference_positions: Vec::new(),
            reference_strain: f64::NAN,
            reference_length: f64::NAN,
        };
        list.build(state)?;
        Ok(list)
    }

    /// cutoff + skin.
    pub fn range(&self) -> f64 {
        self.cutoff + self.skin
    }

    /// Number of listed pairs.
    pub fn n_pairs(&self) -> usize {
        self.neighbors.len()
    }

    /// Iterate the listed pairs (i, j), i < j.
    pub fn pairs(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        (0..self.row_start.len().saturating_sub(1)).flat_map(move |i| self.row(i).iter().map(move |&j| (i, j as usize)))
    }

    /// The neighbours j > i of row i.
    #[inline(always)]
    pub fn row(&self, i: usize) -> &[u32] {
        &self.neighbors[self.row_start[i]..self.row_start[i + 1]]
    }

    /// Could a pair not in the list now be inside the cutoff? For a pair whose every image was
    /// farther than R = cutoff + skin at build, the same image now has
    /// |d'| ≥ |d₀|(1 − |Δγ|) − 2 max|δ| ≥ R − |Δγ| R − 2 max|δ|, since d' − d₀ = Δγ d₀^y x̂ + δ_j − δ_i.
    /// It stays outside the cutoff while 2 max|δ| + |Δγ| R ≤ skin.
    pub fn needs_rebuild(&self, state: &State) -> bool {
        if state.n() + 1 != self.row_start.len() || state.cell.length != self.reference_length {
            return true;
        }
        let dgamma = state.cell.strain_xy - self.reference_strain;
        let budget = self.skin - dgamma.abs() * self.range();
        if budget < 0.0 {
            return true;
        }
        let limit2 = (0.5 * budget) * (0.5 * budget);
        state.positions.iter().zip(&self.reference_positions).any(|(p, p0)| {
            let dx = p[0] - p0[0] - dgamma * p0[1];
            let dy = p[1] - p0[1];
            dx * dx + dy * dy > limit2
        })
    }

    /// The state the list was last built from: its tracked positions and strain (with the rest
    /// of `template`). A list built from it is identical to this one, so a resumed run can
    /// restore exactly the list an uninterrupted run had (sums over a list are bit-identical only
    /// for identical lists: the vectorized pair loop groups listed pairs four at a time).
    pub(crate) fn reference_state(&self, template: &State) -> State {
        let mut s = template.clone();
        s.positions = self.reference_positions.clone();
        s.cell.strain_xy = self.reference_strain;
        s.cell.length = self.reference_length;
        s
    }

    /// Rebuild if needed; returns whether it rebuilt.
    pub fn update(&mut self, state: &State) -> Result<bool> {
        if self.needs_rebuild(state) {
            self.build(state)?;
            Ok(true)
        } else {
            Ok(false)
        }
    }

    /// Build the list from scratch with a cell list in the sheared frame.
    pub(crate) fn build(&mut self, state: &State) -> Result<()> {
        let cell = state.cell;
        let range = self.range();
        cell.check_range(range)?;
        let n = state.n();
        let grid = CellGrid::new(&cell, range, n);
        let binned = grid.bin(&state.positions);
        let range2 = range * range;
        let mut row_start = Vec::with_capacity(n + 1);
        let mut neighbors = Vec::with_capacity(self.neighbors.len().max(n * 16));
        row_start.push(0);
        for i in 0..n {
            let pi = state.positions[i];
            let row_begin = neighbors.len();
            for &c in grid.adjacent(binned.cell_of[i]) {
                for &j in binned.of(c) {
                    if (j as usize) <= i {
                        continue;
                    }
                    let pj = state.positions[j as usize];
                    let (dx, dy) = cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
                    if dx * dx + dy * dy < range2 {
                        neighbors.push(j);
                    }
                }
            }
            neighbors[row_begin..].sort_unstable();
            row_start.push(neighbors.len());
        }
        self.blocks = row_blocks(n, N_BLOCKS);
        self.row_start = row_start;
        self.neighbors = neighbors;
        self.reference_positions = state.positions.clone();
        self.reference_strain = cell.strain_xy;
        self.reference_length = cell.length;
        self.builds += 1;
        Ok(())
    }
}

/// Split rows 0..n into `k` contiguous blocks of about equal work for a half list, where row i
/// holds the neighbours j > i, about (n − i)/n of all: the boundaries of equal area under that
/// triangle are i_b = n (1 − sqrt(1 − b/k)). Depends on n alone.
pub(crate) fn row_blocks(n: usize, k: usize) -> Vec<(usize, usize)> {
    let bound = |b: usize| -> usize {
        if b >= k {
            n
        } else {
            ((n as f64) * (1.0 - (1.0 - b as f64 / k as f64).sqrt())).round() as usize
        }
    };
    (0..k).map(|b| (bound(b).min(n), bound(b + 1).min(n))).collect()
}

/// Every pair (i < j) whose minimum-image distance is below `range`, by the O(N²) double loop:
/// the reference the cell list is tested against.
pub fn brute_force_pairs(state: &State, range: f64) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let r2 = range * range;
    for i in 0..state.n() {
        for j in i + 1..state.n() {
            let (pi, pj) = (state.positions[i], state.positions[j]);
            let (dx, dy) = state.cell.minimum_image(pj[0] - pi[0], pj[1] - pi[1]);
            if dx * dx + dy * dy < r2 {
                out.push((i, j));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_cover_rows_in_order() {
        let b = row_blocks(100, 16);
        assert_eq!(b.len(), 16);
        assert_eq!(b[0].0, 0);
        assert_eq!(b[15].1, 100);
        for w in b.windows(2) {
            assert_eq!(w[0].1, w[1].0);
        }
    }

    /// Every pair closer than the grid's width (minimum image) sits in adjacent cells, on
    /// sheared boxes (γ beyond ±½ included) and on grids of 1, 2, 3 and more cells per side.
    #[test]
    fn cell_grid_holds_every_close_pair_in_adjacent_cells() {
        let mut seed = 0x9e3779b97f4a7c15u64;
        let mut uniform = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for &strain in &[0.0, 0.3, 0.49, -1.7, 2.2] {
            for &width in &[0.7, 2.0, 3.4, 4.9] {
                let cell = LeesEdwardsBox::new(10.0, strain);
                let positions: Vec<[f64; 2]> =
                    (0..300).map(|_| [30.0 * uniform() - 10.0, 30.0 * uniform() - 10.0]).collect();
                let grid = CellGrid::new(&cell, width, positions.len());
                let binned = grid.bin(&positions);
                let mut close = 0;
                for i in 0..positions.len() {
                    for j in i + 1..positions.len() {
                        let (dx, dy) =
                            cell.minimum_image(positions[j][0] - positions[i][0], positions[j][1] - positions[i][1]);
                        if dx.hypot(dy) < width {
                            close += 1;
                            assert!(
                                grid.adjacent(binned.cell_of[i]).contains(&binned.cell_of[j]),
                                "γ = {strain}, width {width}: pair ({i}, {j}) at {} in cells {} and {}",
                                dx.hypot(dy),
                                binned.cell_of[i],
                                binned.cell_of[j]
                            );
                        }
                    }
                }
                assert!(close > 0);
                for (i, &c) in binned.cell_of.iter().enumerate() {
                    assert!(binned.of(c).contains(&(i as u32)));
                }
            }
        }
    }
}
