//! The particle yield rule (state-based plasticity on the bond network), driven
//! kinematically: every sphere of a face-centred cubic block is held by a clamp group and
//! put where a uniform deformation gradient sends it, so each step tests the law on a known
//! strain, without dynamics or boundaries in the way. Interior particles (12 bonds) are
//! compared with the law's closed form.

use crate::util::bonded;
use demcal::dem::{BondParams, BondPlasticity, ContactParams, Simulation, YieldRule, YieldStress};
use demcal::specimen::lattice::{lattice_positions, LatticeKind};
use glam::{DMat3, DVec3};

const YIELD: f64 = 2e-3;

/// A perfectly plastic law (or one with linear hardening of tangent ratio `tangent`).
fn law(tangent: f64) -> BondPlasticity {
    BondPlasticity {
        yield_strain: YIELD,
        tangent_ratio: tangent,
        saturation_strain: 0.0,
        saturation_scale: 1.0,
        softening_from: 1.0,
        plateau_strain: 0.0,
    }
}

/// Bonds of the particle rule under `plasticity`: E_b 200 GPa, κ 0.3, K_v 100 GPa, damping
/// ratio `damping`, breaking only at the accumulated plastic strain `failure`.
fn particle_bond(plasticity: BondPlasticity, damping: f64, failure: f64) -> BondParams {
    BondParams {
        micro_modulus: 200e9,
        shear_ratio: 0.3,
        damping_ratio: damping,
        max_strain: f64::INFINITY,
        plasticity: Some(plasticity),
        yield_rule: YieldRule::Particle,
        failure_plastic_strain: failure,
        volumetric_modulus: 100e9,
        ..BondParams::default()
    }
}

/// A 4 × 4 × 4-cell FCC block of 1 mm spheres under the particle rule (bonds failing at
/// an accumulated plastic strain `failure`), every sphere in
/// clamp group 1 (at rest): the simulation, the reference positions and the particles
/// with all 12 bonds.
fn block(plasticity: BondPlasticity, failure: f64) -> (Simulation, Vec<DVec3>, Vec<usize>) {
    block_with_contacts(plasticity, failure, None)
}

/// [`block`] with the contact law `contact` between spheres without an intact bond.
fn block_with_contacts(
    plasticity: BondPlasticity,
    failure: f64,
    contact: Option<ContactParams>,
) -> (Simulation, Vec<DVec3>, Vec<usize>) {
    let r = 1e-3;
    let pos = lattice_positions(LatticeKind::Fcc, [4, 4, 4], r);
    let bond = particle_bond(plasticity, 0.0, failure);
    let mut sim = bonded(&pos, &vec![r; pos.len()], bond, 1.05, contact, 0.0);
    for i in 0..pos.len() {
        sim.set_group(i, 1);
    }
    let mut count = vec![0usize; pos.len()];
    for b in 0..sim.bonds.len() {
        for p in sim.bonds.pair(b) {
            count[p] += 1;
        }
    }
    let interior = (0..pos.len()).filter(|&i| count[i] == 12).collect();
    (sim, pos, interior)
}

/// Put every sphere at `F X` (about the block's centre) and take one step.
fn deform(sim: &mut Simulation, reference: &[DVec3], f: DMat3) {
    let centre = reference.iter().copied().sum::<DVec3>() / reference.len() as f64;
    for (x, &x0) in sim.particles.position.iter_mut().zip(reference) {
        *x = centre + f * (x0 - centre);
    }
    sim.step().unwrap();
}

/// `√(3/2 D:D)` of the deviator of a small strain `e`.
fn equivalent(e: DMat3) -> f64 {
    let mean = (e.x_axis.x + e.y_axis.y + e.z_axis.z) / 3.0;
    let d = e - DMat3::from_diagonal(DVec3::splat(mean));
    let dd: f64 = (0..3).map(|c| d.col(c).length_squared()).sum::<f64>();
    (1.5 * dd).sqrt()
}

/// Accumulated plastic strain of particle `i`.
fn alpha(sim: &Simulation, i: usize) -> f64 {
    sim.bonds
        .particle_yield
        .accumulated
        .get(i)
        .copied()
        .unwrap_or(0.0)
}

/// Uniaxial strain along z with lateral contraction −ν_p ε (isochoric for 0.5).
fn uniaxial(e: f64, lateral: f64) -> DMat3 {
    DMat3::from_diagonal(DVec3::new(1.0 - lateral * e, 1.0 - lateral * e, 1.0 + e))
}

