//! Interaction and integration parameters of the engine, all in SI units.

use glam::DVec3;

/// Parameters of the bond law (thesis §4.1.2, docs/ARCHITECTURE.md, "Interaction laws").
///
/// Stiffness is given scale-free as a micro-modulus: `k_t = E_b · A / L0` with
/// `A = π r̄²`, `r̄ = (r_i + r_j) / 2`, `L0` the bond rest length, so that a calibrated
/// value carries over to other particle sizes.
#[derive(Clone, Debug, PartialEq)]
pub struct BondParams {
    /// Micro-modulus `E_b` of the tension spring, Pa.
    pub micro_modulus: f64,
    /// `k_c / k_t`: compression stiffness relative to tension stiffness (thesis: "Druckfeder").
    pub compression_ratio: f64,
    /// `κ = k_s / k_t`: stiffness of the incremental shear spring relative to `k_t`.
    pub shear_ratio: f64,
    /// Damping ratio ζ of the bond dashpots: `γ = 2 ζ √(k m_eff)` for each spring.
    pub damping_ratio: f64,
    /// Tensile strain `(d − L0)/L0` above which a bond breaks; `f64::INFINITY` never breaks.
    /// A compressed bond never breaks.
    pub max_strain: f64,
    /// Optional strength envelope on the bond's stresses ([`BondStrength`]), checked beside
    /// `max_strain`; `None`: bonds break on strain alone.
    pub strength: Option<BondStrength>,
    /// Elastic–plastic normal spring (thesis §4.1.2, idea (a)); `None`: elastic to breakage.
    pub plasticity: Option<BondPlasticity>,
    /// What yields under `plasticity`: each bond on its own strain, or each particle on
    /// the deviatoric state of all its bonds.
    pub yield_rule: YieldRule,
    /// Under [`YieldRule::Particle`]: a bond breaks once the net equivalent plastic strain
    /// of either member passes this (a ductile-fracture strain in the rule's equivalent
    /// measure; `f64::INFINITY`: never, bonds break on `max_strain` alone).
    pub failure_plastic_strain: f64,
    /// Under [`YieldRule::Particle`]: which stress the yield strain `e_y(α)` bounds.
    pub yield_stress: YieldStress,
    /// Many-body volumetric stiffness `K_v`, Pa; 0 switches the term off. Each particle gets
    /// the volumetric strain of its intact bonds, `θ_i = (3/m_i) Σ_j L0 (d − L0 − ε_p L0)`
    /// with `m_i = Σ_j L0²` (the dilatation of the linear peridynamic solid, Silling et al.
    /// 2007, J. Elasticity 88:151, taken on the elastic stretch: plastic stretch `ε_p L0`
    /// stores no volumetric energy, as plastic slip changes no volume), and the energy
    /// `½ K_v V_i θ_i²` (`V_i` its volume); the bond forces are that energy's gradient. A
    /// uniform dilatation ε gives `θ = 3ε` exactly, so the term adds `K_v · (ΣV_i / V)` to
    /// the bulk modulus and nothing to shear, which lifts Poisson's ratio above the pairwise
    /// springs' limit.
    pub volumetric_modulus: f64,
    /// Re-bonding (thesis §4.1.2, idea (b)): an unbonded pair pressed together past this
    /// overlap, as a fraction of `r_i + r_j`, gets a new unstrained bond at its current
    /// distance (None: never). The bond store grows without a fixed capacity.
    pub rebond_overlap: Option<f64>,
}

/// What yields in an elastic–plastic bond network.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum YieldRule {
    /// Each bond's normal spring yields on its own elastic strain (thesis §4.1.2): bonds
    /// along the load yield first, those across it later, so a bar yields gradually and
    /// its plastic flow changes its volume.
    #[default]
    Bond,
    /// Each particle yields on the deviatoric part of its bonds' elastic extensions, as a
    /// whole (ordinary state-based peridynamic plasticity, Mitchell 2011; the module
    /// `dem::bonds::particle_yield`): every orientation yields together, von Mises-like, and
    /// the flow keeps each particle's volume. `BondPlasticity::yield_strain` is then the
    /// equivalent deviatoric strain `√(3/2 D:D)` at first yield, `(1 + ν) σ_y / E`.
    Particle,
}

