//! What a calibration compares a test with: target quantities and curves, residuals in
//! tolerances, and what one trial of each test measured (its metrics). Each test's module
//! holds its own part (`<test>/fit.rs`): its target section, metrics and residuals; this
//! module holds what they share and the trait the objective compares through.

use super::property::{over_replicas, series_over_replicas};
use super::{brazilian, compression, drop, oblique, shear, tensile};
use super::{Curve, Experiment, ExperimentKind, Measured, Property};
use crate::util::check::{positive, within, FieldError};
use serde::{Deserialize, Serialize};

/// One measured quantity: the value, how closely it must be met and how much it counts.
/// Read only from an object: serde would also take a positional array (`[1, 2]` as value 1,
/// tolerance 2), which no one writing a target means.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Quantity {
    /// Target value (SI); in a tensile target with measured specimens it may be left out,
    /// and is then the specimens' mean.
    #[serde(default = "missing_value")]
    pub value: f64,
    /// Relative tolerance: the residual is `weight (sim − value) / (tolerance |value|)`, so a
    /// residual of 1 is one tolerance off. Taken as one standard deviation in the report.
    #[serde(default = "default_tolerance")]
    pub tolerance: f64,
    /// Weight of the residual (0: reported, not fitted).
    #[serde(default = "one")]
    pub weight: f64,
    /// Where this number comes from, when not the file's source.
    #[serde(default)]
    pub source: Option<String>,
}

/// The fields of a [`Quantity`] as a file writes them.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct QuantityFields {
    #[serde(default = "missing_value")]
    value: f64,
    #[serde(default = "default_tolerance")]
    tolerance: f64,
    #[serde(default = "one")]
    weight: f64,
    #[serde(default)]
    source: Option<String>,
}

impl<'de> Deserialize<'de> for Quantity {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct ObjectOnly;
        impl<'de> serde::de::Visitor<'de> for ObjectOnly {
            type Value = Quantity;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str(r#"an object such as {"value": 2.1e11, "tolerance": 0.03}"#)
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, map: A) -> Result<Quantity, A::Error> {
                let q =
                    QuantityFields::deserialize(serde::de::value::MapAccessDeserializer::new(map))?;
                Ok(Quantity {
                    value: q.value,
                    tolerance: q.tolerance,
                    weight: q.weight,
                    source: q.source,
                })
            }
        }
        deserializer.deserialize_map(ObjectOnly)
    }
}

/// A value not given (filled from the specimens, or refused on validation).
fn missing_value() -> f64 {
    f64::NAN
}

fn default_tolerance() -> f64 {
    0.01
}
fn one() -> f64 {
    1.0
}

/// One residual: a target quantity, or one point of a target curve.
#[derive(Clone, Debug, PartialEq)]
pub struct Residual {
    /// Name, e.g. `tensile.youngs_modulus_pa` or `rebound.e@0.443m/s`.
    pub name: String,
    /// `w (sim − target) / scale` (dimensionless, in tolerances).
    pub value: f64,
    /// Target value of the quantity.
    pub target: f64,
    /// Simulated value of the quantity.
    pub simulated: f64,
}

/// The size of a trial's run of one experiment.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SizeMetrics {
    /// Spheres of the first replica.
    pub particles: Option<usize>,
    /// Bonds of the first replica.
    pub bonds: Option<usize>,
    /// Steps of all replicas.
    pub steps: Option<u64>,
}

/// Linear interpolation of `y(x)` through points sorted by `x`; constant beyond the ends.
pub fn interpolate(points: &[(f64, f64)], x: f64) -> f64 {
    match points {
        [] => f64::NAN,
        [only] => only.1,
        _ => {
            if x <= points[0].0 {
                return points[0].1;
            }
            for w in points.windows(2) {
                if x <= w[1].0 {
                    let t = (x - w[0].0) / (w[1].0 - w[0].0);
                    return w[0].1 + t * (w[1].1 - w[0].1);
                }
            }
            points[points.len() - 1].1
        }
    }
}

/// The checks every scalar quantity of a target passes (`field` names it, e.g.
/// `tensile.youngs_modulus_pa`): a value given, positive (Poisson's ratio in (−1, 0.5)), a
/// tolerance that does not make residuals of rounding alone, a weight of zero or more.
pub fn check_quantity(field: &str, property: Property, q: &Quantity) -> Result<(), FieldError> {
    if q.value.is_nan() {
        return Err(FieldError::new(
            format!("{field}.value"),
            "missing: give the value, or measured specimens that have it",
        ));
    }
    if property.is_poisson_ratio() {
        if !(q.value > -1.0 && q.value < 0.5) {
            return Err(FieldError::new(
                format!("{field}.value"),
                format!("must be in (-1, 0.5), got {}", q.value),
            ));
        }
    } else {
        positive(&format!("{field}.value"), q.value)?;
    }
    check_tolerance(&format!("{field}.tolerance"), q.tolerance)?;
    check_weight(&format!("{field}.weight"), q.weight)
}

/// A tolerance below a billionth makes residuals of 1e9 and more from rounding alone.
pub fn check_tolerance(field: &str, tolerance: f64) -> Result<(), FieldError> {
    within(field, tolerance, 1e-9, 100.0)
}

/// A weight is zero (reported, not fitted) or positive, and finite.
pub fn check_weight(field: &str, weight: f64) -> Result<(), FieldError> {
    if weight >= 0.0 && weight.is_finite() {
        Ok(())
    } else {
        Err(FieldError::new(
            field,
            format!("must be zero or positive, got {weight}"),
        ))
    }
}

