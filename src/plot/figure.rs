//! A plot as plain data: what is drawn, where and in which colour, before any
//! pixels exist. Builders produce a [`Figure`]; the renderer only draws it.

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mark {
    /// A polyline through the points.
    Line,
    /// A line that holds each value until the next point (piecewise constant).
    Step,
    /// One dot per point.
    Dots,
    /// A filled band from `lo` to `hi`, with `y` (the centre) as a line.
    Band,
    /// One dot per point with a vertical interval from `lo` to `hi`,
    /// connected by a thin line.
    Interval,
    /// Heatmap cells centred at (x, y), coloured by `value` and labelled with it.
    Cells,
}

/// One point of a series. `lo`/`hi` are used by bands and intervals, `value`
/// by heatmap cells.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    /// Abscissa (a category index on a categorical axis).
    pub x: f64,
    /// Ordinate (a category index on a categorical axis).
    pub y: f64,
    /// Lower end of a band or interval.
    pub lo: Option<f64>,
    /// Upper end of a band or interval.
    pub hi: Option<f64>,
    /// The value of a heatmap cell.
    pub value: Option<f64>,
}

impl Point {
    /// A plain (x, y) point.
    pub fn xy(x: f64, y: f64) -> Point {
        Point {
            x,
            y,
            lo: None,
            hi: None,
            value: None,
        }
    }

    /// A point with an interval [lo, hi] around y.
    pub fn span(x: f64, y: f64, lo: f64, hi: f64) -> Point {
        Point {
            x,
            y,
            lo: Some(lo),
            hi: Some(hi),
            value: None,
        }
    }

    /// A heatmap cell at (x, y) with a value.
    pub fn cell(x: f64, y: f64, value: f64) -> Point {
        Point {
            x,
            y,
            lo: None,
            hi: None,
            value: Some(value),
        }
    }
}

/// One series of a figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// A name that identifies the series (for tests and diagnostics).
    pub name: String,
    /// The legend entry, or `None` to leave the series out of the legend.
    pub legend: Option<String>,
    /// How it is drawn.
    pub mark: Mark,
    /// Palette index (task i uses colour i).
    pub colour: usize,
    /// Draw lines dashed.
    pub dashed: bool,
    /// The points, in drawing order.
    pub points: Vec<Point>,
}

impl Series {
    /// A series with a legend entry equal to its name.
    pub fn new(name: impl Into<String>, mark: Mark, colour: usize, points: Vec<Point>) -> Series {
        let name = name.into();
        Series {
            legend: Some(name.clone()),
            name,
            mark,
            colour,
            dashed: false,
            points,
        }
    }

    /// Set the legend entry (`None` hides the series from the legend).
    pub fn with_legend(mut self, legend: Option<String>) -> Series {
        self.legend = legend;
        self
    }

    /// Draw dashed.
    pub fn dashed(mut self) -> Series {
        self.dashed = true;
        self
    }
}

/// One axis: its label, its range and, for a categorical axis, the category
/// names at positions 0, 1, 2, ...
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Label, with units.
    pub label: String,
    /// Drawn range (lo, hi).
    pub range: (f64, f64),
    /// Category names (position i is category i), or `None` for a numeric axis.
    pub categories: Option<Vec<String>>,
}

impl Axis {
    /// A numeric axis.
    pub fn numeric(label: impl Into<String>, lo: f64, hi: f64) -> Axis {
        let (lo, hi) = if lo.is_finite() && hi.is_finite() && hi > lo {
            (lo, hi)
        } else if lo.is_finite() {
            (lo - 0.5, lo + 0.5)
        } else {
            (0.0, 1.0)
        };
        Axis {
            label: label.into(),
            range: (lo, hi),
            categories: None,
        }
    }

    /// A categorical axis: category i sits at position i.
    pub fn categorical(label: impl Into<String>, categories: Vec<String>) -> Axis {
        let n = categories.len().max(1) as f64;
        Axis {
            label: label.into(),
            range: (-0.5, n - 0.5),
            categories: Some(categories),
        }
    }
}

/// The colour scale of a heatmap.
#[derive(Debug, Clone, PartialEq)]
pub struct ColourBar {
    /// What the colour stands for.
    pub label: String,
    /// Value at the low end.
    pub min: f64,
    /// Value at the high end.
    pub max: f64,
}

/// A complete plot.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// Title (names the sweep and the cell).
    pub title: String,
    /// Horizontal axis.
    pub x: Axis,
    /// Vertical axis.
    pub y: Axis,
    /// Series in drawing order (bands first so that lines lie on top).
    pub series: Vec<Series>,
    /// Colour scale, for heatmaps.
    pub colour_bar: Option<ColourBar>,
    /// Extra lines for the legend panel (for example how a band is computed).
    pub notes: Vec<String>,
}

impl Figure {
    /// The series drawn with a given mark.
    pub fn series_with(&self, mark: Mark) -> impl Iterator<Item = &Series> {
        self.series.iter().filter(move |s| s.mark == mark)
    }

    /// Total number of points over all series.
    pub fn n_points(&self) -> usize {
        self.series.iter().map(|s| s.points.len()).sum()
    }

    /// The series with a given name.
    pub fn series_named(&self, name: &str) -> Option<&Series> {
        self.series.iter().find(|s| s.name == name)
    }
}
