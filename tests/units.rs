//! One unit vocabulary: every bracketed unit the sources write after a quantity's name (doc
//! comments, help texts, figure labels, study columns, Python docstrings and stubs, the docs)
//! agrees with the table in MODEL.md ("The unit of every quantity").
//!
//! A unit is recognised as a bracket holding only unit symbols ("[q²/d³]", "[q/length]"); the
//! quantity it belongs to is the first name of a quantity in the text before it, back to the
//! previous bracket or the start of the line, a table cell or a clause. Names are matched as
//! whole words, the longest at the earliest position.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The names under which the sources write each quantity of MODEL.md's table, keyed by the
/// table's first column.
const NAMES: &[(&str, &[&str])] = &[
    (
        "length r, L, diameter d_i, R_c, displacement u",
        &[
            "L",
            "L_in",
            "l_in",
            "box side",
            "side",
            "diameter",
            "diameters",
            "d_i",
            "R_c",
            "rc",
            "cutoff",
            "Coulomb cutoff",
            "displacement",
            "gap",
            "length",
            "radius",
            "positions",
            "r_p",
            "|u_i|",
            "zoom side",
        ],
    ),
    ("charge q_i", &["charge", "charges", "Charge q_i", "q_i", "q_j"]),
    (
        "energy U, U_elas, U_elec, U_field",
        &["energy", "energies", "U", "U_elas", "U_elec", "U_field", "U total", "U elastic", "U electrostatic"],
    ),
    (
        "field E^α",
        &["field", "fields", "E", "E^x", "E^y", "Eˣ", "Eʸ", "E_P", "dfield", "ΔE", "to_field", "field Eˣ", "field Eʸ"],
    ),
    (
        "force F_i, non-affine force Ξ",
        &[
            "force",
            "forces",
            "F_i",
            "|F_i|",
            "max|F|",
            "max_force",
            "force_floor",
            "Force tolerance",
            "tolerance",
            "Ξ",
            "non-affine force",
            "non_affine_forces",
        ],
    ),
    (
        "stress σ^αβ, pressure p",
        &[
            "stress",
            "stresses",
            "σ",
            "σ^xx",
            "σ^xy",
            "σ^yy",
            "σˣʸ",
            "σˣˣ",
            "σʸʸ",
            "pressure",
            "Pressure",
            "stress drop",
            "Δσˣʸ",
            "p",
        ],
    ),
    ("shear modulus μ, μ_Born", &["μ", "mu", "μ_Born", "shear modulus", "shear_modulus", "born_shear"]),
    ("area L², A", &["Area", "Box area", "disk area"]),
    (
        "Hessian H, eigenvalue λ, λ_min",
        &["λ", "λ_min", "lambda_min", "Hessian", "eigenvalue", "eigenvalues", "Hessian entries"],
    ),
    (
        "polarization P^α, \\|P\\|",
        &["polarization", "Polarization", "polarizations", "P", "P^x", "P^y", "Pˣ", "Pʸ", "|P|", "ΔP"],
    ),
    ("polarizability χ^αβ", &["χ", "chi", "polarizability", "χˣˣ", "χ^xx", "χ components"]),
    ("piezoelectric modulus Σ, dP^y/dγ", &["Σ", "piezo", "piezoelectric", "dP^y/dγ", "dPy_dgamma", "dP^x/dγ"]),
    ("electrostriction e", &["electrostriction", "dσ^xy/dE^x"]),
    ("Hertz constant K_n", &["K_n", "kn", "Hertz stiffness", "Hertz constant"]),
    ("screening α", &["α", "alpha", "Coulomb damping", "damping α"]),
    ("damping κ", &["κ"]),
];

/// The table of MODEL.md: quantity → unit, normalised.
fn model_units(root: &Path) -> BTreeMap<String, String> {
    let model = std::fs::read_to_string(root.join("MODEL.md")).expect("MODEL.md");
    let start = model.find("### The unit of every quantity").expect("MODEL.md has the units table");
    let mut table = BTreeMap::new();
    for line in model[start..].lines().skip_while(|l| !l.starts_with("| quantity")).skip(2) {
        if !line.starts_with('|') {
            break;
        }
        let cells: Vec<&str> = split_cells(line);
        assert!(cells.len() >= 3, "MODEL.md units table: malformed row {line:?}");
        table.insert(cells[0].to_string(), normalise(cells[1]));
    }
    table
}

