//! Text on bitmaps with each glyph where the font puts it.
//!
//! plotters 0.3.7 rasterises text through ab_glyph but drops each glyph's
//! left side bearing (it places the glyph's ink box, not its origin, at the
//! pen position) and truncates the pen to whole pixels per glyph, so letters
//! drift apart or together by a pixel or two ("tim e"). [`Glyphs`] wraps a
//! backend and draws text itself: the same layout box and anchors as
//! plotters (so the placement of every label is unchanged), with each glyph
//! positioned at its fractional pen position and drawn from its outline's
//! pixel bounds. Every other drawing call goes to the wrapped backend.

use crate::error::{Error, Result};
use ab_glyph::{point, Font, FontRef, ScaleFont};
use plotters_backend::text_anchor::{HPos, VPos};
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingBackend, DrawingErrorKind,
};
use std::sync::OnceLock;

/// The bundled font as ab_glyph reads it.
fn font() -> Result<&'static FontRef<'static>> {
    static FONT: OnceLock<Option<FontRef<'static>>> = OnceLock::new();
    FONT.get_or_init(|| FontRef::try_from_slice(super::font::DEJAVU_SANS).ok())
        .as_ref()
        .ok_or_else(|| Error::invalid("font", "the bundled DejaVu Sans font could not be loaded"))
}

/// A backend whose text is drawn with correct glyph placement.
pub struct Glyphs<B> {
    inner: B,
    font: &'static FontRef<'static>,
}

impl<B> Glyphs<B> {
    /// Wrap `inner`.
    ///
    /// # Errors
    /// The bundled font cannot be parsed (a broken build).
    pub fn new(inner: B) -> Result<Glyphs<B>> {
        Ok(Glyphs {
            inner,
            font: font()?,
        })
    }
}

/// The pixels of `text` at `size` px (the scale plotters gives ab_glyph), pen
/// starting at x = 0 with the baseline at y = size / 2 (where plotters puts
/// it), as (x, y, coverage).
pub fn rasterize(font: &FontRef<'_>, size: f32, text: &str, mut pixel: impl FnMut(i32, i32, f32)) {
    let scaled = font.as_scaled(size);
    let mut pen = 0f32;
    let mut prev = None;
    for c in text.chars() {
        let id = scaled.glyph_id(c);
        if let Some(p) = prev {
            pen += scaled.kern(p, id);
        }
        let glyph = id.with_scale_and_position(size, point(pen, size / 2.0));
        if let Some(outline) = font.outline_glyph(glyph) {
            let b = outline.px_bounds();
            let (x0, y0) = (b.min.x as i32, b.min.y as i32);
            outline.draw(|x, y, cov| pixel(x0 + x as i32, y0 + y as i32, cov));
        }
        pen += scaled.h_advance(id);
        prev = Some(id);
    }
}

impl<B: DrawingBackend> DrawingBackend for Glyphs<B> {
    type ErrorType = B::ErrorType;

    fn get_size(&self) -> (u32, u32) {
        self.inner.get_size()
    }

    fn ensure_prepared(&mut self) -> std::result::Result<(), DrawingErrorKind<B::ErrorType>> {
        self.inner.ensure_prepared()
    }

    fn present(&mut self) -> std::result::Result<(), DrawingErrorKind<B::ErrorType>> {
        self.inner.present()
    }

    fn draw_pixel(
        &mut self,
        point: BackendCoord,
        color: BackendColor,
    ) -> std::result::Result<(), DrawingErrorKind<B::ErrorType>> {
        self.inner.draw_pixel(point, color)
    }

    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> std::result::Result<(), DrawingErrorKind<B::ErrorType>> {
        self.inner.draw_line(from, to, style)
    }

    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> std::result::Result<(), DrawingErrorKind<B::ErrorType>> {
        self.inner.draw_rect(upper_left, bottom_right, style, fill)
    }

    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> std::result::Result<(), DrawingErrorKind<B::ErrorType>> {
        self.inner.draw_path(path, style)
    }

    fn draw_circle<S: BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> std::result::Result<(), DrawingErrorKind<B::ErrorType>> {
        self.inner.draw_circle(center, radius, style, fill)
    }

    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> std::result::Result<(), DrawingErrorKind<B::ErrorType>> {
        self.inner.fill_polygon(vert, style)
    }

    fn blit_bitmap(
        &mut self,
        pos: BackendCoord,
        size: (u32, u32),
        src: &[u8],
    ) -> std::result::Result<(), DrawingErrorKind<B::ErrorType>> {
        self.inner.blit_bitmap(pos, size, src)
    }

