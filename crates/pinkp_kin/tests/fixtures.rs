//! The three real human fixtures: they parse to the right models, the paper's 31-joint selection
//! works on them, and sensor frames sit where their `<sensor>` tags put them.

mod common;

use common::*;
use nalgebra::{Matrix3, Vector3};
use pinkp_kin::batch;
use pinkp_kin::Model;

/// (name, type, parent link, xyz, rpy) of a `<sensor>` tag.
type SensorTag = (String, String, String, [f64; 3], [f64; 3]);

/// What the fixture file says, read with roxmltree independently of the crate.
struct FileFacts {
    links: Vec<String>,
    revolute: Vec<String>,
    fixed: usize,
    other_joints: usize,
    sensors: Vec<SensorTag>,
}

fn triple(s: Option<&str>) -> [f64; 3] {
    let v: Vec<f64> = s
        .unwrap_or("0 0 0")
        .split_whitespace()
        .map(|t| t.parse().unwrap())
        .collect();
    [v[0], v[1], v[2]]
}

fn file_facts(text: &str) -> FileFacts {
    let doc = roxmltree::Document::parse(text).unwrap();
    let robot = doc.root_element();
    let mut facts = FileFacts {
        links: Vec::new(),
        revolute: Vec::new(),
        fixed: 0,
        other_joints: 0,
        sensors: Vec::new(),
    };
    for node in robot.children().filter(|n| n.is_element()) {
        match node.tag_name().name() {
            "link" => facts.links.push(node.attribute("name").unwrap().into()),
            "joint" => match node.attribute("type").unwrap() {
                "revolute" => facts.revolute.push(node.attribute("name").unwrap().into()),
                "fixed" => facts.fixed += 1,
                _ => facts.other_joints += 1,
            },
            "sensor" => {
                let child = |tag: &str| node.children().find(|c| c.has_tag_name(tag));
                let origin = child("origin");
                facts.sensors.push((
                    node.attribute("name").unwrap().into(),
                    node.attribute("type").unwrap_or("").into(),
                    child("parent").unwrap().attribute("link").unwrap().into(),
                    triple(origin.and_then(|o| o.attribute("xyz"))),
                    triple(origin.and_then(|o| o.attribute("rpy"))),
                ));
            }
            _ => {}
        }
    }
    facts
}

#[test]
fn fixtures_parse_to_the_expected_models() {
    for (path, dofs) in FIXTURES {
        let text = read_fixture(path);
        let facts = file_facts(&text);
        // Counted in the file: all DoFs revolute, exactly two fixed joints, a tree.
        assert_eq!(facts.revolute.len(), dofs, "{path}");
        assert_eq!(facts.fixed, 2, "{path}");
        assert_eq!(facts.other_joints, 0, "{path}");
        assert_eq!(facts.links.len(), dofs + 2 + 1, "{path}");
        assert_eq!(facts.sensors.len(), 34, "{path}");

        let from_file = load_fixture(path);
        let from_str = Model::from_urdf_str(&text, None).unwrap();
        for model in [&from_file, &from_str] {
            assert_eq!(model.dofs(), dofs, "{path}");
            assert_eq!(model.joint_names(), facts.revolute.as_slice(), "{path}");
            assert_eq!(model.link_names(), facts.links.as_slice(), "{path}");
            assert_eq!(model.link_names().len(), model.dofs() + 2 + 1, "{path}");
            assert_eq!(model.sensors().len(), 34, "{path}");
            assert!(
                model.warnings().is_empty(),
                "{path}: {:?}",
                model.warnings()
            );
            assert_eq!(model.root_link(), "Pelvis", "{path}");
            assert_eq!(model.name(), "XSensStyleModel_template", "{path}");
            for (i, link) in model.link_names().iter().enumerate() {
                assert_eq!(model.frame_index(link).unwrap(), i, "{path}: {link}");
            }
            for (i, s) in model.sensors().iter().enumerate() {
                let (name, kind, link, xyz, rpy) = &facts.sensors[i];
                assert_eq!(&s.name, name);
                assert_eq!(&s.kind, kind);
                assert_eq!(&s.link, link);
                assert_eq!(model.frame_index(name).unwrap(), facts.links.len() + i);
                assert_all_close(s.origin.pos.as_slice(), xyz, 1e-15, name);
                assert_all_close(
                    s.origin.rot.as_slice(),
                    rpy_matrix(*rpy).as_slice(),
                    1e-14,
                    name,
                );
            }
        }
        let kinds: Vec<&str> = from_file
            .sensors()
            .iter()
            .map(|s| s.kind.as_str())
            .collect();
        assert_eq!(kinds.iter().filter(|k| **k == "accelerometer").count(), 17);
        assert_eq!(kinds.iter().filter(|k| **k == "gyroscope").count(), 17);
    }
}

