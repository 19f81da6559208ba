//! The drop test (thesis §5.3.1, the "damping test"): a bonded body falls under gravity onto a
//! rigid floor and bounces. The centre-of-mass height over time gives the rebound curve. The
//! restitution of each bounce is measured, not inferred from apex heights: `e = v_out / v_in`
//! with `v_in` the centre of mass's speed towards the floor in the step before the first
//! contact and `v_out` its speed away from it when the last contact of the bounce ends.
//!
//! A bonded body also rings after an impact: part of the energy the floor gives back goes
//! into internal vibration (kinetic energy relative to the rigid motion plus elastic energy)
//! instead of the centre of mass. Each bounce reports that share when `e` is taken; above
//! [`RINGING_SHARE_LIMIT`] the body, not the contact law, decides its `e`.
//!
//! Free flight is ballistic for the centre of mass. When `skip_flight` is on, once no sphere
//! is near the floor and the internal motion has had `integrate_after_contact_s` to ring
//! down, the body is moved along its parabola analytically to just above the floor instead
//! of being integrated for millions of steps.

pub mod fit;
mod settings;
pub use settings::*;

use crate::dem::{Diverged, Simulation};
use crate::experiment::floor::{lowest_gap, resolve_lone_contact};
use glam::DVec3;
use serde::Serialize;

/// Settings of a drop test. The floor is the plane z = 0 (wall 0 of the simulation).
#[derive(Clone, Debug, PartialEq)]
pub struct DropSpec {
    /// Gravitational acceleration, m/s² (positive; acts along −z).
    pub gravity: f64,
    /// Number of bounces to record.
    pub bounces: usize,
    /// Advance free flight analytically.
    pub skip_flight: bool,
    /// Time to keep integrating after a contact ends before skipping, s.
    pub integrate_after_contact_s: f64,
    /// Skip only once the internal kinetic energy (relative to rigid motion), at its largest
    /// over the last few checks, is below this fraction of the centre-of-mass kinetic energy.
    pub internal_energy_fraction: f64,
    /// Gap above the floor at which a skipped flight ends, as a fraction of the mean radius.
    pub landing_gap: f64,
    /// Record the height every this many steps.
    pub sample_every: u64,
    /// Hard limit on integrated steps.
    pub max_steps: u64,
    /// Stop once this much time has passed since the release, s (also before `bounces`).
    pub until_s: Option<f64>,
    /// ParaView frames (integrated steps only), if wanted.
    pub frames: Option<crate::experiment::vtk::Frames>,
}

impl Default for DropSpec {
    fn default() -> Self {
        Self {
            gravity: 9.81,
            bounces: 3,
            skip_flight: true,
            integrate_after_contact_s: 0.0,
            internal_energy_fraction: 1e-3,
            landing_gap: 0.05,
            sample_every: 100,
            max_steps: 50_000_000,
            until_s: None,
            frames: None,
        }
    }
}

/// Outcome of a drop test.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct DropResult {
    /// Drop height of the lowest point, m.
    pub drop_height_m: f64,
    /// Apex height of the lowest point after each bounce, m.
    pub apex_heights_m: Vec<f64>,
    /// Restitution of each bounce.
    pub restitution: Vec<f64>,
    /// Impact speed of the centre of mass in each bounce, m/s.
    pub impact_speeds_m_per_s: Vec<f64>,
    /// Rebound speed of the centre of mass in each bounce, m/s.
    pub rebound_speeds_m_per_s: Vec<f64>,
    /// Share of the energy in internal ringing when each bounce's contact ended.
    pub ringing_energy_share: Vec<f64>,
    /// (time s, height of the lowest point of the undeformed body m) samples.
    pub curve: Vec<(f64, f64)>,
    /// Steps integrated.
    pub steps: u64,
    /// Simulated time covered analytically, s.
    pub skipped_s: f64,
    /// Time step used, s.
    pub time_step_s: f64,
}

impl DropResult {
    /// Drops from several heights as one result: their bounces in the order of the drops,
    /// the first drop's height and curve, steps and skipped time summed.
    pub fn joined(drops: Vec<DropResult>) -> DropResult {
        let mut drops = drops.into_iter();
        let mut all = drops.next().expect("at least one drop");
        for d in drops {
            all.apex_heights_m.extend(d.apex_heights_m);
            all.restitution.extend(d.restitution);
            all.impact_speeds_m_per_s.extend(d.impact_speeds_m_per_s);
            all.rebound_speeds_m_per_s.extend(d.rebound_speeds_m_per_s);
            all.ringing_energy_share.extend(d.ringing_energy_share);
            all.steps += d.steps;
            all.skipped_s += d.skipped_s;
        }
        all
    }
}

/// Samples of the height on each skipped flight's parabola.
const FLIGHT_SAMPLES: usize = 64;

/// Steps between internal-energy checks, and how many checks make "recent".
const CHECK_EVERY: u64 = 50;
const RECENT: usize = 8;

