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

/// A piece of the bond pass: bonds `bonds`, and, for the sorted prefix, the particles whose
/// first-member bonds all lie in it (their sums are accumulated in the pass itself).
#[derive(Clone, Debug, Default)]
struct Chunk {
    bonds: std::ops::Range<usize>,
    particles: std::ops::Range<usize>,
}

/// All bonds, as parallel arrays indexed by bond id.
///
/// Bonds made at the start are sorted by pair (`within_search_radius`); for that sorted
/// prefix the force on each pair's first particle is summed during the bond pass, chunk by
/// chunk along particle boundaries, so the gather reads each such bond's slot once instead of
/// twice. Bonds added later (re-bonding) are gathered through the incidence lists.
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
    /// Per-particle incidence of the slots the gather reads: second members the bond pass
    /// does not sum itself, and both members of bonds outside the sorted prefix.
    pub incidence: Incidence,
    /// Every bond at its second member (and at its first outside the prefix), for lookups.
    lookup: Incidence,
    /// Length of the sorted prefix.
    sorted_len: usize,
    /// `first_offsets[p]..first_offsets[p + 1]`: prefix bonds whose first member is `p`.
    first_offsets: Vec<u32>,
    /// Per-particle sums written by the bond pass: prefix bonds on their first member, and
    /// on their second member when it lies in the same chunk.
    first_sum: Vec<PairForce>,
    chunks: Vec<Chunk>,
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
        let (a, c) = if i < j { (i, j) } else { (j, i) };
        if self.lookup.offsets.len() <= c + 1 {
            return None;
        }
        // Every bond has a lookup entry at its second member.
        self.lookup
            .row(c)
            .iter()
            .rev()
            .map(|e| (e & INDEX) as usize)
            .find(|&b| self.springs[b].pair == [a as u32, c as u32])
    }

    /// Ids of all bonds of particle `p`, intact or broken.
    pub fn of_particle(&self, p: usize) -> impl Iterator<Item = usize> + '_ {
        let first = self.first_offsets[p] as usize..self.first_offsets[p + 1] as usize;
        first.chain(self.lookup.row(p).iter().map(|e| (e & INDEX) as usize))
    }

    /// Append a new, unstrained bond between `i` and `j` at their current distance and
    /// return its id. Call [`Bonds::rebuild_incidence`] after a batch of additions.
    pub fn push(
        &mut self,
        particles: &Particles,
        params: &BondParams,
        i: usize,
        j: usize,
    ) -> usize {
        assert!(
            i != j && i.max(j) < particles.len(),
            "bond ({i}, {j}) does not join two particles"
        );
        let (a, c) = if i < j { (i, j) } else { (j, i) };
        let d = (particles.position[a] - particles.position[c]).length();
        let mut spring = BondSpring {
            pair: [a as u32, c as u32],
            rest_length: d,
            damping: 0.0,
        };
        set_constants(&mut spring, particles, params);
        self.springs.push(spring);
        self.shear_displacement.push(DVec3::ZERO);
        self.broken_step.push(INTACT);
        self.output.push(PairForce::default());
        self.len() - 1
    }

    /// Rebuild the per-particle incidence and the pass chunks after bonds were added.
    pub fn rebuild_incidence(&mut self, n_particles: usize) {
        let m = self.springs.len();
        let mut sorted_len = 0;
        while sorted_len < m
            && (sorted_len == 0
                || self.springs[sorted_len - 1].pair < self.springs[sorted_len].pair)
        {
            sorted_len += 1;
        }
        self.sorted_len = sorted_len;
        let mut first_offsets = vec![0u32; n_particles + 1];
        for s in &self.springs[..sorted_len] {
            first_offsets[s.pair[0] as usize + 1] += 1;
        }
        for p in 0..n_particles {
            first_offsets[p + 1] += first_offsets[p];
        }
        // Chunks of about BOND_CHUNK bonds ending on particle boundaries.
        let mut chunks = Vec::new();
        let (mut p0, mut b0) = (0usize, 0usize);
        for p in 0..n_particles {
            let end = first_offsets[p + 1] as usize;
            if end - b0 >= BOND_CHUNK || p + 1 == n_particles {
                chunks.push(Chunk {
                    bonds: b0..end,
                    particles: p0..p + 1,
                });
                p0 = p + 1;
                b0 = end;
            }
        }
        let mut b = sorted_len;
        while b < m {
            let end = (b + BOND_CHUNK).min(m);
            chunks.push(Chunk {
                bonds: b..end,
                particles: n_particles..n_particles,
            });
            b = end;
        }
        // A prefix bond whose second member lies in its own chunk is summed in the pass.
        let mut internal = vec![false; m];
        for c in &chunks {
            for b in c.bonds.clone() {
                internal[b] = c.particles.contains(&(self.springs[b].pair[1] as usize));
            }
        }
        // Lookup entries: every bond at its second member, bonds outside the prefix also at
        // the first. Gather entries: the same without the bonds summed in the pass.
        let build = |skip_internal: bool| {
            let mut count = vec![0u32; n_particles + 1];
            let keep = |b: usize| !(skip_internal && internal[b]);
            for (b, s) in self.springs.iter().enumerate() {
                if keep(b) {
                    count[s.pair[1] as usize + 1] += 1;
                }
                if b >= sorted_len {
                    count[s.pair[0] as usize + 1] += 1;
                }
            }
            for p in 0..n_particles {
                count[p + 1] += count[p];
            }
            let offsets = count.clone();
            let mut fill = count;
            let mut entries = vec![0u32; offsets[n_particles] as usize];
            for (b, s) in self.springs.iter().enumerate() {
                if b >= sorted_len {
                    let a = s.pair[0] as usize;
                    entries[fill[a] as usize] = b as u32;
                    fill[a] += 1;
                }
                if keep(b) {
                    let c = s.pair[1] as usize;
                    entries[fill[c] as usize] = b as u32 | super::incidence::SECOND;
                    fill[c] += 1;
                }
            }
            Incidence { offsets, entries }
        };
        self.lookup = build(false);
        self.incidence = build(true);
        self.first_offsets = first_offsets;
        self.first_sum = vec![PairForce::default(); n_particles];
        self.chunks = chunks;
    }

    /// Whether the incidence matches `n_particles` particles and every bond.
    pub(crate) fn is_indexed(&self, n_particles: usize) -> bool {
        self.first_offsets.len() == n_particles + 1
            && self.first_offsets[n_particles] as usize == self.sorted_len
            && self.chunks.iter().map(|c| c.bonds.len()).sum::<usize>() == self.len()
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
    pub fn within_search_radius(
        particles: &Particles,
        params: &BondParams,
        search_radius: f64,
    ) -> Self {
        let pairs = super::neighbours::pairs_within(particles, |ri, rj| search_radius * (ri + rj));
        let mut bonds = Bonds::default();
        for [i, j] in pairs {
            bonds.push(particles, params, i as usize, j as usize);
        }
        bonds.rebuild_incidence(particles.len());
        bonds
    }

    /// Bytes held per bond by these arrays (incidence included).
    pub const BYTES_PER_BOND: usize = 24 + 24 + 4 + 48 + 4;
}

