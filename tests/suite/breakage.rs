//! Bond failure (thesis §4.1.2): a bond breaks in the step its tensile strain first exceeds
//! ε_max, stays in the store with that step, and a rerun breaks the same bonds at the same
//! steps. Plus bit-identical results for 1 and 2 threads.

use crate::util::{pool, STEEL};
use demcal::dem::{
    BondParams, BondPlasticity, BondStrength, Bonds, ContactParams, Particles, SimParams,
    Simulation, INTACT,
};
use demcal::specimen::packing::{pack, PackSpec};
use demcal::util::Rng;
use glam::DVec3;

#[test]
fn a_bond_breaks_in_the_step_its_strain_first_exceeds_the_limit() {
    let mut sim = one_bond(BondParams {
        max_strain: 0.01,
        ..BondParams::default()
    });
    sim.set_group_velocity(2, DVec3::new(0.05, 0.0, 0.0));
    let l0 = sim.bonds.rest_length[0];
    let mut expected = None;
    for _ in 0..100_000 {
        let strain = (sim.particles.position[1] - sim.particles.position[0]).length() / l0 - 1.0;
        if expected.is_none() && strain > 0.01 {
            expected = Some(sim.step_count());
        }
        let info = sim.step().unwrap();
        if info.bonds_broken > 0 {
            break;
        }
    }
    let expected = expected.expect("the strain limit was reached");
    assert_eq!(sim.bonds.broken_step[0] as u64, expected);
    assert_eq!(sim.bonds.len(), 1, "a broken bond stays in the store");
    assert_eq!(sim.bonds.force(0).force, DVec3::ZERO);
}

/// Two kinematic spheres 2 mm apart joined by one bond of the law `bond` (groups 1 and 2),
/// time step 0.1 µs.
fn one_bond(bond: BondParams) -> Simulation {
    crate::util::one_bond(bond, 1e-7)
}

/// Step until the bond breaks (at most `max_steps`); the step it broke in.
fn step_to_break(sim: &mut Simulation, max_steps: u64) -> Option<u64> {
    for _ in 0..max_steps {
        if sim.step().unwrap().bonds_broken > 0 {
            return Some(sim.bonds.broken_step[0] as u64);
        }
    }
    None
}

/// The strength envelope in tension: with a strain limit far off, a bond breaks in the step
/// its normal spring's stress `E_b (d − L0)/L0` first exceeds the tensile strength σ_t.
#[test]
fn a_bond_of_the_envelope_breaks_at_its_tensile_strength() {
    let bond = BondParams {
        max_strain: 0.5,
        strength: Some(BondStrength {
            tensile: 2.1e8,
            cohesion: f64::INFINITY,
            friction: 0.0,
        }),
        ..BondParams::default()
    };
    let strain_at_strength = 2.1e8 / bond.micro_modulus;
    let mut sim = one_bond(bond);
    sim.set_group_velocity(2, DVec3::new(0.05, 0.0, 0.0));
    let l0 = sim.bonds.rest_length[0];
    let mut expected = None;
    for _ in 0..100_000 {
        let strain = (sim.particles.position[1] - sim.particles.position[0]).length() / l0 - 1.0;
        if expected.is_none() && strain > strain_at_strength {
            expected = Some(sim.step_count());
        }
        if sim.step().unwrap().bonds_broken > 0 {
            break;
        }
    }
    let expected = expected.expect("the tensile strength was reached");
    assert_eq!(sim.bonds.broken_step[0] as u64, expected);
}

