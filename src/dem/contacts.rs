//! Contacts between unbonded particles: the candidate list kept by a Verlet skin, the
//! contact law (linear spring-dashpot or Hertz–Mindlin, with a Cundall–Strack tangential
//! spring capped by Coulomb friction), and the per-step force kernel.

use super::bonds::{bond_area, effective_mass, Bonds, PairForce};
use super::incidence::Incidence;
use super::neighbours::search_pairs;
use super::params::{ContactLaw, ContactParams};
use super::particles::Particles;
use glam::DVec3;
use rayon::prelude::*;
use std::f64::consts::PI;

/// Candidate contacts: unbonded pairs within their reference distance plus the skin.
#[derive(Clone, Debug, Default)]
pub struct Contacts {
    /// Particle pair `[i, j]`, `i < j`, sorted.
    pub pairs: Vec<[u32; 2]>,
    /// Centre distance below which the pair is in contact, m: `r_i + r_j`, or for a pair
    /// whose bond broke `min(r_i + r_j, L0 + p)`, `p` the bond's plastic stretch, so that
    /// breaking never causes a sudden push: a bond that flowed in compression (the lateral
    /// bonds of a neck, shortened by a third) leaves its pair overlapping by as much, and an
    /// elastic contact on that overlap threw spheres out of a fracturing bar at 150 m/s.
    pub reference: Vec<f64>,
    /// Cundall–Strack tangential spring elongation, m.
    pub tangential: Vec<DVec3>,
    /// Whether the contact was sliding in the last step.
    pub slipping: Vec<bool>,
    /// Forces of the last step.
    pub output: Vec<PairForce>,
    /// Per-particle incidence.
    pub incidence: Incidence,
}

impl Contacts {
    /// Number of candidate pairs.
    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    /// True when there are no candidates.
    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    /// Number of pairs touching in the last step (non-zero force).
    pub fn active_count(&self) -> usize {
        self.output
            .iter()
            .filter(|f| f.force != DVec3::ZERO)
            .count()
    }

    /// Rebuild the candidate list from current positions, carrying tangential history of
    /// pairs that stay candidates (matched by pair key: both lists are sorted).
    pub fn rebuild(&mut self, particles: &Particles, bonds: &Bonds, skin: f64) {
        let rad = &particles.radius;
        let r_max = rad.iter().cloned().fold(0.0, f64::max);
        let found = search_pairs(&particles.position, 2.0 * r_max + skin, |i, j, d2| {
            let mut reference = rad[i] + rad[j];
            if let Some(b) = bonds.find(i, j) {
                if bonds.is_intact(b) {
                    return None;
                }
                let plastic = bonds.plastic.stretch.get(b).copied().unwrap_or(0.0);
                reference = reference.min(bonds.rest_length[b] + plastic).max(0.0);
            }
            let cut = reference + skin;
            (d2 < cut * cut).then_some(reference)
        });
        let mut next = Contacts {
            pairs: Vec::with_capacity(found.len()),
            reference: Vec::with_capacity(found.len()),
            tangential: Vec::with_capacity(found.len()),
            slipping: Vec::with_capacity(found.len()),
            output: vec![PairForce::default(); found.len()],
            incidence: Incidence::default(),
        };
        let mut old = 0;
        for (pair, reference) in found {
            while old < self.pairs.len() && self.pairs[old] < pair {
                old += 1;
            }
            let carried = old < self.pairs.len() && self.pairs[old] == pair;
            next.pairs.push(pair);
            next.reference.push(reference);
            next.tangential.push(if carried {
                self.tangential[old]
            } else {
                DVec3::ZERO
            });
            next.slipping.push(carried && self.slipping[old]);
        }
        next.incidence = Incidence::build(particles.len(), &next.pairs);
        *self = next;
    }
}

/// Contact-law constants of one step.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ContactLawConsts {
    hertz: bool,
    linear_modulus_pi: f64,
    tangential_ratio: f64,
    e_star: f64,
    g_star: f64,
    zeta: f64,
    viscoelastic_time: Option<f64>,
    mu_s: f64,
    mu_d: f64,
    allow_attraction: bool,
    pub dt: f64,
}

