//! Bonds: stable ids, rest length set at bonding, intact/broken state with the break step,
//! incremental shear displacement, pair ↔ bond lookups, and the per-step force kernel.
//!
//! Bonds are never removed: a broken bond stays in the store with the step it broke
//! (thesis §4.1). New bonds may be appended at any time; nothing has a fixed capacity.
//! Constants and state are stored as structure-of-arrays, so that the kernel's SIMD loop
//! reads and writes them in place.

use super::incidence::{Incidence, INDEX};
use super::params::{force_share, BondParams, BondPlasticity, Hardening};
use super::particles::Particles;
use glam::DVec3;
use rayon::prelude::*;
use std::f64::consts::PI;
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

/// `broken_step` value of an intact bond.
pub const INTACT: u32 = u32::MAX;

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
    /// `[bond, slot]` of the chunk's prefix bonds whose second member lies outside it, in
    /// bond order: their forces go to that slot of [`Exports`].
    exports: Vec<[u32; 2]>,
}

/// Forces of the prefix bonds that reach outside their chunk, stored by second member
/// (`offsets[p]..offsets[p + 1]` are particle `p`'s, in bond order), so the gather reads
/// each particle's share in one sequential run instead of from scattered bond slots. Each
/// slot is written by exactly one bond; relaxed atomics make the concurrent writes of the
/// pass (to distinct slots) safe at the cost of plain stores.
#[derive(Debug, Default)]
pub(crate) struct Exports {
    offsets: Vec<u32>,
    slots: Vec<[AtomicU64; 6]>,
}

impl Clone for Exports {
    fn clone(&self) -> Self {
        Self {
            offsets: self.offsets.clone(),
            slots: self
                .slots
                .iter()
                .map(|s| std::array::from_fn(|c| AtomicU64::new(s[c].load(Relaxed))))
                .collect(),
        }
    }
}

impl Exports {
    /// Store `f` in `slot`.
    #[inline(always)]
    fn put(&self, slot: usize, f: &PairForce) {
        let s = &self.slots[slot];
        let v = [
            f.force.x,
            f.force.y,
            f.force.z,
            f.moment_axis.x,
            f.moment_axis.y,
            f.moment_axis.z,
        ];
        for c in 0..6 {
            s[c].store(v[c].to_bits(), Relaxed);
        }
    }

    /// The exported forces on particle `p`, in bond order.
    #[inline(always)]
    fn row(&self, p: usize) -> impl Iterator<Item = PairForce> + '_ {
        self.slots[self.offsets[p] as usize..self.offsets[p + 1] as usize]
            .iter()
            .map(|s| {
                let v: [f64; 6] = std::array::from_fn(|c| f64::from_bits(s[c].load(Relaxed)));
                PairForce {
                    force: DVec3::new(v[0], v[1], v[2]),
                    moment_axis: DVec3::new(v[3], v[4], v[5]),
                }
            })
    }
}

/// All bonds, as parallel arrays indexed by bond id.
///
/// Bonds made at the start are sorted by pair (`within_search_radius`) and cut into chunks
/// along particle boundaries; each chunk sums its bonds' forces on its own particles itself
/// and exports those on particles of other chunks to per-particle rows, so the gather reads
/// one sum and one sequential row per particle. Bonds added later (re-bonding) write per-bond
/// slots that the gather collects through the incidence lists.
#[derive(Clone, Debug, Default)]
pub struct Bonds {
    /// Particle pair `[i, j]`, `i < j`, per bond.
    pub pairs: Vec<[u32; 2]>,
    /// Rest length `L0` per bond, m: the centre distance when the bond was made.
    pub rest_length: Vec<f64>,
    /// Normal dashpot coefficient of the tension spring per bond, N·s/m.
    pub damping: Vec<f64>,
    /// Incremental shear displacement in the bond's tangent plane, m, as x, y and z
    /// components per bond (see [`Bonds::shear_displacement`]).
    pub shear: [Vec<f64>; 3],
    /// Step in which the bond broke, or [`INTACT`].
    pub broken_step: Vec<u32>,
    /// Plastic state per bond, held only when the bond law is elastic–plastic.
    pub plastic: PlasticState,
    /// Volumetric-term coefficient `3 K_v V_i θ_i / m_i` per particle, N/m², written by the
    /// volumetric pass each step (empty when the term is off).
    volumetric: Vec<f64>,
    /// Per-bond forces of the last step: always for bonds added during a run, for the
    /// others only in steps whose forces are recorded (see `Simulation::set_record_forces`).
    /// Empty until a step needs them (48 B a bond a run without sensors does not hold);
    /// read through [`Bonds::force`].
    output: Vec<PairForce>,
    /// Per-particle incidence of the slots the gather reads: both members of bonds outside
    /// the sorted prefix (bonds added during a run).
    pub incidence: Incidence,
    /// Forces of prefix bonds on second members outside their chunk.
    exports: Exports,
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
    /// State of the particle yield rule (empty unless the law is elastic–plastic with
    /// [`YieldRule::Particle`](crate::dem::params::YieldRule)).
    pub particle_yield: ParticleYieldState,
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

    /// Particles joined by bond `b`.
    #[inline]
    pub fn pair(&self, b: usize) -> [usize; 2] {
        self.pairs[b].map(|v| v as usize)
    }

    /// Force of bond `b` on its first particle and its moment axis in the last step whose
    /// per-bond forces were recorded (zero before any), N.
    #[inline]
    pub fn force(&self, b: usize) -> PairForce {
        self.output.get(b).copied().unwrap_or_default()
    }

    /// Make room for every bond's force slot (no-op when there is).
    fn hold_forces(&mut self) {
        if self.output.len() != self.pairs.len() {
            self.output.resize(self.pairs.len(), PairForce::default());
        }
    }

    /// Shear displacement of bond `b`, m.
    #[inline]
    pub fn shear_displacement(&self, b: usize) -> DVec3 {
        DVec3::new(self.shear[0][b], self.shear[1][b], self.shear[2][b])
    }

    /// Set the shear displacement of bond `b`, m.
    #[inline]
    pub fn set_shear_displacement(&mut self, b: usize, u: DVec3) {
        self.shear[0][b] = u.x;
        self.shear[1][b] = u.y;
        self.shear[2][b] = u.z;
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
            .find(|&b| self.pairs[b] == [a as u32, c as u32])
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
        let pair = [a as u32, c as u32];
        self.pairs.push(pair);
        self.rest_length.push(d);
        self.damping.push(damping(pair, d, particles, params));
        for u in self.shear.iter_mut() {
            u.push(0.0);
        }
        self.broken_step.push(INTACT);
        // The kernel's law: under the particle rule its bonds never yield themselves.
        if let Some(law) = BondLaw::kernel_plasticity(params) {
            self.plastic.grow(self.pairs.len(), &law);
        }
        self.len() - 1
    }

