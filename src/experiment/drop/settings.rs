//! The drop test as an experiment file gives it (`[drop]`): its settings and their checks,
//! what one replica measures, and its run: one drop, or one fresh body per drop height side
//! by side on the worker's threads.

use super::{run_drop, DropResult, DropSpec, RINGING_SHARE_LIMIT};
use crate::experiment::{
    Bench, Curve, ExperimentKind, Measured, Outcome, Property, Surroundings, VirtualTest,
};
use crate::specimen::module::Module;
use crate::specimen::shapes::Shape;
use crate::util::check::{positive, within, FieldError};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Drop test settings.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DropConfig {
    /// Drop height of the lowest point, mm (one drop; with `heights_mm`, leave it out).
    #[serde(default)]
    pub height_mm: f64,
    /// Drop heights of the lowest point, mm, for restitution against impact speed: one fresh
    /// body per height, the drops side by side on the worker's threads, their bounces
    /// reported in the order of the heights.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub heights_mm: Vec<f64>,
    /// Bounces to record.
    #[serde(default = "bounces")]
    pub bounces: usize,
    /// Advance free flight analytically.
    #[serde(default = "yes")]
    pub skip_flight: bool,
    /// Stop once this much time has passed since the release, s, even before `bounces`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub until_s: Option<f64>,
}

fn bounces() -> usize {
    3
}
fn yes() -> bool {
    true
}

/// Gravity of the drop test, m/s² (downwards along z).
pub const DROP_GRAVITY: f64 = 9.81;

/// The most drop heights a drop test file may list.
pub const MAX_HEIGHTS: usize = 1000;

/// The highest drop, mm (1 km: beyond it air, not the contact, decides the impact).
pub const MAX_HEIGHT_MM: f64 = 1e6;

/// The longest a drop test may run, s of simulated time.
pub const MAX_DROP_DURATION_S: f64 = 1e3;

/// The most bounces a drop test may record.
pub const MAX_BOUNCES: usize = 1000;

/// The lowest drop height, in mean sphere radii of the body. Below it the body barely leaves
/// the floor: a drop from next to nothing (1e-300 mm passed before) sits in its contact and
/// never bounces, and ran towards the step cap for minutes. At this height the first flight
/// clears the gap at which a skipped flight lands (0.05 r̄) twice over.
pub const MIN_DROP_HEIGHT_RADII: f64 = 0.1;

/// What one replica of a drop test measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DropMeasured {
    /// Apex height of the lowest point after each bounce, m.
    pub apex_heights_m: Vec<f64>,
    /// Restitution of each bounce: rebound over impact speed of the centre of mass.
    pub restitution: Vec<f64>,
    /// Impact speed of the centre of mass in each bounce, m/s.
    pub impact_speeds_m_per_s: Vec<f64>,
    /// Rebound speed of the centre of mass in each bounce, m/s.
    pub rebound_speeds_m_per_s: Vec<f64>,
    /// Share of the energy in internal ringing when each bounce's contact ended.
    pub ringing_energy_share: Vec<f64>,
    /// Whether every bounce's ringing share is below the limit for which its restitution
    /// is the floor contact's ([`RINGING_SHARE_LIMIT`]).
    pub ringing_below_limit: bool,
    /// Drop height of the lowest point, m.
    pub drop_height_m: f64,
    /// Simulated time covered analytically, s.
    pub skipped_flight_s: f64,
}

impl DropConfig {
    /// The drop heights asked for, mm, with the field that gives them.
    fn heights(&self) -> (&'static str, &[f64]) {
        if self.heights_mm.is_empty() {
            ("drop.height_mm", std::slice::from_ref(&self.height_mm))
        } else {
            ("drop.heights_mm", &self.heights_mm[..])
        }
    }
}

impl VirtualTest for DropConfig {
    fn kind(&self) -> ExperimentKind {
        ExperimentKind::Drop
    }