#[test]
fn interior_particles_yield_where_the_equivalent_strain_reaches_the_yield_strain() {
    // An isochoric pull: γ = √(3/2 D:D) = ε exactly (small strain), so interior particles
    // must first yield in the step that takes ε past ε_y = 2e-3. The steps are 1 % of it.
    let (mut sim, reference, interior) = block(law(0.0), f64::INFINITY);
    assert!(
        interior.len() >= 20,
        "{} interior particles",
        interior.len()
    );
    let step = 0.01 * YIELD;
    let mut first = None;
    for k in 1..=150 {
        let e = step * k as f64;
        deform(&mut sim, &reference, uniaxial(e, 0.5));
        let yielded = interior.iter().filter(|&&i| alpha(&sim, i) > 0.0).count();
        if yielded > 0 && first.is_none() {
            first = Some((e, yielded));
        }
    }
    let (e, yielded) = first.expect("the block yields");
    let gamma = equivalent(uniaxial(e, 0.5) - DMat3::IDENTITY);
    assert!(
        gamma > YIELD && gamma - YIELD <= 1.01 * step,
        "first yield at ε = {e:.6}, γ = {gamma:.6} against ε_y = {YIELD}"
    );
    // All interior particles yield together (the same fabric, the same strain).
    assert_eq!(yielded, interior.len(), "{yielded} of {}", interior.len());
    // Perfectly plastic: each interior particle's plastic γ is the applied one less ε_y.
    let applied = equivalent(uniaxial(150.0 * step, 0.5) - DMat3::IDENTITY);
    for &i in &interior {
        let a = alpha(&sim, i);
        assert!(
            (a - (applied - YIELD)).abs() < 0.01 * (applied - YIELD),
            "particle {i}: α {a:.6e} against {:.6e}",
            applied - YIELD
        );
    }
}

#[test]
fn a_particle_that_has_lost_a_bond_reads_a_uniform_strain_as_the_others_do() {
    // Its strain fit is over the bonds it still has: in an isochoric pull (γ = ε) an
    // interior particle that lost one of its 12 bonds after the first step yields in the
    // same step as the intact ones, as does the bond's other member. A fabric that kept the
    // broken bond read γ wrong by that bond's share: here three steps of 1 % of ε_y late.
    let (mut sim, reference, interior) = block(law(0.0), f64::INFINITY);
    let step = 0.01 * YIELD;
    deform(&mut sim, &reference, uniaxial(step, 0.5));
    // A bond between two interior particles, oblique to the pull.
    let broken = (0..sim.bonds.len())
        .find(|&b| {
            let [i, j] = sim.bonds.pair(b);
            let n = (reference[i] - reference[j]).normalize();
            interior.contains(&i) && interior.contains(&j) && n.z.abs() > 0.5 && n.x.abs() > 0.5
        })
        .expect("an oblique interior bond");
    sim.bonds.broken_step[broken] = 1;
    let damaged = sim.bonds.pair(broken);
    let mut first = vec![None; reference.len()];
    for k in 2..=150 {
        deform(&mut sim, &reference, uniaxial(step * k as f64, 0.5));
        for &i in &interior {
            if first[i].is_none() && alpha(&sim, i) > 0.0 {
                first[i] = Some(k);
            }
        }
    }
    let intact_first = interior
        .iter()
        .filter(|i| !damaged.contains(i))
        .map(|&i| first[i].expect("every interior particle yields"))
        .min()
        .unwrap();
    for i in damaged {
        assert_eq!(
            first[i],
            Some(intact_first),
            "particle {i} with a bond lost first yields at step {:?}, the intact ones at {intact_first}",
            first[i]
        );
    }
}

/// Particle `i`'s elastic dilatation `(3/m) Σ_b L0_b (d_b − L0_b − p_ib)` over its intact
/// bonds, with its own halves `p_ib`.
fn elastic_dilatation(sim: &Simulation, i: usize) -> f64 {
    let (mut extension, mut weight) = (0.0, 0.0);
    for b in sim.bonds.of_particle(i) {
        if !sim.bonds.is_intact(b) {
            continue;
        }
        let [p, q] = sim.bonds.pair(b);
        let d = sim.particles.position[p].distance(sim.particles.position[q]);
        let l0 = sim.bonds.rest_length[b];
        extension += l0 * (d - l0 - sim.bonds.particle_yield.half_of(b, i));
        weight += l0 * l0;
    }
    3.0 * extension / weight
}

