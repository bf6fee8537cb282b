//! The one error type of the crate. Every failure a caller can provoke, from a hostile URDF to a
//! mis-shaped batch, is one of these variants; the Python layer maps each to a specific exception.

use std::path::PathBuf;

/// Where in the URDF text something was found (1-based, as editors count).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TextPos {
    pub line: u32,
    pub column: u32,
}

impl std::fmt::Display for TextPos {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "line {}, column {}", self.line, self.column)
    }
}

/// Formats an optional position as a suffix of a message.
fn at(pos: &Option<TextPos>) -> String {
    pos.map(|p| format!(" (at {p})")).unwrap_or_default()
}

#[derive(Debug, thiserror::Error)]
pub enum KinError {
    #[error("URDF file not found: {}", path.display())]
    FileNotFound { path: PathBuf },

    #[error("cannot read URDF file {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    #[error("URDF file {} is not UTF-8 text", path.display())]
    NotUtf8 { path: PathBuf },

    #[error("malformed XML at {pos}: {message}")]
    Xml { pos: TextPos, message: String },

    #[error("invalid URDF: {message}")]
    Urdf { message: String },

    #[error("URDF has no root link (every link is some joint's child)")]
    NoRoot,

    #[error("URDF has several root links: {}", roots.join(", "))]
    MultipleRoots { roots: Vec<String> },

    #[error("URDF kinematic graph has a cycle through link '{link}'{}", at(pos))]
    Cycle { link: String, pos: Option<TextPos> },

    #[error("joint '{joint}' names unknown {role} link '{link}'{}", at(pos))]
    JointUnknownLink {
        joint: String,
        role: &'static str,
        link: String,
        pos: Option<TextPos>,
    },

    #[error(
        "link '{link}' is the child of two joints ('{first}' and '{second}'){}",
        at(pos)
    )]
    TwoParents {
        link: String,
        first: String,
        second: String,
        pos: Option<TextPos>,
    },

    #[error("sensor '{sensor}' names unknown parent link '{link}'{}", at(pos))]
    SensorUnknownLink {
        sensor: String,
        link: String,
        pos: Option<TextPos>,
    },

    #[error("duplicate {what} name '{name}'{}", at(pos))]
    Duplicate {
        what: &'static str,
        name: String,
        pos: Option<TextPos>,
    },

    #[error("joint '{joint}' has unsupported type '{kind}' (supported: revolute, continuous, prismatic, fixed){}", at(pos))]
    UnsupportedJoint {
        joint: String,
        kind: String,
        pos: Option<TextPos>,
    },

    #[error("joint '{joint}' has a zero or non-finite axis {axis:?}{}", at(pos))]
    InvalidAxis {
        joint: String,
        axis: [f64; 3],
        pos: Option<TextPos>,
    },

    #[error("{what} '{name}' has a non-finite origin{}", at(pos))]
    InvalidOrigin {
        what: &'static str,
        name: String,
        pos: Option<TextPos>,
    },

    #[error(
        "joint '{joint}' has invalid position limits lower={lower}, upper={upper} \
         (need lower <= upper){}",
        at(pos)
    )]
    InvalidLimit {
        joint: String,
        lower: f64,
        upper: f64,
        pos: Option<TextPos>,
    },

    #[error(
        "unknown joint '{name}' in the joint selection (movable joints of the model: {known})"
    )]
    UnknownJoint { name: String, known: String },

    #[error("joint '{name}' is fixed and cannot be selected as a degree of freedom")]
    FixedJointSelected { name: String },

    #[error("joint '{name}' appears twice in the joint selection")]
    DuplicateSelection { name: String },

    #[error("unknown link or sensor frame '{name}'")]
    UnknownFrame { name: String },

    #[error("{name}: expected {expected} numbers ({detail}), got {got}")]
    Shape {
        name: &'static str,
        expected: usize,
        got: usize,
        detail: String,
    },

    #[error("{name} contains a non-finite value (NaN or infinity) in state {state}")]
    NonFinite { name: &'static str, state: usize },

    #[error("base_pose of state {state} is not a rigid transform: {reason}")]
    InvalidBasePose { state: usize, reason: String },

    /// An array that is not one C-contiguous block of `dtype` numbers: the bindings read arrays
    /// in place, without copying.
    #[error("{name} must be a C-contiguous {dtype} array")]
    NotContiguous { name: String, dtype: &'static str },

    /// Arguments of one call that do not go together: targets without their weights, part of a
    /// measurement, a list of the wrong length, an empty list of models.
    #[error("{message}")]
    InvalidArguments { message: String },

    /// A value that is out of its domain: a negative weight, a target that is not finite where
    /// it is weighted, a matrix that is not a rotation, an option out of range. `at` locates it
    /// (e.g. "sequence 2, step 17, frame 'LeftHand'") or is empty.
    #[error("{name}{}: {reason}", if at.is_empty() { String::new() } else { format!(" at {at}") })]
    InvalidValue {
        name: &'static str,
        at: String,
        reason: String,
    },
}

pub type Result<T> = std::result::Result<T, KinError>;