/// Each replica's measurement, for a test's metrics and residuals.
#[derive(Clone, Debug)]
pub struct TrialRun<'a> {
    /// The settings it ran with (after the target adapted them).
    pub experiment: &'a Experiment,
    /// What every finished replica measured, in order.
    pub replicas: &'a [&'a Measured],
    /// The first replica's curve.
    pub first_curve: Option<&'a Curve>,
    /// Spheres, bonds and steps.
    pub sizes: SizeMetrics,
}

impl TrialRun<'_> {
    /// A scalar property over the replicas: (mean, standard deviation) when every replica
    /// measured it, else the first replica's value and no spread (as `summary.json` says).
    pub fn property(&self, property: Property) -> (Option<f64>, Option<f64>) {
        let values: Vec<Option<f64>> = self.replicas.iter().map(|m| m.get(property)).collect();
        over_replicas(&values)
    }

    /// What `pick` takes from the first replica that has it.
    pub fn first<T>(&self, pick: impl Fn(&Measured) -> Option<&T>) -> Option<&T> {
        self.replicas.iter().find_map(|m| pick(m))
    }

    /// What `pick` takes from every replica's measurement.
    pub fn each<T>(&self, pick: impl Fn(&Measured) -> Option<&T>) -> Vec<&T> {
        self.replicas.iter().filter_map(|m| pick(m)).collect()
    }
}

/// The element-wise mean over replicas of one series.
pub fn mean_series<T>(replicas: &[&T], series: impl Fn(&T) -> &[f64]) -> Vec<f64> {
    let all: Vec<&[f64]> = replicas.iter().map(|m| series(m)).collect();
    series_over_replicas(&all).0
}

/// What one trial of one test measured (means over replicas); its JSON is the test's entry
/// in the trial's stored metrics.
// One value a test a trial, never in a loop over particles: its size does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum Metrics {
    /// A tensile test's.
    Tensile(tensile::fit::TensileMetrics),
    /// A drop test's.
    Drop(drop::fit::DropMetrics),
    /// A shear test's.
    Shear(shear::fit::ShearMetrics),
    /// Oblique impacts'.
    Oblique(oblique::fit::ObliqueMetrics),
    /// A compression test's.
    Compression(compression::fit::CompressionMetrics),
    /// A Brazilian test's.
    Brazilian(brazilian::fit::BrazilianMetrics),
}

impl Metrics {
    /// The metrics of a trial's run of one test.
    pub fn of(run: &TrialRun<'_>) -> Self {
        match run.experiment.kind() {
            ExperimentKind::Tensile => Metrics::Tensile(tensile::fit::TensileMetrics::of(run)),
            ExperimentKind::Drop => Metrics::Drop(drop::fit::DropMetrics::of(run)),
            ExperimentKind::Shear => Metrics::Shear(shear::fit::ShearMetrics::of(run)),
            ExperimentKind::Oblique => Metrics::Oblique(oblique::fit::ObliqueMetrics::of(run)),
            ExperimentKind::Compression => {
                Metrics::Compression(compression::fit::CompressionMetrics::of(run))
            }
            ExperimentKind::Brazilian => {
                Metrics::Brazilian(brazilian::fit::BrazilianMetrics::of(run))
            }
        }
    }

    /// Which test measured them.
    pub fn kind(&self) -> ExperimentKind {
        match self {
            Metrics::Tensile(_) => ExperimentKind::Tensile,
            Metrics::Drop(_) => ExperimentKind::Drop,
            Metrics::Shear(_) => ExperimentKind::Shear,
            Metrics::Oblique(_) => ExperimentKind::Oblique,
            Metrics::Compression(_) => ExperimentKind::Compression,
            Metrics::Brazilian(_) => ExperimentKind::Brazilian,
        }
    }
}

/// One test's section of a target material: its data, their checks, how they adapt the
/// test's settings and how a trial's run is compared with them.
pub trait TargetSection: std::fmt::Debug + Sync {
    /// The test whose data these are.
    fn kind(&self) -> ExperimentKind;

    /// Check the data (fields named from the target's top, e.g. `rebound.curve[0]`).
    fn validate(&self) -> Result<(), FieldError>;

    /// Whether anything in it is fitted (weight above zero); by default, whether a scalar
    /// quantity is.
    fn fitted(&self) -> bool {
        self.quantities().iter().any(|(_, q)| q.weight > 0.0)
    }

    /// The scalar quantities it gives, as (property, quantity).
    fn quantities(&self) -> Vec<(Property, &Quantity)> {
        Vec::new()
    }

    /// Set what the test runs to what the data were measured at (drop heights, impact
    /// angles); the default changes nothing.
    fn adapt(&self, _experiment: &mut Experiment) {}

    /// Append the residuals of the data that are not scalar properties (curves, series) and
    /// note in `metrics` what the comparison found; scalar properties are compared by the
    /// objective for every test alike.
    fn compare(
        &self,
        _run: &TrialRun<'_>,
        _metrics: &mut Metrics,
        _out: &mut Vec<Residual>,
    ) -> Result<(), String> {
        Ok(())
    }

    /// The weight of the residual named `name`, when this section made it (scalar
    /// quantities' weights are the objective's to find).
    fn residual_weight(&self, _name: &str) -> Option<f64> {
        None
    }
}