/// An isochoric stretch `λ` along z: `det F = 1`.
fn isochoric(stretch: f64) -> DMat3 {
    let lateral = 1.0 / stretch.sqrt();
    DMat3::from_diagonal(DVec3::new(lateral, lateral, stretch))
}

#[test]
fn a_pure_dilatation_never_yields() {
    let (mut sim, reference, _) = block(law(0.0), f64::INFINITY);
    // A dilatation ten times the yield strain: no deviator, no yield anywhere.
    for k in 1..=10 {
        let e = YIELD * k as f64;
        deform(
            &mut sim,
            &reference,
            DMat3::from_diagonal(DVec3::splat(1.0 + e)),
        );
    }
    assert_eq!(sim.bonds.particle_yield.yielded_count(), 0);
}

#[test]
fn the_bond_kernel_neither_yields_nor_slips_a_bond_under_the_particle_rule() {
    // Under the particle rule the particles set each bond's plastic stretch (the mean of its
    // members' halves) and return its shear spring (by their flow's ratio); the bond kernel
    // must not test the bond against a yield strain or a slip force of its own.
    let (mut sim, reference, _) = block(law(0.0), f64::INFINITY);
    deform(&mut sim, &reference, DMat3::IDENTITY);
    // Pulled at constant volume to 2 ε_y: the particles flow.
    let mut last = DMat3::IDENTITY;
    for k in 1..=4 {
        last = isochoric(1.0 + 0.5 * YIELD * k as f64);
        deform(&mut sim, &reference, last);
        let state = &sim.bonds.particle_yield;
        for b in (0..sim.bonds.len()).filter(|&b| sim.bonds.is_intact(b)) {
            let [p, q] = sim.bonds.pair(b);
            let set = 0.5 * (state.half_of(b, p) + state.half_of(b, q));
            let stretch = sim.bonds.plastic.stretch[b];
            assert_eq!(
                (stretch.to_bits(), sim.bonds.plastic.accumulated[b]),
                (set.to_bits(), 0.0),
                "bond {b} ({p}, {q}): plastic stretch {stretch:e} m, its particles set {set:e} m"
            );
        }
    }
    let flowed = sim.bonds.particle_yield.yielded_count();
    assert!(flowed > 0);
    // Every shear spring loaded to three times the slip force a bond of the bond rule
    // would have (`(1/√3) E_b π r̄² ε_y`), normal to its bond, and the block held still for
    // a step: no particle flows further, so each spring keeps its load.
    let kappa = 0.3;
    let intact: Vec<usize> = (0..sim.bonds.len())
        .filter(|&b| sim.bonds.is_intact(b))
        .collect();
    let mut loaded = Vec::new();
    for b in intact {
        let [p, q] = sim.bonds.pair(b);
        let axis = (sim.particles.position[p] - sim.particles.position[q]).normalize();
        let u = 3.0 * YIELD * sim.bonds.rest_length[b] / (3f64.sqrt() * kappa);
        let shear = axis.any_orthonormal_vector() * u;
        for (c, v) in shear.to_array().into_iter().enumerate() {
            sim.bonds.shear[c][b] = v;
        }
        loaded.push((b, u));
    }
    deform(&mut sim, &reference, last);
    assert_eq!(sim.bonds.particle_yield.yielded_count(), flowed);
    for (b, u) in loaded {
        let now = DVec3::from_array(std::array::from_fn(|c| sim.bonds.shear[c][b])).length();
        assert!(
            (now / u - 1.0).abs() < 1e-9,
            "bond {b}: shear displacement {u:.3e} m became {now:.3e} m in a step at rest"
        );
    }
}

#[test]
fn isochoric_flow_to_a_stretch_of_one_and_a_half_keeps_the_volume() {
    // Pulled at constant volume (det F = 1) to λ = 1.5 in steps of 0.5 ε_y, perfectly
    // plastic: the volume does not change, so every interior particle's elastic dilatation
    // must stay zero, within 1e-3 of its plastic strain (ln λ). The bonds' linear dilatation
    // (3/m) Σ L0 e alone is +0.22 there: a flow that kept its halves' linear dilatation at
    // zero would leave that much as an elastic dilatation, and the volumetric term would
    // squeeze a free bar by a quarter of its volume.
    let (mut sim, reference, interior) = block(law(0.0), f64::INFINITY);
    deform(&mut sim, &reference, DMat3::IDENTITY);
    let step = 0.5 * YIELD;
    let last = (0.5 / step).round() as usize;
    let mut worst: f64 = 0.0;
    for k in 1..=last {
        let stretch = 1.0 + step * k as f64;
        deform(&mut sim, &reference, isochoric(stretch));
        if k % 50 == 0 {
            for &i in &interior {
                let bound = 1e-3 * stretch.ln();
                let theta = elastic_dilatation(&sim, i);
                assert!(
                    theta.abs() < bound,
                    "λ {stretch:.3}, particle {i}: elastic dilatation {theta:.3e}, bound {bound:.1e}"
                );
                worst = worst.max(theta.abs() / stretch.ln());
            }
        }
    }
    assert!(interior.iter().all(|&i| alpha(&sim, i) > 0.5));
    eprintln!("largest elastic dilatation: {worst:.2e} of ln λ");
}

