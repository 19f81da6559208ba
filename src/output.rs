//! Files that results leave the program in: numbered run folders, CSV tables and SVG plots.
//! Used by the run layer (run folders), the calibration report and `demcal show`; knows no
//! physics. Plots show engineering units (MPa, %, mm, ms) converted from the SI data.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// Create the next numbered folder `NNNN-<name>` under `root`.
pub fn next_run_dir(root: &Path, name: &str) -> std::io::Result<PathBuf> {
    std::fs::create_dir_all(root)?;
    let mut highest = 0u32;
    for entry in std::fs::read_dir(root)? {
        let entry = entry?;
        if let Some(n) = entry
            .file_name()
            .to_str()
            .and_then(|s| s.split('-').next())
            .and_then(|s| s.parse::<u32>().ok())
        {
            highest = highest.max(n);
        }
    }
    loop {
        highest += 1;
        let dir = root.join(format!("{highest:04}-{name}"));
        match std::fs::create_dir(&dir) {
            Ok(()) => return Ok(dir),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
}

/// Write a CSV with a header row; numbers in Rust's shortest round-trip exponent form
/// (`2.1e11`), so that a reader gets the stored bits back.
pub fn write_csv(path: &Path, header: &[&str], rows: &[Vec<f64>]) -> std::io::Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    w.write_record(header)?;
    for r in rows {
        w.write_record(r.iter().map(|v| format!("{v:e}")))?;
    }
    w.flush()
}

/// What a plotted quantity is, so that its axis shows a unit a person reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Unit {
    /// A plain number.
    Number,
    /// Stress in Pa, shown in MPa.
    Pascal,
    /// Modulus in Pa, shown in GPa.
    Modulus,
    /// A strain, shown in %.
    Strain,
    /// A time in s, shown in ms.
    Second,
    /// A length in m, shown in mm.
    Metre,
    /// A speed in m/s.
    MetrePerSecond,
    /// An angle in degrees.
    Degree,
}

impl Unit {
    /// The unit of a column named by the program's conventions (`stress_pa`, `time_s`,
    /// `height_m`, `clamp_strain`, `speed_m_per_s`).
    pub fn of_column(name: &str) -> Unit {
        if name.ends_with("_pa") {
            Unit::Pascal
        } else if name.ends_with("_deg") {
            Unit::Degree
        } else if name.ends_with("_m_per_s") {
            Unit::MetrePerSecond
        } else if name.ends_with("_s") {
            Unit::Second
        } else if name.ends_with("_m") {
            Unit::Metre
        } else if name.contains("strain") {
            Unit::Strain
        } else {
            Unit::Number
        }
    }

    /// Display value per SI value.
    pub fn scale(self) -> f64 {
        match self {
            Unit::Pascal => 1e-6,
            Unit::Modulus => 1e-9,
            Unit::Strain => 100.0,
            Unit::Second | Unit::Metre => 1e3,
            Unit::Number | Unit::MetrePerSecond | Unit::Degree => 1.0,
        }
    }

    /// The displayed unit's symbol (`""` for plain numbers).
    pub fn symbol(self) -> &'static str {
        match self {
            Unit::Pascal => "MPa",
            Unit::Modulus => "GPa",
            Unit::Strain => "%",
            Unit::Second => "ms",
            Unit::Metre => "mm",
            Unit::MetrePerSecond => "m/s",
            Unit::Degree => "°",
            Unit::Number => "",
        }
    }
}

/// One axis: what it shows and in which unit.
#[derive(Clone, Debug)]
pub struct Axis {
    /// Quantity, e.g. `stress`.
    pub label: String,
    /// Unit of the data (SI) and of the ticks (engineering).
    pub unit: Unit,
    /// Logarithmic scale (positive data only).
    pub log: bool,
    /// Counts (trials, points): ticks only at whole numbers.
    pub integer: bool,
}

impl Axis {
    /// A linear axis.
    pub fn new(label: impl Into<String>, unit: Unit) -> Self {
        Self {
            label: label.into(),
            unit,
            log: false,
            integer: false,
        }
    }

    /// A linear axis of whole numbers (trial, point, bounce).
    pub fn count(label: impl Into<String>) -> Self {
        Self {
            integer: true,
            ..Self::new(label, Unit::Number)
        }
    }

    fn tick(&self, v: f64) -> String {
        if self.integer {
            if (v - v.round()).abs() < 1e-9 {
                format!("{}", v.round())
            } else {
                String::new()
            }
        } else {
            tick(v)
        }
    }

