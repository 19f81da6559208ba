//! Tests of the bond store, the laws and the kernel.

use super::law::*;
use super::*;
use crate::dem::BondStrength;
use crate::util::Rng;

/// Two blocks' worth of jittered spheres in a row and one block less three of bonds between
/// neighbours: some broken, a third of them with plastic history (some past softening).
struct BlockFixture {
    pos: Vec<DVec3>,
    vel: Vec<DVec3>,
    omega: Vec<DVec3>,
    rad: Vec<f64>,
    count: usize,
    pairs: Vec<[u32; 2]>,
    rest_length: Vec<f64>,
    damping: Vec<f64>,
    shear0: [Vec<f64>; 3],
    broken0: Vec<u32>,
    accumulated0: Vec<f64>,
    plastic0: [Vec<f64>; 3],
    volumetric: Vec<f64>,
}

/// The strength envelope of the fixture's laws: tension 1.5 GPa, cohesion 30 MPa, friction
/// 0.6.
fn fixture_strength() -> BondStrength {
    BondStrength {
        tensile: 1.5e9,
        cohesion: 3e7,
        friction: 0.6,
    }
}

fn block_fixture(plasticity: &BondPlasticity) -> BlockFixture {
    let mut rng = Rng::new(3);
    let n = 2 * BLOCK;
    let mut pos = Vec::new();
    let mut vel = Vec::new();
    let mut omega = Vec::new();
    let mut rad = Vec::new();
    for p in 0..n {
        pos.push(DVec3::new(
            1.9e-3 * p as f64 + 2e-5 * rng.normal(),
            1e-4 * rng.normal(),
            1e-4 * rng.normal(),
        ));
        vel.push(DVec3::new(rng.normal(), rng.normal(), rng.normal()));
        omega.push(1e3 * DVec3::new(rng.normal(), rng.normal(), rng.normal()));
        rad.push(1e-3 * rng.range(0.9, 1.1));
    }
    let count = BLOCK - 3;
    let pairs: Vec<[u32; 2]> = (0..count as u32).map(|b| [b, b + 1]).collect();
    let rest_length: Vec<f64> = (0..count).map(|_| 1.9e-3 * rng.range(0.985, 1.0)).collect();
    let damping: Vec<f64> = (0..count).map(|_| rng.range(0.0, 10.0)).collect();
    let shear0: [Vec<f64>; 3] =
        std::array::from_fn(|_| (0..count).map(|_| 1e-7 * rng.normal()).collect());
    let broken0: Vec<u32> = (0..count)
        .map(|b| if b % 7 == 3 { 5 } else { INTACT })
        .collect();
    let accumulated0: Vec<f64> = (0..count)
        .map(|b| {
            if b % 3 == 0 {
                rng.range(0.0, 0.01)
            } else {
                0.0
            }
        })
        .collect();
    let plastic0: [Vec<f64>; 3] = [
        accumulated0.iter().map(|a| 0.5 * a * 1.9e-3).collect(),
        accumulated0.clone(),
        accumulated0
            .iter()
            .map(|&a| plasticity.yield_strain_at(a))
            .collect(),
    ];
    let volumetric: Vec<f64> = (0..n).map(|_| 1e9 * rng.normal()).collect();
    BlockFixture {
        pos,
        vel,
        omega,
        rad,
        count,
        pairs,
        rest_length,
        damping,
        shear0,
        broken0,
        accumulated0,
        plastic0,
        volumetric,
    }
}

