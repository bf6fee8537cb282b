//! The kinematic model (constant, shareable across threads) built from a URDF and a joint selection.
//!
//! Fixed joints and joints outside the selection are folded into constant offsets, so the model
//! keeps one node per degree of freedom; links and sensors become frames attached to a node (or to
//! the floating base) by a constant offset.

use std::collections::HashMap;
use std::path::Path;

use crate::error::{KinError, Result};
use crate::joint::JointKind;
use crate::pose::{Placement, Pose};
use crate::urdf::{describe, Sensor};

/// One degree of freedom: a moving joint and the frame it moves.
#[derive(Debug, Clone)]
pub(crate) struct Node {
    /// The node this one is carried by; `None` for the floating base.
    pub parent: Option<usize>,
    /// Pose of the joint frame (at `q = 0`) in the parent node's frame.
    pub placement: Placement,
    pub kind: JointKind,
    /// Index of this joint in the caller's joint order (`s`, `sdot`, Jacobian columns after 6).
    pub dof: usize,
}

/// A link or sensor frame rigidly attached to a node.
#[derive(Debug, Clone)]
pub(crate) struct Frame {
    pub node: Option<usize>,
    pub offset: Pose,
}

#[derive(Debug, Clone)]
pub struct Model {
    name: String,
    root: String,
    joint_names: Vec<String>,
    /// `(lower, upper)` of each degree of freedom, in the caller's order.
    joint_limits: Vec<(f64, f64)>,
    link_names: Vec<String>,
    sensors: Vec<Sensor>,
    warnings: Vec<String>,
    /// Topologically ordered: a node's parent always comes before it.
    pub(crate) nodes: Vec<Node>,
    /// Links in URDF order, then sensors in URDF order.
    pub(crate) frames: Vec<Frame>,
    frame_index: HashMap<String, usize>,
}

impl Model {
    /// Builds a model from URDF text. `joints` lists the degrees of freedom in the order the
    /// caller will use; `None` selects every movable joint in URDF order. Joints left out are
    /// held at zero.
    pub fn from_urdf_str(text: &str, joints: Option<&[String]>) -> Result<Model> {
        Model::from_urdf_str_holding(text, joints, &[])
    }

    /// As [`Model::from_urdf_str`], the joints of `held` (movable, not selected) held at the
    /// given positions instead of zero: e.g. the joints a network does not predict at their
    /// mean posture, which a refinement against measured link orientations must not take as
    /// zero.
    pub fn from_urdf_str_holding(
        text: &str,
        joints: Option<&[String]>,
        held: &[(String, f64)],
    ) -> Result<Model> {
        let desc = describe(text)?;

        let movable: Vec<&str> = desc
            .joints
            .iter()
            .filter(|j| j.kind.is_some())
            .map(|j| j.name.as_str())
            .collect();
        let joint_names: Vec<String> = match joints {
            None => movable.iter().map(|s| s.to_string()).collect(),
            Some(list) => list.to_vec(),
        };
        let by_name: HashMap<&str, usize> = desc
            .joints
            .iter()
            .enumerate()
            .map(|(i, j)| (j.name.as_str(), i))
            .collect();
        let mut dof_of_joint = vec![None; desc.joints.len()];
        for (dof, name) in joint_names.iter().enumerate() {
            let Some(&j) = by_name.get(name.as_str()) else {
                return Err(KinError::UnknownJoint {
                    name: name.clone(),
                    known: movable.join(", "),
                });
            };
            if desc.joints[j].kind.is_none() {
                return Err(KinError::FixedJointSelected { name: name.clone() });
            }
            if dof_of_joint[j].replace(dof).is_some() {
                return Err(KinError::DuplicateSelection { name: name.clone() });
            }
        }

        let mut held_at = vec![0.0; desc.joints.len()];
        for (name, q) in held {
            let Some(&j) = by_name.get(name.as_str()) else {
                return Err(KinError::UnknownJoint {
                    name: name.clone(),
                    known: movable.join(", "),
                });
            };
            if desc.joints[j].kind.is_none() || dof_of_joint[j].is_some() || !q.is_finite() {
                return Err(KinError::InvalidArguments {
                    message: format!(
                        "held joint {name}: must be a movable joint that is not selected, at a \
                         finite position (got {q})"
                    ),
                });
            }
            held_at[j] = *q;
        }

        let mut joint_limits = vec![(0.0, 0.0); joint_names.len()];
        for (desc, dof) in desc.joints.iter().zip(&dof_of_joint) {
            if let Some(dof) = dof {
                joint_limits[*dof] = desc.limits;
            }
        }

        let mut nodes = Vec::with_capacity(joint_names.len());
        let mut link_frames: Vec<Option<Frame>> = vec![None; desc.links.len()];
        link_frames[desc.root] = Some(Frame {
            node: None,
            offset: Pose::IDENTITY,
        });
        let mut stack = vec![desc.root];
        while let Some(link) = stack.pop() {
            let parent = link_frames[link].clone().expect("parents are placed first");
            for &j in &desc.child_joints[link] {
                let joint = &desc.joints[j];
                let joint_frame = parent.offset.compose(&joint.origin);
                let frame = match (joint.kind, dof_of_joint[j]) {
                    (Some(kind), Some(dof)) => {
                        nodes.push(Node {
                            parent: parent.node,
                            placement: Placement::new(joint_frame),
                            kind,
                            dof,
                        });
                        Frame {
                            node: Some(nodes.len() - 1),
                            offset: Pose::IDENTITY,
                        }
                    }
                    // An unselected joint is its origin transform moved to its held position
                    // (zero unless held elsewhere); a fixed joint is its origin alone.
                    (Some(kind), None) => Frame {
                        node: parent.node,
                        offset: kind.move_frame(&joint_frame, held_at[j]),
                    },
                    (None, _) => Frame {
                        node: parent.node,
                        offset: joint_frame,
                    },
                };
                link_frames[joint.child] = Some(frame);
                stack.push(joint.child);
            }
        }

        let mut frames: Vec<Frame> = link_frames
            .into_iter()
            .map(|f| f.expect("the description is a tree, so every link is reached"))
            .collect();
        let mut frame_index: HashMap<String, usize> = desc
            .links
            .iter()
            .enumerate()
            .map(|(i, name)| (name.clone(), i))
            .collect();
        for sensor in &desc.sensors {
            let link = &frames[frame_index[&sensor.link]];
            let frame = Frame {
                node: link.node,
                offset: link.offset.compose(&sensor.origin),
            };
            frame_index.insert(sensor.name.clone(), frames.len());
            frames.push(frame);
        }

        Ok(Model {
            root: desc.links[desc.root].clone(),
            name: desc.name,
            joint_names,
            joint_limits,
            link_names: desc.links,
            sensors: desc.sensors,
            warnings: desc.warnings,
            nodes,
            frames,
            frame_index,
        })
    }