/// The envelope in shear: a bond pressed to a normal stress σ_c and then sheared breaks at
/// the shear stress `c + σ_c tan φ` (Mohr–Coulomb), not at the cohesion alone, and a bond
/// pressed twice as hard holds more by `σ_c tan φ`.
#[test]
fn a_pressed_bond_breaks_in_shear_on_the_mohr_coulomb_line() {
    let (cohesion, friction_angle) = (1.0e8, 30f64.to_radians());
    let shear_at_break = |pressure_strain: f64| {
        let bond = BondParams {
            max_strain: 0.5,
            strength: Some(BondStrength {
                tensile: f64::INFINITY,
                cohesion,
                friction: friction_angle.tan(),
            }),
            ..BondParams::default()
        };
        let (e_b, kappa) = (bond.micro_modulus, bond.shear_ratio);
        let mut sim = one_bond(bond);
        let l0 = sim.bonds.rest_length[0];
        // Press: 1000 steps at the speed that shortens the bond by `pressure_strain`.
        let steps = 1000;
        let dt = 1e-7;
        sim.set_group_velocity(
            2,
            DVec3::new(-pressure_strain * l0 / (steps as f64 * dt), 0.0, 0.0),
        );
        for _ in 0..steps {
            sim.step().unwrap();
        }
        assert_eq!(sim.bonds.broken_step[0], INTACT, "pressing breaks nothing");
        let pressed = 1.0 - (sim.particles.position[1] - sim.particles.position[0]).length() / l0;
        let sigma_c = e_b * pressed;
        // Shear at 0.05 m/s along y: the shear spring's stress is κ E_b u / L0.
        sim.set_group_velocity(2, DVec3::new(0.0, 0.05, 0.0));
        let y0 = sim.particles.position[1].y;
        step_to_break(&mut sim, 1_000_000).expect("the bond breaks in shear");
        let u = sim.particles.position[1].y - y0;
        let tau = kappa * e_b * u / l0;
        (tau, cohesion + sigma_c * friction_angle.tan())
    };
    for pressure_strain in [2e-4, 4e-4] {
        let (tau, expected) = shear_at_break(pressure_strain);
        assert!(
            (tau / expected - 1.0).abs() < 0.01,
            "pressed by {pressure_strain}: broke at τ = {tau:.4e} Pa, envelope {expected:.4e} Pa"
        );
        assert!(
            tau > 1.2 * cohesion,
            "the normal stress raises the shear strength"
        );
    }
}

/// A packed bar, bonded, clamped at both ends and pulled apart fast enough to break bonds,
/// with contacts on and random initial velocities.
fn pulled_bar(threads: usize, steps: u64) -> Simulation {
    bar(threads, false, true, true, steps)
}

/// The 2 000-sphere bar of these tests, pulled at 20 m/s for `steps` steps. Its bonds are
/// made at the start (sorted, the bond pass's fast path) or, with `shuffled`, all through
/// `add_bonds` in shuffled order (the path of bonds made during a run); with `shake` every
/// particle starts with a small random velocity; `record` keeps every bond's force of every
/// step (otherwise only the per-particle sums are kept).
fn bar(threads: usize, shuffled: bool, shake: bool, record: bool, steps: u64) -> Simulation {
    let bond = BondParams {
        max_strain: 0.002,
        ..BondParams::default()
    };
    bar_with(bond, threads, shuffled, shake, record, steps)
}

/// [`bar`] with the bond law `bond`.
fn bar_with(
    bond: BondParams,
    threads: usize,
    shuffled: bool,
    shake: bool,
    record: bool,
    steps: u64,
) -> Simulation {
    let p = pack(&PackSpec {
        particles: 2000,
        mean_radius: 1e-3,
        seed: 21,
        aspect: [1.0, 1.0, 3.0],
        ..PackSpec::default()
    })
    .unwrap();
    let particles = Particles::from_spheres(&p.positions, &p.radii, STEEL);
    let sorted = Bonds::within_search_radius(&particles, &bond, 1.2);
    let params = SimParams {
        bond,
        contact: Some(ContactParams::default()),
        ..SimParams::default()
    };
    let mut sim = if shuffled {
        let mut pairs: Vec<(usize, usize)> = sorted
            .pairs
            .iter()
            .map(|&[i, j]| (j as usize, i as usize))
            .collect();
        let mut rng = Rng::new(5);
        for k in (1..pairs.len()).rev() {
            pairs.swap(k, (rng.next_u64() % (k as u64 + 1)) as usize);
        }
        let mut sim =
            Simulation::new(particles, Bonds::default(), vec![], params).with_pool(pool(threads));
        sim.add_bonds(&pairs);
        sim
    } else {
        Simulation::new(particles, sorted, vec![], params).with_pool(pool(threads))
    };
    let zmax = sim
        .particles
        .position
        .iter()
        .map(|x| x.z)
        .fold(f64::MIN, f64::max);
    for i in 0..sim.particles.len() {
        let z = sim.particles.position[i].z;
        if z < 2e-3 {
            sim.set_group(i, 1);
        } else if z > zmax - 2e-3 {
            sim.set_group(i, 2);
        }
    }
    sim.set_record_forces(record);
    sim.recompute_time_step();
    if shake {
        let mut rng = Rng::new(3);
        for v in sim.particles.velocity.iter_mut() {
            *v = DVec3::new(rng.normal(), rng.normal(), rng.normal()) * 0.01;
        }
    }
    sim.set_group_velocity(2, DVec3::new(0.0, 0.0, 20.0));
    sim.run(steps).unwrap();
    sim
}

