//! Property extraction from stress–strain curves (ISO 6892-1 / ISO 527-1 style).

use serde::{Deserialize, Serialize};

/// Least-squares slope and intercept of `y` against `x`.
pub fn linear_fit(x: &[f64], y: &[f64]) -> Option<(f64, f64)> {
    let n = x.len();
    if n < 2 || n != y.len() {
        return None;
    }
    let mx = x.iter().sum::<f64>() / n as f64;
    let my = y.iter().sum::<f64>() / n as f64;
    let sxx: f64 = x.iter().map(|v| (v - mx) * (v - mx)).sum();
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let slope = sxy / sxx;
    Some((slope, my - slope * mx))
}

/// `y` at the first crossing of `x = at` by the polyline through `points` (x, y), linear
/// between its two points; None when the polyline never reaches `at`.
pub fn at_first_crossing(points: impl IntoIterator<Item = (f64, f64)>, at: f64) -> Option<f64> {
    let mut points = points.into_iter();
    let mut last = points.next()?;
    for p in points {
        if last.0 <= at && at <= p.0 && p.0 > last.0 {
            let t = (at - last.0) / (p.0 - last.0);
            return Some(last.1 + t * (p.1 - last.1));
        }
        last = p;
    }
    None
}

/// Index of the largest of `values` (the last of equal ones; 0 when empty): the peak of a
/// recorded curve.
pub fn peak_index(values: &[f64]) -> usize {
    (0..values.len())
        .max_by(|&a, &b| values[a].total_cmp(&values[b]))
        .unwrap_or(0)
}

/// Share of its load a brittle specimen must lose for its first peak to be its strength:
/// once the load has fallen 20 % below its running maximum the specimen has failed, and what
/// the platens press afterwards is its debris (a granite cylinder that dropped from 99.6 to 68
/// MPa and was pressed on to 112 MPa with three quarters of its bonds broken; discs crushed
/// after they split).
pub const FAILURE_RELEASE: f64 = 0.2;

/// Index of the failure peak of a brittle test's load curve: the running maximum at the first
/// sample that falls `release` (a share, [`FAILURE_RELEASE`]) below it; the largest value
/// when no sample does.
pub fn failure_peak_index(values: &[f64], release: f64) -> usize {
    let mut peak = 0;
    for (k, &v) in values.iter().enumerate() {
        if v > values[peak] {
            peak = k;
        } else if values[peak] > 0.0 && v < (1.0 - release) * values[peak] {
            return peak;
        }
    }
    peak_index(values)
}

/// Least-squares slope of `y` against `x` over the samples whose `stress` lies in
/// `[lo, hi]`; NaN when fewer than two do.
pub fn window_slope<S>(
    samples: &[S],
    stress: impl Fn(&S) -> f64,
    (lo, hi): (f64, f64),
    x: impl Fn(&S) -> f64,
    y: impl Fn(&S) -> f64,
) -> f64 {
    let window: Vec<&S> = samples
        .iter()
        .filter(|s| (lo..=hi).contains(&stress(s)))
        .collect();
    let xs: Vec<f64> = window.iter().map(|s| x(s)).collect();
    let ys: Vec<f64> = window.iter().map(|s| y(s)).collect();
    linear_fit(&xs, &ys).map_or(f64::NAN, |(slope, _)| slope)
}

/// Stress window of E (and ν) in every tensile test, simulated or measured, as fractions of
/// the curve's yield strength ([`ModulusReference`]): the regression below yield of ISO
/// 6892-1:2016 Annex G, about 10–40 % of the yield strength. The window was taken from a
/// description of the Annex, not from its text.
pub const MODULUS_WINDOW: (f64, f64) = (0.1, 0.4);

/// What E's window is a share of.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ModulusReference {
    /// ReL: the curve has a yield point.
    LowerYield,
    /// Rp0.2: it yields without a yield point.
    Rp02,
    /// Rm: it never left the 0.2 % offset line before its peak (an elastic–brittle curve).
    TensileStrength,
}

