//! The chart font: one TrueType file, read once per process and registered with plotters.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::style::FontStyle;

/// Where the chart font is read from unless `MINDBRIDGE_FONT` names another TrueType file (Debian's
/// `fonts-dejavu-core`, which `scripts/setup` installs).
pub const FONT_PATH: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";
/// The family the font is registered as, and the one the SVGs ask their viewer for.
pub(crate) const FAMILY: &str = "sans-serif";
/// A family that is never registered: text styles use it when there is no font, so that drawing any
/// text by mistake is an error (which the tests would see) rather than silently using a font.
pub(crate) const NO_FONT: &str = "mindbridge-no-font";

/// The font family other pictures drawn with plotters write their text in (e.g. Fig. 2(a) in the
/// harness): the chart font, registered on first use; `None`, after one warning, when there is none.
pub fn text_family() -> Option<&'static str> {
    text_available().then_some(FAMILY)
}

/// Whether the chart font is registered with plotters; loads it on first use, and warns once if it
/// cannot be.
pub(crate) fn text_available() -> bool {
    static LOADED: OnceLock<bool> = OnceLock::new();
    *LOADED.get_or_init(|| {
        let path =
            std::env::var_os("MINDBRIDGE_FONT").map_or_else(|| PathBuf::from(FONT_PATH), PathBuf::from);
        match register(&path) {
            Ok(()) => true,
            Err(e) => {
                tracing::warn!("{e}; charts are drawn without text");
                false
            }
        }
    })
}

/// Registers the TrueType file at `path` as [`FAMILY`]. The bytes are leaked: plotters keeps
/// `&'static` fonts, and this runs once per process.
pub(crate) fn register(path: &Path) -> Result<(), String> {
    let bytes = std::fs::read(path).map_err(|e| {
        format!(
            "cannot read the chart font {}: {e} (install fonts-dejavu-core, as scripts/setup does, \
             or set MINDBRIDGE_FONT to a .ttf file)",
            path.display()
        )
    })?;
    plotters::style::register_font(FAMILY, FontStyle::Normal, Box::leak(bytes.into_boxed_slice())).map_err(
        |_| format!("{} is not a TrueType font (set MINDBRIDGE_FONT to a .ttf file)", path.display()),
    )
}
