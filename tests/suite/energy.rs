//! Energy conservation of an undamped bonded body and tightness of the stability bound.

use crate::util::STEEL;
use demcal::dem::{BondParams, Bonds, Divergence, Particles, SimParams, Simulation};
use demcal::specimen::lattice::{lattice_positions, LatticeKind};
use demcal::specimen::packing::{pack, PackSpec};
use demcal::util::Rng;
use glam::DVec3;

fn undamped(shear_ratio: f64) -> BondParams {
    BondParams {
        micro_modulus: 1e9,
        compression_ratio: 1.0,
        shear_ratio,
        damping_ratio: 0.0,
        max_strain: f64::INFINITY,
        strength: None,
        ..BondParams::default()
    }
}

/// Random small velocities with zero total momentum.
fn shake(sim: &mut Simulation, speed: f64, seed: u64) {
    let mut rng = Rng::new(seed);
    let n = sim.particles.len();
    for i in 0..n {
        sim.particles.velocity[i] = DVec3::new(rng.normal(), rng.normal(), rng.normal()) * speed;
        sim.particles.angular_velocity[i] = DVec3::new(rng.normal(), rng.normal(), rng.normal())
            * (speed / sim.particles.radius[i]);
    }
    let mean = sim
        .particles
        .velocity
        .iter()
        .fold(DVec3::ZERO, |a, v| a + *v)
        / n as f64;
    for v in sim.particles.velocity.iter_mut() {
        *v -= mean;
    }
}

#[test]
fn undamped_random_body_conserves_energy_at_the_default_step() {
    let p = pack(&PackSpec {
        particles: 600,
        mean_radius: 1e-3,
        seed: 11,
        ..PackSpec::default()
    })
    .unwrap();
    let particles = Particles::from_spheres(&p.positions, &p.radii, STEEL);
    let bond = undamped(0.5);
    let bonds = Bonds::within_search_radius(&particles, &bond, 1.2);
    let params = SimParams {
        bond,
        contact: None,
        ..SimParams::default()
    };
    let mut sim = Simulation::new(particles, bonds, vec![], params);
    assert_eq!(sim.time_step().safety_factor, 0.5);
    shake(&mut sim, 1e-3, 5);
    sim.track_energy(true);
    let mut energies = Vec::new();
    for _ in 0..10_000 {
        sim.step().unwrap();
        energies.push(sim.energy().unwrap().total());
    }
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    let first = mean(&energies[..1000]);
    let last = mean(&energies[9000..]);
    let drift = (last - first).abs() / first;
    let spread = energies.iter().cloned().fold(f64::MIN, f64::max)
        / energies.iter().cloned().fold(f64::MAX, f64::min)
        - 1.0;
    eprintln!("energy drift over 1e4 steps: {drift:.3e} (max/min − 1 = {spread:.3e})");
    assert!(drift < 1e-4, "relative energy drift {drift:.3e}");
}

#[test]
fn the_stability_bound_is_tight() {
    // Simple cubic lattice, normal springs: the Gershgorin bound equals the zig-zag mode.
    let r = 1e-3;
    let pos = lattice_positions(LatticeKind::Sc, [6, 6, 6], r);
    let particles = Particles::from_spheres(&pos, &vec![r; pos.len()], STEEL);
    let bond = undamped(0.0);
    let bonds = Bonds::within_search_radius(&particles, &bond, 1.05);
    let params = SimParams {
        bond,
        contact: None,
        ..SimParams::default()
    };
    let make = || {
        let mut sim = Simulation::new(particles.clone(), bonds.clone(), vec![], params.clone());
        shake(&mut sim, 1e-3, 9);
        sim
    };
    let critical = make().time_step().critical_s;
    let k = 1e9 * std::f64::consts::PI * r / 2.0;
    let omega_zigzag = (4.0 * k / particles.mass[0]).sqrt();
    assert!(
        (critical * omega_zigzag / 2.0 - 1.0).abs() < 1e-9,
        "bound {critical} vs 2/ω = {}",
        2.0 / omega_zigzag
    );

    let mut over = make();
    over.set_time_step(1.2 * critical);
    let blew_up = over.run(10_000).is_err();
    assert!(blew_up, "a run at 1.2× the bound must diverge");

    // Just below the bound the same run stays bounded (no growth of the zig-zag mode).
    let mut under = make();
    under.set_time_step(0.95 * critical);
    let v0 = under
        .particles
        .velocity
        .iter()
        .map(|v| v.length())
        .fold(0.0, f64::max);
    under.run(10_000).unwrap();
    let v1 = under
        .particles
        .velocity
        .iter()
        .map(|v| v.length())
        .fold(0.0, f64::max);
    assert!(
        v1 < 10.0 * v0,
        "0.95× the bound stays bounded: max speed {v0:.3e} → {v1:.3e} m/s"
    );
}

