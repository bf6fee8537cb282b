//! The run-time stream's window and buffer bookkeeping, with predictions given from outside
//! (so the expected buffer contents are known exactly), and the refiner's fallback.

use pinkp_kin::refine::{
    LinkMeasurement, RefineOptions, RefineStatus, Refiner, ROTATION_SLACK_WEIGHT,
};
use pinkp_kin::stream::{BufferSource, Measurement, StepStatus, StillGate, Stream};
use pinkp_kin::{KinError, Model, Pose};

const ARM: &str = r#"<robot name="arm">
  <link name="base"/><link name="upper"/><link name="lower"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="upper"/>
    <axis xyz="0 0 1"/><limit lower="-0.5" upper="0.5" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="upper"/><child link="lower"/>
    <origin xyz="1 0 0"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>"#;

/// A prediction whose step k holds `base + k` for every joint.
fn prediction(base: f64, horizon: usize, joints: usize) -> Vec<f64> {
    (0..horizon * joints)
        .map(|i| base + (i / joints) as f64)
        .collect()
}

#[test]
fn buffer_takes_first_steps_and_bridges_with_later_ones() {
    let model = Model::from_urdf_str(ARM, None).unwrap();
    let (window, imus, n, horizon) = (4, 1, 2, 5);
    let mut stream = Stream::new(None, None, window, imus, n, horizon).unwrap();
    stream.reset(&[0.5, 0.5], &[0.0, 0.0]).unwrap();
    assert_eq!(stream.window()[2], &[0.5; 6]);
    let (acc, ori) = (
        [1.0, 2.0, 3.0],
        [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
    );
    stream.push_imu(&acc, &ori).unwrap();
    // The first IMU frame stands for the whole window.
    assert_eq!(stream.window()[0], &[1.0, 2.0, 3.0].repeat(window)[..]);
    let p = prediction(10.0, horizon, n);
    let status = stream.advance(&model, Some((&p, &p)), None).unwrap();
    assert_eq!(status, StepStatus::Predicted);
    assert_eq!(stream.window()[2], &[0.5, 0.5, 0.5, 0.5, 10.0, 10.0]);
    stream.push_imu(&[4.0, 5.0, 6.0], &ori).unwrap();
    // A gap of two frames: steps 2 and 3 of the prediction (11, 12) enter the buffer, and
    // the IMU window repeats its last frame.
    stream.bridge(2).unwrap();
    assert_eq!(stream.window()[2], &[10.0, 10.0, 11.0, 11.0, 12.0, 12.0]);
    let repeated = [
        [1.0, 2.0, 3.0],
        [4.0, 5.0, 6.0],
        [4.0, 5.0, 6.0],
        [4.0, 5.0, 6.0],
    ];
    assert_eq!(stream.window()[0], &repeated.concat()[..]);
    assert!(matches!(
        stream.bridge(horizon),
        Err(KinError::InvalidValue { .. })
    ));
    // Wrong sizes change nothing.
    assert!(stream.push_imu(&acc[..2], &ori).is_err());
    assert!(stream.advance(&model, Some((&p[1..], &p)), None).is_err());
    assert_eq!(stream.window()[2], &[10.0, 10.0, 11.0, 11.0, 12.0, 12.0]);
    assert!(stream.reset(&[f64::NAN, 0.0], &[0.0, 0.0]).is_err());
}

#[test]
fn refined_step_enters_the_buffer_and_fallback_keeps_the_prediction() {
    let model = Model::from_urdf_str(ARM, None).unwrap();
    let frames = model.frame_indices(&["lower"]).unwrap();
    let options = RefineOptions::uniform(2, 1, 0.01);
    let refiner = Refiner::new(&model, &frames, options).unwrap();
    let (window, n, horizon) = (3, 2, 2);
    let mut stream = Stream::new(None, Some(refiner), window, 1, n, horizon).unwrap();
    stream.reset(&[0.0, 0.0], &[0.0, 0.0]).unwrap();
    stream
        .push_imu(&[0.0; 3], &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
        .unwrap();
    let (s, sdot) = (vec![0.0; horizon * n], vec![1.0; horizon * n]);
    // Measured: lower's angular velocity is (0, 0, 1) + (0, 1, 0) with ṡ = (1, 1); measure
    // ω_z = 2, which needs ṡ1 = 2 (no limit on velocities): feasible.
    let twist = [0.0, 0.0, 0.0, 0.0, 1.0, 2.0];
    let mask = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0];
    let m = Measurement {
        base_pose: Pose::IDENTITY,
        base_twist: &[0.0; 6],
        links: LinkMeasurement {
            twist: &twist,
            mask: &mask,
            rotation: &[],
            rotation_mask: &[],
        },
    };
    let status = stream.advance(&model, Some((&s, &sdot)), Some(&m)).unwrap();
    assert_eq!(status, StepStatus::Refined(RefineStatus::Solved));
    let refined = stream.prediction().1[0];
    // |ω - measured|² <= 0.01 at the least change: ṡ1 = 2 - 0.1.
    assert!((refined - 1.9).abs() < 1e-6, "{refined}");
    assert!((stream.window()[3][n] - refined).abs() < 1e-12);
    // Linear velocity of lower's origin (1 m out along x, j1 at z) is along y only: measuring
    // 5 m/s along x is out of reach at s1 = 0 within the ±0.5 rad limit (∂v_x/∂s1 = -ṡ1).
    let far = [5.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let x_only = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let m = Measurement {
        links: LinkMeasurement {
            twist: &far,
            mask: &x_only,
            ..m.links
        },
        ..m
    };
    let status = stream.advance(&model, Some((&s, &sdot)), Some(&m)).unwrap();
    assert!(matches!(
        status,
        StepStatus::Refined(RefineStatus::Fallback(_))
    ));
    assert_eq!(stream.prediction().1[0], 1.0);
}

#[test]
fn a_measured_rotation_moves_the_positions_by_the_least_change() {
    // lower's world rotation is Rz(s1) Ry(s2). Measured Rz(a) from the prediction s = 0, the
    // cone |log(R(s) Rmᵀ)| <= √ε_R + σ with √ε_R = 0.05 and w σ² in the objective: along z
    // the least Δ² + w σ² is Δ = (a - 0.05) w / (1 + w), s2 stays (exact here: the error and
    // the j1 column are both along z). Beyond j1's limit (0.5) the solution stops on it, the
    // slack taking the rest: a rotation the joints cannot reach is solved, not infeasible.
    let model = Model::from_urdf_str(ARM, None).unwrap();
    let frames = model.frame_indices(&["lower"]).unwrap();
    let mut options = RefineOptions::uniform(2, 1, 0.01);
    options.rotation_epsilon = vec![0.05 * 0.05];
    let mut refiner = Refiner::new(&model, &frames, options).unwrap();
    let rz = |a: f64| [a.cos(), -a.sin(), 0.0, a.sin(), a.cos(), 0.0, 0.0, 0.0, 1.0];
    let w = ROTATION_SLACK_WEIGHT;
    for (angle, expected) in [(0.3, 0.25 * w / (1.0 + w)), (0.04, 0.0), (0.9, 0.5)] {
        let (mut s, mut sdot) = (vec![0.0, 0.0], vec![0.0, 0.0]);
        let rotation = rz(angle);
        let m = LinkMeasurement {
            twist: &[0.0; 6],
            mask: &[0.0; 6],
            rotation: &rotation,
            rotation_mask: &[1.0],
        };
        let status = refiner
            .refine(&model, &Pose::IDENTITY, &[0.0; 6], &mut s, &mut sdot, &m)
            .unwrap();
        assert_eq!(status, RefineStatus::Solved);
        assert!(
            (s[0] - expected).abs() < 1e-6 && s[1].abs() < 1e-6,
            "{angle}: {s:?}"
        );
        assert_eq!(sdot, [0.0, 0.0]);
    }
    // Not a rotation: an error, not a solve.
    let bad = [2.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let m = LinkMeasurement {
        twist: &[0.0; 6],
        mask: &[0.0; 6],
        rotation: &bad,
        rotation_mask: &[1.0],
    };
    let (mut s, mut sdot) = (vec![0.0, 0.0], vec![0.0, 0.0]);
    let result = refiner.refine(&model, &Pose::IDENTITY, &[0.0; 6], &mut s, &mut sdot, &m);
    assert!(matches!(result, Err(KinError::InvalidValue { .. })));
}

#[test]
fn a_clik_buffer_moves_the_last_state_on_and_tracks_the_measurement() {
    // lower's angular velocity is ṡ1 z + ṡ2 Rz(s1) y: with ṡ = (1, 1) buffered and ω_z measured 2,
    // CLIK buffers s + dt ṡ with ṡ1 refined to 1.9 (the cone's edge, as the refined-prediction
    // test), whatever the network predicted; the prediction is returned as given.
    let model = Model::from_urdf_str(ARM, None).unwrap();
    let frames = model.frame_indices(&["lower"]).unwrap();
    let refiner = Refiner::new(&model, &frames, RefineOptions::uniform(2, 1, 0.01)).unwrap();
    let (window, n, horizon, dt) = (3, 2, 2, 0.1);
    let mut stream = Stream::new(None, None, window, 1, n, horizon).unwrap();
    assert!(stream.set_buffer_source(BufferSource::Clik { dt }).is_err());
    let mut stream = Stream::new(None, Some(refiner), window, 1, n, horizon).unwrap();
    assert!(stream
        .set_buffer_source(BufferSource::Clik { dt: 0.0 })
        .is_err());
    stream.set_buffer_source(BufferSource::Clik { dt }).unwrap();
    stream.reset(&[0.1, 0.2], &[1.0, 1.0]).unwrap();
    stream
        .push_imu(&[0.0; 3], &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
        .unwrap();
    let (s, sdot) = (vec![9.0; horizon * n], vec![9.0; horizon * n]);
    // At s1 = 0.2 (the moved-on state) with ṡ2 = 1, as measured but for ω_z.
    let twist = [0.0, 0.0, 0.0, -0.2f64.sin(), 0.2f64.cos(), 2.0];
    let m = Measurement {
        base_pose: Pose::IDENTITY,
        base_twist: &[0.0; 6],
        links: LinkMeasurement {
            twist: &twist,
            mask: &[0.0, 0.0, 0.0, 1.0, 1.0, 1.0],
            rotation: &[],
            rotation_mask: &[],
        },
    };
    let status = stream.advance(&model, Some((&s, &sdot)), Some(&m)).unwrap();
    assert_eq!(status, StepStatus::Refined(RefineStatus::Solved));
    assert_eq!(stream.prediction().0, &s[..]);
    let [_, _, s_buffer, sdot_buffer] = stream.window();
    assert!(
        (s_buffer[n] - 0.2).abs() < 1e-6 && (s_buffer[n + 1] - 0.3).abs() < 1e-6,
        "{s_buffer:?}"
    );
    assert!((sdot_buffer[n] - 1.9).abs() < 1e-6 && (sdot_buffer[n + 1] - 1.0).abs() < 1e-6);
    // Nothing measured: dead reckoning on the buffered velocity.
    let none = Measurement {
        links: LinkMeasurement {
            mask: &[0.0; 6],
            ..m.links
        },
        ..m
    };
    stream
        .advance(&model, Some((&s, &sdot)), Some(&none))
        .unwrap();
    let [_, _, s_buffer, _] = stream.window();
    assert!(
        (s_buffer[n] - (0.2 + dt * 1.9)).abs() < 1e-6,
        "{s_buffer:?}"
    );
}

#[test]
fn a_still_gate_holds_a_part_while_its_imus_are_still() {
    // Two IMUs, two joints, one part each. IMU 0 still (identity, no acceleration): joint 0
    // keeps its first step for all K steps at zero velocity, also in the buffer. IMU 1 turns
    // 0.01 rad per frame (1 rad/s at dt = 0.01 s, above the 0.3 rad/s threshold): joint 1 is
    // left as predicted.
    let model = Model::from_urdf_str(ARM, None).unwrap();
    let (window, imus, n, horizon) = (3, 2, 2, 4);
    let mut stream = Stream::new(None, None, window, imus, n, horizon).unwrap();
    let gate = StillGate {
        parts: vec![(vec![0], vec![0]), (vec![1], vec![1])],
        angular_rate: 0.3,
        acceleration: 0.5,
        dt: 0.01,
    };
    let bad = StillGate {
        parts: vec![(vec![2], vec![0])],
        ..gate.clone()
    };
    assert!(stream.set_still_gate(Some(bad)).is_err());
    stream.set_still_gate(Some(gate)).unwrap();
    stream.reset(&[0.0, 0.0], &[0.0, 0.0]).unwrap();
    let rz = |a: f64| [a.cos(), -a.sin(), 0.0, a.sin(), a.cos(), 0.0, 0.0, 0.0, 1.0];
    for t in 0..window {
        let ori = [rz(0.0), rz(0.01 * t as f64)].concat();
        stream.push_imu(&[0.0; 6], &ori).unwrap();
    }
    let s: Vec<f64> = (0..horizon * n).map(|i| i as f64).collect();
    let sdot = vec![1.0; horizon * n];
    stream.advance(&model, Some((&s, &sdot)), None).unwrap();
    let (ps, pv) = stream.prediction();
    for k in 0..horizon {
        assert_eq!((ps[k * n], pv[k * n]), (s[0], 0.0), "step {k}");
        assert_eq!(
            (ps[k * n + 1], pv[k * n + 1]),
            (s[k * n + 1], 1.0),
            "step {k}"
        );
    }
    let [_, _, s_buffer, sdot_buffer] = stream.window();
    assert_eq!(&s_buffer[n..], &[0.0, 1.0]);
    assert_eq!(&sdot_buffer[n..], &[0.0, 1.0]);
    // Accelerating above the threshold: not still.
    stream
        .push_imu(
            &[0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            &[rz(0.0), rz(0.03)].concat(),
        )
        .unwrap();
    stream.advance(&model, Some((&s, &sdot)), None).unwrap();
    assert_eq!(stream.prediction().1[n], 1.0);
}

#[test]
fn the_gate_outside_a_stream_holds_what_the_stream_holds() {
    // Three windows of two IMUs (parts as above): still, IMU 1 turning at 1 rad/s, IMU 0
    // accelerating. `held` flags the joints the stream's gate holds for the same windows.
    let model = Model::from_urdf_str(ARM, None).unwrap();
    let (window, imus, n, horizon) = (3, 2, 2, 4);
    let gate = StillGate {
        parts: vec![(vec![0], vec![0]), (vec![1], vec![1])],
        angular_rate: 0.3,
        acceleration: 0.5,
        dt: 0.01,
    };
    let rz = |a: f64| [a.cos(), -a.sin(), 0.0, a.sin(), a.cos(), 0.0, 0.0, 0.0, 1.0];
    let cases: [(f64, f64); 3] = [(0.0, 0.0), (0.01, 0.0), (0.0, 1.0)];
    let (mut acc, mut ori) = (Vec::new(), Vec::new());
    let mut expected = Vec::new();
    for &(turn, push) in &cases {
        let mut stream = Stream::new(None, None, window, imus, n, horizon).unwrap();
        stream.set_still_gate(Some(gate.clone())).unwrap();
        stream.reset(&[0.0, 0.0], &[0.0, 0.0]).unwrap();
        for t in 0..window {
            let a = [push, 0.0, 0.0, 0.0, 0.0, 0.0];
            let o = [rz(0.0), rz(turn * t as f64)].concat();
            stream.push_imu(&a, &o).unwrap();
            acc.extend_from_slice(&a);
            ori.extend_from_slice(&o);
        }
        let s = vec![1.0; horizon * n];
        stream.advance(&model, Some((&s, &s)), None).unwrap();
        expected.extend((0..n).map(|j| stream.prediction().1[j] == 0.0));
    }
    assert_eq!(expected, [true, true, true, false, false, true]);
    assert_eq!(gate.held(&acc, &ori, 3, imus, n).unwrap(), expected);
    assert!(gate.held(&acc[..5], &ori, 3, imus, n).is_err());
    assert!(gate.held(&acc, &ori[..9], 3, imus, n).is_err());
    assert!(gate.held(&acc, &ori, 3, 1, n).is_err()); // a part's IMU beyond the count
}
