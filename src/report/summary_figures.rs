//! The figures of a study's summary (`chargran study collect`, docs/studies.md, "Studies"): per swept
//! parameter, the mean ± standard error over seeds of the breakdown value, the events per unit,
//! the mean stress drop and the moduli; the distributions of the stress drops (logarithmic
//! bins), of the exponents β and of the overlaps |u · Ψ_min| over every analysed event.

use super::plot::{fig_histogram, fig_mean_se};
use crate::study::collect::Collected;
use crate::Result;
use std::path::{Path, PathBuf};

/// Draw the figures of `collected` into `summary` (PNG and SVG each); returns the PNGs.
pub(crate) fn summary_figures(summary: &Path, name: &str, collected: &Collected) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    for s in &collected.series {
        let key = s.key.replace(['[', ']'], "").replace('.', "_");
        let stem = summary.join(format!("fig_{}_vs_{key}", s.slug));
        fig_mean_se(&stem, &s.points, &s.key, &s.quantity, &format!("{name}: {} (mean ± SE)", s.quantity))?;
        written.push(stem.with_extension("png"));
    }
    let log_drops: Vec<f64> =
        collected.stress_drops.iter().filter(|d| d.is_finite() && **d > 0.0).map(|d| d.log10()).collect();
    let histograms: [(&str, &[f64], &str); 3] = [
        ("fig_stress_drops", &log_drops, "log₁₀ Δσˣʸ [q²/d³]"),
        ("fig_exponents", &collected.exponents, "exponent β of λ_min ∝ (c_P − c)^β"),
        ("fig_overlaps", &collected.overlaps, "overlap |u · Ψ_min|"),
    ];
    for (file, values, label) in histograms {
        if values.iter().any(|v| v.is_finite()) {
            let stem = summary.join(file);
            fig_histogram(
                &stem,
                values,
                20,
                label,
                &format!("{name}: {} events", values.iter().filter(|v| v.is_finite()).count()),
            )?;
            written.push(stem.with_extension("png"));
        }
    }
    Ok(written)
}
