//! Shared helpers of the integration tests: fixture paths, a seeded random-URDF generator with an
//! independent reference forward kinematics, random rigid base poses and states, SO(3) helpers,
//! central finite differences over batches and tolerant comparisons.
#![allow(dead_code)]

use nalgebra::{Matrix3, Vector3};
use pinkp_kin::batch::Inputs;
use pinkp_kin::Model;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};

pub const FIXTURE_66: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../tests/fixtures/urdf/humanSubject01_66dof.urdf"
);
pub const FIXTURE_48A: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../tests/fixtures/urdf/humanSubject03_48dof.urdf"
);
pub const FIXTURE_48B: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../tests/fixtures/urdf/humanSubject08_48dof.urdf"
);

/// (path, expected DoFs) of the three real fixtures.
pub const FIXTURES: [(&str, usize); 3] = [(FIXTURE_66, 66), (FIXTURE_48A, 48), (FIXTURE_48B, 48)];

/// The paper's 31 predicted joints (docs/design.md §6), in order.
pub const JOINTS_31: [&str; 31] = [
    "jT9T8_rotx",
    "jT9T8_rotz",
    "jRightShoulder_rotx",
    "jRightShoulder_roty",
    "jRightShoulder_rotz",
    "jRightElbow_roty",
    "jRightElbow_rotz",
    "jLeftShoulder_rotx",
    "jLeftShoulder_roty",
    "jLeftShoulder_rotz",
    "jLeftElbow_roty",
    "jLeftElbow_rotz",
    "jLeftHip_rotx",
    "jLeftHip_roty",
    "jLeftHip_rotz",
    "jLeftKnee_roty",
    "jLeftKnee_rotz",
    "jLeftAnkle_rotx",
    "jLeftAnkle_roty",
    "jLeftAnkle_rotz",
    "jLeftBallFoot_roty",
    "jRightHip_rotx",
    "jRightHip_roty",
    "jRightHip_rotz",
    "jRightKnee_roty",
    "jRightKnee_rotz",
    "jRightAnkle_rotx",
    "jRightAnkle_roty",
    "jRightAnkle_rotz",
    "jRightBallFoot_roty",
    "jL5S1_roty",
];

pub fn read_fixture(path: &str) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read fixture {path}: {e}"))
}

pub fn load_fixture(path: &str) -> Model {
    Model::from_urdf_file(path, None).unwrap_or_else(|e| panic!("fixture {path}: {e}"))
}

pub fn rng(seed: u64) -> StdRng {
    StdRng::seed_from_u64(seed)
}

pub fn strings(names: &[&str]) -> Vec<String> {
    names.iter().map(|s| s.to_string()).collect()
}

/// Every frame of a model: links, then sensors.
pub fn all_frames(model: &Model) -> Vec<usize> {
    (0..model.link_names().len() + model.sensors().len()).collect()
}

// ---------------------------------------------------------------- SO(3) and poses

pub fn skew(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// The vector of a (nearly) skew-symmetric matrix, averaging the two halves.
pub fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        0.5 * (m[(2, 1)] - m[(1, 2)]),
        0.5 * (m[(0, 2)] - m[(2, 0)]),
        0.5 * (m[(1, 0)] - m[(0, 1)]),
    )
}

/// Rodrigues' formula, written here independently of the crate.
pub fn exp_so3(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta = w.norm();
    if theta < 1e-300 {
        return Matrix3::identity();
    }
    let k = skew(&(w / theta));
    Matrix3::identity() + k * theta.sin() + k * k * (1.0 - theta.cos())
}

pub fn rot_x(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(1.0, 0.0, 0.0, 0.0, c, -s, 0.0, s, c)
}

pub fn rot_y(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

pub fn rot_z(a: f64) -> Matrix3<f64> {
    let (s, c) = a.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// URDF fixed-axis roll-pitch-yaw: Rz(yaw) Ry(pitch) Rx(roll).
pub fn rpy_matrix(rpy: [f64; 3]) -> Matrix3<f64> {
    rot_z(rpy[2]) * rot_y(rpy[1]) * rot_x(rpy[0])
}

/// A rigid transform as the tests handle it.
#[derive(Debug, Clone, Copy)]
pub struct Tf {
    pub rot: Matrix3<f64>,
    pub pos: Vector3<f64>,
}

impl Tf {
    pub fn identity() -> Tf {
        Tf {
            rot: Matrix3::identity(),
            pos: Vector3::zeros(),
        }
    }

    pub fn new(rot: Matrix3<f64>, pos: Vector3<f64>) -> Tf {
        Tf { rot, pos }
    }

    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Tf {
        Tf::new(rpy_matrix(rpy), Vector3::from(xyz))
    }

    pub fn compose(&self, other: &Tf) -> Tf {
        Tf::new(self.rot * other.rot, self.pos + self.rot * other.pos)
    }

    /// Row-major 4x4.
    pub fn to_h(self) -> [f64; 16] {
        let mut m = [0.0; 16];
        for r in 0..3 {
            for c in 0..3 {
                m[4 * r + c] = self.rot[(r, c)];
            }
            m[4 * r + 3] = self.pos[r];
        }
        m[15] = 1.0;
        m
    }

    pub fn from_h(m: &[f64]) -> Tf {
        Tf::new(
            Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]),
            Vector3::new(m[3], m[7], m[11]),
        )
    }
}

