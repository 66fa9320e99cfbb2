//! Drawing a [`Figure`] with plotters, to PNG or SVG. The layout: the title
//! on top, the chart on the left, a panel on the right with the legend (and
//! the colour bar of a heatmap) and the figure's notes.

use super::figure::{Axis, Figure, Mark, Series};
use super::font::{self, FAMILY};
use super::glyphs::Glyphs;
use crate::error::{Error, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;

/// Output formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Portable Network Graphics (raster).
    Png,
    /// Scalable Vector Graphics.
    Svg,
}

impl Format {
    /// The format of a file name, from its extension.
    ///
    /// # Errors
    /// Any extension other than .png and .svg.
    pub fn of(path: &Path) -> Result<Format> {
        match path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .as_deref()
        {
            Some("png") => Ok(Format::Png),
            Some("svg") => Ok(Format::Svg),
            Some(other) => Err(Error::invalid(
                "--out",
                format!(
                    "{}: unknown extension `.{other}`; use .png or .svg",
                    path.display()
                ),
            )),
            None => Err(Error::invalid(
                "--out",
                format!("{}: no extension; use .png or .svg", path.display()),
            )),
        }
    }
}

/// Colours of tasks and series (task i gets colour i): ten strong colours,
/// then their light variants, so that up to 20 tasks are told apart.
const PALETTE: [(u8, u8, u8); 20] = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
    (174, 199, 232),
    (255, 187, 120),
    (152, 223, 138),
    (255, 152, 150),
    (197, 176, 213),
    (196, 156, 148),
    (247, 182, 210),
    (199, 199, 199),
    (219, 219, 141),
    (158, 218, 229),
];

/// The colour of palette entry `i`.
pub fn colour(i: usize) -> RGBColor {
    let (r, g, b) = PALETTE[i % PALETTE.len()];
    RGBColor(r, g, b)
}

/// A perceptually ordered colour map (dark violet to yellow) at t in [0, 1].
pub fn colour_map(t: f64) -> RGBColor {
    const STOPS: [(u8, u8, u8); 5] = [
        (68, 1, 84),
        (59, 82, 139),
        (33, 145, 140),
        (94, 201, 98),
        (253, 231, 37),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let s = t * (STOPS.len() - 1) as f64;
    let i = (s.floor() as usize).min(STOPS.len() - 2);
    let f = s - i as f64;
    let lerp = |a: u8, b: u8| (a as f64 + f * (b as f64 - a as f64)).round() as u8;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    RGBColor(lerp(a.0, b.0), lerp(a.1, b.1), lerp(a.2, b.2))
}

/// A value as short text (three significant digits).
pub fn fmt_value(v: f64) -> String {
    if !v.is_finite() {
        return "n/a".into();
    }
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if a >= 1000.0 {
        format!("{v:.0}")
    } else {
        let decimals = (2 - a.log10().floor() as i32).max(0) as usize;
        format!("{v:.decimals$}")
    }
}

/// Tick positions for a numeric range: multiples of 1, 2 or 5 times a power
/// of ten, about `target` of them.
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> (Vec<f64>, usize) {
    let span = (hi - lo).abs().max(1e-12);
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let decimals = if step < 1.0 {
        (-step.log10().floor()) as usize
    } else {
        0
    };
    let first = (lo / step).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    let ticks = (first..=last).map(|k| k as f64 * step).collect();
    (ticks, decimals)
}

/// Formats a tick value as its label.
type TickFormatter = Box<dyn Fn(&f64) -> String>;

fn ticks(axis: &Axis) -> (Vec<f64>, TickFormatter) {
    match &axis.categories {
        Some(c) => {
            let cats = c.clone();
            (
                (0..c.len()).map(|i| i as f64).collect(),
                Box::new(move |v: &f64| {
                    let i = v.round();
                    if i >= 0.0 && (i as usize) < cats.len() && (v - i).abs() < 1e-6 {
                        cats[i as usize].clone()
                    } else {
                        String::new()
                    }
                }),
            )
        }
        None => {
            let (t, d) = nice_ticks(axis.range.0, axis.range.1, 8);
            (t, Box::new(move |v: &f64| format!("{v:.d$}")))
        }
    }
}

/// A numeric coordinate with given tick positions (and no light mesh lines).
struct TickAxis {
    lo: f64,
    hi: f64,
    ticks: Vec<f64>,
}

impl Ranged for TickAxis {
    type FormatOption = plotters::coord::ranged1d::DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        let f = (value - self.lo) / (self.hi - self.lo);
        let px = limit.0 as f64 + f * (limit.1 - limit.0) as f64;
        px.round().clamp(-1e6, 1e6) as i32
    }

    fn key_points<Hint: plotters::coord::ranged1d::KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            Vec::new()
        } else {
            self.ticks.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.lo..self.hi
    }
}

