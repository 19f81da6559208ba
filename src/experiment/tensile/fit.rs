//! What a calibration compares a tensile test with: E, ν, strengths and elongations (the
//! target's `tensile` section), measured specimens' curves as a band, the trial's means over
//! replicas, and one residual per band strain.

use super::specimens::{SpecimenCurves, SpecimenProperties};
use crate::experiment::fit::{
    check_quantity, Metrics, Quantity, Residual, SizeMetrics, TargetSection, TrialRun,
};
use crate::experiment::properties::ModulusFit;
use crate::experiment::{Curve, ExperimentKind, Measured, Property};
use crate::util::check::FieldError;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Tensile-test targets; E is required, the rest optional.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TensileTarget {
    /// Young's modulus, Pa.
    pub youngs_modulus_pa: Option<Quantity>,
    /// Poisson's ratio.
    #[serde(default)]
    pub poisson_ratio: Option<Quantity>,
    /// Tensile strength Rm, Pa.
    #[serde(default)]
    pub tensile_strength_pa: Option<Quantity>,
    /// Elongation after fracture A.
    #[serde(default)]
    pub strain_at_break: Option<Quantity>,
    /// Upper yield strength ReH, Pa (left out of the stored JSON when absent, as the keys
    /// below: targets without them keep their identity hash).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub upper_yield_pa: Option<Quantity>,
    /// Lower yield strength ReL (Rp0.2 where a curve has no yield point), Pa.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lower_yield_pa: Option<Quantity>,
    /// Plastic extension at maximum force Ag.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uniform_elongation: Option<Quantity>,
    /// Reduction of area Z.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reduction_of_area: Option<Quantity>,
    /// Measured curves of several specimens: the band the simulated curve is fitted to,
    /// and the values of the quantities above that leave theirs out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub specimens: Option<SpecimenCurves>,
}

impl TensileTarget {
    /// The quantities given, as (property, quantity).
    pub fn given(&self) -> Vec<(Property, &Quantity)> {
        [
            (Property::YoungsModulus, &self.youngs_modulus_pa),
            (Property::PoissonRatio, &self.poisson_ratio),
            (Property::TensileStrength, &self.tensile_strength_pa),
            (Property::StrainAtBreak, &self.strain_at_break),
            (Property::UpperYield, &self.upper_yield_pa),
            (Property::LowerYield, &self.lower_yield_pa),
            (Property::UniformElongation, &self.uniform_elongation),
            (Property::ReductionOfArea, &self.reduction_of_area),
        ]
        .into_iter()
        .filter_map(|(k, q)| q.as_ref().map(|q| (k, q)))
        .collect()
    }

    /// Read the measured specimens (files relative to `dir`) and give the tensile quantities
    /// that leave their value out the specimens' mean.
    pub fn read_specimens(&mut self, dir: &Path) -> Result<(), FieldError> {
        let t = self;
        let Some(curves) = t.specimens.as_mut() else {
            return Ok(());
        };
        curves.load(dir)?;
        let curves = t.specimens.take().expect("just loaded");
        type Pick = fn(&SpecimenProperties) -> Option<f64>;
        let fill: [(&mut Option<Quantity>, Pick); 7] = [
            (&mut t.youngs_modulus_pa, |p| Some(p.youngs_modulus_pa)),
            (&mut t.tensile_strength_pa, |p| Some(p.tensile_strength_pa)),
            (&mut t.strain_at_break, |p| p.strain_at_break),
            (&mut t.upper_yield_pa, |p| p.upper_yield_pa),
            (&mut t.lower_yield_pa, |p| p.lower_yield_pa),
            (&mut t.uniform_elongation, |p| Some(p.uniform_elongation)),
            (&mut t.reduction_of_area, |p| p.reduction_of_area),
        ];
        for (quantity, pick) in fill {
            if let Some(q) = quantity.as_mut().filter(|q| q.value.is_nan()) {
                if let Some(mean) = curves.mean(pick) {
                    q.value = mean;
                }
            }
        }
        t.specimens = Some(curves);
        Ok(())
    }
}

