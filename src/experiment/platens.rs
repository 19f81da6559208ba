//! Two rigid platens of the rock tests (compression, Brazilian): walls 0 and 1 of the
//! simulation, placed on the cut body's lowest and highest sphere, the bottom one fixed and
//! the top one moving down through a half-cosine ramp; the loop that drives the top one,
//! samples and stops past the peak or at a strain limit; and the checks of the keys the
//! tests' tables share.

use super::clamps::ramp;
use super::vtk::Frames;
use super::Surroundings;
use crate::dem::{Diverged, Divergence, Simulation, Wall};
use crate::specimen::module::Module;
use crate::util::check::{within, FieldError};
use glam::DVec3;

/// How the top platen moves, samples and stops.
#[derive(Clone, Debug, PartialEq)]
pub struct Pace {
    /// Speed of the top platen after the ramp, m/s (downwards).
    pub speed: f64,
    /// Duration of the half-cosine velocity ramp, s.
    pub ramp_time: f64,
    /// Record a sample every this many steps.
    pub sample_every: u64,
    /// Hard limit on steps.
    pub max_steps: u64,
    /// After the peak, stop when the load falls below this fraction of it (once a bond has
    /// broken).
    pub stop_fraction: f64,
    /// Stop when the sampled strain exceeds this.
    pub max_strain: f64,
    /// ParaView frames, if wanted.
    pub frames: Option<Frames>,
}

/// What one sample reports to the loop.
pub struct Reading {
    /// The load the stop rule follows, N or Pa.
    pub load: f64,
    /// The strain the limit follows.
    pub strain: f64,
}

/// How a platen test's run ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriveEnd {
    /// Steps run.
    pub steps: u64,
    /// Whether it ended past the peak.
    pub past_peak: bool,
    /// The sphere whose leaving the escape box ended it after the peak, if one did.
    pub ejected: Option<usize>,
}

/// Below this share of its peak the load has passed it for good: a bonded sphere thrown out
/// of the escape box then belongs to a fragment of the failure (a brittle specimen bursts as
/// its stored energy is released), and it ends the test as the stop rule does instead of
/// failing it. (Spheres without bonds that leave the box are taken out of the run by the
/// engine at any time: [`VirtualTest::debris_may_leave`](super::VirtualTest::debris_may_leave).)
pub const PAST_PEAK: f64 = 0.9;

/// Drive the top platen (wall 1) and every `sample_every` steps call `sample` with the bonds
/// broken so far. A bonded sphere that leaves the escape box before the load has fallen
/// below [`PAST_PEAK`] of its peak fails the run, as every divergence does.
pub fn drive(
    sim: &mut Simulation,
    pace: &Pace,
    mut sample: impl FnMut(&mut Simulation, usize) -> Reading,
) -> Result<DriveEnd, Diverged> {
    sim.set_record_forces(false);
    let (mut peak, mut last, mut broken_total, mut step) = (0.0f64, 0.0f64, 0usize, 0u64);
    let end = |steps, past_peak, ejected| DriveEnd {
        steps,
        past_peak,
        ejected,
    };
    while step < pace.max_steps {
        let v = pace.speed * ramp(sim.time(), pace.ramp_time);
        sim.set_wall_velocity(1, DVec3::new(0.0, 0.0, -v));
        if (step + 1) % pace.sample_every == 0
            || pace.frames.as_ref().is_some_and(|f| f.due_next(step))
        {
            sim.record_next_step();
        }
        let report = match sim.step() {
            Ok(report) => report,
            Err(Diverged {
                reason: Divergence::Escaped { particle, .. },
                ..
            }) if peak > 0.0 && last < PAST_PEAK * peak && broken_total > 0 => {
                return Ok(end(step + 1, true, Some(particle)));
            }
            Err(e) => return Err(e),
        };
        broken_total += report.bonds_broken;
        step += 1;
        super::vtk::write_if_due(pace.frames.as_ref(), sim, step);
        if step % pace.sample_every != 0 {
            continue;
        }
        let reading = sample(sim, broken_total);
        peak = peak.max(reading.load);
        last = reading.load;
        if peak > 0.0 && reading.load < pace.stop_fraction * peak && broken_total > 0 {
            return Ok(end(step, true, None));
        }
        if reading.strain > pace.max_strain {
            break;
        }
    }
    Ok(end(step, false, None))
}

/// The approach of the top platen since the start, m (`start`: its height then).
pub fn approach(sim: &Simulation, start: f64) -> f64 {
    start - sim.walls()[1].point.z
}

/// The heights of the lowest and highest sphere surfaces of a body, m.
pub fn end_faces(body: &Module) -> (f64, f64) {
    body.positions
        .iter()
        .zip(&body.radii)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (p, r)| {
            (lo.min(p.z - r), hi.max(p.z + r))
        })
}