const WIDTH: u32 = 820;
const HEIGHT: u32 = 560;
const ROW: i32 = 22;

fn legend_entries(fig: &Figure) -> Vec<&Series> {
    fig.series.iter().filter(|s| s.legend.is_some()).collect()
}

/// The canvas size and the width of the side panel.
fn layout(fig: &Figure) -> (u32, u32, u32) {
    let entries = legend_entries(fig);
    let longest = entries
        .iter()
        .filter_map(|s| s.legend.as_ref())
        .chain(fig.notes.iter())
        .map(|s| s.chars().count())
        .max()
        .unwrap_or(0);
    let side = if fig.colour_bar.is_some() {
        (longest as u32 * 8 + 30).clamp(190, 420)
    } else {
        (longest as u32 * 8 + 60).clamp(180, 460)
    };
    let rows = entries.len() as u32 + fig.notes.len() as u32;
    let height =
        HEIGHT.max(90 + rows * ROW as u32 + if fig.colour_bar.is_some() { 340 } else { 0 });
    (WIDTH + side, height, side)
}

fn render_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::io(
        path,
        std::io::Error::other(format!("drawing the plot: {e}")),
    )
}

/// Draw a figure into a file; the format follows the extension. The file
/// appears complete or not at all.
///
/// # Errors
/// Unknown extension, I/O failures.
pub fn render(fig: &Figure, path: &Path) -> Result<()> {
    let format = Format::of(path)?;
    font::register()?;
    let (w, h, side) = layout(fig);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    match format {
        Format::Png => {
            let tmp = path.with_file_name(format!(".{name}.{}.tmp.png", std::process::id()));
            // A folder that takes no file fails here, with the system's
            // error and the requested name (the backend's error at the end
            // of the drawing prints as a debug dump).
            std::fs::File::create(&tmp).map_err(|e| Error::io(path, e))?;
            let drawn = (|| {
                // Text through `Glyphs`: plotters' own bitmap text misplaces glyphs.
                let root = Glyphs::new(BitMapBackend::new(&tmp, (w, h)))?.into_drawing_area();
                draw(&root, fig, side).map_err(|e| render_err(path, e))?;
                root.present().map_err(|e| render_err(path, e))
            })();
            if let Err(e) = drawn {
                // A failed drawing leaves no temporary file behind.
                let _ = std::fs::remove_file(&tmp);
                return Err(e);
            }
            std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
        }
        Format::Svg => {
            let mut text = String::new();
            {
                let root = SVGBackend::with_string(&mut text, (w, h)).into_drawing_area();
                draw(&root, fig, side).map_err(|e| render_err(path, e))?;
                root.present().map_err(|e| render_err(path, e))?;
            }
            crate::output::write_atomic(path, text.as_bytes())
        }
    }
}

type DrawResult<DB> =
    std::result::Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

fn text_style(size: f64) -> TextStyle<'static> {
    TextStyle::from((FAMILY, size).into_font())
}