    /// Rebuild the per-particle incidence and the pass chunks after bonds were added.
    pub fn rebuild_incidence(&mut self, n_particles: usize) {
        let m = self.pairs.len();
        let mut sorted_len = 0;
        while sorted_len < m
            && (sorted_len == 0 || self.pairs[sorted_len - 1] < self.pairs[sorted_len])
        {
            sorted_len += 1;
        }
        self.sorted_len = sorted_len;
        // Bonds outside the sorted prefix always pass their forces through their slots.
        if sorted_len < m || !self.output.is_empty() {
            self.hold_forces();
        }
        let mut first_offsets = vec![0u32; n_particles + 1];
        for s in &self.pairs[..sorted_len] {
            first_offsets[s[0] as usize + 1] += 1;
        }
        for p in 0..n_particles {
            first_offsets[p + 1] += first_offsets[p];
        }
        // Chunks of about `chunk_bonds(m)` bonds ending on particle boundaries.
        let chunk = chunk_bonds(m);
        let mut chunks = Vec::new();
        let (mut p0, mut b0) = (0usize, 0usize);
        for p in 0..n_particles {
            let end = first_offsets[p + 1] as usize;
            if end - b0 >= chunk || p + 1 == n_particles {
                chunks.push(Chunk {
                    bonds: b0..end,
                    particles: p0..p + 1,
                    exports: Vec::new(),
                });
                p0 = p + 1;
                b0 = end;
            }
        }
        let mut b = sorted_len;
        while b < m {
            let end = (b + chunk).min(m);
            chunks.push(Chunk {
                bonds: b..end,
                particles: n_particles..n_particles,
                exports: Vec::new(),
            });
            b = end;
        }
        // A prefix bond whose second member lies in its own chunk is summed in the pass.
        let mut internal = vec![false; m];
        for c in &chunks {
            for b in c.bonds.clone() {
                internal[b] = c.particles.contains(&(self.pairs[b][1] as usize));
            }
        }
        // A prefix bond reaching outside its chunk exports its force to a slot in its second
        // member's row; rows are filled in bond order.
        let mut export_offsets = vec![0u32; n_particles + 1];
        for b in 0..sorted_len {
            if !internal[b] {
                export_offsets[self.pairs[b][1] as usize + 1] += 1;
            }
        }
        for p in 0..n_particles {
            export_offsets[p + 1] += export_offsets[p];
        }
        let mut fill = export_offsets.clone();
        for c in chunks.iter_mut() {
            for b in c.bonds.clone().filter(|&b| b < sorted_len && !internal[b]) {
                let j = self.pairs[b][1] as usize;
                c.exports.push([b as u32, fill[j]]);
                fill[j] += 1;
            }
        }
        self.exports = Exports {
            slots: (0..export_offsets[n_particles])
                .map(|_| std::array::from_fn(|_| AtomicU64::new(0)))
                .collect(),
            offsets: export_offsets,
        };
        // Lookup entries: every bond at its second member, bonds outside the prefix also at
        // the first. Gather entries: only bonds outside the prefix (the pass sums or exports
        // the others).
        let build = |lookup: bool| {
            let mut count = vec![0u32; n_particles + 1];
            let keep = |b: usize| lookup || b >= sorted_len;
            for (b, s) in self.pairs.iter().enumerate() {
                if keep(b) {
                    count[s[1] as usize + 1] += 1;
                }
                if b >= sorted_len {
                    count[s[0] as usize + 1] += 1;
                }
            }
            for p in 0..n_particles {
                count[p + 1] += count[p];
            }
            let offsets = count.clone();
            let mut fill = count;
            let mut entries = vec![0u32; offsets[n_particles] as usize];
            for (b, s) in self.pairs.iter().enumerate() {
                if b >= sorted_len {
                    let a = s[0] as usize;
                    entries[fill[a] as usize] = b as u32;
                    fill[a] += 1;
                }
                if keep(b) {
                    let c = s[1] as usize;
                    entries[fill[c] as usize] = b as u32 | super::incidence::SECOND;
                    fill[c] += 1;
                }
            }
            Incidence { offsets, entries }
        };
        self.lookup = build(true);
        self.incidence = build(false);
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
        for b in 0..self.len() {
            self.damping[b] = damping(self.pairs[b], self.rest_length[b], particles, params);
        }
    }

    /// Bond all pairs closer than `search_radius × (r_i + r_j)` (docs/ARCHITECTURE.md, "Interaction laws"): each bond's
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

    /// Bytes held per bond by these arrays (incidence included), without the force slots
    /// and the plastic state ([`PlasticState::BYTES_PER_BOND`] more where it is held).
    pub const BYTES_PER_BOND: usize = 8 + 8 + 8 + 24 + 4 + 4;

    /// Bytes held by the per-bond force slots (zero until a step needs them).
    pub fn force_slot_bytes(&self) -> usize {
        self.output.len() * std::mem::size_of::<PairForce>()
    }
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

impl Bonds {
    /// The bond pass's own sum on particle `p` plus the forces exported to it, in bond
    /// order: the starting value of the gather.
    #[inline(always)]
    pub(crate) fn pass_sum(&self, p: usize) -> PairForce {
        let mut s = self.first_sum[p];
        for e in self.exports.row(p) {
            s.force -= e.force;
            s.moment_axis += e.moment_axis;
        }
        s
    }
}

/// Bond force and torque on particle `p` from the last step.
#[inline(always)]
pub(crate) fn bond_load(bonds: &Bonds, p: usize, radius: f64) -> (DVec3, DVec3) {
    gather(
        &bonds.incidence,
        &bonds.output,
        bonds.pass_sum(p),
        p,
        radius,
    )
}

mod law;
mod particle_yield;
#[cfg(test)]
mod tests;

pub(crate) use particle_yield::particle_yield_pass;
pub use particle_yield::ParticleYieldState;

pub(crate) use law::BondLaw;
pub use law::PlasticState;
use law::*;

// The bond pass: bonds in fixed chunks of the sorted bond list, each chunk in blocks of
// lanes that the SIMD kernel runs.

/// SIMD instruction sets the bond law can be compiled for, narrowest first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum Simd {
    /// SSE2, on every x86-64 (and the portable code elsewhere).
    Baseline,
    /// AVX2, 4 lanes of f64.
    Avx2,
    /// AVX-512 (F, DQ, VL), 8 lanes of f64.
    Avx512,
}

impl Simd {
    /// The widest set this CPU has. `DEMCAL_SIMD=baseline|avx2` caps it (for comparisons).
    pub fn detect() -> Self {
        static CHOICE: std::sync::OnceLock<Simd> = std::sync::OnceLock::new();
        *CHOICE.get_or_init(|| {
            let cap = match std::env::var("DEMCAL_SIMD").as_deref() {
                Ok("baseline") => Simd::Baseline,
                Ok("avx2") => Simd::Avx2,
                _ => Simd::Avx512,
            };
            Self::available().min(cap)
        })
    }

    /// The widest set this CPU reports.
    pub fn available() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512dq")
                && std::arch::is_x86_feature_detected!("avx512vl")
                && std::arch::is_x86_feature_detected!("avx2")
            {
                return Simd::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return Simd::Avx2;
            }
        }
        Simd::Baseline
    }
}

/// What one bond pass produced.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct BondPassResult {
    pub broken: usize,
    pub potential_energy: f64,
}

