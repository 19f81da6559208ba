//! Packing, module files and cutting.

use crate::util::pool;
use demcal::specimen::lattice::{lattice_positions, LatticeKind};
use demcal::specimen::module::Module;
use demcal::specimen::packing::{pack, PackSpec};
use demcal::specimen::shapes::{cut, Shape};
use glam::DVec3;

fn packed(threads: usize) -> Module {
    let spec = PackSpec {
        particles: 3000,
        mean_radius: 5e-4,
        seed: 42,
        ..PackSpec::default()
    };
    let p = pool(threads).install(|| pack(&spec)).unwrap();
    Module::new(
        p.positions,
        p.radii,
        [DVec3::ZERO, p.box_size],
        serde_json::json!({"pack": spec}),
    )
}

#[test]
fn packing_is_dense_barely_overlapping_and_reproducible() {
    let a = packed(1);
    let s = a.stats();
    eprintln!(
        "packing 3000: fraction {:.4}, overlap {:.5} r̄, coordination {:.2}",
        s.solid_fraction, s.max_overlap_ratio, s.coordination
    );
    assert!(
        s.solid_fraction >= 0.62,
        "interior solid fraction {}",
        s.solid_fraction
    );
    assert!(
        s.max_overlap_ratio <= 0.01,
        "largest overlap {} r̄",
        s.max_overlap_ratio
    );
    let r_mean = 5e-4;
    assert!(
        a.radii
            .iter()
            .all(|r| (r / r_mean - 1.0).abs() <= 0.05 + 1e-12),
        "radii within ±5 %"
    );
    assert!((s.mean_radius / r_mean - 1.0).abs() < 0.01);
    // Every centre lies in the module box.
    let [lo, hi] = a.region();
    assert!(a
        .positions
        .iter()
        .all(|p| p.cmpge(lo).all() && p.cmplt(hi).all()));
    let b = packed(2);
    assert_eq!(
        a.positions, b.positions,
        "same seed, same module, any thread count"
    );
    assert_eq!(a.radii, b.radii);
}

#[test]
fn every_seed_packs_a_small_module_even_when_its_first_start_jams() {
    // 300 spheres: seeds 1–12 jammed below the target fraction a third of the time from one
    // random start; seeds near the ends of the range must pack like the others.
    for seed in [1, 3, 4, 7, 9, 10, 11, 12, (1u64 << 63) - 1, u64::MAX] {
        let spec = PackSpec {
            particles: 300,
            mean_radius: 5e-4,
            seed,
            ..PackSpec::default()
        };
        let p = pack(&spec).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        assert!(p.attempts <= 3, "seed {seed}: {} starts", p.attempts);
        assert!(p.max_overlap_ratio <= 0.01, "seed {seed}");
        let again = pack(&spec).unwrap();
        assert_eq!(p.positions, again.positions, "seed {seed} is reproducible");
    }
}

#[test]
fn module_files_round_trip_bit_for_bit_and_reject_damage() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.dem");
    let pos = lattice_positions(LatticeKind::Fcc, [3, 3, 3], 1e-3);
    let mut m = Module::new(
        pos.clone(),
        vec![1e-3; pos.len()],
        [DVec3::ZERO, DVec3::splat(0.01)],
        serde_json::json!({"lattice": "fcc"}),
    );
    m.positions[5].x += 1e-17; // not representable in any shorter form
    m.save(&path).unwrap();
    let back = Module::load(&path).unwrap();
    assert_eq!(back, m);
    assert!(back
        .positions
        .iter()
        .zip(&m.positions)
        .all(|(a, b)| a.x.to_bits() == b.x.to_bits()));

    let bytes = std::fs::read(&path).unwrap();
    let mut corrupt = bytes.clone();
    let k = corrupt.len() / 2;
    corrupt[k] ^= 0x40;
    std::fs::write(&path, &corrupt).unwrap();
    let err = Module::load(&path).unwrap_err().to_string();
    assert!(err.contains("m.dem") && err.contains("checksum"), "{err}");

    let mut other_version = bytes.clone();
    other_version[8] = 9;
    std::fs::write(&path, &other_version).unwrap();
    let err = Module::load(&path).unwrap_err().to_string();
    assert!(err.contains("version 9"), "{err}");

    std::fs::write(&path, &bytes[..bytes.len() - 100]).unwrap();
    assert!(Module::load(&path).is_err());
    std::fs::write(&path, b"not a module").unwrap();
    assert!(Module::load(&path)
        .unwrap_err()
        .to_string()
        .contains("not a demcal module"));
}

/// A dense FCC block big enough for the shapes below (r = 0.25 mm).
fn block(size: DVec3) -> Module {
    let r = 2.5e-4;
    let a = 2.0 * std::f64::consts::SQRT_2 * r;
    let cells = [
        (size.x / a) as usize,
        (size.y / a) as usize,
        (size.z / a) as usize,
    ];
    let pos = lattice_positions(LatticeKind::Fcc, cells, r);
    let extent = DVec3::new(cells[0] as f64, cells[1] as f64, cells[2] as f64) * a;
    Module::new(
        pos.clone(),
        vec![r; pos.len()],
        [DVec3::ZERO, extent],
        serde_json::json!({}),
    )
}

