//! Oblique impacts as an experiment file gives them (`[oblique]`): their settings and checks,
//! what one replica measures angle by angle, and their run: one fresh body per angle, the
//! angles side by side on the worker's threads.

use super::{run_oblique, ObliqueResult, ObliqueSpec};
use crate::experiment::{
    Bench, Curve, ExperimentKind, Measured, Outcome, Property, Surroundings, VirtualTest,
};
use crate::specimen::shapes::Shape;
use crate::util::check::{at_least, within, FieldError};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Oblique impact settings: one impact per angle, all at one speed, without gravity.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ObliqueConfig {
    /// Impact speed of the centre of mass, m/s.
    pub speed_m_per_s: f64,
    /// Impact angles from the floor's normal, degrees: increasing, each in (0, 90).
    pub angles_deg: Vec<f64>,
    /// Hard limit on steps per impact.
    #[serde(default = "oblique_max_steps")]
    pub max_steps: u64,
}

fn oblique_max_steps() -> u64 {
    10_000_000
}

/// The most angles an oblique impact file may list.
pub const MAX_ANGLES: usize = 1000;

/// The fastest impact, m/s: beyond the speed of sound in steel an impact is no longer a
/// rebound.
pub const MAX_SPEED_M_PER_S: f64 = 5e3;

/// What one replica of an oblique impact test measured, angle by angle.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ObliqueMeasured {
    /// Impact speed, m/s.
    pub speed_m_per_s: f64,
    /// Impact angles from the normal, degrees.
    pub angles_deg: Vec<f64>,
    /// Normal restitution of the centre of mass at each angle.
    pub normal_restitution: Vec<f64>,
    /// Tangential restitution of the centre of mass at each angle.
    pub tangential_restitution: Vec<f64>,
    /// Rebound angle from the normal at each angle, degrees.
    pub rebound_angle_deg: Vec<f64>,
    /// Spin after impact at each angle, rad/s (positive: rolling forward).
    pub spin_rad_per_s: Vec<f64>,
    /// Contact time at each angle, s.
    pub contact_time_s: Vec<f64>,
}

/// Check a list of impact angles (`field` names it): 1 to [`MAX_ANGLES`], each in (0, 90)
/// degrees from the normal, increasing without repeats.
pub fn check_angles(field: &str, angles: &[f64]) -> Result<(), FieldError> {
    if angles.is_empty() || angles.len() > MAX_ANGLES {
        return Err(FieldError::new(
            field,
            format!("give 1 to {MAX_ANGLES} angles, got {}", angles.len()),
        ));
    }
    for (k, &a) in angles.iter().enumerate() {
        if !(a > 0.0 && a < 90.0) {
            return Err(FieldError::new(
                field,
                format!("angles lie in (0, 90) degrees from the normal, got {a}"),
            ));
        }
        if k > 0 && a <= angles[k - 1] {
            return Err(FieldError::new(
                field,
                format!(
                    "angles must increase, without repeats: {} then {a}",
                    angles[k - 1]
                ),
            ));
        }
    }
    Ok(())
}

impl VirtualTest for ObliqueConfig {
    fn kind(&self) -> ExperimentKind {
        ExperimentKind::Oblique
    }

    fn validate(&self) -> Result<(), FieldError> {
        within(
            "oblique.speed_m_per_s",
            self.speed_m_per_s,
            f64::MIN_POSITIVE,
            MAX_SPEED_M_PER_S,
        )?;
        check_angles("oblique.angles_deg", &self.angles_deg)?;
        at_least("oblique.max_steps", self.max_steps, 1)
    }

    fn check_shape(&self, shape: &Shape) -> Result<(), FieldError> {
        if shape.name() != "sphere" {
            return Err(FieldError::new(
                "specimen.shape",
                format!("an oblique impact needs a sphere, not {}", shape.name()),
            ));
        }
        Ok(())
    }

    /// The sphere is launched at the floor and flies off it by design.
    fn escape_box(
        &self,
        _body: &crate::specimen::module::Module,
    ) -> Option<(glam::DVec3, glam::DVec3)> {
        None
    }

    fn surroundings(&self, _body: &crate::specimen::module::Module) -> Surroundings {
        Surroundings::floor(0.0)
    }

    fn run(&self, bench: Bench<'_>) -> Result<Outcome, String> {
        let Bench {
            sim, fresh, pool, ..
        } = bench;
        let impacts = pool
            .install(|| {
                self.angles_deg
                    .par_iter()
                    .map(|&angle: &f64| {
                        let spec = ObliqueSpec {
                            max_steps: self.max_steps,
                            ..ObliqueSpec::new(self.speed_m_per_s, angle)
                        };
                        run_oblique(&mut fresh(), &spec)
                    })
                    .collect::<Result<Vec<_>, _>>()
            })
            .map_err(|e| e.to_string())?;
        let steps = impacts.iter().map(|r| r.steps).sum();
        let time_step = impacts.first().map_or(sim.dt(), |r| r.time_step_s);
        let curve = Curve {
            columns: [
                "angle_deg",
                "normal_restitution",
                "tangential_restitution",
                "rebound_angle_deg",
                "spin_rad_per_s",
            ]
            .map(String::from)
            .to_vec(),
            rows: impacts
                .iter()
                .map(|r| {
                    vec![
                        r.angle_deg,
                        r.normal_restitution,
                        r.tangential_restitution,
                        r.rebound_angle_deg,
                        r.spin_rad_per_s,
                    ]
                })
                .collect(),
            title: "Oblique impact".into(),
            axes: ("impact angle from the normal".into(), "restitution".into()),
            series: vec![("tangential".into(), 0, 2), ("normal".into(), 0, 1)],
        };
        let column = |f: fn(&ObliqueResult) -> f64| impacts.iter().map(f).collect();
        let measured = Measured::Oblique(ObliqueMeasured {
            speed_m_per_s: self.speed_m_per_s,
            angles_deg: column(|r| r.angle_deg),
            normal_restitution: column(|r| r.normal_restitution),
            tangential_restitution: column(|r| r.tangential_restitution),
            rebound_angle_deg: column(|r| r.rebound_angle_deg),
            spin_rad_per_s: column(|r| r.spin_rad_per_s),
            contact_time_s: column(|r| r.contact_time_s),
        });
        Ok(Outcome {
            measured,
            steps,
            curve,
            time_step: Some(time_step),
        })
    }

    fn missing_hint(&self, _property: Property, _replicas: &[&Measured]) -> String {
        "did the sphere rebound?".into()
    }
}