/// What a tensile test measured in one trial (means over replicas).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TensileMetrics {
    /// Young's modulus from the extensometer, Pa.
    pub youngs_modulus_pa: Option<f64>,
    /// Its standard deviation over replicas, Pa.
    pub youngs_modulus_pa_std: Option<f64>,
    /// How the first replica's E was taken: its window below yield, R² and curvature (None
    /// in trials stored before E was taken below yield: their E is the regression over
    /// 10–50 % of Rm).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub modulus_fit: Option<ModulusFit>,
    /// Young's modulus from the clamp path, Pa.
    pub youngs_modulus_clamp_pa: Option<f64>,
    /// Poisson's ratio.
    pub poisson_ratio: Option<f64>,
    /// Initial modulus (below the first yield), Pa.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_modulus_pa: Option<f64>,
    /// Poisson's ratio below the first yield.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_poisson_ratio: Option<f64>,
    /// Tensile strength, Pa.
    pub tensile_strength_pa: Option<f64>,
    /// Extensometer strain at the peak.
    pub strain_at_peak: Option<f64>,
    /// Strain at break.
    pub strain_at_break: Option<f64>,
    /// 0.2 % offset yield strength, Pa.
    pub rp02_pa: Option<f64>,
    /// Upper yield strength ReH, Pa.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub upper_yield_pa: Option<f64>,
    /// Lower yield strength ReL (Rp0.2 without a yield point), Pa.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lower_yield_pa: Option<f64>,
    /// Plastic extension at maximum force Ag.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uniform_elongation: Option<f64>,
    /// Reduction of area Z.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reduction_of_area: Option<f64>,
    /// The first replica's ratio of plastic lateral to plastic axial strain from 2 % strain to
    /// Ag (0.5 at constant volume).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plastic_lateral_ratio: Option<f64>,
    /// The first replica's tangent around 0.8 of its yield strength over its E: how sharp
    /// its yield is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yield_tangent_ratio: Option<f64>,
    /// Share of the target's band strains at which the first replica's curve lies inside
    /// the specimens' band widened by its tolerance (None: the target has no specimens).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub band_share: Option<f64>,
    /// Largest relative difference of the force sensors at the peak.
    pub sensor_disagreement: Option<f64>,
    /// Whether the first replica's sensors agreed within 2 %.
    pub quasi_static: Option<bool>,
    /// Spheres, bonds, steps.
    #[serde(flatten)]
    pub sizes: SizeMetrics,
}

/// Engineering stress of a tensile curve (columns `strain` and `stress_pa`) at extensometer
/// strain `e`: linear between samples at its first crossing; None when the bar broke before
/// reaching it (NaN without those columns).
fn curve_stress_at(curve: &Curve, e: f64) -> Option<f64> {
    let col = |name: &str| curve.columns.iter().position(|c| c == name);
    let (Some(x), Some(y)) = (col("strain"), col("stress_pa")) else {
        return Some(f64::NAN);
    };
    crate::experiment::properties::at_first_crossing(curve.rows.iter().map(|r| (r[x], r[y])), e)
}

