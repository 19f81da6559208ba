//! The Brazilian test as an experiment file gives it (`[brazilian]`): its settings and their
//! checks, what one replica measures, and its run between two platens.

use super::{run_brazilian, BrazilianProperties, BrazilianSpec};
use crate::experiment::clamps::defaults;
use crate::experiment::platens::{self, check_bonded, Pace, PlatenKeys};
use crate::experiment::{
    Bench, Curve, ExperimentKind, Measured, Outcome, Property, Surroundings, VirtualTest,
};
use crate::specimen::module::Module;
use crate::specimen::shapes::Shape;
use crate::util::check::FieldError;
use serde::{Deserialize, Serialize};

/// Brazilian test settings.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BrazilianConfig {
    /// Speed of the top platen, m/s (it moves down; the bottom one stays).
    pub speed_m_per_s: f64,
    /// Velocity ramp, s.
    #[serde(default)]
    pub ramp_s: f64,
    /// Coulomb friction of the disc on the platens (absent: the contact law's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub platen_friction: Option<f64>,
    /// Stop after the peak when the stress falls below this fraction of it.
    #[serde(default = "defaults::stop_fraction")]
    pub stop_fraction: f64,
    /// Stop at this platen strain (their approach over the diameter).
    #[serde(default = "defaults::max_strain")]
    pub max_strain: f64,
    /// Sample every this many steps.
    #[serde(default = "defaults::sample_every")]
    pub sample_every: u64,
    /// Upper limit on steps.
    #[serde(default = "defaults::max_steps")]
    pub max_steps: u64,
}

/// What one replica of a Brazilian test measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BrazilianMeasured {
    /// The properties of its curve.
    #[serde(flatten)]
    pub properties: BrazilianProperties,
    /// Whether it ended past the peak.
    pub failed: bool,
    /// The sphere whose leaving the escape box after the peak ended the run, if one did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ejected: Option<usize>,
    /// Spheres without bonds (debris) that left the escape box and were taken out of the run.
    pub debris_lost: usize,
}

impl BrazilianMeasured {
    /// The value of a Brazilian property (None for another test's). A disc that never fell
    /// past its peak has no strength: its highest load is only a bound.
    pub fn get(&self, property: Property) -> Option<f64> {
        match property {
            Property::SplittingStrength => {
                self.failed.then_some(self.properties.tensile_strength_pa)
            }
            _ => None,
        }
    }
}

/// Thickness over diameter of a Brazilian disc: the ISRM asks about 0.5, ASTM D3967
/// 0.2–0.75.
pub const THICKNESS_RATIO: (f64, f64) = (0.2, 0.75);

impl VirtualTest for BrazilianConfig {
    fn kind(&self) -> ExperimentKind {
        ExperimentKind::Brazilian
    }

    fn validate(&self) -> Result<(), FieldError> {
        PlatenKeys {
            table: "brazilian",
            speed: self.speed_m_per_s,
            ramp: self.ramp_s,
            friction: self.platen_friction,
            stop_fraction: self.stop_fraction,
            max_strain: self.max_strain,
            sample_every: self.sample_every,
            max_steps: self.max_steps,
        }
        .check()
    }

    fn check_shape(&self, shape: &Shape) -> Result<(), FieldError> {
        let Shape::Disc {
            diameter,
            thickness,
        } = *shape
        else {
            return Err(FieldError::new(
                "specimen.shape",
                format!("a Brazilian test needs a rock-disc, not {}", shape.name()),
            ));
        };
        let (lo, hi) = THICKNESS_RATIO;
        let ratio = thickness / diameter;
        if !(lo..=hi).contains(&ratio) {
            return Err(FieldError::new(
                "specimen.dims",
                format!(
                    "the disc is {ratio:.3} diameters thick: a Brazilian test needs {lo}–{hi} (ISRM about 0.5, ASTM D3967)"
                ),
            ));
        }
        Ok(())
    }

    fn check_bodies(&self, _shape: &Shape, bodies: &[Module]) -> Result<(), FieldError> {
        check_bonded("Brazilian", bodies)
    }

    /// The platens touch the body's lowest and highest sphere.
    fn surroundings(&self, body: &Module) -> Surroundings {
        platens::surroundings(body, self.platen_friction)
    }

    fn debris_may_leave(&self) -> bool {
        true
    }

    fn run(&self, bench: Bench<'_>) -> Result<Outcome, String> {
        let Bench {
            mut sim,
            pool,
            shape,
            frames,
            ..
        } = bench;
        let Shape::Disc {
            diameter,
            thickness,
        } = *shape
        else {
            return Err("a Brazilian test needs a disc".into());
        };
        let spec = BrazilianSpec {
            diameter,
            thickness,
            pace: Pace {
                speed: self.speed_m_per_s,
                ramp_time: self.ramp_s,
                sample_every: self.sample_every,
                max_steps: self.max_steps,
                stop_fraction: self.stop_fraction,
                max_strain: self.max_strain,
                frames,
            },
        };
        let r = pool
            .install(|| run_brazilian(&mut sim, &spec))
            .map_err(|e| e.to_string())?;
        let curve = Curve {
            columns: [
                "time_s",
                "platen_displacement_m",
                "platen_strain",
                "load_n",
                "splitting_stress_pa",
                "centre_stress_pa",
                "broken_bonds",
            ]
            .map(String::from)
            .to_vec(),
            rows: r
                .curve
                .iter()
                .map(|s| {
                    vec![
                        s.time_s,
                        s.platen_displacement_m,
                        s.platen_strain,
                        s.load_n,
                        s.splitting_stress_pa,
                        s.centre_stress_pa,
                        s.broken_bonds as f64,
                    ]
                })
                .collect(),
            title: "Brazilian test".into(),
            axes: ("platen approach over the diameter".into(), "stress".into()),
            series: vec![("2P/(πDt)".into(), 2, 4), ("centre".into(), 2, 5)],
        };
        let measured = Measured::Brazilian(BrazilianMeasured {
            properties: r.properties,
            failed: r.failed,
            ejected: r.ejected,
            debris_lost: r.debris_lost,
        });
        Ok(Outcome {
            measured,
            steps: r.steps,
            curve,
            time_step: None,
        })
    }

    fn missing_hint(&self, _property: Property, _replicas: &[&Measured]) -> String {
        "the disc did not fall past a peak before brazilian.max_strain: raise it".into()
    }
}
