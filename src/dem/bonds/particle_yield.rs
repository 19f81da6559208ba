//! The particle yield rule: many-body plasticity on the bond network, after the ordinary
//! state-based peridynamic plasticity of Mitchell (2011, "A nonlocal, ordinary, state-based
//! plasticity model for peridynamics", Sandia report SAND2011-3166).
//!
//! Each particle `i` holds its own half `p_ib` of every bond's plastic extension, m. From
//! the bonds' extensions `e_b = d_b − L0_b` it takes its elastic dilatation
//! `θ_i = (3/m_i) Σ_b L0_b (e_b − p_ib)`, `m_i = Σ_b L0_b²` (the volumetric term's), and the
//! deviatoric elastic extensions `ε_b = e_b − p_ib − θ_i L0_b/3`. Its elastic strain `E_i` is
//! the least-squares fit of `L0_b n_b·E·n_b` to the elastic extensions `e_b − p_ib` (a 6 × 6
//! system whose matrix `Σ_b L0_b² v_b v_bᵀ`, `v_b` the six products of `n_b`'s components,
//! is the particle's fourth-order fabric, inverted on the reference configuration, and again
//! over the bonds left each time one of its bonds breaks), and
//! `γ_i = √(3/2 D:D)` of its deviator `D` is the von Mises equivalent elastic strain: in
//! uniaxial tension `(1 + ν)` times the axial elastic strain. So every particle of a body
//! under a uniform strain reads the same `γ`, whatever its neighbourhood. Mitchell's law
//! takes `Σ_b ε_b² = (2/15) m_i D:D` instead, exact only for an isotropic neighbourhood: a
//! particle of a face-centred cubic lattice pulled along a cube axis reads 37.5 % low, and
//! one of a random packing, with 6 to 12 bonds, by as much either way. A particle whose
//! fabric is singular (fewer than six independent bond directions, at edges and corners)
//! falls back to that estimate. The particle yields
//! where `γ_i` exceeds its yield strain `e_y(α_i)` (the hardening law of
//! [`BondPlasticity`], with `α_i` the accumulated plastic `γ`); the return is radial: every
//! `ε_b` is scaled by `r = e_y(α_i + Δα)/γ_i`, the rest going into `p_ib`. The plastic
//! extensions so added sum to nothing under the dilatation's weights (`Σ_b L0_b Δp_ib =
//! (1 − r) Σ_b L0_b ε_b = 0`), and a pure dilatation (all `ε_b = 0`) never yields. The linear
//! dilatation is not the volume change at finite strain (+0.22 for an isochoric stretch of
//! 1.5), so a particle that has yielded also sets its halves' linear dilatation to the
//! second-order excess of the one over the other, from the deformation gradient it fits
//! over its bonds (see [`dilatation_excess`]): its flow keeps its volume at any strain. The
//! same gradient's deviatoric log strain, less the yield strain, is its net plastic strain,
//! on which its bonds break.
//!
//! A particle that has not yielded skips the fit while a bound shows that it cannot yield:
//! `γ` is a linear map's norm of its bonds' elastic extensions, so it moves from its last
//! full test's value by at most the map's Frobenius norm (made with the fabric, see
//! [`gamma_lipschitz`]) times the distance its extensions have moved since. That costs a
//! walk with one distance a bond, as the volumetric term's pass, and gives the same bits.
//!
//! A bond's normal spring then acts on `d − L0 − (p_ib + p_jb)/2`: each member contributes the
//! half of the force its own state gives, as a peridynamic bond force is the sum of its two
//! members' force states. The shear spring, deviatoric too, is returned with the mean of its
//! members' ratios `r`. The bond kernel sees the mean plastic extension as its plastic
//! stretch and never yields on its own.

use super::{Bonds, Particles};
use crate::dem::params::{BondPlasticity, YieldStress};
use rayon::prelude::*;

/// Particles per task (fixed, so that nothing depends on the thread count).
const CHUNK: usize = 512;

/// The bonds of the particles whose halves moved are updated one particle at a time where
/// fewer than one particle in this many moved, and all bonds in parallel otherwise.
const SPARSE_UPDATE: usize = 16;

/// State of the particle yield rule: each particle's halves of its bonds' plastic
/// extensions, stored particle by particle, and its hardening state.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ParticleYieldState {
    /// `offsets[i]..offsets[i + 1]`: the slots of particle `i`.
    offsets: Vec<u32>,
    /// Bond of each slot.
    slot_bond: Vec<u32>,
    /// The bond's other member, per slot.
    slot_other: Vec<u32>,
    /// The bond's rest length per slot, m (a copy, read in slot order).
    slot_rest_length: Vec<f64>,
    /// The bond's unit direction per slot when the slots were laid out (the reference
    /// configuration of the fabric and of the fitted stretch tensor).
    slot_direction: Vec<glam::DVec3>,
    /// The particle's half `p_ib` of the bond's plastic extension, m, per slot.
    pub half: Vec<f64>,
    /// Slots of each bond's first and second member.
    bond_slots: Vec<[u32; 2]>,
    /// Accumulated plastic equivalent strain α (in `γ`) per particle.
    pub accumulated: Vec<f64>,
    /// Current yield strain `e_y(α)` per particle.
    pub yield_strain: Vec<f64>,
    /// Net equivalent plastic strain per particle (in `γ`), the failure criterion's measure.
    pub net_plastic: Vec<f64>,
    /// Return ratio `r` of the last step per particle (1: elastic).
    ratio: Vec<f64>,
    /// Whether the particle's halves changed in the last step (a return or a shift of the
    /// plastic dilatation).
    moved: Vec<bool>,
    /// Inverse fabric per particle (the upper triangle of the 6 × 6 inverse, row by row),
    /// None where it is singular.
    inverse_fabric: Vec<Option<[f64; 21]>>,
    /// Intact bonds each particle's inverse fabric was made over (it is made anew when one
    /// of them breaks).
    fabric_intact: Vec<u32>,
    /// Intact bonds of the whole body when the fabrics were last checked against them: while
    /// no bond breaks, no particle's count can change and the check is skipped.
    intact_seen: usize,
    /// The elastic extension `e_b − p_ib` of each slot at its particle's last full yield
    /// test, m (0 for a broken bond), for the test's bound ([`gamma_lipschitz`]).
    slot_tested_extension: Vec<f64>,
    /// `γ` at each particle's last full yield test (+∞ where there has been none since its
    /// fabric was made).
    tested_gamma: Vec<f64>,
    /// Per particle, a Lipschitz constant `L` of `γ` in its slots' elastic extensions, 1/m
    /// ([`gamma_lipschitz`]).
    lipschitz: Vec<f64>,
    /// Per particle, its reference shape tensor over its intact bonds, m²
    /// ([`reference_shape`]).
    shape: Vec<glam::DMat3>,
}

/// The six products `(n_x², n_y², n_z², 2 n_x n_y, 2 n_y n_z, 2 n_z n_x)` of a unit vector,
/// so that `n·E·n = v · (E_xx, E_yy, E_zz, E_xy, E_yz, E_zx)`.
#[inline]
fn products(n: glam::DVec3) -> [f64; 6] {
    [
        n.x * n.x,
        n.y * n.y,
        n.z * n.z,
        2.0 * n.x * n.y,
        2.0 * n.y * n.z,
        2.0 * n.z * n.x,
    ]
}

/// Index of entry (r, c), r ≤ c, of a row-by-row upper triangle of a 6 × 6 matrix.
#[inline]
fn upper(r: usize, c: usize) -> usize {
    r * 6 - r * (r + 1) / 2 + c
}

