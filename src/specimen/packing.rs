//! Random dense packing of polydisperse spheres in a box.
//!
//! Frictionless, gravity-free isotropic compression with energy minimisation: spheres are
//! placed at random in a periodic box at low density, then their radii grow in stages; after
//! each stage the overlaps are relaxed by FIRE minimisation (Bitzek et al., PRL 97, 170201,
//! 2006) of a harmonic overlap energy. The growth step adapts to how hard the relaxation
//! was, and the process stops at the target solid fraction with every overlap below a
//! tolerance. A periodic box has no walls, so the packing is homogeneous right up to the
//! module faces (no wall layering, no stress gradient as with the thesis's pouring, §5.2).
//!
//! Everything runs in units of the mean radius and is bit-for-bit reproducible for a seed,
//! for any number of threads.

use crate::util::{morton_order, Rng, REDUCTION_CHUNK};
use glam::DVec3;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// What to pack.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PackSpec {
    /// Number of spheres.
    pub particles: usize,
    /// Mean radius r̄, m.
    pub mean_radius: f64,
    /// Half-width of the uniform radius distribution relative to r̄ (0.05 = ±5 %, the thesis's).
    pub spread: f64,
    /// Random seed.
    pub seed: u64,
    /// Box side ratios x : y : z.
    pub aspect: [f64; 3],
    /// Solid fraction to reach.
    pub target_fraction: f64,
    /// Largest overlap allowed at the end, as a fraction of r̄.
    pub max_overlap: f64,
}

impl Default for PackSpec {
    fn default() -> Self {
        Self {
            particles: 1000,
            mean_radius: 5e-4,
            spread: 0.05,
            seed: 1,
            aspect: [1.0, 1.0, 1.0],
            target_fraction: 0.63,
            max_overlap: 0.005,
        }
    }
}

/// A packing that did not reach its targets.
#[derive(Debug, thiserror::Error)]
pub enum PackError {
    /// Bad specification.
    #[error("{0}")]
    Invalid(String),
    /// The relaxation stalled (the fraction is above jamming for this protocol).
    #[error("packing stalled at solid fraction {fraction:.4} with largest overlap {overlap:.4} r̄ after {iterations} iterations from {PACK_ATTEMPTS} random starts; try more spheres, another seed or a lower target fraction")]
    Stalled {
        /// Fraction reached.
        fraction: f64,
        /// Largest overlap / r̄.
        overlap: f64,
        /// FIRE iterations spent.
        iterations: usize,
    },
}

/// The packed spheres.
#[derive(Clone, Debug)]
pub struct Packing {
    /// Centres, m, inside `[0, box_size)`, sorted along a Z-order curve.
    pub positions: Vec<DVec3>,
    /// Radii, m.
    pub radii: Vec<f64>,
    /// Box edge lengths, m (the box starts at the origin).
    pub box_size: DVec3,
    /// FIRE iterations used.
    pub iterations: usize,
    /// Growth stages used.
    pub stages: usize,
    /// Largest overlap across the periodic box / r̄.
    pub max_overlap_ratio: f64,
    /// Random starts drawn (1 unless the first jammed below the target fraction).
    pub attempts: usize,
}

/// Random starts tried before a packing is given up as stalled.
///
/// A random start jams at a solid fraction that scatters from start to start, the more so
/// the fewer the spheres (at 300 spheres a third of the seeds jammed below 0.63, at 600 one
/// in six, at 1 300 none of twelve). That is the protocol's finite-size scatter, not the seed
/// mixing: a seed whose start jams gets another start, drawn from the seed and the attempt,
/// so every seed packs while the packings of seeds that packed before are unchanged.
pub const PACK_ATTEMPTS: usize = 8;

