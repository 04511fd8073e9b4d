//! The figures of a study's summary (`chargran study collect`, docs/studies.md, "Studies"): per swept
//! parameter, the mean ± standard error over seeds of the breakdown value, the events per unit,
//! the mean stress drop and the moduli; the distributions of the stress drops (logarithmic
//! bins, as `summary.md` counts them, negative drops included), of the exponents β and of the overlaps |u · Ψ_min| over every analysed event.

use super::plot::{fig_binned, fig_histogram, fig_mean_se};
use crate::study::collect::Collected;
use crate::Result;
use std::path::{Path, PathBuf};

/// The stress drops counted as `summary.md` bins them (`study::collect`): |Δσ^xy| in
/// logarithmic bins, 4 per decade, every analysed event with a finite nonzero drop, the
/// negative ones (σ^xy jumping up) counted apart. Returns (log₁₀ lower edge, log₁₀ upper edge,
/// count, of them negative) per bin, and the number of drops binned.
pub(crate) fn stress_drop_bins(drops: &[f64]) -> (Vec<(f64, f64, usize, usize)>, usize) {
    let mut bins = std::collections::BTreeMap::<i64, (usize, usize)>::new();
    let mut n = 0;
    for d in drops.iter().filter(|d| d.is_finite() && **d != 0.0) {
        let b = bins.entry((d.abs().log10() * 4.0).floor() as i64).or_default();
        b.0 += 1;
        b.1 += usize::from(*d < 0.0);
        n += 1;
    }
    (bins.into_iter().map(|(b, (c, neg))| (b as f64 / 4.0, (b + 1) as f64 / 4.0, c, neg)).collect(), n)
}

/// Draw the figures of `collected` into `summary` (PNG and SVG each); returns the PNGs.
pub(crate) fn summary_figures(summary: &Path, name: &str, collected: &Collected) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    for s in &collected.series {
        let key = s.key.replace(['[', ']'], "").replace('.', "_");
        let stem = summary.join(format!("fig_{}_vs_{key}", s.slug));
        let title = format!("{name}: {}, mean ± SE over seeds", s.quantity);
        fig_mean_se(&stem, &s.points, &s.key_label, &s.axis, &title)?;
        written.push(stem.with_extension("png"));
    }
    let (bins, n) = stress_drop_bins(&collected.stress_drops);
    if n > 0 {
        let negative: usize = bins.iter().map(|b| b.3).sum();
        let stem = summary.join("fig_stress_drops");
        let title = format!("{name}: stress drops of {n} analysed events ({negative} negative: σˣʸ jumps up)");
        fig_binned(&stem, &bins, "log₁₀ |Δσˣʸ| [q²/d³]  (4 bins per decade)", &title, "Δσˣʸ < 0")?;
        written.push(stem.with_extension("png"));
    }
    let histograms: [(&str, &[f64], &str); 2] = [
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
                &format!("{name}: {} analysed events", values.iter().filter(|v| v.is_finite()).count()),
            )?;
            written.push(stem.with_extension("png"));
        }
    }
    Ok(written)
}
