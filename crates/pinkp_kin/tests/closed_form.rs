//! Kinematics with known answers: a planar two-link arm, a prismatic chain, the URDF rpy
//! convention, and random trees against an independent reference forward kinematics.

mod common;

use common::*;
use nalgebra::{Matrix3, Vector3};
use pinkp_kin::batch;
use pinkp_kin::Model;

const L1: f64 = 0.7;
const L2: f64 = 0.45;

fn planar_arm() -> Model {
    let urdf = format!(
        r#"<?xml version="1.0"?>
<robot name="arm">
  <link name="base"/>
  <link name="upper"/>
  <link name="fore"/>
  <link name="tip"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="upper"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="elbow" type="continuous">
    <origin xyz="{L1} 0 0"/>
    <parent link="upper"/><child link="fore"/>
    <axis xyz="0 0 1"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <origin xyz="{L2} 0 0" rpy="0 0 0"/>
    <parent link="fore"/><child link="tip"/>
  </joint>
</robot>"#
    );
    Model::from_urdf_str(&urdf, None).unwrap()
}

fn one_state(
    base: &Tf,
    s: &[f64],
    twist: [f64; 6],
    sdot: &[f64],
    acc: [f64; 6],
    sddot: &[f64],
) -> Batch {
    Batch::of(&[State {
        base: *base,
        s: s.to_vec(),
        base_twist: twist,
        sdot: sdot.to_vec(),
        base_acceleration: acc,
        sddot: sddot.to_vec(),
    }])
}

#[test]
fn planar_arm_matches_closed_form() {
    let model = planar_arm();
    assert_eq!(model.dofs(), 2);
    assert_eq!(model.joint_names(), ["shoulder", "elbow"]);
    assert_eq!(model.root_link(), "base");
    let tip = model.frame_index("tip").unwrap();
    let fore = model.frame_index("fore").unwrap();
    let cols = 8;
    for (q1, q2, d1, d2, a1, a2) in [
        (0.0, 0.0, 1.0, 0.0, 0.0, 0.0),
        (0.3, -1.1, 0.5, 2.0, -1.0, 0.4),
        (2.5, 0.7, -1.5, 0.25, 3.0, -2.0),
        (-1.9, 3.0, 0.0, -0.8, 0.0, 1.5),
    ] {
        let b = one_state(
            &Tf::identity(),
            &[q1, q2],
            [0.0; 6],
            &[d1, d2],
            [0.0; 6],
            &[a1, a2],
        );
        let inputs = b.inputs();
        let (c1, s1) = (q1.cos(), q1.sin());
        let (c12, s12) = ((q1 + q2).cos(), (q1 + q2).sin());
        let what = format!("q = ({q1}, {q2})");

        let poses = batch::forward_kinematics_batch(&model, &[tip, fore], &inputs).unwrap();
        let p = Tf::from_h(&poses[..16]);
        assert_close(p.pos.x, L1 * c1 + L2 * c12, 1e-14, &what);
        assert_close(p.pos.y, L1 * s1 + L2 * s12, 1e-14, &what);
        assert_close(p.pos.z, 0.0, 1e-14, &what);
        let rz = rot_z(q1 + q2);
        for (g, w) in p.rot.iter().zip(rz.iter()) {
            assert_close(*g, *w, 1e-14, &what);
        }
        let pf = Tf::from_h(&poses[16..]);
        assert_close(pf.pos.x, L1 * c1, 1e-14, &what);
        assert_close(pf.pos.y, L1 * s1, 1e-14, &what);
        assert_eq!(&poses[28..32], &[0.0, 0.0, 0.0, 1.0]);

        let jac = batch::jacobians_batch(&model, &[tip], &inputs).unwrap();
        #[rustfmt::skip]
        let want: [f64; 48] = [
            1.0, 0.0, 0.0, 0.0, 0.0, -p.pos.y, -L1 * s1 - L2 * s12, -L2 * s12,
            0.0, 1.0, 0.0, 0.0, 0.0, p.pos.x, L1 * c1 + L2 * c12, L2 * c12,
            0.0, 0.0, 1.0, p.pos.y, -p.pos.x, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0,
            0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0,
        ];
        assert_eq!(jac.len(), 6 * cols);
        assert_all_close(&jac, &want, 1e-14, &format!("jacobian at {what}"));

        let v = batch::twists_batch(&model, &[tip], &inputs).unwrap();
        let want_v = [
            -(L1 * s1 + L2 * s12) * d1 - L2 * s12 * d2,
            (L1 * c1 + L2 * c12) * d1 + L2 * c12 * d2,
            0.0,
            0.0,
            0.0,
            d1 + d2,
        ];
        assert_all_close(&v, &want_v, 1e-14, &format!("twist at {what}"));

        let a = batch::classical_accelerations_batch(&model, &[tip], &inputs).unwrap();
        let w12 = d1 + d2;
        let want_a = [
            -L1 * (c1 * d1 * d1 + s1 * a1) - L2 * (c12 * w12 * w12 + s12 * (a1 + a2)),
            L1 * (-s1 * d1 * d1 + c1 * a1) + L2 * (-s12 * w12 * w12 + c12 * (a1 + a2)),
            0.0,
            0.0,
            0.0,
            a1 + a2,
        ];
        assert_all_close(&a, &want_a, 1e-13, &format!("acceleration at {what}"));
    }
}

