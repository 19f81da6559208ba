//! Sensors: plane force sensors (thesis §4.2) and displacement sensors.
//!
//! A force plane cuts the specimen normal to a coordinate axis; the force it reads is the sum
//! of the forces of every bond and contact whose two particles lie on opposite sides, taken
//! on the particle below the plane. In tension it is positive; a body in equilibrium reads
//! the load it carries, and one at rest reads zero.

use crate::dem::Simulation;
use glam::{DMat3, DVec3};

/// A plane `x[axis] = position`.
#[derive(Clone, Debug, PartialEq)]
pub struct ForcePlane {
    /// 0, 1 or 2 for x, y, z.
    pub axis: usize,
    /// Where it cuts, m.
    pub position: f64,
}

impl ForcePlane {
    /// Plane normal to y at `y`, m.
    pub fn y(y: f64) -> Self {
        Self {
            axis: 1,
            position: y,
        }
    }

    /// Plane normal to z at `z`, m.
    pub fn z(z: f64) -> Self {
        Self {
            axis: 2,
            position: z,
        }
    }

    /// Force the part above the plane exerts on the part below, N. Needs the per-bond forces
    /// of the last step (`Simulation::record_next_step` before it, or recording always on).
    pub fn read(&self, sim: &Simulation) -> DVec3 {
        self.read_where(sim, |_| true)
    }

    /// As [`ForcePlane::read`], over the bonds and contacts whose midpoint `keep` takes
    /// only: a window of the plane (the middle of a Brazilian disc's loaded diameter).
    pub fn read_where(&self, sim: &Simulation, keep: impl Fn(DVec3) -> bool) -> DVec3 {
        debug_assert!(
            sim.bond_forces_current() || sim.step_count() == 0,
            "per-bond forces of the last step were not recorded"
        );
        let x = &sim.particles.position;
        let a = self.axis;
        let mut total = DVec3::ZERO;
        let mut add = |i: usize, j: usize, force_on_i: DVec3| {
            let (si, sj) = (x[i][a] < self.position, x[j][a] < self.position);
            if si != sj && keep(0.5 * (x[i] + x[j])) {
                total += if si { force_on_i } else { -force_on_i };
            }
        };
        for b in 0..sim.bonds.len() {
            if sim.bonds.is_intact(b) {
                let [i, j] = sim.bonds.pair(b);
                add(i, j, sim.bonds.force(b).force);
            }
        }
        for c in 0..sim.contacts.len() {
            let [i, j] = sim.contacts.pairs[c].map(|v| v as usize);
            add(i, j, sim.contacts.output[c].force);
        }
        total
    }
}

/// Whether particle `i` still has an intact bond.
pub(crate) fn attached(sim: &Simulation, i: usize) -> bool {
    sim.bonds.of_particle(i).any(|b| sim.bonds.is_intact(b))
}

/// Mean displacement of a set of particles from their reference positions, m. A particle
/// that was bonded when the sensor was made and has lost every bond since is debris, not
/// the body: it is left out (a sphere that left a 1045 bar at 285 m/s had made the lateral
/// strain read +0.37).
#[derive(Clone, Debug)]
pub struct DisplacementSensor {
    /// Particle ids.
    pub particles: Vec<usize>,
    /// Their positions when the sensor was made, m.
    pub reference: Vec<DVec3>,
    /// Whether each had a bond when the sensor was made.
    bonded: Vec<bool>,
}

impl DisplacementSensor {
    /// A sensor over `particles`, referenced to their current positions.
    pub fn new(sim: &Simulation, particles: Vec<usize>) -> Self {
        let reference = particles
            .iter()
            .map(|&i| sim.particles.position[i])
            .collect();
        let bonded = particles.iter().map(|&i| attached(sim, i)).collect();
        Self {
            particles,
            reference,
            bonded,
        }
    }

    /// The particles it reads now, with their reference positions: all but the debris.
    fn members<'a>(&'a self, sim: &'a Simulation) -> impl Iterator<Item = (usize, DVec3)> + 'a {
        self.particles
            .iter()
            .zip(&self.reference)
            .zip(&self.bonded)
            .filter(move |((&i, _), &bonded)| !bonded || attached(sim, i))
            .map(|((&i, &r), _)| (i, r))
    }

    /// Mean displacement, m.
    pub fn read(&self, sim: &Simulation) -> DVec3 {
        let (mut sum, mut n) = (DVec3::ZERO, 0usize);
        for (i, r) in self.members(sim) {
            sum += sim.particles.position[i] - r;
            n += 1;
        }
        if n == 0 {
            return DVec3::ZERO;
        }
        sum / n as f64
    }

    /// Green–Lagrange strain `E = ½(FᵀF − I)` of the affine map that fits the set's
    /// displacements best (least squares, `u = ū + (F − I)(X − X̄)` about the set's
    /// centroid). It does not change when the set turns or moves as a rigid body, which a
    /// cylinder between frictionless platens does: it tilts as it seats on its rough ends
    /// (2.6e-3 rad over a platen strain of 0.0015), and a tilt read by layers and a radial fit
    /// was read as strain. Zero for a set that spans no volume.
    pub fn strain_of_the_set(&self, sim: &Simulation) -> DMat3 {
        let members: Vec<(usize, DVec3)> = self.members(sim).collect();
        let n = members.len().max(1) as f64;
        let c0 = members.iter().fold(DVec3::ZERO, |s, (_, r)| s + *r) / n;
        let u = members.iter().fold(DVec3::ZERO, |s, &(i, r)| {
            s + (sim.particles.position[i] - r)
        }) / n;
        // Normal equations of the fit: G S = M with S = Σ x xᵀ, M = Σ d xᵀ.
        let (mut moment, mut cross) = (DMat3::ZERO, DMat3::ZERO);
        for &(i, r) in &members {
            let x = r - c0;
            let d = sim.particles.position[i] - r - u;
            moment += DMat3::from_cols(x * x.x, x * x.y, x * x.z);
            cross += DMat3::from_cols(d * x.x, d * x.y, d * x.z);
        }
        // A flat or tiny set has no strain to fit (its moment matrix is singular).
        let scale = moment.col(0).x + moment.col(1).y + moment.col(2).z;
        let det = moment.determinant();
        if !det.is_finite() || det <= 1e-9 * scale * scale * scale {
            return DMat3::ZERO;
        }
        let f = DMat3::IDENTITY + cross * moment.inverse();
        0.5 * (f.transpose() * f - DMat3::IDENTITY)
    }

    /// Uniform lateral strain of the set about the z axis through `centre` (least-squares fit
    /// of `Δr = ε r` to the x–y displacements).
    pub fn lateral_strain(&self, sim: &Simulation, centre: DVec3) -> f64 {
        let (mut num, mut den) = (0.0, 0.0);
        for (i, r) in self.members(sim) {
            let r0 = r - centre;
            let d = sim.particles.position[i] - r;
            num += r0.x * d.x + r0.y * d.y;
            den += r0.x * r0.x + r0.y * r0.y;
        }
        if den > 0.0 {
            num / den
        } else {
            0.0
        }
    }
}