pub fn random_vec3(rng: &mut impl Rng, scale: f64) -> Vector3<f64> {
    Vector3::new(
        rng.random_range(-scale..scale),
        rng.random_range(-scale..scale),
        rng.random_range(-scale..scale),
    )
}

pub fn random_unit(rng: &mut impl Rng) -> Vector3<f64> {
    loop {
        let v = random_vec3(rng, 1.0);
        let n = v.norm();
        if n > 0.1 && n <= 1.0 {
            return v / n;
        }
    }
}

pub fn random_rotation(rng: &mut impl Rng) -> Matrix3<f64> {
    exp_so3(&(random_unit(rng) * rng.random_range(0.0..std::f64::consts::PI)))
}

pub fn random_base(rng: &mut impl Rng) -> Tf {
    Tf::new(random_rotation(rng), random_vec3(rng, 2.0))
}

pub fn random_values(rng: &mut impl Rng, n: usize, scale: f64) -> Vec<f64> {
    (0..n).map(|_| rng.random_range(-scale..scale)).collect()
}

// ---------------------------------------------------------------- states and batches

/// One state with every array a query may need, owned.
#[derive(Debug, Clone)]
pub struct State {
    pub base: Tf,
    pub s: Vec<f64>,
    pub base_twist: [f64; 6],
    pub sdot: Vec<f64>,
    pub base_acceleration: [f64; 6],
    pub sddot: Vec<f64>,
}

impl State {
    pub fn random(rng: &mut impl Rng, n: usize) -> State {
        let mut twist = [0.0; 6];
        let mut acc = [0.0; 6];
        for v in twist.iter_mut() {
            *v = rng.random_range(-1.5..1.5);
        }
        for v in acc.iter_mut() {
            *v = rng.random_range(-2.0..2.0);
        }
        State {
            base: random_base(rng),
            s: random_values(rng, n, 1.5),
            base_twist: twist,
            sdot: random_values(rng, n, 2.0),
            base_acceleration: acc,
            sddot: random_values(rng, n, 3.0),
        }
    }

    pub fn zero(n: usize) -> State {
        State {
            base: Tf::identity(),
            s: vec![0.0; n],
            base_twist: [0.0; 6],
            sdot: vec![0.0; n],
            base_acceleration: [0.0; 6],
            sddot: vec![0.0; n],
        }
    }

    /// ν = (ṗ_B, ω_B, ṡ).
    pub fn nu(&self) -> Vec<f64> {
        let mut nu = self.base_twist.to_vec();
        nu.extend_from_slice(&self.sdot);
        nu
    }
}

/// Flat state-major arrays of several states, from which `Inputs` borrow.
#[derive(Debug, Clone, Default)]
pub struct Batch {
    pub base_pose: Vec<f64>,
    pub s: Vec<f64>,
    pub base_twist: Vec<f64>,
    pub sdot: Vec<f64>,
    pub base_acceleration: Vec<f64>,
    pub sddot: Vec<f64>,
}

impl Batch {
    pub fn of(states: &[State]) -> Batch {
        let mut b = Batch::default();
        for st in states {
            b.base_pose.extend_from_slice(&st.base.to_h());
            b.s.extend_from_slice(&st.s);
            b.base_twist.extend_from_slice(&st.base_twist);
            b.sdot.extend_from_slice(&st.sdot);
            b.base_acceleration.extend_from_slice(&st.base_acceleration);
            b.sddot.extend_from_slice(&st.sddot);
        }
        b
    }

    pub fn inputs(&self) -> Inputs<'_> {
        Inputs {
            base_pose: &self.base_pose,
            s: &self.s,
            base_twist: &self.base_twist,
            sdot: &self.sdot,
            base_acceleration: &self.base_acceleration,
            sddot: &self.sddot,
        }
    }
}