/// With a moving, displaced, rotated base, the arm's twist is the base twist carried to the
/// tip plus the rotated joint contribution.
#[test]
fn planar_arm_on_a_moving_base() {
    let model = planar_arm();
    let tip = model.frame_index("tip").unwrap();
    let mut r = rng(11);
    for _ in 0..5 {
        let base = random_base(&mut r);
        let (q, qd) = (random_values(&mut r, 2, 2.0), random_values(&mut r, 2, 2.0));
        let tw = random_values(&mut r, 6, 1.0);
        let twist = [tw[0], tw[1], tw[2], tw[3], tw[4], tw[5]];
        let b = one_state(&base, &q, twist, &qd, [0.0; 6], &[0.0, 0.0]);
        let p_local = Vector3::new(
            L1 * q[0].cos() + L2 * (q[0] + q[1]).cos(),
            L1 * q[0].sin() + L2 * (q[0] + q[1]).sin(),
            0.0,
        );
        let v_local = Vector3::new(
            -(L1 * q[0].sin() + L2 * (q[0] + q[1]).sin()) * qd[0]
                - L2 * (q[0] + q[1]).sin() * qd[1],
            (L1 * q[0].cos() + L2 * (q[0] + q[1]).cos()) * qd[0] + L2 * (q[0] + q[1]).cos() * qd[1],
            0.0,
        );
        let (vb, wb) = (
            Vector3::new(tw[0], tw[1], tw[2]),
            Vector3::new(tw[3], tw[4], tw[5]),
        );
        let r_world = base.rot * p_local;
        let want_p = base.pos + r_world;
        let want_v = vb + wb.cross(&r_world) + base.rot * v_local;
        let want_w = wb + base.rot * Vector3::z() * (qd[0] + qd[1]);

        let poses = batch::forward_kinematics_batch(&model, &[tip], &b.inputs()).unwrap();
        let got = Tf::from_h(&poses);
        assert_all_close(got.pos.as_slice(), want_p.as_slice(), 1e-13, "position");
        let want_r = base.rot * rot_z(q[0] + q[1]);
        assert_all_close(got.rot.as_slice(), want_r.as_slice(), 1e-13, "rotation");
        let v = batch::twists_batch(&model, &[tip], &b.inputs()).unwrap();
        assert_all_close(&v[..3], want_v.as_slice(), 1e-13, "linear velocity");
        assert_all_close(&v[3..], want_w.as_slice(), 1e-13, "angular velocity");

        // The root link is the base itself: its Jacobian is [I 0 0; 0 I 0] and its twist the
        // base twist.
        let root = model.frame_index("base").unwrap();
        let jac = batch::jacobians_batch(&model, &[root], &b.inputs()).unwrap();
        for row in 0..6 {
            for col in 0..8 {
                let want = if row == col { 1.0 } else { 0.0 };
                assert_eq!(jac[row * 8 + col], want, "root jacobian ({row}, {col})");
            }
        }
        let v = batch::twists_batch(&model, &[root], &b.inputs()).unwrap();
        assert_all_close(&v, &twist, 1e-15, "root twist");
        let pose = batch::forward_kinematics_batch(&model, &[root], &b.inputs()).unwrap();
        assert_all_close(&pose, &base.to_h(), 1e-15, "root pose");
    }
}