/// Every SIMD build of the bond kernel gives bit-identical results, so runs on machines
/// with and without AVX2 or AVX-512 agree (trial memoisation depends on it). The block
/// mixes intact, already broken and breaking bonds, and has a ragged tail; with the
/// elastic–plastic law it also mixes yielding, earlier yielded and elastic bonds, and the
/// volumetric term's coefficients are on, and some yielded bonds have softened. The return
/// mapping gives the same bits lane by lane and side by side, for increments that the
/// series takes and larger ones.
#[test]
fn simd_paths_agree_bit_for_bit() {
    let plasticity = BondPlasticity {
        yield_strain: 0.004,
        tangent_ratio: 0.1,
        saturation_strain: 0.002,
        saturation_scale: 0.01,
        softening_from: 0.3,
        plateau_strain: 0.0,
    };
    let law = BondLaw::new(
        &BondParams {
            strength: Some(fixture_strength()),
            max_strain: 0.01,
            ..BondParams::default()
        },
        1e-8,
    );
    let BlockFixture {
        pos,
        vel,
        omega,
        rad,
        count,
        pairs,
        rest_length,
        damping,
        shear0,
        broken0,
        accumulated0,
        plastic0,
        volumetric,
    } = block_fixture(&plasticity);
    let (softening_start, softening_inv_span) = plasticity.softening(law.max_strain);
    let softened = accumulated0
        .iter()
        .filter(|&&a| a > softening_start)
        .count();
    assert!(softened > 3, "{softened} softened bonds");
    type Outcome = (Vec<u64>, Vec<u32>, u32);
    let run = |simd: Simd,
               check_shear: bool,
               energy: bool,
               plastic: bool,
               dense_return_from: usize|
     -> Outcome {
        let view = ParticleView {
            pos: &pos,
            vel: &vel,
            omega: &omega,
            rad: &rad,
            volumetric: if plastic { &volumetric } else { &[] },
        };
        let mut block = Block::new();
        let mut shear = shear0.clone();
        let mut broken = broken0.clone();
        let mut state = plastic0.clone();
        let mut yielded: Vec<bool> = plastic0[1].iter().map(|&a| a > 0.0).collect();
        if !plastic {
            state = Default::default();
            yielded.clear();
        }
        let [ux, uy, uz] = &mut shear;
        let [sp, sa, sy] = &mut state;
        let mut bonds = BondSlice {
            pairs: &pairs,
            rest_length: &rest_length,
            damping: &damping,
            shear: [&mut ux[..], &mut uy[..], &mut uz[..]],
            broken: &mut broken,
            plastic: [&mut sp[..], &mut sa[..], &mut sy[..]],
            yielded: &mut yielded,
        };
        let law = BondLaw {
            simd,
            check_strength: check_shear,
            plasticity: plastic.then_some(plasticity),
            softening_start: if plastic {
                softening_start
            } else {
                f64::INFINITY
            },
            softening_inv_span: if plastic { softening_inv_span } else { 0.0 },
            dense_return_from,
            ..law
        };
        let k = run_block(&mut block, &view, &law, 9, &mut bonds, energy);
        let energies = if energy { &block.energy } else { &block.fx };
        let bits = [
            &block.fx, &block.fy, &block.fz, &block.mx, &block.my, &block.mz, energies,
        ]
        .iter()
        .flat_map(|a| a[..count].iter())
        .chain(shear.iter().flatten())
        .chain(state.iter().flatten())
        .map(|x| x.to_bits())
        .collect();
        let increments: Vec<f64> = state[1]
            .iter()
            .zip(&plastic0[1])
            .map(|(a, b)| a - b)
            .filter(|&d| d > 0.0)
            .collect();
        let yielded = increments.len();
        // The series takes increments up to α_q/16, the exact mapping larger ones.
        let by_series = increments
            .iter()
            .filter(|&&d| d <= plasticity.saturation_scale / 16.0)
            .count();
        if plastic {
            assert!(
                yielded > 0 && yielded < count / 2,
                "the block should mix yielding and elastic bonds ({yielded} yielded)"
            );
            assert!(
                by_series > 0 && by_series < yielded,
                "the block should mix small and large increments ({by_series} of {yielded} small)"
            );
        }
        (bits, broken, k)
    };
    for plastic in [false, true] {
        for (check_shear, energy) in [(true, true), (true, false), (false, true), (false, false)] {
            // Lane by lane, or side by side (only the plastic law yields).
            let baseline = run(Simd::Baseline, check_shear, energy, plastic, usize::MAX);
            let breaks = baseline.2;
            assert!(
                breaks > 0 && (breaks as usize) < count - count / 7 - 1,
                "the block should mix breaking and surviving bonds ({breaks} broke)"
            );
            for simd in [Simd::Baseline, Simd::Avx2, Simd::Avx512] {
                if simd <= Simd::available() {
                    for dense in [0, usize::MAX] {
                        assert!(
                            run(simd, check_shear, energy, plastic, dense) == baseline,
                            "{simd:?} (dense return from {dense}) differs from the baseline (shear limit {check_shear}, energy {energy}, plastic {plastic})"
                        );
                    }
                }
            }
        }
    }
}

