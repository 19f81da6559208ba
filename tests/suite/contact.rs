//! Contact law against analytic collision results (thesis eq. 2.20, 2.24–2.27).

use crate::util::{rel, unbonded};
use demcal::dem::{ContactLaw, ContactParams};
use glam::DVec3;
use std::f64::consts::PI;

const R: f64 = 1e-3;
const MODULUS: f64 = 1e9;

/// Head-on collision of two equal spheres; returns (restitution, contact duration in s,
/// ω0 = √(k/m*) in rad/s).
fn head_on(zeta: f64, allow_attraction: bool) -> (f64, f64, f64) {
    let contact = ContactParams {
        law: ContactLaw::Linear {
            modulus: MODULUS,
            tangential_ratio: 2.0 / 7.0,
        },
        damping_ratio: zeta,
        viscoelastic_time: None,
        static_friction: 0.0,
        dynamic_friction: 0.0,
        allow_attraction,
    };
    let gap = 1e-4 * R;
    let pos = [
        DVec3::new(-R - gap, 0.0, 0.0),
        DVec3::new(R + gap, 0.0, 0.0),
    ];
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
        if sim.contacts.output.iter().any(|c| c.force != DVec3::ZERO) {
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
        assert!(
            rel(e, e_expected) < 0.005,
            "ζ={zeta}: e={e}, expected {e_expected}"
        );
        assert!(
            rel(t, t_expected) < 0.01,
            "ζ={zeta}: t={t}, expected {t_expected}"
        );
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
        assert!(
            rel(e, e_expected) < 0.005,
            "ζ={zeta}: e={e}, expected {e_expected}"
        );
        assert!(rel(t, t_star) < 0.01, "ζ={zeta}: t={t}, expected {t_star}");
        // The clamp makes the collision livelier than the textbook law.
        assert!(e > (-PI * zeta / (1.0 - zeta * zeta).sqrt()).exp());
    }
}

#[test]
fn elastic_hertz_collision_lasts_the_hertz_time() {
    // Johnson, Contact Mechanics (1985) §11.4: t = 2.868 (m*² / (R* E*² v))^{1/5} for
    // F = 4/3 E* √R* δ^{3/2}; an undamped collision is perfectly elastic.
    let (youngs, nu) = (2e11, 0.3);
    let contact = ContactParams {
        law: ContactLaw::Hertz {
            youngs_modulus: youngs,
            poisson_ratio: nu,
        },
        damping_ratio: 0.0,
        viscoelastic_time: None,
        static_friction: 0.0,
        dynamic_friction: 0.0,
        allow_attraction: false,
    };
    let pos = [
        DVec3::new(-R * (1.0 + 1e-6), 0.0, 0.0),
        DVec3::new(R * (1.0 + 1e-6), 0.0, 0.0),
    ];
    let mut sim = unbonded(&pos, &[R, R], contact, vec![]);
    let v0 = 0.5;
    sim.particles.velocity[0] = DVec3::new(v0, 0.0, 0.0);
    sim.particles.velocity[1] = DVec3::new(-v0, 0.0, 0.0);
    let m_eff = 0.5 * sim.particles.mass[0];
    let e_star = youngs / (2.0 * (1.0 - nu * nu));
    let r_eff = 0.5 * R;
    let t_expected = 2.868 * (m_eff * m_eff / (r_eff * e_star * e_star * 2.0 * v0)).powf(0.2);
    let dt = t_expected / 4000.0;
    sim.set_time_step(dt);
    let mut in_contact = 0u64;
    for _ in 0..8000 {
        sim.step().unwrap();
        if sim.contacts.output.iter().any(|c| c.force != DVec3::ZERO) {
            in_contact += 1;
        }
    }
    let e = (sim.particles.velocity[1].x - sim.particles.velocity[0].x) / (2.0 * v0);
    let t = in_contact as f64 * dt;
    assert!(
        rel(t, t_expected) < 0.01,
        "t = {t:.4e} s, expected {t_expected:.4e} s"
    );
    assert!(rel(e, 1.0) < 1e-3, "e = {e}");
}

/// Restitution of a head-on collision of two equal spheres at relative speed `2 v0` under
/// Hertz with viscoelastic damping time `a`.
fn viscoelastic_restitution(a: f64, v0: f64, own_step: bool) -> f64 {
    let (youngs, nu) = (2e11, 0.3);
    let contact = ContactParams {
        law: ContactLaw::Hertz {
            youngs_modulus: youngs,
            poisson_ratio: nu,
        },
        damping_ratio: 0.0,
        viscoelastic_time: Some(a),
        static_friction: 0.0,
        dynamic_friction: 0.0,
        allow_attraction: false,
    };
    let pos = [
        DVec3::new(-R * (1.0 + 1e-9), 0.0, 0.0),
        DVec3::new(R * (1.0 + 1e-9), 0.0, 0.0),
    ];
    let mut sim = unbonded(&pos, &[R, R], contact, vec![]);
    sim.particles.velocity[0] = DVec3::new(v0, 0.0, 0.0);
    sim.particles.velocity[1] = DVec3::new(-v0, 0.0, 0.0);
    let m_eff = 0.5 * sim.particles.mass[0];
    let e_star = youngs / (2.0 * (1.0 - nu * nu));
    let t_hertz = 2.868 * (m_eff * m_eff / (0.5 * R * e_star * e_star * 2.0 * v0)).powf(0.2);
    let steps = if own_step {
        // The engine's bound, with the viscoelastic damping in it.
        eprintln!(
            "engine step {:.3e} s, {:.1} steps per Hertz time",
            sim.dt(),
            t_hertz / sim.dt()
        );
        (2.0 * t_hertz / sim.dt()).ceil() as u64
    } else {
        sim.set_time_step(t_hertz / 4000.0);
        8000
    };
    for _ in 0..steps {
        sim.step().unwrap();
    }
    (sim.particles.velocity[1].x - sim.particles.velocity[0].x) / (2.0 * v0)
}

#[test]
fn viscoelastic_hertz_restitution_falls_with_speed_as_the_fifth_root() {
    // Kuwabara & Kono 1987, Brilliantov et al. 1996: with F = ρ (δ^{3/2} + (3/2) A √δ δ̇),
    // 1 − e = C A α^{2/5} v^{1/5} + O(A² v^{2/5}): a tenfold speed raises the loss by 10^{1/5}.
    let a = 2e-8;
    let speeds = [0.01, 0.1, 1.0];
    let loss: Vec<f64> = speeds
        .iter()
        .map(|&v| 1.0 - viscoelastic_restitution(a, v, false))
        .collect();
    eprintln!("viscoelastic Hertz: 1 − e = {loss:?} at v0 = {speeds:?} m/s");
    assert!(loss.iter().all(|l| *l > 1e-3 && *l < 0.05), "{loss:?}");
    for w in loss.windows(2) {
        let ratio = w[1] / w[0];
        assert!(
            rel(ratio, 10f64.powf(0.2)) < 0.02,
            "loss ratio {ratio}, expected 10^(1/5) = {}",
            10f64.powf(0.2)
        );
    }
    // At the engine's own step (the bound with the dashpot's damping in it; about 17 steps
    // per collision here) the collision stays stable and dissipative, and its loss is within
    // the error of so coarse a resolution (10 %).
    let own = 1.0 - viscoelastic_restitution(a, 0.1, true);
    assert!(own > 0.0 && own < 1.0, "1 − e = {own} at the engine's step");
    assert!(
        rel(own, loss[1]) < 0.1,
        "1 − e = {own} at the engine's step, {} fine",
        loss[1]
    );
}