    /// A logarithmic axis.
    pub fn log(label: impl Into<String>, unit: Unit) -> Self {
        Self {
            log: true,
            ..Self::new(label, unit)
        }
    }

    fn description(&self) -> String {
        match self.unit.symbol() {
            "" => self.label.clone(),
            s => format!("{}, {s}", self.label),
        }
    }
}

/// How a series is drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Style {
    /// A line through the points (simulated curves).
    Line,
    /// Markers only (measured points, targets, trials).
    Points,
    /// A thick black line, in no palette colour: the one curve a plot is about (the
    /// calibrated one among measured ones).
    Emphasis,
    /// A thin grey line: a reference such as a target's modulus.
    Reference,
}

/// One named series of (x, y) points in SI units.
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend entry.
    pub name: String,
    /// Points, SI.
    pub points: Vec<(f64, f64)>,
    /// Line or markers.
    pub style: Style,
}

impl Series {
    /// A line.
    pub fn line(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            style: Style::Line,
        }
    }

    /// The plot's main curve ([`Style::Emphasis`]).
    pub fn emphasis(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            style: Style::Emphasis,
        }
    }

    /// A reference line ([`Style::Reference`]).
    pub fn reference(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            style: Style::Reference,
        }
    }

    /// Markers.
    pub fn points(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            name: name.into(),
            points,
            style: Style::Points,
        }
    }
}

/// A plot: title, axes and series.
#[derive(Clone, Debug)]
pub struct Plot {
    /// Title.
    pub title: String,
    /// Horizontal axis.
    pub x: Axis,
    /// Vertical axis.
    pub y: Axis,
    /// Series, drawn in order (a palette colour each).
    pub series: Vec<Series>,
    /// Where the legend goes: a fixed corner, or (None) the corner where its box hides the
    /// least of the data.
    pub legend: Option<Corner>,
}

/// Layout of a plot panel, px: the margin around the chart, the areas of the x and y axis
/// labels, and the height the caption takes (shared by the drawing and the legend's
/// placement, which needs the plotting area's size).
const MARGIN_PX: u32 = 12;
const X_LABEL_AREA_PX: u32 = 44;
const Y_LABEL_AREA_PX: u32 = 70;
const CAPTION_PX: f64 = 30.0;

/// A corner of the plotting area, for the legend.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Corner {
    /// Upper right (the first choice when several are free).
    UpperRight,
    /// Upper left.
    UpperLeft,
    /// Lower right.
    LowerRight,
    /// Lower left.
    LowerLeft,
}

impl Corner {
    /// In the order they are preferred when they hide equally much.
    const ALL: [Corner; 4] = [
        Corner::UpperRight,
        Corner::UpperLeft,
        Corner::LowerRight,
        Corner::LowerLeft,
    ];

    fn position(self) -> SeriesLabelPosition {
        match self {
            Corner::UpperRight => SeriesLabelPosition::UpperRight,
            Corner::UpperLeft => SeriesLabelPosition::UpperLeft,
            Corner::LowerRight => SeriesLabelPosition::LowerRight,
            Corner::LowerLeft => SeriesLabelPosition::LowerLeft,
        }
    }

    /// Whether the point `(u, v)` of the unit square (the plotting area, `v` upwards) lies
    /// under a box of `width` × `height` (fractions of the area) in this corner.
    fn covers(self, (u, v): (f64, f64), width: f64, height: f64) -> bool {
        let right = u >= 1.0 - width;
        let left = u <= width;
        let upper = v >= 1.0 - height;
        let lower = v <= height;
        match self {
            Corner::UpperRight => right && upper,
            Corner::UpperLeft => left && upper,
            Corner::LowerRight => right && lower,
            Corner::LowerLeft => left && lower,
        }
    }
}

