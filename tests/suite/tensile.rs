//! The tensile test and its sensors against analytic expectations.

use crate::util::{bonded, rel};
use demcal::dem::BondParams;
use demcal::experiment::clamps::Loading;
use demcal::experiment::sensors::ForcePlane;
use demcal::experiment::tensile::{run_tensile, TensileSpec};
use demcal::specimen::lattice::{lattice_positions, LatticeKind};
use demcal::specimen::packing::{pack, PackSpec};
use glam::DVec3;
use std::f64::consts::PI;

fn centred(mut pos: Vec<DVec3>) -> Vec<DVec3> {
    let (lo, hi) = demcal::util::bounding_box(&pos);
    let c = 0.5 * (lo + hi);
    pos.iter_mut().for_each(|p| *p -= c);
    pos
}

fn elastic(micro_modulus: f64, shear_ratio: f64) -> BondParams {
    BondParams {
        micro_modulus,
        shear_ratio,
        damping_ratio: 0.1,
        max_strain: f64::INFINITY,
        ..BondParams::default()
    }
}

fn spec(r: f64, area: f64, gauge_length: f64, sensors: Vec<f64>, velocity: f64) -> TensileSpec {
    TensileSpec {
        clamp_length: 1.5 * r,
        gauge_length,
        area,
        sensors,
        modulus_window: Some((0.1, 1.0)),
        loading: Loading {
            velocity: DVec3::new(0.0, 0.0, velocity),
            ramp_time: 0.0,
            sample_every: 20,
            max_steps: 2_000_000,
            stop_fraction: 0.5,
            max_strain: 2e-4,
            frames: None,
            later: None,
        },
    }
}

#[test]
fn lattice_bar_modulus_and_sensor_agreement() {
    let r = 1e-3;
    let (nx, nz) = (4usize, 24usize);
    let pos = centred(lattice_positions(LatticeKind::Sc, [nx, nx, nz], r));
    let mut sim = bonded(
        &pos,
        &vec![r; pos.len()],
        elastic(1e9, 0.0),
        1.05,
        None,
        0.7,
    );
    let area = (nx as f64 * 2.0 * r).powi(2);
    // Planes between layers: gauge centre, near the ends of the gauge, close to a clamp.
    let sensors = vec![0.0, 8.0 * r, -8.0 * r, 18.0 * r];
    // Slow enough for ~100 wave transits, with a ramp so that no shock wave starts.
    let mut s = spec(r, area, 14.0 * r, sensors, 0.002);
    s.loading.ramp_time = 1e-3;
    let result = run_tensile(&mut sim, &s).unwrap();
    let expected = 1e9 * PI * r * r / (2.0 * r) / (2.0 * r);
    let props = &result.properties;
    let last = result.curve.last().unwrap();
    let spread = last
        .forces_n
        .iter()
        .map(|f| rel(*f, last.forces_n[0]))
        .fold(0.0, f64::max);
    eprintln!(
        "tensile sc: E = {:.5e} (k_t/2r = {expected:.5e}), sensor spread {spread:.2e}, ν = {:.2e}",
        props.youngs_modulus_pa, props.poisson_ratio
    );
    assert!(
        rel(props.youngs_modulus_pa, expected) < 0.01,
        "E = {}",
        props.youngs_modulus_pa
    );
    assert!(spread < 0.01, "sensors {:?}", last.forces_n);
    assert!(props.poisson_ratio.abs() < 0.01);
    assert!(props.rp02_pa.is_none(), "a linear lattice does not yield");
}

fn random_bar(seed: u64) -> (Vec<DVec3>, Vec<f64>) {
    let p = pack(&PackSpec {
        particles: 1500,
        mean_radius: 1e-3,
        seed,
        aspect: [1.0, 1.0, 4.0],
        ..PackSpec::default()
    })
    .unwrap();
    (centred(p.positions), p.radii)
}

#[test]
fn sensors_read_zero_at_rest_and_the_clamp_load_under_load() {
    let (pos, rad) = random_bar(8);
    let mut sim = bonded(&pos, &rad, elastic(1e9, 0.5), 1.2, None, 0.7);
    sim.run(10).unwrap();
    for z in [-5e-3, 0.0, 4e-3] {
        assert_eq!(
            ForcePlane::z(z).read(&sim),
            DVec3::ZERO,
            "a body at rest carries no force"
        );
    }
    // Clamp and stretch, hold, and compare each plane with the reaction on the top clamp.
    let zmax = sim
        .particles
        .position
        .iter()
        .map(|p| p.z)
        .fold(f64::MIN, f64::max);
    let zmin = -zmax;
    for i in 0..sim.particles.len() {
        let z = sim.particles.position[i].z;
        if z < zmin + 2e-3 {
            sim.set_group(i, 1);
        } else if z > zmax - 2e-3 {
            sim.set_group(i, 2);
        }
    }
    sim.recompute_time_step();
    sim.set_group_velocity(2, DVec3::new(0.0, 0.0, 0.01));
    sim.run(3000).unwrap();
    sim.set_group_velocity(2, DVec3::ZERO);
    sim.run(20000).unwrap();
    let reaction: f64 = (0..sim.particles.len())
        .filter(|&i| sim.particles.group[i] == 2)
        .map(|i| -sim.net_load(i).0.z)
        .sum();
    assert!(reaction > 0.0);
    for z in [-5e-3, 0.0, 4e-3] {
        let f = ForcePlane::z(z).read(&sim).z;
        assert!(
            rel(f, reaction) < 0.005,
            "plane at {z}: {f} N, clamp {reaction} N"
        );
    }
}

