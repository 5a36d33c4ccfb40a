//! A GNSS receiver's latencies measured from a recording against the vehicle's own speed
//! sensor (the odometer or CAN speed), before the filters run: how long after the position it
//! reports a fix arrives, and how long after its speed. Nothing here reads a reference.
//!
//! Why it is needed: the ground filters estimate both latencies (`filters::ground::GnssLag`),
//! but online they separate them from the position only once the car's speed has changed
//! enough — 12 s into the comma2k19 drive, during which the estimate moves along the track by
//! the latency times the speed (0.54 m RMS with the mean offset removed, against 0.21 m when
//! they start from these values).
//!
//! How: the speed a receiver reports, and the speed its positions imply (their central
//! difference over `POSITION_SPAN`), are each the car's speed some τ earlier. For every τ on
//! a 1 ms grid the odometer's speed at t − τ is fitted to them with a free scale (the
//! odometer's own scale error), and the τ with the least residual is taken. Its σ follows from
//! the residual and how fast the speed changes, σ_τ = rms / √Σ (k ċ)², times √(N/N_eff) for
//! the residuals' correlation (a receiver filters its solution; differences over ±5 fixes
//! share most of their fixes), N/N_eff = 1 + 2 Σ ρ_l summed while ρ_l > 0.

/// Latencies searched, s.
pub const SEARCH_S: [f64; 2] = [0.0, 0.5];
/// Search step, s.
const STEP_S: f64 = 0.001;
/// Half the span of fixes the position-implied speed is differenced over, in fixes: at 10 Hz
/// ±5 fixes, 1 s, which brings the 0.5 m noise of a fix to ≈ 0.7 m/s (two fixes apart: 2 m/s).
pub const POSITION_SPAN: usize = 5;
/// Half the span the odometer's rate is differenced over for the fit's σ, s.
const RATE_HALF_SPAN_S: f64 = 0.05;
/// Fewest speed pairs a latency is measured from.
pub const MIN_PAIRS: usize = 50;

/// One measured latency.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatencyFit {
    /// s.
    pub latency_s: f64,
    /// Its σ, s, the residuals' correlation included.
    pub sigma_s: f64,
    /// N/N_eff: by how much the residuals' correlation thins the evidence.
    pub correlation_factor: f64,
    /// The residual's RMS at the optimum, m/s.
    pub rms_mps: f64,
    /// The receiver's speed over the odometer's (the odometer's scale error, inverted).
    pub scale: f64,
    /// Speed pairs the fit used.
    pub pairs: usize,
}

/// Why a latency could not be measured.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LatencyError {
    #[error("{0} speed pairs overlap the odometer (at least {MIN_PAIRS} needed)")]
    TooFewPairs(usize),
    #[error("the best fit lies at the search's edge ({0:.3} s): no latency in {lo}–{hi} s explains the speeds", lo = SEARCH_S[0], hi = SEARCH_S[1])]
    AtEdge(f64),
    #[error("the speed does not change enough to time it against the odometer")]
    NoDynamics,
    #[error("no wheel-speed (odometer) topic to time it against")]
    NoOdometer,
    #[error("the drive has no GNSS speed")]
    NoGnssSpeed,
}

/// Linear interpolation of samples (t ascending) at `t`; `None` outside them.
fn at(samples: &[(f64, f64)], t: f64) -> Option<f64> {
    let i = samples.partition_point(|s| s.0 <= t);
    if i == 0 || i == samples.len() {
        return None;
    }
    let (a, b) = (samples[i - 1], samples[i]);
    let w = if b.0 > a.0 { (t - a.0) / (b.0 - a.0) } else { 0.0 };
    Some(a.1 + w * (b.1 - a.1))
}