/// The largest share of a bounce's energy in internal ringing (when its contact ends) for
/// which its restitution is the floor contact's: above it, the ringing that the impact
/// excites (or that was left from the last one) takes or gives back a part of the rebound
/// that depends on the phase of the vibration, and `e` varies from bounce to bounce.
pub const RINGING_SHARE_LIMIT: f64 = 0.02;

/// Share of the energy held by internal motion: kinetic energy relative to the rigid motion
/// plus the elastic energy of bonds and contacts inside the body (tracking on), over that
/// plus the kinetic energy of the centre of mass. What the floor's springs still hold when
/// their force has fallen to zero is the contact law's loss, not the body's ringing.
fn ringing_share(sim: &Simulation, mass: f64) -> f64 {
    let elastic = sim.energy().map_or(0.0, |e| e.potential - e.walls);
    let internal = internal_kinetic_energy(sim) + elastic;
    let (_, v) = sim.centre_of_mass();
    let rigid = 0.5 * mass * v.length_squared();
    if internal + rigid > 0.0 {
        internal / (internal + rigid)
    } else {
        0.0
    }
}

/// Kinetic energy of the motion relative to the rigid translation and rotation, J.
fn internal_kinetic_energy(sim: &Simulation) -> f64 {
    let (c, v_c) = sim.centre_of_mass();
    let w = sim.rigid_angular_velocity();
    let p = &sim.particles;
    (0..p.len())
        .filter(|&i| p.group[i] == 0)
        .map(|i| {
            let rel = p.velocity[i] - v_c - w.cross(p.position[i] - c);
            let spin = p.angular_velocity[i] - w;
            0.5 * p.mass[i] * rel.length_squared() + 0.5 * p.inertia[i] * spin.length_squared()
        })
        .sum()
}

/// Run a drop test: `sim` holds the body (at rest, its lowest point `height` above the
/// floor) with gravity −z and the floor as wall 0.
pub fn run_drop(
    sim: &mut Simulation,
    height: f64,
    spec: &DropSpec,
) -> Result<DropResult, Diverged> {
    resolve_lone_contact(sim);
    let gap0 = lowest_gap(sim);
    let lift = DVec3::new(0.0, 0.0, height - gap0);
    sim.drift_rigidly(lift, DVec3::ZERO, 0.0);
    let (com0, _) = sim.centre_of_mass();
    // Height of the lowest point = centre-of-mass height − this offset (undeformed body).
    let offset = com0.z - height;
    let g = spec.gravity;
    let landing = spec.landing_gap * sim.particles.mean_radius();
    let mut result = DropResult {
        drop_height_m: height,
        apex_heights_m: Vec::new(),
        restitution: Vec::new(),
        impact_speeds_m_per_s: Vec::new(),
        rebound_speeds_m_per_s: Vec::new(),
        ringing_energy_share: Vec::new(),
        curve: vec![(sim.time(), height)],
        steps: 0,
        skipped_s: 0.0,
        time_step_s: sim.dt(),
    };
    sim.track_energy(true);
    let mut in_contact = false;
    let mut bounced = false; // a contact has ended and the body is rising
                             // Centre-of-mass speeds of the bounce under way: towards the floor before its first
                             // contact, away from it when its last contact ended, and the ringing share then.
    let mut impact_speed: Option<f64> = None;
    let mut rebound = (0.0, 0.0);
    let mut left_at = f64::NEG_INFINITY;
    let mut last_vz = 0.0;
    let mut best = f64::NEG_INFINITY;
    // One analytic flight between two contacts.
    let mut may_skip = true;
    let mass: f64 = (0..sim.particles.len())
        .filter(|&i| sim.particles.group[i] == 0)
        .map(|i| sim.particles.mass[i])
        .sum();
    // The body starts at rest, so its internal motion is quiet.
    let mut recent_internal: std::collections::VecDeque<f64> =
        std::iter::repeat_n(0.0, RECENT).collect();
    let released = sim.time();
    let until = spec.until_s.map_or(f64::INFINITY, |t| released + t);
    while result.apex_heights_m.len() < spec.bounces
        && result.steps < spec.max_steps
        && sim.time() < until
    {
        let (com, v) = sim.centre_of_mass();
        let gap = lowest_gap(sim);
        let quiet = recent_internal.iter().cloned().fold(0.0, f64::max)
            <= spec.internal_energy_fraction * 0.5 * mass * v.length_squared()
            && recent_internal.len() == RECENT;
        if spec.skip_flight
            && may_skip
            && quiet
            && !in_contact
            && gap > 2.0 * landing
            && sim.time() - left_at >= spec.integrate_after_contact_s
        {
            may_skip = false;
            // Ballistic flight until the turning body is `landing` above the floor.
            let t = landing_time(
                sim,
                g,
                landing,
                (v.z + (v.z * v.z + 2.0 * g * gap).sqrt()) / g,
            );
            if bounced && v.z > 0.0 {
                let apex = com.z + v.z * v.z / (2.0 * g) - offset;
                record_bounce(&mut result, apex, impact_speed.take(), rebound);
                bounced = false;
            }
            // The height over the skipped flight, on its parabola (with the apex).
            let apex_at = v.z / g;
            let mut times: Vec<f64> = (1..FLIGHT_SAMPLES)
                .map(|k| t * k as f64 / FLIGHT_SAMPLES as f64)
                .chain((apex_at > 0.0 && apex_at < t).then_some(apex_at))
                .collect();
            times.sort_by(f64::total_cmp);
            let now = sim.time();
            result.curve.extend(
                times
                    .into_iter()
                    .map(|s| (now + s, com.z + v.z * s - 0.5 * g * s * s - offset)),
            );
            sim.drift_rigidly(
                DVec3::new(v.x * t, v.y * t, v.z * t - 0.5 * g * t * t),
                DVec3::new(0.0, 0.0, -g * t),
                t,
            );
            result.skipped_s += t;
            result
                .curve
                .push((sim.time(), lowest_gap_height(sim, offset)));
            last_vz = v.z - g * t;
            continue;
        }
        if spec
            .frames
            .as_ref()
            .is_some_and(|f| f.due_next(result.steps))
        {
            sim.record_next_step();
        }
        let v_before = v;
        sim.step()?;
        result.steps += 1;
        crate::experiment::vtk::write_if_due(spec.frames.as_ref(), sim, result.steps);
        let touching = sim.wall_load(0) != DVec3::ZERO;
        if touching && !in_contact && impact_speed.is_none() {
            impact_speed = Some(-v_before.z);
        }
        let (com, v) = sim.centre_of_mass();
        if in_contact && !touching {
            left_at = sim.time();
            may_skip = true;
            bounced = true;
            best = f64::NEG_INFINITY;
            rebound = (v.z, ringing_share(sim, mass));
        }
        in_contact = touching;
        if bounced {
            best = best.max(com.z - offset);
            if last_vz > 0.0 && v.z <= 0.0 {
                result.curve.push((sim.time(), best));
                record_bounce(&mut result, best, impact_speed.take(), rebound);
                bounced = false;
            }
        }
        last_vz = v.z;
        if result.steps % spec.sample_every == 0 {
            result.curve.push((sim.time(), com.z - offset));
        }
        if spec.skip_flight && result.steps % CHECK_EVERY == 0 {
            recent_internal.push_back(internal_kinetic_energy(sim));
            if recent_internal.len() > RECENT {
                recent_internal.pop_front();
            }
        }
    }
    Ok(result)
}