/// Bonds per chunk of the bond pass for `m` bonds in all. Large chunks keep most bonds inside
/// one chunk, whose sums the pass accumulates itself (an outside bond costs a slot write and
/// a scattered read in the gather: at 100k spheres, 2048-bond chunks leave 23 % of the bonds
/// outside and run 30 % slower than 20k-bond ones). The per-chunk sums (48 B a particle) stay
/// within a core's L2 cache up to the cap, and there are at least ~16 chunks to share among
/// threads. The size depends on the bonds only, never on the thread count, so the summation
/// order, and with it every result, is the same for any number of threads.
fn chunk_bonds(m: usize) -> usize {
    (m / 16).clamp(2048, 32768)
}

struct BondCtx<'a> {
    particles: ParticleView<'a>,
    law: &'a BondLaw,
    step: u32,
    energy: bool,
    record: bool,
}

/// The bonds of one chunk or block: constants shared, state (shear displacement, break step)
/// mutable.
struct BondSlice<'a> {
    pairs: &'a [[u32; 2]],
    rest_length: &'a [f64],
    damping: &'a [f64],
    shear: [&'a mut [f64]; 3],
    broken: &'a mut [u32],
    /// Plastic stretch, accumulated plastic strain and current yield strain (empty slices
    /// for elastic bonds).
    plastic: [&'a mut [f64]; 3],
    /// Whether each bond has yielded (empty for elastic bonds).
    yielded: &'a mut [bool],
}

impl<'a> BondSlice<'a> {
    fn len(&self) -> usize {
        self.pairs.len()
    }

    /// Split off the first `n` bonds.
    fn split_off_front(&mut self, n: usize) -> BondSlice<'a> {
        let (p, rest_p) = self.pairs.split_at(n);
        let (l, rest_l) = self.rest_length.split_at(n);
        let (g, rest_g) = self.damping.split_at(n);
        self.pairs = rest_p;
        self.rest_length = rest_l;
        self.damping = rest_g;
        let [ux, uy, uz] = std::mem::take(&mut self.shear).map(|u| u.split_at_mut(n));
        self.shear = [ux.1, uy.1, uz.1];
        let (b, rest_b) = std::mem::take(&mut self.broken).split_at_mut(n);
        self.broken = rest_b;
        let [sp, sa, sy] = std::mem::take(&mut self.plastic).map(|u| {
            let k = n.min(u.len());
            u.split_at_mut(k)
        });
        self.plastic = [sp.1, sa.1, sy.1];
        let k = n.min(self.yielded.len());
        let (y, rest_y) = std::mem::take(&mut self.yielded).split_at_mut(k);
        self.yielded = rest_y;
        BondSlice {
            yielded: y,
            pairs: p,
            rest_length: l,
            damping: g,
            shear: [ux.0, uy.0, uz.0],
            broken: b,
            plastic: [sp.0, sa.0, sy.0],
        }
    }

    /// Bonds `range`, borrowed.
    fn sub(&mut self, range: std::ops::Range<usize>) -> BondSlice<'_> {
        let [ux, uy, uz] = &mut self.shear;
        let plastic_range = |u: &mut [f64]| -> std::ops::Range<usize> {
            if u.is_empty() {
                0..0
            } else {
                range.clone()
            }
        };
        let [sp, sa, sy] = &mut self.plastic;
        let (rp, ra, ry) = (plastic_range(sp), plastic_range(sa), plastic_range(sy));
        let yielded_range = if self.yielded.is_empty() {
            0..0
        } else {
            range.clone()
        };
        BondSlice {
            yielded: &mut self.yielded[yielded_range],
            plastic: [&mut sp[rp], &mut sa[ra], &mut sy[ry]],
            pairs: &self.pairs[range.clone()],
            rest_length: &self.rest_length[range.clone()],
            damping: &self.damping[range.clone()],
            shear: [
                &mut ux[range.clone()],
                &mut uy[range.clone()],
                &mut uz[range.clone()],
            ],
            broken: &mut self.broken[range],
        }
    }
}

/// Compute every intact bond's force (parallel over chunks, no shared writes), updating
/// shear displacements and marking breaks with `step`.
pub(crate) fn bond_pass(
    bonds: &mut Bonds,
    particles: &Particles,
    law: &BondLaw,
    step: u32,
    energy: bool,
    record: bool,
) -> BondPassResult {
    let ctx = BondCtx {
        particles: ParticleView {
            pos: &particles.position,
            vel: &particles.velocity,
            omega: &particles.angular_velocity,
            rad: &particles.radius,
            volumetric: &[],
        },
        law,
        step,
        energy,
        record,
    };
    if record {
        bonds.hold_forces();
    }
    if let Some(p) = &law.plasticity {
        if bonds.plastic.stretch.len() != bonds.pairs.len() {
            bonds.plastic.grow(bonds.pairs.len(), p);
        }
    }
    let ctx = BondCtx {
        particles: ParticleView {
            volumetric: &bonds.volumetric,
            ..ctx.particles
        },
        ..ctx
    };
    // Split every array along the chunk boundaries into disjoint mutable pieces (the force
    // slots only where they are held).
    let mut work = Vec::with_capacity(bonds.chunks.len());
    let [ux, uy, uz] = &mut bonds.shear;
    let plastic = &mut bonds.plastic;
    let mut all = BondSlice {
        pairs: &bonds.pairs,
        rest_length: &bonds.rest_length,
        damping: &bonds.damping,
        shear: [&mut ux[..], &mut uy[..], &mut uz[..]],
        broken: &mut bonds.broken_step,
        plastic: [
            &mut plastic.stretch[..],
            &mut plastic.accumulated[..],
            &mut plastic.yield_strain[..],
        ],
        yielded: &mut plastic.yielded[..],
    };
    let (mut out, mut sums) = (&mut bonds.output[..], &mut bonds.first_sum[..]);
    for c in &bonds.chunks {
        let nb = c.bonds.len();
        let held = nb.min(out.len());
        let (o, rest) = std::mem::take(&mut out).split_at_mut(held);
        out = rest;
        let (sm, rest) = std::mem::take(&mut sums).split_at_mut(c.particles.len());
        sums = rest;
        work.push((o, all.split_off_front(nb), sm, c));
    }
    let exports = &bonds.exports;
    let partial: Vec<BondPassResult> = work
        .into_par_iter()
        .map(|(o, slice, sm, c)| {
            let target = ExportTarget {
                exports,
                list: &c.exports,
                first_bond: c.bonds.start,
            };
            bond_chunk(o, slice, sm, c.particles.start, &target, &ctx)
        })
        .collect();
    partial
        .into_iter()
        .fold(BondPassResult::default(), |a, b| BondPassResult {
            broken: a.broken + b.broken,
            potential_energy: a.potential_energy + b.potential_energy,
        })
}

/// Particles per task of the volumetric pass (fixed, so the energy sum's order does not
/// depend on the thread count).
const VOLUMETRIC_CHUNK: usize = 1024;