/// The inverse of a particle's fabric `Σ_b L0_b² v_b v_bᵀ` over the intact bonds of its
/// slots, on their reference directions, and the number of those bonds (the inverse is None
/// where the fabric is singular, or so ill-conditioned that the fit would amplify noise a
/// thousandfold).
fn inverse_fabric(bonds: &Bonds, slots: Slots<'_>) -> (u32, Option<[f64; 21]>) {
    let mut m = nalgebra::Matrix6::<f64>::zeros();
    let mut intact = 0;
    for (s, &b) in slots.bond.iter().enumerate() {
        if !bonds.is_intact(b as usize) {
            continue;
        }
        intact += 1;
        let v = products(slots.direction[s]);
        let w = slots.rest_length[s] * slots.rest_length[s];
        for r in 0..6 {
            for c in 0..6 {
                m[(r, c)] += w * v[r] * v[c];
            }
        }
    }
    let eigen = m.symmetric_eigenvalues();
    let (lo, hi) = (eigen.min(), eigen.max());
    if !(hi > 0.0 && lo > 1e-3 * hi) {
        return (intact, None);
    }
    let Some(inv) = m.try_inverse() else {
        return (intact, None);
    };
    let mut out = [0.0; 21];
    for r in 0..6 {
        for c in r..6 {
            out[upper(r, c)] = inv[(r, c)];
        }
    }
    (intact, Some(out))
}

/// What a particle keeps of its intact bonds between breaks: made when the slots are laid
/// out and again when one of its bonds breaks.
struct Neighbourhood {
    /// Its intact bonds.
    intact: u32,
    /// Its inverse fabric ([`inverse_fabric`]).
    fabric: Option<[f64; 21]>,
    /// Its Lipschitz constant of `γ` ([`gamma_lipschitz`]), 1/m.
    lipschitz: f64,
    /// Its reference shape tensor ([`reference_shape`]), m².
    shape: glam::DMat3,
}

impl Neighbourhood {
    /// Made over the intact bonds of `slots`.
    fn of(bonds: &Bonds, slots: Slots<'_>) -> Self {
        let (intact, fabric) = inverse_fabric(bonds, slots);
        Self {
            intact,
            lipschitz: gamma_lipschitz(bonds, slots, fabric.as_ref()),
            shape: reference_shape(bonds, slots),
            fabric,
        }
    }
}

impl ParticleYieldState {
    /// Lay the slots out for the current bonds (carrying over the halves of bonds that had
    /// them) and give new particles a virgin state under `law`.
    fn fit(&mut self, bonds: &Bonds, particles: &Particles, law: &BondPlasticity) {
        let n = particles.len();
        if self.bond_slots.len() == bonds.pairs.len() && self.accumulated.len() == n {
            return;
        }
        let old: Vec<[f64; 2]> = self
            .bond_slots
            .iter()
            .map(|s| s.map(|k| self.half[k as usize]))
            .collect();
        let mut offsets = Vec::with_capacity(n + 1);
        let mut slot_bond = Vec::new();
        let (mut slot_other, mut slot_rest_length) = (Vec::new(), Vec::new());
        let mut slot_direction = Vec::new();
        let pos = &particles.position;
        let mut bond_slots = vec![[0u32; 2]; bonds.pairs.len()];
        offsets.push(0u32);
        for i in 0..n {
            for b in bonds.of_particle(i) {
                let side = (bonds.pairs[b][1] as usize == i) as usize;
                bond_slots[b][side] = slot_bond.len() as u32;
                slot_bond.push(b as u32);
                slot_other.push(bonds.pairs[b][1 - side]);
                slot_rest_length.push(bonds.rest_length[b]);
                let other = bonds.pairs[b][1 - side] as usize;
                slot_direction.push((pos[i] - pos[other]).normalize_or_zero());
            }
            offsets.push(slot_bond.len() as u32);
        }
        let mut half = vec![0.0; slot_bond.len()];
        for (b, h) in old.iter().enumerate() {
            for side in 0..2 {
                half[bond_slots[b][side] as usize] = h[side];
            }
        }
        self.offsets = offsets;
        self.slot_bond = slot_bond;
        self.slot_other = slot_other;
        self.slot_rest_length = slot_rest_length;
        self.slot_direction = slot_direction;
        self.half = half;
        self.bond_slots = bond_slots;
        self.slot_tested_extension = vec![0.0; self.slot_bond.len()];
        self.tested_gamma = vec![f64::INFINITY; n];
        self.accumulated.resize(n, 0.0);
        self.yield_strain.resize(n, law.yield_strain);
        self.net_plastic.resize(n, 0.0);
        self.ratio.resize(n, 1.0);
        self.moved.resize(n, false);
        let made: Vec<Neighbourhood> = (0..n)
            .into_par_iter()
            .with_min_len(CHUNK)
            .map(|i| Neighbourhood::of(bonds, self.slots(i)))
            .collect();
        self.fabric_intact = made.iter().map(|m| m.intact).collect();
        self.inverse_fabric = made.iter().map(|m| m.fabric).collect();
        self.lipschitz = made.iter().map(|m| m.lipschitz).collect();
        self.shape = made.iter().map(|m| m.shape).collect();
        self.intact_seen = bonds.intact_count();
    }

    /// Particle `i`'s slots.
    fn slots(&self, i: usize) -> Slots<'_> {
        let (a, b) = (self.offsets[i] as usize, self.offsets[i + 1] as usize);
        Slots {
            bond: &self.slot_bond[a..b],
            other: &self.slot_other[a..b],
            rest_length: &self.slot_rest_length[a..b],
            direction: &self.slot_direction[a..b],
        }
    }

    /// Particle `i`'s half of bond `b`'s plastic extension, m (0 before the first step or
    /// when `i` is not a member).
    pub fn half_of(&self, b: usize, i: usize) -> f64 {
        let (Some(slots), Some(range)) = (self.bond_slots.get(b), self.offsets.get(i..i + 2))
        else {
            return 0.0;
        };
        slots
            .iter()
            .find(|&&s| (range[0]..range[1]).contains(&s))
            .map_or(0.0, |&s| self.half[s as usize])
    }

    /// Number of particles that have yielded.
    pub fn yielded_count(&self) -> usize {
        self.accumulated.iter().filter(|&&a| a > 0.0).count()
    }
}

/// A particle's slots: bond, other member, rest length and reference direction of each.
#[derive(Clone, Copy)]
struct Slots<'a> {
    bond: &'a [u32],
    other: &'a [u32],
    rest_length: &'a [f64],
    direction: &'a [glam::DVec3],
}

/// The six components `inv · rhs` of a tensor fitted by a particle's inverse fabric.
fn solve(inv: &[f64; 21], rhs: &[f64; 6]) -> [f64; 6] {
    let mut e = [0.0; 6];
    for (r, er) in e.iter_mut().enumerate() {
        for (c, rc) in rhs.iter().enumerate() {
            *er += inv[upper(r.min(c), r.max(c))] * rc;
        }
    }
    e
}

/// `√(3/2 D:D)` of the deviator `D` of the strain `inv · rhs` fitted by a particle's inverse
/// fabric `inv` to the right-hand side `rhs = Σ_b L0_b x_b v_b` of extensions `x_b`.
fn fitted_equivalent(inv: &[f64; 21], rhs: &[f64; 6]) -> f64 {
    let e = solve(inv, rhs);
    let mean = (e[0] + e[1] + e[2]) / 3.0;
    let (dx, dy, dz) = (e[0] - mean, e[1] - mean, e[2] - mean);
    let dd = dx * dx + dy * dy + dz * dz + 2.0 * (e[3] * e[3] + e[4] * e[4] + e[5] * e[5]);
    (1.5 * dd).sqrt()
}

/// Mitchell's isotropic estimate of `√(3/2 D:D)` from the squared norm `Σ_b x_b²` of
/// deviatoric extensions and the weight `m = Σ_b L0²`: exact only for an isotropic
/// neighbourhood, for particles without a fit.
fn isotropic_equivalent(norm2: f64, weight: f64) -> f64 {
    1.5 * (5.0 * norm2 / weight).sqrt()
}

