//! A car's figures (docs/design.md, "Ground vehicle", the ground-vehicle issue): horizontal
//! error raw and with the drive's mean offset removed (the reference sits ≈ 1.45 m from the
//! GNSS antenna on the comma2k19 drive — a lever arm or receiver bias no filter can see),
//! heading against the reference's device yaw, the drift during a GNSS outage, and the same
//! figures for the GNSS fixes themselves, which are the floor a filter has to hold.

use crate::messages::TICK_NS;
use crate::messages::{Estimate, Gps, TruthState};
use crate::models::geodesy::{Geodetic, LocalFrame};
use crate::models::rotation::{from_wxyz, to_wxyz};
use std::collections::HashMap;

/// Reference solutions further apart than this are not interpolated between unless the
/// evaluation is given another limit (`--reference-gap-ms`), ns: the comma2k19 drive's
/// reference comes at 20 Hz, so a gap of 200 ms is already four samples lost.
pub const DEFAULT_REFERENCE_GAP_NS: u64 = 200_000_000;

/// The largest gap `--reference-gap-ms` may bridge, ns: over longer, a car turns and stops,
/// and the straight line between two samples is a figure of the interpolation, not the filter.
pub const MAX_REFERENCE_GAP_NS: u64 = 10_000_000_000;

/// A `--reference-gap-ms` value: a number of milliseconds above 0 and at most
/// `MAX_REFERENCE_GAP_NS`, in ns.
pub fn parse_reference_gap_ms(text: &str) -> Result<u64, String> {
    let ms: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("`{text}` is not a number of milliseconds"))?;
    let max_ms = MAX_REFERENCE_GAP_NS as f64 * 1e-6;
    if !(ms > 0.0 && ms <= max_ms) {
        return Err(format!(
            "{text} ms: the reference gap must be above 0 and at most {max_ms:.0} ms"
        ));
    }
    Ok((ms * 1e6).round() as u64)
}

/// Truth or reference states in time order, readable at any time between two of them.
pub struct Track {
    states: Vec<TruthState>,
    /// Neighbours further apart than this are not interpolated between, ns.
    max_gap_ns: u64,
}

impl Track {
    /// The states, interpolated across gaps up to `DEFAULT_REFERENCE_GAP_NS`.
    pub fn new(mut states: Vec<TruthState>) -> Self {
        states.sort_by_key(|s| s.t_valid_ns);
        states.dedup_by_key(|s| s.t_valid_ns);
        Self {
            states,
            max_gap_ns: DEFAULT_REFERENCE_GAP_NS,
        }
    }

    /// The same track interpolated across gaps up to `max_gap_ns`.
    pub fn with_max_gap(self, max_gap_ns: u64) -> Self {
        Self { max_gap_ns, ..self }
    }

    pub fn states(&self) -> &[TruthState] {
        &self.states
    }

    /// The state at `t_ns`: exact where one is recorded; else linear in position and velocity
    /// and slerped in attitude between neighbours at most the track's gap apart; never
    /// extrapolated.
    pub fn at(&self, t_ns: u64) -> Option<TruthState> {
        let i = self.states.partition_point(|s| s.t_valid_ns < t_ns);
        let b = self.states.get(i)?;
        if b.t_valid_ns == t_ns {
            return Some(*b);
        }
        let a = self.states.get(i.checked_sub(1)?)?;
        if b.t_valid_ns - a.t_valid_ns > self.max_gap_ns {
            return None;
        }
        let f = (t_ns - a.t_valid_ns) as f64 / (b.t_valid_ns - a.t_valid_ns) as f64;
        let lerp = |x: [f64; 3], y: [f64; 3]| std::array::from_fn(|k| x[k] + f * (y[k] - x[k]));
        let (qa, qb) = (from_wxyz(a.q_nb), from_wxyz(b.q_nb));
        let q = qa.try_slerp(&qb, f, 1e-12).unwrap_or(qa);
        Some(TruthState {
            t_valid_ns: t_ns,
            p_n_m: lerp(a.p_n_m, b.p_n_m),
            v_n_mps: lerp(a.v_n_mps, b.v_n_mps),
            q_nb: to_wxyz(&q),
            ..Default::default()
        })
    }

