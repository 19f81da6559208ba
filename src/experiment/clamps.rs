//! Clamps of the clamp-driven tests (tensile and shear, thesis §4.3.1): the clamp zones at the
//! specimen's z ends, the top clamp's velocity ramp and the loop that drives it, samples and
//! stops at fracture or a strain limit; the layer sensors between the clamps and the clamp
//! path.

use super::sensors::DisplacementSensor;
use crate::dem::{Diverged, Simulation};
use glam::DVec3;

/// Group ids of the clamp zones (tensile and shear tests).
pub(crate) const BOTTOM: u16 = 1;
pub(crate) const TOP: u16 = 2;

/// Make the spheres within `clamp_length` of the lowest and highest z the BOTTOM and TOP
/// clamp groups; returns the z of every sphere and the free length between the clamps.
pub(crate) fn clamp_ends(sim: &mut Simulation, clamp_length: f64) -> (Vec<f64>, f64) {
    let z: Vec<f64> = sim.particles.position.iter().map(|p| p.z).collect();
    let zmin = z.iter().cloned().fold(f64::INFINITY, f64::min);
    let zmax = z.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    for (i, &zi) in z.iter().enumerate() {
        if zi < zmin + clamp_length {
            sim.set_group(i, BOTTOM);
        } else if zi > zmax - clamp_length {
            sim.set_group(i, TOP);
        }
    }
    sim.recompute_time_step();
    // Per-bond forces are needed only in the sampled steps.
    sim.set_record_forces(false);
    let free_length = (zmax - clamp_length) - (zmin + clamp_length);
    (z, free_length)
}

/// Half-cosine ramp from 0 to 1 over `ramp_time`, s.
pub(crate) fn ramp(t: f64, ramp_time: f64) -> f64 {
    if ramp_time > 0.0 && t < ramp_time {
        0.5 * (1.0 - (std::f64::consts::PI * t / ramp_time).cos())
    } else {
        1.0
    }
}

/// Two layers of free particles (one mean radius thick) at `z = ∓offset` and the distance
/// between their mean reference heights, m: the gauge of an extensometer or a shear-strain
/// sensor. `z` holds the particles' heights relative to the specimen centre.
pub(crate) fn layer_pair(
    sim: &Simulation,
    z: &[f64],
    offset: f64,
) -> (DisplacementSensor, DisplacementSensor, f64) {
    let r_mean = sim.particles.mean_radius();
    let band = |centre: f64| -> Vec<usize> {
        (0..z.len())
            .filter(|&i| (z[i] - centre).abs() < r_mean && sim.particles.group[i] == 0)
            .collect()
    };
    let lower = DisplacementSensor::new(sim, band(-offset));
    let upper = DisplacementSensor::new(sim, band(offset));
    let mean_z = |s: &DisplacementSensor| {
        s.reference.iter().map(|p| p.z).sum::<f64>() / s.reference.len().max(1) as f64
    };
    let span = mean_z(&upper) - mean_z(&lower);
    (lower, upper, span)
}

/// A sensor on one particle of the moving clamp: the clamp path.
pub(crate) fn clamp_probe(sim: &Simulation) -> DisplacementSensor {
    let one = (0..sim.particles.len())
        .filter(|&i| sim.particles.group[i] == TOP)
        .take(1)
        .collect();
    DisplacementSensor::new(sim, one)
}

/// How a clamp-driven test (tensile or shear) moves its top clamp, samples and stops.
#[derive(Clone, Debug, PartialEq)]
pub struct Loading {
    /// Velocity of the top clamp after the ramp, m/s.
    pub velocity: DVec3,
    /// Duration of the half-cosine velocity ramp, s.
    pub ramp_time: f64,
    /// Record a sample every this many steps.
    pub sample_every: u64,
    /// Hard limit on steps.
    pub max_steps: u64,
    /// After the peak, stop when the test's load falls below this fraction of it (once a
    /// bond has broken).
    pub stop_fraction: f64,
    /// Stop when the clamp-path strain exceeds this.
    pub max_strain: f64,
    /// ParaView frames, if wanted.
    pub frames: Option<crate::experiment::vtk::Frames>,
    /// A second, faster pace for the plastic range (ISO 6892-1 method A allows a higher
    /// strain rate there than in the elastic range): when to switch, and the velocity
    /// (m/s), reached through a half-cosine ramp of `ramp_time`.
    pub later: Option<(PaceSwitch, DVec3)>,
}

