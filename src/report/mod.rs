//! Pictures and reports: the configuration picture (the paper's Fig. 1), the paper's figures,
//! the figures of any one run directory (`chargran plot`), and `reproduce`.

pub mod figures;
pub(crate) mod panels;
pub(crate) mod picture;
pub mod plot;
pub(crate) mod reproduce;
pub mod run_figures;
pub(crate) mod summary_figures;

/// The font every figure draws its text with: DejaVu Sans (Bitstream Vera licence,
/// `assets/fonts/LICENSE-DejaVu.txt`), embedded so that figures need no system fonts.
static DEJAVU_SANS: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Register the embedded font as plotters' "sans-serif" (the family every figure asks for).
/// Cheap (the font's tables are only located), so each figure writer calls it first.
pub(crate) fn register_fonts() -> crate::Result<()> {
    plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, DEJAVU_SANS)
        .map_err(|_| crate::Error::InvalidState("the embedded DejaVu Sans font does not parse".into()))
}
