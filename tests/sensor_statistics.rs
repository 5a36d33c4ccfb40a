//! Statistical checks of the sensor emulators against their configured models (docs/design.md,
//! "Sensors").

use fsvd::config::SensorsConfig;
use fsvd::messages::TruthState;
use fsvd::models::atmosphere::isa_pressure;
use fsvd::models::geodesy::{Geodetic, LocalFrame};
use fsvd::models::magnetic::magnetic_field_n;
use fsvd::sensors::noise::{stream, GaussMarkov3, StreamId};
use fsvd::sensors::*;

/// A moving, rotating truth sample at time index k (100 Hz).
fn truth(k: u64) -> TruthState {
    let t = k as f64 * 0.01;
    let yaw: f64 = 0.3 * t.sin();
    TruthState {
        t_valid_ns: k * 10_000_000,
        p_n_m: [t, 2.0 * t.cos(), -10.0 - t.sin()],
        v_n_mps: [1.0, -2.0 * t.sin(), -t.cos()],
        v_b_mps: [1.2, 0.1, 0.0],
        q_nb: [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()],
        omega_b_radps: [0.1, -0.2, 0.3 * t.cos()],
        motor_omega_radps: [480.0, 490.0, 485.0, 495.0],
        specific_force_b_mps2: [0.5, -0.2, -9.81],
        ..Default::default()
    }
}

/// The IMU's one sample at the truth sample `t`, due there at 100 Hz.
fn sample(imu: &mut ImuEmulator, t: &TruthState) -> (fsvd::messages::Imu, fsvd::messages::TruthImuError) {
    let due = imu
        .sample_due(t)
        .expect("a 100 Hz IMU samples at every 10 ms truth sample");
    imu.passed(t);
    due
}

fn std_dev(xs: &[f64]) -> f64 {
    let mean = xs.iter().sum::<f64>() / xs.len() as f64;
    (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (xs.len() - 1) as f64).sqrt()
}

fn close(measured: f64, expected: f64, tolerance: f64, what: &str) {
    assert!(
        (measured / expected - 1.0).abs() < tolerance,
        "{what}: σ {measured} against {expected}"
    );
}

const N: u64 = 40_000;

#[test]
fn imu_white_noise_has_its_configured_sigma() {
    let cfg = SensorsConfig::default().imu;
    let mut imu = ImuEmulator::new(&cfg, 7);
    let (mut accel, mut gyro) = (Vec::new(), Vec::new());
    for k in 0..N {
        let t = truth(k);
        let (m, e) = sample(&mut imu, &t);
        for i in 0..3 {
            accel.push(m.accel_b_mps2[i] - t.specific_force_b_mps2[i] - e.accel_bias_b_mps2[i]);
            gyro.push(m.gyro_b_radps[i] - t.omega_b_radps[i] - e.gyro_bias_b_radps[i]);
        }
    }
    close(std_dev(&accel), cfg.accel.noise, 0.02, "accelerometer noise");
    close(std_dev(&gyro), cfg.gyro.noise, 0.02, "gyroscope noise");
}

#[test]
fn imu_initial_biases_spread_with_their_sigma_over_runs() {
    let cfg = SensorsConfig::default().imu;
    let (mut accel, mut gyro) = (Vec::new(), Vec::new());
    for seed in 0..1500 {
        let (_, e) = sample(&mut ImuEmulator::new(&cfg, seed), &truth(0));
        accel.extend_from_slice(&e.accel_bias_b_mps2);
        gyro.extend_from_slice(&e.gyro_bias_b_radps);
    }
    close(
        std_dev(&accel),
        cfg.accel.initial_bias_sigma,
        0.05,
        "accelerometer initial bias",
    );
    close(
        std_dev(&gyro),
        cfg.gyro.initial_bias_sigma,
        0.05,
        "gyroscope initial bias",
    );
}

