//! The potential's parameters in one place: their names (the info-line keys of configuration
//! files, MODEL.md "Configuration files: extended XYZ"), units, default values and valid
//! ranges. The file reader and writer, the state's validation and the registry all read them
//! from here.

use super::{DampedShiftedCoulomb, Hertz};
use crate::{Error, Result};

/// One named parameter of a pair potential.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Parameter {
    /// Its key in a configuration file's info line (and in the run settings).
    pub key: &'static str,
    /// Its symbol in MODEL.md and the paper.
    pub symbol: &'static str,
    /// Its unit, in the units of MODEL.md.
    pub unit: &'static str,
    /// The value used when none is given: the paper's, for the paper's model.
    pub default: f64,
    /// What it is, in a few words.
    pub doc: &'static str,
}

/// Parameters of the paper's pair potential, Hertz + damped shifted Coulomb (MODEL.md, "Pair
/// potential"): what a `State` carries and a configuration file records.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PotentialParams {
    /// Hertz stiffness K_n [q²/d⁴] (Φ_elas = (2/5) K_n √R_eff δ^{5/2}); paper: 2×10⁴.
    pub kn: f64,
    /// Coulomb damping α [1/d]; paper: 0.1.
    pub alpha: f64,
    /// Coulomb cutoff R_c \[d\]; paper: 12.5.
    pub rc: f64,
}

impl Default for PotentialParams {
    /// The paper's values (K_n = 20000, α = 0.1, R_c = 12.5).
    fn default() -> Self {
        Self::from_values(Self::PARAMETERS.map(|p| p.default))
    }
}

/// Largest Hertz stiffness K_n accepted: beyond, a contact's energy K_n δ^{5/2} exceeds the
/// pair Coulomb energies (~1) by more than f64's 16 digits at typical overlaps δ ~ 10⁻³.
pub(crate) const MAX_KN: f64 = 1e12;
/// Smallest cutoff R_c accepted [d]: the smoothing coefficients f⁽ⁿ⁾(R_c) grow like
/// n!/R_c^{n+1}, and below this they and Φ_elec's cancellation lose all precision.
pub(crate) const MIN_RC: f64 = 1e-3;
/// Largest α R_c accepted: erfc(α R_c) underflows near α R_c ≈ 26.5 and the potential's shift
/// and smoothing terms become 0 · ∞.
pub(crate) const MAX_ALPHA_RC: f64 = 25.0;

impl PotentialParams {
    /// The parameters, in the order files write them and [`Self::values`] lists them.
    pub const PARAMETERS: [Parameter; 3] = [Hertz::KN, DampedShiftedCoulomb::ALPHA, DampedShiftedCoulomb::RC];

    /// The values in the order of [`Self::PARAMETERS`].
    pub fn values(&self) -> [f64; 3] {
        [self.kn, self.alpha, self.rc]
    }

    /// The parameters from values in the order of [`Self::PARAMETERS`].
    pub fn from_values(v: [f64; 3]) -> Self {
        let [kn, alpha, rc] = v;
        Self { kn, alpha, rc }
    }

    /// (key, value) in the order of [`Self::PARAMETERS`]: what a file's info line holds.
    pub(crate) fn keyed(&self) -> impl Iterator<Item = (&'static str, f64)> {
        Self::PARAMETERS.into_iter().map(|p| p.key).zip(self.values())
    }

    /// The parameters within the range where f64 results are meaningful ([`MAX_KN`],
    /// [`MIN_RC`], [`MAX_ALPHA_RC`]); the message names the key (as in the info line).
    pub(crate) fn check_range(&self) -> std::result::Result<(), String> {
        if self.kn > MAX_KN {
            return Err(format!(
                "key '{}' = {:?} is above {MAX_KN:e}: a contact's energy would swamp the Coulomb terms' f64 precision",
                Hertz::KN.key,
                self.kn
            ));
        }
        if self.rc < MIN_RC {
            return Err(format!(
                "key '{}' = {:?} is below {MIN_RC:e}: the smoothing coefficients f⁽ⁿ⁾(R_c) ~ n!/R_c^(n+1) lose all \
                 precision (or overflow)",
                DampedShiftedCoulomb::RC.key,
                self.rc
            ));
        }
        if self.alpha * self.rc > MAX_ALPHA_RC {
            return Err(format!(
                "keys '{}' = {:?} and '{}' = {:?} give α R_c = {:?} above {MAX_ALPHA_RC:?}: erfc(α R_c) underflows \
                 and the potential's shift becomes 0·∞; use α ≤ {:?} for this rc",
                DampedShiftedCoulomb::ALPHA.key,
                self.alpha,
                DampedShiftedCoulomb::RC.key,
                self.rc,
                self.alpha * self.rc,
                MAX_ALPHA_RC / self.rc
            ));
        }
        Ok(())
    }

    /// Refuse non-positive or non-finite parameters.
    pub(crate) fn validate(&self) -> Result<()> {
        for (name, v) in self.keyed() {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::InvalidState(format!("{name} = {v} must be a positive finite number")));
            }
        }
        Ok(())
    }
}