/// A Lipschitz constant `L` of a particle's `γ` in the elastic extensions `e` of its intact
/// bonds: `|γ(e) − γ(e')| ≤ L |e − e'|`, 1/m. `γ` is the norm of a linear map of `e` (the
/// fit [`fitted_equivalent`], or the deviatoric projection of [`isotropic_equivalent`]), so
/// the map's Frobenius norm bounds it: over the columns `inv · L0_b v_b` of the fit, or
/// `1.5 √(5/m)` for the projection (whose own norm is 1). Lets a particle that has not
/// yielded skip the fit while its extensions have moved too little since its last test to
/// reach the yield strain.
fn gamma_lipschitz(bonds: &Bonds, slots: Slots<'_>, fabric: Option<&[f64; 21]>) -> f64 {
    let (mut columns, mut weight) = (0.0, 0.0);
    for (s, &b) in slots.bond.iter().enumerate() {
        if !bonds.is_intact(b as usize) {
            continue;
        }
        let l0 = slots.rest_length[s];
        weight += l0 * l0;
        if let Some(inv) = fabric {
            let column = fitted_equivalent(inv, &products(slots.direction[s]).map(|v| l0 * v));
            columns += column * column;
        }
    }
    match fabric {
        Some(_) => columns.sqrt(),
        None if weight > 0.0 => 1.5 * (5.0 / weight).sqrt(),
        None => 0.0,
    }
}

/// A particle's net equivalent plastic strain: `√(3/2 D:D)` of the deviator of the plastic
/// strain its halves `half` make (fitted like the elastic one; Mitchell's isotropic estimate
/// without a fit). Unlike α it does not grow when a particle flows back and forth.
fn net_plastic(bonds: &Bonds, slots: Slots<'_>, half: &[f64], fabric: Option<&[f64; 21]>) -> f64 {
    let (mut rhs, mut norm2, mut weight) = ([0.0; 6], 0.0, 0.0);
    for (k, &h) in half.iter().enumerate() {
        if !bonds.is_intact(slots.bond[k] as usize) {
            continue;
        }
        let l0 = slots.rest_length[k];
        if fabric.is_some() {
            let v = products(slots.direction[k]);
            for (r, vr) in rhs.iter_mut().zip(v) {
                *r += l0 * h * vr;
            }
        }
        norm2 += h * h;
        weight += l0 * l0;
    }
    match fabric {
        Some(inv) => fitted_equivalent(inv, &rhs),
        None if weight > 0.0 => isotropic_equivalent(norm2, weight),
        None => 0.0,
    }
}

/// A particle's deformation gradient `F = (Σ_b y_b ⊗ x_b) K⁻¹` fitted to its intact bonds'
/// current vectors `y_b` over their reference vectors `x_b = L0_b n0_b`, `K = Σ_b x_b ⊗ x_b`
/// (the correspondence fit of peridynamics), with the sums `Σ_b e_b²` and `Σ_b L0_b²` of
/// the same bonds. The 3 × 3 shape tensor `K` is far better conditioned than the strain
/// fit's 6 × 6 fabric: a particle with six bonds fits its strain exactly, noise and all.
struct Fitted {
    /// The deformation gradient.
    gradient: glam::DMat3,
    /// `Σ_b e_b²`, m².
    squares: f64,
    /// `Σ_b L0_b²`, m².
    weight: f64,
}

/// The sums a [`Fitted`] is made of, bond by bond.
struct GradientSums {
    /// `Σ_b y_b ⊗ x_b`, m².
    n: glam::DMat3,
    /// `Σ_b x_b ⊗ x_b`, m².
    k: glam::DMat3,
    /// `Σ_b e_b²`, m².
    squares: f64,
    /// `Σ_b L0_b²`, m².
    weight: f64,
    /// Bonds summed.
    count: usize,
}

/// Fewest bonds a deformation gradient is fitted over. Three bonds determine `F` exactly:
/// it then follows the particle's own motion against its three neighbours, not the
/// deformation around it (a surface sphere of the 1045 bar held by three bonds read a net
/// plastic strain of 0.54 at α = 0.30, vibrated at 4 m/s and was thrown off at 11 m/s when
/// its bonds broke on that reading). The fourth bond is the first redundant one.
const MIN_FITTED_BONDS: usize = 4;

/// The outer product `a ⊗ b` (columns `a b_x`, `a b_y`, `a b_z`): every sum of the
/// deformation gradient's fit takes it in this one form, so the sums kept apart (the shape
/// tensor per particle, the walks) add the same bits.
#[inline(always)]
fn outer(a: glam::DVec3, b: glam::DVec3) -> glam::DMat3 {
    glam::DMat3::from_cols(a * b.x, a * b.y, a * b.z)
}

impl GradientSums {
    /// No bonds yet (not `Default`: glam's default matrix is the identity).
    fn empty() -> Self {
        Self {
            n: glam::DMat3::ZERO,
            k: glam::DMat3::ZERO,
            squares: 0.0,
            weight: 0.0,
            count: 0,
        }
    }

    /// Add a bond of rest length `l0`, reference direction `n0` and current vector `y`
    /// (from the other member to this one).
    #[inline]
    fn add(&mut self, l0: f64, n0: glam::DVec3, y: glam::DVec3, length: f64) {
        let x = l0 * n0;
        self.n += outer(y, x);
        self.k += outer(x, x);
        let e = length - l0;
        self.squares += e * e;
        self.weight += l0 * l0;
        self.count += 1;
    }

    /// The fit (None over fewer than [`MIN_FITTED_BONDS`] bonds, or where the bonds lie
    /// near a plane or a line: det K below 1e-3 of the cube of its mean eigenvalue, which is
    /// 1 for an isotropic neighbourhood).
    fn finish(self) -> Option<Fitted> {
        let k = self.k;
        let mean = (k.x_axis.x + k.y_axis.y + k.z_axis.z) / 3.0;
        if !(self.count >= MIN_FITTED_BONDS
            && self.weight > 0.0
            && k.determinant() > 1e-3 * mean * mean * mean)
        {
            return None;
        }
        Some(Fitted {
            gradient: self.n * k.inverse(),
            squares: self.squares,
            weight: self.weight,
        })
    }
}

/// [`Fitted`] over the intact bonds of `me`.
fn fitted_deformation(
    bonds: &Bonds,
    particles: &Particles,
    me: usize,
    slots: Slots<'_>,
) -> Option<Fitted> {
    let pos = &particles.position;
    let mut sums = GradientSums::empty();
    for (s, &b) in slots.bond.iter().enumerate() {
        if bonds.is_intact(b as usize) {
            let y = pos[me] - pos[slots.other[s] as usize];
            sums.add(slots.rest_length[s], slots.direction[s], y, y.length());
        }
    }
    sums.finish()
}

/// The second-order excess `κ` of a particle's linear dilatation `(3/m) Σ_b L0_b e_b` over
/// the logarithm of its volume ratio: `κ = tr E − ln J − (3/2m) Σ_b e_b²`, with `F` the
/// fitted deformation gradient ([`Fitted`]), `E = (FᵀF − I)/2` and `J = det F`. Where the
/// particle's second-order fabric is isotropic and its neighbourhood deforms affinely,
/// `(3/m) Σ L0 e − κ = ln J` exactly: an isochoric stretch of 1.5 gives `κ` = 0.22, the
/// linear dilatation the flow would otherwise keep as a volume loss. `κ` is of second order
/// in the strain, so it leaves small-strain elasticity alone. None for a fit that turned a
/// particle inside out.
fn dilatation_excess(fitted: &Fitted) -> Option<f64> {
    let f = fitted.gradient;
    let det = f.determinant();
    if !(det > 0.0 && det.is_finite()) {
        return None;
    }
    let trace_c = f.x_axis.length_squared() + f.y_axis.length_squared() + f.z_axis.length_squared();
    Some(0.5 * (trace_c - 3.0) - det.ln() - 1.5 * fitted.squares / fitted.weight)
}

