//! The Lees–Edwards periodic box (MODEL.md, "Box: periodic, Lees–Edwards").
//!
//! A square box of side L under simple-shear strain γ: the images of a particle at (x, y) sit at
//! (x + nL + mγL, y + mL). Lattice vectors a = (L, 0), b = (γL, L). The box owns every piece of
//! periodic geometry: the minimum image, the affine shear step, and reduced coordinates for
//! binning. Positions elsewhere are *tracked* (never wrapped).

/// A square Lees–Edwards cell of side `length` [diameter of the small disk] at strain `strain_xy`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeesEdwardsBox {
    /// Side L of the square cell \[d\].
    pub length: f64,
    /// Simple-shear strain γ = γ^xy \[dimensionless\].
    pub strain_xy: f64,
}

impl LeesEdwardsBox {
    /// A box of side `length` at strain `strain_xy`.
    pub fn new(length: f64, strain_xy: f64) -> Self {
        Self { length, strain_xy }
    }

    /// Area L² \[d²\].
    pub fn area(&self) -> f64 {
        self.length * self.length
    }

    /// The minimum image of a separation d = r_j − r_i (MODEL.md):
    /// `m = round(d_y/L); d_x −= mγL; d_y −= mL; d_x −= round(d_x/L) L`.
    /// Exact (the unique image within range) when the interaction range is below L/2.
    #[inline(always)]
    pub fn minimum_image(&self, mut dx: f64, mut dy: f64) -> (f64, f64) {
        let l = self.length;
        let inv_l = 1.0 / l;
        let m = nearest_integer(dy * inv_l);
        dx -= m * self.strain_xy * l;
        dy -= m * l;
        dx -= nearest_integer(dx * inv_l) * l;
        (dx, dy)
    }

    /// Apply an affine simple-shear step Δγ to tracked positions: x → x + Δγ y, y unchanged,
    /// and move the box from γ to γ + Δγ. Consistent with Lees–Edwards images for any
    /// representative of a particle (MODEL.md).
    pub fn shear_affinely(&mut self, positions: &mut [[f64; 2]], dgamma: f64) {
        for p in positions.iter_mut() {
            p[0] += dgamma * p[1];
        }
        self.strain_xy += dgamma;
    }

    /// Reduced coordinates (s, t) ∈ [0, 1)² of a position, for binning only.
    /// r = s a + t b, so t = y/L and s = (x − γ y)/L, each wrapped into [0, 1).
    #[inline]
    pub fn reduced_wrapped(&self, p: [f64; 2]) -> (f64, f64) {
        let t = p[1] / self.length;
        let s = (p[0] - self.strain_xy * p[1]) / self.length;
        (wrap_unit(s), wrap_unit(t))
    }

    /// Distance between the lattice lines s = const that are one cell of the reduced grid
    /// apart, per unit of s: L / sqrt(1 + γ'²), with γ' = γ − round(γ) (the equivalent
    /// lattice with the least tilt, b' = b − round(γ) a). Cells of a list must be at least
    /// the cutoff wide in this sense.
    pub fn face_distance_x(&self) -> f64 {
        let g = self.binning_strain();
        self.length / (1.0 + g * g).sqrt()
    }

    /// The least-tilted strain γ − round(γ) that spans the same lattice; used for binning.
    pub(crate) fn binning_strain(&self) -> f64 {
        self.strain_xy - self.strain_xy.round()
    }

    /// Refuse interaction ranges that the minimum image cannot resolve uniquely.
    pub(crate) fn check_range(&self, range: f64) -> crate::Result<()> {
        if !(range < 0.5 * self.length) {
            return Err(crate::Error::InvalidState(format!(
                "interaction range (cutoff + skin) {range} is not below L/2 = {}: the minimum image \
                 would be ambiguous; use a larger box (more particles) or a smaller rc",
                0.5 * self.length
            )));
        }
        Ok(())
    }
}

/// The nearest integer to x (ties to even) for |x| < 2⁵¹, as a float: adding and subtracting
/// 1.5·2⁵² rounds in the FPU's round-to-nearest mode. Two additions instead of a call to
/// `round` (which baseline x86-64 has no instruction for): this is on the hot path of every pair.
/// It differs from `f64::round` only at exact half-integers, i.e. separations of exactly L/2,
/// which are beyond any admissible interaction range.
#[inline(always)]
pub(crate) fn nearest_integer(x: f64) -> f64 {
    const MAGIC: f64 = 6755399441055744.0;
    (x + MAGIC) - MAGIC
}

#[inline]
fn wrap_unit(s: f64) -> f64 {
    let w = s - s.floor();
    // s − floor(s) can round to exactly 1.0 for tiny negative s.
    if w >= 1.0 {
        0.0
    } else {
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force over images: the shortest of d + n a + m b for |n|, |m| ≤ 4.
    fn brute_min_image(b: &LeesEdwardsBox, dx: f64, dy: f64) -> (f64, f64) {
        let l = b.length;
        let mut best = (f64::INFINITY, 0.0, 0.0);
        for m in -4..=4 {
            for n in -6..=6 {
                let x = dx + n as f64 * l + m as f64 * b.strain_xy * l;
                let y = dy + m as f64 * l;
                let r2 = x * x + y * y;
                if r2 < best.0 {
                    best = (r2, x, y);
                }
            }
        }
        (best.1, best.2)
    }

    #[test]
    fn minimum_image_matches_brute_force_within_half_box() {
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for &g in &[0.0, 0.1, -0.4, 0.4, 1.7, -1.7, 3.2] {
            let b = LeesEdwardsBox::new(10.0, g);
            let mut checked = 0;
            for _ in 0..20000 {
                let dx = (rnd() - 0.5) * 80.0;
                let dy = (rnd() - 0.5) * 80.0;
                let (bx, by) = brute_min_image(&b, dx, dy);
                if (bx * bx + by * by).sqrt() < 0.5 * b.length {
                    let (mx, my) = b.minimum_image(dx, dy);
                    assert!((mx - bx).abs() < 1e-9 && (my - by).abs() < 1e-9, "γ={g}: {mx},{my} vs {bx},{by}");
                    checked += 1;
                }
            }
            assert!(checked > 1000);
        }
    }

    #[test]
    fn nearest_integer_matches_round_off_ties() {
        for &x in &[0.0, 0.49, 0.51, -0.49, -0.51, 1.3, -2.7, 12345.6, -98765.4321, 3.0, -3.0] {
            assert_eq!(nearest_integer(x), f64::round(x), "{x}");
        }
    }

    #[test]
    fn affine_step_moves_box_and_positions() {
        let mut b = LeesEdwardsBox::new(10.0, 0.0);
        let mut p = vec![[1.0, 2.0], [3.0, -4.0]];
        b.shear_affinely(&mut p, 0.01);
        assert_eq!(b.strain_xy, 0.01);
        assert_eq!(p[0], [1.0 + 0.02, 2.0]);
        assert_eq!(p[1], [3.0 - 0.04, -4.0]);
    }

    #[test]
    fn reduced_coordinates_are_in_unit_square() {
        let b = LeesEdwardsBox::new(10.0, 1.7);
        for &(x, y) in &[(-25.0, 33.0), (0.0, 0.0), (9.999999, -1e-17), (1e3, -1e3)] {
            let (s, t) = b.reduced_wrapped([x, y]);
            assert!((0.0..1.0).contains(&s) && (0.0..1.0).contains(&t));
        }
    }
}
