//! Critical time step from a rigorous bound on the highest natural frequency.
//!
//! Leapfrog is stable for `Δt < 2/ω_max` (less with damping:
//! `Δt < 2/ω_max (√(1+ζ²) − ζ)`). ω_max² is the largest eigenvalue of `M^{-1/2} K M^{-1/2}`
//! over all translational and rotational degrees of freedom of the free particles; the
//! Gershgorin circle theorem bounds it by the largest absolute row sum of that matrix,
//! assembled here per scalar row (so that springs in different directions do not add up
//! as they would with block norms). For a simple cubic lattice with normal springs the bound
//! is exact (4k/m, the zig-zag mode).

use super::bonds::{bond_area, Bonds};
use super::contacts::{linear_pair_stiffness, ContactLawConsts, Contacts};
use super::incidence::{INDEX, SECOND};
use super::params::{ContactLaw, ContactParams, SimParams};
use super::particles::{Particles, FREE};
use super::walls::Wall;
use glam::{DMat3, DVec3};
use rayon::prelude::*;
use serde::Serialize;

/// How the time step was chosen.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TimeStepReport {
    /// Bound on the highest angular frequency, rad/s.
    pub omega_max: f64,
    /// Critical step `2/ω_max (√(1+ζ²) − ζ)`, s.
    pub critical_s: f64,
    /// Safety factor applied.
    pub safety_factor: f64,
    /// Step used, s.
    pub time_step_s: f64,
    /// Largest damping ratio that entered the bound.
    pub damping_ratio: f64,
    /// Whether the limiting row was translational or rotational.
    pub limited_by: &'static str,
    /// The bound used.
    pub method: &'static str,
}

fn cross_matrix(n: DVec3) -> DMat3 {
    DMat3::from_cols(
        DVec3::new(0.0, n.z, -n.y),
        DVec3::new(-n.z, 0.0, n.x),
        DVec3::new(n.y, -n.x, 0.0),
    )
}

fn abs_row_sums(m: &DMat3) -> DVec3 {
    let t = m.transpose();
    DVec3::new(
        t.x_axis.abs().element_sum(),
        t.y_axis.abs().element_sum(),
        t.z_axis.abs().element_sum(),
    )
}

/// A spring seen from particle `p`: direction `n` from the partner to `p`, normal and shear
/// stiffness, and the partner (None for a wall).
struct Spring {
    n: DVec3,
    kn: f64,
    ks: f64,
    partner: Option<usize>,
}

/// Gershgorin bound of the rows of free particle `p`: (translational, rotational) ω².
/// Blocks of `K = Bᵀ S B` with `Δ = u_p − u_q + r_p N θ_p + r_q N θ_q`, `N = [n]×`,
/// `S = k_n nnᵀ + k_s (I − nnᵀ)`, mass-normalised.
fn row_bound(p: &Particles, i: usize, springs: impl Iterator<Item = Spring>) -> (f64, f64) {
    let (m, inertia, r) = (p.mass[i], p.inertia[i], p.radius[i]);
    let (mut uu, mut ut, mut tt) = (DMat3::ZERO, DMat3::ZERO, DMat3::ZERO);
    let (mut off_u, mut off_t) = (DVec3::ZERO, DVec3::ZERO);
    for s in springs {
        let n = s.n;
        let nn = DMat3::from_cols(n * n.x, n * n.y, n * n.z);
        let proj = DMat3::IDENTITY - nn;
        let stiff = nn * s.kn + proj * s.ks;
        let cross = cross_matrix(n);
        uu += stiff * (1.0 / m);
        ut += cross * (r * s.ks / (m * inertia).sqrt());
        tt += proj * (r * r * s.ks / inertia);
        // Kinematic partners carry no degrees of freedom: no off-diagonal block.
        if let Some(q) = s.partner.filter(|&q| p.group[q] == FREE) {
            let (mq, iq, rq) = (p.mass[q], p.inertia[q], p.radius[q]);
            off_u += abs_row_sums(&stiff) / (m * mq).sqrt()
                + abs_row_sums(&cross) * (rq * s.ks / (m * iq).sqrt());
            off_t += abs_row_sums(&cross) * (r * s.ks / (inertia * mq).sqrt())
                + abs_row_sums(&proj) * (r * rq * s.ks / (inertia * iq).sqrt());
        }
    }
    let u = abs_row_sums(&uu) + abs_row_sums(&ut) + off_u;
    let t = abs_row_sums(&tt) + abs_row_sums(&ut.transpose()) + off_t;
    (u.max_element(), t.max_element())
}