/// Eigenvalues of a symmetric 3 × 3 matrix, in closed form (the trigonometric solution of
/// its characteristic cubic).
fn symmetric_eigenvalues(a: glam::DMat3) -> [f64; 3] {
    let (xx, yy, zz) = (a.x_axis.x, a.y_axis.y, a.z_axis.z);
    let (xy, yz, zx) = (a.y_axis.x, a.z_axis.y, a.x_axis.z);
    let off = xy * xy + yz * yz + zx * zx;
    let q = (xx + yy + zz) / 3.0;
    let p2 = (xx - q).powi(2) + (yy - q).powi(2) + (zz - q).powi(2) + 2.0 * off;
    if p2 <= 1e-30 * q * q {
        return [q; 3];
    }
    let p = (p2 / 6.0).sqrt();
    let b = (a - glam::DMat3::from_diagonal(glam::DVec3::splat(q))) * (1.0 / p);
    let phi = (0.5 * b.determinant()).clamp(-1.0, 1.0).acos() / 3.0;
    let first = q + 2.0 * p * phi.cos();
    let third = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
    [first, 3.0 * q - first - third, third]
}

/// `√(3/2 D:D)` of the deviator `D` of the logarithmic strain `½ ln(FᵀF)` of a fitted
/// deformation gradient: the particle's equivalent strain at any stretch (elastic part
/// included, a few ε_y), which returns to zero when a particle flows back.
fn equivalent_log_strain(fitted: &Fitted) -> f64 {
    let f = fitted.gradient;
    let logs = symmetric_eigenvalues(f.transpose() * f).map(|l| 0.5 * l.max(1e-300).ln());
    let mean = (logs[0] + logs[1] + logs[2]) / 3.0;
    (1.5 * logs.iter().map(|l| (l - mean) * (l - mean)).sum::<f64>()).sqrt()
}

/// Set the linear dilatation of a plastic particle's halves to its excess `κ`
/// ([`dilatation_excess`]) by adding the same `c L0_b` to each over its intact bonds: the
/// elastic dilatation the springs and the volumetric term see is then the volume change
/// itself, and isochoric flow keeps the volume at any strain. Deviatoric extensions are
/// unchanged. Returns the elastic dilatation after the shift and whether the halves changed.
fn shift_plastic_dilatation(
    bonds: &Bonds,
    slots: Slots<'_>,
    half: &mut [f64],
    kappa: f64,
    theta: f64,
    weight: f64,
) -> (f64, bool) {
    let intact = |k: usize| bonds.is_intact(slots.bond[k] as usize);
    let plastic: f64 = (0..half.len())
        .filter(|&k| intact(k))
        .map(|k| half[k] * slots.rest_length[k])
        .sum::<f64>()
        * 3.0
        / weight;
    let c = (kappa - plastic) / 3.0;
    if c == 0.0 {
        return (theta, false);
    }
    for k in (0..half.len()).filter(|&k| intact(k)) {
        half[k] += c * slots.rest_length[k];
    }
    (theta - 3.0 * c, true)
}

/// What one particle's yield test and return gave.
struct Outcome {
    /// The plastic increment Δα.
    delta: f64,
    /// The return ratio `r` (1: elastic).
    ratio: f64,
    /// The elastic dilatation after the step.
    theta: f64,
    /// `Σ L0²` over its intact bonds, m² (0 without).
    weight: f64,
    /// Whether its halves changed.
    moved: bool,
    /// Its equivalent logarithmic strain ([`equivalent_log_strain`]), where it yielded, the
    /// failure measure is wanted, and its deformation could be fitted.
    strain: Option<f64>,
    /// The factor `s` on its yield strain (1 but on the true stress, [`YieldStress::True`]).
    scale: f64,
}

/// What [`virgin_walk`] sums over a particle's intact bonds.
struct VirginWalk {
    /// `Σ_b L0_b e_b`, m².
    extension: f64,
    /// `Σ_b L0_b²`, m².
    weight: f64,
    /// Whether a bond of the particle is broken.
    damaged: bool,
}

/// The walk over the bonds of a particle `here` that has not yielded: each slot's elastic
/// extension `e_b = d_b − L0_b − p_ib` into `elastic` (0 for a broken bond), and the sums
/// of [`VirginWalk`]. A function of its own, so that its sums stay in registers.
#[inline(never)]
fn virgin_walk(
    bonds: &Bonds,
    pos: &[glam::DVec3],
    here: glam::DVec3,
    slots: Slots<'_>,
    half: &[f64],
    elastic: &mut Vec<f64>,
) -> VirginWalk {
    elastic.clear();
    elastic.resize(half.len(), 0.0);
    let (mut extension, mut weight, mut damaged) = (0.0, 0.0, false);
    let columns = slots
        .bond
        .iter()
        .zip(slots.other)
        .zip(slots.rest_length)
        .zip(half)
        .zip(elastic.iter_mut());
    for ((((&b, &other), &l0), &h), out) in columns {
        if !bonds.is_intact(b as usize) {
            damaged = true;
            continue;
        }
        let e = (here - pos[other as usize]).length() - l0 - h;
        *out = e;
        extension += l0 * e;
        weight += l0 * l0;
    }
    VirginWalk {
        extension,
        weight,
        damaged,
    }
}

/// What [`plastic_walk`] sums over the intact bonds of a particle that has yielded.
struct PlasticWalk {
    /// `Σ_b L0_b e_b`, m².
    extension: f64,
    /// `Σ_b L0_b²`, m².
    weight: f64,
    /// The strain fit's right-hand side `Σ_b L0_b e_b v_b`, m² (zero without a fabric).
    rhs: [f64; 6],
    /// `Σ_b y_b ⊗ x_b` of the deformation gradient's fit ([`GradientSums`]), m².
    current: glam::DMat3,
    /// `Σ_b (d_b − L0_b)²`, m².
    squares: f64,
    /// Intact bonds.
    count: usize,
    /// Whether a bond of the particle is broken.
    damaged: bool,
}

/// The walk over the bonds of a particle `here` that has yielded: each slot's elastic
/// extension `e_b = d_b − L0_b − p_ib` into `elastic` (0 for a broken bond), the strain
/// fit's right-hand side (where the particle has a fabric, `fitting`) on the reference
/// directions, and the current half of its deformation gradient's sums, in one pass with
/// one distance a bond (the reference half, `Σ x_b ⊗ x_b`, is kept per particle:
/// [`reference_shape`]). The same operations in the same order as [`GradientSums::add`].
#[inline(never)]
fn plastic_walk(
    bonds: &Bonds,
    pos: &[glam::DVec3],
    here: glam::DVec3,
    slots: Slots<'_>,
    half: &[f64],
    fitting: bool,
    elastic: &mut Vec<f64>,
) -> PlasticWalk {
    elastic.clear();
    elastic.resize(half.len(), 0.0);
    let mut walk = PlasticWalk {
        extension: 0.0,
        weight: 0.0,
        rhs: [0.0; 6],
        current: glam::DMat3::ZERO,
        squares: 0.0,
        count: 0,
        damaged: false,
    };
    let columns = slots
        .bond
        .iter()
        .zip(slots.other)
        .zip(slots.rest_length.iter().zip(slots.direction))
        .zip(half)
        .zip(elastic.iter_mut());
    for ((((&b, &other), (&l0, &n0)), &h), out) in columns {
        if !bonds.is_intact(b as usize) {
            walk.damaged = true;
            continue;
        }
        let y = here - pos[other as usize];
        let d = y.length();
        let x = l0 * n0;
        walk.current += outer(y, x);
        let stretch = d - l0;
        walk.squares += stretch * stretch;
        walk.count += 1;
        let e = d - l0 - h;
        if fitting {
            // The reference direction, as the fabric's: the fit of `L0_b` is then exactly
            // the identity and the radial return scales the fitted deviator by `r` exactly.
            // The current direction against the reference fabric made the fit of the
            // dilatation's share `θ L0/3` carry a spurious deviator (the direction change
            // amplified by the fabric's condition, up to 1e3), and a particle with six
            // bonds then could not return to its surface.
            for (r, vr) in walk.rhs.iter_mut().zip(products(n0)) {
                *r += l0 * e * vr;
            }
        }
        *out = e;
        walk.extension += l0 * e;
        walk.weight += l0 * l0;
    }
    walk
}

