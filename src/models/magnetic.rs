//! The Earth's magnetic reference field, which the magnetometer emulator measures and the
//! filters predict.

use nalgebra::Vector3;

/// The Earth's field as a unit vector in NED from declination (east of north) and inclination
/// (below the horizon). Near Darmstadt ≈ [0.422, 0.022, 0.906].
pub fn magnetic_field_n(declination_deg: f64, inclination_deg: f64) -> Vector3<f64> {
    let (sd, cd) = declination_deg.to_radians().sin_cos();
    let (si, ci) = inclination_deg.to_radians().sin_cos();
    Vector3::new(ci * cd, ci * sd, si)
}