/// The largest elastic extension over the rest length, `(d − L0 − (p_i + p_j)/2)/L0`, of
/// the bonds whose members both have all 12 bonds: a measure of the force each bond carries.
fn largest_interior_elastic_strain(sim: &Simulation) -> f64 {
    let full = |p: usize| sim.bonds.of_particle(p).count() == 12;
    let state = &sim.bonds.particle_yield;
    (0..sim.bonds.len())
        .filter_map(|b| {
            let [p, q] = sim.bonds.pair(b);
            (full(p) && full(q)).then(|| {
                let d = sim.particles.position[p].distance(sim.particles.position[q]);
                let l0 = sim.bonds.rest_length[b];
                (d - l0 - 0.5 * (state.half_of(b, p) + state.half_of(b, q))) / l0
            })
        })
        .fold(0.0, f64::max)
}

#[test]
fn on_the_true_stress_each_bond_carries_a_force_falling_as_one_over_the_stretch() {
    // Perfectly plastic, pulled at constant volume to λ = 1.3. On the nominal surface every
    // interior bond carries the force ε_y sets whatever the stretch; as the number of bonds
    // across a material section does not change, the force per current area (the true
    // stress) rises as λ. On the true surface the bonds' forces fall as 1/λ (−23 % at 1.3),
    // so the true stress stays at the yield stress. And α accumulates the plastic strain per
    // current length: each step's increment is the nominal surface's (per rest length) over
    // λ, 11 % less at 1.3 in all; within a few % of 1.5 ln λ less the elastic part.
    let interior_alpha = |sim: &Simulation| {
        let interior: Vec<usize> = (0..sim.particles.len())
            .filter(|&i| sim.bonds.of_particle(i).count() == 12)
            .collect();
        interior.iter().map(|&i| alpha(sim, i)).sum::<f64>() / interior.len() as f64
    };
    let run = |surface: YieldStress| {
        let pos = lattice_positions(LatticeKind::Fcc, [4, 4, 4], 1e-3);
        let bond = BondParams {
            yield_stress: surface,
            ..particle_bond(law(0.0), 0.0, f64::INFINITY)
        };
        let mut sim = bonded(&pos, &vec![1e-3; pos.len()], bond, 1.05, None, 0.0);
        for i in 0..pos.len() {
            sim.set_group(i, 1);
        }
        deform(&mut sim, &pos, DMat3::IDENTITY);
        let step = 0.5 * YIELD;
        let (mut strains, mut alphas) = (Vec::new(), Vec::new());
        for k in 1..=(0.3 / step).round() as usize {
            let stretch = 1.0 + step * k as f64;
            deform(&mut sim, &pos, isochoric(stretch));
            alphas.push((stretch, interior_alpha(&sim)));
            // From 10 ε_y on, every 0.02 of stretch.
            if k % 20 == 0 {
                strains.push((stretch, largest_interior_elastic_strain(&sim)));
            }
        }
        (strains, alphas)
    };
    let (nominal_strains, nominal_alphas) = run(YieldStress::Nominal);
    let (true_strains, true_alphas) = run(YieldStress::True);
    // At yield the elastic strain is the deviator ε (1, −½, −½) with γ = 1.5 ε = ε_y; the
    // FCC bonds (along ⟨110⟩) that take the most of it read n·D·n = ε/4 = ε_y/6.
    let at_yield = nominal_strains[0].1;
    assert!(
        (at_yield / (YIELD / 6.0) - 1.0).abs() < 0.01,
        "{at_yield:.4e} against {:.4e}",
        YIELD / 6.0
    );
    for (&(stretch, on_nominal), &(_, on_true)) in nominal_strains.iter().zip(&true_strains) {
        assert!(
            (on_nominal / at_yield - 1.0).abs() < 0.02,
            "λ {stretch:.3}: the nominal surface's bond strain is {:.4} of that at yield",
            on_nominal / at_yield
        );
        assert!(
            (on_true * stretch / on_nominal - 1.0).abs() < 0.01,
            "λ {stretch:.3}: the true surface's bond strain × λ is {:.4} of the nominal's",
            on_true * stretch / on_nominal
        );
    }
    let mut expected = 0.0;
    let mut before = 0.0;
    for &(stretch, a) in &nominal_alphas {
        expected += (a - before) / stretch;
        before = a;
    }
    let (stretch, on_true) = *true_alphas.last().unwrap();
    let on_nominal = before;
    assert!(
        (on_true / expected - 1.0).abs() < 0.005,
        "α {on_true:.5e} against {expected:.5e} (nominal {on_nominal:.5e})"
    );
    let log = 1.5 * stretch.ln() - YIELD / stretch;
    eprintln!("α {on_true:.5e} (from the nominal increments {expected:.5e}, nominal {on_nominal:.5e}, 1.5 ln λ − e {log:.5e})");
    assert!(
        on_nominal > 1.1 * on_true && (on_true / log - 1.0).abs() < 0.05,
        "α {on_true:.5e}, nominal {on_nominal:.5e}, 1.5 ln λ − e {log:.5e}"
    );
}

