//! The shear test as an experiment file gives it (`[shear]`): its settings and their checks,
//! what one replica measures, and its run on a cut block.

use super::{run_shear, ShearProperties, ShearSpec};
use crate::experiment::clamps::{check_free_length, check_loading_keys, defaults, Loading};
use crate::experiment::{Bench, Curve, ExperimentKind, Measured, Outcome, Property, VirtualTest};
use crate::specimen::module::Module;
use crate::specimen::shapes::Shape;
use crate::util::check::{positive, FieldError};
use glam::DVec3;
use serde::{Deserialize, Serialize};

/// Shear test settings (the loading keys of the tensile table: `serde(flatten)` does not
/// combine with `deny_unknown_fields`, so the two structs declare them each).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ShearConfig {
    /// Top clamp velocity, m/s, parallel to the clamp faces (z component 0).
    pub velocity_m_per_s: [f64; 3],
    /// Velocity ramp, s.
    #[serde(default)]
    pub ramp_s: f64,
    /// Clamp zone thickness, mm.
    pub clamp_length_mm: f64,
    /// Stop after the peak when the force falls below this fraction of it.
    #[serde(default = "defaults::stop_fraction")]
    pub stop_fraction: f64,
    /// Stop at this clamp-path shear strain.
    #[serde(default = "defaults::max_strain")]
    pub max_strain: f64,
    /// Sample every this many steps.
    #[serde(default = "defaults::sample_every")]
    pub sample_every: u64,
    /// Upper limit on steps.
    #[serde(default = "defaults::max_steps")]
    pub max_steps: u64,
}

/// What one replica of a shear test measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ShearMeasured {
    /// The properties of its curve.
    #[serde(flatten)]
    pub properties: ShearProperties,
    /// Whether it ended by fracture.
    pub fractured: bool,
}

impl ShearMeasured {
    /// The value of a shear property (None for another test's).
    pub fn get(&self, property: Property) -> Option<f64> {
        let p = &self.properties;
        match property {
            Property::ShearModulus => Some(p.shear_modulus_pa),
            Property::ShearModulusClamp => Some(p.shear_modulus_clamp_pa),
            Property::ShearStrength => Some(p.shear_strength_pa),
            Property::ShearStrainAtPeak => Some(p.strain_at_peak),
            _ => None,
        }
    }
}

/// Stress window of the shear modulus, fractions of the largest stress before the first
/// bond breaks.
const SHEAR_MODULUS_WINDOW: (f64, f64) = (0.1, 1.0);

impl VirtualTest for ShearConfig {
    fn kind(&self) -> ExperimentKind {
        ExperimentKind::Shear
    }

    fn validate(&self) -> Result<(), FieldError> {
        let v = self.velocity_m_per_s;
        if v.iter().any(|x| !x.is_finite()) || v[2] != 0.0 || v[0] == 0.0 && v[1] == 0.0 {
            return Err(FieldError::new(
                "shear.velocity_m_per_s",
                "needs a nonzero x or y component and z = 0 (parallel to the clamps)",
            ));
        }
        positive("shear.clamp_length_mm", self.clamp_length_mm)?;
        check_loading_keys(
            "shear",
            self.stop_fraction,
            self.max_strain,
            self.sample_every,
            self.max_steps,
        )
    }

    fn check_shape(&self, shape: &Shape) -> Result<(), FieldError> {
        if shape.name() != "shear-block" {
            return Err(FieldError::new(
                "specimen.shape",
                format!("a shear test needs a shear-block, not {}", shape.name()),
            ));
        }
        Ok(())
    }

    fn check_bodies(&self, shape: &Shape, bodies: &[Module]) -> Result<(), FieldError> {
        check_free_length("shear.clamp_length_mm", self.clamp_length_mm, shape, bodies).map(|_| ())
    }

    fn run(&self, bench: Bench<'_>) -> Result<Outcome, String> {
        let Bench {
            mut sim,
            pool,
            shape,
            frames,
            ..
        } = bench;
        let (area, _, _) = shape.gauge().expect("a block");
        let spec = ShearSpec {
            clamp_length: self.clamp_length_mm * 1e-3,
            area,
            modulus_window: SHEAR_MODULUS_WINDOW,
            loading: Loading {
                later: None,
                velocity: DVec3::from(self.velocity_m_per_s),
                ramp_time: self.ramp_s,
                sample_every: self.sample_every,
                max_steps: self.max_steps,
                stop_fraction: self.stop_fraction,
                max_strain: self.max_strain,
                frames,
            },
        };
        let r = pool
            .install(|| run_shear(&mut sim, &spec))
            .map_err(|e| e.to_string())?;
        let curve = Curve {
            columns: [
                "time_s",
                "clamp_displacement_m",
                "clamp_strain",
                "shear_strain",
                "shear_stress_pa",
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
                        s.clamp_displacement_m,
                        s.clamp_strain,
                        s.strain,
                        s.stress_pa,
                        s.broken_bonds as f64,
                    ]
                })
                .collect(),
            title: "Shear test".into(),
            axes: ("shear strain".into(), "shear stress".into()),
            series: vec![("layers".into(), 3, 4), ("clamp path".into(), 2, 4)],
        };
        let measured = Measured::Shear(ShearMeasured {
            properties: r.properties,
            fractured: r.fractured,
        });
        Ok(Outcome {
            measured,
            steps: r.steps,
            curve,
            time_step: None,
        })
    }

    fn missing_hint(&self, _property: Property, _replicas: &[&Measured]) -> String {
        "did the block reach a peak? raise shear.max_strain".into()
    }
}