    /// The track at every tick it spans.
    pub fn on_ticks(&self) -> HashMap<u64, TruthState> {
        let (Some(first), Some(last)) = (self.states.first(), self.states.last()) else {
            return HashMap::new();
        };
        let mut t_k = first.t_valid_ns.div_ceil(TICK_NS) * TICK_NS;
        let mut out = HashMap::new();
        while t_k <= last.t_valid_ns {
            if let Some(s) = self.at(t_k) {
                out.insert(t_k, s);
            }
            t_k += TICK_NS;
        }
        out
    }

    /// Horizontal distance travelled in [start, end] s.
    pub fn distance_m(&self, start_s: f64, end_s: f64) -> f64 {
        let inside: Vec<&TruthState> = self
            .states
            .iter()
            .filter(|s| in_span(s.t_valid_ns, start_s, end_s))
            .collect();
        inside
            .windows(2)
            .map(|w| (w[1].p_n_m[0] - w[0].p_n_m[0]).hypot(w[1].p_n_m[1] - w[0].p_n_m[1]))
            .sum()
    }
}

fn in_span(t_ns: u64, start_s: f64, end_s: f64) -> bool {
    let t = t_ns as f64 * 1e-9;
    t >= start_s && t <= end_s
}

/// Yaw of a [w, x, y, z] attitude (ZYX Euler), rad.
pub fn yaw_of(q: [f64; 4]) -> f64 {
    let [w, x, y, z] = q;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// Horizontal errors [north, east] and their mean, with their RMS raw and about the mean.
struct Horizontal {
    errors: Vec<[f64; 2]>,
    mean: [f64; 2],
}

impl Horizontal {
    fn new(errors: Vec<[f64; 2]>) -> Self {
        let n = errors.len().max(1) as f64;
        let mean = [
            errors.iter().map(|e| e[0]).sum::<f64>() / n,
            errors.iter().map(|e| e[1]).sum::<f64>() / n,
        ];
        Self { errors, mean }
    }
    fn rms(&self) -> f64 {
        rms(&self.errors.iter().map(|e| e[0].hypot(e[1])).collect::<Vec<_>>())
    }
    fn rms_about(&self, offset: [f64; 2]) -> f64 {
        rms(&self
            .errors
            .iter()
            .map(|e| (e[0] - offset[0]).hypot(e[1] - offset[1]))
            .collect::<Vec<_>>())
    }
}

/// A filter's ground figures over the window.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GroundFigures {
    pub hor_rms_m: f64,
    /// About the mean [north, east] offset of the window outside any outage.
    pub hor_rms_offset_removed_m: f64,
    pub mean_offset_ne_m: [f64; 2],
    pub heading_rms_deg: f64,
    /// The largest horizontal error inside the outage, the mean offset removed.
    pub outage_hor_err_max_m: Option<f64>,
    pub outage_hor_err_max_raw_m: Option<f64>,
    pub outage_distance_m: Option<f64>,
}

