//! The refiner's per-mask-pattern programs: a pattern change reuses or builds the right
//! program (the same solutions as a fresh refiner), and the variables no measured component
//! depends on are decided in closed form.

mod common;

use common::{random_base, rng, strings, FIXTURE_66, JOINTS_31};
use pinkp_kin::refine::{LinkMeasurement, RefineOptions, RefineStatus, Refiner};
use pinkp_kin::{forward_kinematics, forward_velocity, frame_pose, frame_twist, Data, Model, Pose};
use rand::Rng;

const LINKS: [&str; 4] = [
    "LeftForeArm",
    "RightForeArm",
    "LeftLowerLeg",
    "RightLowerLeg",
];
const ANGULAR: [f64; 6] = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0];

struct Problem {
    pose: Pose,
    twist: Vec<f64>,
    s: Vec<f64>,
    sdot: Vec<f64>,
    measured: Vec<f64>,
}

fn model() -> (Model, Vec<usize>) {
    let model = Model::from_urdf_file(FIXTURE_66, Some(&strings(&JOINTS_31))).unwrap();
    let frames = model.frame_indices(&LINKS).unwrap();
    (model, frames)
}

/// A prediction inside the limits (some joints on a limit, as a limit-projected prediction
/// gives) and measured twists `spread` rad/s (m/s) per component off the predicted ones.
fn problem(model: &Model, frames: &[usize], seed: u64, spread: f64) -> Problem {
    let mut r = rng(seed);
    let n = model.dofs();
    let s: Vec<f64> = model
        .joint_limits()
        .iter()
        .map(|&(lo, hi)| match r.random_range(0..4) {
            0 => lo,
            1 => hi,
            _ => lo + (hi - lo) * r.random_range(0.05..0.95),
        })
        .collect();
    let sdot: Vec<f64> = (0..n).map(|_| r.random_range(-1.0..1.0)).collect();
    let pose = Pose::from_homogeneous(&random_base(&mut r).to_h());
    let twist: Vec<f64> = (0..6).map(|_| r.random_range(-1.0..1.0)).collect();
    let mut data = Data::new(model);
    forward_kinematics(model, &mut data, &pose, &s);
    forward_velocity(model, &mut data, &twist, &sdot);
    let mut measured = vec![0.0; 6 * frames.len()];
    for (i, &f) in frames.iter().enumerate() {
        frame_twist(model, &data, f).write(&mut measured[6 * i..6 * i + 6]);
    }
    for m in &mut measured {
        *m += spread * r.random_range(-1.0..1.0);
    }
    Problem {
        pose,
        twist,
        s,
        sdot,
        measured,
    }
}

fn solve(refiner: &mut Refiner, model: &Model, p: &Problem, mask: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let (mut s, mut sdot) = (p.s.clone(), p.sdot.clone());
    let status = refiner
        .refine(
            model,
            &p.pose,
            &p.twist,
            &mut s,
            &mut sdot,
            &LinkMeasurement {
                twist: &p.measured,
                mask,
                rotation: &[],
                rotation_mask: &[],
            },
        )
        .unwrap();
    assert_eq!(status, RefineStatus::Solved);
    (s, sdot)
}

fn options(model: &Model, relinearizations: usize) -> RefineOptions {
    let mut options = RefineOptions::uniform(model.dofs(), LINKS.len(), 0.01);
    options.relinearizations = relinearizations;
    options
}

