//! The many-body volumetric term (the dilatation of the linear peridynamic solid, Silling et
//! al. 2007): its forces are its energy's gradient (undamped energy conservation, the
//! analytic pressure of a uniform dilatation), and it lifts Poisson's ratio of a random bar
//! past the pairwise springs' limit.

use crate::util::{bonded, rel};
use demcal::dem::{BondParams, BondPlasticity};
use demcal::experiment::clamps::Loading;
use demcal::experiment::tensile::{run_tensile, TensileSpec};
use demcal::specimen::packing::{pack, PackSpec};
use demcal::util::Rng;
use glam::DVec3;
use std::f64::consts::PI;

fn undamped(volumetric_modulus: f64) -> BondParams {
    BondParams {
        micro_modulus: 1e9,
        shear_ratio: 0.5,
        damping_ratio: 0.0,
        max_strain: f64::INFINITY,
        volumetric_modulus,
        ..BondParams::default()
    }
}

fn packed(particles: usize, seed: u64, aspect: [f64; 3]) -> (Vec<DVec3>, Vec<f64>) {
    let p = pack(&PackSpec {
        particles,
        mean_radius: 1e-3,
        seed,
        aspect,
        ..PackSpec::default()
    })
    .unwrap();
    let (lo, hi) = demcal::util::bounding_box(&p.positions);
    let c = 0.5 * (lo + hi);
    (p.positions.iter().map(|x| *x - c).collect(), p.radii)
}

#[test]
fn the_volumetric_term_conserves_energy_undamped() {
    let (pos, rad) = packed(600, 11, [1.0, 1.0, 1.0]);
    let mut sim = bonded(&pos, &rad, undamped(1e9), 1.2, None, 0.0);
    let mut rng = Rng::new(5);
    for v in sim.particles.velocity.iter_mut() {
        *v = DVec3::new(rng.normal(), rng.normal(), rng.normal()) * 1e-3;
    }
    sim.track_energy(true);
    let mut energies = Vec::new();
    for _ in 0..10_000 {
        sim.step().unwrap();
        energies.push(sim.energy().unwrap().total());
    }
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    let drift = (mean(&energies[9000..]) - mean(&energies[..1000])).abs() / mean(&energies[..1000]);
    eprintln!("volumetric term: energy drift over 1e4 steps {drift:.3e}");
    assert!(drift < 1e-4, "relative energy drift {drift:.3e}");
}

/// The block of `a_uniformly_dilated_block_gives_the_analytic_pressure`, every bond
/// stretched by `strain` after it has been given the plastic strain `plastic` (0: elastic
/// bonds): the virial `−Σ f·d` of its bond forces with the volumetric term at `modulus`, and
/// the pairwise springs' part of it, `Σ k L0² (ε − ε_p)(1 + ε)`.
fn dilated_virial(
    pos: &[DVec3],
    rad: &[f64],
    strain: f64,
    plastic: f64,
    modulus: f64,
) -> (f64, f64) {
    let law = BondPlasticity {
        yield_strain: 1e-3,
        tangent_ratio: 0.1,
        saturation_strain: 0.0,
        saturation_scale: 1.0,
        softening_from: 1.0,
        plateau_strain: 0.0,
    };
    let params = BondParams {
        plasticity: (plastic > 0.0).then_some(law),
        ..undamped(modulus)
    };
    let mut sim = bonded(pos, rad, params, 1.2, None, 0.0);
    if plastic > 0.0 {
        let state = &mut sim.bonds.plastic;
        for b in 0..state.stretch.len() {
            state.stretch[b] = plastic * sim.bonds.rest_length[b];
            state.accumulated[b] = plastic;
            state.yield_strain[b] = law.yield_strain_at(plastic);
            state.yielded[b] = true;
        }
    }
    for x in sim.particles.position.iter_mut() {
        *x *= 1.0 + strain;
    }
    sim.set_record_forces(true);
    sim.step().unwrap();
    let positions: Vec<DVec3> = pos.iter().map(|x| *x * (1.0 + strain)).collect();
    let mut sum = 0.0;
    let mut springs = 0.0;
    for b in 0..sim.bonds.len() {
        let [i, j] = sim.bonds.pair(b);
        // Force on i (towards j under tension) dotted with the branch i − j: −f·d.
        sum -= sim.bonds.force(b).force.dot(positions[i] - positions[j]);
        let l0 = sim.bonds.rest_length[b];
        let rm = 0.5 * (rad[i] + rad[j]);
        springs += 1e9 * PI * rm * rm / l0 * l0 * l0 * (strain - plastic) * (1.0 + strain);
    }
    (sum, springs)
}