impl ModulusReference {
    /// The symbol a report prints.
    pub fn symbol(self) -> &'static str {
        match self {
            Self::LowerYield => "ReL",
            Self::Rp02 => "Rp0.2",
            Self::TensileStrength => "Rm",
        }
    }
}

/// E by regression over the window below yield, with what says whether the curve is
/// straight there.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ModulusFit {
    /// The regression's slope, Pa.
    pub modulus_pa: f64,
    /// What the window is a share of, and its value, Pa.
    pub reference: ModulusReference,
    /// The reference stress, Pa.
    pub reference_pa: f64,
    /// First and last sample of the rising branch inside the window.
    pub samples: (usize, usize),
    /// Coefficient of determination of the regression.
    pub r_squared: f64,
    /// Linearity check: the slope over the window's upper half of stress over that of its
    /// lower half, less one (0 for a straight line; negative where the curve bends over).
    pub curvature: f64,
}

impl ModulusFit {
    /// Curvature beyond which a window is reported as not straight: a tangent that falls by
    /// 5 % across the window.
    pub const BEND: f64 = 0.05;
}

/// Least-squares slope and coefficient of determination of `y` against `x`.
fn fit_with_r_squared(x: &[f64], y: &[f64]) -> Option<(f64, f64)> {
    let (slope, intercept) = linear_fit(x, y)?;
    let my = y.iter().sum::<f64>() / y.len() as f64;
    let total: f64 = y.iter().map(|v| (v - my) * (v - my)).sum();
    let left: f64 = x
        .iter()
        .zip(y)
        .map(|(a, b)| (b - slope * a - intercept).powi(2))
        .sum();
    Some((slope, if total > 0.0 { 1.0 - left / total } else { 1.0 }))
}

/// The samples of the last ascent of `stress[..=peak]` through `[lo, hi]`: from the first
/// sample above `lo` after the last one below it, up to the last one before the stress
/// first passes `hi`. A grip or extensometer seating that dips below `lo` before the
/// window is so left out.
fn ascent_through(stress: &[f64], peak: usize, (lo, hi): (f64, f64)) -> Option<(usize, usize)> {
    let end = peak.min(stress.len().checked_sub(1)?);
    let above = (0..=end).find(|&k| stress[k] > hi).unwrap_or(end + 1);
    let first = (0..above)
        .rev()
        .find(|&k| stress[k] < lo)
        .map_or(0, |k| k + 1);
    (above >= first + 2).then(|| (first, above - 1))
}

/// Slope of `y` against `strain` over samples `first..=last` (see [`ModulusFit::samples`]).
pub fn slope_over(samples: (usize, usize), x: &[f64], y: &[f64]) -> f64 {
    let (a, b) = samples;
    if b >= x.len().min(y.len()) {
        return f64::NAN;
    }
    linear_fit(&x[a..=b], &y[a..=b]).map_or(f64::NAN, |(slope, _)| slope)
}

/// E of a tensile curve (ISO 6892-1 Annex G): the regression of stress on strain over
/// [`MODULUS_WINDOW`] of the yield strength on the rising branch up to `peak`. The yield
/// strength is ReL where the curve has a yield point ([`yield_point`]); otherwise Rp0.2,
/// which itself needs E (its offset line's slope), so E and Rp0.2 are iterated from a
/// first window on Rm until the window keeps its samples; Rm where the curve never leaves
/// the offset line. None when fewer than two samples lie in the window.
pub fn modulus_below_yield(strain: &[f64], stress: &[f64], peak: usize) -> Option<ModulusFit> {
    let end = peak.min(stress.len().checked_sub(1)?);
    let window = |of: f64| (MODULUS_WINDOW.0 * of, MODULUS_WINDOW.1 * of);
    let slope = |samples| slope_over(samples, strain, stress);
    let rm = stress[end];
    let (reference, reference_pa, samples) =
        if let Some((_, lower)) = yield_point(strain, stress, end) {
            let samples = ascent_through(stress, end, window(lower))?;
            (ModulusReference::LowerYield, lower, samples)
        } else {
            // Rp0.2 with E from a first window on Rm, then the window on that Rp0.2, until
            // the window keeps its samples (a few rounds; a last round that still moves
            // it by a sample is taken as it is).
            let mut samples = ascent_through(stress, end, window(rm))?;
            let mut yield_pa = None;
            for _ in 0..20 {
                let Some(next_yield) = rp02(strain, stress, slope(samples), end) else {
                    break;
                };
                yield_pa = Some(next_yield);
                let next = ascent_through(stress, end, window(next_yield))?;
                if next == samples {
                    break;
                }
                samples = next;
            }
            match yield_pa {
                Some(yield_pa) => (ModulusReference::Rp02, yield_pa, samples),
                None => (ModulusReference::TensileStrength, rm, samples),
            }
        };
    let (a, b) = samples;
    let (modulus_pa, r_squared) = fit_with_r_squared(&strain[a..=b], &stress[a..=b])?;
    // The halves split at the window's middle stress.
    let middle = 0.5 * (stress[a] + stress[b]);
    let split = (a..=b).find(|&k| stress[k] >= middle).unwrap_or(b);
    let lower_half = slope_over((a, split), strain, stress);
    let upper_half = slope_over((split, b), strain, stress);
    Some(ModulusFit {
        modulus_pa,
        reference,
        reference_pa,
        samples,
        r_squared,
        curvature: upper_half / lower_half - 1.0,
    })
}