#[test]
fn random_bar_modulus_scales_with_the_micro_modulus_and_is_quasi_static() {
    let (pos, rad) = random_bar(9);
    let run = |micro_modulus: f64, velocity: f64| {
        let mut sim = bonded(&pos, &rad, elastic(micro_modulus, 0.5), 1.2, None, 0.7);
        let side = 2.0 * pos.iter().map(|p| p.x).fold(f64::MIN, f64::max);
        let area = side * side;
        let s = spec(1e-3, area, 10e-3, vec![0.0, 6e-3, -6e-3], velocity);
        run_tensile(&mut sim, &s).unwrap().properties
    };
    let base = run(1e9, 0.02);
    let stiff = run(2e9, 0.02);
    let slow = run(1e9, 0.01);
    let ratio = stiff.youngs_modulus_pa / base.youngs_modulus_pa;
    let rate = slow.youngs_modulus_pa / base.youngs_modulus_pa;
    eprintln!(
        "random bar: E = {:.4e} Pa = {:.3} E_b, doubled E_b ratio {ratio:.4}, half speed ratio {rate:.4}, ν = {:.3}, sensor disagreement {:.3}",
        base.youngs_modulus_pa,
        base.youngs_modulus_pa / 1e9,
        base.poisson_ratio,
        base.sensor_disagreement
    );
    assert!(rel(ratio, 2.0) < 0.005, "E ratio {ratio}");
    assert!(
        rel(rate, 1.0) < 0.02,
        "E changed by {rate} when the pull was halved"
    );
    assert!(base.quasi_static);
}

fn bar_test(
    pos: &[DVec3],
    rad: &[f64],
    bond: BondParams,
    velocity: f64,
    max_strain: f64,
) -> demcal::experiment::tensile::TensileResult {
    let mut sim = bonded(
        pos,
        rad,
        bond,
        1.2,
        Some(demcal::dem::ContactParams::default()),
        0.7,
    );
    let side = 2.0 * pos.iter().map(|p| p.x).fold(f64::MIN, f64::max);
    let r_mean = rad.iter().sum::<f64>() / rad.len() as f64;
    let mut s = spec(r_mean, side * side, 10e-3, vec![0.0, 6e-3, -6e-3], velocity);
    s.clamp_length = 2e-3;
    s.loading.max_strain = max_strain;
    s.loading.ramp_time = 1e-3;
    run_tensile(&mut sim, &s).unwrap()
}

#[test]
fn strength_scales_with_the_bond_strain_limit() {
    let (pos, rad) = random_bar(10);
    let bond = |max_strain| BondParams {
        micro_modulus: 1e9,
        shear_ratio: 0.5,
        damping_ratio: 0.1,
        max_strain,
        ..BondParams::default()
    };
    let a = bar_test(&pos, &rad, bond(0.002), 0.02, 0.05);
    let b = bar_test(&pos, &rad, bond(0.004), 0.02, 0.05);
    assert!(a.fractured && b.fractured, "both bars break");
    let ratio = b.properties.tensile_strength_pa / a.properties.tensile_strength_pa;
    eprintln!(
        "strength: Rm = {:.4e} Pa at ε_max 0.002, ratio {ratio:.4} at twice ε_max; {} steps",
        a.properties.tensile_strength_pa, a.steps
    );
    assert!(rel(ratio, 2.0) < 0.02, "Rm ratio {ratio}");
}

#[test]
fn the_micro_modulus_is_scale_free() {
    // The same bar with r̄ and r̄/1.5 (3.375× the spheres).
    let coarse = pack(&PackSpec {
        particles: 1500,
        mean_radius: 1e-3,
        seed: 12,
        aspect: [1.0, 1.0, 4.0],
        ..PackSpec::default()
    })
    .unwrap();
    let fine = pack(&PackSpec {
        particles: 5063,
        mean_radius: 1e-3 / 1.5,
        seed: 12,
        aspect: [1.0, 1.0, 4.0],
        ..PackSpec::default()
    })
    .unwrap();
    let bond = elastic(1e9, 0.5);
    let e = |p: demcal::specimen::packing::Packing| {
        bar_test(&centred(p.positions), &p.radii, bond.clone(), 0.02, 3e-4)
            .properties
            .youngs_modulus_pa
    };
    let (ec, ef) = (e(coarse), e(fine));
    eprintln!(
        "scale: E(r̄) = {ec:.4e} Pa, E(r̄/1.5) = {ef:.4e} Pa, ratio {:.4}",
        ef / ec
    );
    assert!(rel(ef, ec) < 0.05, "E {ec} vs {ef}");
}