impl ContactLawConsts {
    /// The same law with Coulomb friction `mu` (static = dynamic): a wall of its own
    /// friction, such as a lubricated platen.
    pub fn with_friction(mut self, mu: f64) -> Self {
        self.mu_s = mu;
        self.mu_d = mu;
        self
    }

    pub fn new(p: &ContactParams, dt: f64) -> Self {
        let (hertz, linear_modulus_pi, tangential_ratio, e_star, g_star) = match p.law {
            ContactLaw::Linear {
                modulus,
                tangential_ratio,
            } => (false, modulus * PI, tangential_ratio, 0.0, 0.0),
            ContactLaw::Hertz {
                youngs_modulus,
                poisson_ratio,
            } => {
                let nu = poisson_ratio;
                let shear = youngs_modulus / (2.0 * (1.0 + nu));
                // Two spheres of one material: 1/E* = 2 (1 − ν²)/E, 1/G* = 2 (2 − ν)/G.
                (
                    true,
                    0.0,
                    0.0,
                    youngs_modulus / (2.0 * (1.0 - nu * nu)),
                    shear / (2.0 * (2.0 - nu)),
                )
            }
        };
        Self {
            hertz,
            linear_modulus_pi,
            tangential_ratio,
            e_star,
            g_star,
            zeta: p.damping_ratio,
            viscoelastic_time: p.viscoelastic_time,
            mu_s: p.static_friction,
            mu_d: p.dynamic_friction,
            allow_attraction: p.allow_attraction,
            dt,
        }
    }

    /// Same constants for a sphere on a rigid wall (the wall does not deform:
    /// E*, G* of one body).
    pub fn for_wall(mut self) -> Self {
        self.e_star *= 2.0;
        self.g_star *= 2.0;
        self
    }

    /// Normal and tangential stiffness at overlap `delta`, N/m.
    #[inline]
    pub fn stiffness(&self, delta: f64, r_eff: f64, r_mean: f64, length: f64) -> (f64, f64) {
        if self.hertz {
            let s = (r_eff * delta.max(0.0)).sqrt();
            (2.0 * self.e_star * s, 8.0 * self.g_star * s)
        } else {
            let k = self.linear_modulus_pi * r_mean * r_mean / length;
            (k, self.tangential_ratio * k)
        }
    }
}

/// Result of one contact evaluation.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct ContactForce {
    /// Total force on the first body, N.
    pub total: DVec3,
    /// Tangential part, N.
    pub tangential: DVec3,
    /// Elastic energy stored, J.
    pub energy: f64,
}

