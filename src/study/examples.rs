//! The study files bundled with the program (`studies/` in the source tree), printed by
//! `chargran study example NAME`. `paper` is the one `chargran reproduce` runs.

/// A bundled study file.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Example {
    /// Its name (`chargran study example NAME`).
    pub name: &'static str,
    /// What it is.
    pub about: &'static str,
    /// The file's text.
    pub text: &'static str,
}

/// The bundled study files.
pub(crate) const EXAMPLES: [Example; 5] = [
    Example {
        name: "paper",
        about: "the paper's runs: one packing, shear at E = 0, the field ramp, shear at E^x = 0.5 (`reproduce`)",
        text: include_str!("../../studies/paper.toml"),
    },
    Example {
        name: "paper-quick",
        about: "the same in short: shorter ramps, coarser steps, the first event of each ramp (`reproduce --quick`)",
        text: include_str!("../../studies/paper-quick.toml"),
    },
    Example {
        name: "kn-field-sweep",
        about: "4 seeds × 3 values of K_n: E^x raised to 0.5, then shear at E^x = 0 and at 0.5 (the example of docs/studies.md)",
        text: include_str!("../../studies/kn-field-sweep.toml"),
    },
    Example {
        name: "breakdown",
        about: "the field E^x at which the paper's packing flows, over 20 seeds (field ramp only)",
        text: include_str!("../../studies/breakdown.toml"),
    },
    Example {
        name: "finite-size",
        about: "shear to γ = 0.05 with every event analysed at N = 1000, 4000 and 10⁴ (8, 4 and 2 seeds): the events against N",
        text: include_str!("../../studies/finite-size.toml"),
    },
];

/// The bundled study file `name`.
pub(crate) fn example(name: &str) -> Option<&'static Example> {
    EXAMPLES.iter().find(|e| e.name == name)
}

/// The bundled study `name`, read and checked (its errors name `studies/NAME.toml`).
pub(crate) fn read_example(name: &str) -> crate::Result<super::StudyFile> {
    let e = example(name).ok_or_else(|| {
        let names: Vec<&str> = EXAMPLES.iter().map(|e| e.name).collect();
        crate::Error::InvalidArgument(format!(
            "no bundled study '{name}': the bundled studies are {}",
            names.join(", ")
        ))
    })?;
    super::parse_study(e.text, std::path::Path::new(&format!("studies/{name}.toml")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_bundled_study_reads_and_expands() {
        for e in EXAMPLES {
            let study = read_example(e.name).unwrap_or_else(|err| panic!("{}: {err}", e.name));
            assert!(!crate::study::expand(&study).unwrap().is_empty(), "{}", e.name);
        }
        assert!(read_example("nope").unwrap_err().to_string().contains("paper, paper-quick"));
    }
}