/// Which stress the particle yield rule's surface bounds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum YieldStress {
    /// The bond network's own measure: at the surface each bond carries the force set by
    /// `e_y(α)`, and as the number of bonds across a material section does not change with
    /// the stretch, that is a force per *initial* area (the nominal stress). A bar's nominal
    /// stress then follows the hardening law and never falls: no Considère instability.
    #[default]
    Nominal,
    /// The force per *current* area: a particle that has yielded bounds its elastic
    /// equivalent strain by `s · e_y(α)`, `s = exp(−ε̄)`, `ε̄` its equivalent logarithmic
    /// strain over 1.5 (`ln λ` in an isochoric pull, where `s = 1/λ` turns the nominal
    /// stress into the true one), and `α` accumulates its plastic strain per current length
    /// (`s` times the plastic extension over `L0`). The hardening law is then the true
    /// stress against the true plastic strain, as a metal's is written, and a bar necks
    /// where `dσ/dε = σ`. The stretch factor is that of uniaxial tension; in shear it
    /// lowers the surface where the true stress would not.
    True,
}

/// Strength envelope of a bond on the stresses of its springs, after the parallel bond of
/// Potyondy & Cundall (2004, Int. J. Rock Mech. Min. Sci. 41:1329, §2.2) without its bending
/// and twisting terms, which this bond does not carry (its only moment is that of the shear
/// force about the particle centres):
///
/// - tension: it breaks where its normal spring's tensile stress `σ = k_n (d − L0) / A`
///   exceeds `tensile` (for an elastic bond, the strain `σ_t / E_b`);
/// - shear: it breaks where its shear spring's stress `τ = k_s |u_s| / A` exceeds the
///   Mohr–Coulomb line `c + σ_c tan φ`, with `σ_c ≥ 0` the normal spring's compressive
///   stress, so that a bond pressed together holds more shear.
///
/// Stresses are those of the springs, not of the dashpots (a strength is a material
/// property, the dashpots a numerical one); `A = π r̄²` as for the stiffness.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BondStrength {
    /// Tensile strength σ_t, Pa (`f64::INFINITY`: breaks in tension on `max_strain` only).
    pub tensile: f64,
    /// Cohesion c, the shear strength at zero normal stress, Pa (`f64::INFINITY`: never
    /// breaks in shear).
    pub cohesion: f64,
    /// `tan φ` of the envelope's friction angle φ, ≥ 0.
    pub friction: f64,
}

/// Yield and hardening of the bond's normal spring, in strains of the rest length so that
/// the values carry over to other particle sizes.
///
/// The elastic strain `e = (d − L0)/L0 − ε_p` obeys `|e| ≤ e_y(α)` with the accumulated
/// plastic strain α (`Σ|Δε_p|`) and the yield strain
/// `e_y(α) = ε_y + h a + q (1 − exp(−a/α_q))`, `a = max(α − α_L, 0)`, `h = r/(1 − r)`:
/// after a yield plateau of `α_L` (the Lüders strain of a steel with a yield point; 0: none)
/// a bond loaded beyond
/// `ε_y` follows the tangent `r·E_b` (linear part, the thesis's bilinear law) plus a
/// saturating (Voce) part of height `q`; unloading and reloading follow the elastic stiffness
/// (permanent set, hysteresis). Compression yields at the same elastic strain (its force is
/// the compression stiffness times it). Breakage stays on the total strain
/// (`max_strain`). The shear spring slips, perfectly plastic, where its force exceeds
/// `1/√3` (von Mises) of the normal spring's current yield force `E_b A e_y(α)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BondPlasticity {
    /// Initial yield strain ε_y (elastic strain at first yield), > 0.
    pub yield_strain: f64,
    /// Tangent-to-elastic stiffness ratio `r` of the linear hardening, in [0, 1).
    pub tangent_ratio: f64,
    /// Saturation height `q` of the Voce hardening, as a yield strain, ≥ 0 (0: bilinear).
    pub saturation_strain: f64,
    /// Accumulated plastic strain `α_q` over which the Voce part saturates (by 1 − 1/e), > 0.
    pub saturation_scale: f64,
    /// Accumulated plastic strain at which the bond starts to soften, as a fraction of the
    /// break strain `ε_max`, in (0, 1]; 1: never softens.
    pub softening_from: f64,
    /// Yield plateau `α_L`: the accumulated plastic strain over which the yield strain stays
    /// at `ε_y` before hardening starts, ≥ 0 (0: hardening from first yield). With one, the
    /// bond kernel's yielding lanes take the exact return mapping (slower).
    pub plateau_strain: f64,
}