/// Evaluate the contact law for overlap `delta > 0` along `n` (pointing to the first body),
/// relative contact-point velocity `v_rel` (first minus second), updating the tangential
/// spring `xi` and slip state (thesis eq. 2.20, 2.24, 2.31).
#[inline]
#[allow(clippy::too_many_arguments)]
pub(crate) fn contact_force(
    c: &ContactLawConsts,
    n: DVec3,
    delta: f64,
    v_rel: DVec3,
    m_eff: f64,
    r_eff: f64,
    r_mean: f64,
    length: f64,
    xi: &mut DVec3,
    slipping: &mut bool,
) -> ContactForce {
    let (k_n, k_t) = c.stiffness(delta, r_eff, r_mean, length);
    let elastic = if c.hertz {
        2.0 / 3.0 * k_n * delta
    } else {
        k_n * delta
    };
    let (gamma_n, gamma_t) = match c.viscoelastic_time {
        Some(a) => (a * k_n, a * k_t),
        None => (
            2.0 * c.zeta * (k_n * m_eff).sqrt(),
            2.0 * c.zeta * (k_t * m_eff).sqrt(),
        ),
    };
    let vn = v_rel.dot(n);
    let mut f_n = elastic - gamma_n * vn;
    if !c.allow_attraction {
        f_n = f_n.max(0.0);
    }
    let v_t = v_rel - vn * n;
    // Keep the spring in the current tangent plane with its length.
    let len2 = xi.length_squared();
    if len2 > 0.0 {
        let proj = *xi - xi.dot(n) * n;
        let p2 = proj.length_squared();
        *xi = if p2 > 0.0 {
            proj * (len2 / p2).sqrt()
        } else {
            DVec3::ZERO
        };
    }
    *xi += v_t * c.dt;
    let mut f_t = -k_t * *xi - gamma_t * v_t;
    let mu = if *slipping { c.mu_d } else { c.mu_s };
    let limit = mu * f_n.abs();
    let ft2 = f_t.length_squared();
    if ft2 > limit * limit {
        let slide = c.mu_d * f_n.abs();
        f_t *= slide / ft2.sqrt();
        // The spring keeps only its own share of the limited force, `f_t + γ_t v_t` along
        // `f_t`, between zero and the whole: storing the dashpot's share too would make the
        // outcome jump where the first touch (dashpots only) starts to slide.
        let along = f_t / slide.max(f64::MIN_POSITIVE);
        let share = (slide + gamma_t * v_t.dot(along)).clamp(0.0, slide);
        *xi = if k_t > 0.0 {
            -share / k_t * along
        } else {
            DVec3::ZERO
        };
        *slipping = true;
    } else {
        *slipping = false;
    }
    let energy = if c.hertz {
        0.4 * elastic * delta
    } else {
        0.5 * k_n * delta * delta
    } + 0.5 * k_t * xi.length_squared();
    ContactForce {
        total: f_n * n + f_t,
        tangential: f_t,
        energy,
    }
}

const CONTACT_CHUNK: usize = 2048;

/// Compute every candidate's contact force into its own slot; returns the elastic energy.
pub(crate) fn contact_pass(
    contacts: &mut Contacts,
    particles: &Particles,
    law: &ContactLawConsts,
    energy: bool,
) -> f64 {
    let pos = &particles.position;
    let vel = &particles.velocity;
    let omega = &particles.angular_velocity;
    let rad = &particles.radius;
    let mass = &particles.mass;
    let pairs = &contacts.pairs;
    let reference = &contacts.reference;
    let partial: Vec<f64> = contacts
        .output
        .par_chunks_mut(CONTACT_CHUNK)
        .zip(contacts.tangential.par_chunks_mut(CONTACT_CHUNK))
        .zip(contacts.slipping.par_chunks_mut(CONTACT_CHUNK))
        .enumerate()
        .map(|(ch, ((out, xi), slip))| {
            let base = ch * CONTACT_CHUNK;
            let mut e = 0.0;
            for k in 0..out.len() {
                let c = base + k;
                let [i, j] = pairs[c].map(|v| v as usize);
                let dx = pos[i] - pos[j];
                let d2 = dx.length_squared();
                let r0 = reference[c];
                if d2 >= r0 * r0 {
                    // Separated: the tangential spring forgets its history.
                    out[k] = PairForce::default();
                    xi[k] = DVec3::ZERO;
                    slip[k] = false;
                    continue;
                }
                let d = d2.sqrt();
                let n = dx / d;
                let (ri, rj) = (rad[i], rad[j]);
                let v_rel = vel[i] - vel[j] - (ri * omega[i] + rj * omega[j]).cross(n);
                let f = contact_force(
                    law,
                    n,
                    r0 - d,
                    v_rel,
                    effective_mass(mass[i], mass[j]),
                    ri * rj / (ri + rj),
                    0.5 * (ri + rj),
                    ri + rj,
                    &mut xi[k],
                    &mut slip[k],
                );
                out[k] = PairForce {
                    force: f.total,
                    moment_axis: n.cross(f.tangential),
                };
                if energy {
                    e += f.energy;
                }
            }
            e
        })
        .collect();
    partial.into_iter().fold(0.0, |a, b| a + b)
}

/// Linear contact stiffness of a pair (used by the time-step bound), N/m.
pub(crate) fn linear_pair_stiffness(modulus: f64, ri: f64, rj: f64) -> f64 {
    modulus * bond_area(ri, rj) / (ri + rj)
}
