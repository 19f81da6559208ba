//! Contact law against analytic collision results (seed eq. 2.20, 2.24–2.27).

use crate::util::{rel, unbonded};
use demcal::dem::{ContactLaw, ContactParams, Wall};
use glam::DVec3;
use std::f64::consts::PI;

const R: f64 = 1e-3;
const MODULUS: f64 = 1e9;

/// Head-on collision of two equal spheres; returns (restitution, contact duration in s,
/// ω0 = √(k/m*) in rad/s).
fn head_on(zeta: f64, allow_attraction: bool) -> (f64, f64, f64) {
    let contact = ContactParams {
        law: ContactLaw::Linear { modulus: MODULUS, tangential_ratio: 2.0 / 7.0 },
        damping_ratio: zeta,
        static_friction: 0.0,
        dynamic_friction: 0.0,
        allow_attraction,
    };
    let gap = 1e-4 * R;
    let pos = [DVec3::new(-R - gap, 0.0, 0.0), DVec3::new(R + gap, 0.0, 0.0)];
    let mut sim = unbonded(&pos, &[R, R], contact, vec![]);
    let v0 = 0.1;
    sim.particles.velocity[0] = DVec3::new(v0, 0.0, 0.0);
    sim.particles.velocity[1] = DVec3::new(-v0, 0.0, 0.0);
    let k = MODULUS * PI * R * R / (2.0 * R);
    let m_eff = 0.5 * sim.particles.mass[0];
    let omega0 = (k / m_eff).sqrt();
    let dt = PI / omega0 / 4000.0;
    sim.set_time_step(dt);
    let mut in_contact = 0u64;
    for _ in 0..20_000 {
        sim.step().unwrap();
        if sim.particles.force[0] != DVec3::ZERO {
            in_contact += 1;
        }
    }
    let v_after = sim.particles.velocity[1].x - sim.particles.velocity[0].x;
    (v_after / (2.0 * v0), in_contact as f64 * dt, omega0)
}

#[test]
fn textbook_spring_dashpot_matches_classic_restitution_and_duration() {
    for zeta in [0.05, 0.2, 0.5] {
        let (e, t, omega0) = head_on(zeta, true);
        let e_expected = (-PI * zeta / (1.0 - zeta * zeta).sqrt()).exp();
        let beta = zeta * omega0;
        let t_expected = PI / (omega0 * omega0 - beta * beta).sqrt();
        assert!(rel(e, e_expected) < 0.005, "ζ={zeta}: e={e}, expected {e_expected}");
        assert!(rel(t, t_expected) < 0.01, "ζ={zeta}: t={t}, expected {t_expected}");
    }
}

#[test]
fn non_attractive_dashpot_ends_when_force_vanishes() {
    // With F_n ≥ 0 the collision ends when kδ + γδ' reaches zero, before δ does
    // (Schwager & Pöschel 2007): ω_d t* = π − atan(2βω_d / (ω0² − 2β²)).
    for zeta in [0.05, 0.2, 0.5] {
        let (e, t, omega0) = head_on(zeta, false);
        let beta = zeta * omega0;
        let wd = (omega0 * omega0 - beta * beta).sqrt();
        let phase = PI - (2.0 * beta * wd / (omega0 * omega0 - 2.0 * beta * beta)).atan();
        let t_star = phase / wd;
        let e_expected = -(-beta * t_star).exp() * (wd * phase.cos() - beta * phase.sin()) / wd;
        assert!(rel(e, e_expected) < 0.005, "ζ={zeta}: e={e}, expected {e_expected}");
        assert!(rel(t, t_star) < 0.01, "ζ={zeta}: t={t}, expected {t_star}");
        // The clamp makes the collision livelier than the textbook law.
        assert!(e > (-PI * zeta / (1.0 - zeta * zeta).sqrt()).exp());
    }
}