/// First time the lowest sphere of the body, moving ballistically and turning rigidly, comes
/// within `landing` of the floor (searched on [0, `t_floor`], the time the centre of mass
/// alone would need to fall by the current gap).
fn landing_time(sim: &Simulation, g: f64, landing: f64, t_floor: f64) -> f64 {
    let (c, v) = sim.centre_of_mass();
    let w = sim.rigid_angular_velocity();
    let offsets: Vec<(DVec3, f64)> = sim
        .particles
        .position
        .iter()
        .zip(&sim.particles.radius)
        .map(|(x, r)| (*x - c, *r))
        .collect();
    let gap_at = |t: f64| -> f64 {
        let angle = w.length() * t;
        let rot = if angle > 0.0 {
            glam::DMat3::from_axis_angle(w.normalize(), angle)
        } else {
            glam::DMat3::IDENTITY
        };
        let cz = c.z + v.z * t - 0.5 * g * t * t;
        offsets
            .iter()
            .map(|(d, r)| cz + (rot * *d).z - r)
            .fold(f64::INFINITY, f64::min)
            - landing
    };
    // Scan for the first crossing, then bisect.
    let samples = 256;
    let mut lo = 0.0;
    let mut hi = t_floor;
    for k in 1..=samples {
        let t = t_floor * k as f64 / samples as f64;
        if gap_at(t) <= 0.0 {
            hi = t;
            break;
        }
        lo = t;
    }
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if gap_at(mid) > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    lo
}

fn lowest_gap_height(sim: &Simulation, offset: f64) -> f64 {
    sim.centre_of_mass().0.z - offset
}

/// Close a bounce: its apex (m), its measured impact speed and its rebound velocity and
/// ringing share at the end of contact.
fn record_bounce(result: &mut DropResult, apex: f64, impact: Option<f64>, rebound: (f64, f64)) {
    let v_in = impact.unwrap_or(f64::NAN);
    let (v_out, share) = rebound;
    // NaN, not a number that looks measured, if the bounce had no recorded impact.
    result.restitution.push(if v_in > 0.0 {
        v_out.max(0.0) / v_in
    } else {
        f64::NAN
    });
    result.impact_speeds_m_per_s.push(v_in);
    result.rebound_speeds_m_per_s.push(v_out);
    result.ringing_energy_share.push(share);
    result.apex_heights_m.push(apex);
}
