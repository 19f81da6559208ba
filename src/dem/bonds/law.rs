//! The bond laws beyond the elastic spring: the elastic–plastic state of each bond, the
//! law's constants for the kernel, and the return mapping that the lanes which yield take
//! (thesis §4.1.2), with the shear spring's slip at the yield force's share.

use super::*;
use crate::dem::params::YieldRule;

/// Plastic state of elastic–plastic bonds, per bond (all empty for elastic bonds).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlasticState {
    /// Plastic stretch `ε_p L0`, m: the rest length has grown by this much.
    pub stretch: Vec<f64>,
    /// Accumulated plastic strain α = `Σ|Δε_p|`.
    pub accumulated: Vec<f64>,
    /// Current yield strain `e_y(α)` (kept so that the kernel's yield test needs no `exp`).
    pub yield_strain: Vec<f64>,
    /// Whether the bond has ever yielded: a block of bonds none of which has reads the
    /// virgin state from constants instead of the arrays above (no memory traffic).
    pub yielded: Vec<bool>,
}

impl PlasticState {
    /// Bytes per bond.
    pub const BYTES_PER_BOND: usize = 25;

    /// Give bonds up to `n` a virgin state under `law` (bonds that have one keep it).
    pub(super) fn grow(&mut self, n: usize, law: &BondPlasticity) {
        self.stretch.resize(n, 0.0);
        self.accumulated.resize(n, 0.0);
        self.yield_strain.resize(n, law.yield_strain);
        self.yielded.resize(n, false);
    }

    /// Number of bonds that have yielded.
    pub fn yielded_count(&self) -> usize {
        self.yielded.iter().filter(|&&y| y).count()
    }
}

/// Dashpot coefficient `2 ζ √(k m*)` of a bond between `pair` with rest length `l0`, N·s/m.
pub(super) fn damping(pair: [u32; 2], l0: f64, particles: &Particles, params: &BondParams) -> f64 {
    let [i, j] = pair.map(|v| v as usize);
    let k = params.micro_modulus * bond_area(particles.radius[i], particles.radius[j]) / l0;
    let m = effective_mass(particles.mass[i], particles.mass[j]);
    2.0 * params.damping_ratio * (k * m).sqrt()
}

/// Yielding lanes of a block from which their return mapping runs side by side on all its
/// lanes rather than lane by lane.
pub(super) const DENSE_RETURN_FROM: usize = 8;

/// Constants of the bond law shared by every bond in one step.
#[derive(Clone, Copy, Debug)]
pub(crate) struct BondLaw {
    pub micro_modulus_pi: f64,
    pub compression_ratio: f64,
    pub compression_damping_factor: f64,
    pub shear_ratio: f64,
    pub shear_damping_factor: f64,
    pub max_strain: f64,
    /// Tensile strength over the micro-modulus, `σ_t / E_b`: the elastic strain at which the
    /// normal spring's stress reaches it (∞: none).
    pub tensile_strain: f64,
    /// `π c`, Pa: the envelope's cohesion times π, so that `π c r̄²` is the bond's shear
    /// strength at zero normal force, N (∞: none).
    pub cohesion_pi: f64,
    /// `tan φ` of the envelope.
    pub envelope_friction: f64,
    /// Whether bonds are checked against a strength envelope ([`BondStrength`]).
    pub check_strength: bool,
    /// Central forces only: elastic bonds without a shear spring (κ = 0), whose kernel
    /// neither reads the spins nor keeps shear displacements, which would carry no force.
    pub central: bool,
    /// Elastic–plastic normal spring, if any.
    pub plasticity: Option<BondPlasticity>,
    /// Whether the kernel tests its elastic–plastic bonds for yield and slip itself: under
    /// the bond rule; not under the particle rule, whose particles set the bonds' plastic
    /// stretch and return their shear springs.
    pub bonds_yield: bool,
    /// Softening of elastic–plastic bonds: the accumulated plastic strain it starts at and
    /// its inverse span (`∞` and 0 without it; [`BondPlasticity::softening`]).
    pub softening_start: f64,
    pub softening_inv_span: f64,
    /// Volumetric modulus `K_v`, Pa (0: off).
    pub volumetric_modulus: f64,
    pub dt: f64,
    /// Widest SIMD the CPU offers for the bond law.
    pub simd: Simd,
    /// A block with at least this many yielding lanes takes their return mapping side by
    /// side ([`DENSE_RETURN_FROM`]; a field so that tests can force either way).
    pub dense_return_from: usize,
}

