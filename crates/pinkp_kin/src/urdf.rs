//! URDF text -> a validated description of the kinematic tree.
//!
//! The text is first parsed with roxmltree (DTDs refused, so entity bombs cannot expand) to get XML
//! errors with positions, element positions for later messages, and the iDynTree `<sensor>` tags that
//! urdf-rs drops; then urdf-rs reads links and joints; then the graph is checked to be one tree.

use std::collections::{HashMap, HashSet};

use nalgebra::{Unit, Vector3};

use crate::error::{KinError, Result, TextPos};
use crate::joint::{Axis, JointKind};
use crate::pose::Pose;

/// A sensor frame rigidly attached to a link (iDynTree `<sensor>` extension).
#[derive(Debug, Clone, PartialEq)]
pub struct Sensor {
    pub name: String,
    /// The `type` attribute, e.g. `accelerometer` or `gyroscope`.
    pub kind: String,
    pub link: String,
    /// Pose of the sensor frame in the link frame.
    pub origin: Pose,
}

/// A joint as written in the URDF, validated. `kind` is `None` for fixed joints.
#[derive(Debug, Clone)]
pub(crate) struct JointDesc {
    pub name: String,
    pub kind: Option<JointKind>,
    pub origin: Pose,
    pub child: usize,
    /// `(lower, upper)` position limits; `(-inf, inf)` for continuous and fixed joints and for
    /// revolute or prismatic joints without a `<limit>` element.
    pub limits: (f64, f64),
}

/// A URDF that is known to be a single tree of supported joints.
#[derive(Debug, Clone)]
pub(crate) struct Description {
    pub name: String,
    pub links: Vec<String>,
    pub joints: Vec<JointDesc>,
    /// Per link, the joints of which it is the parent, in file order.
    pub child_joints: Vec<Vec<usize>>,
    pub root: usize,
    pub sensors: Vec<Sensor>,
    pub warnings: Vec<String>,
}