#[test]
fn a_mask_pattern_change_gives_a_fresh_refiners_solution() {
    let (model, frames) = model();
    let angular: Vec<f64> = ANGULAR.repeat(4);
    let full = vec![1.0; 24];
    let mut one_unmeasured = angular.clone();
    one_unmeasured[6..12].fill(0.0);
    let mut weighted = full.clone();
    weighted[0] = 0.5; // a nonzero weight keeps its value, not only its row
    let mut linear_only = vec![0.0; 24];
    linear_only[18..21].fill(1.0);
    let mut partial = angular.clone();
    partial[15] = 0.0;
    // More patterns than a refiner keeps, and back: built, evicted and rebuilt.
    let masks = [
        &angular,
        &full,
        &angular,
        &one_unmeasured,
        &weighted,
        &linear_only,
        &partial,
        &angular,
        &full,
        &partial,
    ];
    for relinearizations in [0, 2] {
        let mut refiner = Refiner::new(&model, &frames, options(&model, relinearizations)).unwrap();
        for (k, mask) in masks.iter().enumerate() {
            let p = problem(
                &model,
                &frames,
                10 + k as u64,
                if k % 2 == 0 { 0.5 } else { 0.1 },
            );
            let got = solve(&mut refiner, &model, &p, mask);
            let mut fresh =
                Refiner::new(&model, &frames, options(&model, relinearizations)).unwrap();
            let want = solve(&mut fresh, &model, &p, mask);
            assert_eq!(got, want, "mask {k}, relinearizations {relinearizations}");
            assert!(refiner.iterations() > 0);
        }
    }
}

#[test]
fn nothing_measured_clips_the_prediction_without_a_solve() {
    let (model, frames) = model();
    let mut refiner = Refiner::new(&model, &frames, options(&model, 0)).unwrap();
    let mut p = problem(&model, &frames, 3, 0.5);
    p.s.iter_mut().step_by(3).for_each(|s| *s += 5.0); // beyond the upper limits
    let (s, sdot) = solve(&mut refiner, &model, &p, &[0.0; 24]);
    assert_eq!(refiner.iterations(), 0);
    assert_eq!(sdot, p.sdot);
    for ((&got, &predicted), &(lo, hi)) in s.iter().zip(&p.s).zip(model.joint_limits()) {
        assert_eq!(got, predicted.clamp(lo, hi));
    }
}

#[test]
fn angular_velocities_leave_the_last_joint_of_a_chain_at_its_clipped_prediction() {
    // The frame's angular velocity does not depend on the position of the joint that carries
    // it, so that position is clipped, not solved for, while its velocity is refined.
    let (model, frames) = model();
    let names = model.joint_names();
    let knee = names.iter().position(|j| j == "jLeftKnee_rotz").unwrap();
    let hip = names.iter().position(|j| j == "jLeftHip_rotx").unwrap();
    let mut refiner = Refiner::new(&model, &frames, options(&model, 0)).unwrap();
    let mut p = problem(&model, &frames, 4, 1.0);
    let (lo, _) = model.joint_limits()[knee];
    p.s[knee] = lo - 0.1;
    let (s, sdot) = solve(&mut refiner, &model, &p, &ANGULAR.repeat(4));
    assert_eq!(s[knee], lo);
    assert_ne!(sdot[knee], p.sdot[knee]);
    assert_ne!(s[hip], p.s[hip]);
}

#[test]
fn a_part_whose_cones_hold_at_the_prediction_stays_there() {
    // The legs share no joint with the arms or each other: measured as predicted (within
    // ε), they keep the prediction exactly, even with joints on their limits, while the arms,
    // measured far off, are refined.
    let (model, frames) = model();
    let names = model.joint_names();
    let leg = |j: &str| j.contains("Hip") || j.contains("Knee");
    for mask in [ANGULAR.repeat(4), vec![1.0; 24]] {
        let mut refiner = Refiner::new(&model, &frames, options(&model, 1)).unwrap();
        let mut p = problem(&model, &frames, 5, 0.0);
        p.measured[..12].iter_mut().for_each(|m| *m += 0.5);
        p.measured[12..].iter_mut().for_each(|m| *m += 0.02);
        let (s, sdot) = solve(&mut refiner, &model, &p, &mask);
        assert!(refiner.iterations() > 0);
        for (j, name) in names.iter().enumerate() {
            if leg(name) {
                assert_eq!((s[j], sdot[j]), (p.s[j], p.sdot[j]), "{name}");
            }
        }
        let arm = names
            .iter()
            .position(|j| j == "jLeftShoulder_roty")
            .unwrap();
        assert_ne!(sdot[arm], p.sdot[arm]);
    }
}

