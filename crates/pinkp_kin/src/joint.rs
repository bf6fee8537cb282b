//! Joint kinds. Axis-aligned joints (all of the Xsens human's) get their own branches so that the
//! hot loops multiply by a planar rotation instead of building a Rodrigues matrix.

use nalgebra::{Matrix3, Unit, Vector3};

use crate::pose::Pose;

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Axis {
    X,
    Y,
    Z,
    /// A unit axis that is not a coordinate axis.
    Unaligned(Unit<Vector3<f64>>),
}

impl Axis {
    /// Classifies a non-zero finite axis; exact coordinate axes (after normalisation) specialise.
    pub fn new(axis: Unit<Vector3<f64>>) -> Axis {
        let a = axis.into_inner();
        match (a.x, a.y, a.z) {
            (x, y, z) if x == 1.0 && y == 0.0 && z == 0.0 => Axis::X,
            (x, y, z) if x == 0.0 && y == 1.0 && z == 0.0 => Axis::Y,
            (x, y, z) if x == 0.0 && y == 0.0 && z == 1.0 => Axis::Z,
            _ => Axis::Unaligned(axis),
        }
    }

    /// The axis in the joint frame.
    #[inline]
    pub fn vector(&self) -> Vector3<f64> {
        match self {
            Axis::X => Vector3::x(),
            Axis::Y => Vector3::y(),
            Axis::Z => Vector3::z(),
            Axis::Unaligned(a) => a.into_inner(),
        }
    }

    /// The axis in the world, given the world rotation of the joint frame.
    #[inline]
    pub fn in_world(&self, rot: &Matrix3<f64>) -> Vector3<f64> {
        match self {
            Axis::X => rot.column(0).into(),
            Axis::Y => rot.column(1).into(),
            Axis::Z => rot.column(2).into(),
            Axis::Unaligned(a) => rot * a.into_inner(),
        }
    }

    /// `rot * R(axis, angle)`, exploiting that an aligned rotation mixes only two columns.
    #[inline]
    fn rotate(&self, rot: &Matrix3<f64>, angle: f64) -> Matrix3<f64> {
        let (s, c) = angle.sin_cos();
        let mix = |i: usize, j: usize| {
            let (ci, cj) = (rot.column(i).into_owned(), rot.column(j).into_owned());
            let mut out = *rot;
            out.set_column(i, &(ci * c + cj * s));
            out.set_column(j, &(cj * c - ci * s));
            out
        };
        match self {
            Axis::X => mix(1, 2),
            Axis::Y => mix(2, 0),
            Axis::Z => mix(0, 1),
            Axis::Unaligned(a) => rot * nalgebra::Rotation3::from_axis_angle(a, angle).into_inner(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JointKind {
    /// Revolute and continuous joints: rotation by `q` radians about the axis.
    Revolute(Axis),
    /// Translation by `q` metres along the axis.
    Prismatic(Axis),
}

impl JointKind {
    /// The world pose of the child frame, given the world pose of the joint frame at `q = 0`.
    #[inline]
    pub fn move_frame(&self, joint_frame: &Pose, q: f64) -> Pose {
        match self {
            JointKind::Revolute(axis) => Pose {
                rot: axis.rotate(&joint_frame.rot, q),
                pos: joint_frame.pos,
            },
            JointKind::Prismatic(axis) => Pose {
                rot: joint_frame.rot,
                pos: joint_frame.pos + axis.in_world(&joint_frame.rot) * q,
            },
        }
    }

    pub fn axis(&self) -> &Axis {
        match self {
            JointKind::Revolute(a) | JointKind::Prismatic(a) => a,
        }
    }

    pub fn is_revolute(&self) -> bool {
        matches!(self, JointKind::Revolute(_))
    }
}