/// A particle's reference shape tensor `K = Σ_b x_b ⊗ x_b`, `x_b = L0_b n0_b`, over the
/// intact bonds of its slots ([`GradientSums`]'s, summed in the same order), m².
fn reference_shape(bonds: &Bonds, slots: Slots<'_>) -> glam::DMat3 {
    let mut k = glam::DMat3::ZERO;
    for (s, &b) in slots.bond.iter().enumerate() {
        if bonds.is_intact(b as usize) {
            let x = slots.rest_length[s] * slots.direction[s];
            k += outer(x, x);
        }
    }
    k
}

/// The yield test of a particle `here` that has not yielded, by a bound: its `γ` is at most
/// the last full test's plus its Lipschitz constant times how far its extensions have moved
/// since ([`gamma_lipschitz`]). Where that stays below the yield strain `yield_now`, the
/// fit could not yield, and the test gives nothing but `θ` and `Σ L0²`: the elastic
/// [`Outcome`], the same bits as the full test's (the same sums in the same order). None
/// where the bound reaches the yield strain, for the full test. `ALL_INTACT`: every bond of
/// the particle is intact, so the walk reads no bond states.
#[inline(never)]
#[allow(clippy::too_many_arguments)]
fn bounded_elastic_test<const ALL_INTACT: bool>(
    bonds: &Bonds,
    pos: &[glam::DVec3],
    here: glam::DVec3,
    slots: Slots<'_>,
    half: &[f64],
    tested: &[f64],
    tested_gamma: f64,
    lipschitz: f64,
    yield_now: f64,
) -> Option<Outcome> {
    let (mut extension, mut weight, mut moved) = (0.0, 0.0, 0.0);
    let columns = slots
        .bond
        .iter()
        .zip(slots.other)
        .zip(slots.rest_length)
        .zip(half.iter().zip(tested));
    for (((&b, &other), &l0), (&h, &t)) in columns {
        if !ALL_INTACT && !bonds.is_intact(b as usize) {
            continue;
        }
        let e = (here - pos[other as usize]).length() - l0 - h;
        let change = e - t;
        moved += change * change;
        extension += l0 * e;
        weight += l0 * l0;
    }
    // The margin covers the round-off of the fit, far below it.
    (weight > 0.0 && tested_gamma + lipschitz * moved.sqrt() <= (1.0 - 1e-9) * yield_now)
        .then(|| Outcome::elastic(3.0 * extension / weight, weight))
}

impl Outcome {
    /// A test that did not yield: elastic dilatation `theta`, `Σ L0²` `weight`.
    fn elastic(theta: f64, weight: f64) -> Self {
        Self {
            delta: 0.0,
            ratio: 1.0,
            theta,
            weight,
            moved: false,
            strain: None,
            scale: 1.0,
        }
    }
}

/// Where a particle that has not yielded keeps its full yield test, for the bound of its
/// next ([`bounded_elastic_test`]).
struct Tested<'a> {
    /// Its slots' elastic extensions at that test, m.
    extension: &'a mut [f64],
    /// Its `γ` at that test.
    gamma: &'a mut f64,
}

/// The factor `s = exp(−ε̄)` of [`YieldStress::True`] on the yield strain of a particle of
/// equivalent log strain `strain` ([`equivalent_log_strain`]; `ε̄ = strain/1.5`, `ln λ` in
/// an isochoric pull).
fn true_stress_scale(strain: f64) -> f64 {
    (-strain / 1.5).exp()
}

/// One particle's (`me`) yield test and return over its slots, updating its halves in
/// place. A particle that has yielded, now or before, has its plastic dilatation shifted
/// ([`shift_plastic_dilatation`]); one that yields now and whose bonds can break
/// (`failing`) has its equivalent strain taken. On the true stress (`surface`), a particle
/// that has yielded before bounds its equivalent strain by `s e_y(α)` ([`true_stress_scale`]);
/// one that has not (its strain is of the order of `ε_y`) by `e_y(α)`.
#[allow(clippy::too_many_arguments)]
fn particle_return(
    bonds: &Bonds,
    particles: &Particles,
    law: &BondPlasticity,
    surface: YieldStress,
    me: usize,
    slots: Slots<'_>,
    half: &mut [f64],
    alpha: f64,
    yield_now: f64,
    fabric: Option<&[f64; 21]>,
    failing: bool,
    elastic: &mut Vec<f64>,
    tested: Tested<'_>,
    shape: glam::DMat3,
) -> Outcome {
    let pos = &particles.position;
    let here = pos[me];
    // The walk: each slot's elastic extension into `elastic`, `Σ L0 e`, `Σ L0²`, whether
    // a bond is broken (a particle that has lost one keeps its dilatation shift, below),
    // the strain fit's right-hand side `Σ_b L0_b (e_b − p_ib) v_b`, and for a particle that
    // has yielded before the sums of its deformation gradient's fit.
    let (extension, weight, damaged, rhs, sums) = if alpha == 0.0 {
        // A particle that has not yielded: the extensions in the buffer first, then the fit
        // from them (the same products in the same order as `plastic_walk`), and the
        // extensions kept for the bound of its next test ([`bounded_elastic_test`]).
        let walk = virgin_walk(bonds, pos, here, slots, half, elastic);
        tested.extension.copy_from_slice(elastic);
        let mut rhs = [0.0; 6];
        if fabric.is_some() {
            for (k, &e) in elastic.iter().enumerate() {
                if bonds.is_intact(slots.bond[k] as usize) {
                    let (l0, v) = (slots.rest_length[k], products(slots.direction[k]));
                    for (r, vr) in rhs.iter_mut().zip(v) {
                        *r += l0 * e * vr;
                    }
                }
            }
        }
        (walk.extension, walk.weight, walk.damaged, rhs, None)
    } else {
        let walk = plastic_walk(bonds, pos, here, slots, half, fabric.is_some(), elastic);
        // The shape tensor is the reference configuration's, kept per particle.
        let sums = GradientSums {
            n: walk.current,
            k: shape,
            squares: walk.squares,
            weight: walk.weight,
            count: walk.count,
        };
        (
            walk.extension,
            walk.weight,
            walk.damaged,
            walk.rhs,
            Some(sums),
        )
    };
    let mut out = Outcome::elastic(0.0, weight);
    if weight <= 0.0 {
        return out;
    }
    // The gradient's sums do not depend on the halves: a particle that has yielded before
    // has its fit before its yield test.
    let mut fitted = sums.and_then(GradientSums::finish);
    // Its equivalent log strain, where the true stress took it already.
    let mut strain = None;
    if surface == YieldStress::True {
        strain = fitted.as_ref().map(equivalent_log_strain);
        out.scale = strain.map_or(1.0, true_stress_scale);
    }
    let scale = out.scale;
    out.theta = 3.0 * extension / weight;
    let theta = out.theta;
    // The deviatoric elastic extensions (in place), and their norm.
    let deviatoric = |elastic: &mut Vec<f64>| {
        let mut norm2 = 0.0;
        for (k, e) in elastic.iter_mut().enumerate() {
            if bonds.is_intact(slots.bond[k] as usize) {
                *e -= theta * slots.rest_length[k] / 3.0;
                norm2 += *e * *e;
            }
        }
        norm2
    };
    let gamma = match fabric {
        Some(inv) => fitted_equivalent(inv, &rhs),
        None => isotropic_equivalent(deviatoric(elastic), weight),
    };
    if alpha == 0.0 {
        *tested.gamma = gamma;
    }
    let yields = gamma > scale * yield_now;
    if !yields && alpha == 0.0 {
        return out;
    }
    if yields {
        if fabric.is_some() {
            deviatoric(elastic);
        }
        // On the surface `γ − Δα/s = s e_y(α + Δα)`: plain where s = 1.
        out.delta = law.compliant_return_mapping(gamma / scale, alpha, scale * scale);
        out.ratio = (gamma - out.delta / scale) / gamma;
        for (k, h) in half.iter_mut().enumerate() {
            if bonds.is_intact(slots.bond[k] as usize) {
                *h += (1.0 - out.ratio) * elastic[k];
            }
        }
        // The flow keeps the dilatation: θ is the same after the return, until the shift.
        out.moved = true;
    }
    if alpha == 0.0 {
        fitted = fitted_deformation(bonds, particles, me, slots);
    }
    // A particle that has lost a bond keeps its shift: the gradient fitted over what is left
    // of its neighbourhood (one side of a crack) no longer measures the volume around it,
    // and its excess jumped as the bonds went. Shifting the halves to it moved the rest
    // lengths of bonds under load, which did work: bursts that flung the neck's spheres
    // out of a fracturing 1045 bar at up to 240 m/s, and none once the shift stopped there.
    if let Some(kappa) = fitted
        .as_ref()
        .filter(|_| !damaged)
        .and_then(dilatation_excess)
    {
        let (theta, shifted) = shift_plastic_dilatation(bonds, slots, half, kappa, theta, weight);
        out.theta = theta;
        out.moved |= shifted;
    }
    if yields && failing {
        out.strain = strain.or_else(|| fitted.as_ref().map(equivalent_log_strain));
    }
    out
}

