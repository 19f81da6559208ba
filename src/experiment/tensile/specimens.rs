//! Measured tensile specimens of a target: engineering curves read from CSV files that sit
//! beside the target (copied unchanged with their provenance), their ISO 6892-1
//! properties, and the scatter band between them that a simulated curve is compared with.

use crate::experiment::properties::{
    at_first_crossing, initial_transient, modulus_below_yield, peak_index, rp02, yield_point,
    ModulusFit,
};
use crate::util::check::FieldError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Measured tensile tests of one material, several specimens.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SpecimenCurves {
    /// Where the data come from.
    pub source: String,
    /// CSV files, one per specimen, relative to the target file.
    pub files: Vec<String>,
    /// Which columns hold what.
    pub columns: SpecimenColumns,
    /// Extensometer strains at which the simulated curve is compared with the band, in
    /// increasing order, at most the smallest strain any specimen reached before fracture.
    pub strains: Vec<f64>,
    /// Widening of the band, as a fraction of the specimens' mean stress at each strain: a
    /// point counts as inside when `|σ_sim − mean| ≤ half width + tolerance · mean`, and its
    /// residual is that difference over that allowance (1 at the band's widened edge).
    pub tolerance: f64,
    /// Weight of every curve residual (0: reported, not fitted).
    #[serde(default = "one")]
    pub weight: f64,
    /// The specimens as read (filled on load). Stored with the target, so that a resumed
    /// study, or a worker on another machine, has the measured curves without the files.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub specimens: Vec<Specimen>,
}

/// Column names of the specimen files.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SpecimenColumns {
    /// Extensometer strain (dimensionless).
    pub strain: String,
    /// Load.
    pub load: String,
    /// Newtons per unit of the load column (1000 for kN).
    pub load_unit_n: f64,
    /// Original diameter d0, mm (the first data row).
    pub diameter_mm: String,
    /// Original gauge length L0, mm (the first data row).
    pub gauge_length_mm: String,
    /// Gauge length after fracture Lu, mm (the first data row), for A.
    #[serde(default)]
    pub final_length_mm: Option<String>,
    /// Diameter at the fracture after it, mm (the first data row), for Z.
    #[serde(default)]
    pub final_diameter_mm: Option<String>,
}

fn one() -> f64 {
    1.0
}

/// One measured specimen.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Specimen {
    /// The file, as the target names it.
    pub file: String,
    /// Original diameter, m.
    pub diameter_m: f64,
    /// Original gauge length, m.
    pub gauge_length_m: f64,
    /// Extensometer strain of each row.
    pub strain: Vec<f64>,
    /// Engineering stress of each row, Pa.
    pub stress: Vec<f64>,
    /// Its properties.
    pub properties: SpecimenProperties,
}

/// ISO 6892-1 properties of a measured curve (E by regression below yield, as the tensile
/// experiment takes it: [`modulus_below_yield`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SpecimenProperties {
    /// Young's modulus, Pa.
    pub youngs_modulus_pa: f64,
    /// How E was taken (None in properties stored before E was taken below yield, when it
    /// was the regression over 10–50 % of Rm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub modulus_fit: Option<ModulusFit>,
    /// Upper yield strength ReH, Pa (None: no yield point).
    pub upper_yield_pa: Option<f64>,
    /// ReL where the curve has a yield point, else Rp0.2, Pa.
    pub lower_yield_pa: Option<f64>,
    /// Tensile strength Rm, Pa.
    pub tensile_strength_pa: f64,
    /// Plastic extension at maximum force Ag.
    pub uniform_elongation: f64,
    /// Elongation after fracture A = (Lu − L0)/L0 (None: no final length given).
    pub strain_at_break: Option<f64>,
    /// Reduction of area Z = 1 − (du/d0)² (None: no final diameter given).
    pub reduction_of_area: Option<f64>,
    /// The strain up to which the curve's start was an initial transient (it unloaded and
    /// reloaded below a tenth of Rm: grip or extensometer seating), skipped when looking for
    /// a yield point. None when the curve rose without one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub transient_until_strain: Option<f64>,
}

