//! Inverse kinematics: targets made by forward kinematics of a known state are solved back to
//! that state (fixtures and random trees, from a nearby start and along trajectories); joint
//! limits hold; weight 0 ignores a target; joint limits are parsed; hostile input gives errors.

mod common;

use common::*;
use nalgebra::{Matrix3, Vector3};
use pinkp_kin::batch::{self, Inputs};
use pinkp_kin::ik::{self, IkOptions, IkProblem, IkSolution, Targets};
use pinkp_kin::{KinError, Model};
use rand::Rng;

/// Positions (`N x L x 3`) and row-major rotations (`N x L x 9`) of `frames` at `states`.
fn pose_targets(
    model: &Model,
    frames: &[usize],
    states: &[(Tf, Vec<f64>)],
) -> (Vec<f64>, Vec<f64>) {
    let mut base_pose = Vec::new();
    let mut s = Vec::new();
    for (base, q) in states {
        base_pose.extend_from_slice(&base.to_h());
        s.extend_from_slice(q);
    }
    let inputs = Inputs {
        base_pose: &base_pose,
        s: &s,
        ..Default::default()
    };
    let poses = batch::forward_kinematics_batch(model, frames, &inputs).unwrap();
    let (mut pos, mut rot) = (Vec::new(), Vec::new());
    for h in poses.chunks_exact(16) {
        let t = Tf::from_h(h);
        pos.extend_from_slice(t.pos.as_slice());
        rot.extend((0..9).map(|i| t.rot[(i / 3, i % 3)]));
    }
    (pos, rot)
}

/// A problem with position and orientation targets of weight 1 everywhere.
fn full_problem<'a>(
    frames: &'a [usize],
    (sequences, steps): (usize, usize),
    (pos, rot): (&'a [f64], &'a [f64]),
    ones: &'a [f64],
) -> IkProblem<'a> {
    IkProblem {
        frames,
        sequences,
        steps,
        positions: Some(Targets {
            values: pos,
            weights: ones,
        }),
        orientations: Some(Targets {
            values: rot,
            weights: ones,
        }),
        base_pose: None,
        initial_s: None,
        initial_base_pose: None,
        options: IkOptions::default(),
    }
}

/// `base` moved by up to `scale` (m and rad).
fn nearby_base(rng: &mut impl Rng, base: &Tf, scale: f64) -> Tf {
    Tf::new(
        exp_so3(&random_vec3(rng, scale)) * base.rot,
        base.pos + random_vec3(rng, scale),
    )
}

fn nearby(rng: &mut impl Rng, s: &[f64], scale: f64) -> Vec<f64> {
    s.iter()
        .map(|v| v + rng.random_range(-scale..scale))
        .collect()
}