fn set_constants(s: &mut BondSpring, particles: &Particles, params: &BondParams) {
    let [i, j] = s.pair.map(|v| v as usize);
    let k =
        params.micro_modulus * bond_area(particles.radius[i], particles.radius[j]) / s.rest_length;
    let m = effective_mass(particles.mass[i], particles.mass[j]);
    s.damping = 2.0 * params.damping_ratio * (k * m).sqrt();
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
    pub shear_strength_pi: f64,
    pub check_shear: bool,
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
    record: bool,
}

/// Compute every intact bond's force into its own slot (parallel over bonds, no shared
/// writes), updating shear displacements and marking breaks with `step`.
pub(crate) fn bond_pass(
    bonds: &mut Bonds,
    particles: &Particles,
    law: &BondLaw,
    step: u32,
    energy: bool,
    record: bool,
) -> BondPassResult {
    let ctx = BondCtx {
        pos: &particles.position,
        vel: &particles.velocity,
        omega: &particles.angular_velocity,
        rad: &particles.radius,
        law,
        step,
        energy,
        record,
    };
    // Split every array along the chunk boundaries into disjoint mutable pieces.
    let mut work = Vec::with_capacity(bonds.chunks.len());
    let (mut out, mut shear, mut broken, mut sums) = (
        &mut bonds.output[..],
        &mut bonds.shear_displacement[..],
        &mut bonds.broken_step[..],
        &mut bonds.first_sum[..],
    );
    for c in &bonds.chunks {
        let nb = c.bonds.len();
        let (o, rest) = std::mem::take(&mut out).split_at_mut(nb);
        out = rest;
        let (u, rest) = std::mem::take(&mut shear).split_at_mut(nb);
        shear = rest;
        let (st, rest) = std::mem::take(&mut broken).split_at_mut(nb);
        broken = rest;
        let (sm, rest) = std::mem::take(&mut sums).split_at_mut(c.particles.len());
        sums = rest;
        work.push((
            o,
            &bonds.springs[c.bonds.clone()],
            u,
            st,
            sm,
            c.particles.start,
        ));
    }
    let partial: Vec<BondPassResult> = work
        .into_par_iter()
        .map(|(o, springs, u, st, sm, p0)| bond_chunk(o, springs, u, st, sm, p0, &ctx))
        .collect();
    partial
        .into_iter()
        .fold(BondPassResult::default(), |a, b| BondPassResult {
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
    let BondCtx {
        pos,
        vel,
        omega,
        rad,
        law,
        ..
    } = *ctx;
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
    let spin =
        V2::gather(omega[i0], omega[i1]).scale(ri) + V2::gather(omega[j0], omega[j1]).scale(rj);
    let v_rel = V2::gather(vel[i0], vel[i1]) - V2::gather(vel[j0], vel[j1]) - spin.cross(n);
    let vn = v_rel.dot(n);
    let v_t = v_rel - n.scale(vn);
    let rm = (ri + rj) * F2::splat(0.5);
    let k_t = F2::splat(law.micro_modulus_pi) * rm * rm * l0.recip();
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
        for (k, fail) in failed.iter_mut().enumerate() {
            let limit = law.shear_strength_pi * rm.0[k] * rm.0[k];
            *fail |= f2.0[k] > limit * limit;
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

/// Write lane `lane` of `r` into slot `k`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn store(
    k: usize,
    lane: usize,
    r: &TwoBonds,
    out: &mut [PairForce],
    springs: &[BondSpring],
    shear: &mut [DVec3],
    broken: &mut [u32],
    first_sum: &mut [PairForce],
    first_particle: usize,
    ctx: &BondCtx,
    result: &mut BondPassResult,
) {
    if r.failed[lane] {
        broken[k] = ctx.step;
        out[k] = PairForce::default();
        shear[k] = DVec3::ZERO;
        result.broken += 1;
    } else {
        let slot = PairForce {
            force: r.force.lane(lane),
            moment_axis: r.moment_axis.lane(lane),
        };
        // Prefix chunks own the sums of their particles (bonds in pair order): the first
        // member always, the second when it lies in the chunk too. Only bonds reaching
        // outside the chunk need their slot for the gather, unless all slots are recorded.
        let mut external = true;
        if !first_sum.is_empty() {
            let [a, b] = springs[k].pair.map(|v| v as usize - first_particle);
            let s = &mut first_sum[a];
            s.force += slot.force;
            s.moment_axis += slot.moment_axis;
            if b < first_sum.len() {
                let s = &mut first_sum[b];
                s.force -= slot.force;
                s.moment_axis += slot.moment_axis;
                external = false;
            }
        }
        if external || ctx.record {
            out[k] = slot;
        }
        shear[k] = r.shear.lane(lane);
        if ctx.energy {
            result.potential_energy += r.energy.0[lane];
        }
    }
}

/// The bond law for one chunk of bonds, two at a time (kept out of line so profiles name it).
#[inline(never)]
#[allow(clippy::too_many_arguments)]
fn bond_chunk(
    out: &mut [PairForce],
    springs: &[BondSpring],
    shear: &mut [DVec3],
    broken: &mut [u32],
    first_sum: &mut [PairForce],
    first_particle: usize,
    ctx: &BondCtx,
) -> BondPassResult {
    let mut result = BondPassResult::default();
    first_sum.fill(PairForce::default());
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
    while let Some(a) = take(&mut next, broken) {
        let b = take(&mut next, broken);
        let c = take(&mut next, broken);
        let d = take(&mut next, broken);
        let (b, pad_b) = (b.unwrap_or(a), b.is_none());
        let (c, pad_c) = (c.unwrap_or(a), c.is_none());
        let (d, pad_d) = (d.unwrap_or(c), d.is_none());
        let first = bond_law([&springs[a], &springs[b]], [shear[a], shear[b]], ctx);
        let second = bond_law([&springs[c], &springs[d]], [shear[c], shear[d]], ctx);
        let lanes = [
            (a, 0, &first, false),
            (b, 1, &first, pad_b),
            (c, 0, &second, pad_c),
            (d, 1, &second, pad_d),
        ];
        for (k, lane, r, pad) in lanes {
            if !pad {
                store(
                    k,
                    lane,
                    r,
                    out,
                    springs,
                    shear,
                    broken,
                    first_sum,
                    first_particle,
                    ctx,
                    &mut result,
                );
            }
        }
        if pad_b || pad_c || pad_d {
            break;
        }
    }
    result
}

/// Sum of the forces and torques in `output` on particle `p` over the entries of
/// `incidence`, in their fixed order, starting from `start` (the pass's own sums).
#[inline(always)]
pub(crate) fn gather(
    incidence: &Incidence,
    output: &[PairForce],
    start: PairForce,
    p: usize,
    radius: f64,
) -> (DVec3, DVec3) {
    let mut f = start.force;
    let mut m = start.moment_axis;
    for &e in incidence.row(p) {
        let slot = &output[(e & INDEX) as usize];
        // ±1 from the top bit, without a (badly predicted) branch.
        let sign = 1.0 - 2.0 * (e >> 31) as f64;
        f += sign * slot.force;
        m += slot.moment_axis;
    }
    (f, -radius * m)
}

/// Bond force and torque on particle `p` from the last step.
#[inline(always)]
pub(crate) fn bond_load(bonds: &Bonds, p: usize, radius: f64) -> (DVec3, DVec3) {
    gather(
        &bonds.incidence,
        &bonds.output,
        bonds.first_sum[p],
        p,
        radius,
    )
}