#[test]
fn the_failure_measure_reads_the_applied_log_strain_at_every_particle_that_flows() {
    // Perfectly plastic, pulled at constant volume to λ = 1.2: the deformation gradient each
    // particle fits over its bonds (four or more: the block's corners have three and fit
    // none) is exact under a uniform F, so every particle that flows and fits one, on a face
    // or an edge as well as inside, reads the applied equivalent log strain
    // √(3/2 D:D) = 1.5 ln λ less its elastic part ε_y.
    let (mut sim, reference, interior) = block(law(0.0), 10.0);
    deform(&mut sim, &reference, DMat3::IDENTITY);
    let step = 0.5 * YIELD;
    let last = (0.2 / step).round() as usize;
    for k in 1..=last {
        deform(&mut sim, &reference, isochoric(1.0 + step * k as f64));
    }
    let expected = 1.5 * 1.2f64.ln() - YIELD;
    let state = &sim.bonds.particle_yield;
    let flowed: Vec<usize> = (0..reference.len())
        .filter(|&i| alpha(&sim, i) > 0.0 && sim.bonds.of_particle(i).count() >= 4)
        .collect();
    assert!(
        flowed.len() > 2 * interior.len(),
        "{} flowed, {} interior",
        flowed.len(),
        interior.len()
    );
    for &i in &flowed {
        let net = state.net_plastic[i];
        assert!(
            (net - expected).abs() < 1e-9 * expected,
            "particle {i}: {net:.12e} against {expected:.12e}"
        );
    }
    assert_eq!(sim.bonds.intact_count(), sim.bonds.len());
}

#[test]
fn unloading_is_elastic_and_reverse_yield_waits_for_twice_the_yield_strain() {
    // Linear hardening, pulled to 3 ε_y (γ = 4.5 ε_y), then pushed back: no particle flows
    // again until the deviatoric elastic strain has reversed by 2 e_y(α) (kinematically:
    // the applied γ has come back by that much): the unloading is elastic.
    let plasticity = law(0.2);
    let (mut sim, reference, interior) = block(plasticity, f64::INFINITY);
    let step = 0.02 * YIELD;
    let peak = 150;
    for k in 1..=peak {
        deform(&mut sim, &reference, uniaxial(step * k as f64, 0.5));
    }
    let probe = interior[0];
    let alpha_peak = alpha(&sim, probe);
    let yield_peak = plasticity.yield_strain_at(alpha_peak);
    let mut reverse_at = None;
    for k in (0..peak).rev().chain((1..200).map(|k| -k)) {
        let e = step * k as f64;
        deform(&mut sim, &reference, uniaxial(e, 0.5));
        if alpha(&sim, probe) > alpha_peak {
            reverse_at = Some(e);
            break;
        }
    }
    let e = reverse_at.expect("reverse yield");
    // The applied deviator's change, γ of the strain step back (1.5 times its axial part
    // at constant volume), within 1 % (the block's bonds see finite strains of 1 %).
    let back = equivalent(uniaxial(step * peak as f64 - e, 0.5) - DMat3::IDENTITY);
    assert!(
        (back - 2.0 * yield_peak).abs() <= 0.01 * 2.0 * yield_peak + 1.5 * step,
        "reverse yield after γ {back:.6} of unloading; 2 e_y(α) = {:.6}",
        2.0 * yield_peak
    );
}