/// Stress window, as fractions of the yield strength (ReL, or Rp0.2 without a yield point),
/// over which [`yield_tangent_ratio`] takes the tangent: around 0.8 of it, where a metal's
/// curve is still straight and a bar whose bonds yield one orientation after another has
/// already bent.
pub const YIELD_TANGENT_WINDOW: (f64, f64) = (0.75, 0.85);

/// How sharp a curve's yield is: the regression slope of its last ascent through
/// [`YIELD_TANGENT_WINDOW`] of `yield_pa` (up to `peak`) over the modulus `modulus` (both
/// Pa). 1 for a curve straight up to yield, less where it bends before. None with fewer than
/// three samples in the window, or without a finite, positive modulus and yield strength.
pub fn yield_tangent_ratio(
    strain: &[f64],
    stress: &[f64],
    peak: usize,
    yield_pa: f64,
    modulus: f64,
) -> Option<f64> {
    let positive = |v: f64| v.is_finite() && v > 0.0;
    if !(positive(yield_pa) && positive(modulus)) {
        return None;
    }
    let (lo, hi) = YIELD_TANGENT_WINDOW;
    let (a, b) = ascent_through(stress, peak, (lo * yield_pa, hi * yield_pa))?;
    if b < a + 2 {
        return None;
    }
    let slope = slope_over((a, b), strain, stress);
    slope.is_finite().then_some(slope / modulus)
}

/// Stress window of the initial modulus and Poisson's ratio, as fractions of Rm: above the
/// first samples of the clamp's start, below where a bonded bar first yields.
pub const INITIAL_WINDOW: (f64, f64) = (0.02, 0.15);