/// A bonded simple-cubic block of spheres of 1 mm, `cells` spheres along each axis, centred
/// on the origin: its reference positions and its simulation.
fn simple_cubic_block(cells: [usize; 3]) -> (Vec<DVec3>, demcal::dem::Simulation) {
    let r = 1e-3;
    let pos = centred(lattice_positions(LatticeKind::Sc, cells, r));
    let sim = bonded(
        &pos,
        &vec![r; pos.len()],
        elastic(1e11, 0.5),
        1.1,
        None,
        0.0,
    );
    (pos, sim)
}

#[test]
fn the_affine_strain_of_a_set_reads_a_stretch_and_not_a_turn() {
    // A simple-cubic block (positions set, no step) stretched by -1e-3 along z and +2e-4
    // across, then turned by 5e-3 rad about y and moved: the Green–Lagrange strain of the
    // fit is the stretch's, ½((1 + ε)² − 1), to round-off, whatever the turn; the radial fit
    // about the set's axis reads the turn as well.
    use demcal::experiment::sensors::DisplacementSensor;
    let (pos, mut sim) = simple_cubic_block([6, 6, 10]);
    let sensor = DisplacementSensor::new(&sim, (0..pos.len()).collect());
    let (axial, lateral, turn) = (-1e-3, 2e-4, 5e-3_f64);
    let rotation = glam::DMat3::from_rotation_y(turn);
    for (x, x0) in sim.particles.position.iter_mut().zip(&pos) {
        let stretched = DVec3::new(
            x0.x * (1.0 + lateral),
            x0.y * (1.0 + lateral),
            x0.z * (1.0 + axial),
        );
        *x = rotation * stretched + DVec3::new(1e-4, -2e-4, 3e-4);
    }
    let e = sensor.strain_of_the_set(&sim);
    let green = |s: f64| 0.5 * ((1.0 + s) * (1.0 + s) - 1.0);
    for (got, want) in [
        (e.col(0).x, green(lateral)),
        (e.col(1).y, green(lateral)),
        (e.col(2).z, green(axial)),
        (e.col(0).z, 0.0),
        (e.col(1).z, 0.0),
        (e.col(0).y, 0.0),
    ] {
        assert!((got - want).abs() < 1e-12, "{e:?}");
    }
    // The turn moves the top of the block sideways by up to 5e-3 × 5 mm.
    let radial = sensor.lateral_strain(&sim, DVec3::ZERO);
    assert!((radial - lateral).abs() > 1e-7, "{radial}");
}

#[test]
fn a_sphere_that_has_lost_every_bond_is_left_out_of_the_displacement_sensors() {
    // A simple-cubic block stretched laterally by a uniform 1e-3 (positions set, no step):
    // its sensor over every sphere reads that strain. A sphere whose bonds have all broken
    // and that has flown 0.5 m away is debris; the sensor leaves it out and still reads
    // 1e-3, and a mean displacement of the order of one sphere's 1e-3 strain share (not the
    // 3.5 mm the debris would add).
    use demcal::experiment::sensors::DisplacementSensor;
    let (pos, mut sim) = simple_cubic_block([6, 6, 4]);
    let all: Vec<usize> = (0..pos.len()).collect();
    let sensor = DisplacementSensor::new(&sim, all);
    for (x, x0) in sim.particles.position.iter_mut().zip(&pos) {
        *x = DVec3::new(x0.x * 1.001, x0.y * 1.001, x0.z);
    }
    let before = sensor.lateral_strain(&sim, DVec3::ZERO);
    assert!(rel(before, 1e-3) < 1e-9, "{before}");
    // The corner sphere farthest out along +x +y.
    let debris = (0..pos.len())
        .max_by(|&a, &b| (pos[a].x + pos[a].y).total_cmp(&(pos[b].x + pos[b].y)))
        .unwrap();
    let bonds: Vec<usize> = sim.bonds.of_particle(debris).collect();
    assert!(!bonds.is_empty());
    for b in bonds {
        sim.bonds.broken_step[b] = 1;
    }
    sim.particles.position[debris] += DVec3::new(0.3, 0.4, 0.0);
    let after = sensor.lateral_strain(&sim, DVec3::ZERO);
    assert!(
        rel(after, 1e-3) < 1e-9,
        "lateral strain {after} with the debris"
    );
    let mean = sensor.read(&sim);
    assert!(
        mean.length() < 1e-7,
        "mean displacement {mean:?} with the debris"
    );
}
