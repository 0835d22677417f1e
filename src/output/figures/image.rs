//! A drawing as image files: PNG (drawn in memory, encoded by the `png` crate) and SVG, with the
//! bundled DejaVu Sans font (`assets/fonts/`), so text renders on any machine.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::FigureError;
use super::draw::Drawable;

/// DejaVu Sans (Bitstream Vera licence, `assets/fonts/LICENSE-DejaVu`).
static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

/// Registers the bundled font as `sans-serif` (once).
pub(crate) fn install_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .unwrap_or_else(|_| panic!("the bundled font is a valid TrueType font"));
    });
}

/// Draws `what` at `size` pixels as `dir/<name>.png` (drawn in memory, encoded by the `png`
/// crate) and `dir/<name>.svg`, with the bundled font; makes `dir`.
pub fn render_files(
    what: &impl Drawable,
    name: &str,
    size: (u32, u32),
    dir: &Path,
) -> Result<[PathBuf; 2], FigureError> {
    install_font();
    std::fs::create_dir_all(dir).map_err(|source| FigureError::Read {
        file: dir.to_path_buf(),
        source,
    })?;
    let png = dir.join(format!("{name}.png"));
    let svg = dir.join(format!("{name}.svg"));
    let err = |file: &Path| {
        let file = file.to_path_buf();
        move |why: String| FigureError::Draw { file, why }
    };
    let mut rgb = vec![255u8; size.0 as usize * size.1 as usize * 3];
    what.draw_on(BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area())
        .map_err(err(&png))?;
    write_png(&png, size, &rgb).map_err(err(&png))?;
    what.draw_on(SVGBackend::new(&svg, size).into_drawing_area())
        .map_err(err(&svg))?;
    Ok([png, svg])
}

/// `rgb` (8-bit RGB, row-major, `size` pixels) as a PNG file.
fn write_png(file: &Path, size: (u32, u32), rgb: &[u8]) -> Result<(), String> {
    let f = std::fs::File::create(file).map_err(|e| e.to_string())?;
    let mut e = png::Encoder::new(std::io::BufWriter::new(f), size.0, size.1);
    e.set_color(png::ColorType::Rgb);
    e.set_depth(png::BitDepth::Eight);
    e.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
    let mut w = e.write_header().map_err(|e| e.to_string())?;
    w.write_image_data(rgb).map_err(|e| e.to_string())?;
    w.finish().map_err(|e| e.to_string())
}