/// Runs a batched query on `states` and returns one output vector per state.
pub fn per_state<F>(states: &[State], f: F) -> Vec<Vec<f64>>
where
    F: Fn(&Inputs<'_>) -> Vec<f64>,
{
    let batch = Batch::of(states);
    let out = f(&batch.inputs());
    assert_eq!(out.len() % states.len().max(1), 0);
    let width = out.len() / states.len().max(1);
    if width == 0 {
        return vec![Vec::new(); states.len()];
    }
    out.chunks(width).map(|c| c.to_vec()).collect()
}

/// Central differences of a batched query along `count` directions: `perturb(state, j, ±h)`
/// builds the perturbed states, all evaluated in one batch. Returns, per direction, the
/// derivative of the query's output vector.
pub fn central_differences<P, F>(
    state: &State,
    count: usize,
    h: f64,
    perturb: P,
    query: F,
) -> Vec<Vec<f64>>
where
    P: Fn(&State, usize, f64) -> State,
    F: Fn(&Inputs<'_>) -> Vec<f64>,
{
    let mut states = Vec::with_capacity(2 * count);
    for j in 0..count {
        states.push(perturb(state, j, h));
        states.push(perturb(state, j, -h));
    }
    if states.is_empty() {
        return Vec::new();
    }
    let outs = per_state(&states, query);
    (0..count)
        .map(|j| {
            outs[2 * j]
                .iter()
                .zip(&outs[2 * j + 1])
                .map(|(p, m)| (p - m) / (2.0 * h))
                .collect()
        })
        .collect()
}

/// `|got - want| <= tol * (1 + |want|)`, with a precise message on failure.
#[track_caller]
pub fn assert_close(got: f64, want: f64, tol: f64, what: &str) {
    assert!(
        got.is_finite() && (got - want).abs() <= tol * (1.0 + want.abs()),
        "{what}: got {got:.12e}, expected {want:.12e} (diff {:.3e}, tol {tol:.1e})",
        (got - want).abs()
    );
}

#[track_caller]
pub fn assert_all_close(got: &[f64], want: &[f64], tol: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: lengths differ");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert_close(*g, *w, tol, &format!("{what} [{i}]"));
    }
}

// ---------------------------------------------------------------- random URDF trees

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    Revolute,
    Continuous,
    Prismatic,
    Fixed,
}

impl Kind {
    pub fn urdf(&self) -> &'static str {
        match self {
            Kind::Revolute => "revolute",
            Kind::Continuous => "continuous",
            Kind::Prismatic => "prismatic",
            Kind::Fixed => "fixed",
        }
    }
}

#[derive(Debug, Clone)]
pub struct JointSpec {
    pub name: String,
    pub kind: Kind,
    pub parent: usize,
    pub child: usize,
    pub xyz: [f64; 3],
    pub rpy: [f64; 3],
    /// As written in the URDF (not necessarily unit).
    pub axis: [f64; 3],
}

#[derive(Debug, Clone)]
pub struct SensorSpec {
    pub name: String,
    pub link: usize,
    pub xyz: [f64; 3],
    pub rpy: [f64; 3],
}

/// A random tree written as URDF, with everything needed to recompute its kinematics.
#[derive(Debug, Clone)]
pub struct RandomTree {
    pub urdf: String,
    pub links: Vec<String>,
    /// `joints[i - 1]` is the joint whose child is link `i`; link 0 is the root.
    pub joints: Vec<JointSpec>,
    pub sensors: Vec<SensorSpec>,
    /// Link names in the order they appear in the file.
    pub link_file_order: Vec<String>,
    /// Movable joint names in the order they appear in the file.
    pub movable_file_order: Vec<String>,
}

fn fmt3(v: [f64; 3]) -> String {
    format!("{:?} {:?} {:?}", v[0], v[1], v[2])
}

fn random_axis(rng: &mut impl Rng) -> [f64; 3] {
    let e = |i: usize, v: f64| {
        let mut a = [0.0; 3];
        a[i] = v;
        a
    };
    match rng.random_range(0..10) {
        0..=2 => e(rng.random_range(0..3), 1.0),
        3 => e(rng.random_range(0..3), -1.0),
        4 => e(rng.random_range(0..3), rng.random_range(0.2..3.0)),
        5 => {
            // Not normalised: the parser must normalise it.
            let v = random_vec3(rng, 2.0);
            if v.norm() < 0.2 {
                [1.0, 2.0, 3.0]
            } else {
                [v.x, v.y, v.z]
            }
        }
        _ => {
            let u = random_unit(rng);
            [u.x, u.y, u.z]
        }
    }
}