impl PackSpec {
    /// Check the specification; the message names the offending field.
    pub fn validate(&self) -> Result<(), PackError> {
        let bad = |m: String| Err(PackError::Invalid(m));
        if self.particles < 2 {
            return bad(format!(
                "particles: must be at least 2, got {}",
                self.particles
            ));
        }
        // Below a nanometre the squared distances of the packing's arithmetic go subnormal.
        if !(self.mean_radius >= 1e-9 && self.mean_radius.is_finite()) {
            return bad(format!(
                "mean-radius: must be at least 1e-9 m, got {}",
                self.mean_radius
            ));
        }
        if !(0.0..1.0).contains(&self.spread) {
            return bad(format!("spread: must be in [0, 1), got {}", self.spread));
        }
        if self.aspect.iter().any(|a| !(*a > 0.0 && a.is_finite())) {
            return bad(format!(
                "aspect: ratios must be positive, got {:?}",
                self.aspect
            ));
        }
        crate::util::check_memory(
            "spheres",
            self.particles as u64,
            crate::util::BYTES_PER_SPHERE,
        )
        .map_err(|e| PackError::Invalid(format!("particles: {e}")))?;
        // The periodic box's shortest side must hold two of the largest spheres' interaction
        // ranges (minimum image); in logs, so that an extreme ratio does not overflow.
        let r_max = 1.0 + self.spread;
        let ln_volume =
            (self.particles as f64 * 4.0 / 3.0 * std::f64::consts::PI / BOX_FRACTION).ln();
        let ln_product: f64 = self.aspect.iter().map(|a| a.ln()).sum();
        let shortest = self
            .aspect
            .iter()
            .map(|a| (a.ln() + (ln_volume - ln_product) / 3.0).exp())
            .fold(f64::INFINITY, f64::min);
        if shortest < 4.0 * r_max {
            return bad(format!(
                "aspect: {:?} makes the box's shortest side {shortest:.3} mean radii for {} \
                 spheres; the periodic packing needs at least {:.1} (a milder aspect or more \
                 particles)",
                self.aspect,
                self.particles,
                4.0 * r_max
            ));
        }
        // The box must fit the coordinates a module file may hold, or the module written
        // could not be read back (and far beyond it the packing's arithmetic overflows).
        let longest = self
            .aspect
            .iter()
            .map(|a| (a.ln() + (ln_volume - ln_product) / 3.0).exp())
            .fold(0.0, f64::max)
            * self.mean_radius;
        let limit = crate::specimen::module::MAX_COORDINATE;
        if longest.is_nan() || longest > limit {
            return bad(format!(
                "mean-radius: {} m makes the box's longest side {longest:.3e} m, beyond the \
                 {limit:e} m a module holds",
                self.mean_radius
            ));
        }
        if !(self.target_fraction > 0.0 && self.target_fraction < 0.66) {
            return bad(format!(
                "fraction: must be in (0, 0.66), got {}",
                self.target_fraction
            ));
        }
        Ok(())
    }
}

struct Box3 {
    size: DVec3,
    inv: DVec3,
}

impl Box3 {
    /// Minimum image of a separation of two wrapped points that moved less than half a box
    /// since (branches instead of `round`, which is a library call on baseline x86-64).
    #[inline]
    fn min_image(&self, d: DVec3) -> DVec3 {
        let half = 0.5 * self.size;
        let fold = |d: f64, l: f64, h: f64| {
            if d > h {
                d - l
            } else if d < -h {
                d + l
            } else {
                d
            }
        };
        DVec3::new(
            fold(d.x, self.size.x, half.x),
            fold(d.y, self.size.y, half.y),
            fold(d.z, self.size.z, half.z),
        )
    }
    #[inline]
    fn wrap(&self, p: DVec3) -> DVec3 {
        let q = p - self.size * (p * self.inv).floor();
        // floor can leave q == size after rounding; fold it back.
        DVec3::select(q.cmpge(self.size), DVec3::ZERO, q)
    }
}

/// Full neighbour lists (both directions) in compressed rows, with a periodic cell list.
struct Neighbours {
    offsets: Vec<u32>,
    list: Vec<u32>,
    built_at: Vec<DVec3>,
    built_scale: f64,
}