/// One residual per band strain of the measured specimens: the simulated stress there
/// against the specimens' mean, over the band's half width plus the tolerance (so 1 at the
/// widened band's edge). Returns the share of the strains inside the widened band.
///
/// A strain the bar did not reach before it broke counts as outside the band, and its
/// residual is 0: where the bar breaks is the elongation's residual (A) to fit. Otherwise
/// such a point would add a constant `mean / allowance` that no small change of the
/// parameters moves (17 tolerances on the steel target's last strain), and a jump of that
/// size where the fracture crosses it.
pub fn band_residuals(curves: &SpecimenCurves, curve: &Curve, out: &mut Vec<Residual>) -> f64 {
    let band = curves.band();
    let mut inside = 0usize;
    for (&e, &(mean, half)) in curves.strains.iter().zip(&band) {
        let reached = curve_stress_at(curve, e);
        let sim = reached.unwrap_or(0.0);
        let allowance = half + curves.tolerance * mean.abs();
        let off = (sim - mean) / allowance;
        inside += (reached.is_some() && off.abs() <= 1.0) as usize;
        if curves.weight > 0.0 {
            out.push(Residual {
                name: format!("tensile.stress_pa@{e}"),
                value: if reached.is_some() {
                    curves.weight * off
                } else {
                    0.0
                },
                target: mean,
                simulated: sim,
            });
        }
    }
    inside as f64 / curves.strains.len() as f64
}

impl TensileMetrics {
    /// The means over replicas of a trial's tensile test (the band share is the
    /// comparison's, set by [`TensileTarget`]).
    pub fn of(run: &TrialRun<'_>) -> Self {
        let mean = |p| run.property(p).0;
        let first = run.replicas.first().and_then(|m| match m {
            Measured::Tensile(t) => Some(&t.properties),
            _ => None,
        });
        Self {
            youngs_modulus_pa: mean(Property::YoungsModulus),
            youngs_modulus_pa_std: run.property(Property::YoungsModulus).1,
            modulus_fit: first.and_then(|p| p.modulus_fit.clone()),
            youngs_modulus_clamp_pa: mean(Property::YoungsModulusClamp),
            poisson_ratio: mean(Property::PoissonRatio),
            initial_modulus_pa: mean(Property::InitialModulus),
            initial_poisson_ratio: mean(Property::InitialPoissonRatio),
            tensile_strength_pa: mean(Property::TensileStrength),
            strain_at_peak: mean(Property::StrainAtPeak),
            strain_at_break: mean(Property::StrainAtBreak),
            rp02_pa: mean(Property::Rp02),
            upper_yield_pa: mean(Property::UpperYield),
            lower_yield_pa: mean(Property::LowerYield),
            uniform_elongation: mean(Property::UniformElongation),
            reduction_of_area: mean(Property::ReductionOfArea),
            plastic_lateral_ratio: first.and_then(|p| p.plastic_lateral_ratio),
            yield_tangent_ratio: first.and_then(|p| p.yield_tangent_ratio),
            band_share: None,
            sensor_disagreement: mean(Property::SensorDisagreement),
            quasi_static: first.map(|p| p.quasi_static),
            sizes: run.sizes.clone(),
        }
    }
}

impl TargetSection for TensileTarget {
    fn kind(&self) -> ExperimentKind {
        ExperimentKind::Tensile
    }

    fn validate(&self) -> Result<(), FieldError> {
        if self.youngs_modulus_pa.is_none() {
            return Err(FieldError::new(
                "tensile.youngs_modulus_pa",
                "missing: the tensile target needs E",
            ));
        }
        for (property, q) in self.given() {
            check_quantity(&format!("tensile.{}", property.key()), property, q)?;
        }
        Ok(())
    }

    fn quantities(&self) -> Vec<(Property, &Quantity)> {
        self.given()
    }

    /// The first replica's curve against the measured specimens' band.
    fn compare(
        &self,
        run: &TrialRun<'_>,
        metrics: &mut Metrics,
        out: &mut Vec<Residual>,
    ) -> Result<(), String> {
        if let (Some(curves), Some(curve), Metrics::Tensile(m)) =
            (&self.specimens, run.first_curve, metrics)
        {
            m.band_share = Some(band_residuals(curves, curve, out));
        }
        Ok(())
    }

    fn residual_weight(&self, name: &str) -> Option<f64> {
        name.starts_with("tensile.stress_pa@")
            .then(|| self.specimens.as_ref().map_or(1.0, |c| c.weight))
    }
}