#[test]
fn reruns_and_thread_counts_give_bit_identical_states() {
    let one = pulled_bar(1, 500);
    let two = pulled_bar(2, 500);
    let again = pulled_bar(2, 500);
    // Without per-bond records the pass takes its shorter scatter loop; the sums must not
    // change by a bit.
    let unrecorded = bar(2, false, true, false, 500);
    let broken: Vec<u32> = one
        .bonds
        .broken_step
        .iter()
        .copied()
        .filter(|&s| s != INTACT)
        .collect();
    assert!(
        broken.len() > 10,
        "the test must break bonds, broke {}",
        broken.len()
    );
    assert!(one.contacts.active_count() > 0, "and have contacts");
    for other in [&two, &again, &unrecorded] {
        assert_eq!(
            one.bonds.broken_step, other.bonds.broken_step,
            "same bonds broken at the same steps"
        );
        for (a, b) in one.particles.position.iter().zip(&other.particles.position) {
            assert_eq!(
                a.to_array().map(f64::to_bits),
                b.to_array().map(f64::to_bits)
            );
        }
        for (a, b) in one
            .particles
            .angular_velocity
            .iter()
            .zip(&other.particles.angular_velocity)
        {
            assert_eq!(
                a.to_array().map(f64::to_bits),
                b.to_array().map(f64::to_bits)
            );
        }
    }
    eprintln!(
        "determinism: {} bonds broken, {} contacts active after 500 steps",
        broken.len(),
        one.contacts.active_count()
    );
}

/// The same with elastic–plastic bonds and the volumetric term: the return mapping and the
/// per-particle volumetric strains keep every result independent of the thread count.
#[test]
fn plastic_bonds_and_the_volumetric_term_give_bit_identical_states_for_any_thread_count() {
    let bond = BondParams {
        max_strain: 0.004,
        plasticity: Some(BondPlasticity {
            yield_strain: 0.001,
            tangent_ratio: 0.05,
            saturation_strain: 0.001,
            saturation_scale: 0.002,
            softening_from: 1.0,
            plateau_strain: 0.0,
        }),
        volumetric_modulus: 150e9,
        ..BondParams::default()
    };
    let one = bar_with(bond.clone(), 1, false, true, false, 500);
    let two = bar_with(bond.clone(), 2, false, true, false, 500);
    // Bonds made during a run take the other path through the pass (in another order, so
    // they are compared with each other, not with the sorted bonds).
    let added_one = bar_with(bond.clone(), 1, true, true, false, 500);
    let added_two = bar_with(bond, 2, true, true, false, 500);
    let yielded = one.bonds.plastic.yielded_count();
    let broken = one.bonds.len() - one.bonds.intact_count();
    assert!(
        yielded > 100 && broken > 10,
        "the test must yield and break bonds: {yielded} yielded, {broken} broke"
    );
    for (one, other) in [(&one, &two), (&added_one, &added_two)] {
        assert_eq!(one.bonds.broken_step, other.bonds.broken_step);
        assert_eq!(one.bonds.plastic, other.bonds.plastic);
        for (a, b) in one.particles.position.iter().zip(&other.particles.position) {
            assert_eq!(
                a.to_array().map(f64::to_bits),
                b.to_array().map(f64::to_bits)
            );
        }
    }
    eprintln!("plastic determinism: {yielded} bonds yielded, {broken} broke in 500 steps");
}

