//! Oblique impact of a sphere on a wall with Coulomb friction (thesis eq. 2.24, 2.31): the
//! tangential force never exceeds μ|F_n|; the contact slides throughout when
//! v_t > (7/2) μ (1 + e) v_n (rigid-body impact of a solid sphere) and sticks otherwise.

use crate::util::{rel, unbonded};
use demcal::dem::{ContactLaw, ContactParams, Wall};
use glam::DVec3;

const R: f64 = 1e-3;
const MU: f64 = 0.3;

struct Impact {
    restitution: f64,
    tangential_change: f64,
    spin: f64,
    sticking_steps: usize,
    sliding_steps: usize,
    worst_ratio: f64,
}

fn impact(vn: f64, vt: f64) -> Impact {
    let contact = ContactParams {
        law: ContactLaw::Linear {
            modulus: 1e9,
            tangential_ratio: 2.0 / 7.0,
        },
        damping_ratio: 0.1,
        viscoelastic_time: None,
        static_friction: MU,
        dynamic_friction: MU,
        allow_attraction: false,
    };
    let floor = Wall::fixed(DVec3::ZERO, DVec3::Z);
    let mut sim = unbonded(
        &[DVec3::new(0.0, 0.0, R * 1.0001)],
        &[R],
        contact,
        vec![floor],
    );
    sim.particles.velocity[0] = DVec3::new(vt, 0.0, -vn);
    let k = 1e9 * std::f64::consts::PI * R;
    let omega = (k / sim.particles.mass[0]).sqrt();
    sim.set_time_step(std::f64::consts::PI / omega / 2000.0);
    let (mut sticking_steps, mut sliding_steps, mut worst_ratio) = (0, 0, 0.0f64);
    for _ in 0..20_000 {
        sim.step().unwrap();
        let c = sim.wall_contact(0, 0);
        let f_n = c.force.z;
        let f_t = c.tangential_force.length();
        if f_n > 0.0 {
            worst_ratio = worst_ratio.max(f_t / (MU * f_n));
            if f_t < (1.0 - 1e-6) * MU * f_n {
                sticking_steps += 1;
            } else {
                sliding_steps += 1;
            }
        }
    }
    // The wall pass has its own entry in the pass times (it was once counted nowhere).
    assert!(sim.pass_times().walls > 0.0);
    let v = sim.particles.velocity[0];
    Impact {
        restitution: v.z / vn,
        tangential_change: vt - v.x,
        spin: sim.particles.angular_velocity[0].y,
        sticking_steps,
        sliding_steps,
        worst_ratio,
    }
}

#[test]
fn coulomb_limit_holds_and_regimes_fall_where_theory_puts_them() {
    let vn = 0.1;
    // Restitution of this contact, from a head-on impact.
    let e = impact(vn, 0.0).restitution;
    let threshold = 3.5 * MU * (1.0 + e) * vn;

    let sliding = impact(vn, 3.0 * threshold);
    assert!(
        sliding.worst_ratio <= 1.0 + 1e-9,
        "|F_t|/μF_n = {}",
        sliding.worst_ratio
    );
    assert_eq!(
        sliding.sticking_steps, 0,
        "sliding throughout above the threshold"
    );
    // Sliding impulse: Δv_t = μ (1 + e) v_n, spin ω = (5/2) μ (1 + e) v_n / r.
    assert!(
        rel(sliding.tangential_change, MU * (1.0 + e) * vn) < 0.01,
        "Δv_t = {}",
        sliding.tangential_change
    );
    assert!(
        rel(sliding.spin, 2.5 * MU * (1.0 + e) * vn / R) < 0.01,
        "ω = {}",
        sliding.spin
    );

    let sticking = impact(vn, 0.3 * threshold);
    assert!(
        sticking.worst_ratio <= 1.0 + 1e-9,
        "|F_t|/μF_n = {}",
        sticking.worst_ratio
    );
    assert!(
        sticking.sticking_steps > sticking.sliding_steps,
        "mostly sticking below the threshold: {} stick, {} slide",
        sticking.sticking_steps,
        sticking.sliding_steps
    );
    assert!(sticking.tangential_change < 0.9 * MU * (1.0 + e) * vn);
    eprintln!("friction: e = {e:.4}, threshold v_t = {threshold:.4} m/s; sliding Δv_t = {:.5} (theory {:.5}); sticking steps {} / sliding {}", sliding.tangential_change, MU * (1.0 + e) * vn, sticking.sticking_steps, sticking.sliding_steps);
}
