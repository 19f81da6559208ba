//! The oblique impact test: a body (a bonded sphere, or one sphere) launched without spin at a
//! speed and an angle from the floor's normal onto a rigid floor, without gravity (over an
//! impact of microseconds it changes nothing). Measured at the centre of mass once the body
//! has left the floor: the normal and tangential restitution `v_n'/v_n` and `v_t'/v_t`, the
//! rebound angle from the normal and the spin about the axis normal to the plane of impact.
//! These are the quantities of Kharaz, Gorham & Salman 2001 (Powder Technology 120, 281–291).
//!
//! The impact lies in the x–z plane: the body moves along +x and −z; the floor is z = 0
//! (wall 0 of the simulation). Spin is positive in the sense of rolling along +x (+y).

pub mod fit;
mod settings;
pub use settings::*;

use crate::dem::{Diverged, Simulation};
use crate::experiment::floor::{lowest_gap, resolve_lone_contact};
use glam::DVec3;
use serde::Serialize;

/// Settings of one oblique impact.
#[derive(Clone, Debug, PartialEq)]
pub struct ObliqueSpec {
    /// Impact speed of the centre of mass, m/s.
    pub speed: f64,
    /// Impact angle from the floor's normal, degrees, in (0, 90).
    pub angle_deg: f64,
    /// Gap between the lowest sphere and the floor at launch, as a fraction of the mean
    /// radius.
    pub start_gap: f64,
    /// Hard limit on steps.
    pub max_steps: u64,
}

impl ObliqueSpec {
    /// An impact at `speed` m/s and `angle_deg` degrees from the normal, launched a tenth of
    /// a mean radius above the floor.
    pub fn new(speed: f64, angle_deg: f64) -> Self {
        Self {
            speed,
            angle_deg,
            start_gap: 0.1,
            max_steps: 10_000_000,
        }
    }
}

/// What one oblique impact measured.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct ObliqueResult {
    /// Impact angle from the normal, degrees.
    pub angle_deg: f64,
    /// Normal restitution `v_n' / v_n` of the centre of mass.
    pub normal_restitution: f64,
    /// Tangential restitution `v_t' / v_t` of the centre of mass.
    pub tangential_restitution: f64,
    /// Rebound angle of the centre of mass from the normal, degrees.
    pub rebound_angle_deg: f64,
    /// Rigid spin after the impact about the axis normal to the plane of impact, rad/s
    /// (positive: rolling forward).
    pub spin_rad_per_s: f64,
    /// From the first touch to the end of the last contact, s.
    pub contact_time_s: f64,
    /// Steps integrated.
    pub steps: u64,
    /// Time step used, s.
    pub time_step_s: f64,
}

/// Why an oblique impact gave no result.
#[derive(Debug, thiserror::Error)]
pub enum ObliqueError {
    /// The simulation failed.
    #[error(transparent)]
    Diverged(#[from] Diverged),
    /// The body was still at the floor, or had not reached it, after every step allowed.
    #[error("no rebound within {steps} steps (touched the floor: {touched})")]
    NoRebound {
        /// Steps run.
        steps: u64,
        /// Whether it reached the floor.
        touched: bool,
    },
}

/// Run one oblique impact on `sim`: the body at rest, the floor as wall 0, no gravity.
/// The impact ends once the body has left the floor and is farther from it than at launch.
pub fn run_oblique(
    sim: &mut Simulation,
    spec: &ObliqueSpec,
) -> Result<ObliqueResult, ObliqueError> {
    resolve_lone_contact(sim);
    let gap = spec.start_gap * sim.particles.mean_radius();
    let (sin, cos) = spec.angle_deg.to_radians().sin_cos();
    let v_in = DVec3::new(spec.speed * sin, 0.0, -spec.speed * cos);
    sim.drift_rigidly(DVec3::new(0.0, 0.0, gap - lowest_gap(sim)), v_in, 0.0);
    let (mut touched_at, mut left_at) = (None, f64::NAN);
    let mut in_contact = false;
    let mut steps = 0u64;
    let mut rebounded = false;
    while steps < spec.max_steps {
        sim.step()?;
        steps += 1;
        let touching = sim.wall_load(0) != DVec3::ZERO;
        if touching && touched_at.is_none() {
            touched_at = Some(sim.time());
        }
        if in_contact && !touching {
            left_at = sim.time();
        }
        in_contact = touching;
        if touched_at.is_some() && !touching && lowest_gap(sim) > gap {
            rebounded = true;
            break;
        }
    }
    if !rebounded {
        return Err(ObliqueError::NoRebound {
            steps,
            touched: touched_at.is_some(),
        });
    }
    let (_, v) = sim.centre_of_mass();
    let spin = sim.rigid_angular_velocity().y;
    let (v_n, v_t) = (spec.speed * cos, spec.speed * sin);
    Ok(ObliqueResult {
        angle_deg: spec.angle_deg,
        normal_restitution: v.z / v_n,
        tangential_restitution: v.x / v_t,
        rebound_angle_deg: v.x.atan2(v.z).to_degrees(),
        spin_rad_per_s: spin,
        contact_time_s: touched_at.map_or(f64::NAN, |t| left_at - t),
        steps,
        time_step_s: sim.dt(),
    })
}
