//! What of the paper's study feeds which part of the report. `reproduce` runs the bundled study
//! `paper` (`paper-quick` for `--quick`) as a study ([`crate::study::run`]): one packing and
//! three chains, whose runs are the units' protocol run directories. This module names those
//! runs by their protocols (`shear`, `field`, `field05`, `shear_field`) and attaches to them
//! what is the report's own: the figures drawn from a run, the table measured at its
//! `moduli_at` values, its section of the report's event tables.

use crate::report::figures::PaperRun;
use crate::study::run::{moduli_file_name, protocol_dir_name};
use crate::study::{ProtocolParams, StudyFile};
use crate::{Error, Result};
use std::path::PathBuf;

/// A table of the paper measured at the `moduli_at` values of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum TableKind {
    /// Table 1: χ^xx = dP^x/dE^x at the fields of [`super::tables::TABLE1_FIELDS`].
    Polarizability,
    /// Table 2 and the Maxwell relation at the strains of [`super::tables::TABLE2_STRAINS`].
    Piezoelectric,
}

/// How a run's events appear in `report.md` and in the summary line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct EventSection {
    /// The heading of its section of "Plastic events", e.g. "shear (E = 0)".
    pub heading: String,
    /// Its name in the summary line, e.g. "shear".
    pub label: String,
}

/// One run of the paper: a protocol of a unit of the paper's study.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ReportRun {
    /// The protocol's name (`shear`, `field`, `field05`, `shear_field`).
    pub name: String,
    /// Its unit's directory, relative to the study directory (`units/NAME`).
    pub unit_dir: PathBuf,
    /// Its run directory, relative to the study directory (`units/NAME/K-PROTOCOL`).
    pub dir: PathBuf,
    /// Its moduli file, relative to the study directory (written where `moduli_at` lands on
    /// its steps).
    pub moduli: PathBuf,
    /// Its parameters, resolved.
    pub protocol: ProtocolParams,
    /// The table measured at its `moduli_at` values.
    pub table: Option<TableKind>,
    /// The paper figures drawn from it.
    pub figures: Option<PaperRun>,
    /// Its section of the report's event tables.
    pub events: Option<EventSection>,
}

/// The paper's runs in the order of the study file (the order the report lists them).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Plan {
    /// The runs.
    pub runs: Vec<ReportRun>,
}

/// The line of the bundled paper studies that `--seed` replaces.
const SEED_LINE: &str = "\nseeds = 1 ";

/// The study `reproduce` runs: the bundled `paper` (`quick`: `paper-quick`) with the packing
/// seed `seed`. The seed is written into the file's text, so that the study directory's
/// `study.toml` is the file that ran (and a re-run with another seed is told apart).
pub(crate) fn paper_study(quick: bool, seed: u64) -> Result<StudyFile> {
    let name = if quick { "paper-quick" } else { "paper" };
    let example = crate::study::examples::example(name).expect("the paper studies are bundled");
    if example.text.matches(SEED_LINE).count() != 1 {
        return Err(Error::InvalidArgument(format!(
            "studies/{name}.toml: one `seeds = 1` line is needed (`--seed` replaces it)"
        )));
    }
    let text = example.text.replacen(SEED_LINE, &format!("\nseeds = {seed} "), 1);
    let file = crate::study::parse_study(&text, std::path::Path::new(&format!("studies/{name}.toml")))?;
    if file.packing.seeds != [seed] {
        return Err(Error::InvalidArgument(format!(
            "studies/{name}.toml: `--seed {seed}` did not become the packing's only seed"
        )));
    }
    Ok(file)
}