impl BondLaw {
    /// The plastic law the kernel applies to its bonds: the bonds' own under the bond rule;
    /// under the particle rule one that never yields, since the particles set the bonds'
    /// plastic stretch and return their shear springs, and the kernel only reads them.
    pub fn kernel_plasticity(p: &BondParams) -> Option<BondPlasticity> {
        match p.yield_rule {
            YieldRule::Bond => p.plasticity,
            YieldRule::Particle => p.plasticity.map(|_| BondPlasticity::never_yields()),
        }
    }

    pub fn new(p: &BondParams, dt: f64) -> Self {
        let plasticity = Self::kernel_plasticity(p);
        let (softening_start, softening_inv_span) =
            plasticity.map_or((f64::INFINITY, 0.0), |law| law.softening(p.max_strain));
        Self {
            softening_start,
            softening_inv_span,
            micro_modulus_pi: p.micro_modulus * PI,
            compression_ratio: p.compression_ratio,
            compression_damping_factor: p.compression_ratio.sqrt(),
            shear_ratio: p.shear_ratio,
            shear_damping_factor: p.shear_ratio.sqrt(),
            max_strain: p.max_strain,
            tensile_strain: p
                .strength
                .map_or(f64::INFINITY, |s| s.tensile / p.micro_modulus),
            cohesion_pi: p.strength.map_or(f64::INFINITY, |s| s.cohesion * PI),
            envelope_friction: p.strength.map_or(0.0, |s| s.friction),
            check_strength: p.strength.is_some(),
            central: p.shear_ratio == 0.0 && plasticity.is_none(),
            bonds_yield: p.yield_rule == YieldRule::Bond,
            plasticity,
            volumetric_modulus: p.volumetric_modulus,
            dt,
            simd: Simd::detect(),
            dense_return_from: DENSE_RETURN_FROM,
        }
    }
}

/// A bond's plastic state and shear displacement, for the return mapping.
#[derive(Clone, Copy)]
pub(super) struct PlasticLane {
    /// Plastic stretch, m.
    pub(super) stretch: f64,
    /// Accumulated plastic strain.
    pub(super) alpha: f64,
    /// Current yield strain.
    pub(super) yield_strain: f64,
    /// Shear displacement, m.
    pub(super) shear: [f64; 3],
    /// Share `1 − D` of its force the bond carries (softening), for this step.
    pub(super) share: f64,
}

/// What a bond puts on its first member: force (N), moment (N·m) and its spring energy (J).
#[derive(Clone, Copy)]
pub(super) struct LaneLoads {
    pub(super) force: [f64; 3],
    pub(super) moment: [f64; 3],
    pub(super) energy: f64,
}