fn build_neighbours(x: &mut [DVec3], r: &[f64], scale: f64, skin: f64, bx: &Box3) -> Neighbours {
    let n = x.len();
    x.iter_mut().for_each(|p| *p = bx.wrap(*p));
    let x: &[DVec3] = x;
    let r_max = r.iter().cloned().fold(0.0, f64::max);
    let cut_max = 2.0 * r_max * scale + skin;
    let dims = [0, 1, 2].map(|a| ((bx.size[a] / cut_max).floor() as usize).max(1));
    let use_cells = dims.iter().all(|&d| d >= 3);
    let cell_of = |p: DVec3| -> [usize; 3] {
        [0, 1, 2].map(|a| ((p[a] * bx.inv[a] * dims[a] as f64) as usize).min(dims[a] - 1))
    };
    let ncell = dims[0] * dims[1] * dims[2];
    let mut start = vec![0u32; ncell + 1];
    let mut members = vec![0u32; n];
    let cells: Vec<usize> = x
        .iter()
        .map(|p| {
            let c = cell_of(*p);
            (c[2] * dims[1] + c[1]) * dims[0] + c[0]
        })
        .collect();
    for &c in &cells {
        start[c + 1] += 1;
    }
    for k in 0..ncell {
        start[k + 1] += start[k];
    }
    let mut fill = start.clone();
    for (i, &c) in cells.iter().enumerate() {
        members[fill[c] as usize] = i as u32;
        fill[c] += 1;
    }
    let chunk = 1024;
    let rows: Vec<(Vec<u32>, Vec<u32>)> = (0..n.div_ceil(chunk))
        .into_par_iter()
        .map(|ch| {
            let mut counts = Vec::with_capacity(chunk);
            let mut list = Vec::new();
            let mut near: Vec<u32> = Vec::new();
            for i in ch * chunk..((ch + 1) * chunk).min(n) {
                near.clear();
                let mut test = |j: usize| {
                    if j != i {
                        let cut = scale * (r[i] + r[j]) + skin;
                        if bx.min_image(x[i] - x[j]).length_squared() < cut * cut {
                            near.push(j as u32);
                        }
                    }
                };
                if use_cells {
                    let c = cell_of(x[i]);
                    for dz in [dims[2] - 1, 0, 1] {
                        for dy in [dims[1] - 1, 0, 1] {
                            for dx in [dims[0] - 1, 0, 1] {
                                let cx = (c[0] + dx) % dims[0];
                                let cy = (c[1] + dy) % dims[1];
                                let cz = (c[2] + dz) % dims[2];
                                let cell = (cz * dims[1] + cy) * dims[0] + cx;
                                for &j in &members[start[cell] as usize..start[cell + 1] as usize] {
                                    test(j as usize);
                                }
                            }
                        }
                    }
                } else {
                    (0..n).for_each(&mut test);
                }
                near.sort_unstable();
                counts.push(near.len() as u32);
                list.extend_from_slice(&near);
            }
            (counts, list)
        })
        .collect();
    let mut offsets = Vec::with_capacity(n + 1);
    offsets.push(0u32);
    let mut list = Vec::new();
    for (counts, l) in rows {
        for c in counts {
            offsets.push(offsets.last().unwrap() + c);
        }
        list.extend(l);
    }
    Neighbours {
        offsets,
        list,
        built_at: x.to_vec(),
        built_scale: scale,
    }
}

/// Per-iteration reductions of the fused force pass.
#[derive(Clone, Copy, Default)]
struct PassSums {
    worst_overlap: f64,
    max_disp2: f64,
    power: f64,
    f2: f64,
    v2: f64,
}

const FIRE_CHUNK: usize = 1024;

