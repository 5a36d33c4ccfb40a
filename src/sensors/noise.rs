//! Random streams and the stochastic error models of eq. 4.40–4.43.

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// Identity of a random stream within a run. The numbers are part of reproducibility: never
/// renumber one, only add.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum StreamId {
    Accelerometer = 1,
    Gyroscope = 2,
    Barometer = 3,
    Magnetometer = 4,
    Gps = 5,
    MotorSpeed = 6,
    Odometer = 7,
    Actuator = 8,
    /// Per-run draws of the truth's vehicle parameters (the *varied* cases).
    VehicleParameters = 9,
    /// The IMU emulator's timing jitter (`ImuConfig::jitter`).
    ImuTiming = 10,
}

/// The random stream `id` of the run with `seed`: ChaCha8 keyed by the seed, one stream per id.
pub fn stream(seed: u64, id: StreamId) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(id as u64);
    rng
}

/// A standard normal draw.
pub fn normal(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// Three independent normal draws of standard deviation `sigma`.
pub fn normal3(rng: &mut ChaCha8Rng, sigma: f64) -> Vector3<f64> {
    Vector3::new(normal(rng) * sigma, normal(rng) * sigma, normal(rng) * sigma)
}

/// First-order Gauss-Markov process μ̇ = −μ/τ + w, w white of density σ_w, discretised
/// exactly so that its statistics do not depend on the sample rate (docs/design.md, "Sensors"):
/// μ_{k+1} = e^{−Δt/τ} μ_k + σ_w √(τ/2 · (1 − e^{−2Δt/τ})) n_k.
#[derive(Debug, Clone)]
pub struct GaussMarkov3 {
    pub value: Vector3<f64>,
    phi: f64,
    step_sigma: f64,
}

impl GaussMarkov3 {
    pub fn new(tau_s: f64, density: f64, dt_s: f64) -> Self {
        let phi = (-dt_s / tau_s).exp();
        let step_sigma = density * (tau_s / 2.0 * (1.0 - (-2.0 * dt_s / tau_s).exp())).sqrt();
        Self {
            value: Vector3::zeros(),
            phi,
            step_sigma,
        }
    }

    /// Stationary standard deviation σ_w √(τ/2).
    pub fn stationary_sigma(tau_s: f64, density: f64) -> f64 {
        density * (tau_s / 2.0).sqrt()
    }

    pub fn step(&mut self, rng: &mut ChaCha8Rng) -> Vector3<f64> {
        self.value = self.value * self.phi + normal3(rng, self.step_sigma);
        self.value
    }
}
