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
    /// Optional shear strength, Pa: a bond breaks when `|F_s| / A` exceeds it.
    pub shear_strength: Option<f64>,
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
            shear_strength: None,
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
            max_speed: f64::INFINITY,
            hertz_reference_overlap: 0.02,
        }
    }
}