/// Harmonic overlap forces (unit stiffness) plus the FIRE reductions, in one pass; the chunk
/// partition is fixed, so the sums do not depend on the thread count.
fn overlap_forces(
    x: &[DVec3],
    v: &[DVec3],
    r: &[f64],
    scale: f64,
    nb: &Neighbours,
    bx: &Box3,
    f: &mut [DVec3],
) -> PassSums {
    let partial: Vec<PassSums> = f
        .par_chunks_mut(FIRE_CHUNK)
        .enumerate()
        .map(|(ch, fs)| {
            let mut s = PassSums::default();
            for (k, fi) in fs.iter_mut().enumerate() {
                let i = ch * FIRE_CHUNK + k;
                let xi = x[i];
                let ri = r[i];
                let mut acc = DVec3::ZERO;
                for &j in &nb.list[nb.offsets[i] as usize..nb.offsets[i + 1] as usize] {
                    let j = j as usize;
                    let d = bx.min_image(xi - x[j]);
                    let contact = scale * (ri + r[j]);
                    let d2 = d.length_squared();
                    if d2 < contact * contact {
                        let dist = d2.sqrt();
                        let overlap = contact - dist;
                        s.worst_overlap = s.worst_overlap.max(overlap);
                        acc += d * (overlap / dist.max(1e-12));
                    }
                }
                *fi = acc;
                s.max_disp2 = s
                    .max_disp2
                    .max(bx.min_image(xi - nb.built_at[i]).length_squared());
                s.power += acc.dot(v[i]);
                s.f2 += acc.length_squared();
                s.v2 += v[i].length_squared();
            }
            s
        })
        .collect();
    partial
        .into_iter()
        .fold(PassSums::default(), |a, b| PassSums {
            worst_overlap: a.worst_overlap.max(b.worst_overlap),
            max_disp2: a.max_disp2.max(b.max_disp2),
            power: a.power + b.power,
            f2: a.f2 + b.f2,
            v2: a.v2 + b.v2,
        })
}

/// Solid fraction the box is sized for at full radii: above any target, never reached.
const BOX_FRACTION: f64 = 0.66;
/// Overlap tolerance of the intermediate relaxations, in radii.
const STAGE_OVERLAP: f64 = 0.01;
/// Iterations over which a stage must improve its largest overlap by 1 % to go on.
const STALL_WINDOW: usize = 500;

/// Largest `s' ≤ scale` with `s'(r_i + r_j) − d ≤ tol` for every listed pair.
fn largest_scale(x: &[DVec3], r: &[f64], scale: f64, tol: f64, nb: &Neighbours, bx: &Box3) -> f64 {
    (0..x.len())
        .into_par_iter()
        .with_min_len(1024)
        .map(|i| {
            let mut s = scale;
            for &j in &nb.list[nb.offsets[i] as usize..nb.offsets[i + 1] as usize] {
                let j = j as usize;
                let d = bx.min_image(x[i] - x[j]).length();
                s = s.min((d + tol) / (r[i] + r[j]));
            }
            s
        })
        .reduce(|| scale, f64::min)
}

/// Pack spheres as specified: from the seed's random start, and when that jams below the
/// target fraction from up to [`PACK_ATTEMPTS`] − 1 further starts drawn from the seed.
pub fn pack(spec: &PackSpec) -> Result<Packing, PackError> {
    spec.validate()?;
    let mut iterations = 0;
    let mut last = None;
    for attempt in 0..PACK_ATTEMPTS {
        let seed = if attempt == 0 {
            spec.seed
        } else {
            Rng::new(spec.seed ^ (attempt as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)).next_u64()
        };
        match pack_from(spec, seed) {
            Ok(mut p) => {
                p.iterations += iterations;
                p.attempts = attempt + 1;
                return Ok(p);
            }
            Err(PackError::Stalled {
                fraction,
                overlap,
                iterations: used,
            }) => {
                iterations += used;
                last = Some((fraction, overlap));
            }
            Err(e) => return Err(e),
        }
    }
    let (fraction, overlap) = last.expect("at least one attempt");
    Err(PackError::Stalled {
        fraction,
        overlap,
        iterations,
    })
}

