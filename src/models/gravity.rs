//! WGS84 normal gravity (eq. 4.22–4.23). The one gravity function of the project: the truth
//! and every filter evaluate it at the scenario origin (docs/design.md, "Models": never mix it
//! with Table 4.1's 9.8065 m/s² — the difference is as large as the accelerometer-bias accuracy
//! claimed).

use super::geodesy::{WGS84_A, WGS84_E2};

/// Somigliana normal gravity at the ellipsoid's equator, m/s².
const GAMMA_EQUATOR: f64 = 9.780_325_335_9;
/// Somigliana constant k = (b γ_p − a γ_e)/(a γ_e).
const SOMIGLIANA_K: f64 = 0.001_931_852_652_41;

/// Normal gravity magnitude at geodetic latitude `lat_rad` and ellipsoidal height `h_m`, m/s².
/// Eq. 4.22 gives the value on the ellipsoid; eq. 4.23 reduces it with height over the local
/// radius as g(B, h) = g(B) / (1 + h/R)², R = a/√(1 − e² sin²B).
pub fn normal_gravity(lat_rad: f64, h_m: f64) -> f64 {
    let s2 = lat_rad.sin().powi(2);
    let g0 = GAMMA_EQUATOR * (1.0 + SOMIGLIANA_K * s2) / (1.0 - WGS84_E2 * s2).sqrt();
    let radius = WGS84_A / (1.0 - WGS84_E2 * s2).sqrt();
    g0 / (1.0 + h_m / radius).powi(2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gravity_has_textbook_values() {
        // WGS84 normal gravity: 9.7803 at the equator, 9.8322 at the pole.
        assert!((normal_gravity(0.0, 0.0) - 9.780_325).abs() < 1e-5);
        assert!((normal_gravity(90f64.to_radians(), 0.0) - 9.832_185).abs() < 1e-5);
        // Free-air gradient ≈ −3.086e-6 s⁻² per metre.
        let grad = (normal_gravity(0.87, 100.0) - normal_gravity(0.87, 0.0)) / 100.0;
        assert!((grad + 3.086e-6).abs() < 0.02e-6, "gradient {grad}");
        // At Darmstadt, Lichtwiese (docs/design.md, "Models"): ≈ 9.810 m/s², well off Table
        // 4.1's 9.8065.
        let g = normal_gravity(49.861f64.to_radians(), 160.0);
        assert!((g - 9.8099).abs() < 2e-4, "g = {g}");
    }
}