/// The corner where a legend box of `width` × `height` (fractions of the plotting area)
/// covers the fewest samples of the series, each given in the unit square (`v` upwards):
/// points as they are, lines sampled along their segments every 0.5 % of the area, so that
/// a long straight segment counts where it runs and not only at its ends. Ties go to the
/// earlier corner of [`Corner::ALL`].
fn emptiest_corner(series: &[(Style, Vec<(f64, f64)>)], width: f64, height: f64) -> Corner {
    let mut counts = [0usize; 4];
    let mut count = |p: (f64, f64)| {
        for (c, corner) in counts.iter_mut().zip(Corner::ALL) {
            *c += corner.covers(p, width, height) as usize;
        }
    };
    for (style, pts) in series {
        match style {
            Style::Points => pts.iter().copied().for_each(&mut count),
            Style::Line | Style::Emphasis | Style::Reference => {
                if let Some(&first) = pts.first() {
                    count(first);
                }
                for w in pts.windows(2) {
                    let ((u0, v0), (u1, v1)) = (w[0], w[1]);
                    let length = (u1 - u0).hypot(v1 - v0);
                    // At most 400 samples a segment: a segment across the whole area.
                    let samples = (length / 0.005).ceil().clamp(1.0, 400.0) as usize;
                    for k in 1..=samples {
                        let t = k as f64 / samples as f64;
                        count((u0 + t * (u1 - u0), v0 + t * (v1 - v0)));
                    }
                }
            }
        }
    }
    let best = (0..4).min_by_key(|&k| counts[k]).unwrap_or(0);
    Corner::ALL[best]
}

/// Colour-blind-safe palette (Okabe–Ito).
const PALETTE: [RGBColor; 6] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
];

/// A tick label: up to four significant digits, without exponent where that reads well.
fn tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e6).contains(&a) {
        format!("{v:.2e}")
    } else {
        let digits = (3 - a.log10().floor() as i32).clamp(0, 6) as usize;
        let s = format!("{v:.digits$}");
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    }
}

/// The range of finite values, widened to a unit span when empty or a single value, with a
/// small margin.
fn span(values: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite() && (!log || *v > 0.0)) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return if log { (1.0, 10.0) } else { (0.0, 1.0) };
    }
    if log {
        let (lo, hi) = if hi > lo {
            (lo, hi)
        } else {
            (lo / 2.0, hi * 2.0)
        };
        return (lo / 1.5, hi * 1.5);
    }
    if hi <= lo {
        let pad = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
        return (lo - pad, hi + pad);
    }
    let pad = 0.04 * (hi - lo);
    (lo - pad, hi + pad)
}

impl Plot {
    /// A plot with no series yet.
    pub fn new(title: impl Into<String>, x: Axis, y: Axis) -> Self {
        Self {
            title: title.into(),
            x,
            y,
            series: Vec::new(),
            legend: None,
        }
    }

    /// Put the legend in the lower right corner, wherever the data lie.
    pub fn legend_lower_right(mut self) -> Self {
        self.legend = Some(Corner::LowerRight);
        self
    }

    /// Add a series.
    pub fn with(mut self, s: Series) -> Self {
        self.series.push(s);
        self
    }

    /// Write the plot as an SVG file of 800 × 500 px.
    pub fn write_svg(&self, path: &Path) -> std::io::Result<()> {
        write_panels(path, std::slice::from_ref(self))
    }

    /// The finite points of series `k` in display units.
    fn scaled(&self, k: usize) -> Vec<(f64, f64)> {
        let (sx, sy) = (self.x.unit.scale(), self.y.unit.scale());
        self.series[k]
            .points
            .iter()
            .map(|&(x, y)| (x * sx, y * sy))
            .filter(|(x, y)| {
                x.is_finite()
                    && y.is_finite()
                    && (!self.x.log || *x > 0.0)
                    && (!self.y.log || *y > 0.0)
            })
            .collect()
    }