/// The latency of `speeds` (t, m/s, each the car's speed τ before t) against `odometer`
/// (t, m/s, ascending in t). Non-finite samples are left out.
pub fn latency_against(odometer: &[(f64, f64)], speeds: &[(f64, f64)]) -> Result<LatencyFit, LatencyError> {
    let odometer: Vec<(f64, f64)> = odometer
        .iter()
        .copied()
        .filter(|s| s.0.is_finite() && s.1.is_finite())
        .collect();
    let speeds: Vec<(f64, f64)> = speeds
        .iter()
        .copied()
        .filter(|s| s.0.is_finite() && s.1.is_finite())
        .collect();
    // Only the speeds the odometer covers at every latency searched, and the rate's span about
    // it: one set for all τ, and every `odometer_at` below inside the odometer's samples.
    let h = RATE_HALF_SPAN_S;
    let speeds: Vec<(f64, f64)> = speeds
        .into_iter()
        .filter(|s| at(&odometer, s.0 - SEARCH_S[0] + h).is_some() && at(&odometer, s.0 - SEARCH_S[1] - h).is_some())
        .collect();
    let odometer_at = |t: f64| at(&odometer, t).unwrap_or(f64::NAN);
    if speeds.len() < MIN_PAIRS {
        return Err(LatencyError::TooFewPairs(speeds.len()));
    }
    let fit = |tau: f64| -> (f64, f64) {
        let (mut gc, mut cc, mut gg) = (0.0, 0.0, 0.0);
        for &(t, g) in &speeds {
            let c = odometer_at(t - tau);
            gc += g * c;
            cc += c * c;
            gg += g * g;
        }
        let k = if cc > 0.0 { gc / cc } else { 0.0 };
        (((gg - k * gc) / speeds.len() as f64).max(0.0).sqrt(), k)
    };
    let steps = ((SEARCH_S[1] - SEARCH_S[0]) / STEP_S).round() as usize;
    let mut best = (f64::INFINITY, 0.0, 0.0);
    for i in 0..=steps {
        let tau = SEARCH_S[0] + i as f64 * STEP_S;
        let (rms, k) = fit(tau);
        if rms < best.0 {
            best = (rms, tau, k);
        }
    }
    let (rms, tau, scale) = best;
    if tau <= SEARCH_S[0] + STEP_S / 2.0 || tau >= SEARCH_S[1] - STEP_S / 2.0 {
        return Err(LatencyError::AtEdge(tau));
    }
    // σ_τ from the residual and the odometer's rate of change at the optimum.
    let slope_sq: f64 = speeds
        .iter()
        .map(|&(t, _)| (scale * (odometer_at(t - tau + h) - odometer_at(t - tau - h)) / (2.0 * h)).powi(2))
        .sum();
    if slope_sq.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return Err(LatencyError::NoDynamics);
    }
    let residuals: Vec<f64> = speeds.iter().map(|&(t, g)| g - scale * odometer_at(t - tau)).collect();
    let correlation_factor = correlation_factor(&residuals);
    Ok(LatencyFit {
        latency_s: tau,
        sigma_s: rms / slope_sq.sqrt() * correlation_factor.sqrt(),
        correlation_factor,
        rms_mps: rms,
        scale,
        pairs: speeds.len(),
    })
}

/// N/N_eff = 1 + 2 Σ ρ_l of a series (its mean removed), summed over lags while ρ_l > 0.
fn correlation_factor(e: &[f64]) -> f64 {
    let n = e.len();
    let mean = e.iter().sum::<f64>() / n.max(1) as f64;
    let d: Vec<f64> = e.iter().map(|x| x - mean).collect();
    let var: f64 = d.iter().map(|x| x * x).sum();
    if var <= 0.0 {
        return 1.0;
    }
    let mut factor = 1.0;
    for lag in 1..n / 2 {
        let rho = d[..n - lag].iter().zip(&d[lag..]).map(|(a, b)| a * b).sum::<f64>() / var;
        if rho <= 0.0 {
            break;
        }
        factor += 2.0 * rho;
    }
    factor
}

