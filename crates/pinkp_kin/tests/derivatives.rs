//! Every analytic derivative of the crate against central finite differences, on the three real
//! fixtures and on random trees with random joint selections.

mod common;

use common::*;
use nalgebra::{Matrix3, Vector3};
use pinkp_kin::batch::{self, Inputs};
use pinkp_kin::Model;

const H: f64 = 1e-6;
const TOL: f64 = 1e-6;
/// Random trees and states per model for the derivative checks.
const TREES: u64 = 12;
const STATES: usize = 3;

fn fk(model: &Model, frames: &[usize], inputs: &Inputs<'_>) -> Vec<f64> {
    batch::forward_kinematics_batch(model, frames, inputs).unwrap()
}

fn twists(model: &Model, frames: &[usize], inputs: &Inputs<'_>) -> Vec<f64> {
    batch::twists_batch(model, frames, inputs).unwrap()
}

fn perturb_s(st: &State, j: usize, d: f64) -> State {
    let mut out = st.clone();
    out.s[j] += d;
    out
}

fn perturb_sdot(st: &State, j: usize, d: f64) -> State {
    let mut out = st.clone();
    out.sdot[j] += d;
    out
}

/// Base perturbations: `j < 3` translates the base origin along world axis j; `3 <= j < 6`
/// rotates the base by `exp([d e_{j-3}]x)` in the world, about the base origin.
fn perturb_base(st: &State, j: usize, d: f64) -> State {
    let mut out = st.clone();
    if j < 3 {
        out.base.pos[j] += d;
    } else {
        let mut w = Vector3::zeros();
        w[j - 3] = d;
        out.base.rot = exp_so3(&w) * st.base.rot;
    }
    out
}

/// The state at time `t` of a trajectory through `st` at t = 0: joints with constant
/// acceleration, base origin with constant acceleration, base rotation
/// `R(t) = exp([ω0 t]x) exp([½ α t²]x) R0`, whose world angular velocity is
/// `ω(t) = ω0 + exp([ω0 t]x) α t` (so `ω(0) = ω0`, `ω̇(0) = α`) even when `ω0` and `α` are not
/// parallel.
fn trajectory(st: &State, t: f64) -> State {
    let v0 = Vector3::new(st.base_twist[0], st.base_twist[1], st.base_twist[2]);
    let w0 = Vector3::new(st.base_twist[3], st.base_twist[4], st.base_twist[5]);
    let a0 = Vector3::new(
        st.base_acceleration[0],
        st.base_acceleration[1],
        st.base_acceleration[2],
    );
    let alpha = Vector3::new(
        st.base_acceleration[3],
        st.base_acceleration[4],
        st.base_acceleration[5],
    );
    let turn = exp_so3(&(w0 * t));
    let mut out = st.clone();
    out.base.pos = st.base.pos + v0 * t + a0 * (0.5 * t * t);
    out.base.rot = turn * exp_so3(&(alpha * (0.5 * t * t))) * st.base.rot;
    let v = v0 + a0 * t;
    let w = w0 + turn * alpha * t;
    out.base_twist = [v.x, v.y, v.z, w.x, w.y, w.z];
    for k in 0..st.s.len() {
        out.s[k] = st.s[k] + st.sdot[k] * t + 0.5 * st.sddot[k] * t * t;
        out.sdot[k] = st.sdot[k] + st.sddot[k] * t;
    }
    out
}

fn rot_of(pose16: &[f64]) -> Matrix3<f64> {
    Tf::from_h(pose16).rot
}

/// `(dp, dR)` of frame `f` from the derivative of a FK output (L x 16).
fn split_pose_derivative(d: &[f64], f: usize) -> (Vector3<f64>, Matrix3<f64>) {
    let m = &d[16 * f..16 * (f + 1)];
    (Vector3::new(m[3], m[7], m[11]), rot_of(m))
}