impl BondPlasticity {
    /// A law that never yields: the bond kernel's under [`YieldRule::Particle`], whose
    /// plastic stretch the particles set.
    pub fn never_yields() -> Self {
        Self {
            yield_strain: f64::INFINITY,
            tangent_ratio: 0.0,
            saturation_strain: 0.0,
            saturation_scale: 1.0,
            softening_from: 1.0,
            plateau_strain: 0.0,
        }
    }

    /// Plastic modulus `h = r/(1 − r)` of the linear part, in units of `E_b`.
    pub fn plastic_modulus(&self) -> f64 {
        self.tangent_ratio / (1.0 - self.tangent_ratio)
    }

    /// Yield strain `e_y(α)` after an accumulated plastic strain `alpha`.
    pub fn yield_strain_at(&self, alpha: f64) -> f64 {
        let hardening = (alpha - self.plateau_strain).max(0.0);
        self.yield_strain
            + self.plastic_modulus() * hardening
            + self.saturation_strain * (1.0 - (-hardening / self.saturation_scale).exp())
    }

    /// Whether the law softens before the bond breaks.
    pub fn softens(&self) -> bool {
        self.softening_from < 1.0
    }

    /// `(α_s, 1/(ε_max − α_s))` of the softening for the break strain `max_strain`: the
    /// accumulated plastic strain it starts at and its inverse span (`(∞, 0)` without one).
    pub fn softening(&self, max_strain: f64) -> (f64, f64) {
        if self.softens() && max_strain.is_finite() {
            let start = self.softening_from * max_strain;
            (start, 1.0 / (max_strain - start))
        } else {
            (f64::INFINITY, 0.0)
        }
    }

    /// `d e_y / d α` at `alpha` (0 on the plateau; the hardening's slope from its end on).
    pub fn hardening_slope_at(&self, alpha: f64) -> f64 {
        if alpha < self.plateau_strain {
            return 0.0;
        }
        let hardening = alpha - self.plateau_strain;
        self.plastic_modulus()
            + self.saturation_strain / self.saturation_scale
                * (-hardening / self.saturation_scale).exp()
    }

    /// Return mapping: the plastic strain increment `Δα ≥ 0` that brings a trial elastic
    /// strain of magnitude `trial` back onto the yield surface from the state `alpha`
    /// (solves `trial − Δα = e_y(α + Δα)` by Newton's method; the residual is convex and
    /// falling in Δα beyond the plateau, so the iterates rise monotonically to the root).
    /// On the plateau the return is exact (`e_y = ε_y`) as long as it ends there; one that
    /// would pass its end restarts from it. Zero when `trial ≤ e_y(α)`.
    pub fn return_mapping(&self, trial: f64, alpha: f64) -> f64 {
        self.compliant_return_mapping(trial, alpha, 1.0)
    }

    /// [`BondPlasticity::return_mapping`] where the trial measure falls by `Δα / q` for a
    /// plastic increment `Δα` (solves `trial − Δα/q = e_y(α + Δα)`, `q > 0`): the particle
    /// rule's return on the true stress, whose trial is `γ/s` and `q = s²` for a stretch
    /// factor `s` ([`YieldStress::True`]). `q = 1` is the plain mapping, bit for bit.
    pub fn compliant_return_mapping(&self, trial: f64, alpha: f64, q: f64) -> f64 {
        if alpha < self.plateau_strain {
            let flat = (trial - self.yield_strain) * q;
            if flat <= 0.0 {
                return 0.0;
            }
            let to_end = self.plateau_strain - alpha;
            if flat <= to_end {
                return flat;
            }
            // The trial after the plateau's part of the flow, ε_y + (flat − to_end)/q.
            return to_end + self.hardening_return(trial - to_end / q, self.plateau_strain, q);
        }
        self.hardening_return(trial, alpha, q)
    }