impl Plan {
    /// The paper's runs of a study file that describes them: one packing (no list), and chains
    /// whose protocols are named (or single, named by their chain) `shear`, `field`, `field05`,
    /// `shear_field`, …. The report attaches by name: the figures and event sections to
    /// `shear`, `field` and `shear_field`, Table 1 to `field` and Table 2 to `shear_field`,
    /// measured at the protocol's `moduli_at` (which must be the table's values).
    pub(crate) fn of_paper_file(file: &StudyFile) -> Result<Plan> {
        let path = file.path.display();
        let bad = |m: String| Error::InvalidArgument(format!("{path}: not a plan of the paper's runs: {m}"));
        let units = crate::study::expand(file)?;
        if units.len() != file.chains.len() {
            return Err(bad("one packing and one value per key are needed (no lists)".into()));
        }
        let mut runs: Vec<ReportRun> = Vec::new();
        for (chain, unit) in file.chains.iter().zip(&units) {
            let unit_dir = PathBuf::from("units").join(&unit.name);
            for (k, p) in unit.protocol.iter().enumerate() {
                let key = &chain.protocol[k].key;
                let name = match (&p.name, &chain.name) {
                    (Some(n), _) => n.clone(),
                    (None, Some(c)) if unit.protocol.len() == 1 => c.clone(),
                    _ => return Err(bad(format!("{key}: name the protocol (`name = ...`)"))),
                };
                if p.field.is_some() || p.repeat != 1 {
                    return Err(bad(format!("{key}: `field` and `repeat` are not part of the paper's runs")));
                }
                if runs.iter().any(|r| r.name == name) {
                    return Err(bad(format!("{key}: a second protocol named '{name}'")));
                }
                let (table, figures, events) = match name.as_str() {
                    "shear" => (None, Some(PaperRun::Shear), Some(("shear (E = 0)", "shear"))),
                    "field" => {
                        (Some(TableKind::Polarizability), Some(PaperRun::Field), Some(("field (γ = 0)", "field")))
                    }
                    "shear_field" => (
                        Some(TableKind::Piezoelectric),
                        Some(PaperRun::ShearUnderField),
                        Some(("shear at E^x = 0.5", "shear under field")),
                    ),
                    _ => (None, None, None),
                };
                let expected: &[f64] = match table {
                    Some(TableKind::Polarizability) => &super::tables::TABLE1_FIELDS,
                    Some(TableKind::Piezoelectric) => &super::tables::TABLE2_STRAINS,
                    None => &[],
                };
                if p.moduli_at(&file.analysis) != expected {
                    return Err(bad(format!(
                        "{key}: moduli_at must be {expected:?} (the values of the paper's table it is measured for)"
                    )));
                }
                runs.push(ReportRun {
                    name,
                    dir: unit_dir.join(protocol_dir_name(k, p)),
                    moduli: unit_dir.join(moduli_file_name(k, p)),
                    unit_dir: unit_dir.clone(),
                    protocol: p.clone(),
                    table,
                    figures,
                    events: events
                        .map(|(heading, label)| EventSection { heading: heading.into(), label: label.into() }),
                });
            }
        }
        Ok(Plan { runs })
    }

    /// The run named `name`.
    // Used by the unit tests alone.
    #[cfg_attr(not(test), allow(dead_code))]
    pub(crate) fn run(&self, name: &str) -> Option<&ReportRun> {
        self.runs.iter().find(|r| r.name == name)
    }