fn clamp_to(v: f64, r: (f64, f64)) -> f64 {
    v.clamp(r.0.min(r.1), r.0.max(r.1))
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
    side: u32,
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let (w, _) = root.dim_in_pixel();
    let chars = fig.title.chars().count().max(1) as f64;
    let title_size = (22.0f64).min((w as f64 - 30.0) / (0.56 * chars)).max(11.0);
    let body = root.titled(&fig.title, text_style(title_size))?;
    let (bw, _) = body.dim_in_pixel();
    let (main, panel) = body.split_horizontally(bw.saturating_sub(side));
    let (xt, xf) = ticks(&fig.x);
    let (yt, yf) = ticks(&fig.y);
    let xr = fig.x.range;
    let yr = fig.y.range;
    let mut chart = ChartBuilder::on(&main)
        .margin(12)
        .margin_right(24)
        .x_label_area_size(58)
        .y_label_area_size(y_label_area(&fig.y))
        .build_cartesian_2d(
            TickAxis {
                lo: xr.0,
                hi: xr.1,
                ticks: xt,
            },
            TickAxis {
                lo: yr.0,
                hi: yr.1,
                ticks: yt,
            },
        )?;
    let heat = fig.series.iter().any(|s| s.mark == Mark::Cells);
    {
        let mut mesh = chart.configure_mesh();
        mesh.x_desc(fig.x.label.as_str())
            .y_desc(fig.y.label.as_str())
            .x_label_formatter(&xf)
            .y_label_formatter(&yf)
            .label_style(text_style(15.0))
            .axis_desc_style(text_style(17.0))
            .bold_line_style(BLACK.mix(0.12));
        if heat {
            mesh.disable_mesh();
        }
        mesh.draw()?;
    }
    let bar = fig.colour_bar.as_ref().map(|b| (b.min, b.max));
    for s in &fig.series {
        let c = colour(s.colour);
        let pts: Vec<(f64, f64)> = s.points.iter().map(|p| (p.x, clamp_to(p.y, yr))).collect();
        match s.mark {
            Mark::Line | Mark::Step => {
                let path = if s.mark == Mark::Step {
                    step_path(&pts)
                } else {
                    pts
                };
                if s.dashed {
                    chart.draw_series(DashedLineSeries::new(path, 9, 6, c.stroke_width(2)))?;
                } else {
                    chart.draw_series(LineSeries::new(path, c.stroke_width(2)))?;
                }
            }
            Mark::Dots => {
                chart.draw_series(pts.iter().map(|&p| Circle::new(p, 2, c.filled())))?;
            }
            Mark::Band => {
                let mut poly: Vec<(f64, f64)> = s
                    .points
                    .iter()
                    .map(|p| (p.x, clamp_to(p.hi.unwrap_or(p.y), yr)))
                    .collect();
                poly.extend(
                    s.points
                        .iter()
                        .rev()
                        .map(|p| (p.x, clamp_to(p.lo.unwrap_or(p.y), yr))),
                );
                if !poly.is_empty() {
                    chart.draw_series(std::iter::once(Polygon::new(poly, c.mix(0.25).filled())))?;
                }
            }
            Mark::Interval => {
                let cap = 0.012 * (xr.1 - xr.0);
                if pts.len() > 1 {
                    chart.draw_series(LineSeries::new(pts.clone(), c.stroke_width(1)))?;
                }
                for p in &s.points {
                    let lo = clamp_to(p.lo.unwrap_or(p.y), yr);
                    let hi = clamp_to(p.hi.unwrap_or(p.y), yr);
                    chart.draw_series(std::iter::once(PathElement::new(
                        vec![
                            (p.x - cap, lo),
                            (p.x + cap, lo),
                            (p.x, lo),
                            (p.x, hi),
                            (p.x - cap, hi),
                            (p.x + cap, hi),
                        ],
                        c.stroke_width(2),
                    )))?;
                }
                chart.draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.filled())))?;
            }
            Mark::Cells => {
                let (min, max) = bar.unwrap_or((0.0, 1.0));
                let (pw, _) = chart.plotting_area().dim_in_pixel();
                let nx = fig
                    .x
                    .categories
                    .as_ref()
                    .map(|c| c.len())
                    .unwrap_or(1)
                    .max(1);
                let size = ((pw as f64 / nx as f64) / 5.0).clamp(10.0, 17.0);
                for p in &s.points {
                    let v = p.value.unwrap_or(f64::NAN);
                    let t = if max > min {
                        (v - min) / (max - min)
                    } else {
                        0.5
                    };
                    let fill = if v.is_finite() {
                        colour_map(t)
                    } else {
                        RGBColor(210, 210, 210)
                    };
                    chart.draw_series(std::iter::once(Rectangle::new(
                        [(p.x - 0.48, p.y - 0.48), (p.x + 0.48, p.y + 0.48)],
                        fill.filled(),
                    )))?;
                    let lum = 0.299 * fill.0 as f64 + 0.587 * fill.1 as f64 + 0.114 * fill.2 as f64;
                    let ink = if lum < 128.0 { WHITE } else { BLACK };
                    let style = text_style(size)
                        .color(&ink)
                        .pos(Pos::new(HPos::Center, VPos::Center));
                    chart.draw_series(std::iter::once(Text::new(
                        fmt_value(v),
                        (p.x, p.y),
                        style,
                    )))?;
                }
            }
        }
    }
    draw_panel(&panel, fig)
}