/// Gershgorin bound of the volumetric term's translational rows, mass-normalised, per
/// particle (empty when the term is off). Particle `i`'s energy `½ K_v V_i θ_i²` has the
/// Hessian `K_v V_i g gᵀ` (plus a term in θ_i, zero at rest) with `g` the gradient of θ_i:
/// `3 L0 n / m_i` at each partner and minus their sum at `i`. A row of particle `a` sums
/// to at most `K_v V_i |g_a| √3 Σ_b |g_b|` over the masses; every θ_i that `a` enters adds.
fn volumetric_rows(particles: &Particles, bonds: &Bonds, modulus: f64) -> Vec<f64> {
    if modulus <= 0.0 {
        return Vec::new();
    }
    let n = particles.len();
    let intact_of = |i: usize| {
        bonds
            .of_particle(i)
            .filter(|&b| bonds.is_intact(b))
            .map(move |b| {
                let [a, c] = bonds.pair(b);
                (if a == i { c } else { a }, bonds.rest_length[b])
            })
    };
    // Per particle: (3/m_i, Σ_b |g_b|, K_v V_i √3 Σ_b|g_b| / smallest mass of the stencil).
    let stencil: Vec<(f64, f64, f64)> = (0..n)
        .into_par_iter()
        .with_min_len(512)
        .map(|i| {
            let (mut weight, mut sum_l0, mut lightest) = (0.0, 0.0, particles.mass[i]);
            for (q, l0) in intact_of(i) {
                weight += l0 * l0;
                sum_l0 += l0;
                lightest = lightest.min(particles.mass[q]);
            }
            if weight == 0.0 {
                return (0.0, 0.0, 0.0);
            }
            let r = particles.radius[i];
            let volume = 4.0 / 3.0 * std::f64::consts::PI * r * r * r;
            let scale = 3.0 / weight;
            // Partners' gradients plus the centre's (at most their sum).
            let grad_sum = 2.0 * scale * sum_l0;
            (
                scale,
                grad_sum,
                modulus * volume * 3f64.sqrt() * grad_sum / lightest,
            )
        })
        .collect();
    (0..n)
        .into_par_iter()
        .with_min_len(512)
        .map(|a| {
            let (_, own_grad, own) = stencil[a];
            // |g_a| in its own θ is at most half of Σ_b |g_b|.
            let mut row = own * 0.5 * own_grad;
            for (i, l0) in intact_of(a) {
                let (scale, _, coupling) = stencil[i];
                row += coupling * scale * l0;
            }
            row
        })
        .collect()
}

/// Normal and tangential stiffness of a contact between spheres of radii `ri` and `rj`, N/m,
/// at the Hertz law's reference overlap (`reference`, of the effective radius).
fn pair_stiffness(
    contact: Option<&ContactParams>,
    law: Option<&ContactLawConsts>,
    reference: f64,
    ri: f64,
    rj: f64,
) -> (f64, f64) {
    match (contact.map(|c| &c.law), law) {
        (
            Some(ContactLaw::Linear {
                modulus,
                tangential_ratio,
            }),
            _,
        ) => {
            let k = linear_pair_stiffness(*modulus, ri, rj);
            (k, k * tangential_ratio)
        }
        (Some(ContactLaw::Hertz { .. }), Some(l)) => {
            let r_eff = ri * rj / (ri + rj);
            l.stiffness(reference * r_eff, r_eff, 0.0, 0.0)
        }
        _ => (0.0, 0.0),
    }
}

/// Normal and tangential stiffness of a sphere of radius `r` on a wall, N/m.
fn wall_stiffness(
    contact: Option<&ContactParams>,
    law: Option<&ContactLawConsts>,
    reference: f64,
    r: f64,
) -> (f64, f64) {
    match (contact.map(|c| &c.law), law) {
        (
            Some(ContactLaw::Linear {
                modulus,
                tangential_ratio,
            }),
            _,
        ) => {
            let k = modulus * std::f64::consts::PI * r;
            (k, k * tangential_ratio)
        }
        (Some(ContactLaw::Hertz { .. }), Some(l)) => {
            l.for_wall().stiffness(reference * r, r, 0.0, 0.0)
        }
        _ => (0.0, 0.0),
    }
}

/// The critical step, s, of the highest frequency `omega_max` (rad/s) at damping ratio
/// `zeta`, and the damping ratio it was taken at. With a viscoelastic dashpot (`A` s) the
/// contact modes, up to `√contact_omega2`, are damped more and bound the step too.
fn critical_step(
    omega_max: f64,
    contact_omega2: f64,
    mut zeta: f64,
    viscoelastic: Option<f64>,
) -> (f64, f64) {
    let bound = |omega: f64, zeta: f64| {
        if omega > 0.0 {
            2.0 / omega * ((1.0 + zeta * zeta).sqrt() - zeta)
        } else {
            f64::INFINITY
        }
    };
    let mut critical;
    if let Some(a) = viscoelastic {
        // γ = A k damps a mode of frequency ω by at most ζ = A ω_c² / (2ω), ω_c bounding
        // the contact springs alone: the stiffest mode (mostly bonds) is damped little, the
        // contact modes (up to ω_c) by up to A ω_c / 2. The step must suit both.
        let omega_c = contact_omega2.sqrt();
        let zeta_max_mode = if omega_max > 0.0 {
            0.5 * a * contact_omega2 / omega_max
        } else {
            0.0
        };
        critical = bound(omega_max, zeta.max(zeta_max_mode));
        critical = critical.min(bound(omega_c, zeta.max(0.5 * a * omega_c)));
        zeta = zeta.max(zeta_max_mode);
    } else {
        critical = bound(omega_max, zeta);
    }
    (critical, zeta)
}