    /// [`BondPlasticity::compliant_return_mapping`] from a state `alpha` at or past the
    /// plateau's end.
    fn hardening_return(&self, trial: f64, alpha: f64, q: f64) -> f64 {
        let mut delta = 0.0;
        for _ in 0..RETURN_ITERATIONS {
            let residual = trial - delta / q - self.yield_strain_at(alpha + delta);
            if residual <= 0.0 {
                break;
            }
            delta += residual / (1.0 / q + self.hardening_slope_at(alpha + delta));
        }
        delta
    }
}

/// `1 − D` for the accumulated plastic strain `alpha`, the softening's start `start` and
/// inverse span `inv_span` (branch-free, for the kernel's lanes; exactly 1 without softening).
#[inline(always)]
pub(crate) fn force_share(alpha: f64, start: f64, inv_span: f64) -> f64 {
    let excess = alpha - start;
    let damage = if excess > 0.0 { excess * inv_span } else { 0.0 };
    let share = 1.0 - damage;
    if share > 0.0 {
        share
    } else {
        0.0
    }
}

/// Newton iterations of the return mapping: one is exact for the linear law; a DEM step's
/// increment is a tiny fraction of `α_q`, where two leave an error far below round-off.
const RETURN_ITERATIONS: usize = 4;

/// Largest plastic increment, in units of the Voce scale `α_q`, that the return mapping's
/// series for `exp(−Δα/α_q)` takes (its error is below 1e-18 there); a DEM step's
/// increment is a tiny fraction of it, and larger ones take the exact mapping.
const SMALL_STEP: f64 = 1.0 / 16.0;

/// `exp(−x)` for `0 ≤ x ≤ SMALL_STEP`: its Taylor series in Horner form, to `x⁹` (error
/// `x¹⁰/10!` < 3e-19), or to `x⁵` below `x = 2⁻¹⁰` (error `x⁶/6!` < 2e-21), where a DEM
/// step's increments lie: a fraction of the cost of `exp`.
#[inline(always)]
fn exp_minus_small(x: f64) -> f64 {
    const C: [f64; 10] = [
        1.0,
        1.0,
        1.0 / 2.0,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5_040.0,
        1.0 / 40_320.0,
        1.0 / 362_880.0,
    ];
    let y = -x;
    let tail = if x < 1.0 / 1024.0 {
        C[5]
    } else {
        C[5] + y * (C[6] + y * (C[7] + y * (C[8] + y * C[9])))
    };
    C[0] + y * (C[1] + y * (C[2] + y * (C[3] + y * (C[4] + y * tail))))
}

/// A [`BondPlasticity`] law with what its return mapping divides by worked out once, for
/// the bond kernel's yielding lanes: [`Hardening::return_to_surface`] maps without `exp`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Hardening {
    law: BondPlasticity,
    /// `h = r/(1 − r)`.
    slope: f64,
    /// `1/α_q` (0 without a Voce part).
    inv_scale: f64,
    /// Whether the law has no yield plateau, which the series assumes (with one, every
    /// return takes the exact mapping).
    series_applies: bool,
}

impl Hardening {
    #[inline(always)]
    pub(crate) fn new(law: &BondPlasticity) -> Self {
        Hardening {
            law: *law,
            slope: law.plastic_modulus(),
            inv_scale: if law.saturation_strain > 0.0 {
                1.0 / law.saturation_scale
            } else {
                0.0
            },
            series_applies: law.plateau_strain == 0.0,
        }
    }

    /// Newton's method for the return mapping of a trial elastic strain `trial` above
    /// `yield_now = e_y(alpha)`, in three steps from Δα = 0: returns
    /// `(Δα, e_y(α + Δα), Δα/α_q)`. Without `exp`: the Voce part still to come,
    /// `q e^{−α/α_q}`, is read off the stored yield strain as `q − (e_y − ε_y − hα)`, and
    /// `e^{−Δα/α_q}` is a series, exact to round-off while `Δα/α_q ≤ SMALL_STEP` (the caller
    /// checks the third value). The iterates rise to the root (the residual is convex and
    /// falling); the error after k steps is of relative order `(Δα/α_q)^(2^k − 1)`, exact to
    /// round-off at a DEM step's increment. Exact in one step for the linear law.
    #[inline(always)]
    fn small_step(&self, trial: f64, yield_now: f64, alpha: f64) -> (f64, f64, f64) {
        let (initial, height) = (self.law.yield_strain, self.law.saturation_strain);
        let to_come = height - (yield_now - initial - self.slope * alpha);
        // One Newton step from (Δα, e^{−Δα/α_q}, e_y(α + Δα)).
        let newton = |(delta, decay, y_at): (f64, f64, f64)| {
            let delta = delta
                + (trial - delta - y_at) / (1.0 + self.slope + to_come * decay * self.inv_scale);
            let decay = exp_minus_small(delta * self.inv_scale);
            let y_at = initial + self.slope * (alpha + delta) + (height - to_come * decay);
            (delta, decay, y_at)
        };
        let (delta, _, y_at) = newton(newton(newton((0.0, 1.0, yield_now))));
        (delta, y_at, delta * self.inv_scale)
    }