/// FIRE's time step at the start of a stage and its largest, its mixing at a restart, and
/// the steps of rising power after which the step grows.
const FIRE_DT_START: f64 = 0.05;
const FIRE_DT_MAX: f64 = 0.25;
const FIRE_ALPHA_START: f64 = 0.1;
const FIRE_DELAY: usize = 5;

/// The state of FIRE relaxation (Bitzek et al. 2006) within one stage.
struct Fire {
    dt: f64,
    alpha: f64,
    since_negative: usize,
}

impl Fire {
    fn new() -> Self {
        Self {
            dt: FIRE_DT_START,
            alpha: FIRE_ALPHA_START,
            since_negative: 0,
        }
    }

    /// One step: mix the velocities towards the forces while the power is positive (and
    /// grow the step), or stop and restart with a smaller step when it turns negative;
    /// then move.
    fn step(&mut self, x: &mut [DVec3], v: &mut [DVec3], f: &[DVec3], sums: &PassSums) {
        let (power, f_norm, v_norm) = (sums.power, sums.f2.sqrt(), sums.v2.sqrt());
        if power > 0.0 {
            let mix = if f_norm > 0.0 {
                self.alpha * v_norm / f_norm
            } else {
                0.0
            };
            v.par_iter_mut()
                .with_min_len(REDUCTION_CHUNK)
                .zip(f.par_iter())
                .for_each(|(vi, fi)| {
                    *vi = (1.0 - self.alpha) * *vi + mix * *fi;
                });
            self.since_negative += 1;
            if self.since_negative > FIRE_DELAY {
                self.dt = (self.dt * 1.1f64).min(FIRE_DT_MAX);
                self.alpha *= 0.99;
            }
        } else {
            self.since_negative = 0;
            self.dt *= 0.5;
            self.alpha = FIRE_ALPHA_START;
            v.iter_mut().for_each(|vi| *vi = DVec3::ZERO);
        }
        x.par_iter_mut()
            .with_min_len(REDUCTION_CHUNK)
            .zip(v.par_iter_mut())
            .zip(f.par_iter())
            .for_each(|((xi, vi), fi)| {
                *vi += self.dt * *fi;
                *xi += self.dt * *vi;
            });
    }
}

/// The radius growth of the next stage: faster after a quick stage, slower after a long
/// one, capped by the fraction `phi` reached, since near jamming large jumps lock the
/// spheres into overlapping networks.
fn next_growth(growth: f64, phi: f64, stage_iters: usize) -> f64 {
    // Near jamming, large jumps lock the spheres into overlapping networks: cap the
    // radius growth per stage by the fraction reached.
    let cap = if phi < 0.55 {
        0.02
    } else if phi < 0.6 {
        0.005
    } else {
        0.0015
    };
    if stage_iters < 60 {
        growth * 1.5f64
    } else if stage_iters > 300 {
        growth * 0.5f64
    } else {
        growth
    }
    .clamp(2e-4, cap)
}