#[test]
fn pose_derivatives_match_finite_differences_of_fk() {
    for case in cases(TREES, STATES) {
        let (model, frames, n) = (&case.model, &case.frames, case.model.dofs());
        let l = frames.len();
        for (si, st) in case.states.iter().enumerate() {
            let fd = central_differences(st, n, H, perturb_s, |i| fk(model, frames, i));
            let batch = Batch::of(std::slice::from_ref(st));
            let (dp, drot) = batch::pose_derivatives_batch(model, frames, &batch.inputs()).unwrap();
            assert_eq!(dp.len(), l * 3 * n);
            assert_eq!(drot.len(), l * 9 * n);
            for f in 0..l {
                for (k, fdk) in fd.iter().enumerate() {
                    let (fd_p, fd_r) = split_pose_derivative(fdk, f);
                    let what =
                        |q: &str| format!("{}, state {si}, frame #{f}, dof {k}: {q}", case.name);
                    for i in 0..3 {
                        assert_close(dp[(f * 3 + i) * n + k], fd_p[i], TOL, &what("dp"));
                    }
                    for r in 0..3 {
                        for c in 0..3 {
                            let got = drot[(f * 9 + 3 * r + c) * n + k];
                            assert_close(got, fd_r[(r, c)], TOL, &what("dR (row-major)"));
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn jacobian_joint_columns_match_finite_differences_of_fk() {
    for case in cases(TREES, STATES) {
        let (model, frames, n) = (&case.model, &case.frames, case.model.dofs());
        let cols = 6 + n;
        for (si, st) in case.states.iter().enumerate() {
            let fd = central_differences(st, n, H, perturb_s, |i| fk(model, frames, i));
            let batch = Batch::of(std::slice::from_ref(st));
            let jac = batch::jacobians_batch(model, frames, &batch.inputs()).unwrap();
            let poses = fk(model, frames, &batch.inputs());
            assert_eq!(jac.len(), frames.len() * 6 * cols);
            for f in 0..frames.len() {
                let rot = rot_of(&poses[16 * f..]);
                let j = &jac[f * 6 * cols..(f + 1) * 6 * cols];
                for (k, fdk) in fd.iter().enumerate() {
                    let (fd_p, fd_r) = split_pose_derivative(fdk, f);
                    let fd_w = vee(&(fd_r * rot.transpose()));
                    let what =
                        |q: &str| format!("{}, state {si}, frame #{f}, joint {k}: {q}", case.name);
                    for i in 0..3 {
                        assert_close(j[i * cols + 6 + k], fd_p[i], TOL, &what("linear"));
                        assert_close(j[(3 + i) * cols + 6 + k], fd_w[i], TOL, &what("angular"));
                    }
                }
            }
        }
    }
}

#[test]
fn jacobian_base_columns_match_finite_differences_of_base_motion() {
    for case in cases(TREES, STATES) {
        let (model, frames, n) = (&case.model, &case.frames, case.model.dofs());
        let cols = 6 + n;
        for (si, st) in case.states.iter().enumerate() {
            let fd = central_differences(st, 6, H, perturb_base, |i| fk(model, frames, i));
            let batch = Batch::of(std::slice::from_ref(st));
            let jac = batch::jacobians_batch(model, frames, &batch.inputs()).unwrap();
            let poses = fk(model, frames, &batch.inputs());
            for f in 0..frames.len() {
                let rot = rot_of(&poses[16 * f..]);
                let j = &jac[f * 6 * cols..(f + 1) * 6 * cols];
                for (k, fdk) in fd.iter().enumerate() {
                    let (fd_p, fd_r) = split_pose_derivative(fdk, f);
                    let fd_w = vee(&(fd_r * rot.transpose()));
                    let what =
                        |q: &str| format!("{}, state {si}, frame #{f}, base {k}: {q}", case.name);
                    for i in 0..3 {
                        assert_close(j[i * cols + k], fd_p[i], TOL, &what("linear"));
                        assert_close(j[(3 + i) * cols + k], fd_w[i], TOL, &what("angular"));
                    }
                }
            }
        }
    }
}

#[test]
fn twists_equal_jacobian_times_nu() {
    for case in cases(TREES, STATES) {
        let (model, frames, n) = (&case.model, &case.frames, case.model.dofs());
        let cols = 6 + n;
        let batch = Batch::of(&case.states);
        let jac = batch::jacobians_batch(model, frames, &batch.inputs()).unwrap();
        let v = twists(model, frames, &batch.inputs());
        let l = frames.len();
        assert_eq!(v.len(), case.states.len() * l * 6);
        for (si, st) in case.states.iter().enumerate() {
            let nu = st.nu();
            for f in 0..l {
                let j = &jac[(si * l + f) * 6 * cols..];
                for r in 0..6 {
                    let want: f64 = (0..cols).map(|c| j[r * cols + c] * nu[c]).sum();
                    let got = v[(si * l + f) * 6 + r];
                    let what = format!("{}, state {si}, frame #{f}, row {r}", case.name);
                    assert_close(got, want, 1e-12, &what);
                }
            }
        }
    }
}

#[test]
fn twists_match_time_derivatives_of_poses() {
    for case in cases(TREES, STATES) {
        let (model, frames) = (&case.model, &case.frames);
        for (si, st) in case.states.iter().enumerate() {
            let fd = central_differences(
                st,
                1,
                H,
                |s, _, t| trajectory(s, t),
                |i| fk(model, frames, i),
            );
            let batch = Batch::of(std::slice::from_ref(st));
            let v = twists(model, frames, &batch.inputs());
            let poses = fk(model, frames, &batch.inputs());
            for f in 0..frames.len() {
                let (fd_p, fd_r) = split_pose_derivative(&fd[0], f);
                let fd_w = vee(&(fd_r * rot_of(&poses[16 * f..]).transpose()));
                let what = |q: &str| format!("{}, state {si}, frame #{f}: {q}", case.name);
                for i in 0..3 {
                    assert_close(v[6 * f + i], fd_p[i], TOL, &what("linear velocity"));
                    assert_close(v[6 * f + 3 + i], fd_w[i], TOL, &what("angular velocity"));
                }
            }
        }
    }
}

#[test]
fn twist_derivatives_match_finite_differences() {
    for case in cases(TREES, STATES) {
        let (model, frames, n) = (&case.model, &case.frames, case.model.dofs());
        let cols = 6 + n;
        let l = frames.len();
        for (si, st) in case.states.iter().enumerate() {
            let fd_s = central_differences(st, n, H, perturb_s, |i| twists(model, frames, i));
            let fd_sdot = central_differences(st, n, H, perturb_sdot, |i| twists(model, frames, i));
            let batch = Batch::of(std::slice::from_ref(st));
            let (dv_ds, dv_dsdot) =
                batch::twist_derivatives_batch(model, frames, &batch.inputs()).unwrap();
            let jac = batch::jacobians_batch(model, frames, &batch.inputs()).unwrap();
            assert_eq!(dv_ds.len(), l * 6 * n);
            assert_eq!(dv_dsdot.len(), l * 6 * n);
            for f in 0..l {
                for k in 0..n {
                    for r in 0..6 {
                        let what = |q: &str| {
                            format!(
                                "{}, state {si}, frame #{f}, dof {k}, row {r}: {q}",
                                case.name
                            )
                        };
                        let idx = (f * 6 + r) * n + k;
                        assert_close(dv_ds[idx], fd_s[k][6 * f + r], TOL, &what("dv/ds"));
                        assert_close(dv_dsdot[idx], fd_sdot[k][6 * f + r], TOL, &what("dv/dsdot"));
                        // The twist is linear in ṡ with the Jacobian's joint columns as slope.
                        let jcol = jac[(f * 6 + r) * cols + 6 + k];
                        assert_close(dv_dsdot[idx], jcol, 1e-12, &what("dv/dsdot = J"));
                    }
                }
            }
        }
    }
}

#[test]
fn classical_accelerations_match_time_derivatives_of_twists() {
    for case in cases(TREES, STATES) {
        let (model, frames) = (&case.model, &case.frames);
        let mut states = case.states.clone();
        // Also a base with zero angular velocity, and one turning about the axis of its angular
        // acceleration (the two simple special cases of the trajectory).
        let mut still = states[0].clone();
        still.base_twist[3..].fill(0.0);
        states.push(still);
        let mut parallel = states[0].clone();
        for (a, w) in parallel.base_acceleration[3..]
            .iter_mut()
            .zip(&states[0].base_twist[3..])
        {
            *a = -0.7 * w;
        }
        states.push(parallel);
        for (si, st) in states.iter().enumerate() {
            let fd = central_differences(
                st,
                1,
                H,
                |s, _, t| trajectory(s, t),
                |i| twists(model, frames, i),
            );
            let batch = Batch::of(std::slice::from_ref(st));
            let acc = batch::classical_accelerations_batch(model, frames, &batch.inputs()).unwrap();
            assert_eq!(acc.len(), frames.len() * 6);
            for f in 0..frames.len() {
                for r in 0..6 {
                    let what = format!("{}, state {si}, frame #{f}, row {r}", case.name);
                    assert_close(acc[6 * f + r], fd[0][6 * f + r], TOL, &what);
                }
            }
        }
    }
}

#[test]
fn poses_vjp_equals_transposed_pose_derivatives() {
    for case in cases(TREES, STATES) {
        let (model, frames, n) = (&case.model, &case.frames, case.model.dofs());
        let (count, l) = (case.states.len(), frames.len());
        let mut r = rng(77);
        let g_p = random_values(&mut r, count * l * 3, 1.0);
        let g_r = random_values(&mut r, count * l * 9, 1.0);
        let batch = Batch::of(&case.states);
        let (dp, drot) = batch::pose_derivatives_batch(model, frames, &batch.inputs()).unwrap();
        let grad = batch::poses_vjp_batch(model, frames, &batch.inputs(), &g_p, &g_r).unwrap();
        assert_eq!(grad.len(), count * n);
        for si in 0..count {
            for k in 0..n {
                let mut want = 0.0;
                for f in 0..l {
                    for i in 0..3 {
                        want += dp[((si * l + f) * 3 + i) * n + k] * g_p[(si * l + f) * 3 + i];
                    }
                    for i in 0..9 {
                        want += drot[((si * l + f) * 9 + i) * n + k] * g_r[(si * l + f) * 9 + i];
                    }
                }
                let what = format!("{}, state {si}, dof {k}", case.name);
                assert_close(grad[si * n + k], want, 1e-10, &what);
            }
        }
    }
}

#[test]
fn twists_vjp_equals_transposed_twist_derivatives() {
    for case in cases(TREES, STATES) {
        let (model, frames, n) = (&case.model, &case.frames, case.model.dofs());
        let (count, l) = (case.states.len(), frames.len());
        let mut r = rng(78);
        let g = random_values(&mut r, count * l * 6, 1.0);
        let batch = Batch::of(&case.states);
        let (dv_ds, dv_dsdot) =
            batch::twist_derivatives_batch(model, frames, &batch.inputs()).unwrap();
        let (gs, gsdot) = batch::twists_vjp_batch(model, frames, &batch.inputs(), &g).unwrap();
        assert_eq!(gs.len(), count * n);
        assert_eq!(gsdot.len(), count * n);
        for si in 0..count {
            for k in 0..n {
                let (mut want_s, mut want_sdot) = (0.0, 0.0);
                for f in 0..l {
                    for i in 0..6 {
                        let row = ((si * l + f) * 6 + i) * n + k;
                        want_s += dv_ds[row] * g[(si * l + f) * 6 + i];
                        want_sdot += dv_dsdot[row] * g[(si * l + f) * 6 + i];
                    }
                }
                let what = |q: &str| format!("{}, state {si}, dof {k}: {q}", case.name);
                assert_close(gs[si * n + k], want_s, 1e-10, &what("grad s"));
                assert_close(gsdot[si * n + k], want_sdot, 1e-10, &what("grad sdot"));
            }
        }
    }
}

/// A batch of many states gives what each state gives alone (parallel chunking, indexing), and
/// the per-state functions of the crate root agree with the batched ones.
#[test]
fn batches_agree_with_single_states_and_the_per_state_api() {
    use pinkp_kin::{
        forward_acceleration, forward_kinematics, forward_velocity, frame_classical_acceleration,
        frame_jacobian, frame_pose, frame_pose_derivatives, frame_pose_vjp, frame_twist,
        frame_twist_derivatives, frame_twist_vjp, Data, Pose,
    };
    let model = load_fixture(FIXTURE_66);
    let n = model.dofs();
    let frames = vec![0, 5, 17, 40, 68, 70, 102, 3];
    let l = frames.len();
    let mut r = rng(5);
    // Enough states for rayon to split the batch into several tasks.
    let states: Vec<State> = (0..70).map(|_| State::random(&mut r, n)).collect();
    let batch = Batch::of(&states);
    let inputs = batch.inputs();
    let poses = fk(&model, &frames, &inputs);
    let jac = batch::jacobians_batch(&model, &frames, &inputs).unwrap();
    let v = twists(&model, &frames, &inputs);
    let acc = batch::classical_accelerations_batch(&model, &frames, &inputs).unwrap();
    let (dp, drot) = batch::pose_derivatives_batch(&model, &frames, &inputs).unwrap();
    let (dvs, dvsd) = batch::twist_derivatives_batch(&model, &frames, &inputs).unwrap();
    let g_p = random_values(&mut r, states.len() * l * 3, 1.0);
    let g_r = random_values(&mut r, states.len() * l * 9, 1.0);
    let g_v = random_values(&mut r, states.len() * l * 6, 1.0);
    let pvjp = batch::poses_vjp_batch(&model, &frames, &inputs, &g_p, &g_r).unwrap();
    let (tvjp_s, tvjp_sd) = batch::twists_vjp_batch(&model, &frames, &inputs, &g_v).unwrap();

    let cols = 6 + n;
    let mut data = Data::new(&model);
    for (i, st) in states.iter().enumerate() {
        let base = Pose::from_homogeneous(&st.base.to_h());
        forward_kinematics(&model, &mut data, &base, &st.s);
        forward_velocity(&model, &mut data, &st.base_twist, &st.sdot);
        forward_acceleration(
            &model,
            &mut data,
            &st.base_acceleration,
            &st.sdot,
            &st.sddot,
        );
        let mut gs = vec![0.0; n];
        let mut gs2 = vec![0.0; n];
        let mut gsd = vec![0.0; n];
        for (j, &f) in frames.iter().enumerate() {
            let at = i * l + j;
            let mut h = [0.0; 16];
            frame_pose(&model, &data, f).write_homogeneous(&mut h);
            assert_eq!(
                &h[..],
                &poses[16 * at..16 * (at + 1)],
                "pose state {i} frame {f}"
            );
            let mut jj = vec![0.0; 6 * cols];
            frame_jacobian(&model, &data, f, &mut jj);
            assert_eq!(
                jj,
                jac[6 * cols * at..6 * cols * (at + 1)],
                "jacobian {i} {f}"
            );
            let mut t = [0.0; 6];
            frame_twist(&model, &data, f).write(&mut t);
            assert_eq!(&t[..], &v[6 * at..6 * (at + 1)], "twist {i} {f}");
            frame_classical_acceleration(&model, &data, f).write(&mut t);
            assert_eq!(&t[..], &acc[6 * at..6 * (at + 1)], "acceleration {i} {f}");
            let (mut a, mut b) = (vec![0.0; 3 * n], vec![0.0; 9 * n]);
            frame_pose_derivatives(&model, &data, f, &mut a, &mut b);
            assert_eq!(a, dp[3 * n * at..3 * n * (at + 1)], "dp {i} {f}");
            assert_eq!(b, drot[9 * n * at..9 * n * (at + 1)], "dR {i} {f}");
            let (mut a, mut b) = (vec![0.0; 6 * n], vec![0.0; 6 * n]);
            frame_twist_derivatives(&model, &data, f, &mut a, &mut b);
            assert_eq!(a, dvs[6 * n * at..6 * n * (at + 1)], "dv/ds {i} {f}");
            assert_eq!(b, dvsd[6 * n * at..6 * n * (at + 1)], "dv/dsdot {i} {f}");
            frame_pose_vjp(&model, &data, f, &g_p[3 * at..], &g_r[9 * at..], &mut gs);
            frame_twist_vjp(&model, &data, f, &g_v[6 * at..], &mut gs2, &mut gsd);
        }
        assert_all_close(&gs, &pvjp[n * i..n * (i + 1)], 1e-14, "poses vjp");
        assert_all_close(&gs2, &tvjp_s[n * i..n * (i + 1)], 1e-14, "twists vjp s");
        assert_all_close(&gsd, &tvjp_sd[n * i..n * (i + 1)], 1e-14, "twists vjp sdot");

        // The same state alone in a batch of one.
        let one = Batch::of(std::slice::from_ref(st));
        let alone = fk(&model, &frames, &one.inputs());
        assert_eq!(
            alone,
            poses[16 * l * i..16 * l * (i + 1)],
            "batch of one, state {i}"
        );
    }
}