/// The speed fixes' horizontal positions (t, north, east; t ascending) imply: their central
/// difference over ±`POSITION_SPAN` fixes, at the middle of the two times. Spans across a gap
/// in the fixes (longer than three times the usual) are left out.
pub fn speed_of_positions(fixes: &[(f64, f64, f64)]) -> Vec<(f64, f64)> {
    let k = POSITION_SPAN;
    if fixes.len() < 2 * k + 1 {
        return Vec::new();
    }
    let mut periods: Vec<f64> = fixes.windows(2).map(|w| w[1].0 - w[0].0).filter(|d| *d > 0.0).collect();
    periods.sort_by(f64::total_cmp);
    let Some(&period) = periods.get(periods.len() / 2) else {
        return Vec::new();
    };
    (k..fixes.len() - k)
        .filter_map(|i| {
            let (a, b) = (fixes[i - k], fixes[i + k]);
            let span = b.0 - a.0;
            (span > 0.0 && span <= 3.0 * period * (2 * k) as f64)
                .then(|| (0.5 * (a.0 + b.0), (b.1 - a.1).hypot(b.2 - a.2) / span))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A speed profile with an acceleration, sampled by an "odometer" at 90 Hz and a
    /// "receiver" at 10 Hz 0.12 s late with 2 % scale and a little noise: the fit finds 0.12 s.
    #[test]
    fn a_delayed_speed_is_timed_against_the_odometer() {
        let speed = |t: f64| 10.0 + 8.0 * (0.3 * t).sin() + 2.0 * (1.1 * t).cos();
        let odometer: Vec<(f64, f64)> = (0..5400).map(|i| i as f64 / 90.0).map(|t| (t, speed(t))).collect();
        let receiver: Vec<(f64, f64)> = (0..600)
            .map(|i| i as f64 / 10.0)
            .map(|t| (t, 1.02 * speed(t - 0.12) + 0.05 * (37.0 * t).sin()))
            .collect();
        let fit = latency_against(&odometer, &receiver).expect("fit");
        assert!((fit.latency_s - 0.12).abs() < 0.003, "{fit:?}");
        assert!((fit.scale - 1.02).abs() < 0.002, "{fit:?}");
        assert!(fit.sigma_s > 0.0 && fit.sigma_s < 0.01, "{fit:?}");
    }

    /// Positions along a curve with a lag: their differenced speed times the same lag.
    #[test]
    fn positions_give_their_speed_and_its_lag() {
        let speed = |t: f64| 12.0 + 6.0 * (0.25 * t).sin();
        let distance = |t: f64| 12.0 * t - 24.0 * (0.25 * t).cos();
        // A circle of radius 400 m: the chord over 1 s differs from the arc by < 1e-5.
        let pos = |t: f64| {
            let s = distance(t) / 400.0;
            (400.0 * s.sin(), 400.0 * (1.0 - s.cos()))
        };
        let fixes: Vec<(f64, f64, f64)> = (0..600)
            .map(|i| i as f64 / 10.0)
            .map(|t| {
                let (n, e) = pos(t - 0.09);
                (t, n, e)
            })
            .collect();
        let odometer: Vec<(f64, f64)> = (0..6000).map(|i| i as f64 / 100.0).map(|t| (t, speed(t))).collect();
        let speeds = speed_of_positions(&fixes);
        assert_eq!(speeds.len(), 600 - 2 * POSITION_SPAN);
        let fit = latency_against(&odometer, &speeds).expect("fit");
        assert!((fit.latency_s - 0.09).abs() < 0.003, "{fit:?}");
    }

    /// A constant speed cannot be timed, too few pairs are refused, and a lag beyond the
    /// search is reported at its edge rather than taken.
    #[test]
    fn what_cannot_be_timed_is_refused() {
        let odometer: Vec<(f64, f64)> = (0..6000).map(|i| (i as f64 / 100.0, 15.0)).collect();
        let flat: Vec<(f64, f64)> = (10..590).map(|i| (i as f64 / 10.0, 15.0)).collect();
        assert!(latency_against(&odometer, &flat).is_err());
        assert_eq!(
            latency_against(&odometer, &flat[..10]),
            Err(LatencyError::TooFewPairs(10))
        );
        let speed = |t: f64| 10.0 + 5.0 * (0.5 * t).sin();
        let odometer: Vec<(f64, f64)> = (0..6000).map(|i| i as f64 / 100.0).map(|t| (t, speed(t))).collect();
        let late: Vec<(f64, f64)> = (10..590)
            .map(|i| i as f64 / 10.0)
            .map(|t| (t, speed(t - 0.8)))
            .collect();
        assert!(matches!(
            latency_against(&odometer, &late),
            Err(LatencyError::AtEdge(_))
        ));
    }
}