impl RandomTree {
    pub fn generate(seed: u64) -> RandomTree {
        let mut rng = rng(seed ^ 0x5eed_0f7a);
        let count: usize = rng.random_range(10..=30);
        let links: Vec<String> = (0..count).map(|i| format!("link{i}_s{seed}")).collect();
        let mut joints = Vec::new();
        for child in 1..count {
            // Mostly deep chains with branches, so that frames have long supports.
            let parent = match rng.random_range(0..4) {
                0 => rng.random_range(0..child),
                _ => rng.random_range(child.saturating_sub(3)..child),
            };
            let kind = match rng.random_range(0..20) {
                0..=6 => Kind::Revolute,
                7..=10 => Kind::Continuous,
                11..=14 => Kind::Prismatic,
                _ => Kind::Fixed,
            };
            let xyz = match rng.random_range(0..6) {
                0 => [0.0; 3],
                _ => {
                    let v = random_vec3(&mut rng, 0.4);
                    [v.x, v.y, v.z]
                }
            };
            let rpy = match rng.random_range(0..5) {
                0 => [0.0; 3],
                _ => {
                    let v = random_vec3(&mut rng, std::f64::consts::PI);
                    [v.x, v.y, v.z]
                }
            };
            joints.push(JointSpec {
                name: format!("joint{child}_s{seed}"),
                kind,
                parent,
                child,
                xyz,
                rpy,
                axis: random_axis(&mut rng),
            });
        }
        let sensors: Vec<SensorSpec> = (0..rng.random_range(0..4))
            .map(|k| {
                let xyz = random_vec3(&mut rng, 0.2);
                let rpy = random_vec3(&mut rng, 2.0);
                SensorSpec {
                    name: format!("imu{k}_s{seed}"),
                    link: rng.random_range(0..count),
                    xyz: [xyz.x, xyz.y, xyz.z],
                    rpy: [rpy.x, rpy.y, rpy.z],
                }
            })
            .collect();

        // Links and joints interleaved in a random order, so that the root need not come first
        // and parents need not precede children.
        let mut elements: Vec<(bool, usize)> = (0..count)
            .map(|i| (true, i))
            .chain((0..joints.len()).map(|j| (false, j)))
            .collect();
        elements.shuffle(&mut rng);
        let mut urdf = format!("<?xml version=\"1.0\"?>\n<robot name=\"random{seed}\">\n");
        let mut link_file_order = Vec::new();
        let mut movable_file_order = Vec::new();
        for (is_link, i) in elements {
            if is_link {
                link_file_order.push(links[i].clone());
                if rng.random_bool(0.5) {
                    urdf.push_str(&format!("  <link name=\"{}\"/>\n", links[i]));
                } else {
                    urdf.push_str(&format!(
                        "  <link name=\"{}\">\n    <inertial>\n      <mass value=\"1.0\"/>\n      \
                         <inertia ixx=\"0.1\" iyy=\"0.1\" izz=\"0.1\" ixy=\"0\" ixz=\"0\" iyz=\"0\"/>\n    \
                         </inertial>\n  </link>\n",
                        links[i]
                    ));
                }
            } else {
                let j = &joints[i];
                if j.kind != Kind::Fixed {
                    movable_file_order.push(j.name.clone());
                }
                urdf.push_str(&format!(
                    "  <joint name=\"{}\" type=\"{}\">\n",
                    j.name,
                    j.kind.urdf()
                ));
                if j.xyz != [0.0; 3] || j.rpy != [0.0; 3] {
                    if j.rpy == [0.0; 3] {
                        urdf.push_str(&format!("    <origin xyz=\"{}\"/>\n", fmt3(j.xyz)));
                    } else {
                        urdf.push_str(&format!(
                            "    <origin xyz=\"{}\" rpy=\"{}\"/>\n",
                            fmt3(j.xyz),
                            fmt3(j.rpy)
                        ));
                    }
                }
                urdf.push_str(&format!(
                    "    <parent link=\"{}\"/>\n    <child link=\"{}\"/>\n",
                    links[j.parent], links[j.child]
                ));
                if j.kind != Kind::Fixed {
                    urdf.push_str(&format!("    <axis xyz=\"{}\"/>\n", fmt3(j.axis)));
                }
                if matches!(j.kind, Kind::Revolute | Kind::Prismatic) {
                    urdf.push_str(
                        "    <limit lower=\"-3\" upper=\"3\" effort=\"10\" velocity=\"10\"/>\n",
                    );
                }
                urdf.push_str("  </joint>\n");
            }
        }
        for s in &sensors {
            urdf.push_str(&format!(
                "  <sensor name=\"{}\" type=\"accelerometer\">\n    <parent link=\"{}\"/>\n    \
                 <origin xyz=\"{}\" rpy=\"{}\"/>\n  </sensor>\n",
                s.name,
                links[s.link],
                fmt3(s.xyz),
                fmt3(s.rpy)
            ));
        }
        urdf.push_str("</robot>\n");
        RandomTree {
            urdf,
            links,
            joints,
            sensors,
            link_file_order,
            movable_file_order,
        }
    }

