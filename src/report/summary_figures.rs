//! The figures of a study's summary (`chargran study collect`, docs/studies.md, "Studies"): per swept
//! parameter, the mean ± standard error over seeds of the breakdown value, the events per unit,
//! the mean stress drop and the moduli; the distributions of the stress drops (logarithmic
//! bins, as `summary.md` counts them, negative drops included), of the exponents β and of the overlaps |u · Ψ_min| over every analysed event.

use super::plot::{fig_binned, fig_histogram, fig_log_log, fig_mean_se};
use crate::study::collect::{stress_drop_bins, Collected};
use crate::Result;
use std::path::{Path, PathBuf};

/// Draw the figures of `collected` into `summary` (PNG and SVG each); returns the PNGs.
pub(crate) fn summary_figures(summary: &Path, name: &str, collected: &Collected) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    for s in &collected.series {
        let key = s.key.replace(['[', ']'], "").replace('.', "_");
        let stem = summary.join(format!("fig_{}_vs_{key}", s.slug));
        let title = format!("{name}: {}, mean ± SE over seeds", s.quantity);
        fig_mean_se(&stem, &s.points, &s.key_label, &s.axis, &title)?;
        written.push(stem.with_extension("png"));
        // How the events and their drops scale with N shows on log–log axes, as a power law.
        let scales = ["events_per_strain", "mean_stress_drop", "events"].contains(&s.slug.as_str());
        let positive = s.points.iter().filter(|p| p.0 > 0.0 && p.1 > 0.0 && p.1.is_finite()).count();
        if s.key == "packing.n" && scales && positive >= 2 {
            let stem = summary.join(format!("fig_{}_vs_{key}_loglog", s.slug));
            let points: Vec<(f64, f64)> = s.points.iter().map(|p| (p.0, p.1)).collect();
            let title = format!("{name}: {}, mean over seeds", s.quantity);
            fig_log_log(&stem, &[(s.quantity.clone(), points)], (&s.key_label, &s.axis), &title, Some("N"))?;
            written.push(stem.with_extension("png"));
        }
    }
    let (bins, n) = stress_drop_bins(&collected.stress_drops);
    if n > 0 {
        let negative: usize = bins.iter().map(|b| b.3).sum();
        let stem = summary.join("fig_stress_drops");
        let title = format!("{name}: stress drops of {n} analysed events ({negative} negative: σˣʸ jumps up)");
        fig_binned(&stem, &bins, "log₁₀ |Δσˣʸ| [q²/d³]  (4 bins per decade)", &title, "Δσˣʸ < 0")?;
        written.push(stem.with_extension("png"));
    }
    if let Some(stem) = stress_drops_by_set(summary, name, &collected.stress_drops_by_set)? {
        written.push(stem);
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

/// `fig_stress_drops_by_set`: each parameter set's distribution of |Δσ^xy| on log–log axes,
/// the probability density in the bins of `summary.md` (count over the set's drops and the
/// bin's width) at each bin's geometric centre, the line broken across empty bins. None where
/// no set has a drop.
fn stress_drops_by_set(summary: &Path, name: &str, sets: &[(String, Vec<f64>)]) -> Result<Option<PathBuf>> {
    let curves: Vec<(String, Vec<(f64, f64)>)> = sets
        .iter()
        .map(|(label, drops)| {
            let (bins, n) = stress_drop_bins(drops);
            let mut density = Vec::new();
            for (i, &(lo, hi, c, _)) in bins.iter().enumerate() {
                // An empty bin between two others is a gap in the curve, not a line across it.
                if i > 0 && bins[i - 1].1 != lo {
                    density.push((f64::NAN, f64::NAN));
                }
                let width = 10f64.powf(hi) - 10f64.powf(lo);
                density.push((10f64.powf(0.5 * (lo + hi)), c as f64 / (n as f64 * width)));
            }
            (format!("{label} ({n} events)"), density)
        })
        .filter(|c: &(String, Vec<(f64, f64)>)| !c.1.is_empty())
        .collect();
    if curves.is_empty() {
        return Ok(None);
    }
    let stem = summary.join("fig_stress_drops_by_set");
    let title = format!("{name}: distribution of the stress drops per parameter set");
    fig_log_log(&stem, &curves, ("|Δσˣʸ| [q²/d³]", "probability density [d³/q²]"), &title, None)?;
    Ok(Some(stem.with_extension("png")))
}
