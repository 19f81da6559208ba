//! Bonds: stable ids, rest length set at bonding, intact/broken state with the break step,
//! incremental shear displacement, pair ↔ bond lookups, and the per-step force kernel.
//!
//! Bonds are never removed: a broken bond stays in the store with the step it broke
//! (seed §4.1). New bonds may be appended at any time; nothing has a fixed capacity.
//! The constants of a bond sit together in one 32-byte record and its output in one 48-byte
//! record, so that the kernel streams few arrays.

use super::incidence::{Incidence, INDEX};
use super::lanes::{F2, V2};
use super::params::BondParams;
use super::particles::Particles;
use glam::DVec3;
use rayon::prelude::*;
use std::f64::consts::PI;

/// `broken_step` value of an intact bond.
pub const INTACT: u32 = u32::MAX;

/// Constants of one bond, fixed when it is made.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BondSpring {
    /// Particle pair `[i, j]`, `i < j`.
    pub pair: [u32; 2],
    /// Rest length `L0`, m: the centre distance when the bond was made.
    pub rest_length: f64,
    /// Tension spring stiffness `k_t = E_b A / L0`, N/m.
    pub stiffness: f64,
    /// Normal dashpot coefficient for the tension spring, N·s/m.
    pub damping: f64,
}

/// Force of one pair interaction in the last step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PairForce {
    /// Force on the pair's first particle, N (the second gets the opposite).
    pub force: DVec3,
    /// `n × F_t`, N: the torque on member `p` is `−r_p` times this.
    pub moment_axis: DVec3,
}