    /// The run measured for a table, if any.
    pub(crate) fn table_run(&self, kind: TableKind) -> Option<&ReportRun> {
        self.runs.iter().find(|r| r.table == Some(kind))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::Control;

    #[test]
    fn the_bundled_paper_files_hold_the_papers_runs() {
        // The paper's protocols (Sec. 3): Δγ = 1e-4 to γ = 0.1; ΔE = 0.01 to E^x = 28; E^x to
        // 0.5 then the same shear; and the quick variant's shortened ranges.
        for (quick, (shear_step, shear_to, field_step, field_to, field05_step)) in
            [(false, (1e-4, 0.1, 0.01, 28.0, 0.01)), (true, (2e-4, 0.02, 0.02, 1.0, 0.05))]
        {
            let file = paper_study(quick, 1).unwrap();
            let plan = Plan::of_paper_file(&file).unwrap();
            let runs: Vec<(&str, Control, f64, f64, f64)> = plan
                .runs
                .iter()
                .map(|r| (r.name.as_str(), r.protocol.control(), r.protocol.step, r.protocol.to, r.protocol.start))
                .collect();
            assert_eq!(
                runs,
                vec![
                    ("shear", Control::StrainXy, shear_step, shear_to, 0.0),
                    ("field", Control::FieldX, field_step, field_to, 0.0),
                    ("field05", Control::FieldX, field05_step, 0.5, 0.0),
                    ("shear_field", Control::StrainXy, shear_step, shear_to, 0.0),
                ]
            );
            // Three units; the shear under field follows the field raised to 0.5 in its unit.
            let (a, b) = (plan.run("field05").unwrap(), plan.run("shear_field").unwrap());
            assert_eq!(a.unit_dir, b.unit_dir);
            assert_eq!(
                (a.dir.file_name().unwrap(), b.dir.file_name().unwrap()),
                ("1-field05".as_ref(), "2-shear_field".as_ref())
            );
            assert_eq!(b.moduli, b.unit_dir.join("2-shear_field.moduli.json"));
            assert_eq!(plan.runs.iter().map(|r| &r.unit_dir).collect::<std::collections::BTreeSet<_>>().len(), 3);
            assert_eq!(file.analysis.analyse_first, usize::from(quick));
            let tables: Vec<Option<TableKind>> = plan.runs.iter().map(|r| r.table).collect();
            assert_eq!(tables, [None, Some(TableKind::Polarizability), None, Some(TableKind::Piezoelectric)]);
            // The packing is `prepare`'s default one (the paper's), whatever the seed.
            let packing = crate::study::expand(&file).unwrap()[0].packing.clone();
            let defaults = crate::protocols::prepare::PrepareOptions::default();
            let p = packing.prepare_options();
            assert_eq!(
                (p.n, p.phi, p.l_in, p.dphi, p.params.kn, p.params.alpha, p.params.rc),
                (defaults.n, defaults.phi, defaults.l_in, defaults.dphi, 2e4, 0.1, 12.5)
            );
            assert_eq!(
                format!("{p:?}"),
                format!("{:?}", crate::protocols::prepare::PrepareOptions { seed: p.seed, ..defaults })
            );
        }
    }

    #[test]
    fn the_seed_is_written_into_the_study_file() {
        let file = paper_study(true, 42).unwrap();
        assert_eq!(file.packing.seeds, [42]);
        assert!(file.text.contains("\nseeds = 42 "), "{}", file.text);
        let units = crate::study::expand(&file).unwrap();
        assert!(units.iter().all(|u| u.packing.seed == 42 && u.name.contains("seed42")));
        // Another seed, other units: a report directory of one seed is not continued with another.
        let other = crate::study::expand(&paper_study(true, 1).unwrap()).unwrap();
        assert!(units.iter().zip(&other).all(|(a, b)| a.name != b.name));
    }

    #[test]
    fn a_study_file_that_is_not_the_papers_plan_is_refused() {
        let text = crate::study::examples::example("paper").unwrap().text;
        let read = |t: &str| crate::study::parse_study(t, std::path::Path::new("p.toml")).unwrap();
        let swept = read(&text.replace("seeds = 1 ", "seeds = [1, 2] "));
        assert!(Plan::of_paper_file(&swept).unwrap_err().to_string().contains("no lists"));
        let moved = read(&text.replace("moduli_at = [0.5, 3.0,", "moduli_at = [0.6, 3.0,"));
        let e = Plan::of_paper_file(&moved).unwrap_err().to_string();
        assert!(e.contains("chain[2].protocol[1]") && e.contains("moduli_at"), "{e}");
        let twice = read(&text.replace("name = \"field05\"", "name = \"shear\""));
        assert!(Plan::of_paper_file(&twice).unwrap_err().to_string().contains("a second protocol named 'shear'"));
    }
}