/// Joints the 31-joint network does not predict between the pelvis and the refinement links:
/// the spine, the shoulder girdles, the elbows' and knees' third axes.
const CONTEXT: [&str; 12] = [
    "jL5S1_rotx",
    "jL4L3_roty",
    "jL1T12_roty",
    "jT9T8_roty",
    "jL4L3_rotx",
    "jRightC7Shoulder_rotx",
    "jLeftC7Shoulder_rotx",
    "jRightC7Shoulder_rotz",
    "jLeftC7Shoulder_rotz",
    "jRightElbow_rotx",
    "jLeftElbow_rotx",
    "jLeftKnee_rotx",
];

/// The 31 joints followed by [`CONTEXT`], the other joints held at zero.
fn context_model() -> Model {
    let names: Vec<&str> = JOINTS_31.iter().chain(&CONTEXT).copied().collect();
    Model::from_urdf_file(FIXTURE_66, Some(&strings(&names))).unwrap()
}

/// The measured angular velocities and world rotations of the refinement links of `model`
/// at `(s, sdot)`.
fn measure(model: &Model, pose: &Pose, twist: &[f64], s: &[f64], sdot: &[f64]) -> [Vec<f64>; 2] {
    let frames = model.frame_indices(&LINKS).unwrap();
    let mut data = Data::new(model);
    forward_kinematics(model, &mut data, pose, s);
    forward_velocity(model, &mut data, twist, sdot);
    let (mut measured, mut rotation) = (vec![0.0; 6 * frames.len()], Vec::new());
    for (i, &f) in frames.iter().enumerate() {
        frame_twist(model, &data, f).write(&mut measured[6 * i..6 * i + 6]);
        let r = frame_pose(model, &data, f).rot;
        rotation.extend((0..9).map(|k| r[(k / 3, k % 3)]));
    }
    [measured, rotation]
}

#[test]
fn context_joints_start_at_their_prior_and_are_dropped() {
    let model = context_model();
    let n = JOINTS_31.len();
    let frames = model.frame_indices(&LINKS).unwrap();
    let p = problem(&model, &frames, 7, 0.3);
    let prior: Vec<f64> = (0..CONTEXT.len()).map(|i| 0.02 * i as f64 - 0.1).collect();
    let mask = ANGULAR.repeat(LINKS.len());
    // The caller's 31 joints with the context at its prior, at rest...
    let mut options = options(&model, 1);
    options.context_prior = prior.clone();
    let mut with_context = Refiner::new(&model, &frames, options).unwrap();
    let short = Problem {
        s: p.s[..n].to_vec(),
        sdot: p.sdot[..n].to_vec(),
        ..p
    };
    let (s, sdot) = solve(&mut with_context, &model, &short, &mask);
    assert_eq!((s.len(), sdot.len()), (n, n));
    // ...are the first 31 of the whole model's refinement from there.
    let mut all = Refiner::new(&model, &frames, self::options(&model, 1)).unwrap();
    let whole = Problem {
        s: [&short.s[..], &prior].concat(),
        sdot: [&short.sdot[..], &vec![0.0; CONTEXT.len()]].concat(),
        ..short
    };
    let (s_all, sdot_all) = solve(&mut all, &model, &whole, &mask);
    for (a, b) in s
        .iter()
        .chain(&sdot)
        .zip(s_all[..n].iter().chain(&sdot_all[..n]))
    {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }
    // The context moved: the refinement solved it, not only the caller's joints.
    assert!(s_all[n..]
        .iter()
        .zip(&prior)
        .any(|(a, b)| (a - b).abs() > 1e-3));
    // The caller gives the predicted joints only.
    let mut long = whole.s.clone();
    let status = with_context.refine(
        &model,
        &whole.pose,
        &whole.twist,
        &mut long,
        &mut whole.sdot.clone(),
        &LinkMeasurement {
            twist: &whole.measured,
            mask: &mask,
            rotation: &[],
            rotation_mask: &[],
        },
    );
    assert!(status.is_err());
}

