//! A replica's sampled curve: named columns in SI units, and what to plot of them.

use crate::output::{write_csv, Axis, Plot, Series, Unit};
use std::path::Path;

/// A sampled curve of one replica: named columns of numbers, and what to plot.
#[derive(Clone, Debug)]
pub struct Curve {
    /// Column names; the suffix gives the SI unit (`_pa`, `_s`, `_m`; strains by name).
    pub columns: Vec<String>,
    /// Rows of values, one per sample.
    pub rows: Vec<Vec<f64>>,
    /// Plot title.
    pub title: String,
    /// Plot axis quantities (the units follow from the first series' columns).
    pub axes: (String, String),
    /// Plotted series: name, x column, y column.
    pub series: Vec<(String, usize, usize)>,
}

impl Curve {
    /// The curve's plot.
    pub fn plot(&self) -> Plot {
        let unit = |c: usize| Unit::of_column(&self.columns[c]);
        let (x_unit, y_unit) = self
            .series
            .first()
            .map_or((Unit::Number, Unit::Number), |s| (unit(s.1), unit(s.2)));
        let mut plot = Plot::new(
            &self.title,
            Axis::new(&self.axes.0, x_unit),
            Axis::new(&self.axes.1, y_unit),
        );
        for (name, x, y) in &self.series {
            let points = self.rows.iter().map(|r| (r[*x], r[*y])).collect();
            plot = plot.with(Series::line(name, points));
        }
        plot
    }

    /// Write the curve as CSV and its plot as SVG.
    pub fn write(&self, csv: &Path, svg: &Path) -> std::io::Result<()> {
        let header: Vec<&str> = self.columns.iter().map(String::as_str).collect();
        write_csv(csv, &header, &self.rows)?;
        self.plot().write_svg(svg)
    }
}