/// Every bond stretched by the same strain ε: each particle's volumetric strain is exactly
/// 3ε, so the term's virial is `9 K_v ε (1 + ε) Σ V_i` and its pressure over the block
/// `3 K_v ε (1 + ε) ΣV_i / V`; the pairwise springs add `Σ k L0² ε (1 + ε) / 3V`.
#[test]
fn a_uniformly_dilated_block_gives_the_analytic_pressure() {
    let (pos, rad) = packed(800, 4, [1.0, 1.0, 1.0]);
    let strain = 1e-4;
    let modulus = 2e9;
    let (lo, hi) = demcal::util::bounding_box(&pos);
    let volume = (hi - lo).element_product();
    let solid: f64 = rad.iter().map(|r| 4.0 / 3.0 * PI * r * r * r).sum();
    let (with, springs) = dilated_virial(&pos, &rad, strain, 0.0, modulus);
    let (without, _) = dilated_virial(&pos, &rad, strain, 0.0, 0.0);
    let pressure = with / (3.0 * volume);
    let expected = (springs + 9.0 * modulus * strain * (1.0 + strain) * solid) / (3.0 * volume);
    let term = (with - without) / (3.0 * volume);
    let term_expected = 3.0 * modulus * strain * (1.0 + strain) * solid / volume;
    eprintln!(
        "dilated block: p = {pressure:.6e} Pa (analytic {expected:.6e}), volumetric part {term:.6e} Pa (analytic {term_expected:.6e})"
    );
    assert!(rel(pressure, expected) < 0.01, "p = {pressure:.6e} Pa");
    assert!(
        rel(term, term_expected) < 0.01,
        "volumetric part {term:.6e} Pa"
    );
}

/// Plastic stretch stores no volumetric energy: bonds that carry the plastic strain ε_p
/// and are stretched by ε give each particle θ = 3(ε − ε_p), so the term's pressure is
/// `3 K_v (ε − ε_p)(1 + ε) ΣV_i / V` (a quarter of the elastic block's here), and a block
/// whose whole stretch is plastic is free of stress.
#[test]
fn plastic_stretch_adds_no_volumetric_pressure() {
    let (pos, rad) = packed(800, 4, [1.0, 1.0, 1.0]);
    let (strain, plastic) = (2e-4, 1.5e-4);
    let modulus = 2e9;
    let (lo, hi) = demcal::util::bounding_box(&pos);
    let volume = (hi - lo).element_product();
    let solid: f64 = rad.iter().map(|r| 4.0 / 3.0 * PI * r * r * r).sum();
    let (with, springs) = dilated_virial(&pos, &rad, strain, plastic, modulus);
    let (without, _) = dilated_virial(&pos, &rad, strain, plastic, 0.0);
    let term = (with - without) / (3.0 * volume);
    let term_expected = 3.0 * modulus * (strain - plastic) * (1.0 + strain) * solid / volume;
    let springs_part = without / (3.0 * volume);
    let springs_expected = springs / (3.0 * volume);
    eprintln!(
        "plastically stretched block: volumetric part {term:.6e} Pa (analytic {term_expected:.6e}), springs {springs_part:.6e} Pa (analytic {springs_expected:.6e})"
    );
    assert!(
        rel(term, term_expected) < 0.01,
        "volumetric part {term:.6e} Pa"
    );
    assert!(
        rel(springs_part, springs_expected) < 0.01,
        "springs {springs_part:.6e} Pa"
    );
    let (all_plastic, _) = dilated_virial(&pos, &rad, plastic, plastic, modulus);
    let (elastic, _) = dilated_virial(&pos, &rad, plastic, 0.0, modulus);
    eprintln!(
        "all of the stretch plastic: virial {all_plastic:.3e} J against {elastic:.3e} J elastic"
    );
    assert!(
        all_plastic.abs() < 1e-9 * elastic.abs(),
        "virial {all_plastic:.3e} J"
    );
}