/// `pairs`: each estimate with the truth or reference at its time.
pub fn ground_figures(
    pairs: &[(Estimate, TruthState)],
    window: [f64; 2],
    outage: Option<[f64; 2]>,
    track: &Track,
) -> GroundFigures {
    let in_outage = |t_ns: u64| outage.is_some_and(|[a, b]| in_span(t_ns, a, b));
    let scored: Vec<&(Estimate, TruthState)> = pairs
        .iter()
        .filter(|(e, _)| in_span(e.t_valid_ns, window[0], window[1]) && e.p_n_m.iter().all(|v| v.is_finite()))
        .collect();
    let horizontal = |e: &Estimate, t: &TruthState| [e.p_n_m[0] - t.p_n_m[0], e.p_n_m[1] - t.p_n_m[1]];
    let all = Horizontal::new(scored.iter().map(|(e, t)| horizontal(e, t)).collect());
    let outside = Horizontal::new(
        scored
            .iter()
            .filter(|(e, _)| !in_outage(e.t_valid_ns))
            .map(|(e, t)| horizontal(e, t))
            .collect(),
    );
    let offset = outside.mean;
    let heading: Vec<f64> = scored
        .iter()
        .map(|(e, t)| wrap(yaw_of(e.q_nb) - yaw_of(t.q_nb)).to_degrees())
        .collect();
    let inside: Vec<[f64; 2]> = scored
        .iter()
        .filter(|(e, _)| in_outage(e.t_valid_ns))
        .map(|(e, t)| horizontal(e, t))
        .collect();
    let max = |f: &dyn Fn(&[f64; 2]) -> f64| inside.iter().map(f).fold(f64::NAN, f64::max);
    GroundFigures {
        hor_rms_m: all.rms(),
        hor_rms_offset_removed_m: outside.rms_about(offset),
        mean_offset_ne_m: offset,
        heading_rms_deg: rms(&heading),
        outage_hor_err_max_m: outage.map(|_| max(&|e| (e[0] - offset[0]).hypot(e[1] - offset[1]))),
        outage_hor_err_max_raw_m: outage.map(|_| max(&|e| e[0].hypot(e[1]))),
        outage_distance_m: outage.map(|[a, b]| track.distance_m(a, b)),
    }
}

/// Each estimate's horizontal error in the window against time, `offset` [north, east]
/// removed (`GroundFigures::mean_offset_ne_m`): (s, m), for the plot beside the fixes'.
pub fn horizontal_error_series(
    pairs: &[(Estimate, TruthState)],
    window: [f64; 2],
    offset: [f64; 2],
) -> Vec<(f64, f64)> {
    pairs
        .iter()
        .filter(|(e, _)| in_span(e.t_valid_ns, window[0], window[1]))
        .map(|(e, t)| {
            let error = (e.p_n_m[0] - t.p_n_m[0] - offset[0]).hypot(e.p_n_m[1] - t.p_n_m[1] - offset[1]);
            (e.t_valid_ns as f64 * 1e-9, error)
        })
        .filter(|(_, v)| v.is_finite())
        .collect()
}

/// The fixes' horizontal error in the window against time, their own mean offset removed.
pub fn gnss_error_series(
    fixes: &[Gps],
    frame: &LocalFrame,
    track: &Track,
    window: [f64; 2],
    offset: [f64; 2],
) -> Vec<(f64, f64)> {
    fixes
        .iter()
        .filter(|g| in_span(g.t_valid_ns, window[0], window[1]))
        .filter_map(|g| {
            let t = track.at(g.t_valid_ns)?;
            let p = frame.to_ned(&Geodetic::from_degrees(g.lat_deg, g.lon_deg, g.height_m));
            let error = (p.x - t.p_n_m[0] - offset[0]).hypot(p.y - t.p_n_m[1] - offset[1]);
            error.is_finite().then_some((g.t_valid_ns as f64 * 1e-9, error))
        })
        .collect()
}

/// The GNSS fixes' own figures against the same track over the window: the floor.
#[derive(Debug, Clone, serde::Serialize)]
pub struct GnssFigures {
    pub fixes: usize,
    pub hor_rms_m: f64,
    pub hor_rms_offset_removed_m: f64,
    pub mean_offset_ne_m: [f64; 2],
    /// The fixes' course against the track's device yaw, where the car moves fast enough.
    pub course_heading_rms_deg: f64,
}