#[test]
fn gauss_markov_drift_has_its_stationary_sigma_and_correlation_time() {
    // The exact discretisation makes the statistics independent of the step: check them at
    // dt = 1 s over 2000 correlation times, and the per-step law at the IMU's 10 ms.
    let (tau, density) = (100.0, 1e-3);
    let expected = GaussMarkov3::stationary_sigma(tau, density);
    assert!(
        (expected - 7.07e-3).abs() < 1e-4,
        "stationary σ {expected} (expected ≈ 7.1 mm/s²)"
    );
    let mut rng = stream(3, StreamId::Accelerometer);
    let mut gm = GaussMarkov3::new(tau, density, 1.0);
    for _ in 0..1000 {
        gm.step(&mut rng);
    }
    let xs: Vec<f64> = (0..200_000).map(|_| gm.step(&mut rng).x).collect();
    close(std_dev(&xs), expected, 0.05, "drift stationary");
    let lag = tau as usize;
    let mean = xs.iter().sum::<f64>() / xs.len() as f64;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
    let cov = xs
        .windows(lag + 1)
        .map(|w| (w[0] - mean) * (w[lag] - mean))
        .sum::<f64>()
        / (xs.len() - lag) as f64;
    let rho = cov / var;
    assert!(
        (rho - (-1.0f64).exp()).abs() < 0.06,
        "autocorrelation at τ = {rho}, expected e⁻¹"
    );
    // At 10 ms, 10 000 steps of a process started at its stationary law keep that law.
    let mut fine = GaussMarkov3::new(tau, density, 0.01);
    let mut values = Vec::new();
    for run in 0..400u64 {
        let mut rng = stream(run, StreamId::Gyroscope);
        fine.value = fsvd::sensors::noise::normal3(&mut rng, expected);
        for _ in 0..10_000 {
            fine.step(&mut rng);
        }
        values.extend_from_slice(fine.value.as_slice());
    }
    close(std_dev(&values), expected, 0.06, "drift after 100 s at 100 Hz");
}

#[test]
fn barometer_noise_and_weather_offset() {
    let cfg = SensorsConfig::default().baro;
    let mut baro = BaroEmulator::new(&cfg, 160.0, 11);
    let mut noise = Vec::new();
    for k in 0..N {
        let t = truth(k);
        let (m, e) = baro.sample(&t);
        noise.push(m.pressure_pa - isa_pressure(160.0 - t.p_n_m[2]) - e.offset_pa);
    }
    close(std_dev(&noise), cfg.noise_pa, 0.02, "barometer noise");
    let offsets: Vec<f64> = (0..2000)
        .map(|seed| BaroEmulator::new(&cfg, 160.0, seed).sample(&truth(0)).1.offset_pa)
        .collect();
    close(std_dev(&offsets), cfg.offset_sigma_pa, 0.05, "weather offset");
}

#[test]
fn gps_position_and_velocity_noise() {
    let cfg = SensorsConfig::default().gps;
    let frame = LocalFrame::new(Geodetic::from_degrees(49.861, 8.681, 160.0));
    let mut gps = GpsEmulator::new(&cfg, frame, 5);
    let (mut horizontal, mut vertical, mut velocity) = (Vec::new(), Vec::new(), Vec::new());
    for k in 0..N {
        let t = truth(k);
        let m = gps.sample(&t).expect("no outage configured");
        let p = frame.to_ned(&Geodetic::from_degrees(m.lat_deg, m.lon_deg, m.height_m));
        horizontal.push(p.x - t.p_n_m[0]);
        horizontal.push(p.y - t.p_n_m[1]);
        vertical.push(p.z - t.p_n_m[2]);
        for i in 0..3 {
            velocity.push(m.vel_n_mps[i] - t.v_n_mps[i]);
        }
        assert_eq!(m.std_horizontal_m, cfg.horizontal_sigma_m);
    }
    close(std_dev(&horizontal), cfg.horizontal_sigma_m, 0.02, "GPS horizontal");
    close(std_dev(&vertical), cfg.vertical_sigma_m, 0.03, "GPS vertical");
    close(std_dev(&velocity), cfg.velocity_sigma_mps, 0.02, "GPS velocity");
}

#[test]
fn magnetometer_measures_the_normalised_field_in_the_body_frame() {
    let field = magnetic_field_n(3.0, 65.0);
    assert!(
        (field - nalgebra::Vector3::new(0.422, 0.022, 0.906)).norm() < 1e-3,
        "{field}"
    );
    let mut cfg = SensorsConfig::default().mag;
    let mut mag = MagEmulator::new(&cfg, 9);
    let mut noise = Vec::new();
    for k in 0..N {
        let t = truth(k);
        let yaw = 2.0 * t.q_nb[3].atan2(t.q_nb[0]);
        // Rotating the field into a body yawed by ψ: x' = cos ψ x + sin ψ y, y' = −sin ψ x + cos ψ y.
        let expected = [
            yaw.cos() * field.x + yaw.sin() * field.y,
            -yaw.sin() * field.x + yaw.cos() * field.y,
            field.z,
        ];
        let m = mag.sample(&t);
        noise.extend(m.field_b.iter().zip(expected).map(|(measured, e)| measured - e));
    }
    close(std_dev(&noise), cfg.noise, 0.02, "magnetometer noise");
    cfg.noise = 0.0;
    let quiet = MagEmulator::new(&cfg, 9).sample(&truth(0));
    assert!((quiet.field_b[0] - field.x).abs() < 1e-12);
}