impl SpecimenProperties {
    /// The properties by name, in the order a report lists them (SI units).
    pub fn listed(&self) -> [(&'static str, Option<f64>); 7] {
        [
            ("E", Some(self.youngs_modulus_pa)),
            ("ReH", self.upper_yield_pa),
            ("ReL/Rp0.2", self.lower_yield_pa),
            ("Rm", Some(self.tensile_strength_pa)),
            ("Ag", Some(self.uniform_elongation)),
            ("A", self.strain_at_break),
            ("Z", self.reduction_of_area),
        ]
    }
}

/// A specimen's property this far (relative) from the specimens' median is
/// named in a warning: a scatter that large is more likely a misread curve (a seating
/// transient taken for a yield point, a wrong column or unit) than the material's.
pub const OUTLIER_SHARE: f64 = 0.25;

/// Most rows a specimen file may hold (a tensile test logged at 100 Hz for an hour).
const MAX_ROWS: usize = 400_000;

impl SpecimenCurves {
    /// Read and check every file (paths relative to `dir`); errors name the field under
    /// `tensile.specimens`.
    pub fn load(&mut self, dir: &Path) -> Result<(), FieldError> {
        let f = "tensile.specimens";
        if self.source.trim().is_empty() {
            return Err(FieldError::new(
                format!("{f}.source"),
                "name where the data come from",
            ));
        }
        if self.files.is_empty() || self.files.len() > 100 {
            return Err(FieldError::new(
                format!("{f}.files"),
                format!("give 1 to 100 files, got {}", self.files.len()),
            ));
        }
        crate::util::check::within(
            &format!("{f}.columns.load_unit_n"),
            self.columns.load_unit_n,
            1e-9,
            1e9,
        )?;
        crate::util::check::within(&format!("{f}.tolerance"), self.tolerance, 1e-6, 10.0)?;
        if !(self.weight >= 0.0 && self.weight.is_finite()) {
            return Err(FieldError::new(
                format!("{f}.weight"),
                format!("must be zero or positive, got {}", self.weight),
            ));
        }
        if self.strains.is_empty() || self.strains.len() > 10_000 {
            return Err(FieldError::new(
                format!("{f}.strains"),
                format!("give 1 to 10000 strains, got {}", self.strains.len()),
            ));
        }
        if self
            .strains
            .iter()
            .any(|s| !(s.is_finite() && *s > 0.0 && *s < 10.0))
            || self.strains.windows(2).any(|w| w[1] <= w[0])
        {
            return Err(FieldError::new(
                format!("{f}.strains"),
                "must be positive, below 10 and increasing",
            ));
        }
        self.specimens = self
            .files
            .iter()
            .enumerate()
            .map(|(i, file)| {
                read_specimen(&dir.join(file), file, &self.columns)
                    .map_err(|m| FieldError::new(format!("{f}.files[{i}]"), m))
            })
            .collect::<Result<_, _>>()?;
        let reach = self
            .specimens
            .iter()
            .map(|s| s.strain[peak_or_fracture(s)])
            .fold(f64::INFINITY, f64::min);
        if let Some(last) = self.strains.last().filter(|&&l| l > reach) {
            return Err(FieldError::new(
                format!("{f}.strains"),
                format!("{last} lies beyond the smallest strain a specimen reached before fracture ({reach})"),
            ));
        }
        Ok(())
    }

    /// The band at each of `strains`: (mean, half width) of the specimens' stresses, Pa.
    pub fn band(&self) -> Vec<(f64, f64)> {
        self.strains
            .iter()
            .map(|&e| {
                let at: Vec<f64> = self.specimens.iter().map(|s| s.stress_at(e)).collect();
                let lo = at.iter().cloned().fold(f64::INFINITY, f64::min);
                let hi = at.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                (at.iter().sum::<f64>() / at.len() as f64, 0.5 * (hi - lo))
            })
            .collect()
    }

