//! `chargran study example [NAME]`: the study files bundled with the program.

use crate::study::examples::{example, read_example, EXAMPLES};
use crate::Result;

/// Print a bundled study file (`paper` is the one `reproduce` runs); without NAME, list them.
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct ExampleArgs {
    /// The bundled study's name.
    pub name: Option<String>,
}

/// Run `study example`: the bundled study file's text, or the list of bundled studies.
pub(crate) fn run(cmd: &ExampleArgs) -> Result<String> {
    match cmd.name.as_deref() {
        None => Ok(EXAMPLES.iter().map(|e| format!("{:<16}{}\n", e.name, e.about)).collect()),
        // Read first: the refusal of an unknown name lists the bundled ones.
        Some(name) => read_example(name).map(|_| example(name).expect("read").text.to_string()),
    }
}