/// A random state strictly inside the limits (and within ±`scale`).
fn state_within_limits(rng: &mut impl Rng, model: &Model, scale: f64) -> Vec<f64> {
    model
        .joint_limits()
        .iter()
        .map(|&(lo, hi)| {
            let (lo, hi) = (lo.max(-scale), hi.min(scale));
            lo + (hi - lo) * rng.random_range(0.1..0.9)
        })
        .collect()
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[track_caller]
fn assert_recovered(out: &IkSolution, truth: &[(Tf, Vec<f64>)], tol: f64, what: &str) {
    let n = truth[0].1.len();
    for (k, (base, s)) in truth.iter().enumerate() {
        let ds = max_abs_diff(&out.s[k * n..(k + 1) * n], s);
        let db = max_abs_diff(&out.base_pose[16 * k..16 * (k + 1)], &base.to_h());
        assert!(
            ds <= tol && db <= tol,
            "{what}, state {k}: |Δs| {ds:.2e}, |ΔH_B| {db:.2e}"
        );
        assert!(out.converged[k], "{what}, state {k}: not converged");
    }
    let worst = |r: &[f64]| r.iter().fold(0.0, |a: f64, v| a.max(*v));
    assert!(
        worst(&out.position_residual) < tol,
        "{what}: position residual"
    );
    assert!(
        worst(&out.orientation_residual) < tol,
        "{what}: orientation residual"
    );
}

#[test]
fn recovers_a_state_of_the_66_dof_fixture_from_a_nearby_start() {
    let text = read_fixture(FIXTURE_66);
    let mut r = rng(1);
    for joints in [None, Some(strings(&JOINTS_31))] {
        let model = Model::from_urdf_str(&text, joints.as_deref()).unwrap();
        let frames = all_frames(&model);
        let l = frames.len();
        for solve_base in [true, false] {
            let truth = vec![(
                random_base(&mut r),
                state_within_limits(&mut r, &model, 1.0),
            )];
            let (pos, rot) = pose_targets(&model, &frames, &truth);
            let ones = vec![1.0; l];
            let start = nearby(&mut r, &truth[0].1, 0.1);
            let start_base = nearby_base(&mut r, &truth[0].0, 0.1).to_h();
            let given_base = truth[0].0.to_h();
            let mut problem = full_problem(&frames, (1, 1), (&pos, &rot), &ones);
            problem.initial_s = Some(&start);
            if solve_base {
                problem.initial_base_pose = Some(&start_base);
            } else {
                problem.base_pose = Some(&given_base);
            }
            let out = ik::inverse_kinematics_batch(&model, &problem).unwrap();
            let what = format!("{} DoF, solve_base {solve_base}", model.dofs());
            assert_recovered(&out, &truth, 1e-6, &what);
        }
    }
}

#[test]
fn recovers_states_of_random_trees_from_a_nearby_start() {
    for seed in 0..16 {
        let tree = RandomTree::generate(seed);
        let mut r = rng(100 + seed);
        let model = if seed % 2 == 0 {
            tree.model(None)
        } else {
            tree.model(Some(&tree.random_selection(&mut r)))
        };
        let frames = all_frames(&model);
        let base = random_base(&mut r);
        let s = state_within_limits(&mut r, &model, 1.5);
        // Targets from the tests' own reference kinematics, not the crate's.
        let value = |name: &str| {
            model
                .joint_names()
                .iter()
                .position(|j| j == name)
                .map_or(0.0, |j| s[j])
        };
        let (links, sensors) = tree.reference_fk(&base, value);
        let mut by_frame = vec![Tf::identity(); frames.len()];
        for (i, name) in tree.links.iter().enumerate() {
            by_frame[model.frame_index(name).unwrap()] = links[i];
        }
        for (spec, pose) in tree.sensors.iter().zip(sensors) {
            by_frame[model.frame_index(&spec.name).unwrap()] = pose;
        }
        let pos: Vec<f64> = by_frame
            .iter()
            .flat_map(|t| t.pos.iter().copied().collect::<Vec<_>>())
            .collect();
        let rot: Vec<f64> = by_frame
            .iter()
            .flat_map(|t| (0..9).map(|i| t.rot[(i / 3, i % 3)]).collect::<Vec<_>>())
            .collect();
        let ones = vec![1.0; frames.len()];
        let start = nearby(&mut r, &s, 0.05);
        let start_base = nearby_base(&mut r, &base, 0.05).to_h();
        let mut problem = full_problem(&frames, (1, 1), (&pos, &rot), &ones);
        problem.initial_s = Some(&start);
        problem.initial_base_pose = Some(&start_base);
        let out = ik::inverse_kinematics_batch(&model, &problem).unwrap();
        assert_recovered(&out, &[(base, s)], 1e-6, &format!("random tree {seed}"));
    }
}

/// `T` states at 60 Hz of a smooth random motion (sums of sines) of joints and base.
fn trajectory(rng: &mut impl Rng, model: &Model, steps: usize) -> Vec<(Tf, Vec<f64>)> {
    let n = model.dofs();
    let centre = state_within_limits(rng, model, 0.6);
    let freq: Vec<f64> = (0..n + 6).map(|_| rng.random_range(0.3..1.5)).collect();
    let phase: Vec<f64> = (0..n + 6).map(|_| rng.random_range(0.0..6.3)).collect();
    let base0 = random_base(rng);
    (0..steps)
        .map(|t| {
            let time = t as f64 / 60.0;
            let wave = |k: usize| (std::f64::consts::TAU * freq[k] * time + phase[k]).sin();
            let s = (0..n).map(|j| centre[j] + 0.3 * wave(j)).collect();
            let turn = Vector3::new(0.2 * wave(n), 0.2 * wave(n + 1), 0.5 * wave(n + 2));
            let shift = Vector3::new(0.3 * wave(n + 3), 0.3 * wave(n + 4), 0.1 * wave(n + 5));
            (Tf::new(exp_so3(&turn) * base0.rot, base0.pos + shift), s)
        })
        .collect()
}

#[test]
fn tracks_smooth_trajectories_warm_started_frame_by_frame() {
    let model = load_fixture(FIXTURE_66);
    let frames = all_frames(&model);
    let mut r = rng(7);
    let steps = 12;
    let truth: Vec<(Tf, Vec<f64>)> = (0..2)
        .flat_map(|_| trajectory(&mut r, &model, steps))
        .collect();
    let (pos, rot) = pose_targets(&model, &frames, &truth);
    let ones = vec![1.0; truth.len() * frames.len()];
    let mut start = Vec::new();
    let mut start_base = Vec::new();
    for seq in 0..2 {
        let (base, s) = &truth[seq * steps];
        start.extend(nearby(&mut r, s, 0.05));
        start_base.extend(nearby_base(&mut r, base, 0.05).to_h());
    }
    let mut problem = full_problem(&frames, (2, steps), (&pos, &rot), &ones);
    problem.initial_s = Some(&start);
    problem.initial_base_pose = Some(&start_base);
    // The pull towards the previous step lags a moving solution by about μ/σ² of its motion
    // per step (module docs of `ik`): negligible at μ = 1e-9, about 1e-5 rad at the default.
    problem.options.regularization = 1e-9;
    let exact = ik::inverse_kinematics_batch(&model, &problem).unwrap();
    assert_recovered(&exact, &truth, 1e-6, "μ = 1e-9");
    problem.options.regularization = IkOptions::default().regularization;
    let lagging = ik::inverse_kinematics_batch(&model, &problem).unwrap();
    let n = model.dofs();
    let lag = max_abs_diff(&lagging.s, &exact.s);
    assert!(
        lag > 1e-9 && lag < 1e-4,
        "lag of the default regularization {lag:.2e}"
    );
    assert!(lagging.converged.iter().all(|c| *c));
    // Warm starts work: after the first step, a few steps suffice.
    let later: Vec<u32> = (0..2)
        .flat_map(|q| lagging.iterations[q * steps + 1..(q + 1) * steps].to_vec())
        .collect();
    assert!(later.iter().all(|&i| i <= 10), "{later:?}");

    // Sequences are independent: each alone gives the same numbers as in the batch.
    let mut alone = full_problem(
        &frames,
        (1, steps),
        (
            &pos[steps * frames.len() * 3..],
            &rot[steps * frames.len() * 9..],
        ),
        &ones[steps * frames.len()..],
    );
    alone.initial_s = Some(&start[n..]);
    alone.initial_base_pose = Some(&start_base[16..]);
    let second = ik::inverse_kinematics_batch(&model, &alone).unwrap();
    assert_eq!(second.s, lagging.s[steps * n..]);
    assert_eq!(second.base_pose, lagging.base_pose[steps * 16..]);
}

#[test]
fn the_default_start_aligns_the_base_with_the_targets() {
    // An everyday pose far from the identity base (turned 2.5 rad, 3 m away), from zero joints.
    let model = load_fixture(FIXTURE_66);
    let frames = all_frames(&model);
    let mut r = rng(3);
    let s: Vec<f64> = (0..model.dofs())
        .map(|_| r.random_range(-0.3..0.3))
        .collect();
    let base = Tf::new(rot_z(2.5), Vector3::new(3.0, -2.0, 1.0));
    let truth = vec![(base, s)];
    let (pos, rot) = pose_targets(&model, &frames, &truth);
    let ones = vec![1.0; frames.len()];
    let out =
        ik::inverse_kinematics_batch(&model, &full_problem(&frames, (1, 1), (&pos, &rot), &ones))
            .unwrap();
    assert_recovered(&out, &truth, 1e-6, "default start");
}

/// A base-fixed chain: `j1` (about z, within ±0.5) carries `l1`, `j2` (about z, within ±2)
/// carries `l2`, and the prismatic `j3` (along x, within [0, 0.2]) carries `l3`.
const LIMITED: &str = r#"<robot name="limited">
  <link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <axis xyz="0 0 1"/><limit lower="-0.5" upper="0.5" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j3" type="prismatic"><parent link="base"/><child link="l3"/>
    <axis xyz="1 0 0"/><limit lower="0" upper="0.2" effort="1" velocity="1"/></joint>
</robot>"#;

#[test]
fn targets_outside_the_limits_put_the_joint_on_its_bound() {
    let model = Model::from_urdf_str(LIMITED, None).unwrap();
    let frames = model.frame_indices(&["l1", "l2", "l3"]).unwrap();
    // l1 turned 1.0 (beyond j1's 0.5), l2 turned 1.3 in all; l3 0.5 along x (beyond 0.2).
    let mut rot = Vec::new();
    for angle in [1.0, 1.3, 0.0] {
        let m = rot_z(angle);
        rot.extend((0..9).map(|i| m[(i / 3, i % 3)]));
    }
    let pos = [
        0.0,
        0.0,
        0.0,
        0.3 * 1.0f64.cos(),
        0.3 * 1.0f64.sin(),
        0.0,
        0.5,
        0.0,
        0.0,
    ];
    let position_weights = [0.0, 0.0, 1.0];
    let orientation_weights = [1.0, 1.0, 0.0];
    let identity = Tf::identity().to_h();
    for initial in [[0.0, 0.0, 0.1], [5.0, -5.0, -1.0]] {
        let problem = IkProblem {
            frames: &frames,
            sequences: 1,
            steps: 1,
            positions: Some(Targets {
                values: &pos,
                weights: &position_weights,
            }),
            orientations: Some(Targets {
                values: &rot,
                weights: &orientation_weights,
            }),
            base_pose: Some(&identity),
            initial_s: Some(&initial),
            initial_base_pose: None,
            options: IkOptions::default(),
        };
        let out = ik::inverse_kinematics_batch(&model, &problem).unwrap();
        // Closed form: j1 on its bound 0.5, j2 makes up the rest of l2's turn, j3 on 0.2.
        assert_eq!(out.s[0], 0.5, "from {initial:?}");
        assert_close(out.s[1], 0.8, 1e-9, "j2");
        assert_eq!(out.s[2], 0.2);
        assert!(out.converged[0]);
        assert_close(out.orientation_residual[0], 0.5, 1e-9, "l1 residual");
        assert!(out.orientation_residual[1] < 1e-9, "l2 residual");
        assert_close(out.position_residual[2], 0.3, 1e-12, "l3 residual");
    }
}

#[test]
fn weight_zero_ignores_a_nan_target_and_joints_without_targets_hold() {
    let model = load_fixture(FIXTURE_66);
    let mut r = rng(11);
    let names = [
        "Pelvis",
        "LeftUpperLeg",
        "LeftLowerLeg",
        "LeftFoot",
        "RightLowerLeg",
        "T8",
        "LeftHand",
    ];
    let frames = model.frame_indices(&names).unwrap();
    let steps = 5;
    let truth = trajectory(&mut r, &model, steps);
    let (mut pos, mut rot) = pose_targets(&model, &frames, &truth);
    let l = frames.len();
    let mut weights = vec![1.0; steps * l];
    // LeftHand (the last frame) is missing at every step: NaN with weight 0.
    for t in 0..steps {
        weights[t * l + l - 1] = 0.0;
        pos[(t * l + l - 1) * 3..(t * l + l) * 3].fill(f64::NAN);
        rot[(t * l + l - 1) * 9..(t * l + l) * 9].fill(f64::NAN);
    }
    let start = truth[0].1.clone();
    let mut problem = full_problem(&frames, (1, steps), (&pos, &rot), &weights);
    problem.initial_s = Some(&start);
    let with_nan = ik::inverse_kinematics_batch(&model, &problem).unwrap();

    // The same without the LeftHand frame.
    let fewer = &frames[..l - 1];
    let strip = |v: &[f64], w: usize| -> Vec<f64> {
        v.chunks(l * w)
            .flat_map(|c| c[..(l - 1) * w].to_vec())
            .collect()
    };
    let (pos2, rot2, weights2) = (strip(&pos, 3), strip(&rot, 9), strip(&weights, 1));
    let mut without = full_problem(fewer, (1, steps), (&pos2, &rot2), &weights2);
    without.initial_s = Some(&start);
    let without = ik::inverse_kinematics_batch(&model, &without).unwrap();
    assert_eq!(with_nan.s, without.s);
    assert_eq!(with_nan.base_pose, without.base_pose);
    for t in 0..steps {
        assert!(with_nan.position_residual[t * l + l - 1].is_nan());
        assert!(with_nan.orientation_residual[t * l + l - 1].is_nan());
        assert!(with_nan.position_residual[t * l..t * l + l - 1]
            .iter()
            .all(|v| v.is_finite()));
    }

    // No target depends on the arms or the head: those joints keep their starting values.
    let n = model.dofs();
    for (j, name) in model.joint_names().iter().enumerate() {
        if ["Shoulder", "Elbow", "Wrist", "Hand", "Head", "T1C7"]
            .iter()
            .any(|k| name.contains(k))
        {
            for t in 0..steps {
                assert_eq!(with_nan.s[t * n + j], start[j], "{name} at step {t}");
            }
        }
    }
}

// ------------------------------------------------------------------------------ joint limits

#[test]
fn joint_limits_are_read_in_the_callers_order() {
    let text = read_fixture(FIXTURE_66);
    let doc = roxmltree::Document::parse(&text).unwrap();
    let from_file = |joint: &str| -> (f64, f64) {
        let node = doc
            .descendants()
            .find(|n| n.has_tag_name("joint") && n.attribute("name") == Some(joint))
            .unwrap();
        let limit = node.children().find(|c| c.has_tag_name("limit")).unwrap();
        let read = |a: &str| limit.attribute(a).unwrap().parse::<f64>().unwrap();
        (read("lower"), read("upper"))
    };
    let mut selection = strings(&JOINTS_31);
    selection.reverse();
    let model = Model::from_urdf_str(&text, Some(&selection)).unwrap();
    assert_eq!(model.joint_limits().len(), 31);
    for (name, limits) in selection.iter().zip(model.joint_limits()) {
        assert_eq!(*limits, from_file(name), "{name}");
    }

    for seed in 0..10 {
        let tree = RandomTree::generate(seed);
        let model = tree.model(Some(&tree.random_selection(&mut rng(seed))));
        for (name, limits) in model.joint_names().iter().zip(model.joint_limits()) {
            let spec = tree.joints.iter().find(|j| &j.name == name).unwrap();
            let want = match spec.kind {
                Kind::Continuous => (f64::NEG_INFINITY, f64::INFINITY),
                _ => (-3.0, 3.0),
            };
            assert_eq!(*limits, want, "{name} ({:?})", spec.kind);
        }
    }
}

fn one_joint(kind: &str, limit: &str) -> String {
    format!(
        "<robot name=\"r\">\n<link name=\"a\"/><link name=\"b\"/>\n<joint name=\"j\" type=\"{kind}\">\n\
         <parent link=\"a\"/><child link=\"b\"/><axis xyz=\"0 0 1\"/>{limit}</joint>\n</robot>"
    )
}

#[test]
fn missing_and_invalid_limits() {
    let unbounded = (f64::NEG_INFINITY, f64::INFINITY);
    let model = Model::from_urdf_str(&one_joint("revolute", ""), None).unwrap();
    assert_eq!(model.joint_limits(), [unbounded]);
    assert!(model
        .warnings()
        .iter()
        .any(|w| w.contains("'j'") && w.contains("<limit>")));
    let model = Model::from_urdf_str(
        &one_joint("continuous", "<limit effort=\"1\" velocity=\"1\"/>"),
        None,
    )
    .unwrap();
    assert_eq!(model.joint_limits(), [unbounded]);
    // URDF 1.0: a <limit> without lower/upper means [0, 0].
    let model =
        Model::from_urdf_str(&one_joint("prismatic", "<limit velocity=\"1\"/>"), None).unwrap();
    assert_eq!(model.joint_limits(), [(0.0, 0.0)]);
    for bad in ["lower=\"1\" upper=\"-1\"", "lower=\"nan\" upper=\"1\""] {
        let text = one_joint(
            "revolute",
            &format!("<limit {bad} effort=\"1\" velocity=\"1\"/>"),
        );
        match Model::from_urdf_str(&text, None) {
            Err(KinError::InvalidLimit { joint, pos, .. }) => {
                assert_eq!(joint, "j");
                assert_eq!(pos.unwrap().line, 3, "{bad}");
            }
            other => panic!("{bad}: expected InvalidLimit, got {other:?}"),
        }
    }
}

// ------------------------------------------------------------------------------ hostile input

#[track_caller]
fn assert_invalid(model: &Model, problem: &IkProblem<'_>, words: &[&str]) {
    match ik::inverse_kinematics_batch(model, problem) {
        Ok(_) => panic!("expected an error mentioning {words:?}"),
        Err(e) => {
            let msg = e.to_string();
            for w in words {
                assert!(msg.contains(w), "{msg:?} does not mention {w:?}");
            }
        }
    }
}

#[test]
fn hostile_inputs_are_errors_not_panics() {
    let model = Model::from_urdf_str(LIMITED, None).unwrap();
    let frames = model.frame_indices(&["l1", "l2"]).unwrap();
    let (s, t, l) = (2, 3, frames.len());
    let pos = vec![0.1; s * t * l * 3];
    let mut rot = Vec::new();
    for _ in 0..s * t * l {
        rot.extend_from_slice(Matrix3::<f64>::identity().transpose().as_slice());
    }
    let ones = vec![1.0; s * t * l];
    let good = full_problem(&frames, (s, t), (&pos, &rot), &ones);
    ik::inverse_kinematics_batch(&model, &good).unwrap();

    let short = &pos[1..];
    assert_invalid(
        &model,
        &IkProblem {
            positions: Some(Targets {
                values: short,
                weights: &ones,
            }),
            ..good
        },
        &["positions", "2 sequences x 3 steps x 2 frames x 3"],
    );
    assert_invalid(
        &model,
        &IkProblem {
            orientations: Some(Targets {
                values: &rot,
                weights: &ones[1..],
            }),
            ..good
        },
        &["orientation_weights"],
    );
    assert_invalid(
        &model,
        &IkProblem {
            positions: None,
            orientations: None,
            ..good
        },
        &["positions, orientations or both"],
    );

    let mut bad = ones.clone();
    bad[7] = -1.0;
    // Flat index 7 = sequence 1, step 0, frame 1 (l2).
    assert_invalid(
        &model,
        &IkProblem {
            positions: Some(Targets {
                values: &pos,
                weights: &bad,
            }),
            ..good
        },
        &["position_weights", "sequence 1, step 0, frame 'l2'", ">= 0"],
    );
    bad[7] = f64::NAN;
    assert_invalid(
        &model,
        &IkProblem {
            positions: Some(Targets {
                values: &pos,
                weights: &bad,
            }),
            ..good
        },
        &["position_weights", "finite"],
    );
    let mut nan = pos.clone();
    nan[3 * 5 + 1] = f64::NAN;
    assert_invalid(
        &model,
        &IkProblem {
            positions: Some(Targets {
                values: &nan,
                weights: &ones,
            }),
            ..good
        },
        &["positions", "sequence 0, step 2, frame 'l2'", "weight 0"],
    );
    for (k, value, reason) in [
        (4, 2.0, "orthonormal"),
        (1, 0.5, "orthonormal"),
        (9 * 3, f64::INFINITY, "not finite"),
    ] {
        let mut r = rot.clone();
        r[k] = value;
        assert_invalid(
            &model,
            &IkProblem {
                orientations: Some(Targets {
                    values: &r,
                    weights: &ones,
                }),
                ..good
            },
            &["orientations", reason],
        );
    }
    let mut reflection = rot.clone();
    for v in &mut reflection[..9] {
        *v = -*v;
    }
    assert_invalid(
        &model,
        &IkProblem {
            orientations: Some(Targets {
                values: &reflection,
                weights: &ones,
            }),
            ..good
        },
        &["orientations", "reflection"],
    );

    let mut base = Vec::new();
    for _ in 0..s * t {
        base.extend_from_slice(&Tf::identity().to_h());
    }
    ik::inverse_kinematics_batch(
        &model,
        &IkProblem {
            base_pose: Some(&base),
            ..good
        },
    )
    .unwrap();
    assert_invalid(
        &model,
        &IkProblem {
            base_pose: Some(&base[1..]),
            ..good
        },
        &["base_pose"],
    );
    let mut sheared = base.clone();
    sheared[16 * 4 + 1] = 0.5;
    assert_invalid(
        &model,
        &IkProblem {
            base_pose: Some(&sheared),
            ..good
        },
        &["base_pose", "sequence 1, step 1", "rigid"],
    );
    let initial_base = &base[..32];
    assert_invalid(
        &model,
        &IkProblem {
            base_pose: Some(&base),
            initial_base_pose: Some(initial_base),
            ..good
        },
        &["initial_base_pose", "not solved"],
    );
    assert_invalid(
        &model,
        &IkProblem {
            initial_base_pose: Some(&sheared[48..80]),
            ..good
        },
        &["initial_base_pose", "sequence 1"],
    );
    let initial = [0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0];
    assert_invalid(
        &model,
        &IkProblem {
            initial_s: Some(&initial),
            ..good
        },
        &["initial_s", "sequence 0"],
    );
    assert_invalid(
        &model,
        &IkProblem {
            initial_s: Some(&initial[1..]),
            ..good
        },
        &["initial_s"],
    );
    assert_invalid(
        &model,
        &IkProblem {
            frames: &[0, 99],
            ..good
        },
        &["#99"],
    );
    for (regularization, tolerance, name) in [
        (-1.0, 0.0, "regularization"),
        (f64::NAN, 0.0, "regularization"),
        (0.0, f64::INFINITY, "tolerance"),
    ] {
        let options = IkOptions {
            regularization,
            tolerance,
            max_iterations: 5,
        };
        assert_invalid(&model, &IkProblem { options, ..good }, &[name]);
    }
    assert_invalid(
        &model,
        &IkProblem {
            sequences: usize::MAX,
            ..good
        },
        &["overflow"],
    );

    // Empty batches and zero iterations are fine.
    let empty =
        ik::inverse_kinematics_batch(&model, &full_problem(&frames, (0, 3), (&[], &[]), &[]))
            .unwrap();
    assert!(empty.s.is_empty() && empty.converged.is_empty());
    let none =
        ik::inverse_kinematics_batch(&model, &full_problem(&frames, (2, 0), (&[], &[]), &[]))
            .unwrap();
    assert!(none.s.is_empty());
    let start = [0.1, 0.2, 0.05, 0.1, 0.2, 0.05];
    let idle = IkProblem {
        initial_s: Some(&start),
        options: IkOptions {
            max_iterations: 0,
            ..IkOptions::default()
        },
        ..good
    };
    let out = ik::inverse_kinematics_batch(&model, &idle).unwrap();
    assert_eq!(out.s[..3], start[..3]);
    assert!(out.iterations.iter().all(|&i| i == 0) && !out.converged[0]);

    // Absurd but finite numbers: no panic, and joints stay within their limits.
    let huge = vec![1e300; pos.len()];
    let heavy = vec![1e300; ones.len()];
    for (p, w) in [(&huge, &ones), (&pos, &heavy)] {
        let problem = IkProblem {
            positions: Some(Targets {
                values: p,
                weights: w,
            }),
            ..good
        };
        let out = ik::inverse_kinematics_batch(&model, &problem).unwrap();
        for q in out.s.chunks(3) {
            assert!(
                q[0].abs() <= 0.5 && q[1].abs() <= 2.0 && (0.0..=0.2).contains(&q[2]),
                "{q:?}"
            );
        }
    }
}