    /// One line per specimen: its file, what was taken from it, and the transient skipped.
    pub fn taken(&self) -> Vec<String> {
        self.specimens
            .iter()
            .map(|s| {
                let p = &s.properties;
                let mut line = format!("specimen {}:", s.file);
                for (name, v) in p.listed() {
                    if let Some(v) = v {
                        line.push_str(&match name {
                            "E" => format!(" E {:.1} GPa", v * 1e-9),
                            "Ag" | "A" | "Z" => format!(" {name} {v:.3}"),
                            _ => format!(" {name} {:.1} MPa", v * 1e-6),
                        });
                    }
                }
                if let Some(e) = p.transient_until_strain {
                    line.push_str(&format!(
                        " (an initial transient up to strain {e:.2e} was skipped)"
                    ));
                }
                line
            })
            .collect()
    }

    /// Warnings for every property of a specimen that lies more than [`OUTLIER_SHARE`] from
    /// the median over all specimens (with at least two).
    pub fn outliers(&self) -> Vec<String> {
        let mut out = Vec::new();
        if self.specimens.len() < 2 {
            return out;
        }
        for s in &self.specimens {
            for (k, (name, v)) in s.properties.listed().into_iter().enumerate() {
                let Some(v) = v else { continue };
                let mut all: Vec<f64> = self
                    .specimens
                    .iter()
                    .filter_map(|o| o.properties.listed()[k].1)
                    .collect();
                all.sort_by(f64::total_cmp);
                let n = all.len();
                let median = 0.5 * (all[(n - 1) / 2] + all[n / 2]);
                if median != 0.0 && ((v - median) / median).abs() > OUTLIER_SHARE {
                    out.push(format!(
                        "specimen {}: {name} {v:.4e} lies {:+.0} % from the specimens' median {median:.4e}: check its curve (a seating transient, a column or a unit)",
                        s.file,
                        100.0 * (v - median) / median
                    ));
                }
            }
        }
        out
    }