/// Bonds without shear spring (κ = 0) take a kernel without the shear terms, which are zero
/// there. It gives the general kernel's forces, energies and breaks at κ = 0: exactly where
/// the spheres do not spin, and to round-off where they do (the general kernel's spin term
/// `r ω × n` is normal to the bond only to round-off). It does so bit for bit on every SIMD
/// width, and leaves the shear displacements as they were.
#[test]
fn central_bonds_give_the_general_kernels_forces_at_zero_shear_ratio() {
    let plasticity = BondPlasticity::never_yields();
    let mut fixture = block_fixture(&plasticity);
    let count = fixture.count;
    let params = BondParams {
        shear_ratio: 0.0,
        compression_ratio: 2.0,
        strength: Some(fixture_strength()),
        max_strain: 0.01,
        ..BondParams::default()
    };
    let central = BondLaw::new(&params, 1e-8);
    assert!(central.central, "κ = 0 without plasticity is central");
    let general = BondLaw {
        central: false,
        ..central
    };
    type Outcome = (Vec<f64>, Vec<u32>, u32, [Vec<f64>; 3]);
    let run = |law: &BondLaw, f: &BlockFixture, energy: bool| -> Outcome {
        let view = ParticleView {
            pos: &f.pos,
            vel: &f.vel,
            omega: &f.omega,
            rad: &f.rad,
            volumetric: &f.volumetric,
        };
        let mut block = Block::new();
        let mut shear = f.shear0.clone();
        let mut broken = f.broken0.clone();
        let [ux, uy, uz] = &mut shear;
        let mut bonds = BondSlice {
            pairs: &f.pairs,
            rest_length: &f.rest_length,
            damping: &f.damping,
            shear: [&mut ux[..], &mut uy[..], &mut uz[..]],
            broken: &mut broken,
            plastic: Default::default(),
            yielded: &mut [],
        };
        let k = run_block(&mut block, &view, law, 9, &mut bonds, energy);
        let values = [&block.fx, &block.fy, &block.fz, &block.energy]
            .iter()
            .flat_map(|a| a[..count].iter().copied())
            .collect();
        (values, broken, k, shear)
    };
    for energy in [true, false] {
        // Spins do not enter a central bond.
        let spinning = run(&central, &fixture, energy);
        let breaks = spinning.2;
        assert!(
            breaks > 0 && (breaks as usize) < count - count / 7 - 1,
            "the block should mix breaking and surviving bonds ({breaks} broke)"
        );
        assert_eq!(spinning.3, fixture.shear0, "shear displacements untouched");
        let reference = run(&general, &fixture, energy);
        assert_eq!((&spinning.1, spinning.2), (&reference.1, reference.2));
        let scale = reference.0.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        for (a, b) in spinning.0.iter().zip(&reference.0) {
            assert!((a - b).abs() <= 1e-12 * scale, "{a} against {b}");
        }
        let saved = std::mem::replace(&mut fixture.omega, vec![DVec3::ZERO; 2 * BLOCK]);
        let still = run(&central, &fixture, energy);
        let reference = run(&general, &fixture, energy);
        fixture.omega = saved;
        assert_eq!(
            (&still.0, &still.1, still.2),
            (&reference.0, &reference.1, reference.2)
        );
        assert_eq!(still.0, spinning.0, "the spins change nothing");
        for simd in [Simd::Baseline, Simd::Avx2, Simd::Avx512] {
            if simd <= Simd::available() {
                let other = run(&BondLaw { simd, ..central }, &fixture, energy);
                let bits = |o: &Outcome| o.0.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&other), bits(&spinning), "{simd:?}");
                assert_eq!((&other.1, other.2), (&spinning.1, spinning.2), "{simd:?}");
            }
        }
    }
}