/// One packing from the random start of `seed`.
fn pack_from(spec: &PackSpec, seed: u64) -> Result<Packing, PackError> {
    let n = spec.particles;
    let mut rng = Rng::new(seed);
    let r: Vec<f64> = (0..n)
        .map(|_| 1.0 + spec.spread * (2.0 * rng.uniform() - 1.0))
        .collect();
    let solid: f64 = r
        .iter()
        .map(|ri| 4.0 / 3.0 * std::f64::consts::PI * ri * ri * ri)
        .sum();
    let [ax, ay, az] = spec.aspect;
    let unit = (solid / BOX_FRACTION / (ax * ay * az)).cbrt();
    let size = DVec3::new(ax, ay, az) * unit;
    let bx = Box3 {
        size,
        inv: size.recip(),
    };
    let mut x: Vec<DVec3> = (0..n)
        .map(|_| DVec3::new(rng.uniform(), rng.uniform(), rng.uniform()) * size)
        .collect();
    let mut v = vec![DVec3::ZERO; n];
    let mut f = vec![DVec3::ZERO; n];

    let skin = 0.3;
    let start_fraction: f64 = 0.25;
    let mut scale = (start_fraction / BOX_FRACTION).cbrt();
    let mut growth = 0.02;
    let r_max = r.iter().cloned().fold(0.0, f64::max);
    let final_tol = spec.max_overlap.min(0.01);
    let mut nb = build_neighbours(&mut x, &r, scale, skin, &bx);
    let mut iterations = 0usize;
    let mut stages = 0usize;
    let mut rebuilds = 0usize;
    let max_iterations = 200_000;
    let shrink = loop {
        // Relax loosely at each stage; the final shrink below removes what is left.
        let tol = STAGE_OVERLAP * scale;
        let mut fire = Fire::new();
        v.iter_mut().for_each(|vi| *vi = DVec3::ZERO);
        let mut stage_iters = 0usize;
        let mut window_start = f64::INFINITY;
        loop {
            let mut sums = overlap_forces(&x, &v, &r, scale, &nb, &bx, &mut f);
            if 2.0 * sums.max_disp2.sqrt() + 2.0 * r_max * (scale - nb.built_scale) > skin {
                nb = build_neighbours(&mut x, &r, scale, skin, &bx);
                rebuilds += 1;
                sums = overlap_forces(&x, &v, &r, scale, &nb, &bx, &mut f);
            }
            let worst = sums.worst_overlap;
            if worst < tol {
                break;
            }
            // A jammed stage stops improving: leave it to the final shrink.
            if stage_iters % STALL_WINDOW == 0 {
                if worst > 0.99 * window_start {
                    break;
                }
                window_start = worst;
            }
            iterations += 1;
            stage_iters += 1;
            if iterations > max_iterations {
                return Err(PackError::Stalled {
                    fraction: BOX_FRACTION * scale.powi(3),
                    overlap: worst,
                    iterations,
                });
            }
            fire.step(&mut x, &mut v, &f, &sums);
        }
        stages += 1;
        // Shrinking all radii by a common factor removes overlaps without moving anything:
        // the largest scale at which every overlap is within the final tolerance.
        let shrink = largest_scale(&x, &r, scale, final_tol, &nb, &bx);
        let fraction = BOX_FRACTION * shrink.powi(3);
        tracing::debug!(
            stage = stages,
            box_fraction = BOX_FRACTION * scale.powi(3),
            fraction,
            iterations = stage_iters,
            growth,
            rebuilds,
            neighbours_per_sphere = nb.list.len() as f64 / n as f64,
            "packing stage"
        );
        if fraction >= spec.target_fraction {
            break shrink;
        }
        if scale >= 1.0 {
            return Err(PackError::Stalled {
                fraction,
                overlap: final_tol,
                iterations,
            });
        }
        growth = next_growth(growth, BOX_FRACTION * scale.powi(3), stage_iters);
        scale = (scale * (1.0 + growth)).min(1.0);
    };
    // Final radii are r_i·shrink in box units; rescale the box so radii are as drawn.
    let worst = overlap_forces(&x, &v, &r, shrink, &nb, &bx, &mut f).worst_overlap / shrink;
    let unit_len = spec.mean_radius / shrink;
    let size_m = size * unit_len;
    let wrapped: Vec<DVec3> = x.iter().map(|p| bx.wrap(*p)).collect();
    let order = morton_order(&wrapped, 2.0);
    Ok(Packing {
        positions: order.iter().map(|&i| wrapped[i] * unit_len).collect(),
        radii: order.iter().map(|&i| r[i] * spec.mean_radius).collect(),
        box_size: size_m,
        iterations,
        stages,
        max_overlap_ratio: worst,
        attempts: 1,
    })
}
