//! The scalar properties that experiments measure, named as in `summary.json`, and the rule by
//! which replicas are averaged.

use super::ExperimentKind;
use serde::{Deserialize, Serialize};

crate::util::closed_set! {
/// A scalar property that an experiment measures, named by its key in `summary.json`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(try_from = "String", into = "&'static str")]
pub enum Property {
    /// Young's modulus from the extensometer, Pa.
    YoungsModulus,
    /// Young's modulus from the clamp path, Pa.
    YoungsModulusClamp,
    /// Poisson's ratio.
    PoissonRatio,
    /// Initial modulus (slope below the first yield), Pa.
    InitialModulus,
    /// Poisson's ratio below the first yield.
    InitialPoissonRatio,
    /// Tensile strength Rm, Pa.
    TensileStrength,
    /// Extensometer strain at Rm.
    StrainAtPeak,
    /// Strain at break.
    StrainAtBreak,
    /// 0.2 % offset yield strength, Pa.
    Rp02,
    /// Upper yield strength ReH, Pa.
    UpperYield,
    /// Lower yield strength ReL (Rp0.2 where the curve has no yield point), Pa.
    LowerYield,
    /// Plastic extension at maximum force Ag.
    UniformElongation,
    /// Reduction of area Z.
    ReductionOfArea,
    /// Largest relative difference of the force sensors at the peak.
    SensorDisagreement,
    /// Shear modulus from the layer strain, Pa.
    ShearModulus,
    /// Shear modulus from the clamp path, Pa.
    ShearModulusClamp,
    /// Peak shear stress, Pa.
    ShearStrength,
    /// Layer shear strain at the peak.
    ShearStrainAtPeak,
    /// Uniaxial compressive strength (UCS), Pa.
    CompressiveStrength,
    /// Young's modulus of the compression test (tangent at 50 % of the UCS), Pa.
    CompressionModulus,
    /// Poisson's ratio of the compression test (at 50 % of the UCS).
    CompressionPoissonRatio,
    /// Axial strain at the UCS.
    CompressionStrainAtPeak,
    /// Splitting tensile strength of the Brazilian test, Pa.
    SplittingStrength,
}
}

impl Property {
    /// Which experiment measures it.
    pub fn experiment(self) -> ExperimentKind {
        use Property::*;
        match self {
            YoungsModulus | YoungsModulusClamp | PoissonRatio | InitialModulus
            | InitialPoissonRatio | TensileStrength | StrainAtPeak | StrainAtBreak | Rp02
            | UpperYield | LowerYield | UniformElongation | ReductionOfArea
            | SensorDisagreement => ExperimentKind::Tensile,
            ShearModulus | ShearModulusClamp | ShearStrength | ShearStrainAtPeak => {
                ExperimentKind::Shear
            }
            CompressiveStrength
            | CompressionModulus
            | CompressionPoissonRatio
            | CompressionStrainAtPeak => ExperimentKind::Compression,
            SplittingStrength => ExperimentKind::Brazilian,
        }
    }