    /// The corner where the legend hides the least of the data `scaled` (each series'
    /// finite points in display units), for the axes' ranges `x` and `y` on `area`. The
    /// legend's size is estimated from its entries (about 20 px a line, 7 px a character, as
    /// plotters draws it) against the plotting area (the panel less the axis label areas,
    /// margins and caption that `draw` gives).
    fn free_corner<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        scaled: &[Vec<(f64, f64)>],
        x: (f64, f64),
        y: (f64, f64),
    ) -> Corner {
        let (w, h) = area.dim_in_pixel();
        let margins = 2.0 * MARGIN_PX as f64;
        let plot_w = (w as f64 - Y_LABEL_AREA_PX as f64 - margins).max(1.0);
        let plot_h = (h as f64 - X_LABEL_AREA_PX as f64 - margins - CAPTION_PX).max(1.0);
        let longest = self.series.iter().map(|s| s.name.chars().count()).max();
        let box_w = (longest.unwrap_or(0) as f64 * 7.0 + 50.0) / plot_w;
        let box_h = (self.series.len() as f64 * 20.0 + 20.0) / plot_h;
        let unit = |v: f64, (lo, hi): (f64, f64), log: bool| {
            if log {
                (v.log10() - lo.log10()) / (hi.log10() - lo.log10())
            } else {
                (v - lo) / (hi - lo)
            }
        };
        let series: Vec<(Style, Vec<(f64, f64)>)> = self
            .series
            .iter()
            .zip(scaled)
            .map(|(s, pts)| {
                let pts = pts
                    .iter()
                    .map(|&(px, py)| (unit(px, x, self.x.log), unit(py, y, self.y.log)));
                (s.style, pts.collect())
            })
            .collect();
        emptiest_corner(&series, box_w, box_h)
    }

    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Result<(), String> {
        let scaled: Vec<Vec<(f64, f64)>> = (0..self.series.len()).map(|k| self.scaled(k)).collect();
        let x = span(scaled.iter().flatten().map(|p| p.0), self.x.log);
        let y = span(scaled.iter().flatten().map(|p| p.1), self.y.log);
        let corner = self
            .legend
            .unwrap_or_else(|| self.free_corner(area, &scaled, x, y));
        let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
        let mut builder = ChartBuilder::on(area);
        builder
            .caption(&self.title, ("sans-serif", 18))
            .margin(MARGIN_PX)
            .x_label_area_size(X_LABEL_AREA_PX)
            .y_label_area_size(Y_LABEL_AREA_PX);
        // The four combinations of linear and log axes are four chart types.
        macro_rules! finish {
            ($chart:expr) => {{
                let mut chart = $chart.map_err(e)?;
                chart
                    .configure_mesh()
                    .x_desc(self.x.description())
                    .y_desc(self.y.description())
                    .x_label_formatter(&|v| self.x.tick(*v))
                    .y_label_formatter(&|v| self.y.tick(*v))
                    .light_line_style(RGBColor(235, 235, 235))
                    .draw()
                    .map_err(e)?;
                // Palette colours go to the plain series in order; the emphasised and the
                // reference ones take black and grey, so no two series share a colour up
                // to six plain ones.
                let mut plain = 0usize;
                for (k, s) in self.series.iter().enumerate() {
                    let colour = PALETTE[plain % PALETTE.len()];
                    plain += matches!(s.style, Style::Line | Style::Points) as usize;
                    let pts = scaled[k].iter().copied();
                    let (line, width) = match s.style {
                        Style::Emphasis => (BLACK, 3),
                        Style::Reference => (RGBColor(130, 130, 130), 1),
                        _ => (colour, 2),
                    };
                    match s.style {
                        Style::Line | Style::Emphasis | Style::Reference => chart
                            .draw_series(LineSeries::new(pts, line.stroke_width(width)))
                            .map_err(e)?
                            .label(&s.name)
                            .legend(move |(x, y)| {
                                PathElement::new(
                                    vec![(x, y), (x + 18, y)],
                                    line.stroke_width(width),
                                )
                            }),
                        Style::Points => chart
                            .draw_series(pts.map(|p| Circle::new(p, 4, colour.filled())))
                            .map_err(e)?
                            .label(&s.name)
                            .legend(move |(x, y)| Circle::new((x + 9, y), 4, colour.filled())),
                    };
                }
                if !self.series.is_empty() {
                    chart
                        .configure_series_labels()
                        .position(corner.position())
                        .background_style(WHITE.mix(0.85))
                        .border_style(BLACK)
                        .draw()
                        .map_err(e)?;
                }
            }};
        }
        match (self.x.log, self.y.log) {
            (false, false) => finish!(builder.build_cartesian_2d(x.0..x.1, y.0..y.1)),
            (false, true) => finish!(builder.build_cartesian_2d(x.0..x.1, (y.0..y.1).log_scale())),
            (true, false) => finish!(builder.build_cartesian_2d((x.0..x.1).log_scale(), y.0..y.1)),
            (true, true) => {
                finish!(builder.build_cartesian_2d((x.0..x.1).log_scale(), (y.0..y.1).log_scale()))
            }
        }
        Ok(())
    }
}

