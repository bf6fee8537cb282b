//! A rigid transform kept as a rotation matrix and a translation: the representation the
//! recursions multiply most cheaply, and the one the data contract stores (row-major 3x3 + xyz,
//! docs/design.md §4).

use nalgebra::{Matrix3, Rotation3, Vector3};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub rot: Matrix3<f64>,
    pub pos: Vector3<f64>,
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        rot: Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        pos: Vector3::new(0.0, 0.0, 0.0),
    };

    /// URDF `<origin xyz rpy>`: R = Rz(yaw) Ry(pitch) Rx(roll), fixed-axis roll-pitch-yaw.
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Pose {
        Pose {
            rot: *Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]).matrix(),
            pos: Vector3::from(xyz),
        }
    }

    /// `self * other`: express `other` (given in this frame) in this frame's parent.
    #[inline]
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose {
            rot: self.rot * other.rot,
            pos: self.pos + self.rot * other.pos,
        }
    }

    /// Reads a row-major 4x4 homogeneous matrix (16 numbers).
    pub fn from_homogeneous(m: &[f64]) -> Pose {
        Pose {
            rot: Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]),
            pos: Vector3::new(m[3], m[7], m[11]),
        }
    }

    /// Writes a row-major 4x4 homogeneous matrix into `out[..16]`.
    pub fn write_homogeneous(&self, out: &mut [f64]) {
        for r in 0..3 {
            for c in 0..3 {
                out[4 * r + c] = self.rot[(r, c)];
            }
            out[4 * r + 3] = self.pos[r];
        }
        out[12..16].copy_from_slice(&[0.0, 0.0, 0.0, 1.0]);
    }
}

/// A constant transform classified once, so the recursions skip the arithmetic of the common
/// cases: the Xsens chains `rotx -> roty -> rotz` are joined by identities, and every segment
/// origin is a pure translation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Placement {
    Identity,
    Translation(Vector3<f64>),
    General(Pose),
}

impl Placement {
    pub fn new(pose: Pose) -> Placement {
        match (
            pose.rot == Matrix3::identity(),
            pose.pos == Vector3::zeros(),
        ) {
            (true, true) => Placement::Identity,
            (true, false) => Placement::Translation(pose.pos),
            _ => Placement::General(pose),
        }
    }

    /// `frame * self`.
    #[inline]
    pub fn applied_to(&self, frame: &Pose) -> Pose {
        match self {
            Placement::Identity => *frame,
            Placement::Translation(t) => Pose {
                rot: frame.rot,
                pos: frame.pos + frame.rot * t,
            },
            Placement::General(p) => frame.compose(p),
        }
    }
}

/// Checks that a row-major 4x4 matrix is a rigid transform, to a tolerance loose enough for
/// float32 inputs: anything else would make every downstream number silently wrong.
pub fn check_homogeneous(m: &[f64]) -> Result<(), String> {
    const TOL: f64 = 1e-5;
    if m[12..15].iter().any(|x| x.abs() > TOL) || (m[15] - 1.0).abs() > TOL {
        return Err(format!(
            "last row is {:?}, expected [0, 0, 0, 1]",
            &m[12..16]
        ));
    }
    check_rotation(&Pose::from_homogeneous(m).rot).map_err(|e| format!("rotation block is {e}"))
}

/// `θ = |log R|` in `[0, π]`, from `sin θ = |vee(R - Rᵀ)|/2` and `cos θ = (tr R - 1)/2`, which is
/// accurate at every angle (unlike `acos` near 0 or `asin` near π). NaN in, NaN out.
pub fn rotation_angle(r: &Matrix3<f64>) -> f64 {
    let (sin, cos) = sin_cos_parts(r);
    sin.norm().atan2(cos)
}

/// `(sin θ · axis, cos θ)` of a rotation matrix.
fn sin_cos_parts(r: &Matrix3<f64>) -> (Vector3<f64>, f64) {
    let sin = 0.5
        * Vector3::new(
            r[(2, 1)] - r[(1, 2)],
            r[(0, 2)] - r[(2, 0)],
            r[(1, 0)] - r[(0, 1)],
        );
    let cos = (0.5 * (r.trace() - 1.0)).clamp(-1.0, 1.0);
    (sin, cos)
}

/// The rotation vector `log R` (axis times angle in `[0, π]`). Near π the axis is read from the
/// symmetric part `(R + Rᵀ)/2 - cos θ I = (1 - cos θ) n nᵀ`, where the skew part vanishes.
pub fn log_so3(r: &Matrix3<f64>) -> Vector3<f64> {
    let (sin, cos) = sin_cos_parts(r);
    let s = sin.norm();
    let theta = s.atan2(cos);
    if cos > -0.5 {
        // θ < 120°: the skew part is well conditioned.
        return if s < 1e-15 { sin } else { sin * (theta / s) };
    }
    let sym = 0.5 * (r + r.transpose()) - Matrix3::from_diagonal_element(cos);
    let mut j = 0;
    for k in 1..3 {
        if sym[(k, k)] > sym[(j, j)] {
            j = k;
        }
    }
    let column: Vector3<f64> = sym.column(j).into();
    let norm = column.norm();
    // Zero (or NaN) only for degenerate input: fall back to the skew part.
    if norm.is_nan() || norm <= 0.0 {
        return sin * (theta / s.max(f64::MIN_POSITIVE));
    }
    let axis = column / norm;
    let sign = if axis.dot(&sin) < 0.0 { -1.0 } else { 1.0 };
    axis * (sign * theta)
}

/// Checks that a row-major 3x3 matrix is a rotation, to a tolerance loose enough for float32
/// inputs: anything else would make every downstream number silently wrong.
pub fn check_rotation(rot: &Matrix3<f64>) -> Result<(), String> {
    const TOL: f64 = 1e-5;
    let err = (rot.transpose() * rot - Matrix3::identity()).abs().max();
    if err > TOL {
        return Err(format!("not orthonormal (max |R^T R - I| = {err:.2e})"));
    }
    if rot.determinant() < 0.0 {
        return Err("a reflection (determinant -1)".into());
    }
    Ok(())
}