#[test]
fn context_joints_keep_a_bent_spine_out_of_the_predicted_joints() {
    // The person bends the joints the network does not predict; the IMUs measure the links'
    // rotations and angular velocities of that motion, and the prediction of the predicted
    // joints is exact. A model that holds the others at the prior must explain the
    // measurement with the predicted joints and moves them away from the truth; one that
    // solves them as context joints shares the correction and stays nearer.
    let model = context_model();
    let held = Model::from_urdf_file(FIXTURE_66, Some(&strings(&JOINTS_31))).unwrap();
    let n = JOINTS_31.len();
    let mut r = rng(11);
    let limits = model.joint_limits();
    // The predicted joints anywhere in the middle of their range, the others bent by up to
    // 0.2 rad from the prior (zero).
    let truth: Vec<f64> = limits
        .iter()
        .enumerate()
        .map(|(j, &(lo, hi))| {
            let q = if j < n {
                0.5 * (lo + hi) + 0.3 * (hi - lo) * r.random_range(-0.5..0.5)
            } else {
                r.random_range(-0.2..0.2)
            };
            q.clamp(lo, hi)
        })
        .collect();
    let truth_v: Vec<f64> = (0..model.dofs())
        .map(|_| r.random_range(-0.5..0.5))
        .collect();
    let pose = Pose::from_homogeneous(&random_base(&mut r).to_h());
    let twist: Vec<f64> = (0..6).map(|_| r.random_range(-0.5..0.5)).collect();
    let [measured, rotation] = measure(&model, &pose, &twist, &truth, &truth_v);
    let mask = ANGULAR.repeat(LINKS.len());
    let rotation_mask = [1.0; 4];
    let measurement = LinkMeasurement {
        twist: &measured,
        mask: &mask,
        rotation: &rotation,
        rotation_mask: &rotation_mask,
    };
    // The prediction: the truth's predicted joints, exact.
    let (s0, v0) = (truth[..n].to_vec(), truth_v[..n].to_vec());
    let error = |s: &[f64]| -> f64 {
        let sum: f64 = s.iter().zip(&truth).map(|(a, b)| (a - b).powi(2)).sum();
        (sum / n as f64).sqrt()
    };
    let refined = |m: &Model, prior: Vec<f64>| {
        let frames = m.frame_indices(&LINKS).unwrap();
        let mut options = RefineOptions::uniform(m.dofs(), LINKS.len(), 0.01);
        options.context_prior = prior;
        let mut refiner = Refiner::new(m, &frames, options).unwrap();
        let (mut s, mut sdot) = (s0.clone(), v0.clone());
        let status = refiner
            .refine(m, &pose, &twist, &mut s, &mut sdot, &measurement)
            .unwrap();
        assert_eq!(status, RefineStatus::Solved);
        s
    };
    let held_error = error(&refined(&held, Vec::new()));
    let context_error = error(&refined(&model, vec![0.0; CONTEXT.len()]));
    // Seeds 11-14: the context joints take 40-51 % of the pull off the predicted joints.
    assert!(
        context_error < 0.7 * held_error,
        "context {context_error} vs held {held_error}"
    );
    assert!(
        held_error > 0.01,
        "the bent spine pulls the held model: {held_error}"
    );
}

#[test]
fn a_context_prior_must_leave_the_caller_a_joint_and_be_finite() {
    let (model, frames) = model();
    let mut options = options(&model, 0);
    options.context_prior = vec![0.0; model.dofs()];
    assert!(Refiner::new(&model, &frames, options.clone()).is_err());
    options.context_prior = vec![f64::NAN];
    assert!(Refiner::new(&model, &frames, options).is_err());
}