#[test]
fn prismatic_chain_positions_add_and_columns_are_axes() {
    let axes = [
        [1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.3, -0.4, 1.2],
        [0.0, -2.0, 0.0],
    ];
    let offsets = [
        [0.1, 0.0, 0.2],
        [0.0, 0.5, 0.0],
        [-0.3, 0.1, 0.05],
        [0.0, 0.0, -0.4],
    ];
    let mut urdf = String::from("<robot name=\"slides\">\n  <link name=\"l0\"/>\n");
    for (i, (a, o)) in axes.iter().zip(&offsets).enumerate() {
        urdf.push_str(&format!(
            "  <link name=\"l{}\"/>\n  <joint name=\"p{i}\" type=\"prismatic\">\n    \
             <origin xyz=\"{} {} {}\"/>\n    <parent link=\"l{i}\"/><child link=\"l{}\"/>\n    \
             <axis xyz=\"{} {} {}\"/>\n    <limit lower=\"-1\" upper=\"1\" effort=\"1\" velocity=\"1\"/>\n  </joint>\n",
            i + 1, o[0], o[1], o[2], i + 1, a[0], a[1], a[2]
        ));
    }
    urdf.push_str("</robot>\n");
    let model = Model::from_urdf_str(&urdf, None).unwrap();
    assert_eq!(model.dofs(), 4);
    let end = model.frame_index("l4").unwrap();
    let units: Vec<Vector3<f64>> = axes.iter().map(|a| Vector3::from(*a).normalize()).collect();
    let mut r = rng(3);
    for trial in 0..4 {
        let base = if trial == 0 {
            Tf::identity()
        } else {
            random_base(&mut r)
        };
        let s = random_values(&mut r, 4, 1.0);
        let sd = random_values(&mut r, 4, 1.0);
        let b = one_state(&base, &s, [0.0; 6], &sd, [0.0; 6], &[0.0; 4]);
        let mut want_local = Vector3::zeros();
        for i in 0..4 {
            want_local += Vector3::from(offsets[i]) + units[i] * s[i];
        }
        let want_p = base.pos + base.rot * want_local;
        let pose =
            Tf::from_h(&batch::forward_kinematics_batch(&model, &[end], &b.inputs()).unwrap());
        assert_all_close(
            pose.pos.as_slice(),
            want_p.as_slice(),
            1e-14,
            "end position",
        );
        assert_all_close(
            pose.rot.as_slice(),
            base.rot.as_slice(),
            1e-14,
            "end rotation",
        );

        let jac = batch::jacobians_batch(&model, &[end], &b.inputs()).unwrap();
        let mut want_v = Vector3::zeros();
        for i in 0..4 {
            let col = base.rot * units[i];
            want_v += col * sd[i];
            for row in 0..3 {
                assert_close(jac[row * 10 + 6 + i], col[row], 1e-14, "linear column");
                assert_eq!(jac[(3 + row) * 10 + 6 + i], 0.0, "angular column");
            }
        }
        let v = batch::twists_batch(&model, &[end], &b.inputs()).unwrap();
        assert_all_close(&v[..3], want_v.as_slice(), 1e-14, "velocity");
        assert_all_close(&v[3..], &[0.0; 3], 1e-15, "angular velocity");
    }
}

#[test]
fn origin_rpy_is_fixed_axis_roll_pitch_yaw() {
    let (roll, pitch, yaw) = (0.4, -1.2, 2.3);
    let urdf = format!(
        r#"<robot name="r">
  <link name="a"/><link name="b"/>
  <joint name="j" type="fixed">
    <origin xyz="1 2 3" rpy="{roll} {pitch} {yaw}"/>
    <parent link="a"/><child link="b"/>
  </joint>
</robot>"#
    );
    let model = Model::from_urdf_str(&urdf, None).unwrap();
    assert_eq!(model.dofs(), 0);
    let b = one_state(&Tf::identity(), &[], [0.0; 6], &[], [0.0; 6], &[]);
    let f = model.frame_index("b").unwrap();
    let pose = Tf::from_h(&batch::forward_kinematics_batch(&model, &[f], &b.inputs()).unwrap());
    let want = rot_z(yaw) * rot_y(pitch) * rot_x(roll);
    assert_all_close(pose.rot.as_slice(), want.as_slice(), 1e-14, "rotation");
    assert_all_close(pose.pos.as_slice(), &[1.0, 2.0, 3.0], 1e-15, "position");
    // No DoF: Jacobian is 6 x 6.
    let jac = batch::jacobians_batch(&model, &[f], &b.inputs()).unwrap();
    assert_eq!(jac.len(), 36);
}