    /// A random subset of the movable joints, in a random order.
    pub fn random_selection(&self, rng: &mut impl Rng) -> Vec<String> {
        let mut names = self.movable_file_order.clone();
        names.shuffle(rng);
        let keep = match rng.random_range(0..4) {
            0 => rng.random_range(0..=names.len()),
            _ => rng.random_range(names.len() / 2..=names.len()),
        };
        names.truncate(keep);
        names
    }

    pub fn model(&self, selection: Option<&[String]>) -> Model {
        Model::from_urdf_str(&self.urdf, selection)
            .unwrap_or_else(|e| panic!("random tree failed to parse: {e}\n{}", self.urdf))
    }

    /// World poses of every link (by index) and sensor, computed independently of the crate.
    /// `q(name)` gives the position of a joint (0 for those not selected).
    pub fn reference_fk(&self, base: &Tf, q: impl Fn(&str) -> f64) -> (Vec<Tf>, Vec<Tf>) {
        let mut poses = vec![None; self.links.len()];
        poses[0] = Some(*base);
        // Children have larger indices than their parents.
        for j in &self.joints {
            let parent = poses[j.parent].expect("parent before child");
            let joint_frame = parent.compose(&Tf::from_xyz_rpy(j.xyz, j.rpy));
            let a = Vector3::from(j.axis).normalize();
            let value = q(&j.name);
            let motion = match j.kind {
                Kind::Fixed => Tf::identity(),
                Kind::Revolute | Kind::Continuous => {
                    Tf::new(exp_so3(&(a * value)), Vector3::zeros())
                }
                Kind::Prismatic => Tf::new(Matrix3::identity(), a * value),
            };
            poses[j.child] = Some(joint_frame.compose(&motion));
        }
        let poses: Vec<Tf> = poses.into_iter().map(|p| p.unwrap()).collect();
        let sensors = self
            .sensors
            .iter()
            .map(|s| poses[s.link].compose(&Tf::from_xyz_rpy(s.xyz, s.rpy)))
            .collect();
        (poses, sensors)
    }
}

/// A model, the frames to query, and states: what the derivative tests iterate over.
pub struct Case {
    pub name: String,
    pub model: Model,
    pub frames: Vec<usize>,
    pub states: Vec<State>,
}

/// The three fixtures (all joints; the 66-DoF one also with the 31-joint selection) and
/// `trees` random trees with random selections, `states` random states each.
pub fn cases(trees: u64, states: usize) -> Vec<Case> {
    let mut out = Vec::new();
    let mut r = rng(2024);
    for (path, _) in FIXTURES {
        let model = load_fixture(path);
        let n = model.dofs();
        out.push(Case {
            name: path.rsplit('/').next().unwrap().to_string(),
            frames: all_frames(&model),
            states: (0..states).map(|_| State::random(&mut r, n)).collect(),
            model,
        });
    }
    let text = read_fixture(FIXTURE_66);
    let model = Model::from_urdf_str(&text, Some(&strings(&JOINTS_31))).unwrap();
    out.push(Case {
        name: "66dof with the 31-joint selection".into(),
        frames: all_frames(&model),
        states: (0..states).map(|_| State::random(&mut r, 31)).collect(),
        model,
    });
    for seed in 0..trees {
        let tree = RandomTree::generate(seed);
        let mut r = rng(seed);
        // Alternate between the default selection and a random shuffled subset.
        let model = if seed % 3 == 0 {
            tree.model(None)
        } else {
            tree.model(Some(&tree.random_selection(&mut r)))
        };
        let n = model.dofs();
        let mut frames = all_frames(&model);
        frames.shuffle(&mut r);
        out.push(Case {
            name: format!("random tree seed {seed}"),
            frames,
            states: (0..states).map(|_| State::random(&mut r, n)).collect(),
            model,
        });
    }
    out
}