    /// [`Hardening::small_step`] without a branch, for the kernel's lanes side by side:
    /// `(Δα, e_y(α + Δα), holds)`, where `holds` says the series was exact (else the lane
    /// takes [`Hardening::return_to_surface`]).
    #[inline(always)]
    pub(crate) fn series_return(&self, trial: f64, yield_now: f64, alpha: f64) -> (f64, f64, bool) {
        let (delta, y_new, scaled) = self.small_step(trial, yield_now, alpha);
        (delta, y_new, self.series_applies && scaled <= SMALL_STEP)
    }

    /// The return mapping from the state (α, `yield_now` = e_y(α)) for a trial elastic
    /// strain `trial`: [`Hardening::small_step`] where its series holds, else the exact
    /// [`BondPlasticity::return_mapping`]. Returns `(Δα, e_y(α + Δα))`.
    #[inline(always)]
    pub(crate) fn return_to_surface(&self, trial: f64, yield_now: f64, alpha: f64) -> (f64, f64) {
        let (delta, y_new, holds) = self.series_return(trial, yield_now, alpha);
        if holds {
            (delta, y_new)
        } else {
            let delta = self.law.return_mapping(trial, alpha);
            (delta, self.law.yield_strain_at(alpha + delta))
        }
    }
}

impl Default for BondParams {
    /// Steel-like defaults: `E_b` = 210 GPa, `k_c = k_t`, `κ = 0.5`, ζ = 0.1, ε_max = 1 %.
    fn default() -> Self {
        Self {
            micro_modulus: 210e9,
            compression_ratio: 1.0,
            shear_ratio: 0.5,
            damping_ratio: 0.1,
            max_strain: 0.01,
            strength: None,
            plasticity: None,
            yield_rule: YieldRule::Bond,
            failure_plastic_strain: f64::INFINITY,
            yield_stress: YieldStress::Nominal,
            volumetric_modulus: 0.0,
            rebond_overlap: None,
        }
    }
}

/// Normal force law of unbonded contacts.
#[derive(Clone, Debug, PartialEq)]
pub enum ContactLaw {
    /// Linear spring-dashpot (thesis eq. 2.20): `k_n = E_c · A / (r_i + r_j)` with
    /// `A = π r̄²`; tangential spring `k_t = tangential_ratio · k_n`. Against a rigid wall the
    /// length is `r_i` (the wall does not deform).
    Linear {
        /// Contact micro-modulus `E_c`, Pa.
        modulus: f64,
        /// `k_t / k_n` of the Cundall–Strack tangential spring (2/7 matches normal and
        /// tangential periods of a solid sphere).
        tangential_ratio: f64,
    },
    /// Hertz–Mindlin (thesis eq. 2.29): `F_n = 4/3 E* √R* δ^{3/2}`, `k_t = 8 G* √(R* δ)`,
    /// viscoelastic damping `γ = 2 ζ √(k_n(δ) m*)` with `k_n(δ) = 2 E* √(R* δ)`.
    Hertz {
        /// Young's modulus of the particle material, Pa.
        youngs_modulus: f64,
        /// Poisson's ratio of the particle material.
        poisson_ratio: f64,
    },
}

