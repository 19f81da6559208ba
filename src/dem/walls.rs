//! Planar rigid walls (floor of the drop test, container faces) with the contact law of
//! particles.

use super::contacts::{contact_force, ContactLawConsts};
use super::particles::Particles;
use glam::DVec3;
use rayon::prelude::*;

/// An infinite plane; particles live on the side its normal points to.
#[derive(Clone, Debug, PartialEq)]
pub struct Wall {
    /// A point on the plane, m.
    pub point: DVec3,
    /// Unit normal pointing towards the particles.
    pub normal: DVec3,
    /// Translational velocity of the plane, m/s.
    pub velocity: DVec3,
    /// Coulomb friction of the particles on this wall, when not the contact law's (a
    /// lubricated or a rough platen).
    pub friction: Option<f64>,
}

impl Wall {
    /// Fixed wall through `point` with (normalised) `normal`.
    pub fn fixed(point: DVec3, normal: DVec3) -> Self {
        Self {
            point,
            normal: normal.normalize(),
            velocity: DVec3::ZERO,
            friction: None,
        }
    }

    /// The wall with Coulomb friction `mu` of its own.
    pub fn with_friction(self, mu: f64) -> Self {
        Self {
            friction: Some(mu),
            ..self
        }
    }
}

/// Per (particle, wall) contact state.
#[derive(Clone, Copy, Debug, Default)]
pub struct WallContact {
    /// Tangential spring elongation, m.
    pub tangential: DVec3,
    /// Sliding in the last step.
    pub slipping: bool,
    /// Force of the last step on the particle, N.
    pub force: DVec3,
    /// Tangential part of it, N.
    pub tangential_force: DVec3,
}

const WALL_CHUNK: usize = 1024;

/// Evaluate every particle against every wall; writes the per-particle wall force and
/// torque sums and returns the elastic energy.
pub(crate) fn wall_pass(
    walls: &[Wall],
    state: &mut [WallContact],
    wall_force: &mut [DVec3],
    wall_torque: &mut [DVec3],
    particles: &Particles,
    law: &ContactLawConsts,
    energy: bool,
) -> f64 {
    let nw = walls.len();
    let partial: Vec<f64> = state
        .par_chunks_mut(WALL_CHUNK * nw)
        .zip(wall_force.par_chunks_mut(WALL_CHUNK))
        .zip(wall_torque.par_chunks_mut(WALL_CHUNK))
        .enumerate()
        .map(|(ch, ((st, wf), wt))| {
            let mut e = 0.0;
            for k in 0..wf.len() {
                let p = ch * WALL_CHUNK + k;
                let x = particles.position[p];
                let r = particles.radius[p];
                let mut f_sum = DVec3::ZERO;
                let mut t_sum = DVec3::ZERO;
                for (w, wall) in walls.iter().enumerate() {
                    let s = &mut st[k * nw + w];
                    let delta = r - (x - wall.point).dot(wall.normal);
                    if delta <= 0.0 {
                        *s = WallContact::default();
                        continue;
                    }
                    // A wall of its own friction takes a copy of the law, in contact only.
                    let own;
                    let wall_law = match wall.friction {
                        Some(mu) => {
                            own = law.with_friction(mu);
                            &own
                        }
                        None => law,
                    };
                    let n = wall.normal;
                    let v_rel = particles.velocity[p]
                        - r * particles.angular_velocity[p].cross(n)
                        - wall.velocity;
                    let f = contact_force(
                        wall_law,
                        n,
                        delta,
                        v_rel,
                        particles.mass[p],
                        r,
                        r,
                        r,
                        &mut s.tangential,
                        &mut s.slipping,
                    );
                    s.force = f.total;
                    s.tangential_force = f.tangential;
                    f_sum += f.total;
                    t_sum += (-r * n).cross(f.tangential);
                    if energy {
                        e += f.energy;
                    }
                }
                wf[k] = f_sum;
                wt[k] = t_sum;
            }
            e
        })
        .collect();
    partial.into_iter().fold(0.0, |a, b| a + b)
}
