//! Property extraction from stress–strain curves (ISO 6892-1 / ISO 527-1 style).

use serde::Serialize;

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
/// Rm: the straight part of a metal's curve, below its yield.
pub const MODULUS_WINDOW: (f64, f64) = (0.1, 0.5);

/// Stress window of the initial modulus and Poisson's ratio, as fractions of Rm: above the
/// first samples of the clamp's start, below where a bonded bar first yields.
pub const INITIAL_WINDOW: (f64, f64) = (0.02, 0.15);

/// Tensile properties of one curve.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TensileProperties {
    /// Young's modulus from the extensometer, Pa.
    pub youngs_modulus_pa: f64,
    /// Young's modulus from the clamp path, Pa (lower where heads and clamps are compliant).
    pub youngs_modulus_clamp_pa: f64,
    /// Poisson's ratio in the same window.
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
    /// Largest relative difference of the sensors from the gauge sensor at the peak.
    pub sensor_disagreement: f64,
    /// Sensors agreed within 2 % at the peak.
    pub quasi_static: bool,
}

/// Fall that makes a yield point, as a fraction of the stress before it.
pub const YIELD_DROP: f64 = 0.01;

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
