//! What a calibration compares a shear test with: G and the shear strength (the target's
//! `shear` section) and the trial's means over replicas.

use crate::experiment::fit::{check_quantity, Quantity, SizeMetrics, TargetSection, TrialRun};
use crate::experiment::{ExperimentKind, Property};
use crate::util::check::FieldError;
use serde::{Deserialize, Serialize};

/// Shear-test targets.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ShearTarget {
    /// Shear modulus G, Pa.
    #[serde(default)]
    pub shear_modulus_pa: Option<Quantity>,
    /// Shear strength (peak shear stress), Pa.
    #[serde(default)]
    pub shear_strength_pa: Option<Quantity>,
}

impl ShearTarget {
    /// The quantities given, as (property, quantity).
    pub fn given(&self) -> Vec<(Property, &Quantity)> {
        [
            (Property::ShearModulus, &self.shear_modulus_pa),
            (Property::ShearStrength, &self.shear_strength_pa),
        ]
        .into_iter()
        .filter_map(|(k, q)| q.as_ref().map(|q| (k, q)))
        .collect()
    }
}

/// What a shear test measured in one trial (means over replicas).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ShearMetrics {
    /// Shear modulus from the layer strain, Pa.
    pub shear_modulus_pa: Option<f64>,
    /// Its standard deviation over replicas, Pa.
    pub shear_modulus_pa_std: Option<f64>,
    /// Shear modulus from the clamp path, Pa.
    pub shear_modulus_clamp_pa: Option<f64>,
    /// Peak shear stress, Pa.
    pub shear_strength_pa: Option<f64>,
    /// Layer strain at the peak.
    pub strain_at_peak: Option<f64>,
    /// Spheres, bonds, steps.
    #[serde(flatten)]
    pub sizes: SizeMetrics,
}

impl ShearMetrics {
    /// The means over replicas of a trial's shear test.
    pub fn of(run: &TrialRun<'_>) -> Self {
        let mean = |p| run.property(p).0;
        Self {
            shear_modulus_pa: mean(Property::ShearModulus),
            shear_modulus_pa_std: run.property(Property::ShearModulus).1,
            shear_modulus_clamp_pa: mean(Property::ShearModulusClamp),
            shear_strength_pa: mean(Property::ShearStrength),
            strain_at_peak: mean(Property::ShearStrainAtPeak),
            sizes: run.sizes.clone(),
        }
    }
}

impl TargetSection for ShearTarget {
    fn kind(&self) -> ExperimentKind {
        ExperimentKind::Shear
    }

    fn validate(&self) -> Result<(), FieldError> {
        if self.given().is_empty() {
            return Err(FieldError::new(
                "shear",
                "give shear_modulus_pa or shear_strength_pa",
            ));
        }
        for (property, q) in self.given() {
            check_quantity(&format!("shear.{}", property.key()), property, q)?;
        }
        Ok(())
    }

    fn quantities(&self) -> Vec<(Property, &Quantity)> {
        self.given()
    }
}