/// Two free 1 mm steel spheres 5 mm apart, no bonds, no contacts, the second moving along
/// +x at `speed` m/s, time step 1 µs, under `params`.
fn two_loose_spheres(speed: f64, params: SimParams) -> Simulation {
    let r = 1e-3;
    let pos = [DVec3::ZERO, DVec3::new(5.0 * r, 0.0, 0.0)];
    let particles = Particles::from_spheres(&pos, &[r, r], STEEL);
    let mut sim = Simulation::new(
        particles,
        Bonds::default(),
        vec![],
        SimParams {
            contact: None,
            ..params
        },
    );
    sim.particles.velocity[1] = DVec3::new(speed, 0.0, 0.0);
    sim.set_time_step(1e-6);
    sim
}

#[test]
fn a_sphere_leaving_the_domain_stops_the_run_in_the_step_it_crosses_naming_it() {
    // The box ends at x = 10 mm; the sphere starts at 5 mm at 1 m/s: it crosses in step 5000.
    let edge = 1e-2;
    let domain = Some((DVec3::splat(-edge), DVec3::splat(edge)));
    let mut sim = two_loose_spheres(
        1.0,
        SimParams {
            domain,
            ..SimParams::default()
        },
    );
    let stop = (0..10_000)
        .find_map(|_| sim.step().err())
        .expect("the sphere leaves the box");
    match stop.reason {
        Divergence::Escaped { particle, position } => {
            assert_eq!(particle, 1);
            assert!(
                position[0] > edge && position[0] < edge + 2e-6,
                "{position:?}"
            );
        }
        other => panic!("stopped for {other}"),
    }
    assert!((4_999..=5_001).contains(&stop.step), "step {}", stop.step);
}

/// Where the test lets debris leave, a sphere without bonds that crosses the box is taken
/// out of the run (held there, counted) and the run goes on; a bonded sphere that crosses
/// it still stops the run.
#[test]
fn debris_leaving_the_domain_is_taken_out_of_the_run_where_allowed_and_a_bonded_sphere_is_not() {
    let edge = 1e-2;
    let params = SimParams {
        domain: Some((DVec3::splat(-edge), DVec3::splat(edge))),
        lose_escaped_debris: true,
        ..SimParams::default()
    };
    let mut sim = two_loose_spheres(1.0, params.clone());
    for _ in 0..10_000 {
        sim.step()
            .expect("debris leaving the box does not stop the run");
    }
    assert_eq!(sim.lost(), &[1]);
    let x = sim.particles.position[1].x;
    assert!(x > edge && x < edge + 2e-6, "held where it left: {x}");
    assert_eq!(sim.particles.velocity[1], DVec3::ZERO);

    // Two bonded spheres flying off together: not debris.
    let r = 1e-3;
    let pos = [DVec3::new(7.0 * r, 0.0, 0.0), DVec3::new(9.0 * r, 0.0, 0.0)];
    let particles = Particles::from_spheres(&pos, &[r, r], STEEL);
    let bond = BondParams {
        max_strain: f64::INFINITY,
        ..BondParams::default()
    };
    let bonds = Bonds::within_search_radius(&particles, &bond, 1.05);
    assert_eq!(bonds.len(), 1);
    let mut sim = Simulation::new(
        particles,
        bonds,
        vec![],
        SimParams {
            bond,
            contact: None,
            ..params
        },
    );
    for v in sim.particles.velocity.iter_mut() {
        *v = DVec3::new(1.0, 0.0, 0.0);
    }
    let stop = (0..100_000)
        .find_map(|_| sim.step().err())
        .expect("the bonded pair leaves the box");
    assert!(
        matches!(stop.reason, Divergence::Escaped { particle: 1, .. }),
        "{}",
        stop.reason
    );
    assert!(sim.lost().is_empty());
}

#[test]
fn a_sphere_faster_than_the_limit_stops_the_run_and_a_non_finite_one_is_named() {
    let mut sim = two_loose_spheres(
        3.0,
        SimParams {
            max_speed: 2.0,
            ..SimParams::default()
        },
    );
    match sim.step().map_err(|e| e.reason) {
        Err(Divergence::Runaway {
            particle, speed, ..
        }) => assert_eq!((particle, speed), (1, 3.0)),
        other => panic!("{other:?}"),
    }
    let mut sim = two_loose_spheres(f64::NAN, SimParams::default());
    match sim.step().map_err(|e| e.reason) {
        Err(Divergence::NonFinite { particle }) => assert_eq!(particle, 1),
        other => panic!("{other:?}"),
    }
}
