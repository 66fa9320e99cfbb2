//! The bundled font (DejaVu Sans, see assets/fonts/LICENSE-DejaVu.txt), so
//! that text renders the same on every machine without any system font.

use crate::error::{Error, Result};
use plotters::style::FontStyle;
use std::sync::OnceLock;

/// The family name every text style of the plots uses.
pub const FAMILY: &str = "sans-serif";

pub(crate) static DEJAVU_SANS: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Register the bundled font with plotters (once per process).
///
/// # Errors
/// The embedded font cannot be parsed (a broken build).
pub fn register() -> Result<()> {
    static DONE: OnceLock<bool> = OnceLock::new();
    let ok = *DONE.get_or_init(|| {
        plotters::style::register_font(FAMILY, FontStyle::Normal, DEJAVU_SANS).is_ok()
            && plotters::style::register_font("DejaVu Sans", FontStyle::Normal, DEJAVU_SANS).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(Error::invalid(
            "font",
            "the bundled DejaVu Sans font could not be loaded",
        ))
    }
}