#[test]
fn a_pulled_block_under_the_particle_rule_is_bit_identical_on_one_and_two_threads() {
    // 7 × 7 × 7 cells (1 688 spheres, several particle tasks), bottom layer held, top layer
    // pulled past yield; positions and plastic state compared bit for bit, on the nominal
    // and on the true stress.
    let run = |threads: usize, surface: YieldStress| {
        let r = 1e-3;
        let pos = lattice_positions(LatticeKind::Fcc, [7, 7, 7], r);
        let bond = BondParams {
            yield_stress: surface,
            ..particle_bond(law(0.05), 0.1, f64::INFINITY)
        };
        let sim = bonded(&pos, &vec![r; pos.len()], bond, 1.05, None, 0.3);
        let mut sim = sim.with_pool(crate::util::pool(threads));
        let top = pos.iter().map(|p| p.z).fold(f64::MIN, f64::max);
        for (i, p) in pos.iter().enumerate() {
            if p.z < 1.5 * r {
                sim.set_group(i, 1);
            } else if p.z > top - 0.5 * r {
                sim.set_group(i, 2);
            }
        }
        sim.set_group_velocity(2, DVec3::new(0.0, 0.0, 2.0));
        sim.run(1500).unwrap();
        let bits: Vec<u64> = sim
            .particles
            .position
            .iter()
            .flat_map(|p| [p.x, p.y, p.z])
            .chain(sim.bonds.particle_yield.accumulated.iter().copied())
            .map(f64::to_bits)
            .collect();
        (bits, sim.bonds.particle_yield.yielded_count())
    };
    for surface in [YieldStress::Nominal, YieldStress::True] {
        let (one, yielded) = run(1, surface);
        assert!(yielded > 100, "{surface:?}: {yielded} particles yielded");
        assert!(
            one == run(2, surface).0,
            "{surface:?}: 1 and 2 threads differ"
        );
    }
}

#[test]
fn bonds_break_once_a_member_passes_the_failure_plastic_strain() {
    // Perfectly plastic, failing at a net plastic strain of 2 ε_y, pulled at constant volume
    // to γ = 6 ε_y: in every step a bond is broken only if one of its members has passed
    // it, and a bond one of whose members had passed it a step before is broken.
    let failure = 2.0 * YIELD;
    let (mut sim, reference, _) = block(law(0.0), failure);
    let net = |sim: &Simulation, i: usize| sim.bonds.particle_yield.net_plastic[i];
    let passed = |sim: &Simulation, b: usize| {
        let [i, j] = sim.bonds.pair(b);
        net(sim, i).max(net(sim, j)) > failure
    };
    let mut was_passed = vec![false; sim.bonds.len()];
    let step = 0.01 * YIELD;
    for k in 1..=400 {
        deform(&mut sim, &reference, uniaxial(step * k as f64, 0.5));
        for (b, was) in was_passed.iter_mut().enumerate() {
            let broken = !sim.bonds.is_intact(b);
            assert!(!broken || passed(&sim, b), "step {k}: bond {b} broke early");
            assert!(broken || !*was, "step {k}: bond {b} outlived α_f");
            *was = passed(&sim, b);
        }
    }
    let broken = sim.bonds.len() - sim.bonds.intact_count();
    assert!(
        broken > sim.bonds.len() / 2,
        "{broken} of {} broke",
        sim.bonds.len()
    );
}

#[test]
fn the_yield_plateau_holds_the_yield_strain_until_its_end_then_hardens() {
    // Linear hardening after a plateau of α_L = ε_y, pulled at constant volume: interior
    // particles flow at e_y = ε_y (α = γ − ε_y) until α reaches α_L, then on the hardening
    // line, α = (γ − ε_y + h α_L)/(1 + h) with h = r/(1 − r). A law without the plateau
    // would be h α_L/(1 + h) = 4e-4 below on the hardening line, 12–25 % of α there.
    let plasticity = BondPlasticity {
        plateau_strain: YIELD,
        ..law(0.2)
    };
    let h = plasticity.plastic_modulus();
    let (mut sim, reference, interior) = block(plasticity, f64::INFINITY);
    let step = 0.01 * YIELD;
    let (mut on_plateau, mut hardening) = (0, 0);
    for k in 1..=200 {
        let e = step * k as f64;
        deform(&mut sim, &reference, uniaxial(e, 0.5));
        let gamma = equivalent(uniaxial(e, 0.5) - DMat3::IDENTITY);
        let flat = gamma - YIELD;
        let expected = if flat <= plasticity.plateau_strain {
            flat.max(0.0)
        } else {
            (gamma - YIELD + h * plasticity.plateau_strain) / (1.0 + h)
        };
        if expected <= 0.5 * YIELD {
            continue;
        }
        if flat <= plasticity.plateau_strain {
            on_plateau += 1;
        } else {
            hardening += 1;
        }
        for &i in &interior {
            let a = alpha(&sim, i);
            // 1 %, and the bonds' finite strains' share of γ (0.3 % of it).
            assert!(
                (a - expected).abs() < 0.01 * expected + 3e-3 * gamma,
                "step {k}, particle {i}: α {a:.6e} against {expected:.6e}"
            );
        }
    }
    assert!(
        on_plateau > 25 && hardening > 50,
        "{on_plateau} on the plateau, {hardening} after"
    );
}