/// The DIN 50125 form B contour written out from its definition (thesis §3.1, eq. 3.2):
/// parallel part of diameter d over ±lc/2, fillet circles of radius r tangent to it, heads
/// of diameter b and height h.
fn din_radius(z: f64, d: f64, h: f64, r: f64, b: f64, lc: f64) -> Option<f64> {
    let z = z.abs();
    let fillet_end = lc / 2.0 + (r * r - (r - (b - d) / 2.0).powi(2)).sqrt();
    if z <= lc / 2.0 {
        Some(d / 2.0)
    } else if z <= fillet_end {
        Some(d / 2.0 + r - (r * r - (z - lc / 2.0).powi(2)).sqrt())
    } else if z <= fillet_end + h {
        Some(b / 2.0)
    } else {
        None
    }
}

#[test]
fn cut_shapes_hold_exactly_the_spheres_inside_their_contours() {
    let (d, h, r, b) = (4e-3, 5e-3, 3e-3, 6e-3);
    let lc = 6.0 * d;
    let m = block(DVec3::new(7e-3, 7e-3, 40e-3));
    let shape = Shape::from_name(
        "din50125-b",
        &[
            ("d_mm".into(), 4.0),
            ("h_mm".into(), 5.0),
            ("r_mm".into(), 3.0),
            ("b_mm".into(), 6.0),
        ],
    )
    .unwrap();
    let at = m.centre();
    let bar = cut(&m, &shape, at).unwrap();
    for p in &bar.positions {
        let rad = din_radius(p.z, d, h, r, b, lc).expect("inside the length");
        assert!(
            p.x.hypot(p.y) <= rad + 1e-15,
            "sphere at {p:?} is outside the contour (R = {rad})"
        );
    }
    // Complete: every module sphere inside the contour was kept.
    let inside = m
        .positions
        .iter()
        .filter(|p| {
            let q = **p - at;
            din_radius(q.z, d, h, r, b, lc).is_some_and(|rad| q.x.hypot(q.y) <= rad)
        })
        .count();
    assert_eq!(bar.len(), inside);
    // Sample points: the gauge section is filled to its radius, the heads to theirs.
    let max_q = |z0: f64, z1: f64| {
        bar.positions
            .iter()
            .filter(|p| p.z.abs() >= z0 && p.z.abs() <= z1)
            .map(|p| p.x.hypot(p.y))
            .fold(0.0, f64::max)
    };
    assert!(max_q(0.0, lc / 2.0) > d / 2.0 - 2.5e-4 * 2.0);
    assert!(max_q(lc / 2.0 + 3e-3, lc / 2.0 + 6e-3) > b / 2.0 - 5e-4);

    // The thesis's ISO 527 type 5 dog-bone (ch. 3), scaled to fit: the half width follows
    // eq. 3.3–3.7.
    let dog = Shape::from_name("iso527-5", &[]).unwrap();
    for (z, w) in [(0.0, 3e-3), (16.5e-3, 3e-3), (50e-3, 12.5e-3)] {
        assert!(
            (dog.dogbone_half_width(z).unwrap() - w).abs() < 1e-12,
            "half width at z = {z}"
        );
    }
    let w_mid = dog.dogbone_half_width(30e-3).unwrap();
    assert!(w_mid > 3e-3 && w_mid < 12.5e-3);

    // A V-notched Charpy bar keeps nothing in the notch.
    let m2 = block(DVec3::new(12e-3, 12e-3, 58e-3));
    let charpy = Shape::from_name("charpy", &[]).unwrap();
    let bar = cut(&m2, &charpy, m2.centre()).unwrap();
    assert!(
        bar.positions
            .iter()
            .all(|p| !(p.z.abs() < 0.2e-3 && p.x > 5e-3 - 1.8e-3)),
        "notch root is empty"
    );
    assert!(
        bar.positions
            .iter()
            .any(|p| p.z.abs() > 3e-3 && p.x > 4.5e-3),
        "top face away from the notch is filled"
    );

    // A cut that does not fit says by how much.
    let big = Shape::from_name("sphere", &[("radius_mm".into(), 5.0)]).unwrap();
    let err = cut(&m, &big, at).unwrap_err();
    assert!(err.contains("sticks out by") && err.contains("mm"), "{err}");
}

#[test]
fn rotation_turns_the_module_about_its_centre() {
    let mut m = block(DVec3::new(5e-3, 5e-3, 5e-3));
    let c = m.centre();
    let before = m.positions[0];
    m.rotate('z', 90.0).unwrap();
    let after = m.positions[0];
    let expect = c + DVec3::new(-(before.y - c.y), before.x - c.x, before.z - c.z);
    assert!((after - expect).length() < 1e-15);
    // The filled region turned with it: a point inside it in the world maps back inside.
    assert!(m
        .to_material(c + DVec3::new(0.0, 2e-3, 0.0))
        .cmplt(m.region()[1])
        .all());
    assert!((m.centre() - c).length() < 1e-15);
}