/// One particle's part of the volumetric term: its coefficient `c_i = 3 K_v V_i θ_i / m_i`
/// and energy `½ K_v V_i θ_i²` (J) for the modulus `K_v` (Pa), its radius (m), its
/// volumetric strain θ_i and its weight `m_i = Σ L0²` (both 0 without intact bonds).
#[inline]
pub(crate) fn volumetric_share(modulus: f64, radius: f64, theta: f64, weight: f64) -> (f64, f64) {
    if weight <= 0.0 {
        return (0.0, 0.0);
    }
    let volume = 4.0 / 3.0 * PI * radius * radius * radius;
    (
        3.0 * modulus * volume * theta / weight,
        0.5 * modulus * volume * theta * theta,
    )
}

/// The volumetric term's first pass (see [`BondParams::volumetric_modulus`]): each particle's
/// volumetric strain θ_i from the elastic stretch of its intact bonds, stored as the coefficient
/// `c_i = 3 K_v V_i θ_i / m_i` that the bond pass turns into forces (`−L0 (c_i + c_j)` along
/// each bond). Returns the term's energy `Σ ½ K_v V_i θ_i²`, J. Costs one walk over every
/// particle's bonds with a distance each, about half a bond pass.
pub(crate) fn volumetric_pass(bonds: &mut Bonds, particles: &Particles, modulus: f64) -> f64 {
    let mut coefficients = std::mem::take(&mut bonds.volumetric);
    coefficients.resize(particles.len(), 0.0);
    let pos = &particles.position;
    let shared: &Bonds = bonds;
    // Empty for elastic bonds: no plastic stretch.
    let plastic = &shared.plastic.stretch;
    let partial: Vec<f64> = coefficients
        .par_chunks_mut(VOLUMETRIC_CHUNK)
        .enumerate()
        .map(|(ch, out)| {
            let mut energy = 0.0;
            for (k, c) in out.iter_mut().enumerate() {
                let i = ch * VOLUMETRIC_CHUNK + k;
                let (mut extension, mut weight) = (0.0, 0.0);
                for b in shared.of_particle(i).filter(|&b| shared.is_intact(b)) {
                    let [a, e] = shared.pair(b);
                    let l0 = shared.rest_length[b];
                    // The elastic stretch: plastic flow (slip) changes no volume.
                    let set = plastic.get(b).copied().unwrap_or(0.0);
                    extension += l0 * ((pos[a] - pos[e]).length() - l0 - set);
                    weight += l0 * l0;
                }
                let theta = if weight > 0.0 {
                    3.0 * extension / weight
                } else {
                    0.0
                };
                let (coefficient, share) =
                    volumetric_share(modulus, particles.radius[i], theta, weight);
                *c = coefficient;
                energy += share;
            }
            energy
        })
        .collect();
    bonds.volumetric = coefficients;
    partial.into_iter().sum()
}

/// Bonds evaluated together: BLOCK consecutive bonds at a time. The particle data of each
/// pair are gathered into structure-of-arrays lanes; the bond constants, the shear
/// displacement and the break state are read and written in place. The bond law is then a
/// straight loop over arrays, which the compiler turns into SIMD code (8 lanes with AVX-512
/// or 4 with AVX2 where the CPU has them, chosen at run time; 2 lanes with the SSE2 of every
/// x86-64). All paths do the same IEEE operations in the same order (no fused multiply-add,
/// exact selects for masking), so results do not depend on which one runs.
const BLOCK: usize = 64;

/// The particle data of one block of bonds, lane by lane, and the forces the law produced.
struct Block {
    dx: [f64; BLOCK],
    dy: [f64; BLOCK],
    dz: [f64; BLOCK],
    vx: [f64; BLOCK],
    vy: [f64; BLOCK],
    vz: [f64; BLOCK],
    sx: [f64; BLOCK],
    sy: [f64; BLOCK],
    sz: [f64; BLOCK],
    rm: [f64; BLOCK],
    /// Sum of the members' volumetric coefficients (zero when the term is off).
    cv: [f64; BLOCK],
    fx: [f64; BLOCK],
    fy: [f64; BLOCK],
    fz: [f64; BLOCK],
    mx: [f64; BLOCK],
    my: [f64; BLOCK],
    mz: [f64; BLOCK],
    energy: [f64; BLOCK],
    /// Lanes whose bond breaks in this step.
    breaks: [bool; BLOCK],
    /// 1 for lanes whose (intact) bond yields in this step, else 0.
    yield_flag: [f64; BLOCK],
    /// The lanes' plastic stretch and yield strain for the vector loop, copied from the
    /// bonds (or the virgin state), so that the loop reads them from the block like its
    /// other lane arrays.
    stretch_now: [f64; BLOCK],
    yield_now: [f64; BLOCK],
    /// The share `1 − D` of its force each lane's bond still carries (softening; 1 for a
    /// virgin block and without softening).
    share_now: [f64; BLOCK],
    /// The yield strain `stretch_now`/`yield_now` hold as a virgin block's state (NaN: they
    /// hold a yielded block's copy).
    virgin_of: f64,
    /// The dense return mapping's results for the lanes' accumulated plastic strain and
    /// shear displacement, and its lanes left to the exact mapping (1, else 0).
    alpha_now: [f64; BLOCK],
    ux_now: [f64; BLOCK],
    uy_now: [f64; BLOCK],
    uz_now: [f64; BLOCK],
    exact_flag: [f64; BLOCK],
}

impl Block {
    fn new() -> Box<Self> {
        let z = [0.0; BLOCK];
        Box::new(Block {
            dx: z,
            dy: z,
            dz: z,
            vx: z,
            vy: z,
            vz: z,
            sx: z,
            sy: z,
            sz: z,
            rm: z,
            cv: z,
            fx: z,
            fy: z,
            fz: z,
            mx: z,
            my: z,
            mz: z,
            energy: z,
            breaks: [false; BLOCK],
            yield_flag: z,
            stretch_now: z,
            yield_now: z,
            share_now: [1.0; BLOCK],
            virgin_of: f64::NAN,
            alpha_now: z,
            ux_now: z,
            uy_now: z,
            uz_now: z,
            exact_flag: z,
        })
    }

    /// Gather the pair data of `pairs` (at most BLOCK bonds) into the lanes; `CENTRAL`:
    /// without the spins, which a bond without shear spring does not read.
    #[inline(always)]
    fn gather<const CENTRAL: bool>(&mut self, pairs: &[[u32; 2]], particles: &ParticleView) {
        let ParticleView {
            pos,
            vel,
            omega,
            rad,
            volumetric,
        } = *particles;
        let n = pos.len();
        let (vel, omega, rad) = (&vel[..n], &omega[..n], &rad[..n]);
        for (t, pair) in pairs.iter().enumerate().take(BLOCK) {
            let [i, j] = pair.map(|v| v as usize);
            assert!(i < n && j < n);
            let (ri, rj) = (rad[i], rad[j]);
            let (pi, pj) = (pos[i], pos[j]);
            let (vi, vj) = (vel[i], vel[j]);
            self.dx[t] = pi.x - pj.x;
            self.dy[t] = pi.y - pj.y;
            self.dz[t] = pi.z - pj.z;
            self.vx[t] = vi.x - vj.x;
            self.vy[t] = vi.y - vj.y;
            self.vz[t] = vi.z - vj.z;
            self.rm[t] = 0.5 * (ri + rj);
            if !CENTRAL {
                let (wi, wj) = (omega[i], omega[j]);
                self.sx[t] = ri * wi.x + rj * wj.x;
                self.sy[t] = ri * wi.y + rj * wj.y;
                self.sz[t] = ri * wi.z + rj * wj.z;
            }
        }
        if !volumetric.is_empty() {
            let volumetric = &volumetric[..n];
            for (t, pair) in pairs.iter().enumerate().take(BLOCK) {
                let [i, j] = pair.map(|v| v as usize);
                self.cv[t] = volumetric[i] + volumetric[j];
            }
        }
    }