/// The cells of a Markdown table row, where `\|` is a literal bar.
fn split_cells(line: &str) -> Vec<&str> {
    let mut cells = Vec::new();
    let (bytes, mut start) = (line.as_bytes(), 1);
    for i in 1..bytes.len() {
        if bytes[i] == b'|' && bytes[i - 1] != b'\\' {
            cells.push(line[start..i].trim());
            start = i + 1;
        }
    }
    cells
}

/// A unit with spaces dropped and `^2` written `²`. "length" and "energy" stay as written, so a
/// unit stated in them ("[energy/length]") is not the vocabulary's and is reported.
fn normalise(unit: &str) -> String {
    unit.replace("^2", "²").replace("^3", "³").replace("^4", "⁴").replace(' ', "")
}

/// Whether a bracket's content is a unit: unit symbols only, with a q or a d in it.
fn is_unit(content: &str) -> bool {
    let symbols = content.replace("length", "d").replace("energy", "E");
    let allowed = |c: char| "qdE0123456789²³⁴⁻/√()·^ ".contains(c);
    !content.is_empty()
        && symbols.chars().all(allowed)
        && (symbols.contains('q') || symbols.contains('d') || symbols.contains('E'))
        && !content.trim().chars().all(|c| c.is_ascii_digit())
}

fn is_word(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// The first quantity named in `text` (whole words; the longest name at the earliest position).
fn first_quantity(text: &str) -> Option<&'static str> {
    let mut best: Option<(usize, usize, &str)> = None;
    for (quantity, names) in NAMES {
        for name in names.iter() {
            for (at, _) in text.match_indices(name) {
                let before = text[..at].chars().next_back();
                let after = text[at + name.len()..].chars().next();
                let bounded = |c: Option<char>, edge: Option<char>| match (c, edge) {
                    (Some(c), Some(e)) if is_word(e) => !is_word(c),
                    _ => true,
                };
                if !bounded(before, name.chars().next()) || !bounded(after, name.chars().next_back()) {
                    continue;
                }
                let better = match best {
                    None => true,
                    Some((b_at, b_len, _)) => at < b_at || (at == b_at && name.len() > b_len),
                };
                if better {
                    best = Some((at, name.len(), quantity));
                }
                break;
            }
        }
    }
    best.map(|(_, _, q)| q)
}

/// `text` split into clauses at `,`, `:`, `;`, `|` and ". " outside parentheses, in order.
fn clauses_before(text: &str) -> Vec<&str> {
    let (mut clauses, mut end, mut depth) = (Vec::new(), text.len(), 0i32);
    for (at, c) in text.char_indices().rev() {
        match c {
            ')' => depth += 1,
            '(' => depth -= 1,
            ',' | ':' | ';' | '|' if depth <= 0 => {
                clauses.push(&text[at + 1..end]);
                end = at;
            }
            '.' if depth <= 0 && text[at + 1..].starts_with(' ') => {
                clauses.push(&text[at + 1..end]);
                end = at;
            }
            _ => {}
        }
    }
    clauses.push(&text[..end]);
    clauses.reverse();
    clauses
}

/// Every (quantity, unit as written) of one line; `\[d\]` (escaped for rustdoc) is `[d]`.
fn units_in_line(line: &str) -> Vec<(&'static str, String)> {
    let line = &line.replace("\\[", "[").replace("\\]", "]");
    let mut found = Vec::new();
    let mut segment_start = 0;
    let mut rest = 0;
    while let Some(open) = line[rest..].find('[').map(|i| i + rest) {
        let Some(close) = line[open..].find(']').map(|i| i + open) else { break };
        let content = &line[open + 1..close];
        let attribute = line[..open].ends_with('#');
        if is_unit(content) && !attribute {
            let clauses = clauses_before(&line[segment_start..open]);
            if let Some(quantity) = clauses.iter().rev().find_map(|c| first_quantity(c)) {
                found.push((quantity, content.to_string()));
            }
        }
        segment_start = close + 1;
        rest = close + 1;
    }
    // "K_n in units of q²/d⁴": the word after the phrase is the unit.
    for (at, phrase) in line.match_indices("in units of ") {
        let unit = line[at + phrase.len()..].split_whitespace().next().unwrap_or("");
        let unit = unit.trim_end_matches(['.', ',', ';', ')']);
        if is_unit(unit) {
            if let Some(quantity) = clauses_before(&line[..at]).iter().rev().find_map(|c| first_quantity(c)) {
                found.push((quantity, unit.to_string()));
            }
        }
    }
    found
}

