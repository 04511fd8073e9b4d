//! Shared helpers for the integration tests.
#![allow(dead_code)]

use chargran::geometry::LeesEdwardsBox;
use chargran::state::{PotentialParams, State, LARGE_DIAMETER, SMALL_DIAMETER};
use std::path::PathBuf;

/// A tiny deterministic generator (SplitMix64) for test inputs.
pub struct Rng(pub u64);
impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// N particles (multiple of 4, 50:50, neutral per size) uniformly at random in an L × L box at
/// strain `strain`, with tracked positions spread over a few images so the minimum image is
/// exercised. Overlaps are allowed (strong Hertz forces: a stringent test input).
pub fn random_state(n: usize, length: f64, strain: f64, seed: u64) -> State {
    let mut rng = Rng(seed);
    let mut positions = Vec::with_capacity(n);
    let mut diameters = Vec::with_capacity(n);
    let mut charges = Vec::with_capacity(n);
    for i in 0..n {
        let s = rng.uniform() * 3.0 - 1.0;
        let t = rng.uniform() * 3.0 - 1.0;
        // r = s a + t b with b = (γL, L)
        positions.push([length * (s + strain * t), length * t]);
        diameters.push(if i < n / 2 { SMALL_DIAMETER } else { LARGE_DIAMETER });
        charges.push(if i % 2 == 0 { 1.0 } else { -1.0 });
    }
    State {
        positions,
        diameters,
        charges,
        cell: LeesEdwardsBox::new(length, strain),
        field: [0.0, 0.0],
        params: PotentialParams::default(),
    }
}

/// The relaxed paper-default packing shipped in examples/.
pub fn example_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/packing_seed21.xyz")
}

/// Relative difference |a − b| / scale.
pub fn rel(a: f64, b: f64, scale: f64) -> f64 {
    (a - b).abs() / scale
}

/// max_i |(r_i − r'_i) − ⟨r − r'⟩|: how far two configurations of the same particles differ once
/// the uniform translation (a zero mode) is removed.
pub fn max_distance_modulo_translation(a: &State, b: &State) -> f64 {
    let n = a.n() as f64;
    let mut mean = [0.0; 2];
    for (p, q) in a.positions.iter().zip(&b.positions) {
        mean[0] += (p[0] - q[0]) / n;
        mean[1] += (p[1] - q[1]) / n;
    }
    a.positions
        .iter()
        .zip(&b.positions)
        .map(|(p, q)| ((p[0] - q[0] - mean[0]).powi(2) + (p[1] - q[1] - mean[1]).powi(2)).sqrt())
        .fold(0.0, f64::max)
}