    /// The bond law (thesis §4.1.2; docs/ARCHITECTURE.md, "Interaction laws") on the lanes of `bonds` (at
    /// most BLOCK). Updates the shear displacements and break steps in place: a bond already
    /// broken keeps zero force and zero shear displacement; one whose strain first exceeds
    /// the limit gets `broken = step`. Returns the number of bonds that broke.
    /// `ENERGY`: also fill `energy`; `STRENGTH`: also break on the strength envelope;
    /// `PLASTIC`: the normal spring is elastic–plastic (its plastic state is read here, and
    /// the return mapping of the lanes that yield runs after the vector loop); `YIELDS`
    /// (with `PLASTIC`): the kernel tests its bonds for yield and softening itself, which
    /// under the particle rule it does not (the particles set the plastic stretch, and the
    /// bond carries its whole force: only the stretch is read). `CENTRAL`:
    /// no shear spring (κ = 0, [`BondLaw::central`]): the shear terms, zero, are not
    /// computed, and the shear displacements are neither read nor written.
    #[inline(always)]
    fn evaluate_lanes<
        const ENERGY: bool,
        const STRENGTH: bool,
        const PLASTIC: bool,
        const YIELDS: bool,
        const CENTRAL: bool,
    >(
        &mut self,
        law: &BondLaw,
        step: u32,
        bonds: &mut BondSlice,
    ) -> u32 {
        let dt = law.dt;
        let n = bonds.len().min(BLOCK);
        let (l0s, gammas) = (&bonds.rest_length[..n], &bonds.damping[..n]);
        let [ux_s, uy_s, uz_s] = &mut bonds.shear;
        let (ux_s, uy_s, uz_s) = (&mut ux_s[..n], &mut uy_s[..n], &mut uz_s[..n]);
        let broken = &mut bonds.broken[..n];
        let [plastic_stretch, accumulated, yield_strain] = &mut bonds.plastic;
        let plastic_stretch = if PLASTIC {
            &mut plastic_stretch[..n]
        } else {
            &mut [][..]
        };
        // Most blocks of a specimen never yield: their state is the virgin one, which the
        // block keeps from the last virgin block (no copy, no memory traffic).
        if PLASTIC && YIELDS {
            let virgin = !bonds.yielded[..n].iter().any(|&y| y);
            if virgin {
                let y0 = law.plasticity.map_or(0.0, |p| p.yield_strain);
                if self.virgin_of != y0 {
                    self.stretch_now = [0.0; BLOCK];
                    self.yield_now = [y0; BLOCK];
                    self.share_now = [1.0; BLOCK];
                    self.virgin_of = y0;
                }
            } else {
                self.stretch_now[..n].copy_from_slice(&plastic_stretch[..n]);
                self.yield_now[..n].copy_from_slice(&yield_strain[..n]);
                // Without softening `share_now` holds ones from the start and stays so.
                let (start, inv_span) = (law.softening_start, law.softening_inv_span);
                if inv_span > 0.0 {
                    for (share, &alpha) in self.share_now[..n].iter_mut().zip(&accumulated[..n]) {
                        *share = force_share(alpha, start, inv_span);
                    }
                }
                self.virgin_of = f64::NAN;
            }
        }
        let mut newly_broken = 0u32;
        if CENTRAL {
            debug_assert!(!PLASTIC && law.shear_ratio == 0.0);
            for t in 0..n {
                let d =
                    (self.dx[t] * self.dx[t] + self.dy[t] * self.dy[t] + self.dz[t] * self.dz[t])
                        .sqrt();
                let inv_d = 1.0 / d;
                let (nx, ny, nz) = (self.dx[t] * inv_d, self.dy[t] * inv_d, self.dz[t] * inv_d);
                let l0 = l0s[t];
                let stretch = d - l0;
                // Without spins the normal part of the contact points' relative velocity is
                // the centres' (the spin term r ω × n is normal to n).
                let vn = self.vx[t] * nx + self.vy[t] * ny + self.vz[t] * nz;
                let rm = self.rm[t];
                let k_t = law.micro_modulus_pi * rm * rm / l0;
                let gamma = gammas[t];
                let (k_n, gamma_n) = normal_spring(law, k_t, gamma, stretch);
                let f_n = -(k_n * stretch + gamma_n * vn) - l0 * self.cv[t];
                let mut fails = stretch > law.max_strain * l0;
                if STRENGTH {
                    fails |= stretch > law.tensile_strain * l0;
                }
                let intact = broken[t] == INTACT;
                let breaks = intact & fails;
                let acts = intact & !fails;
                let z = |x: f64| if acts { x } else { 0.0 };
                self.fx[t] = z(f_n * nx);
                self.fy[t] = z(f_n * ny);
                self.fz[t] = z(f_n * nz);
                if ENERGY {
                    self.energy[t] = z(0.5 * k_n * stretch * stretch);
                }
                self.breaks[t] = breaks;
                newly_broken += breaks as u32;
            }
            self.mark_breaks(broken, newly_broken, step);
            return newly_broken;
        }
        for t in 0..n {
            let d = (self.dx[t] * self.dx[t] + self.dy[t] * self.dy[t] + self.dz[t] * self.dz[t])
                .sqrt();
            let inv_d = 1.0 / d;
            let (nx, ny, nz) = (self.dx[t] * inv_d, self.dy[t] * inv_d, self.dz[t] * inv_d);
            let l0 = l0s[t];
            let stretch = d - l0;
            // Elastic part of the stretch: the plastic stretch has lengthened the rest length.
            let elastic = if PLASTIC && YIELDS {
                stretch - self.stretch_now[t]
            } else if PLASTIC {
                stretch - plastic_stretch[t]
            } else {
                stretch
            };
            // Relative velocity of the contact points (thesis eq. 2.21–2.22):
            // v_rel = v_i − v_j − (r_i ω_i + r_j ω_j) × n.
            let (sx, sy, sz) = (self.sx[t], self.sy[t], self.sz[t]);
            let vx = self.vx[t] - (sy * nz - sz * ny);
            let vy = self.vy[t] - (sz * nx - sx * nz);
            let vz = self.vz[t] - (sx * ny - sy * nx);
            let vn = vx * nx + vy * ny + vz * nz;
            let (tx, ty, tz) = (vx - vn * nx, vy - vn * ny, vz - vn * nz);
            let rm = self.rm[t];
            let k_t = law.micro_modulus_pi * rm * rm / l0;
            let gamma = gammas[t];
            let compressed = elastic < 0.0;
            let (k_n, gamma_n) = normal_spring(law, k_t, gamma, elastic);
            // Keep the shear displacement in the current tangent plane (projection; the
            // length change is second order in the rotation per step), add this step's part.
            let un = ux_s[t] * nx + uy_s[t] * ny + uz_s[t] * nz;
            let ux = ux_s[t] - un * nx + tx * dt;
            let uy = uy_s[t] - un * ny + ty * dt;
            let uz = uz_s[t] - un * nz + tz * dt;
            let k_s = k_t * law.shear_ratio;
            let gamma_s = gamma * law.shear_damping_factor;
            // A softened bond carries `1 − D` of its springs' and dashpots' force (exactly
            // all of it otherwise).
            let share = if PLASTIC && YIELDS {
                self.share_now[t]
            } else {
                1.0
            };
            let (fsx, fsy, fsz) = (
                (-k_s * ux - gamma_s * tx) * share,
                (-k_s * uy - gamma_s * ty) * share,
                (-k_s * uz - gamma_s * tz) * share,
            );
            // The volumetric term's share `−L0 (c_i + c_j)` (zero when off).
            let f_n = -(k_n * elastic + gamma_n * vn) * share - l0 * self.cv[t];
            // On strain, in tension only (a compressed bond breaks only on the envelope's
            // shear line); a bond softened to nothing breaks too.
            let mut fails = stretch > law.max_strain * l0;
            if PLASTIC && YIELDS {
                fails |= share <= 0.0;
            }
            if STRENGTH {
                // The springs' stresses against the envelope (`BondStrength`): tension on the
                // elastic strain, shear on the Mohr–Coulomb line of the compressive force.
                fails |= elastic > law.tensile_strain * l0;
                let pressed = if compressed { -k_n * elastic } else { 0.0 };
                let limit = law.cohesion_pi * rm * rm + law.envelope_friction * pressed;
                fails |= k_s * k_s * (ux * ux + uy * uy + uz * uz) > limit * limit;
            }
            let intact = broken[t] == INTACT;
            let breaks = intact & fails;
            let acts = intact & !fails;
            if PLASTIC && YIELDS {
                // Past the normal yield force, or the shear spring past its slip force (see
                // `shear_slip_force`): the lane goes to the return mapping below.
                let y = self.yield_now[t];
                let slip = shear_slip_force(law, rm, y);
                let spring2 = k_s * k_s * (ux * ux + uy * uy + uz * uz);
                let over = (elastic.abs() > y * l0) | (spring2 > slip * slip);
                // A plain f64 per lane, not a count: a second counter beside the breaks'
                // keeps the loop from vectorising.
                self.yield_flag[t] = if acts & over { 1.0 } else { 0.0 };
            }
            let z = |x: f64| if acts { x } else { 0.0 };
            self.fx[t] = z(f_n * nx + fsx);
            self.fy[t] = z(f_n * ny + fsy);
            self.fz[t] = z(f_n * nz + fsz);
            self.mx[t] = z(ny * fsz - nz * fsy);
            self.my[t] = z(nz * fsx - nx * fsz);
            self.mz[t] = z(nx * fsy - ny * fsx);
            ux_s[t] = z(ux);
            uy_s[t] = z(uy);
            uz_s[t] = z(uz);
            if ENERGY {
                self.energy[t] = z((0.5 * k_n * elastic * elastic
                    + 0.5 * k_s * (ux * ux + uy * uy + uz * uz))
                    * share);
            }
            self.breaks[t] = breaks;
            newly_broken += breaks as u32;
        }
        self.mark_breaks(broken, newly_broken, step);
        // Only the lanes that yield take the return mapping (without `exp` for a step's
        // small increments: `Hardening`); the vector loop above only tests for it. The lane's
        // geometry is recomputed with the same operations, so it matches the loop's bit for
        // bit. Many yielding lanes take it side by side on the block's copies of their state
        // (`return_dense`), a few one by one; both give the same bits.
        let newly_yielded = if PLASTIC && YIELDS {
            self.yield_flag[..n].iter().filter(|&&f| f > 0.0).count()
        } else {
            0
        };
        if newly_yielded > 0 {
            let hardening = Hardening::new(
                law.plasticity
                    .as_ref()
                    .expect("a plastic kernel has a plastic law"),
            );
            let dense = newly_yielded >= law.dense_return_from;
            if dense {
                self.return_dense::<ENERGY>(law, &hardening, bonds);
            }
            // One by one: every yielding lane, or the dense pass's lanes whose increment
            // is too large for the series.
            for t in 0..n {
                let flag = if dense {
                    self.exact_flag[t]
                } else {
                    self.yield_flag[t]
                };
                if flag > 0.0 {
                    self.return_one::<ENERGY>(law, &hardening, bonds, t);
                }
            }
            for (y, &f) in bonds.yielded[..n].iter_mut().zip(&self.yield_flag[..n]) {
                *y |= f > 0.0;
            }
        }
        newly_broken
    }
}

