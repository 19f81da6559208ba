//! How tight is the time-step bound on a random packing? Runs an undamped bonded body at
//! increasing multiples of the Gershgorin critical step and prints where it starts to diverge.
//! `cargo run --release --example stability_margin`
use demcal::dem::{BondParams, Bonds, Particles, SimParams, Simulation};
use demcal::specimen::packing::{pack, PackSpec};
use demcal::util::Rng;
use glam::DVec3;

fn main() {
    let p = pack(&PackSpec {
        particles: 1000,
        mean_radius: 1e-3,
        seed: 2,
        ..PackSpec::default()
    })
    .unwrap();
    let particles = Particles::from_spheres(&p.positions, &p.radii, 7850.0);
    for shear_ratio in [0.0, 0.5, 1.0] {
        let bond = BondParams {
            shear_ratio,
            damping_ratio: 0.0,
            max_strain: f64::INFINITY,
            ..BondParams::default()
        };
        let bonds = Bonds::within_search_radius(&particles, &bond, 1.2);
        let params = SimParams {
            bond,
            contact: None,
            ..SimParams::default()
        };
        let base = Simulation::new(particles.clone(), bonds, vec![], params);
        let critical = base.time_step().critical_s;
        let mut first_unstable = None;
        for k in 0..40 {
            let factor = 1.0 + 0.05 * k as f64;
            let mut sim = Simulation::new(
                base.particles.clone(),
                base.bonds.clone(),
                vec![],
                base.params().clone(),
            );
            let mut rng = Rng::new(1);
            for v in sim.particles.velocity.iter_mut() {
                *v = DVec3::new(rng.normal(), rng.normal(), rng.normal()) * 1e-3;
            }
            sim.set_time_step(factor * critical);
            let v0 = 1e-3;
            let ok = sim.run(20_000).is_ok()
                && sim
                    .particles
                    .velocity
                    .iter()
                    .all(|v| v.length() < 100.0 * v0);
            if !ok {
                first_unstable = Some(factor);
                break;
            }
        }
        println!(
            "κ = {shear_ratio}: bound {critical:.4e} s ({}), first unstable multiple {:?}",
            base.time_step().limited_by,
            first_unstable
        );
    }
}