/// Each bond of a particle whose halves moved in this step (`state.moved`) takes its
/// plastic stretch (the mean of its halves) and returns its shear spring by the mean of
/// its members' ratios, or breaks, marked with `step`, where a member has passed the net
/// plastic strain `failure`. `sparse`: through the moved particles' slots, one at a time,
/// rather than a parallel pass over every bond; both give the same bits. Returns the
/// number of bonds that broke.
fn update_bonds(
    bonds: &mut Bonds,
    state: &ParticleYieldState,
    failure: f64,
    step: u32,
    sparse: bool,
) -> usize {
    let n = state.moved.len();
    let mut broken = 0;
    let (half, ratio, slots) = (&state.half, &state.ratio, &state.bond_slots);
    let moved = &state.moved;
    let net = &state.net_plastic;
    let pairs = &bonds.pairs;
    let plastic = &mut bonds.plastic;
    let [ux, uy, uz] = &mut bonds.shear;
    // Each bond's update reads only its members' states and writes only its own, so
    // the bonds may be taken in any order: those of the few particles that moved (as
    // where a handful of edge particles yield), or all of them in parallel.
    let update =
        |b: usize, mark: &mut u32, stretch: &mut f64, flag: &mut bool, u: [&mut f64; 3]| {
            let [i, j] = pairs[b].map(|v| v as usize);
            // A broken bond keeps the plastic stretch it broke with: the contact that takes
            // over its pair starts from that length (`Contacts`).
            if *mark != super::INTACT {
                return 0;
            }
            if net[i].max(net[j]) > failure {
                *mark = step;
                return 1;
            }
            let [si, sj] = slots[b].map(|s| s as usize);
            *stretch = 0.5 * (half[si] + half[sj]);
            *flag = true;
            let r = 0.5 * (ratio[i] + ratio[j]);
            for u in u {
                *u *= r;
            }
            0
        };
    if sparse {
        let marks = &mut bonds.broken_step;
        for i in (0..n).filter(|&i| moved[i]) {
            let (a, b) = (state.offsets[i] as usize, state.offsets[i + 1] as usize);
            for s in a..b {
                let (bond, j) = (state.slot_bond[s] as usize, state.slot_other[s] as usize);
                // A bond both of whose members moved is taken at the first.
                if moved[j] && j < i {
                    continue;
                }
                broken += update(
                    bond,
                    &mut marks[bond],
                    &mut plastic.stretch[bond],
                    &mut plastic.yielded[bond],
                    [&mut ux[bond], &mut uy[bond], &mut uz[bond]],
                );
            }
        }
    } else {
        broken = plastic
            .stretch
            .par_chunks_mut(CHUNK)
            .zip(plastic.yielded.par_chunks_mut(CHUNK))
            .zip(ux.par_chunks_mut(CHUNK))
            .zip(uy.par_chunks_mut(CHUNK))
            .zip(uz.par_chunks_mut(CHUNK))
            .zip(bonds.broken_step.par_chunks_mut(CHUNK))
            .enumerate()
            .map(|(c, (((((stretch, flags), ux), uy), uz), marks))| {
                let mut broken = 0;
                for k in 0..stretch.len() {
                    let b = c * CHUNK + k;
                    let [i, j] = pairs[b].map(|v| v as usize);
                    if moved[i] || moved[j] {
                        broken += update(
                            b,
                            &mut marks[k],
                            &mut stretch[k],
                            &mut flags[k],
                            [&mut ux[k], &mut uy[k], &mut uz[k]],
                        );
                    }
                }
                broken
            })
            .sum::<usize>();
    }
    broken
}

/// One task's share of [`particle_yield_pass`]: CHUNK particles from `first`, with their
/// slots from `base`.
struct Piece<'a> {
    first: usize,
    base: usize,
    half: &'a mut [f64],
    tested_extension: &'a mut [f64],
    alphas: &'a mut [f64],
    yields: &'a mut [f64],
    ratios: &'a mut [f64],
    moved: &'a mut [bool],
    /// Empty when the volumetric term is off.
    volumetric: &'a mut [f64],
    nets: &'a mut [f64],
    fabrics: &'a mut [Option<[f64; 21]>],
    fabric_intact: &'a mut [u32],
    tested_gamma: &'a mut [f64],
    lipschitz: &'a mut [f64],
    shapes: &'a mut [glam::DMat3],
}

