//! Bonds: stable ids, rest length set at bonding, intact/broken state with the break step,
//! incremental shear displacement, pair ↔ bond lookups, and the per-step force kernel.
//!
//! Bonds are never removed: a broken bond stays in the store with the step it broke
//! (seed §4.1). New bonds may be appended at any time; nothing has a fixed capacity.
//! The constants of a bond sit together in one 32-byte record and its output in one 48-byte
//! record, so that the kernel streams few arrays.

use super::incidence::{Incidence, INDEX};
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
    /// The CPU has AVX2 (wider SIMD for the bond law).
    pub avx2: bool,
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
            avx2: detect_avx2(),
        }
    }
}

fn detect_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static AVX2: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *AVX2.get_or_init(|| {
            std::arch::is_x86_feature_detected!("avx2")
                && std::env::var_os("DEMCAL_NO_AVX2").is_none()
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    false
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

/// Bonds evaluated together: gathered into structure-of-arrays blocks so that the bond law
/// is a straight loop over arrays, which the compiler turns into SIMD code (4 lanes with
/// AVX2 where the CPU has it, chosen at run time; 2 lanes with the SSE2 of every x86-64).
/// Both paths do the same IEEE operations in the same order (no fused multiply-add), so
/// results do not depend on which one runs.
const BLOCK: usize = 64;

/// One block of bonds in structure-of-arrays form: inputs, then outputs.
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
    ux: [f64; BLOCK],
    uy: [f64; BLOCK],
    uz: [f64; BLOCK],
    l0: [f64; BLOCK],
    gamma: [f64; BLOCK],
    rm: [f64; BLOCK],
    fx: [f64; BLOCK],
    fy: [f64; BLOCK],
    fz: [f64; BLOCK],
    mx: [f64; BLOCK],
    my: [f64; BLOCK],
    mz: [f64; BLOCK],
    failed: [bool; BLOCK],
    energy: [f64; BLOCK],
}

impl Block {
    fn new() -> Box<Self> {
        let z = [0.0; BLOCK];
        // Unused lanes hold a harmless unit bond.
        Box::new(Block {
            dx: [1.0; BLOCK],
            dy: z,
            dz: z,
            vx: z,
            vy: z,
            vz: z,
            sx: z,
            sy: z,
            sz: z,
            ux: z,
            uy: z,
            uz: z,
            l0: [1.0; BLOCK],
            gamma: z,
            rm: z,
            fx: z,
            fy: z,
            fz: z,
            mx: z,
            my: z,
            mz: z,
            failed: [false; BLOCK],
            energy: z,
        })
    }

    /// The bond law (seed §4.1.2; DESIGN "Interaction laws") on every lane.
    #[inline(always)]
    fn evaluate_lanes(&mut self, law: &BondLaw) {
        let dt = law.dt;
        for t in 0..BLOCK {
            let d = (self.dx[t] * self.dx[t] + self.dy[t] * self.dy[t] + self.dz[t] * self.dz[t])
                .sqrt();
            let inv_d = 1.0 / d;
            let (nx, ny, nz) = (self.dx[t] * inv_d, self.dy[t] * inv_d, self.dz[t] * inv_d);
            let l0 = self.l0[t];
            let stretch = d - l0;
            // Relative velocity of the contact points (seed eq. 2.21–2.22):
            // v_rel = v_i − v_j − (r_i ω_i + r_j ω_j) × n.
            let (sx, sy, sz) = (self.sx[t], self.sy[t], self.sz[t]);
            let vx = self.vx[t] - (sy * nz - sz * ny);
            let vy = self.vy[t] - (sz * nx - sx * nz);
            let vz = self.vz[t] - (sx * ny - sy * nx);
            let vn = vx * nx + vy * ny + vz * nz;
            let (tx, ty, tz) = (vx - vn * nx, vy - vn * ny, vz - vn * nz);
            let rm = self.rm[t];
            let k_t = law.micro_modulus_pi * rm * rm / l0;
            let gamma = self.gamma[t];
            // Tension or compression spring ("Zugfeder" / "Druckfeder").
            let compressed = stretch < 0.0;
            let k_n = if compressed {
                k_t * law.compression_ratio
            } else {
                k_t
            };
            let gamma_n = if compressed {
                gamma * law.compression_damping_factor
            } else {
                gamma
            };
            // Keep the shear displacement in the current tangent plane (projection; the
            // length change is second order in the rotation per step), add this step's part.
            let un = self.ux[t] * nx + self.uy[t] * ny + self.uz[t] * nz;
            let ux = self.ux[t] - un * nx + tx * dt;
            let uy = self.uy[t] - un * ny + ty * dt;
            let uz = self.uz[t] - un * nz + tz * dt;
            let k_s = k_t * law.shear_ratio;
            let gamma_s = gamma * law.shear_damping_factor;
            let (fsx, fsy, fsz) = (
                -k_s * ux - gamma_s * tx,
                -k_s * uy - gamma_s * ty,
                -k_s * uz - gamma_s * tz,
            );
            let f_n = -(k_n * stretch + gamma_n * vn);
            self.fx[t] = f_n * nx + fsx;
            self.fy[t] = f_n * ny + fsy;
            self.fz[t] = f_n * nz + fsz;
            self.mx[t] = ny * fsz - nz * fsy;
            self.my[t] = nz * fsx - nx * fsz;
            self.mz[t] = nx * fsy - ny * fsx;
            self.ux[t] = ux;
            self.uy[t] = uy;
            self.uz[t] = uz;
            let limit = law.shear_strength_pi * rm * rm;
            // Tension-only failure: a compressed bond never breaks.
            self.failed[t] = (stretch > law.max_strain * l0)
                | (law.check_shear & (fsx * fsx + fsy * fsy + fsz * fsz > limit * limit));
            self.energy[t] =
                0.5 * k_n * stretch * stretch + 0.5 * k_s * (ux * ux + uy * uy + uz * uz);
        }
    }

    /// The same loop compiled for AVX2 (4 lanes).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn evaluate_avx2(&mut self, law: &BondLaw) {
        self.evaluate_lanes(law);
    }

    /// Evaluate the block with the widest SIMD the CPU offers.
    #[inline(never)]
    fn evaluate(&mut self, law: &BondLaw) {
        #[cfg(target_arch = "x86_64")]
        if law.avx2 {
            // SAFETY: `law.avx2` is set only where the CPU reports AVX2.
            unsafe { self.evaluate_avx2(law) };
            return;
        }
        self.evaluate_lanes(law);
    }
}