#[test]
fn random_trees_match_reference_forward_kinematics() {
    for seed in 0..40u64 {
        let tree = RandomTree::generate(seed);
        let mut r = rng(1000 + seed);
        let selection = tree.random_selection(&mut r);
        for sel in [None, Some(selection.as_slice())] {
            let model = tree.model(sel);
            // Names and orders.
            assert_eq!(
                model.link_names(),
                tree.link_file_order.as_slice(),
                "seed {seed}"
            );
            let want_joints = sel.map_or(tree.movable_file_order.clone(), |s| s.to_vec());
            assert_eq!(model.joint_names(), want_joints.as_slice(), "seed {seed}");
            assert_eq!(model.dofs(), want_joints.len());
            assert_eq!(model.root_link(), tree.links[0]);
            assert_eq!(model.sensors().len(), tree.sensors.len());
            assert!(model.warnings().is_empty());
            let frames = all_frames(&model);
            let n = model.dofs();
            let states: Vec<State> = (0..3).map(|_| State::random(&mut r, n)).collect();
            let batch = Batch::of(&states);
            let poses = batch::forward_kinematics_batch(&model, &frames, &batch.inputs()).unwrap();
            let l = frames.len();
            for (si, st) in states.iter().enumerate() {
                let q = |name: &str| {
                    model
                        .joint_names()
                        .iter()
                        .position(|j| j == name)
                        .map_or(0.0, |k| st.s[k])
                };
                let (links, sensors) = tree.reference_fk(&st.base, q);
                let check = |name: &str, want: &Tf| {
                    let f = model.frame_index(name).unwrap();
                    let got = Tf::from_h(&poses[16 * (si * l + f)..]);
                    let what = format!("seed {seed}, state {si}, frame {name}");
                    assert_all_close(got.pos.as_slice(), want.pos.as_slice(), 1e-12, &what);
                    assert_all_close(got.rot.as_slice(), want.rot.as_slice(), 1e-12, &what);
                };
                for (i, name) in tree.links.iter().enumerate() {
                    check(name, &links[i]);
                }
                for (i, s) in tree.sensors.iter().enumerate() {
                    check(&s.name, &sensors[i]);
                }
            }
        }
    }
}

#[test]
fn unselected_joints_are_held_at_zero() {
    for seed in 0..10u64 {
        let tree = RandomTree::generate(seed);
        let full = tree.model(None);
        let mut r = rng(seed + 50);
        let selection = tree.random_selection(&mut r);
        let part = tree.model(Some(&selection));
        let frames = all_frames(&full);
        let st = State::random(&mut r, part.dofs());
        let mut st_full = State::zero(full.dofs());
        st_full.base = st.base;
        st_full.base_twist = st.base_twist;
        for (k, name) in selection.iter().enumerate() {
            let i = full.joint_names().iter().position(|j| j == name).unwrap();
            st_full.s[i] = st.s[k];
            st_full.sdot[i] = st.sdot[k];
        }
        let (a, b) = (Batch::of(&[st]), Batch::of(&[st_full]));
        let pa = batch::forward_kinematics_batch(&part, &frames, &a.inputs()).unwrap();
        let pb = batch::forward_kinematics_batch(&full, &frames, &b.inputs()).unwrap();
        assert_all_close(&pa, &pb, 1e-12, &format!("poses, seed {seed}"));
        let va = batch::twists_batch(&part, &frames, &a.inputs()).unwrap();
        let vb = batch::twists_batch(&full, &frames, &b.inputs()).unwrap();
        assert_all_close(&va, &vb, 1e-12, &format!("twists, seed {seed}"));
        // The selected model's Jacobian columns are the full model's columns of those joints.
        let (na, nb) = (part.dofs(), full.dofs());
        let ja = batch::jacobians_batch(&part, &frames, &a.inputs()).unwrap();
        let jb = batch::jacobians_batch(&full, &frames, &b.inputs()).unwrap();
        for f in 0..frames.len() {
            for row in 0..6 {
                let ra = &ja[(f * 6 + row) * (6 + na)..];
                let rb = &jb[(f * 6 + row) * (6 + nb)..];
                assert_all_close(&ra[..6], &rb[..6], 1e-12, "base columns");
                for (k, name) in selection.iter().enumerate() {
                    let i = full.joint_names().iter().position(|j| j == name).unwrap();
                    assert_close(ra[6 + k], rb[6 + i], 1e-12, &format!("column of {name}"));
                }
            }
        }
    }
}

