//! Bonds: stable ids, rest length set at bonding, intact/broken state with the break step,
//! incremental shear displacement, pair ↔ bond lookups, and the per-step force kernel.
//!
//! Bonds are never removed: a broken bond stays in the store with the step it broke
//! (seed §4.1). New bonds may be appended at any time; nothing has a fixed capacity.

use super::incidence::{Incidence, INDEX, SECOND};
use super::params::BondParams;
use super::particles::Particles;
use glam::DVec3;
use rayon::prelude::*;
use std::f64::consts::PI;

/// `broken_step` value of an intact bond.
pub const INTACT: u32 = u32::MAX;

/// All bonds, as parallel arrays indexed by bond id.
#[derive(Clone, Debug, Default)]
pub struct Bonds {
    /// Particle pair `[i, j]`, `i < j`.
    pub pairs: Vec<[u32; 2]>,
    /// Rest length `L0`, m: the centre distance when the bond was made.
    pub rest_length: Vec<f64>,
    /// Normal dashpot coefficient for the tension spring, N·s/m.
    pub damping: Vec<f64>,
    /// Incremental shear displacement in the bond's tangent plane, m.
    pub shear_displacement: Vec<DVec3>,
    /// Step in which the bond broke, or [`INTACT`].
    pub broken_step: Vec<u32>,
    /// Force of the last step on `pairs[b][0]`, N (the partner gets the opposite).
    pub force: Vec<DVec3>,
    /// `n × F_s` of the last step, N; the torque on a member `p` is `−r_p` times this.
    pub moment_axis: Vec<DVec3>,
    /// Per-particle incidence, rebuilt when bonds are added.
    pub incidence: Incidence,
}

/// Cross-section `A = π r̄²` of a bond between radii `ri` and `rj`, m².
#[inline]
pub fn bond_area(ri: f64, rj: f64) -> f64 {
    let r = 0.5 * (ri + rj);
    PI * r * r
}

/// Effective mass `m_i m_j / (m_i + m_j)`, kg.
#[inline]
pub fn effective_mass(mi: f64, mj: f64) -> f64 {
    mi * mj / (mi + mj)
}

impl Bonds {
    /// Number of bonds, intact and broken.
    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    /// True when there are no bonds.
    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    /// Number of intact bonds.
    pub fn intact_count(&self) -> usize {
        self.broken_step.iter().filter(|&&s| s == INTACT).count()
    }

    /// Whether bond `b` is intact.
    #[inline]
    pub fn is_intact(&self, b: usize) -> bool {
        self.broken_step[b] == INTACT
    }

    /// Bond id joining particles `i` and `j`, if any (O(degree)). Where a pair was bonded
    /// more than once, the newest bond is returned.
    pub fn find(&self, i: usize, j: usize) -> Option<usize> {
        if self.incidence.offsets.len() <= i.max(j) {
            return None;
        }
        let (a, c) = if i < j { (i, j) } else { (j, i) };
        self.incidence
            .row(a)
            .iter()
            .rev()
            .map(|e| (e & INDEX) as usize)
            .find(|&b| self.pairs[b] == [a as u32, c as u32])
    }

    /// Append a new, unstrained bond between `i` and `j` at their current distance and
    /// return its id. Call [`Bonds::rebuild_incidence`] after a batch of additions.
    pub fn push(&mut self, particles: &Particles, params: &BondParams, i: usize, j: usize) -> usize {
        let (a, c) = if i < j { (i, j) } else { (j, i) };
        let d = (particles.position[a] - particles.position[c]).length();
        let k = params.micro_modulus * bond_area(particles.radius[a], particles.radius[c]) / d;
        let m = effective_mass(particles.mass[a], particles.mass[c]);
        self.pairs.push([a as u32, c as u32]);
        self.rest_length.push(d);
        self.damping.push(2.0 * params.damping_ratio * (k * m).sqrt());
        self.shear_displacement.push(DVec3::ZERO);
        self.broken_step.push(INTACT);
        self.force.push(DVec3::ZERO);
        self.moment_axis.push(DVec3::ZERO);
        self.len() - 1
    }

    /// Rebuild the per-particle incidence after bonds were added.
    pub fn rebuild_incidence(&mut self, n_particles: usize) {
        self.incidence = Incidence::build(n_particles, &self.pairs);
    }

    /// Recompute every dashpot coefficient (after masses changed, e.g. density scaling).
    pub fn refresh_damping(&mut self, particles: &Particles, params: &BondParams) {
        for b in 0..self.len() {
            let [i, j] = self.pairs[b].map(|v| v as usize);
            let k = params.micro_modulus
                * bond_area(particles.radius[i], particles.radius[j])
                / self.rest_length[b];
            let m = effective_mass(particles.mass[i], particles.mass[j]);
            self.damping[b] = 2.0 * params.damping_ratio * (k * m).sqrt();
        }
    }

    /// Bond all pairs closer than `search_radius × (r_i + r_j)` (DESIGN "bond"): each bond's
    /// rest length is the distance at bonding, so the body is stress-free by construction.
    pub fn within_search_radius(particles: &Particles, params: &BondParams, search_radius: f64) -> Self {
        let pairs = super::neighbours::pairs_within(particles, |ri, rj| search_radius * (ri + rj));
        let mut bonds = Bonds::default();
        for [i, j] in pairs {
            bonds.push(particles, params, i as usize, j as usize);
        }
        bonds.rebuild_incidence(particles.len());
        bonds
    }