    fn validate(&self) -> Result<(), FieldError> {
        if self.heights_mm.is_empty() {
            positive("drop.height_mm", self.height_mm)?;
            within("drop.height_mm", self.height_mm, 0.0, MAX_HEIGHT_MM)?;
        } else {
            if self.height_mm != 0.0 {
                return Err(FieldError::new(
                    "drop.height_mm",
                    "give height_mm (one drop) or heights_mm (several), not both",
                ));
            }
            let field = "drop.heights_mm";
            if self.heights_mm.len() > MAX_HEIGHTS {
                return Err(FieldError::new(
                    field,
                    format!(
                        "give 1 to {MAX_HEIGHTS} heights, got {}",
                        self.heights_mm.len()
                    ),
                ));
            }
            for &h in &self.heights_mm {
                positive(field, h)?;
                within(field, h, 0.0, MAX_HEIGHT_MM)?;
            }
        }
        within("drop.bounces", self.bounces as f64, 1.0, MAX_BOUNCES as f64)?;
        if let Some(t) = self.until_s {
            positive("drop.until_s", t)?;
            within("drop.until_s", t, 0.0, MAX_DROP_DURATION_S)?;
        }
        Ok(())
    }

    fn check_shape(&self, _shape: &Shape) -> Result<(), FieldError> {
        Ok(())
    }

    /// Refuse drop heights below [`MIN_DROP_HEIGHT_RADII`] of the bodies' mean radius.
    fn check_bodies(&self, _shape: &Shape, bodies: &[Module]) -> Result<(), FieldError> {
        let Some(body) = bodies.first().filter(|b| !b.radii.is_empty()) else {
            return Ok(());
        };
        let mean_radius_mm = body.mean_radius() * 1e3;
        let lowest_mm = MIN_DROP_HEIGHT_RADII * mean_radius_mm;
        let (field, heights) = self.heights();
        if let Some(h) = heights.iter().find(|h| **h < lowest_mm) {
            return Err(FieldError::new(
                field,
                format!(
                    "{h:e} mm is below the lowest drop height, {MIN_DROP_HEIGHT_RADII} mean sphere radii ({lowest_mm:.3e} mm): the body would not leave the floor"
                ),
            ));
        }
        Ok(())
    }

    /// The sphere is launched at the floor and flies off it by design.
    fn escape_box(&self, _body: &Module) -> Option<(glam::DVec3, glam::DVec3)> {
        None
    }

    fn surroundings(&self, _body: &crate::specimen::module::Module) -> Surroundings {
        Surroundings::floor(DROP_GRAVITY)
    }

    fn run(&self, bench: Bench<'_>) -> Result<Outcome, String> {
        let Bench {
            mut sim,
            fresh,
            pool,
            frames,
            ..
        } = bench;
        let spec = DropSpec {
            gravity: DROP_GRAVITY,
            bounces: self.bounces,
            skip_flight: self.skip_flight,
            until_s: self.until_s,
            ..DropSpec::default()
        };
        let r = if self.heights_mm.is_empty() {
            let spec = DropSpec { frames, ..spec };
            pool.install(|| run_drop(&mut sim, self.height_mm * 1e-3, &spec))
        } else {
            // One fresh body per height, side by side; ParaView frames would mix them.
            pool.install(|| {
                self.heights_mm
                    .par_iter()
                    .map(|&h| run_drop(&mut fresh(), h * 1e-3, &spec))
                    .collect::<Result<Vec<_>, _>>()
            })
            .map(DropResult::joined)
        }
        .map_err(|e| e.to_string())?;
        let curve = Curve {
            columns: vec!["time_s".into(), "height_m".into()],
            rows: r.curve.iter().map(|(t, h)| vec![*t, *h]).collect(),
            title: "Drop test: height of the lowest point".into(),
            axes: ("time".into(), "height of the lowest point".into()),
            series: vec![("height".into(), 0, 1)],
        };
        let measured = Measured::Drop(DropMeasured {
            apex_heights_m: r.apex_heights_m,
            restitution: r.restitution,
            impact_speeds_m_per_s: r.impact_speeds_m_per_s,
            rebound_speeds_m_per_s: r.rebound_speeds_m_per_s,
            ringing_below_limit: r
                .ringing_energy_share
                .iter()
                .all(|&s| s < RINGING_SHARE_LIMIT),
            ringing_energy_share: r.ringing_energy_share,
            drop_height_m: r.drop_height_m,
            skipped_flight_s: r.skipped_s,
        });
        Ok(Outcome {
            measured,
            steps: r.steps,
            curve,
            time_step: Some(r.time_step_s),
        })
    }

    fn missing_hint(&self, _property: Property, _replicas: &[&Measured]) -> String {
        "did the body bounce?".into()
    }
}