#[test]
fn a_particle_flowing_back_and_forth_does_not_break_its_bonds() {
    // Perfectly plastic, failing at a net plastic strain of 4 ε_y, pulled and pushed at
    // constant volume between ε = ±2 ε_y (γ = ±3 ε_y) three times: each swing flows about
    // 2 (3 − 1) ε_y, so α passes 4 ε_y in the second cycle, while the net plastic strain
    // stays near 2 ε_y. No bond may break.
    let failure = 4.0 * YIELD;
    let (mut sim, reference, interior) = block(law(0.0), failure);
    let step = 0.02 * YIELD;
    let swing: i64 = 100;
    // A triangle wave from 0: up to +swing, then down and up between ±swing.
    let path = (1..=12 * swing).map(|t| {
        let phase = (t + swing).rem_euclid(4 * swing);
        if phase < 2 * swing {
            phase - swing
        } else {
            3 * swing - phase
        }
    });
    for k in path {
        deform(&mut sim, &reference, uniaxial(step * k as f64, 0.5));
    }
    let probe = interior[0];
    assert!(
        alpha(&sim, probe) > 2.0 * failure,
        "α {:.3e} should pass twice the failure strain",
        alpha(&sim, probe)
    );
    let net = sim.bonds.particle_yield.net_plastic[probe];
    assert!(net < 0.75 * failure, "net plastic strain {net:.3e}");
    assert_eq!(sim.bonds.intact_count(), sim.bonds.len(), "a bond broke");
}

#[test]
fn a_broken_bond_hands_its_pair_to_a_contact_at_the_length_it_flowed_to() {
    // Pulled at constant volume, the lateral bonds flow shorter (by 1 − 1/√λ). Perfectly
    // plastic, failing at a net plastic strain of 0.2 (γ = 1.5 ln λ: λ ≈ 1.14, the lateral
    // bonds 6 % short). A contact that took such a pair over at its touching distance
    // r_i + r_j would start 6 % overlapped: an elastic push of a whole plastic strain, which
    // threw spheres out of a fracturing bar at 150 m/s. It must start where the bond broke,
    // `L0 + p`, with `p` the plastic stretch the bond broke with, kept as it was while the
    // pair's members flow on.
    let failure = 0.2;
    let contact = Some(ContactParams::default());
    let (mut sim, reference, _) = block_with_contacts(law(0.0), failure, contact);
    let r: f64 = 1e-3;
    // Per bond: its plastic stretch and its members' distance in the step it broke.
    let mut at_break: Vec<Option<(f64, f64)>> = vec![None; sim.bonds.len()];
    for k in 1..=250 {
        deform(&mut sim, &reference, isochoric(1.0 + 1e-3 * k as f64));
        for (b, seen) in at_break.iter_mut().enumerate() {
            if seen.is_none() && !sim.bonds.is_intact(b) {
                let [i, j] = sim.bonds.pair(b);
                let d = (sim.particles.position[i] - sim.particles.position[j]).length();
                *seen = Some((sim.bonds.plastic.stretch[b], d));
            }
        }
    }
    let mut flowed_short = 0;
    for (b, seen) in at_break.iter().enumerate() {
        let Some((stretch, d)) = *seen else { continue };
        assert_eq!(
            sim.bonds.plastic.stretch[b], stretch,
            "bond {b}: its plastic stretch changed after it broke"
        );
        let [i, j] = sim.bonds.pair(b).map(|p| p as u32);
        let Ok(c) = sim.contacts.pairs.binary_search(&[i, j]) else {
            continue;
        };
        let start = sim.contacts.reference[c];
        let l0 = sim.bonds.rest_length[b];
        assert_eq!(start, (2.0 * r).min(l0 + stretch), "bond {b}");
        if d < 0.97 * 2.0 * r {
            // The contact's overlap when it takes over is the bond's elastic compression (a
            // few ε_y, more where a member lost bonds before and its dilatation stopped
            // following the volume), under half the overlap on the touching distance.
            assert!(
                start - d < 0.5 * (2.0 * r - d),
                "bond {b}: the contact starts at {start:.6e} m, the pair was {d:.6e} m apart"
            );
            flowed_short += 1;
        }
    }
    assert!(
        flowed_short > 100,
        "{flowed_short} broken pairs had flowed more than 3 % shorter (of {} bonds)",
        sim.bonds.len()
    );
}