/// Parameters of contacts between unbonded particles and of particle–wall contacts.
#[derive(Clone, Debug, PartialEq)]
pub struct ContactParams {
    /// Normal law.
    pub law: ContactLaw,
    /// Damping ratio ζ of the normal and tangential dashpots: `γ = 2 ζ √(k m*)`.
    pub damping_ratio: f64,
    /// Viscoelastic damping time A, s (Brilliantov et al. 1996, Phys. Rev. E 53:5382): the
    /// dashpots become `γ_n = A k_n(δ)`, `γ_t = A k_t(δ)` instead of coming from ζ. With the
    /// Hertz law this is `F = ρ (δ^{3/2} + (3/2) A √δ δ̇)`, whose restitution falls with the
    /// impact speed as `1 − e ∝ v^{1/5}`; with the linear law it is a constant-γ dashpot.
    pub viscoelastic_time: Option<f64>,
    /// Static Coulomb friction coefficient μ_s (thesis eq. 2.31).
    pub static_friction: f64,
    /// Dynamic (sliding) Coulomb friction coefficient μ_d ≤ μ_s.
    pub dynamic_friction: f64,
    /// `false` (default): the normal force is never attractive, the contact ends when it
    /// reaches zero. `true`: the textbook spring-dashpot that acts while the spheres overlap,
    /// with a pulling dashpot at the end (used to check the classic restitution formula).
    pub allow_attraction: bool,
}

impl Default for ContactParams {
    /// Linear law with the bond default modulus, ζ = 0.1, μ = 0.3.
    fn default() -> Self {
        Self {
            law: ContactLaw::Linear {
                modulus: 210e9,
                tangential_ratio: 2.0 / 7.0,
            },
            damping_ratio: 0.1,
            viscoelastic_time: None,
            static_friction: 0.3,
            dynamic_friction: 0.3,
            allow_attraction: false,
        }
    }
}

/// Engine-wide settings.
#[derive(Clone, Debug, PartialEq)]
pub struct SimParams {
    /// Bond law.
    pub bond: BondParams,
    /// Contact law; `None` switches contacts (and walls) off.
    pub contact: Option<ContactParams>,
    /// Gravitational acceleration, m/s².
    pub gravity: DVec3,
    /// Cundall's non-viscous local damping coefficient α in [0, 1): each force component is
    /// reduced by `α |F| sign(v)`. 0 switches it off; ~0.7 for quasi-static loading.
    pub local_damping: f64,
    /// Density scaling factor for inertia (≥ 1 slows waves, allows larger steps); gravity
    /// still acts on the physical mass.
    pub mass_scale: f64,
    /// Fraction of the critical time step actually used (0.5 by default: the Gershgorin
    /// bound is an upper bound on ω_max, and half of it keeps high-frequency modes accurate).
    pub safety_factor: f64,
    /// Fixed time step, s, overriding the computed one (must not exceed the critical step).
    pub time_step: Option<f64>,
    /// Verlet skin as a fraction of the mean radius.
    pub skin_ratio: f64,
    /// Axis-aligned box, m, that particles must stay in; leaving it is a divergence.
    pub domain: Option<(DVec3, DVec3)>,
    /// A sphere without intact bonds (debris) that leaves `domain` is taken out of the run
    /// instead: held where it is, no longer moved, counted in [`Simulation::lost`](crate::dem::Simulation::lost).
    /// For tests whose fragments may fly off by themselves (a brittle specimen bursting).
    pub lose_escaped_debris: bool,
    /// Largest allowed particle speed, m/s; exceeding it is a divergence (runaway energy).
    pub max_speed: f64,
    /// Reference overlap, as a fraction of R*, at which a Hertz contact's stiffness enters
    /// the time-step bound.
    pub hertz_reference_overlap: f64,
}