/// Write plots stacked one above the other in one SVG file (800 px wide, 500 px high for
/// one, 300 px more for each further panel).
pub fn write_panels(path: &Path, panels: &[Plot]) -> std::io::Result<()> {
    let height = 500 + 300 * panels.len().saturating_sub(1) as u32;
    let io = |e: String| std::io::Error::other(format!("{}: {e}", path.display()));
    let root = SVGBackend::new(path, (800, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| io(e.to_string()))?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    for (plot, area) in panels.iter().zip(&areas) {
        plot.draw(area).map_err(io)?;
    }
    root.present().map_err(|e| io(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_read_as_engineers_write_them() {
        assert_eq!(tick(0.0), "0");
        assert_eq!(tick(250.0), "250");
        assert_eq!(tick(0.15), "0.15");
        assert_eq!(tick(2.5e-5), "2.50e-5");
        assert_eq!(tick(-12.5), "-12.5");
    }

    #[test]
    fn columns_name_their_units() {
        assert_eq!(Unit::of_column("stress_pa"), Unit::Pascal);
        assert_eq!(Unit::of_column("time_s"), Unit::Second);
        assert_eq!(Unit::of_column("height_m"), Unit::Metre);
        assert_eq!(
            Unit::of_column("impact_speed_m_per_s"),
            Unit::MetrePerSecond
        );
        assert_eq!(Unit::of_column("clamp_strain"), Unit::Strain);
        assert_eq!(Unit::of_column("broken_bonds"), Unit::Number);
    }

    #[test]
    fn a_plot_has_engineering_ticks_axis_labels_and_a_legend() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.svg");
        // A steel-like line: 210 GPa up to 0.1 % strain, i.e. 210 MPa.
        let pts: Vec<(f64, f64)> = (0..=10)
            .map(|i| (i as f64 * 1e-4, i as f64 * 2.1e7))
            .collect();
        Plot::new(
            "Stress–strain",
            Axis::new("strain", Unit::Strain),
            Axis::new("stress", Unit::Pascal),
        )
        .with(Series::line("simulated", pts))
        .with(Series::points("target", vec![(5e-4, 1.05e8)]))
        .write_svg(&path)
        .unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        // The text elements' contents.
        let texts: Vec<&str> = svg
            .split("<text")
            .skip(1)
            .filter_map(|t| t.split_once('>')?.1.split_once("</text>"))
            .map(|(inner, _)| inner.trim())
            .collect();
        let has = |s: &str| texts.contains(&s);
        assert!(
            has("stress, MPa") && has("strain, %"),
            "axis labels: {texts:?}"
        );
        assert!(has("simulated") && has("target"), "legend: {texts:?}");
        // Ticks in MPa (0 … 210) and % (0 … 0.1), not in Pa.
        assert!(has("200") || has("150"), "MPa ticks: {texts:?}");
        assert!(has("0.05") || has("0.04"), "% ticks: {texts:?}");
        assert!(
            !texts.iter().any(|t| t.contains("e8")),
            "no Pa exponents: {texts:?}"
        );
    }

    #[test]
    fn the_legend_goes_to_the_corner_that_hides_the_least_data() {
        // A ductile tensile curve over its plotting area: a steep rise at the left, a flat
        // top along the upper edge, a fall at the right that ends half way down.
        let tensile = vec![(0.0, 0.0), (0.03, 0.9), (0.6, 1.0), (0.8, 0.9), (0.95, 0.5)];
        let corner = emptiest_corner(&[(Style::Line, tensile)], 0.3, 0.3);
        assert_eq!(corner, Corner::LowerRight);
        // A straight line through the upper right corner whose two ends lie outside it:
        // only sampling along the segment sees it there.
        let diagonal = vec![(0.5, 1.0), (1.0, 0.5)];
        let corner = emptiest_corner(&[(Style::Line, diagonal.clone())], 0.3, 0.3);
        assert_eq!(corner, Corner::UpperLeft);
        // The same two points as markers hide nothing in the upper right box.
        let corner = emptiest_corner(&[(Style::Points, diagonal)], 0.3, 0.3);
        assert_eq!(corner, Corner::UpperRight);
        // Nothing to hide: the first choice.
        assert_eq!(emptiest_corner(&[], 0.3, 0.3), Corner::UpperRight);
    }

    #[test]
    fn empty_and_non_finite_data_still_make_a_plot() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("e.svg");
        Plot::new(
            "nothing",
            Axis::new("x", Unit::Number),
            Axis::log("cost", Unit::Number),
        )
        .with(Series::points("cost", vec![(1.0, f64::NAN), (2.0, 0.0)]))
        .write_svg(&path)
        .unwrap();
        assert!(std::fs::read_to_string(&path).unwrap().starts_with("<svg"));
    }

    #[test]
    fn csv_numbers_round_trip_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.csv");
        let x = 0.1 + 0.2;
        write_csv(&path, &["a", "b"], &[vec![x, 2.1e11]]).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text, format!("a,b\n{x:e},2.1e11\n"));
        let back: f64 = text
            .lines()
            .nth(1)
            .unwrap()
            .split(',')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        assert_eq!(back.to_bits(), x.to_bits());
    }
}