/// The same with central bonds (κ = 0, their own kernel and scatter), whose sums must not
/// depend on the thread count either, recorded or not; fracture hands their pairs to
/// contacts, whose friction spins the spheres.
#[test]
fn central_bonds_give_bit_identical_states_for_any_thread_count() {
    let bond = BondParams {
        shear_ratio: 0.0,
        max_strain: 0.002,
        ..BondParams::default()
    };
    let one = bar_with(bond.clone(), 1, false, true, false, 500);
    let two = bar_with(bond.clone(), 2, false, true, false, 500);
    let recorded = bar_with(bond, 2, false, true, true, 500);
    let broken = one.bonds.len() - one.bonds.intact_count();
    assert!(broken > 10, "the test must break bonds, broke {broken}");
    let spinning = one
        .particles
        .angular_velocity
        .iter()
        .filter(|w| w.length() > 0.0)
        .count();
    assert!(spinning > 0, "contacts must spin some spheres");
    for other in [&two, &recorded] {
        assert_eq!(one.bonds.broken_step, other.bonds.broken_step);
        for (a, b) in one.particles.position.iter().zip(&other.particles.position) {
            assert_eq!(
                a.to_array().map(f64::to_bits),
                b.to_array().map(f64::to_bits)
            );
        }
    }
    eprintln!("central determinism: {broken} bonds broke, {spinning} spheres spin");
}

/// Without recording, the bar holds no per-bond force slots; one step recorded on request
/// then gives every bond the force an always-recording run computes, bit for bit.
#[test]
fn force_slots_are_held_once_a_step_records_them() {
    let mut always = bar(1, false, true, true, 300);
    let mut on_request = bar(1, false, true, false, 300);
    assert_eq!(
        on_request.bonds.force_slot_bytes(),
        0,
        "no slots without recording"
    );
    assert!(always.bonds.force_slot_bytes() >= 48 * always.bonds.len());
    on_request.record_next_step();
    always.step().unwrap();
    on_request.step().unwrap();
    assert!(on_request.bond_forces_current());
    let bits = |f: demcal::dem::bonds::PairForce| {
        [f.force.to_array(), f.moment_axis.to_array()].map(|v| v.map(f64::to_bits))
    };
    let mut loaded = 0;
    for b in 0..always.bonds.len() {
        assert_eq!(
            bits(always.bonds.force(b)),
            bits(on_request.bonds.force(b)),
            "bond {b}"
        );
        loaded += (always.bonds.force(b).force != DVec3::ZERO) as usize;
    }
    assert!(
        loaded > always.bonds.len() / 2,
        "most bonds carry a force ({loaded} of {})",
        always.bonds.len()
    );
}

/// The bar, without the random start velocities, bonded at the start or through
/// `add_bonds` in shuffled order.
fn rebonded_bar(threads: usize, shuffled: bool, steps: u64) -> Simulation {
    bar(threads, shuffled, false, true, steps)
}

/// Bonds added during a run are summed through the incidence lists rather than in the bond
/// pass's chunks. Stored in another order they must give the same physics (to round-off,
/// since the sums run in another order), and be bit-identical across thread counts.
#[test]
fn bonds_added_during_a_run_act_like_bonds_made_at_the_start() {
    let elastic = 150;
    let sorted = rebonded_bar(2, false, elastic);
    let shuffled = rebonded_bar(2, true, elastic);
    assert_eq!(sorted.bonds.len(), shuffled.bonds.len());
    let r = 1e-3;
    let worst = sorted
        .particles
        .position
        .iter()
        .zip(&shuffled.particles.position)
        .map(|(a, b)| (*a - *b).length())
        .fold(0.0, f64::max);
    let moved = sorted
        .particles
        .position
        .iter()
        .zip(&sorted.particles.velocity)
        .map(|(_, v)| v.length())
        .fold(0.0, f64::max)
        * sorted.time();
    assert!(moved > 1e-3 * r, "the bar must deform ({moved:.3e} m)");
    assert!(
        worst < 1e-9 * r,
        "positions differ by {worst:.3e} m between the two bond orders"
    );
    eprintln!("bond order: positions agree to {worst:.3e} m after {moved:.3e} m of motion");
    // Past the strain limit: bonds break on the added-bond path too, the same for any
    // number of threads.
    let one = rebonded_bar(1, true, 500);
    let two = rebonded_bar(2, true, 500);
    let broken = one
        .bonds
        .broken_step
        .iter()
        .filter(|&&s| s != INTACT)
        .count();
    assert!(broken > 10, "the pull must break bonds, broke {broken}");
    assert_eq!(one.bonds.broken_step, two.bonds.broken_step);
    for (a, b) in one.particles.position.iter().zip(&two.particles.position) {
        assert_eq!(
            a.to_array().map(f64::to_bits),
            b.to_array().map(f64::to_bits)
        );
    }
}