/// The particle yield rule's pass, before the bond pass of a step: every particle's yield
/// test and return, then each bond's plastic stretch (the mean of its halves) and its shear
/// spring's return. With a volumetric modulus `K_v` (Pa, 0: off) it is also the volumetric
/// term's first pass, on the dilatation it takes anyway (each particle's own halves as the
/// plastic part). A bond one of whose members has passed the net equivalent plastic strain
/// `failure` breaks, marked with `step`. Returns the number of particles that yielded, the
/// volumetric energy (J) and the number of bonds that broke.
pub(crate) fn particle_yield_pass(
    bonds: &mut Bonds,
    particles: &Particles,
    law: &BondPlasticity,
    surface: YieldStress,
    volumetric_modulus: f64,
    failure: f64,
    step: u32,
) -> (usize, f64, usize) {
    let n = particles.len();
    if bonds.plastic.stretch.len() != bonds.pairs.len() {
        bonds
            .plastic
            .grow(bonds.pairs.len(), &BondPlasticity::never_yields());
    }
    let mut state = std::mem::take(&mut bonds.particle_yield);
    state.fit(bonds, particles, law);
    let mut coefficients = std::mem::take(&mut bonds.volumetric);
    if volumetric_modulus > 0.0 {
        coefficients.resize(n, 0.0);
    } else {
        coefficients.clear();
    }
    // While no bond breaks, no particle's intact-bond count can change.
    let intact_now = bonds.intact_count();
    let recheck = intact_now != state.intact_seen;
    state.intact_seen = intact_now;
    // Disjoint pieces of the per-particle and per-slot arrays, one per task of CHUNK
    // particles.
    let mut pieces = Vec::new();
    {
        let mut half = &mut state.half[..];
        let mut tested_extension = &mut state.slot_tested_extension[..];
        let mut taken = 0usize;
        let mut alphas = state.accumulated.chunks_mut(CHUNK);
        let mut yields = state.yield_strain.chunks_mut(CHUNK);
        let mut ratios = state.ratio.chunks_mut(CHUNK);
        let mut nets = state.net_plastic.chunks_mut(CHUNK);
        let mut moved = state.moved.chunks_mut(CHUNK);
        let mut volumetric = coefficients.chunks_mut(CHUNK);
        let mut fabrics = state.inverse_fabric.chunks_mut(CHUNK);
        let mut fabric_intact = state.fabric_intact.chunks_mut(CHUNK);
        let mut tested_gamma = state.tested_gamma.chunks_mut(CHUNK);
        let mut lipschitz = state.lipschitz.chunks_mut(CHUNK);
        let mut shapes = state.shape.chunks_mut(CHUNK);
        for first in (0..n).step_by(CHUNK) {
            let end = state.offsets[(first + CHUNK).min(n)] as usize;
            let (piece, rest) = std::mem::take(&mut half).split_at_mut(end - taken);
            half = rest;
            let (tested, rest) = std::mem::take(&mut tested_extension).split_at_mut(end - taken);
            tested_extension = rest;
            pieces.push(Piece {
                first,
                base: taken,
                half: piece,
                tested_extension: tested,
                alphas: alphas.next().unwrap_or_default(),
                yields: yields.next().unwrap_or_default(),
                ratios: ratios.next().unwrap_or_default(),
                moved: moved.next().unwrap_or_default(),
                volumetric: volumetric.next().unwrap_or_default(),
                nets: nets.next().unwrap_or_default(),
                fabrics: fabrics.next().unwrap_or_default(),
                fabric_intact: fabric_intact.next().unwrap_or_default(),
                tested_gamma: tested_gamma.next().unwrap_or_default(),
                lipschitz: lipschitz.next().unwrap_or_default(),
                shapes: shapes.next().unwrap_or_default(),
            });
            taken = end;
        }
    }
    let offsets = &state.offsets;
    let (slot_bond, slot_other, slot_l0) =
        (&state.slot_bond, &state.slot_other, &state.slot_rest_length);
    let slot_direction = &state.slot_direction;
    let shared: &Bonds = bonds;
    let partial: Vec<(usize, f64, usize)> = pieces
        .into_par_iter()
        .map(|p| {
            let mut buffer = Vec::new();
            let (mut count, mut energy, mut changed) = (0, 0.0, 0);
            for k in 0..p.alphas.len() {
                let i = p.first + k;
                let (a, b) = (offsets[i] as usize, offsets[i + 1] as usize);
                let slots = Slots {
                    bond: &slot_bond[a..b],
                    other: &slot_other[a..b],
                    rest_length: &slot_l0[a..b],
                    direction: &slot_direction[a..b],
                };
                // A particle that has lost a bond fits its strain over the bonds it still
                // has: the fabric with the broken bond in it read a uniform strain wrong by
                // that bond's share.
                if recheck {
                    let intact = slots
                        .bond
                        .iter()
                        .filter(|&&b| shared.is_intact(b as usize))
                        .count() as u32;
                    if intact != p.fabric_intact[k] {
                        let made = Neighbourhood::of(shared, slots);
                        p.fabric_intact[k] = made.intact;
                        p.fabrics[k] = made.fabric;
                        p.lipschitz[k] = made.lipschitz;
                        p.shapes[k] = made.shape;
                        p.tested_gamma[k] = f64::INFINITY;
                    }
                }
                let fabric = p.fabrics[k].as_ref();
                let (lo, hi) = (a - p.base, b - p.base);
                // A particle that has not yielded tries the bound first.
                let bounded = (p.alphas[k] == 0.0 && p.tested_gamma[k] < p.yields[k])
                    .then(|| {
                        let all_intact = p.fabric_intact[k] as usize == slots.bond.len();
                        let test = if all_intact {
                            bounded_elastic_test::<true>
                        } else {
                            bounded_elastic_test::<false>
                        };
                        test(
                            shared,
                            &particles.position,
                            particles.position[i],
                            slots,
                            &p.half[lo..hi],
                            &p.tested_extension[lo..hi],
                            p.tested_gamma[k],
                            p.lipschitz[k],
                            p.yields[k],
                        )
                    })
                    .flatten();
                let outcome = bounded.unwrap_or_else(|| {
                    particle_return(
                        shared,
                        particles,
                        law,
                        surface,
                        i,
                        slots,
                        &mut p.half[lo..hi],
                        p.alphas[k],
                        p.yields[k],
                        fabric,
                        failure.is_finite(),
                        &mut buffer,
                        Tested {
                            extension: &mut p.tested_extension[lo..hi],
                            gamma: &mut p.tested_gamma[k],
                        },
                        p.shapes[k],
                    )
                });
                let (delta, ratio, scale) = (outcome.delta, outcome.ratio, outcome.scale);
                let (theta, weight) = (outcome.theta, outcome.weight);
                let halves_moved = outcome.moved;
                p.ratios[k] = ratio;
                p.moved[k] = halves_moved;
                changed += halves_moved as usize;
                if let Some(c) = p.volumetric.get_mut(k) {
                    let (coefficient, share) = super::volumetric_share(
                        volumetric_modulus,
                        particles.radius[i],
                        theta,
                        weight,
                    );
                    *c = coefficient;
                    energy += share;
                }
                if delta > 0.0 {
                    p.alphas[k] += delta;
                    p.yields[k] = law.yield_strain_at(p.alphas[k]);
                    if failure.is_finite() {
                        // The equivalent strain less its elastic part on the yield
                        // surface; the halves' own fit where there is no gradient.
                        p.nets[k] = outcome.strain.map_or_else(
                            || net_plastic(shared, slots, &p.half[lo..hi], fabric),
                            |strain| (strain - scale * p.yields[k]).max(0.0),
                        );
                    }
                    count += 1;
                }
            }
            (count, energy, changed)
        })
        .collect();
    let yielded: usize = partial.iter().map(|p| p.0).sum();
    let energy: f64 = partial.iter().map(|p| p.1).sum();
    let changed: usize = partial.iter().map(|p| p.2).sum();
    let broken = if changed > 0 {
        update_bonds(bonds, &state, failure, step, changed * SPARSE_UPDATE < n)
    } else {
        0
    };
    bonds.particle_yield = state;
    bonds.volumetric = coefficients;
    (yielded, energy, broken)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sums of bonds of rest length 1 mm along `directions`, deformed by `f`.
    fn sums(directions: &[glam::DVec3], f: glam::DMat3) -> GradientSums {
        let mut sums = GradientSums::empty();
        for &n in directions {
            let n = n.normalize();
            let y = f * (1e-3 * n);
            sums.add(1e-3, n, y, y.length());
        }
        sums
    }

    /// `γ` of the elastic extensions `e` of a particle's slots: the full test's measure.
    fn gamma(bonds: &Bonds, slots: Slots<'_>, fabric: Option<&[f64; 21]>, e: &[f64]) -> f64 {
        let (mut rhs, mut extension, mut weight) = ([0.0; 6], 0.0, 0.0);
        for (k, &x) in e.iter().enumerate() {
            if bonds.is_intact(slots.bond[k] as usize) {
                let l0 = slots.rest_length[k];
                for (r, v) in rhs.iter_mut().zip(products(slots.direction[k])) {
                    *r += l0 * x * v;
                }
                extension += l0 * x;
                weight += l0 * l0;
            }
        }
        match fabric {
            Some(inv) => fitted_equivalent(inv, &rhs),
            None => {
                let theta = 3.0 * extension / weight;
                let norm2: f64 = (0..e.len())
                    .filter(|&k| bonds.is_intact(slots.bond[k] as usize))
                    .map(|k| (e[k] - theta * slots.rest_length[k] / 3.0).powi(2))
                    .sum();
                isotropic_equivalent(norm2, weight)
            }
        }
    }

    #[test]
    fn the_lipschitz_bound_holds_for_fitted_and_isotropic_particles() {
        let mut rng = crate::util::Rng::new(11);
        let mut tightest: f64 = 0.0;
        for (trial, count) in [6, 7, 9, 12, 4, 9].into_iter().enumerate() {
            // Random bond directions and rest lengths of about 1 mm; in the last trial one
            // bond is broken.
            let direction: Vec<glam::DVec3> = (0..count)
                .map(|_| glam::DVec3::new(rng.normal(), rng.normal(), rng.normal()).normalize())
                .collect();
            let rest_length: Vec<f64> = (0..count).map(|_| 1e-3 * rng.range(0.9, 1.1)).collect();
            let bond: Vec<u32> = (0..count as u32).collect();
            let other = bond.clone();
            let mut bonds = Bonds {
                broken_step: vec![super::super::INTACT; count],
                ..Bonds::default()
            };
            if trial == 5 {
                bonds.broken_step[2] = 1;
            }
            let slots = Slots {
                bond: &bond,
                other: &other,
                rest_length: &rest_length,
                direction: &direction,
            };
            let (_, fabric) = inverse_fabric(&bonds, slots);
            // Six or more bonds in general directions fit; four do not.
            assert_eq!(fabric.is_some(), count >= 6, "{count} bonds");
            let lipschitz = gamma_lipschitz(&bonds, slots, fabric.as_ref());
            assert!(lipschitz.is_finite() && lipschitz > 0.0);
            for _ in 0..200 {
                let e: Vec<f64> = (0..count).map(|_| 1e-6 * rng.normal()).collect();
                let change: Vec<f64> = (0..count).map(|_| 1e-7 * rng.normal()).collect();
                let moved: Vec<f64> = e.iter().zip(&change).map(|(a, b)| a + b).collect();
                let distance = change
                    .iter()
                    .enumerate()
                    .filter(|&(k, _)| bonds.is_intact(k))
                    .map(|(_, c)| c * c)
                    .sum::<f64>()
                    .sqrt();
                let difference = (gamma(&bonds, slots, fabric.as_ref(), &moved)
                    - gamma(&bonds, slots, fabric.as_ref(), &e))
                .abs();
                assert!(
                    difference <= lipschitz * distance * (1.0 + 1e-12),
                    "{count} bonds: |Δγ| {difference:e} above L |Δe| {:e}",
                    lipschitz * distance
                );
                tightest = tightest.max(difference / (lipschitz * distance));
            }
        }
        // Not vacuous: some random change comes within a factor of two of it.
        assert!(tightest > 0.5, "{tightest}");
    }

    #[test]
    fn the_bonds_of_moved_particles_update_alike_one_by_one_and_in_parallel() {
        use crate::dem::params::{BondParams, YieldRule};
        use crate::specimen::lattice::{lattice_positions, LatticeKind};
        // Linear hardening from a yield strain of 2e-3.
        let law = BondPlasticity {
            yield_strain: 2e-3,
            tangent_ratio: 0.1,
            ..BondPlasticity::never_yields()
        };
        let params = BondParams {
            micro_modulus: 200e9,
            plasticity: Some(law),
            yield_rule: YieldRule::Particle,
            ..BondParams::default()
        };
        let r = 1e-3;
        let reference = lattice_positions(LatticeKind::Fcc, [6, 3, 3], r);
        let mut particles = Particles::from_spheres(&reference, &vec![r; reference.len()], 7850.0);
        let mut bonds = Bonds::within_search_radius(&particles, &params, 1.05);
        // A pull whose strain grows along x from 0 to 3 ε_y: the particles of one end yield,
        // those of the other do not, and some bonds join two that yielded.
        let (lo, hi) = reference
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.x), b.max(p.x)));
        for (p, x) in particles.position.iter_mut().zip(&reference) {
            let s = (x.x - lo) / (hi - lo);
            p.x += 1.5 * 6e-3 * s * s * (hi - lo);
        }
        particle_yield_pass(
            &mut bonds,
            &particles,
            &law,
            YieldStress::Nominal,
            0.0,
            // Finite, so that the yielded particles take their net plastic strain.
            1e9,
            1,
        );
        let mut rng = crate::util::Rng::new(5);
        for u in bonds.shear.iter_mut() {
            u.iter_mut().for_each(|v| *v = 1e-7 * rng.normal());
        }
        let state = std::mem::take(&mut bonds.particle_yield);
        let moved = state.moved.iter().filter(|&&m| m).count();
        let both = bonds
            .pairs
            .iter()
            .filter(|p| p.iter().all(|&i| state.moved[i as usize]));
        let one = bonds
            .pairs
            .iter()
            .filter(|p| p.iter().any(|&i| state.moved[i as usize]));
        assert!(moved > 0 && moved < state.moved.len(), "{moved} moved");
        assert!(both.count() > 0 && one.count() > 0);
        // Break the bonds of the particles past the median net plastic strain of those
        // that moved.
        let mut nets: Vec<f64> = (0..state.moved.len())
            .filter(|&i| state.moved[i])
            .map(|i| state.net_plastic[i])
            .collect();
        nets.sort_by(f64::total_cmp);
        let failure = nets[nets.len() / 2];
        let updated = |sparse: bool| {
            let mut copy = bonds.clone();
            let broken = update_bonds(&mut copy, &state, failure, 2, sparse);
            (broken, copy)
        };
        let ((one_by_one, a), (parallel, b)) = (updated(true), updated(false));
        assert!(one_by_one > 0, "no bond broke");
        assert_eq!(one_by_one, parallel);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(a.broken_step, b.broken_step);
        assert_eq!(a.plastic.yielded, b.plastic.yielded);
        assert_eq!(bits(&a.plastic.stretch), bits(&b.plastic.stretch));
        for (ua, ub) in a.shear.iter().zip(&b.shear) {
            assert_eq!(bits(ua), bits(ub));
        }
        // And each bond of a moved particle took its update once: its shear spring scaled
        // by its members' mean ratio.
        for (k, pair) in bonds.pairs.iter().enumerate() {
            let [i, j] = pair.map(|v| v as usize);
            if (state.moved[i] || state.moved[j]) && a.broken_step[k] == super::super::INTACT {
                let ratio = 0.5 * (state.ratio[i] + state.ratio[j]);
                assert_eq!(
                    a.shear[0][k].to_bits(),
                    (bonds.shear[0][k] * ratio).to_bits()
                );
            }
        }
    }

    #[test]
    fn three_bonds_fit_no_gradient_and_four_fit_an_affine_one_exactly() {
        let f =
            glam::DMat3::from_cols_array(&[1.01, 0.002, 0.0, -0.001, 0.995, 0.003, 0.0, 0.0, 1.02]);
        let three = [
            glam::DVec3::X,
            glam::DVec3::new(0.5, 0.8, 0.0),
            glam::DVec3::new(0.3, 0.2, 0.9),
        ];
        // Three independent directions make K invertible, but the fit is then exact for
        // any motion of the particle: no gradient.
        assert!(sums(&three, f).finish().is_none());
        let four = [
            three[0],
            three[1],
            three[2],
            glam::DVec3::new(-0.4, 0.6, 0.7),
        ];
        let fitted = sums(&four, f).finish().expect("four bonds fit");
        let error = (fitted.gradient - f).to_cols_array();
        assert!(error.iter().all(|e| e.abs() < 1e-12), "{error:?}");
    }
}