/// Room for the y tick labels and the axis title.
fn y_label_area(axis: &Axis) -> u32 {
    let longest = axis
        .categories
        .as_ref()
        .map(|c| c.iter().map(|s| s.chars().count()).max().unwrap_or(0))
        .unwrap_or(5) as u32;
    (longest * 9 + 40).clamp(80, 260)
}

fn step_path(pts: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(pts.len() * 2);
    for (k, &p) in pts.iter().enumerate() {
        if k > 0 {
            out.push((p.0, pts[k - 1].1));
        }
        out.push(p);
    }
    out
}

fn draw_panel<DB: DrawingBackend>(panel: &DrawingArea<DB, Shift>, fig: &Figure) -> DrawResult<DB> {
    let mut y: i32 = 24;
    let left = 8;
    let text = text_style(14.0).pos(Pos::new(HPos::Left, VPos::Center));
    if let Some(b) = &fig.colour_bar {
        panel.draw(&Text::new(b.label.clone(), (left, y), text.clone()))?;
        y += 16;
        let (top, height, bw) = (y, 300, 28);
        let strips = 100;
        for k in 0..strips {
            let t = 1.0 - k as f64 / (strips - 1) as f64;
            let y0 = top + k * height / strips;
            let y1 = top + (k + 1) * height / strips;
            panel.draw(&Rectangle::new(
                [(left + 4, y0), (left + 4 + bw, y1)],
                colour_map(t).filled(),
            ))?;
        }
        panel.draw(&Rectangle::new(
            [(left + 4, top), (left + 4 + bw, top + height)],
            BLACK.stroke_width(1),
        ))?;
        for (f, v) in [(0.0, b.max), (0.5, 0.5 * (b.min + b.max)), (1.0, b.min)] {
            let yy = top + (f * height as f64) as i32;
            panel.draw(&PathElement::new(
                vec![(left + 4 + bw, yy), (left + 10 + bw, yy)],
                BLACK.stroke_width(1),
            ))?;
            panel.draw(&Text::new(fmt_value(v), (left + 14 + bw, yy), text.clone()))?;
        }
        y = top + height + 30;
    }
    for s in legend_entries(fig) {
        let c = colour(s.colour);
        let (x0, x1) = (left, left + 30);
        let xm = (x0 + x1) / 2;
        match s.mark {
            Mark::Line if s.dashed => {
                panel.draw(&PathElement::new(
                    vec![(x0, y), (x0 + 11, y)],
                    c.stroke_width(2),
                ))?;
                panel.draw(&PathElement::new(
                    vec![(x0 + 19, y), (x1, y)],
                    c.stroke_width(2),
                ))?;
            }
            Mark::Line => {
                panel.draw(&PathElement::new(vec![(x0, y), (x1, y)], c.stroke_width(2)))?;
            }
            Mark::Step => {
                panel.draw(&PathElement::new(
                    vec![(x0, y + 5), (xm, y + 5), (xm, y - 5), (x1, y - 5)],
                    c.stroke_width(2),
                ))?;
            }
            Mark::Dots => {
                panel.draw(&Circle::new((xm, y), 3, c.filled()))?;
            }
            Mark::Band => {
                panel.draw(&Rectangle::new(
                    [(x0, y - 7), (x1, y + 7)],
                    c.mix(0.25).filled(),
                ))?;
                panel.draw(&PathElement::new(vec![(x0, y), (x1, y)], c.stroke_width(1)))?;
            }
            Mark::Interval => {
                panel.draw(&PathElement::new(
                    vec![(xm, y - 8), (xm, y + 8)],
                    c.stroke_width(2),
                ))?;
                panel.draw(&Circle::new((xm, y), 4, c.filled()))?;
            }
            Mark::Cells => {
                panel.draw(&Rectangle::new(
                    [(x0, y - 7), (x1, y + 7)],
                    colour_map(0.5).filled(),
                ))?;
            }
        }
        let label = s.legend.clone().unwrap_or_default();
        panel.draw(&Text::new(label, (x1 + 8, y), text.clone()))?;
        y += ROW;
    }
    if !fig.notes.is_empty() {
        y += 6;
        let grey = text_style(13.0)
            .color(&RGBColor(90, 90, 90))
            .pos(Pos::new(HPos::Left, VPos::Center));
        for n in &fig.notes {
            panel.draw(&Text::new(n.clone(), (left, y), grey.clone()))?;
            y += ROW - 4;
        }
    }
    Ok(())
}