/// The bond law for one chunk of bonds, in blocks (kept out of line so profiles name it).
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
    let BondCtx {
        pos,
        vel,
        omega,
        rad,
        law,
        step,
        energy,
        record,
    } = *ctx;
    let n = pos.len();
    let (vel, omega, rad) = (&vel[..n], &omega[..n], &rad[..n]);
    let mut result = BondPassResult::default();
    first_sum.fill(PairForce::default());
    let mut block = Block::new();
    let mut idx = [0usize; BLOCK];
    let mut next = 0;
    while next < out.len() {
        // Gather up to BLOCK intact bonds.
        let mut m = 0;
        while m < BLOCK && next < out.len() {
            if broken[next] == INTACT {
                idx[m] = next;
                let s = &springs[next];
                let [i, j] = s.pair.map(|v| v as usize);
                assert!(i < n && j < n);
                let (ri, rj) = (rad[i], rad[j]);
                let (pi, pj) = (pos[i], pos[j]);
                let (vi, vj) = (vel[i], vel[j]);
                let (wi, wj) = (omega[i], omega[j]);
                let u = shear[next];
                block.dx[m] = pi.x - pj.x;
                block.dy[m] = pi.y - pj.y;
                block.dz[m] = pi.z - pj.z;
                block.vx[m] = vi.x - vj.x;
                block.vy[m] = vi.y - vj.y;
                block.vz[m] = vi.z - vj.z;
                block.sx[m] = ri * wi.x + rj * wj.x;
                block.sy[m] = ri * wi.y + rj * wj.y;
                block.sz[m] = ri * wi.z + rj * wj.z;
                block.ux[m] = u.x;
                block.uy[m] = u.y;
                block.uz[m] = u.z;
                block.l0[m] = s.rest_length;
                block.gamma[m] = s.damping;
                block.rm[m] = 0.5 * (ri + rj);
                m += 1;
            }
            next += 1;
        }
        if m == 0 {
            break;
        }
        block.evaluate(law);
        for (t, &k) in idx[..m].iter().enumerate() {
            if block.failed[t] {
                broken[k] = step;
                out[k] = PairForce::default();
                shear[k] = DVec3::ZERO;
                result.broken += 1;
                continue;
            }
            let slot = PairForce {
                force: DVec3::new(block.fx[t], block.fy[t], block.fz[t]),
                moment_axis: DVec3::new(block.mx[t], block.my[t], block.mz[t]),
            };
            // Prefix chunks own the sums of their particles (bonds in pair order): the first
            // member always, the second when it lies in the chunk too. Only bonds reaching
            // outside the chunk need their slot for the gather, unless all are recorded.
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
            if external || record {
                out[k] = slot;
            }
            shear[k] = DVec3::new(block.ux[t], block.uy[t], block.uz[t]);
            if energy {
                result.potential_energy += block.energy[t];
            }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::Rng;

    /// The AVX2 and the baseline build of the bond law give bit-identical results, so runs
    /// on machines with and without AVX2 agree (trial memoisation depends on it).
    #[test]
    fn simd_paths_agree_bit_for_bit() {
        let law = BondLaw::new(
            &BondParams {
                shear_strength: Some(1e6),
                ..BondParams::default()
            },
            1e-8,
        );
        let mut rng = Rng::new(3);
        let mut a = Block::new();
        for t in 0..BLOCK {
            let r = 1e-3 * rng.range(0.9, 1.1);
            a.dx[t] = 2e-3 * rng.range(0.95, 1.05);
            a.dy[t] = 1e-4 * rng.normal();
            a.dz[t] = 1e-4 * rng.normal();
            a.vx[t] = rng.normal();
            a.vy[t] = rng.normal();
            a.vz[t] = rng.normal();
            a.sx[t] = r * rng.normal();
            a.sy[t] = r * rng.normal();
            a.sz[t] = r * rng.normal();
            a.ux[t] = 1e-7 * rng.normal();
            a.uy[t] = 1e-7 * rng.normal();
            a.uz[t] = 1e-7 * rng.normal();
            a.l0[t] = 2e-3;
            a.gamma[t] = rng.range(0.0, 10.0);
            a.rm[t] = r;
        }
        let copy = |b: &Block| {
            let mut c = Block::new();
            c.dx = b.dx;
            c.dy = b.dy;
            c.dz = b.dz;
            c.vx = b.vx;
            c.vy = b.vy;
            c.vz = b.vz;
            c.sx = b.sx;
            c.sy = b.sy;
            c.sz = b.sz;
            c.ux = b.ux;
            c.uy = b.uy;
            c.uz = b.uz;
            c.l0 = b.l0;
            c.gamma = b.gamma;
            c.rm = b.rm;
            c
        };
        let mut b = copy(&a);
        a.evaluate_lanes(&law);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: checked just above.
            unsafe { b.evaluate_avx2(&law) };
        } else {
            b.evaluate_lanes(&law);
        }
        #[cfg(not(target_arch = "x86_64"))]
        b.evaluate_lanes(&law);
        for (x, y) in [
            (&a.fx, &b.fx),
            (&a.fy, &b.fy),
            (&a.fz, &b.fz),
            (&a.mx, &b.mx),
            (&a.my, &b.my),
            (&a.mz, &b.mz),
            (&a.ux, &b.ux),
            (&a.energy, &b.energy),
        ] {
            assert!(x
                .iter()
                .zip(y.iter())
                .all(|(p, q)| p.to_bits() == q.to_bits()));
        }
        assert_eq!(a.failed, b.failed);
    }
}
