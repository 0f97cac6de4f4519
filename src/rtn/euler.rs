//! The RTN's pose parameterisation (paper section 4.1): translation t and Euler angles
//! Θ = [α, β, γ] with R(α, β, γ) = Rx(α)·Ry(β)·Rz(γ), a 6-vector `[t, Θ]` per pair.
//! The pose is `cam1_from_cam0` of the two input frames: `p1 = R p0 + t`.

use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::camera::Se3;

/// R = Rx(α)·Ry(β)·Rz(γ) (angles in radians).
pub fn rotation_from_euler(alpha: f64, beta: f64, gamma: f64) -> Rotation3<f64> {
    let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), alpha);
    let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), beta);
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), gamma);
    rx * ry * rz
}

/// The angles [α, β, γ] (β in [−π/2, π/2]) with `rotation_from_euler(α, β, γ) == r`.
pub fn euler_from_rotation(r: &Rotation3<f64>) -> [f64; 3] {
    let m: &Matrix3<f64> = r.matrix();
    // Rx·Ry·Rz has m02 = sin β, m12 = −sin α cos β, m22 = cos α cos β,
    // m01 = −cos β sin γ, m00 = cos β cos γ.
    let beta = m[(0, 2)].clamp(-1.0, 1.0).asin();
    let alpha = (-m[(1, 2)]).atan2(m[(2, 2)]);
    let gamma = (-m[(0, 1)]).atan2(m[(0, 0)]);
    [alpha, beta, gamma]
}

/// `[tx, ty, tz, α, β, γ]` of a pose.
pub fn vector_from_pose(pose: &Se3) -> [f64; 6] {
    let t = pose.translation.vector;
    let [a, b, g] = euler_from_rotation(&pose.rotation.to_rotation_matrix());
    [t.x, t.y, t.z, a, b, g]
}

/// The pose of a `[tx, ty, tz, α, β, γ]` vector.
pub fn pose_from_vector(v: &[f64; 6]) -> Se3 {
    let r = rotation_from_euler(v[3], v[4], v[5]);
    Se3::from_parts(
        Translation3::new(v[0], v[1], v[2]),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_is_rx_ry_rz_as_nalgebra_composes_it() {
        // Proves the convention R = Rx(α)·Ry(β)·Rz(γ): against nalgebra's own axis-angle
        // rotations composed in that order, and not the reverse order.
        let (a, b, g) = (0.3, -0.2, 0.5);
        let r = rotation_from_euler(a, b, g);
        let expected = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), a)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), b)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), g);
        let diff = (r.matrix() - expected.to_rotation_matrix().matrix())
            .abs()
            .max();
        assert!(diff < 1e-12, "{diff}");
        // nalgebra's from_euler_angles(roll, pitch, yaw) is Rz·Ry·Rx: a different matrix.
        let zyx = Rotation3::from_euler_angles(a, b, g);
        assert!((r.matrix() - zyx.matrix()).abs().max() > 1e-2);
    }

    #[test]
    fn euler_round_trips_and_pose_vector_round_trips() {
        // Proves the decomposition inverts the composition over a spread of angles,
        // and that pose ↔ vector is lossless.
        for &(a, b, g) in &[
            (0.0, 0.0, 0.0),
            (0.1, -0.4, 1.2),
            (-2.0, 1.0, -3.0),
            (0.01, 0.02, -0.03),
        ] {
            let back = euler_from_rotation(&rotation_from_euler(a, b, g));
            assert!(
                (back[0] - a).abs() < 1e-10
                    && (back[1] - b).abs() < 1e-10
                    && (back[2] - g).abs() < 1e-10,
                "{back:?}"
            );
        }
        let v = [0.1, -0.2, 0.05, 0.02, -0.01, 0.03];
        let back = vector_from_pose(&pose_from_vector(&v));
        for i in 0..6 {
            assert!((back[i] - v[i]).abs() < 1e-12);
        }
    }
}
