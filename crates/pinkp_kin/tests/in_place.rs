//! `batch::poses_and_jacobians_into`: the in-place, one-pass path gives exactly the numbers of
//! the per-state algorithms and of the allocating batch functions, on any thread count, and
//! refuses output arrays of the wrong length.

mod common;

use common::*;
use pinkp_kin::batch::{self, Inputs};
use pinkp_kin::{forward_kinematics, frame_jacobian, frame_pose, Data, KinError, Model, Pose};

/// More states than one block of the batch driver, so that several blocks (and threads) run.
const STATES: usize = 300;

fn model_and_batch() -> (Model, Vec<usize>, Batch) {
    let model = Model::from_urdf_file(FIXTURE_66, Some(&strings(&JOINTS_31))).unwrap();
    let frames = model
        .frame_indices(&[
            "Pelvis",
            "LeftForeArm",
            "RightForeArm",
            "LeftLowerLeg",
            "RightLowerLeg",
        ])
        .unwrap();
    let mut r = rng(7);
    let states: Vec<State> = (0..STATES)
        .map(|_| State::random(&mut r, model.dofs()))
        .collect();
    (model, frames, Batch::of(&states))
}

/// Poses and Jacobians state by state with the core algorithms.
fn per_state_reference(model: &Model, frames: &[usize], b: &Batch) -> (Vec<f64>, Vec<f64>) {
    let (n, size) = (model.dofs(), 6 * (6 + model.dofs()));
    let mut data = Data::new(model);
    let (mut poses, mut jacobians) = (Vec::new(), Vec::new());
    for i in 0..STATES {
        let base = Pose::from_homogeneous(&b.base_pose[16 * i..16 * (i + 1)]);
        forward_kinematics(model, &mut data, &base, &b.s[i * n..(i + 1) * n]);
        for &f in frames {
            let mut h = [0.0; 16];
            frame_pose(model, &data, f).write_homogeneous(&mut h);
            poses.extend_from_slice(&h);
            let mut j = vec![0.0; size];
            frame_jacobian(model, &data, f, &mut j);
            jacobians.extend_from_slice(&j);
        }
    }
    (poses, jacobians)
}

/// Output arrays full of NaN, so that every number read back was written by the call.
fn into(model: &Model, frames: &[usize], inputs: &Inputs<'_>) -> (Vec<f64>, Vec<f64>) {
    let l = frames.len();
    let mut poses = vec![f64::NAN; STATES * l * 16];
    let mut jacobians = vec![f64::NAN; STATES * l * 6 * (6 + model.dofs())];
    batch::poses_and_jacobians_into(
        model,
        frames,
        inputs,
        Some(&mut poses),
        Some(&mut jacobians),
    )
    .unwrap();
    (poses, jacobians)
}

fn with_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

#[test]
fn in_place_equals_per_state_and_allocating_results_on_any_thread_count() {
    let (model, frames, b) = model_and_batch();
    let inputs = b.inputs();
    let (poses, jacobians) = per_state_reference(&model, &frames, &b);
    for threads in [1, 2, 3] {
        let got = with_threads(threads, || into(&model, &frames, &inputs));
        assert_eq!(got.0, poses, "poses, {threads} threads");
        assert_eq!(got.1, jacobians, "jacobians, {threads} threads");
    }
    let fk = batch::forward_kinematics_batch(&model, &frames, &inputs).unwrap();
    let jac = batch::jacobians_batch(&model, &frames, &inputs).unwrap();
    assert_eq!(fk, poses);
    assert_eq!(jac, jacobians);

    // One output alone is the same numbers.
    let mut only = vec![f64::NAN; poses.len()];
    batch::poses_and_jacobians_into(&model, &frames, &inputs, Some(&mut only), None).unwrap();
    assert_eq!(only, poses);
}

#[test]
fn wrong_output_lengths_are_shape_errors_naming_the_output() {
    let (model, frames, b) = model_and_batch();
    let inputs = b.inputs();
    let l = frames.len();
    let mut short = vec![0.0; STATES * l * 16 - 1];
    let e = batch::poses_and_jacobians_into(&model, &frames, &inputs, Some(&mut short), None)
        .unwrap_err();
    assert!(matches!(e, KinError::Shape { name: "poses", .. }), "{e}");
    let mut long = vec![0.0; STATES * l * 6 * (6 + model.dofs()) + 1];
    let e = batch::poses_and_jacobians_into(&model, &frames, &inputs, None, Some(&mut long))
        .unwrap_err();
    assert!(
        matches!(
            e,
            KinError::Shape {
                name: "jacobians",
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn a_bad_state_is_reported_on_any_thread_count() {
    let (model, frames, mut b) = model_and_batch();
    b.s[250 * model.dofs() + 3] = f64::NAN;
    for threads in [1, 2] {
        let e = with_threads(threads, || {
            batch::poses_and_jacobians_into(&model, &frames, &b.inputs(), None, None)
        })
        .unwrap_err();
        assert!(
            matches!(
                e,
                KinError::NonFinite {
                    name: "s",
                    state: 250
                }
            ),
            "{threads} threads: {e}"
        );
    }
}