/// The files whose prose states units.
fn sources(root: &Path) -> Vec<PathBuf> {
    let mut files = vec![root.join("README.md"), root.join("ARCHITECTURE.md"), root.join("python/README.md")];
    let mut stack = vec![root.join("src"), root.join("python"), root.join("docs"), root.join("studies")];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        for entry in entries.flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else if matches!(path.extension().and_then(|e| e.to_str()), Some("rs" | "py" | "pyi" | "md" | "toml")) {
                files.push(path);
            }
        }
    }
    files.sort();
    files
}

#[test]
fn every_stated_unit_agrees_with_the_model_table() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let table = model_units(root);
    for (quantity, _) in NAMES {
        assert!(table.contains_key(*quantity), "MODEL.md's units table has no row {quantity:?}");
    }
    let (mut checked, mut wrong) = (0, Vec::new());
    for file in sources(root) {
        let Ok(text) = std::fs::read_to_string(&file) else { continue };
        for (number, line) in text.lines().enumerate() {
            for (quantity, unit) in units_in_line(line) {
                checked += 1;
                if normalise(&unit) != table[quantity] {
                    let shown = file.strip_prefix(root).unwrap_or(&file).display();
                    wrong.push(format!(
                        "{shown}:{}: {quantity:?} in [{unit}], MODEL.md says [{}]\n    {}",
                        number + 1,
                        table[quantity],
                        line.trim()
                    ));
                }
            }
        }
    }
    assert!(checked > 100, "only {checked} units found: the scan no longer sees the sources");
    assert!(wrong.is_empty(), "{} units disagree with MODEL.md:\n{}", wrong.len(), wrong.join("\n"));
}

#[test]
fn the_scan_reads_a_unit_as_the_first_quantity_before_it() {
    let units = |line| units_in_line(line).into_iter().map(|(q, u)| (q, normalise(&u))).collect::<Vec<_>>();
    assert_eq!(
        units("/// Hertz stiffness K_n [q²/d⁴], damping α [1/d]"),
        [("Hertz constant K_n", "q²/d⁴".to_string()), ("screening α", "1/d".to_string())]
    );
    assert_eq!(units("U_field = −E · P [q^2/d]"), [("energy U, U_elas, U_elec, U_field", "q²/d".to_string())]);
    assert_eq!(
        units("kn=1, alpha=0.1): positions N × 2 [d], box side L [d]"),
        [
            ("length r, L, diameter d_i, R_c, displacement u", "d".to_string()),
            ("length r, L, diameter d_i, R_c, displacement u", "d".to_string())
        ]
    );
    assert_eq!(
        units("/// Coulomb cutoff R_c \\[d\\]."),
        [("length r, L, diameter d_i, R_c, displacement u", "d".to_string())]
    );
    assert_eq!(units("kn = 2e4   # K_n in units of q²/d"), [("Hertz constant K_n", "q²/d".to_string())]);
    assert_eq!(units("polarization [q d]"), [("polarization P^α, \\|P\\|", "qd".to_string())]);
    assert_eq!(units("Polarization [q/length]."), [("polarization P^α, \\|P\\|", "q/length".to_string())]);
    // Not units: an index, an attribute, a slice pattern, a note in brackets.
    assert!(units("row_start[q + 1] += x; #[arg(long)] [d] => 1; u [d/d: unit norm]").is_empty());
    // A wrong unit is seen as wrong.
    let table = model_units(Path::new(env!("CARGO_MANIFEST_DIR")));
    let (quantity, unit) = &units("K_n [q²/d]")[0];
    assert_ne!(unit, &table[*quantity]);
}
