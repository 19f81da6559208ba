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
use super::params::{ContactLaw, SimParams};
use super::particles::{Particles, FREE};
use super::walls::Wall;
use glam::{DMat3, DVec3};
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
    DMat3::from_cols(DVec3::new(0.0, n.z, -n.y), DVec3::new(-n.z, 0.0, n.x), DVec3::new(n.y, -n.x, 0.0))
}

fn abs_row_sums(m: &DMat3) -> DVec3 {
    let t = m.transpose();
    DVec3::new(t.x_axis.abs().element_sum(), t.y_axis.abs().element_sum(), t.z_axis.abs().element_sum())
}

/// Per-particle accumulators: the 6×6 diagonal block (summed before taking magnitudes) and
/// the absolute row sums of the off-diagonal blocks.
#[derive(Clone, Copy, Default)]
struct Rows {
    uu: DMat3,
    ut: DMat3,
    tt: DMat3,
    off_u: DVec3,
    off_t: DVec3,
}

struct Assembler<'a> {
    p: &'a Particles,
    rows: Vec<Rows>,
}

impl Assembler<'_> {
    fn free(&self, i: usize) -> bool {
        self.p.group[i] == FREE
    }

    /// A spring of normal stiffness `kn` and shear stiffness `ks` along `n` between `i` and
    /// `j` (or a rigid wall when `j` is None).
    fn spring(&mut self, i: usize, j: Option<usize>, n: DVec3, kn: f64, ks: f64) {
        let nn = DMat3::from_cols(n * n.x, n * n.y, n * n.z);
        let proj = DMat3::IDENTITY - nn;
        let s = nn * kn + proj * ks;
        let cross = cross_matrix(n);
        let p = self.p;
        let members: [(usize, f64); 2] = [(i, 1.0), (j.unwrap_or(usize::MAX), -1.0)];
        for (a, (me, sign)) in members.iter().enumerate() {
            let me = *me;
            if me == usize::MAX || !self.free(me) {
                continue;
            }
            let (m, inertia, r) = (p.mass[me], p.inertia[me], p.radius[me]);
            let row = &mut self.rows[me];
            row.uu += s * (1.0 / m);
            row.ut += cross * (sign * r * ks / (m * inertia).sqrt());
            row.tt += proj * (r * r * ks / inertia);
            if let Some(other) = if a == 0 { j } else { Some(i) } {
                if p.group[other] != FREE {
                    continue;
                }
                let (mo, io, ro) = (p.mass[other], p.inertia[other], p.radius[other]);
                row.off_u += abs_row_sums(&s) / (m * mo).sqrt() + abs_row_sums(&cross) * (ro * ks / (m * io).sqrt());
                row.off_t += abs_row_sums(&cross) * (r * ks / (inertia * mo).sqrt())
                    + abs_row_sums(&proj) * (r * ro * ks / (inertia * io).sqrt());
            }
        }
    }
}

/// Bound ω_max over bonds, contact candidates (as if all touching) and walls, and derive the
/// step.
pub fn compute(particles: &Particles, bonds: &Bonds, contacts: &Contacts, walls: &[Wall], params: &SimParams) -> TimeStepReport {
    let mut asm = Assembler {
        p: particles,
        rows: vec![Rows::default(); particles.len()],
    };
    let bp = &params.bond;
    let bond_kn_factor = bp.compression_ratio.max(1.0);
    for b in 0..bonds.len() {
        if !bonds.is_intact(b) {
            continue;
        }
        let [i, j] = bonds.pairs[b].map(|v| v as usize);
        let dx = particles.position[i] - particles.position[j];
        let n = dx.normalize_or(DVec3::Z);
        let kt = bp.micro_modulus * bond_area(particles.radius[i], particles.radius[j]) / bonds.rest_length[b];
        asm.spring(i, Some(j), n, kt * bond_kn_factor, kt * bp.shear_ratio);
    }
    let mut zeta = bp.damping_ratio;
    if let Some(cp) = &params.contact {
        zeta = zeta.max(cp.damping_ratio);
        let law = ContactLawConsts::new(cp, 0.0);
        let wall_law = law.for_wall();
        let pair_stiffness = |ri: f64, rj: f64| -> (f64, f64) {
            match cp.law {
                ContactLaw::Linear { modulus, tangential_ratio } => {
                    let k = linear_pair_stiffness(modulus, ri, rj);
                    (k, k * tangential_ratio)
                }
                ContactLaw::Hertz { .. } => {
                    let r_eff = ri * rj / (ri + rj);
                    law.stiffness(params.hertz_reference_overlap * r_eff, r_eff, 0.0, 0.0)
                }
            }
        };
        let wall_stiffness = |r: f64| -> (f64, f64) {
            match cp.law {
                ContactLaw::Linear { modulus, tangential_ratio } => {
                    let k = modulus * std::f64::consts::PI * r;
                    (k, k * tangential_ratio)
                }
                ContactLaw::Hertz { .. } => wall_law.stiffness(params.hertz_reference_overlap * r, r, 0.0, 0.0),
            }
        };
        for c in 0..contacts.len() {
            let [i, j] = contacts.pairs[c].map(|v| v as usize);
            let n = (particles.position[i] - particles.position[j]).normalize_or(DVec3::Z);
            let (kn, kt) = pair_stiffness(particles.radius[i], particles.radius[j]);
            asm.spring(i, Some(j), n, kn, kt);
        }
        // Any particle may reach a wall (a falling sphere, a moving hammer): conservatively
        // every particle gets every wall's stiffness.
        for wall in walls {
            for i in 0..particles.len() {
                let (kn, kt) = wall_stiffness(particles.radius[i]);
                asm.spring(i, None, wall.normal, kn, kt);
            }
        }
    }
    let mut omega2: f64 = 0.0;
    let mut limited_by = "translational";
    for row in &asm.rows {
        let u = abs_row_sums(&row.uu) + abs_row_sums(&row.ut) + row.off_u;
        let t = abs_row_sums(&row.tt) + abs_row_sums(&row.ut.transpose()) + row.off_t;
        if u.max_element() > omega2 {
            omega2 = u.max_element();
            limited_by = "translational";
        }
        if t.max_element() > omega2 {
            omega2 = t.max_element();
            limited_by = "rotational";
        }
    }
    let omega_max = omega2.sqrt();
    let critical = if omega_max > 0.0 {
        2.0 / omega_max * ((1.0 + zeta * zeta).sqrt() - zeta)
    } else {
        f64::INFINITY
    };
    let time_step = params.time_step.unwrap_or(params.safety_factor * critical);
    TimeStepReport {
        omega_max,
        critical_s: critical,
        safety_factor: params.safety_factor,
        time_step_s: time_step,
        damping_ratio: zeta,
        limited_by,
        method: "Gershgorin row sums of M^-1/2 K M^-1/2 (translation + rotation)",
    }
}