impl Block {
    /// Give the lanes that broke in this step (`breaks`) the break step. Breaks are rare:
    /// marked here rather than storing every lane's state (which would write the whole
    /// array back to memory each step).
    #[inline(always)]
    fn mark_breaks(&self, broken: &mut [u32], newly_broken: u32, step: u32) {
        if newly_broken > 0 {
            for (state, &b) in broken.iter_mut().zip(&self.breaks) {
                if b {
                    *state = step;
                }
            }
        }
    }
}

/// Stiffness and dashpot of a bond's normal spring at elastic stretch `elastic`: the tension
/// spring `k_t`, `γ`, or the compression spring ("Zugfeder" / "Druckfeder").
#[inline(always)]
fn normal_spring(law: &BondLaw, k_t: f64, gamma: f64, elastic: f64) -> (f64, f64) {
    if elastic < 0.0 {
        (
            k_t * law.compression_ratio,
            gamma * law.compression_damping_factor,
        )
    } else {
        (k_t, gamma)
    }
}

impl Block {
    /// The return mapping of every yielding lane side by side: the loop writes only the
    /// block's arrays (one base, so it vectorises without run-time alias checks), which are
    /// copied back to `bonds` after it. Lanes whose increment is too large for the series
    /// are left untouched and marked in `exact_flag` for [`Block::return_one`].
    #[inline(always)]
    fn return_dense<const ENERGY: bool>(
        &mut self,
        law: &BondLaw,
        hardening: &Hardening,
        bonds: &mut BondSlice,
    ) {
        let n = bonds.len().min(BLOCK);
        let [stretch, accumulated, yield_strain] = &mut bonds.plastic;
        let (stretch, accumulated, yield_strain) = (
            &mut stretch[..n],
            &mut accumulated[..n],
            &mut yield_strain[..n],
        );
        let [ux_s, uy_s, uz_s] = &mut bonds.shear;
        let (ux_s, uy_s, uz_s) = (&mut ux_s[..n], &mut uy_s[..n], &mut uz_s[..n]);
        // `stretch_now` and `yield_now` already hold the lanes' state (or the virgin one),
        // and `accumulated` holds zeros for a virgin block.
        let l0s = &bonds.rest_length[..n];
        for t in 0..n {
            let state = PlasticLane {
                stretch: self.stretch_now[t],
                alpha: accumulated[t],
                yield_strain: self.yield_now[t],
                shear: [ux_s[t], uy_s[t], uz_s[t]],
                share: self.share_now[t],
            };
            let loads = self.lane_loads::<ENERGY>(t);
            let (lane, out, series_holds) = return_lane::<ENERGY, false>(
                law,
                hardening,
                [self.dx[t], self.dy[t], self.dz[t]],
                l0s[t],
                self.rm[t],
                state,
                loads,
            );
            let yields = self.yield_flag[t] > 0.0;
            let take = yields & series_holds;
            let pick = |new: f64, old: f64| if take { new } else { old };
            self.stretch_now[t] = pick(lane.stretch, state.stretch);
            self.alpha_now[t] = pick(lane.alpha, state.alpha);
            self.yield_now[t] = pick(lane.yield_strain, state.yield_strain);
            self.ux_now[t] = pick(lane.shear[0], state.shear[0]);
            self.uy_now[t] = pick(lane.shear[1], state.shear[1]);
            self.uz_now[t] = pick(lane.shear[2], state.shear[2]);
            self.fx[t] = pick(out.force[0], loads.force[0]);
            self.fy[t] = pick(out.force[1], loads.force[1]);
            self.fz[t] = pick(out.force[2], loads.force[2]);
            self.mx[t] = pick(out.moment[0], loads.moment[0]);
            self.my[t] = pick(out.moment[1], loads.moment[1]);
            self.mz[t] = pick(out.moment[2], loads.moment[2]);
            if ENERGY {
                self.energy[t] = pick(out.energy, loads.energy);
            }
            self.exact_flag[t] = if yields & !series_holds { 1.0 } else { 0.0 };
        }
        // Lanes not taken hold their old state, so the whole block is written back.
        stretch.copy_from_slice(&self.stretch_now[..n]);
        accumulated.copy_from_slice(&self.alpha_now[..n]);
        yield_strain.copy_from_slice(&self.yield_now[..n]);
        ux_s.copy_from_slice(&self.ux_now[..n]);
        uy_s.copy_from_slice(&self.uy_now[..n]);
        uz_s.copy_from_slice(&self.uz_now[..n]);
        // The block's copies are no longer the virgin state.
        self.virgin_of = f64::NAN;
    }