/// Tensile properties of one curve.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TensileProperties {
    /// Young's modulus from the extensometer, Pa: the regression below yield of
    /// [`modulus_below_yield`].
    pub youngs_modulus_pa: f64,
    /// How E was taken: its window, the fit's quality (None: too few samples below yield).
    pub modulus_fit: Option<ModulusFit>,
    /// Young's modulus from the clamp path over E's samples, Pa (lower where heads and
    /// clamps are compliant).
    pub youngs_modulus_clamp_pa: f64,
    /// Poisson's ratio over E's samples.
    pub poisson_ratio: f64,
    /// Initial modulus, Pa: the extensometer slope over [`INITIAL_WINDOW`] of Rm, below the
    /// stress where a bar whose bonds yield one orientation after another starts to bend.
    /// It equals `youngs_modulus_pa` where the curve is straight through E's window.
    pub initial_modulus_pa: f64,
    /// Poisson's ratio over [`INITIAL_WINDOW`].
    pub initial_poisson_ratio: f64,
    /// Tensile strength Rm = F_max / A0, Pa.
    pub tensile_strength_pa: f64,
    /// Extensometer strain at Rm.
    pub strain_at_peak: f64,
    /// Total extension at fracture A_t: the extensometer strain just before the sudden drop
    /// of force (None: no fracture, or one outside the extensometer's marks).
    pub total_strain_at_break: Option<f64>,
    /// Elongation after fracture A (ISO 6892-1): A_t less its elastic part, the stress at
    /// fracture over E (None as for A_t): the crack opening and plastic stretch between
    /// the marks.
    pub strain_at_break: Option<f64>,
    /// Reference height of the fracture from the specimen centre, m (None: no fracture).
    pub fracture_position_m: Option<f64>,
    /// Whether the fracture lies between the extensometer's marks (None: no fracture).
    pub fracture_in_gauge: Option<bool>,
    /// 0.2 % offset yield strength, Pa (None: the curve never left the offset line).
    pub rp02_pa: Option<f64>,
    /// Upper yield strength ReH, Pa: the stress before the first fall of at least 1 % below
    /// the peak (None: no yield point).
    pub upper_yield_pa: Option<f64>,
    /// Lower yield strength, Pa: ReL, the lowest stress of the yield plateau after ReH,
    /// where the curve has a yield point; Rp0.2 where it has none (ISO 6892-1 reports the
    /// one or the other).
    pub lower_yield_pa: Option<f64>,
    /// Percentage plastic extension at maximum force Ag (ISO 6892-1): the strain at Rm
    /// less Rm/E.
    pub uniform_elongation: f64,
    /// Percentage reduction of area Z at fracture, `1 − S_u/S_0`, from the narrowest layer of
    /// the gauge section just before fracture (None: no fracture in the gauge).
    pub reduction_of_area: Option<f64>,
    /// Ratio of plastic lateral to plastic axial logarithmic strain over the uniform part of
    /// the pull, from [`PLASTIC_FLOW_FROM`] to Ag ([`plastic_lateral_ratio`]): 0.5 for flow at
    /// constant volume (None: the bar did not pull uniformly that far).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plastic_lateral_ratio: Option<f64>,
    /// The tangent around 0.8 of the yield strength over E ([`yield_tangent_ratio`]): how
    /// sharp the yield is (None: too few samples there).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub yield_tangent_ratio: Option<f64>,
    /// Largest relative difference of the sensors from the gauge sensor at the peak.
    pub sensor_disagreement: f64,
    /// Sensors agreed within 2 % at the peak.
    pub quasi_static: bool,
}

/// Fall that makes a yield point, as a fraction of the stress before it.
pub const YIELD_DROP: f64 = 0.01;

/// Extensometer strain from which [`plastic_lateral_ratio`] regresses: past the yield
/// plateau of a steel, where the plastic strain is many times the elastic.
pub const PLASTIC_FLOW_FROM: f64 = 0.02;

/// Ratio of plastic lateral to plastic axial strain over the samples from
/// [`PLASTIC_FLOW_FROM`] to the peak `peak` (Ag): minus the regression slope of
/// `ln(1 + ε_l) + ν σ/E` on `ln(1 + ε) − σ/E`, logarithmic so that flow at constant volume
/// gives 0.5 at any strain (`ε` the extensometer strain, `ε_l` the lateral strain, `σ` the
/// engineering stress; the elastic parts are small there). None with fewer than five
/// samples in that range or without a finite, positive E.
pub fn plastic_lateral_ratio(
    strain: &[f64],
    lateral: &[f64],
    stress: &[f64],
    modulus: f64,
    poisson: f64,
    peak: usize,
) -> Option<f64> {
    if !(modulus.is_finite() && modulus > 0.0 && poisson.is_finite()) {
        return None;
    }
    let end = (peak + 1)
        .min(strain.len())
        .min(lateral.len())
        .min(stress.len());
    let (mut xs, mut ys) = (Vec::new(), Vec::new());
    for k in (0..end).filter(|&k| strain[k] >= PLASTIC_FLOW_FROM && lateral[k] > -1.0) {
        let elastic = stress[k] / modulus;
        xs.push(strain[k].ln_1p() - elastic);
        ys.push(lateral[k].ln_1p() + poisson * elastic);
    }
    if xs.len() < 5 {
        return None;
    }
    linear_fit(&xs, &ys).map(|(slope, _)| -slope)
}

