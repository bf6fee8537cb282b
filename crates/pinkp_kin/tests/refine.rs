//! The refiner's per-mask-pattern programs: a pattern change reuses or builds the right
//! program (the same solutions as a fresh refiner), and the variables no measured component
//! depends on are decided in closed form.

mod common;

use common::{random_base, rng, strings, FIXTURE_66, JOINTS_31};
use pinkp_kin::refine::{LinkMeasurement, RefineOptions, RefineStatus, Refiner};
use pinkp_kin::{forward_kinematics, forward_velocity, frame_twist, Data, Model, Pose};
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