/// Re-bonding (thesis §4.1.2, idea (b)), where the thesis's own run crashed once its fixed
/// neighbour lists filled up (§5.3.5): a bonded block squeezed and stretched again and again
/// breaks its bonds in tension and makes new ones in compression, until its store holds
/// several times the bonds it started with; nothing has a fixed capacity, the run stays
/// finite, and 1 and 2 threads agree bit for bit.
#[test]
fn a_squeezed_and_stretched_block_rebonds_to_several_times_its_bonds() {
    let cycle = |threads: usize| {
        let p = pack(&PackSpec {
            particles: 250,
            mean_radius: 1e-3,
            seed: 3,
            aspect: [1.0, 1.0, 1.5],
            ..PackSpec::default()
        })
        .unwrap();
        let particles = Particles::from_spheres(&p.positions, &p.radii, STEEL);
        let bond = BondParams {
            max_strain: 0.005,
            damping_ratio: 0.3,
            rebond_overlap: Some(5e-4),
            ..BondParams::default()
        };
        let bonds = Bonds::within_search_radius(&particles, &bond, 1.05);
        let initial = bonds.len();
        let params = SimParams {
            bond,
            contact: Some(ContactParams::default()),
            local_damping: 0.3,
            ..SimParams::default()
        };
        let mut sim = Simulation::new(particles, bonds, vec![], params).with_pool(pool(threads));
        let zs: Vec<f64> = sim.particles.position.iter().map(|x| x.z).collect();
        let (lo, hi) = (
            zs.iter().cloned().fold(f64::MAX, f64::min),
            zs.iter().cloned().fold(f64::MIN, f64::max),
        );
        for (i, &z) in zs.iter().enumerate() {
            if z < lo + 2e-3 {
                sim.set_group(i, 1);
            } else if z > hi - 2e-3 {
                sim.set_group(i, 2);
            }
        }
        sim.recompute_time_step();
        let (mut made, mut broken) = (0, 0);
        // Each half cycle moves the top clamp by 12 % of the height at 5 m/s.
        let speed = 5.0;
        let steps = (0.12 * (hi - lo) / (speed * sim.dt())).ceil() as u64;
        for round in 0..40 {
            let sign = if round % 2 == 0 { -1.0 } else { 1.0 };
            sim.set_group_velocity(2, DVec3::new(0.0, 0.0, sign * speed));
            for _ in 0..steps {
                let info = sim.step().expect("re-bonding keeps the run finite");
                made += info.bonds_made;
                broken += info.bonds_broken;
            }
        }
        (sim, initial, made, broken)
    };
    let (one, initial, made, broken) = cycle(1);
    let (two, ..) = cycle(2);
    eprintln!(
        "re-bonding: {initial} bonds at the start, {made} made, {broken} broken, {} in the store",
        one.bonds.len()
    );
    assert!(
        one.bonds.len() >= 3 * initial,
        "{} bonds in the store, started with {initial}",
        one.bonds.len()
    );
    assert_eq!(one.bonds.len(), initial + made);
    assert!(
        broken > initial,
        "bonds must break and be remade ({broken} broke)"
    );
    assert_eq!(one.bonds.broken_step, two.bonds.broken_step);
    for (a, b) in one.particles.position.iter().zip(&two.particles.position) {
        assert_eq!(
            a.to_array().map(f64::to_bits),
            b.to_array().map(f64::to_bits)
        );
    }
}
