//! The oblique impact of one sphere on a rigid floor against rigid-body impact theory
//! (Maw, Barber & Fawcett 1976; Walton's sliding limit): sliding throughout above
//! `tan θ = 7 μ (1 + e_n) / 2`, where the centre's tangential velocity drops by
//! `μ (1 + e_n) v_n` and the spin becomes `5 μ (1 + e_n) v_n / (2 R)`; below it the contact
//! point sticks and the tangential spring sets the result. The sliding limit itself is the
//! rigid body's; a compliant contact reaches sliding a little below it.

use crate::util::{rel, STEEL};
use demcal::dem::{ContactLaw, ContactParams, Particles, SimParams, Simulation, Wall};
use demcal::experiment::oblique::{run_oblique, ObliqueResult, ObliqueSpec};
use glam::DVec3;
use std::f64::consts::PI;

const R: f64 = 1e-3;
const MU: f64 = 0.2;
const SPEED: f64 = 1.0;

fn impact(angle_deg: f64) -> ObliqueResult {
    impact_with(angle_deg, MU)
}

fn impact_with(angle_deg: f64, mu: f64) -> ObliqueResult {
    let particles = Particles::from_spheres(&[DVec3::new(0.0, 0.0, 0.01)], &[R], STEEL);
    let params = SimParams {
        contact: Some(ContactParams {
            law: ContactLaw::Linear {
                modulus: 1e9,
                tangential_ratio: 2.0 / 7.0,
            },
            damping_ratio: 0.1,
            viscoelastic_time: None,
            static_friction: mu,
            dynamic_friction: mu,
            allow_attraction: false,
        }),
        gravity: DVec3::ZERO,
        ..SimParams::default()
    };
    let mut sim = Simulation::new(
        particles,
        Default::default(),
        vec![Wall::fixed(DVec3::ZERO, DVec3::Z)],
        params,
    );
    // Many steps per contact: the result is the law's, not the step's.
    let k = 1e9 * PI * R;
    let omega0 = (k / sim.particles.mass[0]).sqrt();
    sim.set_time_step(PI / omega0 / 2000.0);
    run_oblique(&mut sim, &ObliqueSpec::new(SPEED, angle_deg)).unwrap()
}

#[test]
fn a_sliding_impact_loses_mu_one_plus_e_of_its_normal_speed_and_spins_as_theory_says() {
    let e_n = impact(1.0).normal_restitution;
    let limit = (3.5 * MU * (1.0 + e_n)).atan().to_degrees();
    for angle in [limit + 15.0, limit + 30.0, 80.0] {
        let r = impact(angle);
        let (sin, cos) = angle.to_radians().sin_cos();
        let (v_n, v_t) = (SPEED * cos, SPEED * sin);
        let dv_t = v_t * (1.0 - r.tangential_restitution);
        let expected = MU * (1.0 + e_n) * v_n;
        eprintln!(
            "θ = {angle:.1}°: Δv_t = {dv_t:.5} m/s (theory {expected:.5}), spin {:.2} rad/s",
            r.spin_rad_per_s
        );
        assert!(
            rel(r.normal_restitution, e_n) < 1e-3,
            "e_n {}",
            r.normal_restitution
        );
        assert!(
            rel(dv_t, expected) < 0.01,
            "θ = {angle}: Δv_t {dv_t}, theory {expected}"
        );
        let spin = 5.0 * expected / (2.0 * R);
        assert!(
            rel(r.spin_rad_per_s, spin) < 0.01,
            "θ = {angle}: spin {}, theory {spin}",
            r.spin_rad_per_s
        );
        let rebound = (r.tangential_restitution * v_t)
            .atan2(r.normal_restitution * v_n)
            .to_degrees();
        assert!(
            (r.rebound_angle_deg - rebound).abs() < 1e-9,
            "rebound {} against {rebound}",
            r.rebound_angle_deg
        );
    }
}

#[test]
fn below_the_sliding_limit_the_contact_sticks_and_loses_less_than_sliding_would() {
    let e_n = impact(1.0).normal_restitution;
    let limit = (3.5 * MU * (1.0 + e_n)).atan().to_degrees();
    for angle in [0.3 * limit, 0.5 * limit] {
        let r = impact(angle);
        let (sin, cos) = angle.to_radians().sin_cos();
        let dv_t = SPEED * sin * (1.0 - r.tangential_restitution);
        let sliding = MU * (1.0 + e_n) * SPEED * cos;
        eprintln!(
            "θ = {angle:.1}°: Δv_t = {dv_t:.5} m/s, sliding would take {sliding:.5}; e_t {:.4}",
            r.tangential_restitution
        );
        assert!(
            dv_t < 0.9 * sliding,
            "θ = {angle}: Δv_t {dv_t} against sliding {sliding}"
        );
        // Angular momentum about the contact point is kept by a tangential force there.
        let spin = 5.0 * dv_t / (2.0 * R);
        assert!(rel(r.spin_rad_per_s, spin) < 0.01);
    }
}

#[test]
fn sliding_throughout_begins_where_rigid_body_theory_puts_it() {
    // Scan the impact angle in half degrees for the first at which the tangential loss is
    // the sliding one to 0.5 %.
    let e_n = impact(1.0).normal_restitution;
    let theory = (3.5 * MU * (1.0 + e_n)).atan().to_degrees();
    let sliding_from = (20..=170)
        .map(|k| 0.5 * k as f64)
        .find(|&angle| {
            let r = impact(angle);
            let (sin, cos) = angle.to_radians().sin_cos();
            let dv_t = SPEED * sin * (1.0 - r.tangential_restitution);
            rel(dv_t, MU * (1.0 + e_n) * SPEED * cos) < 0.005
        })
        .expect("sliding at some angle");
    eprintln!("sliding from {sliding_from}°, rigid-body theory {theory:.2}°");
    // The rigid-body limit ignores the tangential spring; with k_t/k_n = 2/7 the contact
    // point slides throughout from 48.5°, 2.2° below it (μ = 0.2, ζ = 0.1).
    assert!(sliding_from <= theory && theory - sliding_from < 3.0);
}

/// The outcome is continuous in the friction coefficient. With dashpots on both springs the
/// tangential force at the first touch is the dashpots' alone, `γ_t v_t` against a normal
/// `γ_n v_n`, so below `μ = (γ_t/γ_n) tan θ = √(k_t/k_n) tan θ` the contact slides in its
/// first step and above it sticks. A slide must leave in the spring only its own share of
/// the limited force, not the dashpot's; storing the whole force in the spring made the
/// tangential restitution jump by 0.14 at that μ (0.4065 below, 0.5467 above).
#[test]
fn the_tangential_restitution_is_continuous_in_mu_where_the_first_touch_starts_to_slide() {
    let angle = 20.0_f64;
    let onset = (2.0_f64 / 7.0).sqrt() * angle.to_radians().tan();
    let mus: Vec<f64> = (-10..=10).map(|k| onset + 0.0025 * k as f64).collect();
    let e_t: Vec<f64> = mus
        .iter()
        .map(|&mu| impact_with(angle, mu).tangential_restitution)
        .collect();
    let largest = e_t
        .windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .fold(0.0, f64::max);
    eprintln!("onset of sliding at the first touch μ = {onset:.4}; e_t {e_t:.4?}; largest step {largest:.4}");
    // Away from the onset e_t changes by about 0.004 per step of 0.0025 in μ.
    assert!(
        largest < 0.01,
        "e_t jumps by {largest} between neighbouring μ"
    );
}