    /// What lane `t` puts on its first member so far.
    #[inline(always)]
    fn lane_loads<const ENERGY: bool>(&self, t: usize) -> LaneLoads {
        LaneLoads {
            force: [self.fx[t], self.fy[t], self.fz[t]],
            moment: [self.mx[t], self.my[t], self.mz[t]],
            energy: if ENERGY { self.energy[t] } else { 0.0 },
        }
    }

    /// The return mapping of lane `t` alone, read from and written to `bonds`.
    #[inline(always)]
    fn return_one<const ENERGY: bool>(
        &mut self,
        law: &BondLaw,
        hardening: &Hardening,
        bonds: &mut BondSlice,
        t: usize,
    ) {
        let [stretch, accumulated, yield_strain] = &mut bonds.plastic;
        let [ux_s, uy_s, uz_s] = &mut bonds.shear;
        let state = PlasticLane {
            stretch: stretch[t],
            alpha: accumulated[t],
            yield_strain: yield_strain[t],
            shear: [ux_s[t], uy_s[t], uz_s[t]],
            share: self.share_now[t],
        };
        let loads = self.lane_loads::<ENERGY>(t);
        let (lane, out, _) = return_lane::<ENERGY, true>(
            law,
            hardening,
            [self.dx[t], self.dy[t], self.dz[t]],
            bonds.rest_length[t],
            self.rm[t],
            state,
            loads,
        );
        stretch[t] = lane.stretch;
        accumulated[t] = lane.alpha;
        yield_strain[t] = lane.yield_strain;
        [ux_s[t], uy_s[t], uz_s[t]] = lane.shear;
        [self.fx[t], self.fy[t], self.fz[t]] = out.force;
        [self.mx[t], self.my[t], self.mz[t]] = out.moment;
        if ENERGY {
            self.energy[t] = out.energy;
        }
    }
}

/// Positions, velocities, angular velocities and radii of all particles.
#[derive(Clone, Copy)]
struct ParticleView<'a> {
    pos: &'a [DVec3],
    vel: &'a [DVec3],
    omega: &'a [DVec3],
    rad: &'a [f64],
    /// Volumetric coefficients per particle (empty when the term is off).
    volumetric: &'a [f64],
}