#[test]
fn exact_and_scaled_axes_are_normalised() {
    // "0 0 2.5" and "0 0 1" are the same joint; so are "1 2 3" and its unit vector.
    let arm = |axis: &str| {
        let urdf = format!(
            r#"<robot name="r"><link name="a"/><link name="b"/><link name="c"/>
<joint name="j1" type="revolute"><origin xyz="0.1 0.2 0.3" rpy="0.3 0.2 0.1"/><parent link="a"/><child link="b"/><axis xyz="{axis}"/></joint>
<joint name="j2" type="fixed"><origin xyz="0.5 -0.2 0.1"/><parent link="b"/><child link="c"/></joint>
</robot>"#
        );
        Model::from_urdf_str(&urdf, None).unwrap()
    };
    let u = Vector3::new(1.0, 2.0, 3.0).normalize();
    let unit = format!("{:?} {:?} {:?}", u.x, u.y, u.z);
    for (a, b) in [
        ("0 0 2.5", "0 0 1"),
        ("1 2 3", unit.as_str()),
        ("-3 0 0", "-1 0 0"),
    ] {
        let (ma, mb) = (arm(a), arm(b));
        let st = State {
            s: vec![0.8],
            sdot: vec![-1.3],
            ..State::random(&mut rng(1), 1)
        };
        let bt = Batch::of(&[st]);
        let f = ma.frame_index("c").unwrap();
        let fa = batch::forward_kinematics_batch(&ma, &[f], &bt.inputs()).unwrap();
        let fb = batch::forward_kinematics_batch(&mb, &[f], &bt.inputs()).unwrap();
        assert_all_close(&fa, &fb, 1e-14, &format!("axis {a} vs {b}"));
        let ja = batch::jacobians_batch(&ma, &[f], &bt.inputs()).unwrap();
        let jb = batch::jacobians_batch(&mb, &[f], &bt.inputs()).unwrap();
        assert_all_close(&ja, &jb, 1e-14, &format!("axis {a} vs {b}"));
        // The angular column is the unit axis in the world.
        let base = Tf::from_h(&bt.base_pose);
        let joint_rot: Matrix3<f64> = base.rot * rpy_matrix([0.3, 0.2, 0.1]);
        let axis = Vector3::from_iterator(b.split(' ').map(|t| t.parse::<f64>().unwrap()));
        let want = joint_rot * axis.normalize();
        for row in 0..3 {
            assert_close(ja[(3 + row) * 7 + 6], want[row], 1e-14, "angular column");
        }
    }
}

#[test]
fn models_can_be_shared_across_threads() {
    fn assert_send_sync<T: Send + Sync + Clone>() {}
    assert_send_sync::<Model>();
    let model = planar_arm();
    let copy = model.clone();
    let tip = model.frame_index("tip").unwrap();
    let b = one_state(
        &Tf::identity(),
        &[0.1, 0.2],
        [0.0; 6],
        &[0.0; 2],
        [0.0; 6],
        &[0.0; 2],
    );
    let a = batch::forward_kinematics_batch(&model, &[tip], &b.inputs()).unwrap();
    let c = std::thread::scope(|sc| {
        sc.spawn(|| batch::forward_kinematics_batch(&copy, &[tip], &b.inputs()).unwrap())
            .join()
            .unwrap()
    });
    assert_eq!(a, c);
}

#[test]
fn mimic_tags_are_reported_as_warnings() {
    let urdf = r#"<robot name="r"><link name="a"/><link name="b"/><link name="c"/>
<joint name="j1" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/></joint>
<joint name="j2" type="revolute"><parent link="b"/><child link="c"/><axis xyz="0 1 0"/><mimic joint="j1" multiplier="2"/></joint>
</robot>"#;
    let model = Model::from_urdf_str(urdf, None).unwrap();
    assert_eq!(model.dofs(), 2);
    let mimic: Vec<_> = model
        .warnings()
        .iter()
        .filter(|w| w.contains("mimic"))
        .collect();
    assert_eq!(mimic.len(), 1, "{:?}", model.warnings());
    assert!(mimic[0].contains("j2"), "{:?}", model.warnings());
    // Neither joint has a <limit>: both are reported as unbounded too.
    assert_eq!(model.warnings().len(), 3, "{:?}", model.warnings());
}
