//! The WGS84 ellipsoid: exact conversions between geodetic coordinates, ECEF and a local NED
//! frame, and its normal gravity (eq. 4.22–4.23). One function of each everywhere
//! (docs/design.md, "Models"): the dissertation's spherical approximation (eq. 4.31–4.32) is
//! off by ≈ 3 m per km of northing at 37° latitude, and Table 4.1's 9.8065 m/s² differs from
//! the normal gravity at the scenario origin, which the truth and every filter evaluate, by as
//! much as the accelerometer-bias accuracy claimed.

use crate::config::RunConfig;
use nalgebra::{Matrix3, Vector3};

pub const WGS84_A: f64 = 6_378_137.0;
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
pub const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);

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

/// Geodetic position: latitude and longitude in radians, height above the ellipsoid in m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geodetic {
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub height_m: f64,
}

impl Geodetic {
    pub fn from_degrees(lat_deg: f64, lon_deg: f64, height_m: f64) -> Self {
        Self {
            lat_rad: lat_deg.to_radians(),
            lon_rad: lon_deg.to_radians(),
            height_m,
        }
    }
}

pub fn geodetic_to_ecef(g: &Geodetic) -> Vector3<f64> {
    let (sl, cl) = g.lat_rad.sin_cos();
    let (so, co) = g.lon_rad.sin_cos();
    let n = WGS84_A / (1.0 - WGS84_E2 * sl * sl).sqrt();
    Vector3::new(
        (n + g.height_m) * cl * co,
        (n + g.height_m) * cl * so,
        (n * (1.0 - WGS84_E2) + g.height_m) * sl,
    )
}

/// ECEF → geodetic by fixed-point iteration on latitude; converges to below 1e-12 rad in a
/// handful of steps anywhere away from the Earth's centre.
pub fn ecef_to_geodetic(r: &Vector3<f64>) -> Geodetic {
    let lon = r.y.atan2(r.x);
    let p = (r.x * r.x + r.y * r.y).sqrt();
    let mut lat = r.z.atan2(p * (1.0 - WGS84_E2));
    let mut height = 0.0;
    for _ in 0..8 {
        let sl = lat.sin();
        let n = WGS84_A / (1.0 - WGS84_E2 * sl * sl).sqrt();
        height = if lat.cos().abs() > 1e-9 {
            p / lat.cos() - n
        } else {
            r.z.abs() / sl.abs() - n * (1.0 - WGS84_E2)
        };
        lat = r.z.atan2(p * (1.0 - WGS84_E2 * n / (n + height)));
    }
    Geodetic {
        lat_rad: lat,
        lon_rad: lon,
        height_m: height,
    }
}

/// Rotation from ECEF to the NED frame at a geodetic point.
pub fn ecef_to_ned_rotation(lat_rad: f64, lon_rad: f64) -> Matrix3<f64> {
    let (sl, cl) = lat_rad.sin_cos();
    let (so, co) = lon_rad.sin_cos();
    Matrix3::new(-sl * co, -sl * so, cl, -so, co, 0.0, -cl * co, -cl * so, -sl)
}

/// A local NED frame with its origin at a geodetic point.
#[derive(Debug, Clone, Copy)]
pub struct LocalFrame {
    pub origin: Geodetic,
    origin_ecef: Vector3<f64>,
    r_ne: Matrix3<f64>,
}

impl LocalFrame {
    pub fn new(origin: Geodetic) -> Self {
        Self {
            origin,
            origin_ecef: geodetic_to_ecef(&origin),
            r_ne: ecef_to_ned_rotation(origin.lat_rad, origin.lon_rad),
        }
    }

    pub fn to_ned(&self, g: &Geodetic) -> Vector3<f64> {
        self.r_ne * (geodetic_to_ecef(g) - self.origin_ecef)
    }

    pub fn to_geodetic(&self, p_n: &Vector3<f64>) -> Geodetic {
        ecef_to_geodetic(&(self.origin_ecef + self.r_ne.transpose() * p_n))
    }
}

/// The local frame at the scenario's origin and the normal gravity there.
pub fn run_frame(cfg: &RunConfig) -> (LocalFrame, f64) {
    let o = &cfg.scenario.origin;
    let origin = Geodetic::from_degrees(o.lat_deg, o.lon_deg, o.height_m);
    (LocalFrame::new(origin), normal_gravity(origin.lat_rad, origin.height_m))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_are_exact_to_micrometres() {
        let frame = LocalFrame::new(Geodetic::from_degrees(49.861, 8.681, 160.0));
        for p in [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(120.0, -10.0, -50.0),
            Vector3::new(5000.0, 3000.0, 200.0),
        ] {
            let back = frame.to_ned(&frame.to_geodetic(&p));
            assert!((back - p).norm() < 1e-6, "{p} → {back}");
        }
        // One minute of latitude ≈ 1853 m at 49.9° (meridian radius ≈ 6 370 km).
        let g = Geodetic::from_degrees(49.861 + 1.0 / 60.0, 8.681, 160.0);
        let north = frame.to_ned(&g).x;
        assert!((north - 1853.6).abs() < 1.0, "north {north}");
    }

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
