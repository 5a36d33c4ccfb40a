//! Attitude conventions (docs/design.md, "Models", "Filters"): Hamilton quaternions, scalar
//! first, `q_nb` rotates body (FRD) vectors into the local NED frame; attitude errors live on
//! the body side, δθ = Log(q̂⁻¹ ⊗ q).

use nalgebra::{Matrix3, Quaternion, RealField, UnitQuaternion, Vector3};

/// `[w, x, y, z]` of a unit quaternion, with w ≥ 0 (the sign convention for ‖δq‖,
/// docs/design.md, "Filters").
pub fn to_wxyz(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let c = q.quaternion().coords; // nalgebra stores [x, y, z, w]
    let s = if c[3] < 0.0 { -1.0 } else { 1.0 };
    [s * c[3], s * c[0], s * c[1], s * c[2]]
}

/// A unit quaternion from `[w, x, y, z]` (normalised on the way in).
pub fn from_wxyz(q: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
}

/// [v]×: the matrix of the cross product v × ·.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// C_nb: the direction-cosine matrix of a (not necessarily unit) quaternion, generic so that
/// dual numbers flow through it. Appendix eq. 3 of the dissertation.
pub fn dcm_nb<T: RealField + Copy>(q: &Quaternion<T>) -> Matrix3<T> {
    let (w, x, y, z) = (q.w, q.i, q.j, q.k);
    let two = T::one() + T::one();
    Matrix3::new(
        w * w + x * x - y * y - z * z,
        two * (x * y - w * z),
        two * (x * z + w * y),
        two * (x * y + w * z),
        w * w - x * x + y * y - z * z,
        two * (y * z - w * x),
        two * (x * z - w * y),
        two * (y * z + w * x),
        w * w - x * x - y * y + z * z,
    )
}

/// q̇ = ½ q ⊗ [0, ω_b] (eq. 4.1c).
pub fn quaternion_rate<T: RealField + Copy>(q: &Quaternion<T>, omega_b: &Vector3<T>) -> Quaternion<T> {
    let half = T::one() / (T::one() + T::one());
    (q * Quaternion::from_imag(*omega_b)) * half
}

/// Exp map of a rotation vector to a unit quaternion, without nalgebra's small-angle branch:
/// differentiating through `from_scaled_axis` at 0 gives zero. The
/// series below is exact to f64 precision for ‖θ‖ < 1e-4 and smooth through 0.
pub fn exp_map<T: RealField + Copy>(theta: &Vector3<T>) -> Quaternion<T> {
    let half = T::one() / (T::one() + T::one());
    let angle_sq = theta.norm_squared();
    let (w, s) = if angle_sq < T::from_f64(1e-8).unwrap_or_else(T::zero) {
        // cos(a/2) and sin(a/2)/a by their Taylor series in a².
        let w = T::one() - angle_sq / T::from_f64(8.0).unwrap_or_else(T::one);
        let s = half - angle_sq / T::from_f64(48.0).unwrap_or_else(T::one);
        (w, s)
    } else {
        let angle = angle_sq.sqrt();
        ((angle * half).cos(), (angle * half).sin() / angle)
    };
    Quaternion::from_parts(w, theta * s)
}

/// Log map of a unit quaternion to a rotation vector (shortest rotation, w taken ≥ 0).
pub fn log_map(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = q.quaternion();
    let (w, v) = if q.w < 0.0 { (-q.w, -q.imag()) } else { (q.w, q.imag()) };
    let s = v.norm();
    if s < 1e-12 {
        return v * 2.0;
    }
    v * (2.0 * s.atan2(w) / s)
}
