//! Rigid transforms as homogeneous `Matrix4<f64>`. Names say which frame maps to which:
//! `target_from_source * p_source = p_target`.

use nalgebra::{Matrix3, Matrix4, Rotation3, Unit, Vector3};
use posepipe_cloud::PointCloud;

/// A rigid transform, homogeneous 4x4 (nalgebra stores it column-major; index it as `t[(row, col)]`).
pub type Transform = Matrix4<f64>;

/// Applies `t` to a point.
#[inline]
pub fn apply(t: &Transform, p: &[f32; 3]) -> [f32; 3] {
    let v = apply_f64(t, &[p[0] as f64, p[1] as f64, p[2] as f64]);
    [v[0] as f32, v[1] as f32, v[2] as f32]
}

/// Applies `t` to a point in double precision.
#[inline]
pub fn apply_f64(t: &Transform, p: &[f64; 3]) -> [f64; 3] {
    let mut o = [0.0; 3];
    for (r, out) in o.iter_mut().enumerate() {
        *out = t[(r, 0)] * p[0] + t[(r, 1)] * p[1] + t[(r, 2)] * p[2] + t[(r, 3)];
    }
    o
}

/// Rotates a direction (normal) by `t`'s rotation part.
#[inline]
pub fn rotate(t: &Transform, n: &[f32; 3]) -> [f32; 3] {
    let mut o = [0.0f32; 3];
    for (r, out) in o.iter_mut().enumerate() {
        *out = (t[(r, 0)] * n[0] as f64 + t[(r, 1)] * n[1] as f64 + t[(r, 2)] * n[2] as f64) as f32;
    }
    o
}

/// The cloud with points and normals moved by `t` (other channels copied).
pub fn transform_cloud(cloud: &PointCloud, t: &Transform) -> PointCloud {
    let mut out = cloud.clone();
    out.points.iter_mut().for_each(|p| *p = apply(t, p));
    if let Some(n) = &mut out.normals {
        n.iter_mut().for_each(|v| *v = rotate(t, v));
    }
    out
}

/// The inverse of a rigid transform (transposed rotation; no general matrix inverse).
pub fn rigid_inverse(t: &Transform) -> Transform {
    let r = t.fixed_view::<3, 3>(0, 0).transpose();
    let p = -(r * t.fixed_view::<3, 1>(0, 3));
    from_parts(&r, [p[0], p[1], p[2]])
}

/// Builds a transform from a rotation (axis, angle in radians) and a translation in metres.
pub fn from_axis_angle(axis: [f64; 3], angle_rad: f64, translation_m: [f64; 3]) -> Transform {
    let r = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::from(axis)), angle_rad);
    from_parts(r.matrix(), translation_m)
}

/// Builds a transform from a 3x3 rotation and a translation.
pub fn from_parts(r: &Matrix3<f64>, t: [f64; 3]) -> Transform {
    let mut m = Transform::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
    m[(0, 3)] = t[0];
    m[(1, 3)] = t[1];
    m[(2, 3)] = t[2];
    m
}

/// The rigid transform minimizing Σ |R s + t - q|² (Kabsch / Umeyama without scale), from the
/// moments of the pairs: their count, Σ s, Σ q and Σ q sᵀ (`cross[k][l] = Σ q_k s_l`).
/// `None` for fewer than 3 pairs or a failed decomposition.
pub fn rigid_from_moments(
    count: usize,
    sum_src: [f64; 3],
    sum_tgt: [f64; 3],
    cross: &[[f64; 3]; 3],
) -> Option<Transform> {
    if count < 3 {
        return None;
    }
    let n = count as f64;
    let ms = Vector3::from(sum_src) / n;
    let mt = Vector3::from(sum_tgt) / n;
    let h = Matrix3::from_fn(|k, l| cross[k][l] / n) - mt * ms.transpose();
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    // Reflection guard: flip the direction of the smallest singular value (nalgebra does not
    // sort them).
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        let k = svd.singular_values.imin();
        d[(k, k)] = -1.0;
    }
    let r = u * d * v_t;
    let t = mt - r * ms;
    Some(from_parts(&r, [t[0], t[1], t[2]]))
}

/// Kabsch on explicit pairs (source, target).
pub fn rigid_from_pairs(pairs: impl Iterator<Item = ([f64; 3], [f64; 3])>) -> Option<Transform> {
    let (mut n, mut ss, mut st, mut c) = (0usize, [0.0; 3], [0.0; 3], [[0.0; 3]; 3]);
    for (s, q) in pairs {
        n += 1;
        for k in 0..3 {
            ss[k] += s[k];
            st[k] += q[k];
            for l in 0..3 {
                c[k][l] += q[k] * s[l];
            }
        }
    }
    rigid_from_moments(n, ss, st, &c)
}

/// Rotation angle of `t` in degrees.
pub fn rotation_deg(t: &Transform) -> f64 {
    let r = t.fixed_view::<3, 3>(0, 0);
    let c = ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    c.acos().to_degrees()
}

/// Length of `t`'s translation in metres.
pub fn translation_m(t: &Transform) -> f64 {
    (t[(0, 3)].powi(2) + t[(1, 3)].powi(2) + t[(2, 3)].powi(2)).sqrt()
}

/// Rotation (degrees) and translation (metres) between two transforms: `a⁻¹ b`.
pub fn pose_error(a: &Transform, b: &Transform) -> (f64, f64) {
    let d = a.try_inverse().unwrap_or_else(Transform::identity) * b;
    (rotation_deg(&d), translation_m(&d))
}

/// Row-major 16 numbers.
pub fn to_row_major(t: &Transform) -> [f64; 16] {
    let mut o = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            o[r * 4 + c] = t[(r, c)];
        }
    }
    o
}

/// From row-major 16 numbers.
pub fn from_row_major(v: &[f64; 16]) -> Transform {
    Transform::from_row_slice(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_angle_roundtrip_and_errors() {
        let t = from_axis_angle([0.0, 0.0, 1.0], 0.3, [0.1, 0.0, -0.2]);
        assert!((rotation_deg(&t) - 0.3f64.to_degrees()).abs() < 1e-9);
        assert!((translation_m(&t) - (0.05f64).sqrt()).abs() < 1e-12);
        let p = apply_f64(&t, &[1.0, 0.0, 0.0]);
        assert!((p[0] - (0.3f64.cos() + 0.1)).abs() < 1e-12);
        let (r, d) = pose_error(&t, &t);
        assert!(r < 1e-6 && d < 1e-12);
        assert_eq!(from_row_major(&to_row_major(&t)), t);
    }
}