/// When a clamp-driven test switches to its faster pace.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PaceSwitch {
    /// Once the clamp path passes this strain.
    ClampStrain(f64),
    /// Once the specimen yields: the load's tangent against the clamp strain, over the last
    /// [`YIELD_SPAN`] samples, has fallen below [`YIELD_TANGENT`] of the largest it had.
    /// A metal with a higher yield strain so switches later, and never before it yields.
    Yield,
}

/// Samples over which the yield switch takes the load's tangent (a secant, steadier than
/// one interval against the sensors' ringing).
pub const YIELD_SPAN: usize = 4;

/// Share of the elastic tangent below which the yield switch takes the specimen as yielded.
pub const YIELD_TANGENT: f64 = 0.5;

/// The online yield test of [`PaceSwitch::Yield`].
#[derive(Default)]
struct YieldWatch {
    recent: std::collections::VecDeque<(f64, f64)>,
    steepest: f64,
}

impl YieldWatch {
    /// Add a sample (clamp strain, load); true once the specimen has yielded.
    fn yielded(&mut self, clamp_strain: f64, force: f64) -> bool {
        self.recent.push_back((clamp_strain, force));
        if self.recent.len() <= YIELD_SPAN {
            return false;
        }
        self.recent.pop_front();
        let (first, last) = (self.recent[0], self.recent[YIELD_SPAN - 1]);
        let run = last.0 - first.0;
        if run <= 0.0 {
            return false;
        }
        let tangent = (last.1 - first.1) / run;
        self.steepest = self.steepest.max(tangent);
        self.steepest > 0.0 && last.1 > 0.0 && tangent < YIELD_TANGENT * self.steepest
    }
}

/// What one sample of a clamp-driven test reports to the loop.
pub(crate) struct Reading {
    /// The load the stop rule follows, N.
    pub force: f64,
    /// Clamp-path strain.
    pub clamp_strain: f64,
}

/// Drive the top clamp through its ramp, step, and every `sample_every` steps call `sample`
/// (with the bonds broken so far). Stops at fracture (the load fell below `stop_fraction` of
/// its peak after a bond broke), at `max_strain` of the clamp path or after `max_steps`.
/// Returns the steps run and whether it ended by fracture.
pub(crate) fn drive(
    sim: &mut Simulation,
    loading: &Loading,
    mut sample: impl FnMut(&mut Simulation, usize) -> Reading,
) -> Result<(u64, bool), Diverged> {
    let mut peak = 0.0f64;
    let mut broken_total = 0usize;
    let mut step = 0u64;
    // When the faster pace began (None: not yet).
    let mut faster_since: Option<f64> = None;
    let mut watch = YieldWatch::default();
    while step < loading.max_steps {
        let mut velocity = loading.velocity * ramp(sim.time(), loading.ramp_time);
        if let (Some(since), Some((_, fast))) = (faster_since, loading.later) {
            let t = ramp(sim.time() - since, loading.ramp_time);
            velocity = velocity * (1.0 - t) + fast * t;
        }
        sim.set_group_velocity(TOP, velocity);
        if (step + 1) % loading.sample_every == 0
            || loading.frames.as_ref().is_some_and(|f| f.due_next(step))
        {
            sim.record_next_step();
        }
        broken_total += sim.step()?.bonds_broken;
        step += 1;
        crate::experiment::vtk::write_if_due(loading.frames.as_ref(), sim, step);
        if step % loading.sample_every != 0 {
            continue;
        }
        let reading = sample(sim, broken_total);
        if let (Some((switch, _)), None) = (loading.later, faster_since) {
            let now = match switch {
                PaceSwitch::ClampStrain(e) => reading.clamp_strain > e,
                PaceSwitch::Yield => watch.yielded(reading.clamp_strain, reading.force),
            };
            if now {
                faster_since = Some(sim.time());
            }
        }
        peak = peak.max(reading.force);
        if peak > 0.0 && reading.force < loading.stop_fraction * peak && broken_total > 0 {
            return Ok((step, true));
        }
        if reading.clamp_strain > loading.max_strain {
            break;
        }
    }
    Ok((step, false))
}

