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
        if let Some(law) = params.plasticity {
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

mod kernel;
mod law;
#[cfg(test)]
mod tests;

use kernel::chunk_bonds;
pub(crate) use kernel::{bond_pass, volumetric_pass, Simd};
use law::damping;
pub(crate) use law::BondLaw;
pub use law::PlasticState;