pub fn gnss_figures(fixes: &[Gps], frame: &LocalFrame, track: &Track, window: [f64; 2]) -> GnssFigures {
    let mut errors = Vec::new();
    let mut heading = Vec::new();
    for g in fixes.iter().filter(|g| in_span(g.t_valid_ns, window[0], window[1])) {
        let Some(t) = track.at(g.t_valid_ns) else { continue };
        let p = frame.to_ned(&Geodetic::from_degrees(g.lat_deg, g.lon_deg, g.height_m));
        if p.iter().all(|v| v.is_finite()) {
            errors.push([p.x - t.p_n_m[0], p.y - t.p_n_m[1]]);
        }
        if let Some(v) = crate::filters::ground::gnss_horizontal_velocity(g) {
            heading.push(wrap(v[1].atan2(v[0]) - yaw_of(t.q_nb)).to_degrees());
        }
    }
    let h = Horizontal::new(errors);
    GnssFigures {
        fixes: h.errors.len(),
        hor_rms_m: h.rms(),
        hor_rms_offset_removed_m: h.rms_about(h.mean),
        mean_offset_ne_m: h.mean,
        course_heading_rms_deg: rms(&heading),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn state(t_ms: u64, north: f64, yaw: f64) -> TruthState {
        TruthState {
            t_valid_ns: t_ms * 1_000_000,
            p_n_m: [north, 0.0, 0.0],
            v_n_mps: [10.0, 0.0, 0.0],
            q_nb: to_wxyz(&UnitQuaternion::from_euler_angles(0.0, 0.0, yaw)),
            ..Default::default()
        }
    }

    #[test]
    fn the_track_interpolates_inside_gaps_and_never_beyond() {
        let track = Track::new(vec![state(0, 0.0, 0.0), state(50, 0.5, 0.1), state(400, 4.0, 0.2)]);
        let mid = track.at(20_000_000).expect("inside");
        assert!((mid.p_n_m[0] - 0.2).abs() < 1e-12);
        assert!((yaw_of(mid.q_nb) - 0.04).abs() < 1e-9);
        assert!(track.at(100_000_000).is_none(), "a 350 ms gap is not bridged");
        assert!(track.at(401_000_000).is_none(), "no extrapolation");
        assert_eq!(track.at(50_000_000).map(|s| s.p_n_m[0]), Some(0.5));
        assert!((track.distance_m(0.0, 0.05) - 0.5).abs() < 1e-12);
        // Given a limit of 400 ms, the 350 ms gap is bridged.
        let wide = track.with_max_gap(parse_reference_gap_ms("400").expect("a gap"));
        let bridged = wide.at(225_000_000).expect("bridged");
        assert!((bridged.p_n_m[0] - 2.25).abs() < 1e-12, "{:?}", bridged.p_n_m);
    }

    /// `--reference-gap-ms` takes milliseconds above 0 and up to 10 s, and says why not.
    #[test]
    fn a_reference_gap_is_a_positive_number_of_milliseconds() {
        assert_eq!(parse_reference_gap_ms("600"), Ok(600_000_000));
        assert_eq!(parse_reference_gap_ms("0.5"), Ok(500_000));
        assert_eq!(parse_reference_gap_ms("10000"), Ok(MAX_REFERENCE_GAP_NS));
        for bad in ["0", "-5", "nan", "inf", "10001", "fast"] {
            let why = parse_reference_gap_ms(bad).expect_err(bad);
            assert!(why.contains("ms") || why.contains("milliseconds"), "{bad}: {why}");
        }
    }

    /// A constant offset is removed and the scatter around it kept; heading errors wrap.
    #[test]
    fn offset_removed_rms_keeps_only_the_scatter() {
        let track = Track::new((0..=100).map(|k| state(k * 10, k as f64 * 0.1, 3.1)).collect());
        let pairs: Vec<(Estimate, TruthState)> = track
            .states()
            .iter()
            .enumerate()
            .map(|(k, t)| {
                let wiggle = if k % 2 == 0 { 0.1 } else { -0.1 };
                let e = Estimate {
                    t_valid_ns: t.t_valid_ns,
                    p_n_m: [t.p_n_m[0] + 1.0 + wiggle, 0.0, 0.0],
                    q_nb: to_wxyz(&UnitQuaternion::from_euler_angles(0.0, 0.0, -3.1)),
                    ..Default::default()
                };
                (e, *t)
            })
            .collect();
        let f = ground_figures(&pairs, [0.0, 1.0], None, &track);
        assert!((f.hor_rms_m - (1.0f64 + 0.01).sqrt()).abs() < 0.01, "{f:?}");
        assert!((f.hor_rms_offset_removed_m - 0.1).abs() < 1e-3, "{f:?}");
        assert!((f.heading_rms_deg - (2.0 * std::f64::consts::PI - 6.2).to_degrees()).abs() < 1e-6);
        assert!(f.outage_hor_err_max_m.is_none());
    }
}
