//! The TrueType font of every picture dmat draws. plotters is built without
//! system font discovery, so the first of `DMAT_FONT` and a few usual system
//! paths is loaded (`DMAT_FONT=none`: none); without one, pictures are drawn
//! without text and the caller says so.

use plotters::style::FontStyle;

const FONT_PATHS: [&str; 4] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Registers a font as `sans-serif` once; whether one was found.
pub fn font() -> bool {
    static FOUND: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *FOUND.get_or_init(|| {
        let env = std::env::var("DMAT_FONT").ok();
        if env.as_deref() == Some("none") {
            return false;
        }
        for p in env.iter().map(String::as_str).chain(FONT_PATHS) {
            if let Ok(bytes) = std::fs::read(p) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    })
}