/// Half the free length between the clamp zones of a body whose axis is z (centred at
/// z = 0), less the largest radius, m: the reach of the part that neither clamp holds (see
/// `clamp_ends`), with room for a force plane to cut free spheres only.
pub fn free_half_length(body: &crate::specimen::module::Module, clamp: f64) -> f64 {
    let (low, high) = body
        .positions
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.z), hi.max(p.z))
        });
    let r_max = body.radii.iter().cloned().fold(0.0, f64::max);
    high.min(-low) - clamp - r_max
}

/// The smallest free half length of any body between clamp zones of `clamp_mm` each, m;
/// refused (as `field`) when the clamps leave none: a gauge layer would be empty or held.
pub fn check_free_length(
    field: &str,
    clamp_mm: f64,
    shape: &crate::specimen::shapes::Shape,
    bodies: &[crate::specimen::module::Module],
) -> Result<f64, crate::util::check::FieldError> {
    let free = bodies
        .iter()
        .map(|b| free_half_length(b, clamp_mm * 1e-3))
        .fold(f64::INFINITY, f64::min);
    if free <= 0.0 {
        let length_mm = 2e3 * shape.half_extents().z;
        return Err(crate::util::check::FieldError::new(
            field,
            format!(
                "two clamp zones of {clamp_mm} mm leave no free length on a {length_mm:.3} mm specimen"
            ),
        ));
    }
    Ok(free)
}

/// Defaults of the loading keys that the tensile and shear tables share.
pub mod defaults {
    /// Stop after the peak when the force falls below this fraction of it.
    pub fn stop_fraction() -> f64 {
        0.3
    }
    /// Stop at this clamp-path strain.
    pub fn max_strain() -> f64 {
        0.05
    }
    /// Sample every this many steps.
    pub fn sample_every() -> u64 {
        50
    }
    /// Upper limit on steps.
    pub fn max_steps() -> u64 {
        5_000_000
    }
}

/// Checks of the loading keys that the tensile and shear tables share (`table` names the
/// table in errors): a stop fraction in [0, 1], a positive strain limit, a sample interval
/// and a step limit that leaves room for three samples (fewer give no curve to read).
pub fn check_loading_keys(
    table: &str,
    stop_fraction: f64,
    max_strain: f64,
    sample_every: u64,
    max_steps: u64,
) -> Result<(), crate::util::check::FieldError> {
    use crate::util::check::{at_least, positive, within};
    within(&format!("{table}.stop_fraction"), stop_fraction, 0.0, 1.0)?;
    positive(&format!("{table}.max_strain"), max_strain)?;
    at_least(&format!("{table}.sample_every"), sample_every, 1)?;
    at_least(
        &format!("{table}.max_steps"),
        max_steps,
        sample_every.saturating_mul(3),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The clamp strain at which the yield switch fires on a bilinear curve (slope 200 GPa
    /// to `yield_strain`, 2 % of it after), sampled every 1e-5.
    fn switch_strain(yield_strain: f64) -> Option<f64> {
        let mut watch = YieldWatch::default();
        (1..2000).map(|k| 1e-5 * k as f64).find(|&e| {
            let force = 2e11 * e.min(yield_strain) + 4e9 * (e - yield_strain).max(0.0);
            watch.yielded(e, force)
        })
    }

    #[test]
    fn the_yield_switch_fires_just_past_yield_and_later_for_a_later_yield() {
        for yield_strain in [2e-3, 5e-3] {
            let at = switch_strain(yield_strain).expect("it switches");
            // Half the elastic tangent over four samples: past yield by at most three.
            assert!(
                at > yield_strain && at <= yield_strain + 3.5e-5,
                "switched at {at} for a yield at {yield_strain}"
            );
        }
        // A curve that stays straight never switches.
        let mut watch = YieldWatch::default();
        assert!((1..2000).all(|k| !watch.yielded(1e-5 * k as f64, 2e6 * k as f64)));
    }
}