/// All bonds, as parallel arrays indexed by bond id.
#[derive(Clone, Debug, Default)]
pub struct Bonds {
    /// Constants per bond.
    pub springs: Vec<BondSpring>,
    /// Incremental shear displacement in the bond's tangent plane, m.
    pub shear_displacement: Vec<DVec3>,
    /// Step in which the bond broke, or [`INTACT`].
    pub broken_step: Vec<u32>,
    /// Forces of the last step.
    pub output: Vec<PairForce>,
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
        self.springs.len()
    }

    /// True when there are no bonds.
    pub fn is_empty(&self) -> bool {
        self.springs.is_empty()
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

    /// Particles joined by bond `b`.
    #[inline]
    pub fn pair(&self, b: usize) -> [usize; 2] {
        self.springs[b].pair.map(|v| v as usize)
    }

    /// Bond id joining particles `i` and `j`, if any (O(degree)). Where a pair was bonded
    /// more than once, the newest bond is returned.
    pub fn find(&self, i: usize, j: usize) -> Option<usize> {
        if self.incidence.offsets.len() <= i.max(j) + 1 {
            return None;
        }
        let (a, c) = if i < j { (i, j) } else { (j, i) };
        self.incidence
            .row(a)
            .iter()
            .rev()
            .map(|e| (e & INDEX) as usize)
            .find(|&b| self.springs[b].pair == [a as u32, c as u32])
    }

    /// Append a new, unstrained bond between `i` and `j` at their current distance and
    /// return its id. Call [`Bonds::rebuild_incidence`] after a batch of additions.
    pub fn push(&mut self, particles: &Particles, params: &BondParams, i: usize, j: usize) -> usize {
        assert!(i != j && i.max(j) < particles.len(), "bond ({i}, {j}) does not join two particles");
        let (a, c) = if i < j { (i, j) } else { (j, i) };
        let d = (particles.position[a] - particles.position[c]).length();
        let mut spring = BondSpring {
            pair: [a as u32, c as u32],
            rest_length: d,
            stiffness: 0.0,
            damping: 0.0,
        };
        set_constants(&mut spring, particles, params);
        self.springs.push(spring);
        self.shear_displacement.push(DVec3::ZERO);
        self.broken_step.push(INTACT);
        self.output.push(PairForce::default());
        self.len() - 1
    }

    /// Rebuild the per-particle incidence after bonds were added.
    pub fn rebuild_incidence(&mut self, n_particles: usize) {
        let pairs: Vec<[u32; 2]> = self.springs.iter().map(|s| s.pair).collect();
        self.incidence = Incidence::build(n_particles, &pairs);
    }

    /// Recompute every stiffness and dashpot coefficient (after masses or the micro-modulus
    /// changed, e.g. density scaling).
    pub fn refresh_constants(&mut self, particles: &Particles, params: &BondParams) {
        for s in self.springs.iter_mut() {
            set_constants(s, particles, params);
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
    pub const BYTES_PER_BOND: usize = 32 + 24 + 4 + 48 + 8;
}

fn set_constants(s: &mut BondSpring, particles: &Particles, params: &BondParams) {
    let [i, j] = s.pair.map(|v| v as usize);
    let k = params.micro_modulus * bond_area(particles.radius[i], particles.radius[j]) / s.rest_length;
    let m = effective_mass(particles.mass[i], particles.mass[j]);
    s.stiffness = k;
    s.damping = 2.0 * params.damping_ratio * (k * m).sqrt();
}

/// Constants of the bond law shared by every bond in one step.
#[derive(Clone, Copy, Debug)]
pub(crate) struct BondLaw {
    pub compression_ratio: f64,
    pub compression_damping_factor: f64,
    pub shear_ratio: f64,
    pub shear_damping_factor: f64,
    pub max_strain: f64,
    pub shear_strength_pi: f64,
    pub check_shear: bool,
    pub dt: f64,
}

impl BondLaw {
    pub fn new(p: &BondParams, dt: f64) -> Self {
        Self {
            compression_ratio: p.compression_ratio,
            compression_damping_factor: p.compression_ratio.sqrt(),
            shear_ratio: p.shear_ratio,
            shear_damping_factor: p.shear_ratio.sqrt(),
            max_strain: p.max_strain,
            shear_strength_pi: p.shear_strength.unwrap_or(f64::INFINITY) * PI,
            check_shear: p.shear_strength.is_some(),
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

struct BondCtx<'a> {
    pos: &'a [DVec3],
    vel: &'a [DVec3],
    omega: &'a [DVec3],
    rad: &'a [f64],
    law: &'a BondLaw,
    step: u32,
    energy: bool,
}

/// Compute every intact bond's force into its own slot (parallel over bonds, no shared
/// writes), updating shear displacements and marking breaks with `step`.
pub(crate) fn bond_pass(bonds: &mut Bonds, particles: &Particles, law: &BondLaw, step: u32, energy: bool) -> BondPassResult {
    let ctx = BondCtx {
        pos: &particles.position,
        vel: &particles.velocity,
        omega: &particles.angular_velocity,
        rad: &particles.radius,
        law,
        step,
        energy,
    };
    let partial: Vec<BondPassResult> = bonds
        .output
        .par_chunks_mut(BOND_CHUNK)
        .zip(bonds.springs.par_chunks(BOND_CHUNK))
        .zip(bonds.shear_displacement.par_chunks_mut(BOND_CHUNK))
        .zip(bonds.broken_step.par_chunks_mut(BOND_CHUNK))
        .map(|(((out, springs), shear), broken)| bond_chunk(out, springs, shear, broken, &ctx))
        .collect();
    partial.into_iter().fold(BondPassResult::default(), |a, b| BondPassResult {
        broken: a.broken + b.broken,
        potential_energy: a.potential_energy + b.potential_energy,
    })
}

/// Result of the bond law for two bonds side by side.
struct TwoBonds {
    force: V2,
    moment_axis: V2,
    shear: V2,
    /// Tensile stretch beyond `ε_max L0`, or shear force beyond its limit, per lane.
    failed: [bool; 2],
    energy: F2,
}

/// The bond law (seed §4.1.2; DESIGN "Interaction laws") for two bonds at once.
#[inline(always)]
fn bond_law(s: [&BondSpring; 2], u0: [DVec3; 2], ctx: &BondCtx) -> TwoBonds {
    let BondCtx { pos, vel, omega, rad, law, .. } = *ctx;
    let n_part = pos.len();
    let [i0, j0] = s[0].pair.map(|v| v as usize);
    let [i1, j1] = s[1].pair.map(|v| v as usize);
    assert!(i0 < n_part && j0 < n_part && i1 < n_part && j1 < n_part);
    let (vel, omega, rad) = (&vel[..n_part], &omega[..n_part], &rad[..n_part]);
    let ri = F2::new(rad[i0], rad[i1]);
    let rj = F2::new(rad[j0], rad[j1]);
    let dx = V2::gather(pos[i0], pos[i1]) - V2::gather(pos[j0], pos[j1]);
    let d = dx.dot(dx).sqrt();
    let n = dx.scale(d.recip());
    let l0 = F2::new(s[0].rest_length, s[1].rest_length);
    let stretch = d - l0;
    // Relative velocity of the contact points (seed eq. 2.21–2.22):
    // v_rel = v_i − v_j − (r_i ω_i + r_j ω_j) × n.
    let spin = V2::gather(omega[i0], omega[i1]).scale(ri) + V2::gather(omega[j0], omega[j1]).scale(rj);
    let v_rel = V2::gather(vel[i0], vel[i1]) - V2::gather(vel[j0], vel[j1]) - spin.cross(n);
    let vn = v_rel.dot(n);
    let v_t = v_rel - n.scale(vn);
    let k_t = F2::new(s[0].stiffness, s[1].stiffness);
    let gamma = F2::new(s[0].damping, s[1].damping);
    // Tension or compression spring ("Zugfeder" / "Druckfeder").
    let k_n = stretch.select_negative(k_t * F2::splat(law.compression_ratio), k_t);
    let gamma_n = stretch.select_negative(gamma * F2::splat(law.compression_damping_factor), gamma);
    // Keep the shear displacement in the current tangent plane (projection; the length change
    // is second order in the rotation per step), then add this step's increment.
    let u_old = V2::gather(u0[0], u0[1]);
    let u = u_old - n.scale(u_old.dot(n)) + v_t.scale(F2::splat(law.dt));
    let k_s = k_t * F2::splat(law.shear_ratio);
    let gamma_s = gamma * F2::splat(law.shear_damping_factor);
    let f_shear = -(u.scale(k_s) + v_t.scale(gamma_s));
    let f_n = -(k_n * stretch + gamma_n * vn);
    let mut failed = [0, 1].map(|k| stretch.0[k] > law.max_strain * l0.0[k]);
    if law.check_shear {
        let f2 = f_shear.dot(f_shear);
        let rm = (ri + rj) * F2::splat(0.5);
        for k in 0..2 {
            let limit = law.shear_strength_pi * rm.0[k] * rm.0[k];
            failed[k] |= f2.0[k] > limit * limit;
        }
    }
    let half = F2::splat(0.5);
    TwoBonds {
        force: n.scale(f_n) + f_shear,
        moment_axis: n.cross(f_shear),
        shear: u,
        failed,
        energy: half * k_n * stretch * stretch + half * k_s * u.dot(u),
    }
}

/// The bond law for one chunk of bonds, two at a time (kept out of line so profiles name it).
#[inline(never)]
fn bond_chunk(out: &mut [PairForce], springs: &[BondSpring], shear: &mut [DVec3], broken: &mut [u32], ctx: &BondCtx) -> BondPassResult {
    let mut result = BondPassResult::default();
    let mut store = |k: usize, lane: usize, r: &TwoBonds, out: &mut [PairForce], shear: &mut [DVec3], broken: &mut [u32]| {
        if r.failed[lane] {
            broken[k] = ctx.step;
            out[k] = PairForce::default();
            shear[k] = DVec3::ZERO;
            result.broken += 1;
        } else {
            out[k] = PairForce {
                force: r.force.lane(lane),
                moment_axis: r.moment_axis.lane(lane),
            };
            shear[k] = r.shear.lane(lane);
            if ctx.energy {
                result.potential_energy += r.energy.0[lane];
            }
        }
    };
    // Four bonds per round, as two independent lane pairs: the square root and division at
    // the head of each pair are long-latency, and two chains in flight hide them.
    let len = out.len();
    let mut next = 0;
    let take = |next: &mut usize, broken: &[u32]| -> Option<usize> {
        while *next < len && broken[*next] != INTACT {
            *next += 1;
        }
        (*next < len).then(|| {
            *next += 1;
            *next - 1
        })
    };
    loop {
        let Some(a) = take(&mut next, broken) else { break };
        let b = take(&mut next, broken);
        let c = take(&mut next, broken);
        let d = take(&mut next, broken);
        let (b, pad_b) = (b.unwrap_or(a), b.is_none());
        let (c, pad_c) = (c.unwrap_or(a), c.is_none());
        let (d, pad_d) = (d.unwrap_or(c), d.is_none());
        let first = bond_law([&springs[a], &springs[b]], [shear[a], shear[b]], ctx);
        let second = bond_law([&springs[c], &springs[d]], [shear[c], shear[d]], ctx);
        store(a, 0, &first, out, shear, broken);
        if !pad_b {
            store(b, 1, &first, out, shear, broken);
        }
        if !pad_c {
            store(c, 0, &second, out, shear, broken);
        }
        if !pad_d {
            store(d, 1, &second, out, shear, broken);
        }
        if pad_b || pad_c || pad_d {
            break;
        }
    }
    result
}

/// Sum of the forces and torques in `output` on particle `p` (fixed incidence order).
#[inline]
pub(crate) fn gather(incidence: &Incidence, output: &[PairForce], p: usize, radius: f64) -> (DVec3, DVec3) {
    let mut f = DVec3::ZERO;
    let mut m = DVec3::ZERO;
    for &e in incidence.row(p) {
        let slot = &output[(e & INDEX) as usize];
        // ±1 from the top bit, without a (badly predicted) branch.
        let sign = 1.0 - 2.0 * (e >> 31) as f64;
        f += sign * slot.force;
        m += slot.moment_axis;
    }
    (f, -radius * m)
}