    /// Builds a model from a URDF file; see [`Model::from_urdf_str`].
    pub fn from_urdf_file(path: impl AsRef<Path>, joints: Option<&[String]>) -> Result<Model> {
        Model::from_urdf_file_holding(path, joints, &[])
    }

    /// Builds a model from a URDF file; see [`Model::from_urdf_str_holding`].
    pub fn from_urdf_file_holding(
        path: impl AsRef<Path>,
        joints: Option<&[String]>,
        held: &[(String, f64)],
    ) -> Result<Model> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|source| match source.kind() {
            std::io::ErrorKind::NotFound => KinError::FileNotFound { path: path.into() },
            _ => KinError::Io {
                path: path.into(),
                source,
            },
        })?;
        let text = String::from_utf8(bytes).map_err(|_| KinError::NotUtf8 { path: path.into() })?;
        Model::from_urdf_str_holding(&text, joints, held)
    }

    /// The `<robot name>`.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The root link, i.e. the floating base.
    pub fn root_link(&self) -> &str {
        &self.root
    }

    /// The degrees of freedom, in the caller's order.
    pub fn joint_names(&self) -> &[String] {
        &self.joint_names
    }

    /// `(lower, upper)` position limits of the degrees of freedom, in the caller's order
    /// (radians or metres). Continuous joints, and revolute or prismatic joints without a
    /// `<limit>` element, are unbounded: `(-inf, inf)`.
    pub fn joint_limits(&self) -> &[(f64, f64)] {
        &self.joint_limits
    }

    pub fn dofs(&self) -> usize {
        self.joint_names.len()
    }

    /// All links of the URDF, in file order.
    pub fn link_names(&self) -> &[String] {
        &self.link_names
    }

    /// Sensor frames read from `<sensor>` tags, in file order.
    pub fn sensors(&self) -> &[Sensor] {
        &self.sensors
    }

    /// Non-fatal remarks about the URDF (e.g. ignored `<mimic>` tags).
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// The index of a link or sensor frame, as the algorithms take it.
    pub fn frame_index(&self, name: &str) -> Result<usize> {
        self.frame_index
            .get(name)
            .copied()
            .ok_or_else(|| KinError::UnknownFrame { name: name.into() })
    }

    /// The name of a frame index (a link, or a sensor after the links), for messages.
    pub fn frame_name(&self, frame: usize) -> &str {
        let links = self.link_names.len();
        match frame.checked_sub(links) {
            None => &self.link_names[frame],
            Some(k) => self.sensors.get(k).map_or("?", |s| s.name.as_str()),
        }
    }

    pub fn frame_indices<S: AsRef<str>>(&self, names: &[S]) -> Result<Vec<usize>> {
        names.iter().map(|n| self.frame_index(n.as_ref())).collect()
    }

    /// The nodes that move a frame, from the frame's own node up to the base.
    pub(crate) fn support(&self, frame: usize) -> impl Iterator<Item = usize> + '_ {
        std::iter::successors(self.frames[frame].node, |&k| self.nodes[k].parent)
    }
}