    fn draw_text<TStyle: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &TStyle,
        pos: BackendCoord,
    ) -> std::result::Result<(), DrawingErrorKind<B::ErrorType>> {
        let color = style.color();
        if color.alpha == 0.0 {
            return Ok(());
        }
        // plotters' layout box and anchoring, as its default draw_text.
        let ((min_x, min_y), (max_x, max_y)) = style
            .layout_box(text)
            .map_err(|e| DrawingErrorKind::FontError(Box::new(e)))?;
        let (width, height) = (max_x - min_x, max_y - min_y);
        let dx = match style.anchor().h_pos {
            HPos::Left => 0,
            HPos::Right => -width,
            HPos::Center => -width / 2,
        };
        let dy = match style.anchor().v_pos {
            VPos::Top => 0,
            VPos::Center => -height / 2,
            VPos::Bottom => -height,
        };
        let trans = style.transform();
        let (w, h) = self.get_size();
        let mut result = Ok(());
        let inner = &mut self.inner;
        rasterize(self.font, style.size() as f32, text, |x, y, cov| {
            if result.is_err() {
                return;
            }
            let (x, y) = trans.transform(x + dx - min_x, y + dy - min_y);
            let (x, y) = (pos.0 + x, pos.1 + y);
            if x >= 0 && x < w as i32 && y >= 0 && y < h as i32 {
                result = inner.draw_pixel((x, y), color.mix(f64::from(cov)));
            }
        });
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The runs of inked columns of a rendering, left to right.
    fn ink_runs(text: &str, size: f32) -> Vec<(i32, i32)> {
        let mut cols = std::collections::BTreeSet::new();
        rasterize(font().unwrap(), size, text, |x, _, cov| {
            if cov > 0.25 {
                cols.insert(x);
            }
        });
        let mut runs: Vec<(i32, i32)> = Vec::new();
        for x in cols {
            match runs.last_mut() {
                Some(r) if r.1 + 1 == x => r.1 = x,
                _ => runs.push((x, x)),
            }
        }
        runs
    }

    #[test]
    fn each_glyph_starts_at_its_pen_position_plus_its_bearing() {
        let f = font().unwrap();
        let size = 40.0;
        let s = f.as_scaled(size);
        let text = "time";
        let runs = ink_runs(text, size);
        assert_eq!(runs.len(), 4, "one run of ink per letter: {runs:?}");
        let mut pen = 0f32;
        let mut prev = None;
        for (c, run) in text.chars().zip(&runs) {
            let id = s.glyph_id(c);
            if let Some(p) = prev {
                pen += s.kern(p, id);
            }
            let ink = pen + s.h_side_bearing(id);
            assert!(
                (run.0 as f32 - ink).abs() <= 1.0,
                "'{c}': ink starts at {} px, the pen plus the bearing is {ink:.2} px",
                run.0
            );
            pen += s.h_advance(id);
            prev = Some(id);
        }
        // The bearing matters: 'm' in DejaVu Sans starts well right of its pen.
        let m = s.glyph_id('m');
        assert!(s.h_side_bearing(m) > 2.0, "{}", s.h_side_bearing(m));
    }

    #[test]
    fn the_gaps_between_letters_follow_the_font() {
        // Between the ink of two letters lies the right bearing of the first
        // and the left bearing of the second: in "me" about 1/7 em, not the
        // bearing of 'm' more or less (plotters 0.3.7 drops the bearings).
        let f = font().unwrap();
        let size = 40.0;
        let s = f.as_scaled(size);
        let runs = ink_runs("me", size);
        assert_eq!(runs.len(), 2, "{runs:?}");
        let (m, e) = (s.glyph_id('m'), s.glyph_id('e'));
        let m_ink_end = s.h_advance(m) - right_bearing(f, size, 'm');
        let expect = s.h_advance(m) + s.kern(m, e) + s.h_side_bearing(e) - m_ink_end;
        let got = (runs[1].0 - runs[0].1 - 1) as f32;
        assert!(
            (got - expect).abs() <= 1.5,
            "gap {got} px, font says {expect:.2} px"
        );
    }

    /// The right side bearing of `c` at `size` px: advance minus the ink's
    /// right edge.
    fn right_bearing(f: &FontRef<'_>, size: f32, c: char) -> f32 {
        let s = f.as_scaled(size);
        let id = s.glyph_id(c);
        let g = id.with_scale_and_position(size, point(0.0, 0.0));
        let b = f.outline_glyph(g).unwrap().px_bounds();
        s.h_advance(id) - b.max.x
    }
}