/// Share of the peak stress below which the start of a curve is its initial transient: a
/// measured curve that unloads and reloads there is seating in its grips or extensometer,
/// not yielding (the E window begins at this share too).
pub const TRANSIENT_SHARE: f64 = 0.1;

/// The initial transient of a curve with its peak at `peak`: the index from which the
/// stress stays above [`TRANSIENT_SHARE`] of the peak up to it, and whether the curve fell
/// (by at least [`YIELD_DROP`] of its running maximum) before that index, i.e. whether
/// there was a seating transient to skip at all.
pub fn initial_transient(stress: &[f64], peak: usize) -> (usize, bool) {
    let end = peak.min(stress.len().saturating_sub(1));
    let level = TRANSIENT_SHARE * stress.get(end).copied().unwrap_or(0.0);
    let start = (0..end)
        .rev()
        .find(|&k| stress[k] <= level)
        .map_or(0, |k| k + 1);
    let mut highest = f64::NEG_INFINITY;
    let mut fell = false;
    for &s in &stress[..start] {
        fell |= highest > 0.0 && s < (1.0 - YIELD_DROP) * highest;
        highest = highest.max(s);
    }
    (start, fell)
}

/// Upper and lower yield strength (ISO 6892-1 ReH, ReL) of a curve with a yield point, Pa:
/// ReH is the stress at the first sample before the peak `peak` after which the stress
/// falls by at least [`YIELD_DROP`] of it before rising past it again; ReL the lowest stress
/// from there until the curve first rises past ReH (the yield plateau). The initial
/// transient is ignored, as the standard asks: only samples after the curve has risen past
/// [`TRANSIENT_SHARE`] of the peak for good can be ReH ([`initial_transient`]), so a grip
/// or extensometer seating that unloads a little at the start is not a yield point. A yield
/// point opens plastic flow, so only falls in the first quarter of the strain to the peak
/// count (later ones are damage). None when the curve has no such fall.
pub fn yield_point(strain: &[f64], stress: &[f64], peak: usize) -> Option<(f64, f64)> {
    let end = peak.min(stress.len().saturating_sub(1));
    let early = 0.25 * strain.get(end).copied().unwrap_or(0.0);
    let (start, _) = initial_transient(stress, end);
    for k in (start.max(1)..end).take_while(|&k| strain[k] <= early) {
        let top = stress[k];
        if !(top > 0.0 && top >= stress[k - 1]) {
            continue;
        }
        let mut lowest = top;
        for &s in &stress[k + 1..=end] {
            if s > top {
                break;
            }
            lowest = lowest.min(s);
        }
        if lowest < (1.0 - YIELD_DROP) * top {
            return Some((top, lowest));
        }
    }
    None
}

