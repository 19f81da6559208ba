//! The shear test against the analytic shear modulus of a simple cubic lattice.

use crate::util::{bonded, rel};
use demcal::dem::BondParams;
use demcal::experiment::clamps::Loading;
use demcal::experiment::shear::{run_shear, ShearSpec};
use demcal::specimen::lattice::{lattice_positions, LatticeKind};
use glam::DVec3;
use std::f64::consts::PI;

fn centred(mut pos: Vec<DVec3>) -> Vec<DVec3> {
    let (lo, hi) = demcal::util::bounding_box(&pos);
    let c = 0.5 * (lo + hi);
    pos.iter_mut().for_each(|p| *p -= c);
    pos
}

fn sheared_lattice(nxy: usize, shear_ratio: f64, velocity: f64) -> f64 {
    let r = 1e-3;
    let nz = 10usize;
    let pos = centred(lattice_positions(LatticeKind::Sc, [nxy, nxy, nz], r));
    let bond = BondParams {
        micro_modulus: 1e9,
        shear_ratio,
        damping_ratio: 0.1,
        max_strain: f64::INFINITY,
        ..BondParams::default()
    };
    let mut sim = bonded(&pos, &vec![r; pos.len()], bond, 1.05, None, 0.7);
    let side = nxy as f64 * 2.0 * r;
    let spec = ShearSpec {
        clamp_length: 1.5 * r,
        area: side * side,
        modulus_window: (0.1, 1.0),
        loading: Loading {
            velocity: DVec3::new(velocity, 0.0, 0.0),
            ramp_time: 1e-3,
            sample_every: 20,
            max_steps: 2_000_000,
            stop_fraction: 0.5,
            max_strain: 2e-4,
            frames: None,
            later: None,
        },
    };
    run_shear(&mut sim, &spec)
        .unwrap()
        .properties
        .shear_modulus_pa
}

#[test]
fn lattice_block_shear_modulus_matches_the_analytic_value() {
    // Simple cubic lattice, spacing 2r, springs k along the axes with shear springs κk and
    // free rolling: in simple shear every sphere turns until the moments of its vertical
    // and horizontal shear springs balance, which halves the vertical springs' shear, so
    // G = κ k / (4r) = κ E / 2 with E = k / (2r). A block of finite width L has traction-free
    // end faces where the horizontal springs carry nothing, which lowers the mean shear
    // stress by a fixed width of "dead" lattice: G(L) = G (1 − c/L + O(1/L²)). Three widths
    // give G by Richardson extrapolation and a check that the deficit does scale as 1/L.
    let r = 1e-3;
    let k = 1e9 * PI * r * r / (2.0 * r);
    for kappa in [0.5, 1.0] {
        let small = sheared_lattice(8, kappa, 0.002);
        let narrow = sheared_lattice(16, kappa, 0.002);
        let wide = sheared_lattice(32, kappa, 0.002);
        let bulk = (4.0 * (2.0 * wide - narrow) - (2.0 * narrow - small)) / 3.0;
        let expected = kappa * k / (4.0 * r);
        let deficit_ratio = (expected - narrow) / (expected - wide);
        eprintln!(
            "shear sc κ = {kappa}: G(16) = {narrow:.5e}, G(32) = {wide:.5e}, extrapolated \
             {bulk:.5e}, κk/4r = {expected:.5e}, deficit ratio {deficit_ratio:.3}"
        );
        assert!(
            rel(bulk, expected) < 0.01,
            "κ = {kappa}: G = {bulk}, expected {expected}"
        );
        assert!(
            (deficit_ratio - 2.0).abs() < 0.1,
            "edge deficit ratio {deficit_ratio}"
        );
    }
}