    /// Mean over the specimens of a property (None unless every specimen has it).
    pub fn mean(&self, pick: impl Fn(&SpecimenProperties) -> Option<f64>) -> Option<f64> {
        let values: Option<Vec<f64>> = self.specimens.iter().map(|s| pick(&s.properties)).collect();
        values
            .filter(|v| !v.is_empty())
            .map(|v| v.iter().sum::<f64>() / v.len() as f64)
    }
}

/// Index of the last row before fracture: the last row at or after the peak whose stress is
/// still above half of Rm (the files end at or just after fracture).
fn peak_or_fracture(s: &Specimen) -> usize {
    let peak = peak_index(&s.stress);
    let rm = s.stress[peak];
    (peak..s.stress.len())
        .take_while(|&k| s.stress[k] > 0.5 * rm)
        .last()
        .unwrap_or(peak)
}

impl Specimen {
    /// Engineering stress at extensometer strain `e`, Pa: linear between the rows of the
    /// curve up to fracture, taking the first crossing of `e` (0 past fracture).
    pub fn stress_at(&self, e: f64) -> f64 {
        let end = peak_or_fracture(self);
        let rows = self.strain[..=end]
            .iter()
            .copied()
            .zip(self.stress.iter().copied());
        at_first_crossing(rows, e).unwrap_or(if e < self.strain[0] {
            self.stress[0]
        } else {
            0.0
        })
    }
}

/// Read one specimen file: a header row naming the columns, then numbers; the specimen's
/// dimensions in the first data row.
fn read_specimen(path: &Path, file: &str, c: &SpecimenColumns) -> Result<Specimen, String> {
    let text = crate::util::read_text_file(path).map_err(|e| format!("{file}: {e}"))?;
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .flexible(true)
        .from_reader(text.as_bytes());
    let header: Vec<String> = reader
        .headers()
        .map_err(|e| format!("{file}: {e}"))?
        .iter()
        .map(String::from)
        .collect();
    if header.iter().all(|h| h.is_empty()) {
        return Err(format!("{file}: empty"));
    }
    let column = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| format!("{file}: no column '{name}'"))
    };
    let (strain_col, load_col) = (column(&c.strain)?, column(&c.load)?);
    let (d0_col, l0_col) = (column(&c.diameter_mm)?, column(&c.gauge_length_mm)?);
    let lu_col = c.final_length_mm.as_deref().map(column).transpose()?;
    let du_col = c.final_diameter_mm.as_deref().map(column).transpose()?;
    // Each data row with the line it stands on, for messages; blank rows are skipped.
    let mut rows: Vec<(u64, csv::StringRecord)> = Vec::new();
    for record in reader.records() {
        let record = record.map_err(|e| format!("{file}: {e}"))?;
        if record.iter().all(str::is_empty) {
            continue;
        }
        if rows.len() >= MAX_ROWS {
            return Err(format!("{file}: more than {MAX_ROWS} rows"));
        }
        let line = record.position().map_or(0, |p| p.line());
        rows.push((line, record));
    }
    let number = |row: usize, col: usize| -> Result<f64, String> {
        let (line, record) = &rows[row];
        let cell = record.get(col).unwrap_or("");
        cell.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && v.abs() < 1e12)
            .ok_or_else(|| {
                format!(
                    "{file}: row {line}, column '{}': not a finite number: '{cell}'",
                    header[col]
                )
            })
    };
    if rows.len() < 10 {
        return Err(format!(
            "{file}: {} data rows, need at least 10",
            rows.len()
        ));
    }
    let size = |col: usize, what: &str| -> Result<f64, String> {
        let v = number(0, col)?;
        if v > 0.0 && v < 1e4 {
            Ok(v * 1e-3)
        } else {
            Err(format!("{file}: {what} must be in (0, 10000) mm, got {v}"))
        }
    };
    let d0 = size(d0_col, "the diameter")?;
    let l0 = size(l0_col, "the gauge length")?;
    let lu = lu_col.map(|k| size(k, "the final length")).transpose()?;
    let du = du_col.map(|k| size(k, "the final diameter")).transpose()?;
    let area = std::f64::consts::PI * d0 * d0 / 4.0;
    let mut strain = Vec::with_capacity(rows.len());
    let mut stress = Vec::with_capacity(rows.len());
    for k in 0..rows.len() {
        strain.push(number(k, strain_col)?);
        stress.push(number(k, load_col)? * c.load_unit_n / area);
    }
    let peak = peak_index(&stress);
    let rm = stress[peak];
    if rm <= 0.0 {
        return Err(format!("{file}: the load never rises above 0"));
    }
    let Some(modulus_fit) = modulus_below_yield(&strain, &stress, peak) else {
        return Err(format!(
            "{file}: no elastic slope: fewer than two rows between 10 % and 40 % of the \
             yield strength"
        ));
    };
    let e = modulus_fit.modulus_pa;
    if !(e.is_finite() && e > 0.0) {
        return Err(format!(
            "{file}: the slope between 10 % and 40 % of the yield strength is not positive"
        ));
    }
    let yield_pt = yield_point(&strain, &stress, peak);
    let (transient_end, seated) = initial_transient(&stress, peak);
    let properties = SpecimenProperties {
        transient_until_strain: seated.then(|| strain[transient_end]),
        youngs_modulus_pa: e,
        modulus_fit: Some(modulus_fit),
        upper_yield_pa: yield_pt.map(|y| y.0),
        lower_yield_pa: yield_pt.map(|y| y.1).or(rp02(&strain, &stress, e, peak)),
        tensile_strength_pa: rm,
        // The first row at the maximum load: the load cell's resolution (10 N here) makes
        // a plateau of equal readings at the top, and the force first reaches Fm there.
        uniform_elongation: strain[stress.iter().position(|&s| s == rm).unwrap_or(peak)] - rm / e,
        strain_at_break: lu.map(|lu| (lu - l0) / l0),
        reduction_of_area: du.map(|du| 1.0 - (du / d0).powi(2)),
    };
    Ok(Specimen {
        file: file.to_string(),
        diameter_m: d0,
        gauge_length_m: l0,
        strain,
        stress,
        properties,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A specimen file of a steel with a yield point (ReH 400, ReL 380, Rm 600 MPa, E 200
    /// GPa), d0 10 mm, L0 50 mm; with `seating`, the curve first rises to 18.7 MPa, unloads
    /// to 12 MPa and reloads, as a grip settling does.
    fn steel_csv(seating: bool) -> String {
        let area_mm2 = std::f64::consts::PI * 25.0;
        let mut points: Vec<(f64, f64)> = Vec::new();
        let mut offset = 0.0;
        if seating {
            points.extend([(2e-4, 6e6), (5e-4, 15e6), (7e-4, 18.7e6), (8e-4, 12e6)]);
            offset = 8e-4 - 12e6 / 2e11;
        }
        for k in 1..=40 {
            let sigma = 400e6 * k as f64 / 40.0;
            if sigma > points.last().map_or(0.0, |p| p.1) {
                points.push((offset + sigma / 2e11, sigma));
            }
        }
        let e_y = points.last().unwrap().0;
        for k in 1..=20 {
            points.push((e_y + 1e-3 * k as f64, 380e6 + 1e5 * (k % 3) as f64));
        }
        let e_l = points.last().unwrap().0;
        for k in 1..=40 {
            let t = k as f64 / 40.0;
            points.push((e_l + 0.13 * t, 380e6 + 220e6 * (t * (2.0 - t))));
        }
        let e_m = points.last().unwrap().0;
        for k in 1..=10 {
            points.push((e_m + 0.005 * k as f64, 600e6 - 25e6 * k as f64));
        }
        let mut text = String::from("strain,load_kN,d0,L0\n");
        for (i, (e, sigma)) in points.iter().enumerate() {
            let load = sigma * area_mm2 * 1e-6 / 1e3;
            if i == 0 {
                text.push_str(&format!("{e},{load},10,50\n"));
            } else {
                text.push_str(&format!("{e},{load},,\n"));
            }
        }
        text
    }

    fn curves(files: &[&str]) -> SpecimenCurves {
        SpecimenCurves {
            source: "synthetic".into(),
            files: files.iter().map(|f| f.to_string()).collect(),
            columns: SpecimenColumns {
                strain: "strain".into(),
                load: "load_kN".into(),
                load_unit_n: 1000.0,
                diameter_mm: "d0".into(),
                gauge_length_mm: "L0".into(),
                final_length_mm: None,
                final_diameter_mm: None,
            },
            strains: vec![0.01, 0.05],
            tolerance: 0.05,
            weight: 1.0,
            specimens: Vec::new(),
        }
    }

    #[test]
    fn a_seating_transient_is_not_read_as_a_yield_point_and_is_reported() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("clean.csv"), steel_csv(false)).unwrap();
        std::fs::write(dir.path().join("seated.csv"), steel_csv(true)).unwrap();
        let mut c = curves(&["clean.csv", "seated.csv", "seated.csv"]);
        c.load(dir.path()).unwrap();
        for s in &c.specimens {
            let p = &s.properties;
            let (reh, rel) = (p.upper_yield_pa.unwrap(), p.lower_yield_pa.unwrap());
            assert!((reh - 400e6).abs() < 1e6, "{}: ReH {reh}", s.file);
            assert!((rel - 380e6).abs() < 1e6, "{}: ReL {rel}", s.file);
            assert_eq!(
                p.transient_until_strain.is_some(),
                s.file == "seated.csv",
                "{}",
                s.file
            );
        }
        let taken = c.taken();
        assert!(taken[1].contains("initial transient"), "{}", taken[1]);
        assert!(c.outliers().is_empty(), "{:?}", c.outliers());
    }

    #[test]
    fn a_specimen_far_from_the_others_is_named() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("a.csv"), steel_csv(false)).unwrap();
        // The same curve with the load in the wrong unit for this column map: 10 × the stress.
        let wrong: String = steel_csv(false)
            .lines()
            .enumerate()
            .map(|(i, l)| {
                if i == 0 {
                    return format!("{l}\n");
                }
                let mut cells: Vec<String> = l.split(',').map(String::from).collect();
                cells[1] = (cells[1].parse::<f64>().unwrap() * 10.0).to_string();
                format!("{}\n", cells.join(","))
            })
            .collect();
        std::fs::write(dir.path().join("b.csv"), wrong).unwrap();
        let mut c = curves(&["a.csv", "a.csv", "b.csv"]);
        c.load(dir.path()).unwrap();
        let warnings = c.outliers();
        assert!(
            warnings.iter().any(|w| w.starts_with("specimen b.csv: Rm")),
            "{warnings:?}"
        );
        assert!(
            !warnings.iter().any(|w| w.starts_with("specimen a.csv")),
            "{warnings:?}"
        );
    }
}