#[test]
fn the_two_48_dof_subjects_share_the_topology_but_not_the_dimensions() {
    let (a, b) = (load_fixture(FIXTURE_48A), load_fixture(FIXTURE_48B));
    assert_eq!(a.joint_names(), b.joint_names());
    assert_eq!(a.link_names(), b.link_names());
    let frames = all_frames(&a);
    let st = Batch::of(&[State::zero(48)]);
    let pa = batch::forward_kinematics_batch(&a, &frames, &st.inputs()).unwrap();
    let pb = batch::forward_kinematics_batch(&b, &frames, &st.inputs()).unwrap();
    assert!(pa.iter().zip(&pb).any(|(x, y)| (x - y).abs() > 1e-3));
}

#[test]
fn human_stands_upright_at_the_zero_state() {
    for (path, dofs) in FIXTURES {
        let model = load_fixture(path);
        let st = Batch::of(&[State::zero(dofs)]);
        let names = [
            "Pelvis",
            "Head",
            "LeftFoot",
            "RightFoot",
            "LeftHand",
            "RightHand",
        ];
        let frames = model.frame_indices(&names).unwrap();
        let p = batch::forward_kinematics_batch(&model, &frames, &st.inputs()).unwrap();
        let z = |i: usize| p[16 * i + 11];
        let y = |i: usize| p[16 * i + 7];
        assert_eq!(z(0), 0.0, "{path}: the pelvis is the base");
        assert!(z(1) > 0.4, "{path}: head above the pelvis");
        assert!(z(2) < -0.6 && z(3) < -0.6, "{path}: feet below the pelvis");
        assert!(
            y(2) > 0.0 && y(3) < 0.0,
            "{path}: left foot at +y, right foot at -y"
        );
        assert!(
            y(4) > 0.0 && y(5) < 0.0,
            "{path}: left hand at +y, right hand at -y"
        );
    }
}