/// Bound ω_max over bonds, contact candidates (as if all touching) and walls, and derive the
/// step.
pub fn compute(
    particles: &Particles,
    bonds: &Bonds,
    contacts: &Contacts,
    walls: &[Wall],
    params: &SimParams,
) -> TimeStepReport {
    let bp = &params.bond;
    let bond_kn_factor = bp.compression_ratio.max(1.0);
    let mut zeta = bp.damping_ratio;
    let contact = params.contact.as_ref();
    if let Some(cp) = contact {
        zeta = zeta.max(cp.damping_ratio);
    }
    let law = contact.map(|cp| ContactLawConsts::new(cp, 0.0));
    let viscoelastic = contact.and_then(|c| c.viscoelastic_time);
    let reference = params.hertz_reference_overlap;
    let pair_stiffness =
        |ri: f64, rj: f64| pair_stiffness(contact, law.as_ref(), reference, ri, rj);
    let wall_stiffness = |r: f64| wall_stiffness(contact, law.as_ref(), reference, r);
    let x = &particles.position;
    let volumetric = volumetric_rows(particles, bonds, bp.volumetric_modulus);
    let (omega2, rotational, contact_omega2) = (0..particles.len())
        .into_par_iter()
        .with_min_len(512)
        .filter(|&i| particles.group[i] == FREE)
        .map(|i| {
            let other = |e: u32, pair: [usize; 2]| if e & SECOND != 0 { pair[0] } else { pair[1] };
            let bond_springs = bonds.of_particle(i).filter_map(|b| {
                if !bonds.is_intact(b) {
                    return None;
                }
                let [a, c] = bonds.pair(b);
                let q = if a == i { c } else { a };
                let kt = bp.micro_modulus * bond_area(particles.radius[a], particles.radius[c])
                    / bonds.rest_length[b];
                Some(Spring {
                    n: (x[i] - x[q]).normalize_or(DVec3::Z),
                    kn: kt * bond_kn_factor,
                    ks: kt * bp.shear_ratio,
                    partner: Some(q),
                })
            });
            let contact_springs = contacts
                .incidence
                .row(i)
                .iter()
                .filter(|_| contact.is_some())
                .map(|&e| {
                    let c = (e & INDEX) as usize;
                    let q = other(e, contacts.pairs[c].map(|v| v as usize));
                    let (kn, ks) = pair_stiffness(particles.radius[i], particles.radius[q]);
                    Spring {
                        n: (x[i] - x[q]).normalize_or(DVec3::Z),
                        kn,
                        ks,
                        partner: Some(q),
                    }
                });
            // Any particle may reach a wall (a falling sphere, a moving hammer):
            // conservatively every particle gets every wall's stiffness.
            let wall_springs = walls.iter().filter(|_| contact.is_some()).map(|w| {
                let (kn, ks) = wall_stiffness(particles.radius[i]);
                Spring {
                    n: w.normal,
                    kn,
                    ks,
                    partner: None,
                }
            });
            // The contact springs alone bound the frequencies a viscoelastic dashpot
            // (γ = A k) acts on.
            let (cu, ct) = if viscoelastic.is_some() {
                row_bound(
                    particles,
                    i,
                    contact_springs.clone().chain(wall_springs.clone()),
                )
            } else {
                (0.0, 0.0)
            };
            let (mut u, t) = row_bound(
                particles,
                i,
                bond_springs.chain(contact_springs).chain(wall_springs),
            );
            // Row sums of a sum of matrices add: the volumetric term's bound on top.
            u += volumetric.get(i).copied().unwrap_or(0.0);
            if t > u {
                (t, true, cu.max(ct))
            } else {
                (u, false, cu.max(ct))
            }
        })
        .reduce(
            || (0.0, false, 0.0),
            |a, b| {
                let c = a.2.max(b.2);
                if b.0 > a.0 || (b.0 == a.0 && b.1) {
                    (b.0, b.1, c)
                } else {
                    (a.0, a.1, c)
                }
            },
        );
    let omega_max = omega2.sqrt();
    let (critical, zeta) = critical_step(omega_max, contact_omega2, zeta, viscoelastic);
    let time_step = params.time_step.unwrap_or(params.safety_factor * critical);
    TimeStepReport {
        omega_max,
        critical_s: critical,
        safety_factor: params.safety_factor,
        time_step_s: time_step,
        damping_ratio: zeta,
        limited_by: if rotational {
            "rotational"
        } else {
            "translational"
        },
        method: "Gershgorin row sums of M^-1/2 K M^-1/2 (translation + rotation)",
    }
}