/// Gather and evaluate one block; the same code compiled for each SIMD width.
#[inline(always)]
fn block_kernel(
    block: &mut Block,
    particles: &ParticleView,
    law: &BondLaw,
    step: u32,
    bonds: &mut BondSlice,
    energy: bool,
) -> u32 {
    // One instance of the lanes' loop per combination of the law's switches.
    macro_rules! lanes {
        ($plastic:literal, $yields:literal, $central:literal) => {
            match (energy, law.check_strength) {
                (false, false) => block
                    .evaluate_lanes::<false, false, $plastic, $yields, $central>(law, step, bonds),
                (false, true) => block
                    .evaluate_lanes::<false, true, $plastic, $yields, $central>(law, step, bonds),
                (true, false) => block
                    .evaluate_lanes::<true, false, $plastic, $yields, $central>(law, step, bonds),
                (true, true) => block
                    .evaluate_lanes::<true, true, $plastic, $yields, $central>(law, step, bonds),
            }
        };
    }
    if law.central {
        block.gather::<true>(bonds.pairs, particles);
        return lanes!(false, false, true);
    }
    block.gather::<false>(bonds.pairs, particles);
    // Under the particle rule the kernel only reads the plastic stretch the particles set,
    // and a block none of whose bonds a particle has yielded has none: the elastic lanes
    // give its forces bit for bit.
    match (law.plasticity.is_some(), law.bonds_yield) {
        (false, _) => lanes!(false, false, false),
        (true, true) => lanes!(true, true, false),
        (true, false) if bonds.yielded[..bonds.len().min(BLOCK)].iter().any(|&y| y) => {
            lanes!(true, false, false)
        }
        (true, false) => lanes!(false, false, false),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn block_kernel_avx2(
    block: &mut Block,
    particles: &ParticleView,
    law: &BondLaw,
    step: u32,
    bonds: &mut BondSlice,
    energy: bool,
) -> u32 {
    block_kernel(block, particles, law, step, bonds, energy)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2")]
unsafe fn block_kernel_avx512(
    block: &mut Block,
    particles: &ParticleView,
    law: &BondLaw,
    step: u32,
    bonds: &mut BondSlice,
    energy: bool,
) -> u32 {
    block_kernel(block, particles, law, step, bonds, energy)
}

/// Gather and evaluate one block with the widest SIMD the CPU offers.
#[inline(never)]
fn run_block(
    block: &mut Block,
    particles: &ParticleView,
    law: &BondLaw,
    step: u32,
    bonds: &mut BondSlice,
    energy: bool,
) -> u32 {
    #[cfg(target_arch = "x86_64")]
    match law.simd {
        // SAFETY: `Simd::Avx512` is chosen only where the CPU reports these features.
        Simd::Avx512 => {
            return unsafe { block_kernel_avx512(block, particles, law, step, bonds, energy) }
        }
        // SAFETY: `Simd::Avx2` is chosen only where the CPU reports AVX2.
        Simd::Avx2 => {
            return unsafe { block_kernel_avx2(block, particles, law, step, bonds, energy) }
        }
        Simd::Baseline => {}
    }
    block_kernel(block, particles, law, step, bonds, energy)
}

/// Where a chunk's outside-reaching bonds put their forces.
struct ExportTarget<'a> {
    exports: &'a Exports,
    /// The chunk's `[bond, slot]` list.
    list: &'a [[u32; 2]],
    /// Id of the chunk's first bond.
    first_bond: usize,
}

/// The bond law for one chunk of bonds, in blocks (kept out of line so profiles name it).
#[inline(never)]
fn bond_chunk(
    out: &mut [PairForce],
    mut bonds: BondSlice,
    first_sum: &mut [PairForce],
    first_particle: usize,
    target: &ExportTarget,
    ctx: &BondCtx,
) -> BondPassResult {
    // Cursor into the export list, which is in bond order like the pass.
    let mut cursor = 0;
    let mut export_slot = |k: usize| {
        let id = (target.first_bond + k) as u32;
        while target.list[cursor][0] < id {
            cursor += 1;
        }
        debug_assert_eq!(target.list[cursor][0], id);
        target.list[cursor][1] as usize
    };
    let (law, step, record) = (ctx.law, ctx.step, ctx.record);
    let mut result = BondPassResult::default();
    first_sum.fill(PairForce::default());
    let owns_sums = !first_sum.is_empty();
    let mut block = Block::new();
    let mut sums = ChunkSums {
        sums: first_sum,
        first_particle,
        current: usize::MAX,
        acc: PairForce::default(),
    };
    let mut start = 0;
    let len = bonds.len();
    while start < len {
        let end = (start + BLOCK).min(len);
        // A block of bonds that are all broken has nothing to do.
        if bonds.broken[start..end].iter().all(|&s| s != INTACT) {
            start = end;
            continue;
        }
        let mut lanes = bonds.sub(start..end);
        result.broken += run_block(
            &mut block,
            &ctx.particles,
            law,
            step,
            &mut lanes,
            ctx.energy,
        ) as usize;
        let n = lanes.len().min(BLOCK);
        let out = out.get_mut(start..start + n).unwrap_or_default();
        let (pairs, states) = (&lanes.pairs[..n], &lanes.broken[..n]);
        let (fx, fy, fz) = (&block.fx[..n], &block.fy[..n], &block.fz[..n]);
        let (mx, my, mz) = (&block.mx[..n], &block.my[..n], &block.mz[..n]);
        let all_intact = states.iter().fold(true, |all, &s| all & (s == INTACT));
        if owns_sums && all_intact && !record {
            // The common case, without the per-lane state and record tests: the same sums
            // in the same order as the general loop below.
            if law.central {
                // Central bonds have no moments: the sums' stay zero.
                for t in 0..n {
                    let force = DVec3::new(fx[t], fy[t], fz[t]);
                    if sums.add_force(pairs[t], force) {
                        let slot = PairForce {
                            force,
                            moment_axis: DVec3::ZERO,
                        };
                        target.exports.put(export_slot(start + t), &slot);
                    }
                }
            } else {
                for t in 0..n {
                    let slot = PairForce {
                        force: DVec3::new(fx[t], fy[t], fz[t]),
                        moment_axis: DVec3::new(mx[t], my[t], mz[t]),
                    };
                    if sums.add(pairs[t], &slot) {
                        target.exports.put(export_slot(start + t), &slot);
                    }
                }
            }
            if ctx.energy {
                for e in &block.energy[..n] {
                    result.potential_energy += e;
                }
            }
            start = end;
            continue;
        }
        for t in 0..n {
            let state = states[t];
            if state != INTACT {
                if state == step {
                    if let Some(o) = out.get_mut(t) {
                        *o = PairForce::default();
                    }
                    if owns_sums && sums.is_outside(pairs[t][1]) {
                        target
                            .exports
                            .put(export_slot(start + t), &PairForce::default());
                    }
                }
                continue;
            }
            let slot = PairForce {
                force: DVec3::new(fx[t], fy[t], fz[t]),
                moment_axis: DVec3::new(mx[t], my[t], mz[t]),
            };
            if !owns_sums {
                out[t] = slot;
                continue;
            }
            // Only bonds reaching outside the chunk need their slot for the gather, unless all
            // are recorded.
            if sums.add(pairs[t], &slot) {
                target.exports.put(export_slot(start + t), &slot);
            }
            if record {
                out[t] = slot;
            }
        }
        if ctx.energy {
            for (e, &state) in block.energy.iter().zip(lanes.broken.iter()) {
                if state == INTACT {
                    result.potential_energy += e;
                }
            }
        }
        start = end;
    }
    sums.finish();
    result
}

/// The per-particle sums a prefix chunk owns (bonds in pair order): each bond's force goes to
/// its first member always, and to its second when that lies in the chunk too.
struct ChunkSums<'a> {
    sums: &'a mut [PairForce],
    first_particle: usize,
    /// The first member whose sum is being accumulated in `acc`: its second-member terms
    /// (from bonds of lower first members) are all in before its own run of bonds starts, and
    /// nothing else touches it during the run, so keeping it in registers changes no sum.
    current: usize,
    acc: PairForce,
}

impl ChunkSums<'_> {
    /// Add the force `slot` of the bond joining `pair`; true when the second member lies
    /// outside the chunk (its share must then be exported).
    #[inline(always)]
    fn add(&mut self, pair: [u32; 2], slot: &PairForce) -> bool {
        let [a, b] = pair.map(|v| (v as usize).wrapping_sub(self.first_particle));
        if a != self.current {
            if let Some(s) = self.sums.get_mut(self.current) {
                *s = self.acc;
            }
            self.current = a;
            self.acc = self.sums[a];
        }
        self.acc.force += slot.force;
        self.acc.moment_axis += slot.moment_axis;
        match self.sums.get_mut(b) {
            Some(s) => {
                s.force -= slot.force;
                s.moment_axis += slot.moment_axis;
                false
            }
            None => true,
        }
    }

    /// [`ChunkSums::add`] of a force without moment (a central bond's).
    #[inline(always)]
    fn add_force(&mut self, pair: [u32; 2], force: DVec3) -> bool {
        let [a, b] = pair.map(|v| (v as usize).wrapping_sub(self.first_particle));
        if a != self.current {
            if let Some(s) = self.sums.get_mut(self.current) {
                *s = self.acc;
            }
            self.current = a;
            self.acc = self.sums[a];
        }
        self.acc.force += force;
        match self.sums.get_mut(b) {
            Some(s) => {
                s.force -= force;
                false
            }
            None => true,
        }
    }

    /// Whether particle `p` lies outside the chunk.
    #[inline(always)]
    fn is_outside(&self, p: u32) -> bool {
        (p as usize).wrapping_sub(self.first_particle) >= self.sums.len()
    }

    /// Store the running sum of the last first member.
    fn finish(self) {
        if let Some(s) = self.sums.get_mut(self.current) {
            *s = self.acc;
        }
    }
}