/// Young's modulus and Poisson's ratio of a random 1 200-sphere bar pulled slowly.
fn bar_properties(pos: &[DVec3], rad: &[f64], micro_modulus: f64, ratio: f64) -> (f64, f64) {
    let bond = BondParams {
        micro_modulus,
        shear_ratio: 0.5,
        damping_ratio: 0.1,
        max_strain: f64::INFINITY,
        volumetric_modulus: ratio * micro_modulus,
        ..BondParams::default()
    };
    let mut sim = bonded(pos, rad, bond, 1.2, None, 0.7);
    let side = 2.0 * pos.iter().map(|p| p.x).fold(f64::MIN, f64::max);
    let spec = TensileSpec {
        clamp_length: 1.5e-3,
        gauge_length: 8e-3,
        area: side * side,
        sensors: vec![0.0, 4e-3, -4e-3],
        modulus_window: Some((0.1, 1.0)),
        loading: Loading {
            velocity: DVec3::new(0.0, 0.0, 0.02),
            ramp_time: 0.0,
            sample_every: 20,
            max_steps: 2_000_000,
            stop_fraction: 0.5,
            max_strain: 2e-4,
            frames: None,
            later: None,
        },
    };
    let p = run_tensile(&mut sim, &spec).unwrap().properties;
    (p.youngs_modulus_pa, p.poisson_ratio)
}

#[test]
fn poissons_ratio_rises_with_the_volumetric_term_to_0_35_with_e_refitted() {
    let (pos, rad) = packed(1200, 9, [1.0, 1.0, 3.5]);
    let ratios = [0.0, 0.5, 1.0, 2.0, 4.0];
    let nus: Vec<f64> = ratios
        .iter()
        .map(|&k| bar_properties(&pos, &rad, 1e9, k).1)
        .collect();
    eprintln!("ν against K_v/E_b {ratios:?}: {nus:.4?}");
    assert!(
        nus.windows(2).all(|w| w[1] > w[0]),
        "ν must rise with the term: {nus:?}"
    );
    assert!(nus[0] < 0.25, "pairwise springs stay below 1/4: {}", nus[0]);
    // Interpolate the ratio for each target ν, refit E_b to 210 GPa, and check both.
    for target in [0.30, 0.35] {
        let k = nus
            .windows(2)
            .zip(ratios.windows(2))
            .find(|(n, _)| n[0] <= target && target <= n[1])
            .map(|(n, r)| r[0] + (target - n[0]) / (n[1] - n[0]) * (r[1] - r[0]))
            .expect("the sweep brackets the target");
        let (e1, _) = bar_properties(&pos, &rad, 1e9, k);
        let micro_modulus = 1e9 * 210e9 / e1;
        let (e, nu) = bar_properties(&pos, &rad, micro_modulus, k);
        eprintln!(
            "ν target {target}: K_v/E_b = {k:.3}, E_b = {micro_modulus:.4e} Pa → E = {e:.4e} Pa, ν = {nu:.4}"
        );
        assert!((nu - target).abs() < 0.02, "ν = {nu} for target {target}");
        assert!(rel(e, 210e9) < 0.01, "E = {e:.4e} Pa after the refit");
    }
}