/// Fixes inside a configured outage are withheld; the others keep their noise draws.
#[test]
fn gps_outages_withhold_exactly_their_fixes() {
    let mut cfg = SensorsConfig::default().gps;
    let frame = LocalFrame::new(Geodetic::from_degrees(49.861, 8.681, 160.0));
    let mut plain = GpsEmulator::new(&cfg, frame, 5);
    cfg.outages_s = vec![[1.0, 2.0]];
    let mut cut = GpsEmulator::new(&cfg, frame, 5);
    for k in 0..400 {
        let t = truth(k);
        let (a, b) = (plain.sample(&t), cut.sample(&t));
        let inside = (100..=200).contains(&k);
        assert_eq!(b.is_none(), inside, "tick {k}");
        if !inside {
            assert_eq!(a.map(|g| g.lat_deg), b.map(|g| g.lat_deg));
        }
    }
}

#[test]
fn motor_speed_and_odometer_noise() {
    let cfg = SensorsConfig::default();
    let mut speed = MotorSpeedEmulator::new(&cfg.motor_speed, 2);
    let mut odo_cfg = cfg.odometer.clone();
    odo_cfg.scale = 0.99;
    // Mounted as the device is in the comma2k19 car: the odometer measures along the car.
    let c_cb = fsvd::filters::ground::car_from_device(-0.066, 0.016).0;
    let mut odo = OdometerEmulator::new(&odo_cfg, c_cb, 2);
    let (mut ms, mut od) = (Vec::new(), Vec::new());
    for k in 0..N {
        let t = truth(k);
        let m = speed.sample(&t);
        for i in 0..4 {
            ms.push(m.omega_radps[i] - t.motor_omega_radps[i]);
        }
        let v_c = c_cb * nalgebra::Vector3::from(t.v_b_mps);
        od.push(odo.sample(&t).speed_mps - 0.99 * v_c.x);
    }
    close(std_dev(&ms), cfg.motor_speed.noise_radps, 0.02, "motor speed");
    close(std_dev(&od), cfg.odometer.noise_mps, 0.02, "odometer");
    let mean = od.iter().sum::<f64>() / od.len() as f64;
    assert!(mean.abs() < 0.002, "odometer scale not applied: mean residual {mean}");
}

#[test]
fn every_sensor_has_its_own_stream() {
    // Changing the gyroscope's configuration must not change a single accelerometer sample.
    let a = SensorsConfig::default().imu;
    let mut b = a.clone();
    b.gyro.noise *= 3.0;
    b.gyro.initial_bias_sigma = 0.0;
    let (mut ea, mut eb) = (ImuEmulator::new(&a, 1), ImuEmulator::new(&b, 1));
    for k in 0..1000 {
        let (ma, _) = sample(&mut ea, &truth(k));
        let (mb, _) = sample(&mut eb, &truth(k));
        assert_eq!(ma.accel_b_mps2.map(f64::to_bits), mb.accel_b_mps2.map(f64::to_bits));
        assert_ne!(ma.gyro_b_radps, mb.gyro_b_radps);
    }
    // And different seeds give different noise.
    let (m1, _) = sample(&mut ImuEmulator::new(&a, 1), &truth(0));
    let (m2, _) = sample(&mut ImuEmulator::new(&a, 2), &truth(0));
    assert_ne!(m1.accel_b_mps2, m2.accel_b_mps2);
}

#[test]
fn sensors_sample_on_their_rate_grid() {
    let cfg = SensorsConfig::default();
    assert_eq!(period_ns(cfg.imu.rate_hz), 10_000_000);
    assert_eq!(period_ns(cfg.mag.rate_hz), 50_000_000);
    assert_eq!(period_ns(cfg.gps.rate_hz), 250_000_000);
    assert!(is_due(None, 250_000_000, 50_000_000) && !is_due(None, 260_000_000, 50_000_000));
    // On the truth's 2 ms steps: a period of whole steps samples on its multiples, a 3 Hz
    // receiver at the step that follows each of its nominal times.
    assert!(is_due(Some(248_000_000), 250_000_000, 50_000_000));
    assert!(!is_due(Some(250_000_000), 252_000_000, 50_000_000));
    let p = period_ns(3.0);
    let due: Vec<u64> = (1..=500u64)
        .map(|k| k * 2_000_000)
        .filter(|&t| is_due(Some(t - 2_000_000), t, p))
        .collect();
    assert_eq!(due, [334_000_000, 668_000_000, 1_000_000_000]);
}