/// Positions of `<link>` and `<joint>` elements, so that errors found after urdf-rs can point
/// at the offending line.
struct Positions(HashMap<(&'static str, String), TextPos>);

impl Positions {
    fn of(&self, tag: &'static str, name: &str) -> Option<TextPos> {
        self.0.get(&(tag, name.to_owned())).copied()
    }
}

fn text_pos(doc: &roxmltree::Document<'_>, node: roxmltree::Node<'_, '_>) -> TextPos {
    let p = doc.text_pos_at(node.range().start);
    TextPos {
        line: p.row,
        column: p.col,
    }
}

/// Deeper documents are refused: urdf-rs recurses per level and would overflow the stack
/// (an abort no `catch_unwind` can stop). Real URDFs nest a handful of levels.
const MAX_DEPTH: usize = 256;

fn check_depth(doc: &roxmltree::Document<'_>) -> Result<()> {
    // Document order visits parents first, so each depth is its parent's plus one.
    let mut depth = vec![0usize; doc.descendants().count() + 1];
    for node in doc.descendants().filter(|n| n.is_element()) {
        let d = node.parent().map_or(0, |p| depth[p.id().get_usize()]) + 1;
        if d > MAX_DEPTH {
            return Err(KinError::Xml {
                pos: text_pos(doc, node),
                message: format!("elements nested deeper than {MAX_DEPTH} levels"),
            });
        }
        depth[node.id().get_usize()] = d;
    }
    Ok(())
}

fn parse_xml(text: &str) -> Result<roxmltree::Document<'_>> {
    let options = roxmltree::ParsingOptions {
        allow_dtd: false,
        ..Default::default()
    };
    roxmltree::Document::parse_with_options(text, options).map_err(|e| {
        let p = e.pos();
        KinError::Xml {
            pos: TextPos {
                line: p.row,
                column: p.col,
            },
            message: e.to_string(),
        }
    })
}

/// urdf-rs is a third-party parser fed with hostile input in our tests; a panic inside it must
/// surface as an error, not unwind into the caller (or across the Python boundary).
fn read_with_urdf_rs(text: &str) -> Result<urdf_rs::Robot> {
    match std::panic::catch_unwind(|| urdf_rs::read_from_string(text)) {
        Ok(Ok(robot)) => Ok(robot),
        Ok(Err(e)) => Err(KinError::Urdf {
            message: e.to_string(),
        }),
        Err(_) => Err(KinError::Urdf {
            message: "the URDF parser failed on this input".into(),
        }),
    }
}

fn parse_triple(text: Option<&str>, default: [f64; 3]) -> Option<[f64; 3]> {
    let Some(text) = text else {
        return Some(default);
    };
    let values: Vec<f64> = text
        .split_whitespace()
        .map(|t| t.parse().ok())
        .collect::<Option<_>>()?;
    values.try_into().ok()
}

/// The sensors with the position of each tag.
fn parse_sensors(doc: &roxmltree::Document<'_>) -> Result<Vec<(Sensor, TextPos)>> {
    let robot = doc.root_element();
    let mut sensors = Vec::new();
    for node in robot.children().filter(|n| n.has_tag_name("sensor")) {
        let at = text_pos(doc, node);
        let pos = Some(at);
        let bad = |message: String| KinError::Urdf {
            message: format!("{message} (at {at})"),
        };
        let name = node
            .attribute("name")
            .ok_or_else(|| bad("<sensor> without a name".into()))?;
        let link = node
            .children()
            .find(|n| n.has_tag_name("parent"))
            .and_then(|n| n.attribute("link"))
            .ok_or_else(|| bad(format!("sensor '{name}' has no <parent link=...>")))?;
        let origin = node.children().find(|n| n.has_tag_name("origin"));
        let xyz = parse_triple(origin.and_then(|o| o.attribute("xyz")), [0.0; 3]);
        let rpy = parse_triple(origin.and_then(|o| o.attribute("rpy")), [0.0; 3]);
        let (Some(xyz), Some(rpy)) = (xyz, rpy) else {
            return Err(bad(format!("sensor '{name}' has a malformed <origin>")));
        };
        if xyz.iter().chain(&rpy).any(|v| !v.is_finite()) {
            return Err(KinError::InvalidOrigin {
                what: "sensor",
                name: name.into(),
                pos,
            });
        }
        let sensor = Sensor {
            name: name.into(),
            kind: node.attribute("type").unwrap_or("").into(),
            link: link.into(),
            origin: Pose::from_xyz_rpy(xyz, rpy),
        };
        sensors.push((sensor, at));
    }
    Ok(sensors)
}

fn positions(doc: &roxmltree::Document<'_>) -> Positions {
    let mut map = HashMap::new();
    for node in doc.root_element().children() {
        let tag = match node.tag_name().name() {
            "link" => "link",
            "joint" => "joint",
            _ => continue,
        };
        if let Some(name) = node.attribute("name") {
            // Keep the first occurrence: that is where a duplicate's twin is.
            map.entry((tag, name.to_owned()))
                .or_insert_with(|| text_pos(doc, node));
        }
    }
    Positions(map)
}

/// Names of the joints that have a `<limit>` element: urdf-rs fills a missing one with zeros,
/// which would lock the joint, so its presence is read from the XML.
fn joints_with_limit(doc: &roxmltree::Document<'_>) -> HashSet<String> {
    doc.root_element()
        .children()
        .filter(|n| n.has_tag_name("joint") && n.children().any(|c| c.has_tag_name("limit")))
        .filter_map(|n| n.attribute("name").map(str::to_owned))
        .collect()
}

/// The position limits of a joint (see [`JointDesc::limits`]); urdf-rs has already applied the
/// URDF version's defaults for missing `lower`/`upper` attributes.
fn joint_limits(
    joint: &urdf_rs::Joint,
    has_limit: bool,
    pos: Option<TextPos>,
    warnings: &mut Vec<String>,
) -> Result<(f64, f64)> {
    use urdf_rs::JointType as T;
    const UNBOUNDED: (f64, f64) = (f64::NEG_INFINITY, f64::INFINITY);
    if !matches!(joint.joint_type, T::Revolute | T::Prismatic) {
        return Ok(UNBOUNDED);
    }
    if !has_limit {
        warnings.push(format!(
            "joint '{}' has no <limit> element; it is treated as unbounded",
            joint.name
        ));
        return Ok(UNBOUNDED);
    }
    let (lower, upper) = (joint.limit.lower, joint.limit.upper);
    if lower.is_nan() || upper.is_nan() || lower > upper {
        return Err(KinError::InvalidLimit {
            joint: joint.name.clone(),
            lower,
            upper,
            pos,
        });
    }
    Ok((lower, upper))
}

fn joint_kind(joint: &urdf_rs::Joint, pos: Option<TextPos>) -> Result<Option<JointKind>> {
    use urdf_rs::JointType as T;
    let axis = || {
        let a = Vector3::from(*joint.axis.xyz);
        match (a.iter().all(|v| v.is_finite()), Unit::try_new(a, 1e-12)) {
            (true, Some(unit)) => Ok(Axis::new(unit)),
            _ => Err(KinError::InvalidAxis {
                joint: joint.name.clone(),
                axis: *joint.axis.xyz,
                pos,
            }),
        }
    };
    Ok(match joint.joint_type {
        T::Fixed => None,
        T::Revolute | T::Continuous => Some(JointKind::Revolute(axis()?)),
        T::Prismatic => Some(JointKind::Prismatic(axis()?)),
        T::Floating | T::Planar | T::Spherical => {
            return Err(KinError::UnsupportedJoint {
                joint: joint.name.clone(),
                kind: format!("{:?}", joint.joint_type).to_lowercase(),
                pos,
            })
        }
    })
}

/// Parses and validates URDF text.
pub(crate) fn describe(text: &str) -> Result<Description> {
    let doc = parse_xml(text)?;
    if doc.root_element().tag_name().name() != "robot" {
        return Err(KinError::Urdf {
            message: format!(
                "the root element is <{}>, expected <robot>",
                doc.root_element().tag_name().name()
            ),
        });
    }
    check_depth(&doc)?;
    let pos = positions(&doc);
    let limited = joints_with_limit(&doc);
    let sensors = parse_sensors(&doc)?;
    let robot = read_with_urdf_rs(text)?;

    let mut link_index = HashMap::new();
    for (i, link) in robot.links.iter().enumerate() {
        if link_index.insert(link.name.as_str(), i).is_some() {
            return Err(KinError::Duplicate {
                what: "link",
                name: link.name.clone(),
                pos: pos.of("link", &link.name),
            });
        }
    }
    let mut joint_names = HashMap::new();
    let mut parent_joint: Vec<Option<usize>> = vec![None; robot.links.len()];
    let mut parent_link: Vec<Option<usize>> = vec![None; robot.links.len()];
    let mut child_joints = vec![Vec::new(); robot.links.len()];
    let mut joints = Vec::with_capacity(robot.joints.len());
    let mut warnings = Vec::new();
    for (j, joint) in robot.joints.iter().enumerate() {
        let jpos = pos.of("joint", &joint.name);
        if joint_names.insert(joint.name.as_str(), j).is_some() {
            return Err(KinError::Duplicate {
                what: "joint",
                name: joint.name.clone(),
                pos: jpos,
            });
        }
        let find = |role: &'static str, link: &str| {
            link_index
                .get(link)
                .copied()
                .ok_or_else(|| KinError::JointUnknownLink {
                    joint: joint.name.clone(),
                    role,
                    link: link.into(),
                    pos: jpos,
                })
        };
        let parent = find("parent", &joint.parent.link)?;
        let child = find("child", &joint.child.link)?;
        if let Some(first) = parent_joint[child] {
            return Err(KinError::TwoParents {
                link: joint.child.link.clone(),
                first: robot.joints[first].name.clone(),
                second: joint.name.clone(),
                pos: jpos,
            });
        }
        parent_joint[child] = Some(j);
        parent_link[child] = Some(parent);
        child_joints[parent].push(j);
        let (xyz, rpy) = (*joint.origin.xyz, *joint.origin.rpy);
        if xyz.iter().chain(&rpy).any(|v| !v.is_finite()) {
            return Err(KinError::InvalidOrigin {
                what: "joint",
                name: joint.name.clone(),
                pos: jpos,
            });
        }
        if joint.mimic.is_some() {
            warnings.push(format!(
                "joint '{}' has a <mimic> tag; it is treated as an independent joint",
                joint.name
            ));
        }
        let has_limit = limited.contains(&joint.name);
        joints.push(JointDesc {
            name: joint.name.clone(),
            kind: joint_kind(joint, jpos)?,
            origin: Pose::from_xyz_rpy(xyz, rpy),
            child,
            limits: joint_limits(joint, has_limit, jpos, &mut warnings)?,
        });
    }

    let roots: Vec<usize> = (0..robot.links.len())
        .filter(|&l| parent_joint[l].is_none())
        .collect();
    let root = match roots.as_slice() {
        [] if robot.links.is_empty() => {
            return Err(KinError::Urdf {
                message: "the URDF has no <link>".into(),
            })
        }
        [] => return Err(KinError::NoRoot),
        [root] => *root,
        _ => {
            return Err(KinError::MultipleRoots {
                roots: roots.iter().map(|&l| robot.links[l].name.clone()).collect(),
            })
        }
    };
    // One root and at most one parent per link: a link not reached from the root lies on a
    // cycle or hangs below one; walking up its parents from there reaches the cycle.
    let mut reached = vec![false; robot.links.len()];
    let mut stack = vec![root];
    while let Some(l) = stack.pop() {
        reached[l] = true;
        stack.extend(child_joints[l].iter().map(|&j| joints[j].child));
    }
    if let Some(start) = reached.iter().position(|r| !r) {
        let mut seen = vec![false; robot.links.len()];
        let mut l = start;
        while !seen[l] {
            seen[l] = true;
            l = parent_link[l].expect("an unreached link is not the root, so it has a parent");
        }
        let name = robot.links[l].name.clone();
        return Err(KinError::Cycle {
            pos: pos.of("link", &name),
            link: name,
        });
    }

    let mut sensor_names = HashMap::new();
    for (s, spos) in &sensors {
        if !link_index.contains_key(s.link.as_str()) {
            return Err(KinError::SensorUnknownLink {
                sensor: s.name.clone(),
                link: s.link.clone(),
                pos: Some(*spos),
            });
        }
        // Sensors share one namespace with links: both are frames the algorithms accept by name.
        if sensor_names.insert(s.name.as_str(), ()).is_some()
            || link_index.contains_key(s.name.as_str())
        {
            return Err(KinError::Duplicate {
                what: "frame",
                name: s.name.clone(),
                pos: Some(*spos),
            });
        }
    }

    Ok(Description {
        name: robot.name,
        links: robot.links.into_iter().map(|l| l.name).collect(),
        joints,
        child_joints,
        root,
        sensors: sensors.into_iter().map(|(s, _)| s).collect(),
        warnings,
    })
}
