//! The compression test as an experiment file gives it (`[compression]`): its settings and
//! their checks, what one replica measures, and its run between two platens.

use super::{run_compression, CompressionProperties, CompressionSpec};
use crate::experiment::clamps::defaults;
use crate::experiment::platens::{self, check_bonded, Pace, PlatenKeys};
use crate::experiment::{
    Bench, Curve, ExperimentKind, Measured, Outcome, Property, Surroundings, VirtualTest,
};
use crate::specimen::module::Module;
use crate::specimen::shapes::Shape;
use crate::util::check::FieldError;
use serde::{Deserialize, Serialize};

/// Compression test settings.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CompressionConfig {
    /// Speed of the top platen, m/s (it moves down; the bottom one stays).
    pub speed_m_per_s: f64,
    /// Velocity ramp, s.
    #[serde(default)]
    pub ramp_s: f64,
    /// Coulomb friction of the specimen on the platens (absent: the contact law's; 0: a
    /// lubricated platen, whose specimen is loaded uniformly).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub platen_friction: Option<f64>,
    /// Stop after the peak when the stress falls below this fraction of it.
    #[serde(default = "defaults::stop_fraction")]
    pub stop_fraction: f64,
    /// Stop at this platen strain (their approach over the specimen's length).
    #[serde(default = "defaults::max_strain")]
    pub max_strain: f64,
    /// Sample every this many steps.
    #[serde(default = "defaults::sample_every")]
    pub sample_every: u64,
    /// Upper limit on steps.
    #[serde(default = "defaults::max_steps")]
    pub max_steps: u64,
}

/// What one replica of a compression test measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CompressionMeasured {
    /// The properties of its curve.
    #[serde(flatten)]
    pub properties: CompressionProperties,
    /// Whether it ended past the peak.
    pub failed: bool,
    /// The sphere whose leaving the escape box after the peak ended the run, if one did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ejected: Option<usize>,
    /// Spheres without bonds (debris) that left the escape box and were taken out of the run.
    pub debris_lost: usize,
}

impl CompressionMeasured {
    /// The value of a compression property (None for another test's). A cylinder that
    /// never fell past its peak has no strength: its highest stress is only a bound.
    pub fn get(&self, property: Property) -> Option<f64> {
        let p = &self.properties;
        let past_peak = |v: f64| self.failed.then_some(v);
        match property {
            Property::CompressiveStrength => past_peak(p.strength_pa),
            Property::CompressionModulus => Some(p.youngs_modulus_pa),
            Property::CompressionPoissonRatio => Some(p.poisson_ratio),
            Property::CompressionStrainAtPeak => past_peak(p.strain_at_peak),
            _ => None,
        }
    }
}

/// Length over diameter of a compression cylinder: ASTM D7012 asks 2.0–2.5, the ISRM 2.5–3.0.
pub const SLENDERNESS: (f64, f64) = (2.0, 3.0);

impl VirtualTest for CompressionConfig {
    fn kind(&self) -> ExperimentKind {
        ExperimentKind::Compression
    }

    fn validate(&self) -> Result<(), FieldError> {
        PlatenKeys {
            table: "compression",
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
        let Shape::Cylinder { diameter, length } = *shape else {
            return Err(FieldError::new(
                "specimen.shape",
                format!(
                    "a compression test needs a rock-cylinder, not {}",
                    shape.name()
                ),
            ));
        };
        let (lo, hi) = SLENDERNESS;
        let ratio = length / diameter;
        if !(lo..=hi).contains(&ratio) {
            return Err(FieldError::new(
                "specimen.dims",
                format!(
                    "the cylinder's length is {ratio:.3} diameters: a compression test needs {lo}–{hi} (ASTM D7012, ISRM), or end effects decide its strength"
                ),
            ));
        }
        Ok(())
    }

    fn check_bodies(&self, _shape: &Shape, bodies: &[Module]) -> Result<(), FieldError> {
        check_bonded("compression", bodies)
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
        let (area, length) = match *shape {
            Shape::Cylinder { diameter, length } => {
                (std::f64::consts::PI * diameter * diameter / 4.0, length)
            }
            _ => return Err("a compression test needs a cylinder".into()),
        };
        let spec = CompressionSpec {
            area,
            length,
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
            .install(|| run_compression(&mut sim, &spec))
            .map_err(|e| e.to_string())?;
        let curve = Curve {
            columns: [
                "time_s",
                "platen_displacement_m",
                "platen_strain",
                "axial_strain",
                "lateral_strain",
                "stress_pa",
                "stress_pa_at_lower_quarter",
                "stress_pa_at_upper_quarter",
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
                        s.axial_strain,
                        s.lateral_strain,
                        s.stress_pa,
                        s.plane_stresses_pa[0],
                        s.plane_stresses_pa[2],
                        s.broken_bonds as f64,
                    ]
                })
                .collect(),
            title: "Uniaxial compression test".into(),
            axes: ("axial strain".into(), "axial stress".into()),
            series: vec![("layers".into(), 3, 5), ("platens".into(), 2, 5)],
        };
        let measured = Measured::Compression(CompressionMeasured {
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
        "the cylinder did not fall past a peak before compression.max_strain: raise it".into()
    }
}