    /// Its key in its experiment's `summary.json` (unique within one experiment).
    pub fn key(self) -> &'static str {
        use Property::*;
        match self {
            YoungsModulus | CompressionModulus => "youngs_modulus_pa",
            YoungsModulusClamp => "youngs_modulus_clamp_pa",
            PoissonRatio | CompressionPoissonRatio => "poisson_ratio",
            InitialModulus => "initial_modulus_pa",
            InitialPoissonRatio => "initial_poisson_ratio",
            TensileStrength | SplittingStrength => "tensile_strength_pa",
            StrainAtPeak | ShearStrainAtPeak | CompressionStrainAtPeak => "strain_at_peak",
            StrainAtBreak => "strain_at_break",
            Rp02 => "rp02_pa",
            UpperYield => "upper_yield_pa",
            LowerYield => "lower_yield_pa",
            UniformElongation => "uniform_elongation",
            ReductionOfArea => "reduction_of_area",
            SensorDisagreement => "sensor_disagreement",
            ShearModulus => "shear_modulus_pa",
            ShearModulusClamp => "shear_modulus_clamp_pa",
            ShearStrength => "shear_strength_pa",
            CompressiveStrength => "strength_pa",
        }
    }

    /// Its name across experiments: the key, prefixed with its experiment where a tensile
    /// property has the same key (and for every rock test's, whose keys are the tensile
    /// test's words).
    pub fn name(self) -> &'static str {
        use Property::*;
        match self {
            ShearStrainAtPeak => "shear.strain_at_peak",
            CompressiveStrength => "compression.strength_pa",
            CompressionModulus => "compression.youngs_modulus_pa",
            CompressionPoissonRatio => "compression.poisson_ratio",
            CompressionStrainAtPeak => "compression.strain_at_peak",
            SplittingStrength => "brazilian.tensile_strength_pa",
            other => other.key(),
        }
    }

    /// Whether it is a Poisson's ratio (in (−1, 0.5), and limited by pairwise bonds).
    pub fn is_poisson_ratio(self) -> bool {
        matches!(
            self,
            Property::PoissonRatio | Property::CompressionPoissonRatio
        )
    }

    /// The property called `name` (see [`Property::name`]).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }

    /// Its unit, for reports (`""`: dimensionless).
    pub fn unit(self) -> &'static str {
        use Property::*;
        match self {
            YoungsModulus | YoungsModulusClamp | InitialModulus | TensileStrength | Rp02
            | UpperYield | LowerYield | ShearModulus | ShearModulusClamp | ShearStrength
            | CompressiveStrength | CompressionModulus | SplittingStrength => "Pa",
            PoissonRatio
            | InitialPoissonRatio
            | StrainAtPeak
            | StrainAtBreak
            | UniformElongation
            | ReductionOfArea
            | SensorDisagreement
            | ShearStrainAtPeak
            | CompressionPoissonRatio
            | CompressionStrainAtPeak => "",
        }
    }
}

impl From<Property> for &'static str {
    fn from(p: Property) -> Self {
        p.name()
    }
}

impl TryFrom<String> for Property {
    type Error = String;

    fn try_from(name: String) -> Result<Self, String> {
        Self::from_name(&name).ok_or_else(|| format!("unknown property '{name}'"))
    }
}

/// Mean and sample standard deviation (0 for one value), summed in order.
pub fn mean_and_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = if xs.len() > 1 {
        xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (mean, var.sqrt())
}

/// The value over replicas of a property as `summary.json` states it: the mean and standard
/// deviation when every replica measured it, else the first replica's value (or none) and
/// no spread.
pub fn over_replicas(values: &[Option<f64>]) -> (Option<f64>, Option<f64>) {
    match values.iter().copied().collect::<Option<Vec<f64>>>() {
        Some(xs) if !xs.is_empty() => {
            let (m, s) = mean_and_std(&xs);
            (Some(m), Some(s))
        }
        _ => (values.first().copied().flatten(), None),
    }
}

/// Element-wise [`mean_and_std`] of series of different replicas, over the shortest length.
pub fn series_over_replicas(series: &[&[f64]]) -> (Vec<f64>, Vec<f64>) {
    let len = series.iter().map(|s| s.len()).min().unwrap_or(0);
    (0..len)
        .map(|i| mean_and_std(&series.iter().map(|s| s[i]).collect::<Vec<_>>()))
        .unzip()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn property_keys_are_the_summary_keys() {
        assert_eq!(Property::YoungsModulus.key(), "youngs_modulus_pa");
        assert_eq!(Property::Rp02.key(), "rp02_pa");
        assert_eq!(Property::PoissonRatio.key(), "poisson_ratio");
        assert_eq!(Property::ShearStrainAtPeak.key(), "strain_at_peak");
        assert_eq!(Property::ShearStrength.experiment(), ExperimentKind::Shear);
        for p in Property::ALL {
            assert_eq!(Property::from_name(p.name()), Some(p));
        }
    }

    #[test]
    fn replicas_average_as_the_summary_does() {
        assert_eq!(over_replicas(&[Some(1.0), Some(3.0)]).0, Some(2.0));
        assert_eq!(over_replicas(&[Some(1.0), Some(3.0)]).1, Some(2f64.sqrt()));
        assert_eq!(over_replicas(&[Some(5.0), None]), (Some(5.0), None));
        assert_eq!(over_replicas(&[None, Some(5.0)]), (None, None));
        let (m, _) = series_over_replicas(&[&[1.0, 2.0, 9.0], &[3.0, 4.0]]);
        assert_eq!(m, vec![2.0, 3.0]);
    }
}