/// The two platens on the body's end faces, with their own friction when given.
pub fn surroundings(body: &Module, friction: Option<f64>) -> Surroundings {
    let (bottom, top) = end_faces(body);
    let platen = |wall: Wall| match friction {
        Some(mu) => wall.with_friction(mu),
        None => wall,
    };
    Surroundings {
        gravity: 0.0,
        walls: vec![
            platen(Wall::fixed(DVec3::new(0.0, 0.0, bottom), DVec3::Z)),
            platen(Wall::fixed(DVec3::new(0.0, 0.0, top), -DVec3::Z)),
        ],
    }
}

/// The keys the rock tests' tables share, as a file gives them.
#[derive(Clone, Copy, Debug)]
pub struct PlatenKeys<'a> {
    /// The table's name, for fields (`compression`).
    pub table: &'a str,
    /// `speed_m_per_s`.
    pub speed: f64,
    /// `ramp_s`.
    pub ramp: f64,
    /// `platen_friction`.
    pub friction: Option<f64>,
    /// `stop_fraction`.
    pub stop_fraction: f64,
    /// `max_strain`.
    pub max_strain: f64,
    /// `sample_every`.
    pub sample_every: u64,
    /// `max_steps`.
    pub max_steps: u64,
}

impl PlatenKeys<'_> {
    /// Check them: a pace, a friction in the engine's range, a stop fraction, a strain limit
    /// and room for three samples.
    pub fn check(&self) -> Result<(), FieldError> {
        let field = |key: &str| format!("{}.{key}", self.table);
        within(&field("speed_m_per_s"), self.speed, 1e-9, 100.0)?;
        within(&field("ramp_s"), self.ramp, 0.0, 1e3)?;
        if let Some(mu) = self.friction {
            let (lo, hi) = crate::run::file::limits::FRICTION;
            within(&field("platen_friction"), mu, lo, hi)?;
        }
        super::clamps::check_loading_keys(
            self.table,
            self.stop_fraction,
            self.max_strain,
            self.sample_every,
            self.max_steps,
        )
    }
}

/// A rock test needs a bonded body of several spheres, not one.
pub fn check_bonded(test: &str, bodies: &[Module]) -> Result<(), FieldError> {
    if bodies.iter().any(|b| b.len() < 2) {
        return Err(FieldError::new(
            "specimen",
            format!("a {test} test needs a bonded body of several spheres"),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::{BondParams, Bonds, Particles, SimParams};

    /// Two bonded spheres flying apart at 2 m/s: the bond breaks in the first steps, and the
    /// second sphere leaves the escape box through its face at x = 5 mm. Each sample reads
    /// a load that peaks when that sphere passes `peak_at_m` and falls to half away from it
    /// (never below the stop rule's fraction, so only the escape ends the run).
    fn flying_apart(peak_at_m: f64) -> Result<DriveEnd, Diverged> {
        let r = 1e-3;
        let positions = [DVec3::ZERO, DVec3::new(2.0 * r, 0.0, 0.0)];
        let particles = Particles::from_spheres(&positions, &[r, r], 7850.0);
        let bond = BondParams {
            max_strain: 1e-4,
            ..BondParams::default()
        };
        let bonds = Bonds::within_search_radius(&particles, &bond, 1.05);
        assert_eq!(bonds.len(), 1);
        let params = SimParams {
            bond,
            contact: None,
            domain: Some((DVec3::splat(-0.01), DVec3::new(5e-3, 0.01, 0.01))),
            ..SimParams::default()
        };
        let walls = vec![
            Wall::fixed(DVec3::new(0.0, 0.0, -0.005), DVec3::Z),
            Wall::fixed(DVec3::new(0.0, 0.0, 0.005), -DVec3::Z),
        ];
        let mut sim = Simulation::new(particles, bonds, walls, params);
        sim.particles.velocity[0] = DVec3::new(-1.0, 0.0, 0.0);
        sim.particles.velocity[1] = DVec3::new(1.0, 0.0, 0.0);
        let pace = Pace {
            speed: 0.0,
            ramp_time: 0.0,
            sample_every: 10,
            max_steps: 10_000_000,
            stop_fraction: 0.3,
            max_strain: 1.0,
            frames: None,
        };
        drive(&mut sim, &pace, |sim, _| {
            let x = sim.particles.position[1].x;
            Reading {
                load: 0.5 + 0.5 * (-((x - peak_at_m) / 5e-4).powi(2)).exp(),
                strain: 0.0,
            }
        })
    }

    /// A sphere that leaves the escape box after the load has passed its peak ends the test
    /// there, past the peak and naming the sphere; before the peak it fails the run.
    #[test]
    fn a_fragment_thrown_out_after_the_peak_ends_the_test_and_before_it_fails_the_run() {
        let end = flying_apart(3e-3).expect("past the peak the escape ends the test");
        assert!(end.past_peak);
        assert_eq!(end.ejected, Some(1));
        assert!(end.steps > 10, "the run went past some samples: {end:?}");
        let early = flying_apart(8e-3).expect_err("before the peak the escape fails the run");
        assert!(
            matches!(early.reason, Divergence::Escaped { particle: 1, .. }),
            "{early}"
        );
    }
}