impl Default for SimParams {
    fn default() -> Self {
        Self {
            bond: BondParams::default(),
            contact: Some(ContactParams::default()),
            gravity: DVec3::ZERO,
            local_damping: 0.0,
            mass_scale: 1.0,
            safety_factor: 0.5,
            time_step: None,
            skin_ratio: 0.25,
            domain: None,
            lose_escaped_debris: false,
            max_speed: f64::INFINITY,
            hertz_reference_overlap: 0.02,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// With a yield plateau the return mapping lands on the yield surface whether it stays
    /// on the plateau, ends past it or starts past it, and the bond kernel's mapping agrees.
    #[test]
    fn the_return_mapping_crosses_the_yield_plateau_onto_the_surface() {
        let law = BondPlasticity {
            yield_strain: 2e-3,
            tangent_ratio: 0.01,
            saturation_strain: 1.5e-3,
            saturation_scale: 0.03,
            softening_from: 1.0,
            plateau_strain: 0.01,
        };
        assert_eq!(law.yield_strain_at(0.005), law.yield_strain);
        assert_eq!(law.hardening_slope_at(0.005), 0.0);
        let hardening = Hardening::new(&law);
        for alpha in [0.0, 0.004, 0.0099, 0.01, 0.02] {
            for excess in [1e-9, 1e-6, 1e-4, 1e-3, 0.02, 0.05] {
                let trial = law.yield_strain_at(alpha) + excess;
                let delta = law.return_mapping(trial, alpha);
                let residual = trial - delta - law.yield_strain_at(alpha + delta);
                assert!(
                    residual.abs() <= 1e-15,
                    "α {alpha} excess {excess}: Δα {delta:e}, residual {residual:e}"
                );
                if alpha + excess <= law.plateau_strain {
                    // On the plateau the flow takes the excess (to the round-off of `trial`).
                    assert!((delta - excess).abs() <= 4.0 * f64::EPSILON * trial);
                }
                let (kernel, y_new) =
                    hardening.return_to_surface(trial, law.yield_strain_at(alpha), alpha);
                assert_eq!(kernel, delta);
                assert_eq!(y_new, law.yield_strain_at(alpha + delta));
            }
        }
    }

    /// The bond kernel's return mapping (no `exp`: a series and the stored yield strain)
    /// agrees with the exact Newton mapping to round-off for a DEM step's increments, and
    /// hands larger ones to it.
    #[test]
    fn the_exp_free_return_mapping_agrees_with_the_exact_one() {
        let laws = [
            BondPlasticity {
                yield_strain: 1e-3,
                tangent_ratio: 0.1,
                saturation_strain: 0.0,
                saturation_scale: 0.05,
                softening_from: 1.0,
                plateau_strain: 0.0,
            },
            BondPlasticity {
                yield_strain: 1.4e-3,
                tangent_ratio: 0.02,
                saturation_strain: 1.5e-3,
                saturation_scale: 2e-3,
                softening_from: 1.0,
                plateau_strain: 0.0,
            },
            BondPlasticity {
                yield_strain: 1e-7,
                tangent_ratio: 0.1,
                saturation_strain: 1e-3,
                saturation_scale: 0.01,
                softening_from: 1.0,
                plateau_strain: 0.0,
            },
        ];
        for law in laws {
            let hardening = Hardening::new(&law);
            for alpha in [0.0, 1e-5, 1e-3, 0.01, 0.3] {
                let y = law.yield_strain_at(alpha);
                for excess in [1e-15, 1e-10, 1e-7, 1e-5, 1e-4] {
                    let trial = y + excess;
                    let exact = law.return_mapping(trial, alpha);
                    let (delta, y_new, scaled) = hardening.small_step(trial, y, alpha);
                    if scaled > SMALL_STEP {
                        continue;
                    }
                    // Round-off of the yield strain and the Voce height bounds the agreement
                    // from below.
                    let floor = 8.0 * f64::EPSILON * (y + law.saturation_strain);
                    assert!(
                        (delta - exact).abs() <= 1e-12 * exact + floor,
                        "{law:?} α {alpha} excess {excess}: Δα {delta:e}, exact {exact:e}"
                    );
                    let y_exact = law.yield_strain_at(alpha + exact);
                    assert!(
                        (y_new - y_exact).abs() <= floor,
                        "{law:?} α {alpha}: e_y {y_new:e}, exact {y_exact:e}"
                    );
                }
            }
            // A step far beyond the series goes to the exact mapping.
            if hardening.inv_scale > 0.0 {
                let trial = law.yield_strain + 10.0 * law.saturation_scale;
                let (_, _, scaled) = hardening.small_step(trial, law.yield_strain, 0.0);
                assert!(scaled > SMALL_STEP);
                let (delta, y_new) = hardening.return_to_surface(trial, law.yield_strain, 0.0);
                assert_eq!(delta, law.return_mapping(trial, 0.0));
                assert_eq!(y_new, law.yield_strain_at(delta));
            }
        }
    }
}