/// 0.2 % offset yield (ISO 6892-1): the first point before the peak where the curve falls
/// below the line of slope `modulus` through (0.002, 0), interpolated.
pub fn rp02(strain: &[f64], stress: &[f64], modulus: f64, peak: usize) -> Option<f64> {
    let gap = |k: usize| stress[k] - modulus * (strain[k] - 0.002);
    for k in 1..=peak.min(strain.len().saturating_sub(1)) {
        let (g0, g1) = (gap(k - 1), gap(k));
        if g0 > 0.0 && g1 <= 0.0 {
            let t = g0 / (g0 - g1);
            return Some(stress[k - 1] + t * (stress[k] - stress[k - 1]));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_failure_peak_is_the_first_one_the_load_falls_from() {
        // A peak of 100, a fall to 70 (30 %), then debris pressed to 120: the first.
        let failed = [0.0, 50.0, 100.0, 90.0, 70.0, 95.0, 120.0, 60.0];
        assert_eq!(failure_peak_index(&failed, 0.2), 2);
        // A dip of 10 % on the way up is not a failure: the largest value.
        let dip = [0.0, 50.0, 100.0, 90.0, 110.0, 130.0, 40.0];
        assert_eq!(failure_peak_index(&dip, 0.2), 5);
        // Still rising at the end.
        assert_eq!(failure_peak_index(&[0.0, 1.0, 2.0], 0.2), 2);
        assert_eq!(failure_peak_index(&[], 0.2), 0);
    }

    /// Strain and stress of `f` sampled every 1e-5 up to `end`.
    fn curve(end: f64, f: impl Fn(f64) -> f64) -> (Vec<f64>, Vec<f64>) {
        let n = (end / 1e-5).round() as usize;
        let strain: Vec<f64> = (0..=n).map(|k| 1e-5 * k as f64).collect();
        let stress = strain.iter().map(|&x| f(x)).collect();
        (strain, stress)
    }

    fn fit_of((strain, stress): &(Vec<f64>, Vec<f64>)) -> ModulusFit {
        modulus_below_yield(strain, stress, peak_index(stress)).expect("a window")
    }

    #[test]
    fn the_yield_tangent_is_one_for_a_straight_curve_and_ramberg_osgoods_secant_otherwise() {
        // Elastic–perfectly plastic: straight to yield, so the ratio is 1.
        let (strain, stress) = curve(0.01, |x| (2e11 * x).min(400e6));
        let peak = strain.len() - 1;
        let ratio = yield_tangent_ratio(&strain, &stress, peak, 400e6, 2e11).unwrap();
        assert!((ratio - 1.0).abs() < 1e-9, "{ratio}");
        // Ramberg–Osgood, ε = σ/E + 0.002 (σ/σ0)^5, sampled densely in stress: the slope
        // over 0.75–0.85 σ0 is the chord's, Δσ/Δε between the two ends (the regression of a
        // smooth convex arc lies within 1 % of it here), far below E.
        let (e, s0) = (2e11, 400e6);
        let eps = |s: f64| s / e + 0.002 * (s / s0).powi(5);
        let stress: Vec<f64> = (0..=12_000).map(|k| 1e5 * k as f64).collect();
        let strain: Vec<f64> = stress.iter().map(|&s| eps(s)).collect();
        let ratio = yield_tangent_ratio(&strain, &stress, stress.len() - 1, s0, e).unwrap();
        let chord = 0.1 * s0 / (eps(0.85 * s0) - eps(0.75 * s0)) / e;
        assert!(
            (ratio / chord - 1.0).abs() < 0.01,
            "{ratio} against {chord}"
        );
        assert!(ratio < 0.5, "{ratio}");
        // Too few samples in the window, or no modulus: none.
        assert_eq!(
            yield_tangent_ratio(&strain[..2], &stress[..2], 1, s0, e),
            None
        );
        assert_eq!(
            yield_tangent_ratio(&strain, &stress, 100, s0, f64::NAN),
            None
        );
    }

    #[test]
    fn e_of_an_elastic_perfectly_plastic_curve_is_its_slope_on_rp02() {
        // 200 GPa to 400 MPa, then hardening at 1 GPa to 10 % strain.
        let c = curve(0.1, |x| (2e11 * x).min(400e6 + 1e9 * (x - 2e-3).max(0.0)));
        let fit = fit_of(&c);
        assert_eq!(fit.reference, ModulusReference::Rp02);
        // Rp0.2: the offset line 2e11 (x − 0.002) meets 400 MPa + 1e9 (x − 0.002).
        let rp = 400e6 + 1e9 * 400e6 / (2e11 - 1e9);
        assert!((fit.reference_pa - rp).abs() < 1e-6 * rp, "{fit:?}");
        assert!((fit.modulus_pa - 2e11).abs() < 1e-6 * 2e11, "{fit:?}");
        let (a, b) = fit.samples;
        assert!(c.1[a] >= 0.1 * rp && c.1[b] <= 0.4 * rp, "{fit:?}");
        assert!(
            c.1[a] < 0.1 * rp + 2e6 && c.1[b] > 0.4 * rp - 2e6,
            "{fit:?}"
        );
        assert!(fit.curvature.abs() < 1e-9 && fit.r_squared > 1.0 - 1e-12);
    }

    #[test]
    fn a_yield_point_puts_the_window_on_rel_and_a_brittle_curve_on_rm() {
        // 200 GPa to ReH 520 MPa, a fall to ReL 494 MPa, a plateau, then hardening.
        let c = curve(0.05, |x| {
            let elastic = 2e11 * x;
            if elastic <= 520e6 {
                elastic
            } else if x < 0.01 {
                494e6
            } else {
                494e6 + 5e9 * (x - 0.01)
            }
        });
        let fit = fit_of(&c);
        assert_eq!(fit.reference, ModulusReference::LowerYield);
        assert_eq!(fit.reference_pa, 494e6);
        assert!((fit.modulus_pa - 2e11).abs() < 1e-6 * 2e11, "{fit:?}");
        // Straight to a fracture at 0.1 %: the window is on Rm.
        let c = curve(1e-3, |x| 7e10 * x);
        let fit = fit_of(&c);
        assert_eq!(fit.reference, ModulusReference::TensileStrength);
        assert!((fit.reference_pa - 7e7).abs() < 1.0);
        assert!((fit.modulus_pa - 7e10).abs() < 1e-6 * 7e10, "{fit:?}");
    }

    #[test]
    fn a_seating_dip_below_the_window_is_left_out_and_a_bend_inside_it_is_reported() {
        // Grips settle: up to 30 MPa, back to 10 MPa, then straight at 200 GPa from 0.03 %
        // strain to a plateau at 500 MPa.
        let c = curve(0.05, |x| {
            if x <= 1.5e-4 {
                2e11 * x
            } else if x <= 3e-4 {
                30e6 - 20e6 * (x - 1.5e-4) / 1.5e-4
            } else {
                (10e6 + 2e11 * (x - 3e-4)).min(500e6)
            }
        });
        let fit = fit_of(&c);
        assert!((fit.modulus_pa - 2e11).abs() < 1e-6 * 2e11, "{fit:?}");
        // Straight to 50 MPa, then a tangent that falls linearly to 0 over 0.2 % strain (a
        // plateau at 250 MPa): the window (25–100 MPa) reaches into the bend, where the
        // tangent is down to 0.87 E at its top.
        let (knee, width) = (2.5e-4, 2e-3);
        let c = curve(0.05, |x| {
            let t = (x - knee).clamp(0.0, width);
            2e11 * x.min(knee) + 2e11 * (t - t * t / (2.0 * width)) + 1e6 * x
        });
        let fit = fit_of(&c);
        assert_eq!(fit.reference, ModulusReference::Rp02, "{fit:?}");
        assert!(fit.curvature < -ModulusFit::BEND, "{fit:?}");
    }

    #[test]
    fn the_plastic_lateral_ratio_is_one_half_at_constant_volume_at_any_strain() {
        // A bar of E 200 GPa, ν 0.3 that flows at 400 MPa plus linear hardening to a peak at
        // 15 % strain, whose sections keep (1 + ε)(1 + ε_l)² = 1 in the plastic part: the
        // ratio is 0.5 though the engineering strains' is 0.42–0.49 over that range; a bar
        // whose section shrinks at 0.3 of the axial log strain reads 0.3.
        let (e, nu) = (200e9, 0.3);
        let strain: Vec<f64> = (0..=1500).map(|k| 1e-4 * k as f64).collect();
        let stress: Vec<f64> = strain
            .iter()
            .map(|&x| (e * x).min(400e6 + 1e9 * x))
            .collect();
        let lateral_for = |ratio: f64| -> Vec<f64> {
            strain
                .iter()
                .zip(&stress)
                .map(|(&x, &s)| {
                    let elastic = s / e;
                    (-ratio * (x.ln_1p() - elastic) - nu * elastic).exp_m1()
                })
                .collect()
        };
        let peak = strain.len() - 1;
        for ratio in [0.5, 0.3] {
            let got = plastic_lateral_ratio(&strain, &lateral_for(ratio), &stress, e, nu, peak)
                .expect("a ratio");
            assert!((got - ratio).abs() < 1e-9, "{got} against {ratio}");
        }
        // A bar that never pulled past 2 % has none.
        assert_eq!(
            plastic_lateral_ratio(&strain, &lateral_for(0.5), &stress, e, nu, 150),
            None
        );
    }
}