/// Particle `i`'s intact bonds and the linear dilatation `(3/m) Σ_b L0_b p_ib` of its halves
/// over them, `m = Σ_b L0_b²` (None without intact bonds).
fn plastic_dilatation(sim: &Simulation, i: usize) -> (usize, Option<f64>) {
    let (mut intact, mut sum, mut weight) = (0, 0.0, 0.0);
    for b in sim.bonds.of_particle(i).filter(|&b| sim.bonds.is_intact(b)) {
        let l0 = sim.bonds.rest_length[b];
        sum += l0 * sim.bonds.particle_yield.half_of(b, i);
        weight += l0 * l0;
        intact += 1;
    }
    (intact, (weight > 0.0).then(|| 3.0 * sum / weight))
}

#[test]
fn a_particle_that_has_lost_a_bond_keeps_its_plastic_dilatation() {
    // While its bonds are intact, a particle that flows shifts its halves' linear dilatation
    // to the second-order excess of its fitted gradient, which grows with the stretch (0.02
    // at λ = 1.2). Once it has lost a bond that fit no longer measures the volume around it,
    // and shifting to it did work on the bonds still loaded (bursts that flung the spheres
    // of a fracturing bar out at up to 240 m/s). Then only its returns change its halves,
    // and they leave its dilatation alone. Perfectly plastic, failing at a net plastic
    // strain of 0.2, pulled at constant volume along z, 20 % less at the bottom than at the
    // top (to λ = 1.25 there): the top layers break first, and the layers below flow on
    // with the bonds to them lost until they reach the failure strain in turn.
    let (mut sim, reference, _) = block(law(0.0), 0.2);
    let n = reference.len();
    let total: Vec<usize> = (0..n).map(|i| sim.bonds.of_particle(i).count()).collect();
    let mut last: Vec<(usize, Option<f64>)> = vec![(0, None); n];
    let (mut held, mut shifted) = (0, 0);
    for k in 1..=250 {
        pull_graded(&mut sim, &reference, 1e-3 * k as f64);
        for (i, previous) in last.iter_mut().enumerate() {
            let now = plastic_dilatation(&sim, i);
            if let ((was, Some(before)), (intact, Some(after))) = (*previous, now) {
                if was == intact && intact < total[i] {
                    assert!(
                        (after - before).abs() < 1e-12,
                        "step {k}, particle {i} ({intact} of {} bonds): {before:.6e} → {after:.6e}",
                        total[i]
                    );
                    held += 1;
                } else if intact == total[i] && (after - before).abs() > 1e-6 {
                    shifted += 1;
                }
            }
            *previous = now;
        }
    }
    assert!(held > 1000, "{held} particle steps with a bond lost");
    assert!(
        shifted > 1000,
        "{shifted} particle steps of an intact shift"
    );
}

/// Put every sphere where an isochoric pull along z of local stretch
/// `λ(Z) = 1 + e (0.8 + 0.2 t)`, `t` the sphere's height in the block from 0 to 1, sends it
/// (z integrated from the bottom, lateral contraction `1/√λ` about the axis), and take one
/// step.
fn pull_graded(sim: &mut Simulation, reference: &[DVec3], e: f64) {
    let (lo, hi) = demcal::util::bounding_box(reference);
    let centre = 0.5 * (lo + hi);
    let height = hi.z - lo.z;
    for (x, &x0) in sim.particles.position.iter_mut().zip(reference) {
        let h = x0.z - lo.z;
        let stretch = 1.0 + e * (0.8 + 0.2 * h / height);
        let z = lo.z + h + e * (0.8 * h + 0.1 * h * h / height);
        let lateral = 1.0 / stretch.sqrt();
        *x = DVec3::new(
            centre.x + lateral * (x0.x - centre.x),
            centre.y + lateral * (x0.y - centre.y),
            z,
        );
    }
    sim.step().unwrap();
}
