//! The bond pass: bonds in fixed chunks of the sorted bond list, each chunk in blocks of
//! lanes that the SIMD kernel (three instruction sets, one order of IEEE operations) runs;
//! per-bond forces into their own slots, chunk sums exported to the particles, and the
//! volumetric term's first pass.

use super::law::*;
use super::*;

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
pub(super) fn chunk_bonds(m: usize) -> usize {
    (m / 16).clamp(2048, 32768)
}

pub(super) struct BondCtx<'a> {
    pub(super) particles: ParticleView<'a>,
    pub(super) law: &'a BondLaw,
    pub(super) step: u32,
    pub(super) energy: bool,
    pub(super) record: bool,
}

/// The bonds of one chunk or block: constants shared, state (shear displacement, break step)
/// mutable.
pub(super) struct BondSlice<'a> {
    pub(super) pairs: &'a [[u32; 2]],
    pub(super) rest_length: &'a [f64],
    pub(super) damping: &'a [f64],
    pub(super) shear: [&'a mut [f64]; 3],
    pub(super) broken: &'a mut [u32],
    /// Plastic stretch, accumulated plastic strain and current yield strain (empty slices
    /// for elastic bonds).
    pub(super) plastic: [&'a mut [f64]; 3],
    /// Whether each bond has yielded (empty for elastic bonds).
    pub(super) yielded: &'a mut [bool],
}

impl<'a> BondSlice<'a> {
    pub(super) fn len(&self) -> usize {
        self.pairs.len()
    }

    /// Split off the first `n` bonds.
    pub(super) fn split_off_front(&mut self, n: usize) -> BondSlice<'a> {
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
    pub(super) fn sub(&mut self, range: std::ops::Range<usize>) -> BondSlice<'_> {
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
pub(super) const VOLUMETRIC_CHUNK: usize = 1024;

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
                if weight > 0.0 {
                    let r = particles.radius[i];
                    let volume = 4.0 / 3.0 * PI * r * r * r;
                    let theta = 3.0 * extension / weight;
                    *c = 3.0 * modulus * volume * theta / weight;
                    energy += 0.5 * modulus * volume * theta * theta;
                } else {
                    *c = 0.0;
                }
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
pub(super) const BLOCK: usize = 64;

/// The particle data of one block of bonds, lane by lane, and the forces the law produced.
pub(super) struct Block {
    pub(super) dx: [f64; BLOCK],
    pub(super) dy: [f64; BLOCK],
    pub(super) dz: [f64; BLOCK],
    pub(super) vx: [f64; BLOCK],
    pub(super) vy: [f64; BLOCK],
    pub(super) vz: [f64; BLOCK],
    pub(super) sx: [f64; BLOCK],
    pub(super) sy: [f64; BLOCK],
    pub(super) sz: [f64; BLOCK],
    pub(super) rm: [f64; BLOCK],
    /// Sum of the members' volumetric coefficients (zero when the term is off).
    pub(super) cv: [f64; BLOCK],
    pub(super) fx: [f64; BLOCK],
    pub(super) fy: [f64; BLOCK],
    pub(super) fz: [f64; BLOCK],
    pub(super) mx: [f64; BLOCK],
    pub(super) my: [f64; BLOCK],
    pub(super) mz: [f64; BLOCK],
    pub(super) energy: [f64; BLOCK],
    /// Lanes whose bond breaks in this step.
    pub(super) breaks: [bool; BLOCK],
    /// 1 for lanes whose (intact) bond yields in this step, else 0.
    pub(super) yield_flag: [f64; BLOCK],
    /// The lanes' plastic stretch and yield strain for the vector loop, copied from the
    /// bonds (or the virgin state), so that the loop reads them from the block like its
    /// other lane arrays.
    pub(super) stretch_now: [f64; BLOCK],
    pub(super) yield_now: [f64; BLOCK],
    /// The share `1 − D` of its force each lane's bond still carries (softening; 1 for a
    /// virgin block and without softening).
    pub(super) share_now: [f64; BLOCK],
    /// The yield strain `stretch_now`/`yield_now` hold as a virgin block's state (NaN: they
    /// hold a yielded block's copy).
    pub(super) virgin_of: f64,
    /// The dense return mapping's results for the lanes' accumulated plastic strain and
    /// shear displacement, and its lanes left to the exact mapping (1, else 0).
    pub(super) alpha_now: [f64; BLOCK],
    pub(super) ux_now: [f64; BLOCK],
    pub(super) uy_now: [f64; BLOCK],
    pub(super) uz_now: [f64; BLOCK],
    pub(super) exact_flag: [f64; BLOCK],
}

impl Block {
    pub(super) fn new() -> Box<Self> {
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

    /// Gather the pair data of `pairs` (at most BLOCK bonds) into the lanes.
    #[inline(always)]
    pub(super) fn gather(&mut self, pairs: &[[u32; 2]], particles: &ParticleView) {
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
            let (wi, wj) = (omega[i], omega[j]);
            self.dx[t] = pi.x - pj.x;
            self.dy[t] = pi.y - pj.y;
            self.dz[t] = pi.z - pj.z;
            self.vx[t] = vi.x - vj.x;
            self.vy[t] = vi.y - vj.y;
            self.vz[t] = vi.z - vj.z;
            self.sx[t] = ri * wi.x + rj * wj.x;
            self.sy[t] = ri * wi.y + rj * wj.y;
            self.sz[t] = ri * wi.z + rj * wj.z;
            self.rm[t] = 0.5 * (ri + rj);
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
    /// `ENERGY`: also fill `energy`; `SHEAR_LIMIT`: also break on the shear strength;
    /// `PLASTIC`: the normal spring is elastic–plastic (its plastic state is read here, and
    /// the return mapping of the lanes that yield runs after the vector loop).
    #[inline(always)]
    pub(super) fn evaluate_lanes<
        const ENERGY: bool,
        const SHEAR_LIMIT: bool,
        const PLASTIC: bool,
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
        if PLASTIC {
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
        for t in 0..n {
            let d = (self.dx[t] * self.dx[t] + self.dy[t] * self.dy[t] + self.dz[t] * self.dz[t])
                .sqrt();
            let inv_d = 1.0 / d;
            let (nx, ny, nz) = (self.dx[t] * inv_d, self.dy[t] * inv_d, self.dz[t] * inv_d);
            let l0 = l0s[t];
            let stretch = d - l0;
            // Elastic part of the stretch: the plastic stretch has lengthened the rest length.
            let elastic = if PLASTIC {
                stretch - self.stretch_now[t]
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
            // Tension or compression spring ("Zugfeder" / "Druckfeder").
            let compressed = elastic < 0.0;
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
            let un = ux_s[t] * nx + uy_s[t] * ny + uz_s[t] * nz;
            let ux = ux_s[t] - un * nx + tx * dt;
            let uy = uy_s[t] - un * ny + ty * dt;
            let uz = uz_s[t] - un * nz + tz * dt;
            let k_s = k_t * law.shear_ratio;
            let gamma_s = gamma * law.shear_damping_factor;
            // A softened bond carries `1 − D` of its springs' and dashpots' force (exactly
            // all of it otherwise).
            let share = if PLASTIC { self.share_now[t] } else { 1.0 };
            let (fsx, fsy, fsz) = (
                (-k_s * ux - gamma_s * tx) * share,
                (-k_s * uy - gamma_s * ty) * share,
                (-k_s * uz - gamma_s * tz) * share,
            );
            // The volumetric term's share `−L0 (c_i + c_j)` (zero when off).
            let f_n = -(k_n * elastic + gamma_n * vn) * share - l0 * self.cv[t];
            // Tension-only failure: a compressed bond never breaks; a bond softened to
            // nothing does.
            let mut fails = stretch > law.max_strain * l0;
            if PLASTIC {
                fails |= share <= 0.0;
            }
            if SHEAR_LIMIT {
                let limit = law.shear_strength_pi * rm * rm;
                fails |= fsx * fsx + fsy * fsy + fsz * fsz > limit * limit;
            }
            let intact = broken[t] == INTACT;
            let breaks = intact & fails;
            let acts = intact & !fails;
            if PLASTIC {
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
        // Breaks are rare: mark them here rather than storing every lane's state (which
        // would write the whole array back to memory each step).
        if newly_broken > 0 {
            for (state, &b) in broken.iter_mut().zip(&self.breaks[..n]) {
                if b {
                    *state = step;
                }
            }
        }
        // Only the lanes that yield take the return mapping (without `exp` for a step's
        // small increments: `Hardening`); the vector loop above only tests for it. The lane's
        // geometry is recomputed with the same operations, so it matches the loop's bit for
        // bit. Many yielding lanes take it side by side on the block's copies of their state
        // (`return_dense`), a few one by one; both give the same bits.
        let newly_yielded = if PLASTIC {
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
    /// The return mapping of every yielding lane side by side: the loop writes only the
    /// block's arrays (one base, so it vectorises without run-time alias checks), which are
    /// copied back to `bonds` after it. Lanes whose increment is too large for the series
    /// are left untouched and marked in `exact_flag` for [`Block::return_one`].
    #[inline(always)]
    pub(super) fn return_dense<const ENERGY: bool>(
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
    pub(super) fn lane_loads<const ENERGY: bool>(&self, t: usize) -> LaneLoads {
        LaneLoads {
            force: [self.fx[t], self.fy[t], self.fz[t]],
            moment: [self.mx[t], self.my[t], self.mz[t]],
            energy: if ENERGY { self.energy[t] } else { 0.0 },
        }
    }

    /// The return mapping of lane `t` alone, read from and written to `bonds`.
    #[inline(always)]
    pub(super) fn return_one<const ENERGY: bool>(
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
pub(super) struct ParticleView<'a> {
    pub(super) pos: &'a [DVec3],
    pub(super) vel: &'a [DVec3],
    pub(super) omega: &'a [DVec3],
    pub(super) rad: &'a [f64],
    /// Volumetric coefficients per particle (empty when the term is off).
    pub(super) volumetric: &'a [f64],
}

/// Gather and evaluate one block; the same code compiled for each SIMD width.
#[inline(always)]
pub(super) fn block_kernel(
    block: &mut Block,
    particles: &ParticleView,
    law: &BondLaw,
    step: u32,
    bonds: &mut BondSlice,
    energy: bool,
) -> u32 {
    block.gather(bonds.pairs, particles);
    match (energy, law.check_shear, law.plasticity.is_some()) {
        (false, false, false) => block.evaluate_lanes::<false, false, false>(law, step, bonds),
        (false, true, false) => block.evaluate_lanes::<false, true, false>(law, step, bonds),
        (true, false, false) => block.evaluate_lanes::<true, false, false>(law, step, bonds),
        (true, true, false) => block.evaluate_lanes::<true, true, false>(law, step, bonds),
        (false, false, true) => block.evaluate_lanes::<false, false, true>(law, step, bonds),
        (false, true, true) => block.evaluate_lanes::<false, true, true>(law, step, bonds),
        (true, false, true) => block.evaluate_lanes::<true, false, true>(law, step, bonds),
        (true, true, true) => block.evaluate_lanes::<true, true, true>(law, step, bonds),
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
pub(super) fn run_block(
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
pub(super) struct ExportTarget<'a> {
    pub(super) exports: &'a Exports,
    /// The chunk's `[bond, slot]` list.
    pub(super) list: &'a [[u32; 2]],
    /// Id of the chunk's first bond.
    pub(super) first_bond: usize,
}

/// The bond law for one chunk of bonds, in blocks (kept out of line so profiles name it).
#[inline(never)]
pub(super) fn bond_chunk(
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
            for t in 0..n {
                let slot = PairForce {
                    force: DVec3::new(fx[t], fy[t], fz[t]),
                    moment_axis: DVec3::new(mx[t], my[t], mz[t]),
                };
                if sums.add(pairs[t], &slot) {
                    target.exports.put(export_slot(start + t), &slot);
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
pub(super) struct ChunkSums<'a> {
    pub(super) sums: &'a mut [PairForce],
    pub(super) first_particle: usize,
    /// The first member whose sum is being accumulated in `acc`: its second-member terms
    /// (from bonds of lower first members) are all in before its own run of bonds starts, and
    /// nothing else touches it during the run, so keeping it in registers changes no sum.
    pub(super) current: usize,
    pub(super) acc: PairForce,
}

impl ChunkSums<'_> {
    /// Add the force `slot` of the bond joining `pair`; true when the second member lies
    /// outside the chunk (its share must then be exported).
    #[inline(always)]
    pub(super) fn add(&mut self, pair: [u32; 2], slot: &PairForce) -> bool {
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

    /// Whether particle `p` lies outside the chunk.
    #[inline(always)]
    pub(super) fn is_outside(&self, p: u32) -> bool {
        (p as usize).wrapping_sub(self.first_particle) >= self.sums.len()
    }

    /// Store the running sum of the last first member.
    pub(super) fn finish(self) {
        if let Some(s) = self.sums.get_mut(self.current) {
            *s = self.acc;
        }
    }
}