/// A truth sample every 2 ms (the truth's step), noise-free motion linear in time.
fn truth_2ms(k: u64) -> TruthState {
    let t = k as f64 * 0.002;
    TruthState {
        t_valid_ns: k * 2_000_000,
        omega_b_radps: [0.1 * t, -0.2, 0.3 + t],
        specific_force_b_mps2: [0.5 * t, -0.2, -9.81 - t],
        ..Default::default()
    }
}

/// The IMU at 200 Hz, off the truth's 2 ms step, and jittered by ±20 %: every sample at its
/// own time, read from the truth interpolated there (exact for motion linear in time).
#[test]
fn the_imu_samples_at_its_own_rate_and_jitter_between_truth_steps() {
    let mut cfg = SensorsConfig::default().imu;
    cfg.rate_hz = 200.0;
    cfg.accel.noise = 0.0;
    cfg.gyro.noise = 0.0;
    cfg.accel.initial_bias_sigma = 0.0;
    cfg.gyro.initial_bias_sigma = 0.0;
    cfg.accel.drift_density = 0.0;
    cfg.gyro.drift_density = 0.0;
    for jitter in [0.0, 0.2] {
        cfg.jitter = jitter;
        let mut imu = ImuEmulator::new(&cfg, 3);
        let mut times = Vec::new();
        for k in 0..=5000 {
            let t = truth_2ms(k);
            while let Some((m, _)) = imu.sample_due(&t) {
                let s = m.t_valid_ns as f64 * 1e-9;
                assert!((m.gyro_b_radps[2] - (0.3 + s)).abs() < 1e-12, "rate at {s} s");
                assert!((m.accel_b_mps2[0] - 0.5 * s).abs() < 1e-12, "force at {s} s");
                assert!(m.t_valid_ns <= t.t_valid_ns);
                times.push(m.t_valid_ns);
            }
            imu.passed(&t);
        }
        // 10 s at 200 Hz; jittered, the last may fall after the last truth sample.
        let expected = if jitter == 0.0 { 2001..=2001 } else { 2000..=2001 };
        assert!(
            expected.contains(&times.len()),
            "{} samples, jitter {jitter}",
            times.len()
        );
        let intervals: Vec<u64> = times.windows(2).map(|w| w[1] - w[0]).collect();
        let (lo, hi) = (intervals.iter().min().copied(), intervals.iter().max().copied());
        if jitter == 0.0 {
            assert!(intervals.iter().all(|&d| d == 5_000_000), "{lo:?} … {hi:?}");
        } else {
            // Two draws of ±20 % of 5 ms: intervals of 3–7 ms, and they do vary.
            assert!(lo >= Some(3_000_000) && hi <= Some(7_000_000), "{lo:?} … {hi:?}");
            assert!(hi.zip(lo).is_some_and(|(h, l)| h - l > 2_000_000), "{lo:?} … {hi:?}");
        }
    }
}

/// A lagging receiver (the ground drive's: 0.1 s on position, 0.16 s on velocity) publishes
/// at t the truth of t − τ, interpolated between the ticks it observed; with no lag the fix
/// is the truth's own, as before.
#[test]
fn a_lagging_receiver_reports_the_truth_of_its_latency_ago() {
    let mut cfg = SensorsConfig::default().gps;
    cfg.horizontal_sigma_m = 0.0;
    cfg.vertical_sigma_m = 0.0;
    cfg.velocity_sigma_mps = 0.0;
    cfg.emulated_latency_s = 0.1;
    cfg.emulated_velocity_latency_s = 0.165;
    let frame = LocalFrame::new(Geodetic::from_degrees(49.861, 8.681, 160.0));
    let mut gps = GpsEmulator::new(&cfg, frame, 5);
    for k in 0..300 {
        let now = truth(k);
        gps.observe(&now);
        let fix = gps.sample(&now).expect("no outage configured");
        assert_eq!(fix.t_valid_ns, now.t_valid_ns, "stamped when published");
        if k < 20 {
            continue;
        }
        let p = frame.to_ned(&Geodetic::from_degrees(fix.lat_deg, fix.lon_deg, fix.height_m));
        let then = truth(k - 10);
        for i in 0..3 {
            assert!((p[i] - then.p_n_m[i]).abs() < 1e-6, "tick {k} axis {i}");
        }
        // 16.5 ticks back: halfway between two observed ticks.
        let (a, b) = (truth(k - 16), truth(k - 17));
        for i in 0..3 {
            let halfway = 0.5 * (a.v_n_mps[i] + b.v_n_mps[i]);
            assert!((fix.vel_n_mps[i] - halfway).abs() < 1e-9, "tick {k} axis {i}");
        }
    }
}