/// The return mapping of one yielding bond with separation `delta_x` (m), rest length `l0`
/// (m) and mean radius `rm` (m): the normal spring back onto its yield surface (the force
/// drops by `k_n` times the stretch that became plastic), then the shear spring back to its
/// slip force. Without branches, so that lanes run side by side: `EXACT = false` takes the
/// series only and returns whether it held; `EXACT = true` falls back to the exact mapping.
#[inline(always)]
pub(super) fn return_lane<const ENERGY: bool, const EXACT: bool>(
    law: &BondLaw,
    hardening: &Hardening,
    delta_x: [f64; 3],
    l0: f64,
    rm: f64,
    state: PlasticLane,
    loads: LaneLoads,
) -> (PlasticLane, LaneLoads, bool) {
    let [dx, dy, dz] = delta_x;
    let d = (dx * dx + dy * dy + dz * dz).sqrt();
    let inv_d = 1.0 / d;
    let (nx, ny, nz) = (dx * inv_d, dy * inv_d, dz * inv_d);
    let k_t = law.micro_modulus_pi * rm * rm / l0;
    let trial = d - l0 - state.stretch;
    let k_n = if trial < 0.0 {
        k_t * law.compression_ratio
    } else {
        k_t
    };
    let (mut lane, mut out) = (state, loads);
    // Normal spring.
    let over = trial.abs() > state.yield_strain * l0;
    let (delta, y_new, holds) = if EXACT {
        let (delta, y_new) =
            hardening.return_to_surface(trial.abs() / l0, state.yield_strain, state.alpha);
        (delta, y_new, true)
    } else {
        hardening.series_return(trial.abs() / l0, state.yield_strain, state.alpha)
    };
    let step_back = delta * l0 * if trial < 0.0 { -1.0 } else { 1.0 };
    let returned = trial - step_back;
    let change = k_n * step_back * state.share;
    let on = |new: f64, old: f64| if over { new } else { old };
    lane.stretch = on(state.stretch + step_back, state.stretch);
    lane.alpha = on(state.alpha + delta, state.alpha);
    lane.yield_strain = on(y_new, state.yield_strain);
    out.force = [
        on(loads.force[0] + change * nx, loads.force[0]),
        on(loads.force[1] + change * ny, loads.force[1]),
        on(loads.force[2] + change * nz, loads.force[2]),
    ];
    if ENERGY {
        out.energy = on(
            loads.energy + 0.5 * k_n * (returned * returned - trial * trial) * state.share,
            loads.energy,
        );
    }
    // Shear spring: slips back to its slip force.
    let k_s = k_t * law.shear_ratio;
    let [ux, uy, uz] = state.shear;
    let spring2 = k_s * k_s * (ux * ux + uy * uy + uz * uz);
    let slip = shear_slip_force(law, rm, lane.yield_strain);
    let slips = spring2 > slip * slip;
    let keep = slip / spring2.sqrt();
    let (dfx, dfy, dfz) = (
        k_s * ux * (1.0 - keep) * state.share,
        k_s * uy * (1.0 - keep) * state.share,
        k_s * uz * (1.0 - keep) * state.share,
    );
    let on = |new: f64, old: f64| if slips { new } else { old };
    let [fx, fy, fz] = out.force;
    out.force = [on(fx + dfx, fx), on(fy + dfy, fy), on(fz + dfz, fz)];
    let [mx, my, mz] = loads.moment;
    out.moment = [
        on(mx + (ny * dfz - nz * dfy), mx),
        on(my + (nz * dfx - nx * dfz), my),
        on(mz + (nx * dfy - ny * dfx), mz),
    ];
    lane.shear = [on(ux * keep, ux), on(uy * keep, uy), on(uz * keep, uz)];
    if ENERGY {
        out.energy = on(
            out.energy - 0.5 * spring2 / k_s * (1.0 - keep * keep) * state.share,
            out.energy,
        );
    }
    (lane, out, holds | !over)
}

/// Shear yield force of an elastic–plastic bond over its normal yield force (von Mises).
pub(super) const SHEAR_YIELD_SHARE: f64 = 0.577_350_269_189_625_8;

/// Slip force of an elastic–plastic bond's shear spring, N: the von Mises share `1/√3` of
/// its normal spring's current yield force `E_b A e_y` (without a slip a bar drawn
/// plastically to tens of percent would load its elastic shear springs far past any yield).
#[inline(always)]
pub(super) fn shear_slip_force(law: &BondLaw, rm: f64, yield_strain: f64) -> f64 {
    SHEAR_YIELD_SHARE * law.micro_modulus_pi * rm * rm * yield_strain
}
