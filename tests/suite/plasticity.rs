//! Elastic–plastic bonds (thesis §4.1.2, idea (a)): a bonded pair's load–unload–reload loop
//! against the bond law's closed form, and a simple cubic lattice bar whose macroscopic curve
//! is the bond law scaled by the lattice.

use crate::util::{bonded, rel};
use demcal::dem::{BondParams, BondPlasticity, Simulation};
use demcal::specimen::lattice::{lattice_positions, LatticeKind};
use glam::DVec3;
use std::f64::consts::PI;

const YIELD: f64 = 1e-3;

fn plastic_bond(plasticity: BondPlasticity) -> BondParams {
    BondParams {
        micro_modulus: 200e9,
        shear_ratio: 0.0,
        damping_ratio: 0.0,
        max_strain: 0.5,
        plasticity: Some(plasticity),
        ..BondParams::default()
    }
}

/// Plastic strain after a monotonic stretch to total strain `strain` (solves
/// `strain − ε_p = e_y(ε_p)` by bisection: independent of the engine's Newton iteration).
fn monotonic_plastic_strain(law: &BondPlasticity, strain: f64) -> f64 {
    if strain <= law.yield_strain {
        return 0.0;
    }
    let (mut lo, mut hi) = (0.0, strain);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if strain - mid > law.yield_strain_at(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Plastic work per `k L0²` of a monotonic plastic strain `alpha`: `∫ e_y(a) da` in closed
/// form for the linear plus Voce law.
fn plastic_work(law: &BondPlasticity, alpha: f64) -> f64 {
    let h = law.tangent_ratio / (1.0 - law.tangent_ratio);
    let (q, s) = (law.saturation_strain, law.saturation_scale);
    law.yield_strain * alpha
        + 0.5 * h * alpha * alpha
        + q * (alpha - s * (1.0 - (-alpha / s).exp()))
}

/// What the driven pair measured: (stretch, force) at every step.
struct Loop {
    samples: Vec<(f64, f64)>,
}

/// Two spheres of 1 mm radius touching and joined by one bond under `bond`, each its own
/// kinematic group (1 and 2), time step 1 µs: the simulation, the rest length (m) and the
/// bond's tension stiffness `k` (N/m).
fn bonded_pair(bond: BondParams) -> (Simulation, f64, f64) {
    let r = 1e-3;
    let k = bond.micro_modulus * PI * r * r;
    let mut sim = crate::util::one_bond(bond, 1e-6);
    sim.set_record_forces(true);
    let l0 = sim.bonds.rest_length[0];
    (sim, l0, k / l0)
}

/// Two kinematic spheres joined by one bond, stretched to `peak` strain, unloaded to zero
/// force, and reloaded to `peak` again, at a constant speed small per step.
fn drive_pair(law: BondPlasticity, peak: f64) -> (Loop, f64, f64) {
    let (mut sim, l0, k) = bonded_pair(plastic_bond(law));
    let steps_per_strain = 2e6;
    let speed = l0 / (steps_per_strain * sim.dt());
    let mut samples = Vec::new();
    let mut measure = |sim: &mut Simulation| -> (f64, f64) {
        sim.step().unwrap();
        // The force of the step just taken, at the positions it was taken at.
        let d = (sim.particles.position[1] - sim.particles.position[0]).length()
            - sim.particles.velocity[1].x * sim.dt();
        // Tension pulls the first sphere towards the second (+x).
        let f = sim.bonds.force(0).force.x;
        samples.push((d - l0, f));
        (d - l0, f)
    };
    sim.set_group_velocity(2, DVec3::new(speed, 0.0, 0.0));
    while measure(&mut sim).0 < peak * l0 {}
    sim.set_group_velocity(2, DVec3::new(-speed, 0.0, 0.0));
    let set = loop {
        let (stretch, force) = measure(&mut sim);
        if force <= 0.0 {
            break stretch;
        }
    };
    sim.set_group_velocity(2, DVec3::new(speed, 0.0, 0.0));
    while measure(&mut sim).0 < peak * l0 {}
    (Loop { samples }, set / l0, k * l0 * l0)
}

fn loop_checks(law: BondPlasticity) {
    let peak = 4.0 * YIELD;
    let (run, set, scale) = drive_pair(law, peak);
    let plastic = monotonic_plastic_strain(&law, peak);
    // Permanent set: unloading follows the elastic stiffness down to zero force.
    assert!(
        rel(set, plastic) < 0.01,
        "permanent set {set:.6e}, the law's plastic strain {plastic:.6e}"
    );
    // The loop's area (work in over load and unload) is the plastic work.
    let unload_end = run
        .samples
        .windows(2)
        .position(|w| w[1].0 < w[0].0)
        .map(|start| {
            start
                + run.samples[start..]
                    .iter()
                    .position(|s| s.1 <= 0.0)
                    .expect("unloaded")
        })
        .expect("unloading started");
    let work: f64 = run.samples[..=unload_end]
        .windows(2)
        .map(|w| 0.5 * (w[0].1 + w[1].1) * (w[1].0 - w[0].0))
        .sum();
    let expected = scale * plastic_work(&law, plastic);
    assert!(
        rel(work, expected) < 0.01,
        "loop area {work:.6e} J, the law's plastic work {expected:.6e} J"
    );
    // Reloading is elastic up to the earlier peak force and reaches it again there.
    let peak_force = run.samples[..unload_end]
        .iter()
        .map(|s| s.1)
        .fold(f64::MIN, f64::max);
    let k = scale / (2e-3 * 2e-3);
    for &(stretch, force) in &run.samples[unload_end..] {
        if force < 0.98 * peak_force {
            let elastic = k * (stretch - set * 2e-3);
            assert!(
                (force - elastic).abs() < 1e-3 * peak_force,
                "reloading off the elastic line at stretch {stretch:.4e}: {force:.6e} N vs {elastic:.6e} N"
            );
        }
    }
    let end = run.samples.last().unwrap().1;
    assert!(
        rel(end, peak_force) < 0.01,
        "reloaded to the peak: {end:.6e} N vs {peak_force:.6e} N"
    );
    eprintln!(
        "bond loop: set {set:.5e} (law {plastic:.5e}), area {work:.5e} J (law {expected:.5e} J)"
    );
}

#[test]
fn a_bilinear_bond_loop_has_the_laws_permanent_set_and_dissipation() {
    loop_checks(BondPlasticity {
        yield_strain: YIELD,
        tangent_ratio: 0.1,
        saturation_strain: 0.0,
        saturation_scale: 0.05,
        softening_from: 1.0,
        plateau_strain: 0.0,
    });
}

#[test]
fn a_saturating_bond_loop_has_the_laws_permanent_set_and_dissipation() {
    loop_checks(BondPlasticity {
        yield_strain: YIELD,
        tangent_ratio: 0.02,
        saturation_strain: 1.5e-3,
        saturation_scale: 2e-3,
        softening_from: 1.0,
        plateau_strain: 0.0,
    });
}

/// A softening bond (continuum damage on the plastic law): past `α_s = 0.4 ε_max` it carries
/// `1 − D` of the undamaged law's force, `D = (α − α_s)/(ε_max − α_s)`; unloaded from the
/// softening branch it returns along the damaged stiffness `(1 − D) k` to the same permanent
/// set, and it breaks at the total strain ε_max.
#[test]
fn a_softening_bond_carries_the_undamaged_laws_force_times_one_minus_its_damage() {
    let max_strain = 0.02;
    let law = BondPlasticity {
        yield_strain: YIELD,
        tangent_ratio: 0.05,
        saturation_strain: 0.0,
        saturation_scale: 0.05,
        softening_from: 0.4,
        plateau_strain: 0.0,
    };
    let (mut sim, l0, k) = bonded_pair(BondParams {
        max_strain,
        ..plastic_bond(law)
    });
    let speed = l0 / (2e6 * sim.dt());
    // The closed form, independent of the engine's return mapping and damage update.
    let (start, span) = (0.4 * max_strain, 0.6 * max_strain);
    let share = |alpha: f64| 1.0 - ((alpha - start) / span).clamp(0.0, 1.0);
    let step = |sim: &mut Simulation| -> (f64, f64) {
        sim.step().unwrap();
        let d = (sim.particles.position[1] - sim.particles.position[0]).length()
            - sim.particles.velocity[1].x * sim.dt();
        ((d - l0) / l0, sim.bonds.force(0).force.x)
    };
    // Load well into the softening branch, checking the force against the law on the way.
    let peak_force = k * l0 * law.yield_strain_at(start);
    let turn = 0.014;
    sim.set_group_velocity(2, DVec3::new(speed, 0.0, 0.0));
    let mut checked = 0;
    loop {
        let (strain, force) = step(&mut sim);
        let alpha = monotonic_plastic_strain(&law, strain);
        let expected = share(alpha) * k * l0 * (strain - alpha);
        assert!(
            (force - expected).abs() < 1e-3 * peak_force,
            "loading at strain {strain:.5e}: {force:.6e} N, the law {expected:.6e} N"
        );
        checked += (alpha > start) as usize;
        if strain >= turn {
            break;
        }
    }
    assert!(checked > 1000, "{checked} samples on the softening branch");
    // Unload: the damaged stiffness, down to the undamaged law's permanent set.
    let alpha_turn = monotonic_plastic_strain(&law, turn);
    let damaged = share(alpha_turn) * k;
    assert!(share(alpha_turn) < 0.7 && share(alpha_turn) > 0.5);
    sim.set_group_velocity(2, DVec3::new(-speed, 0.0, 0.0));
    let mut first = None;
    let set = loop {
        let (strain, force) = step(&mut sim);
        let (s0, f0) = *first.get_or_insert((strain, force));
        if strain < s0 - 1e-4 {
            let slope = (force - f0) / ((strain - s0) * l0);
            assert!(
                rel(slope, damaged) < 1e-3,
                "unloading slope {slope:.6e} N/m, (1 − D) k = {damaged:.6e} N/m"
            );
        }
        if force <= 0.0 {
            break strain;
        }
    };
    assert!(
        rel(set, alpha_turn) < 1e-3,
        "permanent set {set:.6e}, the law's plastic strain {alpha_turn:.6e}"
    );
    // Reload to the break: elastic (damaged) back to the turning point, then on along the
    // softening branch until the total strain reaches ε_max.
    sim.set_group_velocity(2, DVec3::new(speed, 0.0, 0.0));
    let broke_at = loop {
        let (strain, _) = step(&mut sim);
        if sim.bonds.intact_count() == 0 {
            break strain;
        }
        assert!(strain < 1.1 * max_strain, "no break by strain {strain:.4e}");
    };
    assert!(
        (broke_at - max_strain).abs() < 1e-5,
        "broke at strain {broke_at:.6e}, ε_max {max_strain}"
    );
    eprintln!(
        "softening bond: 1 − D at the turn {:.4}, set {set:.5e} (law {alpha_turn:.5e}), broke at {broke_at:.6e}",
        share(alpha_turn)
    );
}

/// Simple cubic bar, normal springs only: along an axis every axial bond carries the same
/// strain, so the bar's stress–strain curve is the bond law times `π/4` (E = π/4·E_b).
#[test]
fn a_plastic_sc_lattice_bar_follows_the_bond_law_scaled_by_the_lattice() {
    let law = BondPlasticity {
        yield_strain: YIELD,
        tangent_ratio: 0.1,
        saturation_strain: 0.0,
        saturation_scale: 0.05,
        softening_from: 1.0,
        plateau_strain: 0.0,
    };
    let r = 1e-3;
    let (nx, ny, nz) = (3usize, 3usize, 12usize);
    let pos = lattice_positions(LatticeKind::Sc, [nx, ny, nz], r);
    let mut sim = bonded(
        &pos,
        &vec![r; pos.len()],
        plastic_bond(law),
        1.05,
        None,
        0.7,
    );
    let layer = |z: f64| ((z - r) / (2.0 * r)).round() as usize;
    for i in 0..sim.particles.len() {
        match layer(sim.particles.position[i].z) {
            0 => sim.set_group(i, 1),
            l if l == nz - 1 => sim.set_group(i, 2),
            _ => {}
        }
    }
    sim.recompute_time_step();
    sim.set_record_forces(true);
    let start = sim.particles.position.clone();
    let length = (nz - 1) as f64 * 2.0 * r;
    let mean_dz = |sim: &Simulation, l: usize| {
        let ids: Vec<usize> = (0..start.len())
            .filter(|&i| layer(start[i].z) == l)
            .collect();
        ids.iter()
            .map(|&i| sim.particles.position[i].z - start[i].z)
            .sum::<f64>()
            / ids.len() as f64
    };
    let z_cut = r + 5.5 * 2.0 * r;
    let area = (nx as f64 * 2.0 * r) * (ny as f64 * 2.0 * r);
    let stress = |sim: &Simulation| {
        let mut force = 0.0;
        for b in 0..sim.bonds.len() {
            let [i, j] = sim.bonds.pair(b);
            let (zi, zj) = (start[i].z, start[j].z);
            if (zi - z_cut) * (zj - z_cut) < 0.0 {
                let f = sim.bonds.force(b).force.z;
                force += if zi < z_cut { f } else { -f };
            }
        }
        force / area
    };
    let modulus = PI / 4.0 * 200e9;
    let mut clamp_strain = 0.0;
    // Move the top clamp to a clamp strain slowly, then let the bar settle.
    let mut go_to = |sim: &mut Simulation, target: f64| {
        let steps = 20_000u64;
        let v = (target - clamp_strain) * length / (steps as f64 * sim.dt());
        sim.set_group_velocity(2, DVec3::new(0.0, 0.0, v));
        sim.run(steps).unwrap();
        sim.set_group_velocity(2, DVec3::ZERO);
        sim.run(10_000).unwrap();
        clamp_strain = target;
        let strain = (mean_dz(sim, 9) - mean_dz(sim, 2)) / (7.0 * 2.0 * r);
        (strain, stress(sim))
    };
    let h = law.tangent_ratio / (1.0 - law.tangent_ratio);
    let mut max_plastic: f64 = 0.0;
    for target in [0.5e-3, 2e-3, 3e-3, 1.5e-3] {
        let (strain, sigma) = go_to(&mut sim, target);
        // The bond law along the path: plastic strain grows only on loading.
        let trial_plastic = ((strain - YIELD) / (1.0 + h)).max(0.0);
        max_plastic = max_plastic.max(trial_plastic);
        let expected = modulus * (strain - max_plastic);
        eprintln!("sc plastic bar: strain {strain:.5e}, σ {sigma:.5e} Pa, law {expected:.5e} Pa");
        assert!(
            rel(sigma, expected) < 0.01,
            "at strain {strain:.4e}: σ = {sigma:.5e} Pa, π/4 × bond law = {expected:.5e} Pa"
        );
    }
    // The yield stress is the bond's yield strain times the lattice modulus.
    assert!(max_plastic > 0.0 && sim.bonds.plastic.yielded_count() > 0);
}