#[test]
fn the_31_joint_selection_works_on_the_fixtures() {
    let sel = strings(&JOINTS_31);
    for (path, _) in FIXTURES {
        let text = read_fixture(path);
        let full = Model::from_urdf_str(&text, None).unwrap();
        let part = Model::from_urdf_file(path, Some(&sel)).unwrap();
        assert_eq!(part.dofs(), 31);
        assert_eq!(part.joint_names(), sel.as_slice());
        assert_eq!(part.link_names(), full.link_names());
        assert_eq!(part.sensors(), full.sensors());
        assert!(part.warnings().is_empty());

        let frames = all_frames(&full);
        let mut r = rng(31);
        let states: Vec<State> = (0..3).map(|_| State::random(&mut r, 31)).collect();
        let full_states: Vec<State> = states
            .iter()
            .map(|st| {
                let mut f = State::zero(full.dofs());
                f.base = st.base;
                f.base_twist = st.base_twist;
                f.base_acceleration = st.base_acceleration;
                for (k, name) in sel.iter().enumerate() {
                    let i = full.joint_names().iter().position(|j| j == name).unwrap();
                    f.s[i] = st.s[k];
                    f.sdot[i] = st.sdot[k];
                    f.sddot[i] = st.sddot[k];
                }
                f
            })
            .collect();
        let (a, b) = (Batch::of(&states), Batch::of(&full_states));
        let pa = batch::forward_kinematics_batch(&part, &frames, &a.inputs()).unwrap();
        let pb = batch::forward_kinematics_batch(&full, &frames, &b.inputs()).unwrap();
        assert_all_close(&pa, &pb, 1e-12, &format!("{path}: poses"));
        let va = batch::twists_batch(&part, &frames, &a.inputs()).unwrap();
        let vb = batch::twists_batch(&full, &frames, &b.inputs()).unwrap();
        assert_all_close(&va, &vb, 1e-12, &format!("{path}: twists"));
        let aa = batch::classical_accelerations_batch(&part, &frames, &a.inputs()).unwrap();
        let ab = batch::classical_accelerations_batch(&full, &frames, &b.inputs()).unwrap();
        assert_all_close(&aa, &ab, 1e-12, &format!("{path}: accelerations"));
        let (na, nb) = (31, full.dofs());
        let ja = batch::jacobians_batch(&part, &frames, &a.inputs()).unwrap();
        let jb = batch::jacobians_batch(&full, &frames, &b.inputs()).unwrap();
        let cols: Vec<usize> = sel
            .iter()
            .map(|name| full.joint_names().iter().position(|j| j == name).unwrap())
            .collect();
        for blk in 0..states.len() * frames.len() {
            for row in 0..6 {
                let ra = &ja[(blk * 6 + row) * (6 + na)..][..6 + na];
                let rb = &jb[(blk * 6 + row) * (6 + nb)..][..6 + nb];
                assert_all_close(&ra[..6], &rb[..6], 1e-12, "base columns");
                for (k, &i) in cols.iter().enumerate() {
                    assert_close(ra[6 + k], rb[6 + i], 1e-12, &sel[k]);
                }
            }
        }
    }
}

#[test]
fn sensor_frames_are_their_links_composed_with_the_sensor_origin() {
    for (path, dofs) in FIXTURES {
        let text = read_fixture(path);
        let facts = file_facts(&text);
        let model = load_fixture(path);
        let mut r = rng(8);
        let states: Vec<State> = (0..3).map(|_| State::random(&mut r, dofs)).collect();
        let b = Batch::of(&states);
        let frames = all_frames(&model);
        let poses = batch::forward_kinematics_batch(&model, &frames, &b.inputs()).unwrap();
        let twists = batch::twists_batch(&model, &frames, &b.inputs()).unwrap();
        let l = frames.len();
        for si in 0..states.len() {
            for (k, (name, _, link, xyz, rpy)) in facts.sensors.iter().enumerate() {
                let fs = model.frame_index(name).unwrap();
                let fl = model.frame_index(link).unwrap();
                let link_pose = Tf::from_h(&poses[16 * (si * l + fl)..]);
                // Once with the origin read from the file by this test, once with the crate's.
                let from_file = link_pose.compose(&Tf::from_xyz_rpy(*xyz, *rpy));
                let origin = &model.sensors()[k].origin;
                let from_crate = link_pose.compose(&Tf::new(origin.rot, origin.pos));
                let got = Tf::from_h(&poses[16 * (si * l + fs)..]);
                for want in [from_file, from_crate] {
                    assert_all_close(got.pos.as_slice(), want.pos.as_slice(), 1e-12, name);
                    assert_all_close(got.rot.as_slice(), want.rot.as_slice(), 1e-12, name);
                }
                // Rigidly attached: same angular velocity, linear velocity carried by ω × r.
                let vl = &twists[6 * (si * l + fl)..][..6];
                let vs = &twists[6 * (si * l + fs)..][..6];
                let w = Vector3::new(vl[3], vl[4], vl[5]);
                let lever: Vector3<f64> = got.pos - link_pose.pos;
                let want_v = Vector3::new(vl[0], vl[1], vl[2]) + w.cross(&lever);
                assert_all_close(&vs[..3], want_v.as_slice(), 1e-12, name);
                assert_all_close(&vs[3..], &vl[3..], 1e-15, name);
            }
        }
        // A sensor's rotation is a proper rotation.
        for s in model.sensors() {
            let rot: Matrix3<f64> = s.origin.rot;
            assert!((rot.transpose() * rot - Matrix3::identity()).abs().max() < 1e-14);
            assert!((rot.determinant() - 1.0).abs() < 1e-14);
        }
    }
}