    /// Bytes held per bond by these arrays (incidence included).
    pub const BYTES_PER_BOND: usize = 8 + 8 + 8 + 24 + 4 + 24 + 24 + 8;
}

/// Constants of the bond law shared by every bond in one step.
#[derive(Clone, Copy, Debug)]
pub(crate) struct BondLaw {
    pub micro_modulus_pi: f64,
    pub compression_ratio: f64,
    pub compression_damping_factor: f64,
    pub shear_ratio: f64,
    pub shear_damping_factor: f64,
    pub max_strain: f64,
    pub shear_strength: f64,
    pub dt: f64,
}

impl BondLaw {
    pub fn new(p: &BondParams, dt: f64) -> Self {
        Self {
            micro_modulus_pi: p.micro_modulus * PI,
            compression_ratio: p.compression_ratio,
            compression_damping_factor: p.compression_ratio.sqrt(),
            shear_ratio: p.shear_ratio,
            shear_damping_factor: p.shear_ratio.sqrt(),
            max_strain: p.max_strain,
            shear_strength: p.shear_strength.unwrap_or(f64::INFINITY),
            dt,
        }
    }
}

/// What one bond pass produced.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct BondPassResult {
    pub broken: usize,
    pub potential_energy: f64,
}

const BOND_CHUNK: usize = 2048;

/// Compute every intact bond's force into its own slot (parallel over bonds, no shared
/// writes), updating shear displacements and marking breaks with `step`.
pub(crate) fn bond_pass(bonds: &mut Bonds, particles: &Particles, law: &BondLaw, step: u32, energy: bool) -> BondPassResult {
    let pos = &particles.position;
    let vel = &particles.velocity;
    let omega = &particles.angular_velocity;
    let rad = &particles.radius;
    let pairs = &bonds.pairs;
    let rest = &bonds.rest_length;
    let damp = &bonds.damping;
    let partial: Vec<BondPassResult> = bonds
        .force
        .par_chunks_mut(BOND_CHUNK)
        .zip(bonds.moment_axis.par_chunks_mut(BOND_CHUNK))
        .zip(bonds.shear_displacement.par_chunks_mut(BOND_CHUNK))
        .zip(bonds.broken_step.par_chunks_mut(BOND_CHUNK))
        .enumerate()
        .map(|(c, (((force, moment), shear), broken))| {
            let base = c * BOND_CHUNK;
            let mut out = BondPassResult::default();
            for k in 0..force.len() {
                if broken[k] != INTACT {
                    continue;
                }
                let b = base + k;
                let [i, j] = pairs[b];
                let (i, j) = (i as usize, j as usize);
                let (ri, rj) = (rad[i], rad[j]);
                let dx = pos[i] - pos[j];
                let d = dx.length();
                let n = dx / d;
                let l0 = rest[b];
                let inv_l0 = 1.0 / l0;
                let stretch = d - l0;
                // Relative velocity of the contact points (seed eq. 2.21–2.22).
                let v_rel = vel[i] - vel[j] - (ri * omega[i] + rj * omega[j]).cross(n);
                let vn = v_rel.dot(n);
                let v_t = v_rel - vn * n;
                let rm = 0.5 * (ri + rj);
                let k_t = law.micro_modulus_pi * rm * rm * inv_l0;
                let (k_n, gamma_n) = if stretch >= 0.0 {
                    (k_t, damp[b])
                } else {
                    (k_t * law.compression_ratio, damp[b] * law.compression_damping_factor)
                };
                // Rotate the stored shear displacement into the current tangent plane,
                // keeping its length, then add this step's increment.
                let mut u = shear[k];
                let u_len2 = u.length_squared();
                if u_len2 > 0.0 {
                    let proj = u - u.dot(n) * n;
                    let p2 = proj.length_squared();
                    u = if p2 > 0.0 { proj * (u_len2 / p2).sqrt() } else { DVec3::ZERO };
                }
                u += v_t * law.dt;
                let k_s = k_t * law.shear_ratio;
                let f_shear = -k_s * u - damp[b] * law.shear_damping_factor * v_t;
                let area = PI * rm * rm;
                if stretch * inv_l0 > law.max_strain
                    || f_shear.length_squared() > (law.shear_strength * area).powi(2)
                {
                    broken[k] = step;
                    force[k] = DVec3::ZERO;
                    moment[k] = DVec3::ZERO;
                    shear[k] = DVec3::ZERO;
                    out.broken += 1;
                    continue;
                }
                let f_normal = -(k_n * stretch + gamma_n * vn) * n;
                shear[k] = u;
                force[k] = f_normal + f_shear;
                moment[k] = n.cross(f_shear);
                if energy {
                    out.potential_energy += 0.5 * k_n * stretch * stretch + 0.5 * k_s * u.length_squared();
                }
            }
            out
        })
        .collect();
    partial.into_iter().fold(BondPassResult::default(), |a, b| BondPassResult {
        broken: a.broken + b.broken,
        potential_energy: a.potential_energy + b.potential_energy,
    })
}

/// Sum of bond forces and torques on particle `p`.
#[inline]
pub(crate) fn gather(bonds: &Bonds, p: usize, radius: f64) -> (DVec3, DVec3) {
    let mut f = DVec3::ZERO;
    let mut m = DVec3::ZERO;
    for &e in bonds.incidence.row(p) {
        let b = (e & INDEX) as usize;
        let sign = if e & SECOND != 0 { -1.0 } else { 1.0 };
        f += sign * bonds.force[b];
        m += bonds.moment_axis[b];
    }
    (f, -radius * m)
}
