//! Hostile and broken input: every failure is the documented `KinError` variant with a message
//! that names the culprit, and nothing panics or hangs.

mod common;

use std::time::{Duration, Instant};

use common::*;
use pinkp_kin::batch::{self, Inputs};
use pinkp_kin::{KinError, Model, TextPos};
use rand::Rng;

fn parse(text: &str) -> Result<Model, KinError> {
    Model::from_urdf_str(text, None)
}

fn parse_err(text: &str) -> KinError {
    match parse(text) {
        Ok(m) => panic!(
            "expected an error, got a model with {} DoFs for\n{text}",
            m.dofs()
        ),
        Err(e) => e,
    }
}

/// 1-based line of the `nth` (0-based) occurrence of `needle`.
fn line_of(text: &str, needle: &str, nth: usize) -> u32 {
    let at = text
        .match_indices(needle)
        .nth(nth)
        .unwrap_or_else(|| panic!("{needle:?} not in text"))
        .0;
    1 + text[..at].matches('\n').count() as u32
}

#[track_caller]
fn assert_line(pos: Option<TextPos>, line: u32, err: &KinError) {
    let pos = pos.unwrap_or_else(|| panic!("no position in {err:?}"));
    assert_eq!(pos.line, line, "{err}");
    assert!(pos.column >= 1, "{err}");
    assert!(
        err.to_string().contains(&format!("line {line}")),
        "message does not give the line: {err}"
    );
}

#[track_caller]
fn assert_mentions(err: &KinError, words: &[&str]) {
    let msg = err.to_string();
    for w in words {
        assert!(msg.contains(w), "message {msg:?} does not mention {w:?}");
    }
}

/// A small valid tree: world -> a (revolute j1) -> b (fixed j2), a -> c (prismatic j3).
const GOOD: &str = r#"<?xml version="1.0"?>
<robot name="good">
  <link name="world"/>
  <link name="a"/>
  <link name="b"/>
  <link name="c"/>
  <joint name="j1" type="revolute">
    <parent link="world"/>
    <child link="a"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <joint name="j2" type="fixed">
    <origin xyz="0 0 0.5" rpy="0 0 0"/>
    <parent link="a"/>
    <child link="b"/>
  </joint>
  <joint name="j3" type="prismatic">
    <origin xyz="0.1 0 0"/>
    <parent link="a"/>
    <child link="c"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <sensor name="imu" type="accelerometer">
    <parent link="b"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
  </sensor>
</robot>
"#;

fn good_with(from: &str, to: &str) -> String {
    assert!(GOOD.contains(from), "{from:?} not in GOOD");
    GOOD.replacen(from, to, 1)
}

#[test]
fn the_good_template_is_good() {
    let m = parse(GOOD).unwrap();
    assert_eq!(m.joint_names(), ["j1", "j3"]);
    assert_eq!(m.link_names().len(), 4);
    assert_eq!(m.sensors().len(), 1);
}

// ---------------------------------------------------------------- XML level

#[test]
fn malformed_xml_reports_the_line() {
    let cases = [
        // A mismatched end tag on line 5.
        (
            "<robot name=\"r\">\n  <link name=\"a\"/>\n  <link name=\"b\">\n    <visual/>\n  </joint>\n</robot>\n",
            5,
        ),
        // An unterminated attribute value: detected where the next tag starts (line 4).
        ("<robot name=\"r\">\n  <link name=\"a\"/>\n  <link name=\"b>\n</robot>\n", 4),
        // Garbage markup on line 3.
        ("<robot name=\"r\">\n  <link name=\"a\"/>\n  << \n</robot>\n", 3),
        // A second root element on line 4.
        ("<robot name=\"r\">\n  <link name=\"a\"/>\n</robot>\n<robot name=\"s\"/>\n", 4),
    ];
    for (text, line) in cases {
        match parse_err(text) {
            KinError::Xml { pos, ref message } => {
                assert_eq!(pos.line, line, "{message} for\n{text}");
                assert!(!message.is_empty());
                let err = parse_err(text);
                assert_mentions(&err, &[&format!("line {line}")]);
            }
            e => panic!("expected Xml, got {e:?} for\n{text}"),
        }
    }
    // Truncated documents and empty input.
    for text in [
        "",
        "   \n",
        "<robot name=\"r\">\n  <link name=\"a\"/>\n",
        "<robot name=\"r\"><link name=\"a",
        &GOOD[..GOOD.len() / 2],
    ] {
        assert!(matches!(parse_err(text), KinError::Xml { .. }), "{text:?}");
    }
}

#[test]
fn entity_bombs_and_dtds_are_rejected_quickly() {
    let mut bomb =
        String::from("<?xml version=\"1.0\"?>\n<!DOCTYPE robot [\n  <!ENTITY lol \"lol\">\n");
    for i in 1..=9 {
        let prev = if i == 1 {
            "lol".to_string()
        } else {
            format!("lol{}", i - 1)
        };
        bomb.push_str(&format!(
            "  <!ENTITY lol{i} \"{}\">\n",
            format!("&{prev};").repeat(10)
        ));
    }
    bomb.push_str("]>\n<robot name=\"&lol9;\">\n  <link name=\"&lol9;\"/>\n</robot>\n");
    let quadratic = format!(
        "<?xml version=\"1.0\"?>\n<!DOCTYPE robot [<!ENTITY big \"{}\">]>\n<robot name=\"r\"><link name=\"{}\"/></robot>\n",
        "x".repeat(100_000),
        "&big;".repeat(10_000)
    );
    let external =
        "<?xml version=\"1.0\"?>\n<!DOCTYPE robot [<!ENTITY xxe SYSTEM \"file:///etc/passwd\">]>\n\
                    <robot name=\"&xxe;\"><link name=\"a\"/></robot>\n";
    for text in [bomb.as_str(), quadratic.as_str(), external] {
        let start = Instant::now();
        let err = parse_err(text);
        let took = start.elapsed();
        assert!(matches!(err, KinError::Xml { .. }), "{err:?}");
        assert!(took < Duration::from_secs(1), "took {took:?}");
        // Also through a file.
        let path = temp_path("bomb.urdf");
        std::fs::write(&path, text).unwrap();
        let start = Instant::now();
        let err = Model::from_urdf_file(&path, None).unwrap_err();
        assert!(matches!(err, KinError::Xml { .. }), "{err:?}");
        assert!(start.elapsed() < Duration::from_secs(1));
        std::fs::remove_file(&path).unwrap();
    }
}

/// A file name in the temp directory, unique to this process and test thread (the tests
/// remove the files they write).
fn temp_path(name: &str) -> std::path::PathBuf {
    let thread = format!("{:?}", std::thread::current().id()).replace(['(', ')'], "");
    std::env::temp_dir().join(format!(
        "pinkp_kin_hostile_{}_{thread}_{name}",
        std::process::id()
    ))
}

#[test]
fn random_bytes_are_rejected() {
    for seed in 0..300u64 {
        let mut r = rng(seed);
        let len = r.random_range(0..600);
        let bytes: Vec<u8> = (0..len).map(|_| r.random()).collect();
        let text = String::from_utf8_lossy(&bytes);
        let err = parse_err(&text);
        assert!(matches!(err, KinError::Xml { .. }), "seed {seed}: {err:?}");

        if seed % 5 == 0 {
            let path = temp_path(&format!("random{seed}.urdf"));
            std::fs::write(&path, &bytes).unwrap();
            match Model::from_urdf_file(&path, None) {
                Err(KinError::NotUtf8 { path: p }) => assert_eq!(p, path),
                Err(KinError::Xml { .. }) => assert!(std::str::from_utf8(&bytes).is_ok()),
                other => panic!("seed {seed}: {other:?}"),
            }
            std::fs::remove_file(&path).unwrap();
        }
    }
    // Valid XML that is not UTF-8 (Latin-1 é in a name).
    let path = temp_path("latin1.urdf");
    let mut bytes = b"<robot name=\"r\"><link name=\"caf".to_vec();
    bytes.extend_from_slice(&[0xe9]);
    bytes.extend_from_slice(b"\"/></robot>");
    std::fs::write(&path, &bytes).unwrap();
    assert!(matches!(
        Model::from_urdf_file(&path, None),
        Err(KinError::NotUtf8 { .. })
    ));
    std::fs::remove_file(&path).unwrap();
}

/// Token soup that looks like URDF: the parser may accept or reject it, but must not panic.
#[test]
fn urdf_like_token_soup_never_panics() {
    let tokens = [
        "<robot name=\"r\">",
        "</robot>",
        "<link name=\"a\">",
        "<link name=\"b\"/>",
        "</link>",
        "<joint name=\"j\" type=\"revolute\">",
        "<joint name=\"k\" type=\"fixed\">",
        "</joint>",
        "<parent link=\"a\"/>",
        "<child link=\"b\"/>",
        "<child link=\"a\"/>",
        "<axis xyz=\"0 0 1\"/>",
        "<axis xyz=\"nan 0 0\"/>",
        "<origin xyz=\"1 2 3\" rpy=\"0 0 0\"/>",
        "<origin xyz=\"1 2\"/>",
        "<limit velocity=\"1\"/>",
        "<sensor name=\"s\">",
        "</sensor>",
        "<mimic joint=\"j\"/>",
        "<visual><geometry><box size=\"1 1 1\"/></geometry></visual>",
        "<!-- c -->",
        "&amp;",
        "<",
        ">",
        "\"",
        " ",
        "\n",
        "<![CDATA[x]]>",
        "<?pi x?>",
    ];
    for seed in 0..300u64 {
        let mut r = rng(10_000 + seed);
        let mut text = String::from("<robot name=\"r\">");
        for _ in 0..r.random_range(0..40) {
            text.push_str(tokens[r.random_range(0..tokens.len())]);
        }
        if r.random_bool(0.8) {
            text.push_str("</robot>");
        }
        if let Ok(model) = parse(&text) {
            exercise(&model);
        } else if let Err(e) = parse(&text) {
            assert!(!e.to_string().is_empty());
        }
    }
}

/// Runs every batched query on a zero state of a model that parsed.
fn exercise(model: &Model) {
    let n = model.dofs();
    let b = Batch::of(&[State::zero(n)]);
    let frames = all_frames(model);
    let i = b.inputs();
    batch::forward_kinematics_batch(model, &frames, &i).unwrap();
    batch::jacobians_batch(model, &frames, &i).unwrap();
    batch::twists_batch(model, &frames, &i).unwrap();
    batch::classical_accelerations_batch(model, &frames, &i).unwrap();
    batch::pose_derivatives_batch(model, &frames, &i).unwrap();
    batch::twist_derivatives_batch(model, &frames, &i).unwrap();
}

#[test]
fn mutated_fixture_never_panics() {
    let original = read_fixture(FIXTURE_66).into_bytes();
    let mut r = rng(66);
    let (mut ok, mut err) = (0, 0);
    for round in 0..200 {
        let mut bytes = original.clone();
        for _ in 0..r.random_range(1..6) {
            let at = r.random_range(0..bytes.len());
            match r.random_range(0..6) {
                0 => bytes[at] = r.random(),
                1 => {
                    let end = (at + r.random_range(1..200)).min(bytes.len());
                    bytes.drain(at..end);
                }
                2 => {
                    let junk: Vec<u8> = (0..r.random_range(1..20)).map(|_| r.random()).collect();
                    bytes.splice(at..at, junk);
                }
                3 => bytes.truncate(at),
                4 => {
                    // Duplicate a slice (may duplicate links, joints or sensors).
                    let end = (at + r.random_range(1..2000)).min(bytes.len());
                    let copy = bytes[at..end].to_vec();
                    let to = r.random_range(0..bytes.len());
                    bytes.splice(to..to, copy);
                }
                _ => {
                    // Replace a digit run's neighbourhood by a hostile number.
                    let word = ["nan", "inf", "-inf", "1e309", "", "0 0", "1 2 3 4", "-0"]
                        [r.random_range(0..8)];
                    let end = (at + r.random_range(1..8)).min(bytes.len());
                    bytes.splice(at..end, word.bytes());
                }
            }
            if bytes.is_empty() {
                break;
            }
        }
        let text = String::from_utf8_lossy(&bytes);
        match Model::from_urdf_str(&text, None) {
            Ok(model) => {
                ok += 1;
                if round % 10 == 0 {
                    exercise(&model);
                }
            }
            Err(e) => {
                err += 1;
                assert!(!e.to_string().is_empty());
            }
        }
    }
    assert!(
        ok > 0 && err > 0,
        "ok {ok}, err {err}: the mutations should do both"
    );
}

/// Deeply nested elements must be refused with an error: urdf-rs would overflow the stack on
/// them, which aborts the whole process past any catch_unwind.
#[test]
fn deeply_nested_xml_is_rejected_without_overflowing_the_stack() {
    let depth = 100_000;
    let text = format!(
        "<robot name=\"r\"><link name=\"a\"/>{}{}</robot>",
        "<x>".repeat(depth),
        "</x>".repeat(depth)
    );
    let err = parse_err(&text);
    assert!(
        matches!(err, KinError::Xml { .. } | KinError::Urdf { .. }),
        "{err:?}"
    );
}

#[test]
fn moderately_nested_xml_is_fine() {
    let depth = 200;
    let text = format!(
        "<robot name=\"r\"><link name=\"a\"/>{}{}</robot>",
        "<x>".repeat(depth),
        "</x>".repeat(depth)
    );
    assert_eq!(parse(&text).unwrap().dofs(), 0);
}

// ---------------------------------------------------------------- tree structure

#[test]
fn no_links() {
    for text in [
        "<robot name=\"r\"></robot>",
        "<robot name=\"r\">\n  <material name=\"m\"/>\n</robot>",
    ] {
        let err = parse_err(text);
        assert!(matches!(err, KinError::Urdf { .. }), "{err:?}");
        assert_mentions(&err, &["link"]);
    }
    let err = parse_err("<notrobot>\n  <link name=\"a\"/>\n</notrobot>");
    assert!(matches!(err, KinError::Urdf { .. }), "{err:?}");
    assert_mentions(&err, &["notrobot"]);
}

#[test]
fn no_root() {
    let text = r#"<robot name="r">
  <link name="a"/>
  <link name="b"/>
  <joint name="ab" type="fixed"><parent link="a"/><child link="b"/></joint>
  <joint name="ba" type="fixed"><parent link="b"/><child link="a"/></joint>
</robot>"#;
    let err = parse_err(text);
    assert!(matches!(err, KinError::NoRoot), "{err:?}");
    assert_mentions(&err, &["root"]);
    // A single link that is its own child.
    let text = r#"<robot name="r"><link name="a"/>
<joint name="aa" type="revolute"><parent link="a"/><child link="a"/></joint></robot>"#;
    assert!(matches!(parse_err(text), KinError::NoRoot));
}

#[test]
fn several_roots() {
    let text = good_with(
        "  <link name=\"c\"/>\n",
        "  <link name=\"c\"/>\n  <link name=\"lonely\"/>\n  <link name=\"alone\"/>\n",
    );
    match parse_err(&text) {
        KinError::MultipleRoots { ref roots } => {
            assert_eq!(roots, &["world", "lonely", "alone"]);
            assert_mentions(&parse_err(&text), &["world", "lonely", "alone"]);
        }
        e => panic!("{e:?}"),
    }
}

#[test]
fn cycle_hanging_off_a_valid_tree() {
    let text = good_with(
        "</robot>",
        "  <link name=\"p\"/>\n  <link name=\"q\"/>\n  <link name=\"r\"/>\n  \
         <joint name=\"pq\" type=\"revolute\"><parent link=\"p\"/><child link=\"q\"/></joint>\n  \
         <joint name=\"qr\" type=\"revolute\"><parent link=\"q\"/><child link=\"r\"/></joint>\n  \
         <joint name=\"rp\" type=\"revolute\"><parent link=\"r\"/><child link=\"p\"/></joint>\n</robot>",
    );
    let err = parse_err(&text);
    match &err {
        KinError::Cycle { link, pos } => {
            assert!(["p", "q", "r"].contains(&link.as_str()), "{err}");
            assert_line(
                *pos,
                line_of(&text, &format!("<link name=\"{link}\""), 0),
                &err,
            );
            assert_mentions(&err, &[&format!("'{link}'")]);
        }
        e => panic!("{e:?}"),
    }
}

/// The link a `Cycle` error names must lie on the cycle. Here `x` hangs below the cycle
/// p -> q -> p; it comes first in the file, and the error names it.
#[test]

fn cycle_error_names_a_link_on_the_cycle() {
    let text = r#"<robot name="r">
  <link name="world"/>
  <link name="x"/>
  <link name="p"/>
  <link name="q"/>
  <joint name="qx" type="fixed"><parent link="q"/><child link="x"/></joint>
  <joint name="pq" type="fixed"><parent link="p"/><child link="q"/></joint>
  <joint name="qp" type="fixed"><parent link="q"/><child link="p"/></joint>
</robot>"#;
    match parse_err(text) {
        KinError::Cycle { link, .. } => {
            assert!(
                link == "p" || link == "q",
                "named '{link}', which is not on the cycle p -> q -> p"
            )
        }
        e => panic!("{e:?}"),
    }
}

#[test]
fn joint_with_unknown_links() {
    for (role, from, to) in [
        (
            "parent",
            "<parent link=\"a\"/>\n    <child link=\"c\"/>",
            "<parent link=\"ghost\"/>\n    <child link=\"c\"/>",
        ),
        ("child", "<child link=\"c\"/>", "<child link=\"ghost\"/>"),
    ] {
        let text = good_with(from, to);
        let err = parse_err(&text);
        match &err {
            KinError::JointUnknownLink {
                joint,
                role: r,
                link,
                pos,
            } => {
                assert_eq!(joint, "j3");
                assert_eq!(*r, role);
                assert_eq!(link, "ghost");
                assert_line(*pos, line_of(&text, "<joint name=\"j3\"", 0), &err);
                assert_mentions(&err, &["j3", "ghost", role]);
            }
            e => panic!("{e:?}"),
        }
    }
}

#[test]
fn link_with_two_parent_joints() {
    // j3 also makes b its child, which j2 already did.
    let text = good_with("<child link=\"c\"/>", "<child link=\"b\"/>");
    let err = parse_err(&text);
    match &err {
        KinError::TwoParents {
            link,
            first,
            second,
            pos,
        } => {
            assert_eq!(
                (link.as_str(), first.as_str(), second.as_str()),
                ("b", "j2", "j3")
            );
            assert_line(*pos, line_of(&text, "<joint name=\"j3\"", 0), &err);
            assert_mentions(&err, &["'b'", "j2", "j3"]);
        }
        e => panic!("{e:?}"),
    }
}

// ---------------------------------------------------------------- joint selection

#[test]
fn bad_joint_selections() {
    let sel = |names: &[&str]| Model::from_urdf_str(GOOD, Some(&strings(names)));
    match sel(&["j1", "nope"]) {
        Err(
            ref err @ KinError::UnknownJoint {
                ref name,
                ref known,
            },
        ) => {
            assert_eq!(name, "nope");
            assert!(known.contains("j1") && known.contains("j3"), "{known}");
            assert_mentions(err, &["nope"]);
        }
        other => panic!("{other:?}"),
    }
    match sel(&["j2"]) {
        Err(ref err @ KinError::FixedJointSelected { ref name }) => {
            assert_eq!(name, "j2");
            assert_mentions(err, &["j2", "fixed"]);
        }
        other => panic!("{other:?}"),
    }
    match sel(&["j3", "j1", "j3"]) {
        Err(ref err @ KinError::DuplicateSelection { ref name }) => {
            assert_eq!(name, "j3");
            assert_mentions(err, &["j3"]);
        }
        other => panic!("{other:?}"),
    }
    // A link name is not a joint.
    assert!(matches!(sel(&["a"]), Err(KinError::UnknownJoint { .. })));
    // The empty selection and a reordered one are fine.
    assert_eq!(sel(&[]).unwrap().dofs(), 0);
    assert_eq!(sel(&["j3", "j1"]).unwrap().joint_names(), ["j3", "j1"]);
    // The same through the file API on a fixture.
    let err = Model::from_urdf_file(FIXTURE_66, Some(&strings(&["jL5S1_roty", "jNotAJoint"])))
        .unwrap_err();
    assert!(matches!(err, KinError::UnknownJoint { ref name, .. } if name == "jNotAJoint"));
    let err = Model::from_urdf_file(FIXTURE_66, Some(&strings(&["jLeftHandCOM"]))).unwrap_err();
    assert!(
        matches!(err, KinError::FixedJointSelected { .. }),
        "{err:?}"
    );
}

// ---------------------------------------------------------------- joints and origins

#[test]
fn unsupported_joint_types() {
    for kind in ["floating", "planar", "spherical"] {
        let text = good_with(
            "name=\"j3\" type=\"prismatic\"",
            &format!("name=\"j3\" type=\"{kind}\""),
        );
        let err = parse_err(&text);
        match &err {
            KinError::UnsupportedJoint {
                joint,
                kind: k,
                pos,
            } => {
                assert_eq!(joint, "j3");
                assert_eq!(k, kind);
                assert_line(*pos, line_of(&text, "<joint name=\"j3\"", 0), &err);
                assert_mentions(&err, &["j3", kind]);
            }
            e => panic!("{e:?}"),
        }
    }
    // An unknown type is rejected by the URDF reader.
    let text = good_with("type=\"prismatic\"", "type=\"banana\"");
    assert!(matches!(parse_err(&text), KinError::Urdf { .. }));
}

#[test]
fn invalid_axes() {
    for (joint, from, axis) in [
        ("j1", "<axis xyz=\"0 0 1\"/>", "0 0 0"),
        ("j1", "<axis xyz=\"0 0 1\"/>", "NaN 0 1"),
        ("j1", "<axis xyz=\"0 0 1\"/>", "0 inf 0"),
        ("j1", "<axis xyz=\"0 0 1\"/>", "1e-300 0 0"),
        ("j3", "<axis xyz=\"1 0 0\"/>", "0 0 0"),
        ("j3", "<axis xyz=\"1 0 0\"/>", "0 nan 0"),
        ("j3", "<axis xyz=\"1 0 0\"/>", "1e309 0 0"),
    ] {
        let text = good_with(from, &format!("<axis xyz=\"{axis}\"/>"));
        let err = parse_err(&text);
        match &err {
            KinError::InvalidAxis { joint: j, pos, .. } => {
                assert_eq!(j, joint, "{axis}");
                assert_line(
                    *pos,
                    line_of(&text, &format!("<joint name=\"{joint}\""), 0),
                    &err,
                );
                assert_mentions(&err, &[joint]);
            }
            e => panic!("axis {axis}: {e:?}"),
        }
    }
    // A fixed joint's axis is irrelevant, even when zero (the fixtures have such).
    let text = good_with(
        "<parent link=\"a\"/>\n    <child link=\"b\"/>",
        "<parent link=\"a\"/>\n    <child link=\"b\"/>\n    <axis xyz=\"0 0 0\"/>",
    );
    assert!(parse(&text).is_ok());
}

#[test]
fn non_finite_origins() {
    for origin in [
        "xyz=\"0 NaN 0.5\" rpy=\"0 0 0\"",
        "xyz=\"0 0 0.5\" rpy=\"inf 0 0\"",
        "xyz=\"0 0 1e400\" rpy=\"0 0 0\"",
        "xyz=\"0 0 0.5\" rpy=\"0 0 -inf\"",
    ] {
        let text = good_with("xyz=\"0 0 0.5\" rpy=\"0 0 0\"", origin);
        let err = parse_err(&text);
        match &err {
            KinError::InvalidOrigin { what, name, pos } => {
                assert_eq!((*what, name.as_str()), ("joint", "j2"), "{origin}");
                assert_line(*pos, line_of(&text, "<joint name=\"j2\"", 0), &err);
                assert_mentions(&err, &["j2"]);
            }
            e => panic!("{origin}: {e:?}"),
        }
    }
    // The same for a sensor origin.
    let text = good_with(
        "xyz=\"0 0 0.1\" rpy=\"0 0 0\"",
        "xyz=\"0 0 0.1\" rpy=\"0 nan 0\"",
    );
    let err = parse_err(&text);
    match &err {
        KinError::InvalidOrigin { what, name, pos } => {
            assert_eq!((*what, name.as_str()), ("sensor", "imu"));
            assert_line(*pos, line_of(&text, "<sensor name=\"imu\"", 0), &err);
        }
        e => panic!("{e:?}"),
    }
    // A malformed sensor origin is an error naming the sensor and its line.
    let text = good_with("xyz=\"0 0 0.1\" rpy=\"0 0 0\"", "xyz=\"0 0\"");
    let err = parse_err(&text);
    assert!(matches!(err, KinError::Urdf { .. }), "{err:?}");
    let line = line_of(&text, "<sensor name=\"imu\"", 0);
    assert_mentions(&err, &["imu", &format!("line {line}")]);
}

#[test]
fn duplicate_names() {
    // Duplicate link.
    let text = good_with(
        "  <link name=\"c\"/>\n",
        "  <link name=\"c\"/>\n  <link name=\"a\"/>\n",
    );
    let err = parse_err(&text);
    match &err {
        KinError::Duplicate { what, name, pos } => {
            assert_eq!((*what, name.as_str()), ("link", "a"));
            let lines = [
                line_of(&text, "<link name=\"a\"", 0),
                line_of(&text, "<link name=\"a\"", 1),
            ];
            assert!(lines.contains(&pos.expect("a position").line), "{err}");
            assert_mentions(&err, &["'a'", "link"]);
        }
        e => panic!("{e:?}"),
    }
    // Duplicate joint (the second j1 attaches a new link, so only the name clashes).
    let text = good_with(
        "  <sensor",
        "  <link name=\"d\"/>\n  <joint name=\"j1\" type=\"fixed\"><parent link=\"c\"/><child link=\"d\"/></joint>\n  <sensor",
    );
    let err = parse_err(&text);
    match &err {
        KinError::Duplicate { what, name, pos } => {
            assert_eq!((*what, name.as_str()), ("joint", "j1"));
            let lines = [
                line_of(&text, "<joint name=\"j1\"", 0),
                line_of(&text, "<joint name=\"j1\"", 1),
            ];
            assert!(lines.contains(&pos.expect("a position").line), "{err}");
            assert_mentions(&err, &["'j1'", "joint"]);
        }
        e => panic!("{e:?}"),
    }
    // A sensor named like a link, and two sensors with one name: frames share a namespace.
    for extra in [
        "<sensor name=\"b\" type=\"gyroscope\"><parent link=\"a\"/></sensor>\n",
        "<sensor name=\"imu\" type=\"gyroscope\"><parent link=\"a\"/></sensor>\n",
    ] {
        let text = good_with("</robot>", &format!("{extra}</robot>"));
        let err = parse_err(&text);
        match &err {
            KinError::Duplicate { what, pos, .. } => {
                assert_eq!(*what, "frame");
                assert_line(*pos, line_of(&text, extra, 0), &err);
            }
            e => panic!("{e:?}"),
        }
    }
}

#[test]
fn sensor_with_unknown_parent_link() {
    let text = good_with(
        "<parent link=\"b\"/>\n    <origin xyz=\"0 0 0.1\"",
        "<parent link=\"nowhere\"/>\n    <origin xyz=\"0 0 0.1\"",
    );
    let err = parse_err(&text);
    match &err {
        KinError::SensorUnknownLink { sensor, link, pos } => {
            assert_eq!((sensor.as_str(), link.as_str()), ("imu", "nowhere"));
            assert_line(*pos, line_of(&text, "<sensor name=\"imu\"", 0), &err);
            assert_mentions(&err, &["imu", "nowhere"]);
        }
        e => panic!("{e:?}"),
    }
    // A sensor without a parent is an error naming it.
    let text = good_with(
        "<parent link=\"b\"/>\n    <origin xyz=\"0 0 0.1\"",
        "<origin xyz=\"0 0 0.1\"",
    );
    let err = parse_err(&text);
    assert!(matches!(err, KinError::Urdf { .. }), "{err:?}");
    assert_mentions(&err, &["imu"]);
}

#[test]
fn missing_and_unreadable_files() {
    let path = temp_path("does_not_exist.urdf");
    match Model::from_urdf_file(&path, None) {
        Err(ref err @ KinError::FileNotFound { path: ref p }) => {
            assert_eq!(p, &path);
            assert_mentions(err, &["does_not_exist.urdf"]);
        }
        other => panic!("{other:?}"),
    }
    // A directory is not a file.
    let dir = std::env::temp_dir();
    assert!(matches!(
        Model::from_urdf_file(&dir, None),
        Err(KinError::Io { .. })
    ));
}

// ---------------------------------------------------------------- batched calls

fn good_model() -> Model {
    parse(GOOD).unwrap()
}

/// Owned arrays for `count` valid states of the GOOD model (n = 2).
fn arrays(count: usize) -> Batch {
    let mut r = rng(9);
    Batch::of(
        &(0..count)
            .map(|_| State::random(&mut r, 2))
            .collect::<Vec<_>>(),
    )
}

/// Every batched function with `inputs`, for the frames given.
fn all_queries(
    model: &Model,
    frames: &[usize],
    i: &Inputs<'_>,
) -> Vec<(&'static str, Result<(), KinError>)> {
    let count = i.base_pose.len() / 16;
    let l = frames.len();
    let (gp, gr, gv) = (
        vec![0.5; count * l * 3],
        vec![0.5; count * l * 9],
        vec![0.5; count * l * 6],
    );
    vec![
        (
            "fk",
            batch::forward_kinematics_batch(model, frames, i).map(drop),
        ),
        (
            "jacobians",
            batch::jacobians_batch(model, frames, i).map(drop),
        ),
        ("twists", batch::twists_batch(model, frames, i).map(drop)),
        (
            "accelerations",
            batch::classical_accelerations_batch(model, frames, i).map(drop),
        ),
        (
            "pose derivatives",
            batch::pose_derivatives_batch(model, frames, i).map(drop),
        ),
        (
            "twist derivatives",
            batch::twist_derivatives_batch(model, frames, i).map(drop),
        ),
        (
            "poses vjp",
            batch::poses_vjp_batch(model, frames, i, &gp, &gr).map(drop),
        ),
        (
            "twists vjp",
            batch::twists_vjp_batch(model, frames, i, &gv).map(drop),
        ),
    ]
}

/// Which queries read which arrays.
fn reads(query: &str, field: &str) -> bool {
    let velocity = ["twists", "accelerations", "twist derivatives", "twists vjp"];
    match field {
        "base_pose" | "s" => true,
        "base_twist" | "sdot" => velocity.contains(&query),
        _ => query == "accelerations",
    }
}

const FIELDS: [&str; 6] = [
    "base_pose",
    "s",
    "base_twist",
    "sdot",
    "base_acceleration",
    "sddot",
];

fn field_mut<'a>(b: &'a mut Batch, field: &str) -> &'a mut Vec<f64> {
    match field {
        "base_pose" => &mut b.base_pose,
        "s" => &mut b.s,
        "base_twist" => &mut b.base_twist,
        "sdot" => &mut b.sdot,
        "base_acceleration" => &mut b.base_acceleration,
        _ => &mut b.sddot,
    }
}

#[test]
fn valid_batches_pass_every_query() {
    let model = good_model();
    let frames = all_frames(&model);
    for count in [0, 1, 5, 40] {
        let b = arrays(count);
        for (q, res) in all_queries(&model, &frames, &b.inputs()) {
            res.unwrap_or_else(|e| panic!("{q} with {count} states: {e}"));
        }
    }
    // No frames at all is fine too.
    let b = arrays(3);
    for (q, res) in all_queries(&model, &[], &b.inputs()) {
        res.unwrap_or_else(|e| panic!("{q} without frames: {e}"));
    }
    let out = batch::forward_kinematics_batch(&model, &[], &b.inputs()).unwrap();
    assert!(out.is_empty());
}

#[test]
fn wrong_lengths_are_shape_errors() {
    let model = good_model();
    let frames = all_frames(&model);
    for field in FIELDS {
        for delta in [-1i64, 1, 7] {
            let mut b = arrays(3);
            let v = field_mut(&mut b, field);
            if delta < 0 {
                v.pop();
            } else {
                v.extend(std::iter::repeat_n(0.0, delta as usize));
            }
            let got_len = field_mut(&mut b, field).len();
            for (q, res) in all_queries(&model, &frames, &b.inputs()) {
                if !reads(q, field) {
                    assert!(res.is_ok(), "{q} does not read {field}: {res:?}");
                    continue;
                }
                match res {
                    Err(ref err @ KinError::Shape { name, got, .. }) => {
                        assert_eq!(name, field, "{q}");
                        assert_eq!(got, got_len, "{q}");
                        assert_mentions(err, &[field]);
                    }
                    other => panic!("{q}, {field} {delta:+}: {other:?}"),
                }
            }
        }
    }
    // Mis-sized upstream gradients.
    let b = arrays(2);
    let i = b.inputs();
    let l = frames.len();
    let good_p = vec![0.0; 2 * l * 3];
    let good_r = vec![0.0; 2 * l * 9];
    let bad = vec![0.0; 5];
    let e = batch::poses_vjp_batch(&model, &frames, &i, &bad, &good_r).unwrap_err();
    assert!(
        matches!(
            e,
            KinError::Shape {
                name: "grad_pos",
                ..
            }
        ),
        "{e:?}"
    );
    let e = batch::poses_vjp_batch(&model, &frames, &i, &good_p, &bad).unwrap_err();
    assert!(
        matches!(
            e,
            KinError::Shape {
                name: "grad_rot",
                ..
            }
        ),
        "{e:?}"
    );
    let e = batch::twists_vjp_batch(&model, &frames, &i, &bad).unwrap_err();
    assert!(
        matches!(
            e,
            KinError::Shape {
                name: "grad_twist",
                ..
            }
        ),
        "{e:?}"
    );
    // States inconsistent between arrays: 2 base poses, 3 states of s.
    let b3 = arrays(3);
    let mixed = Inputs {
        s: &b3.s,
        ..b.inputs()
    };
    let e = batch::forward_kinematics_batch(&model, &frames, &mixed).unwrap_err();
    assert!(
        matches!(
            e,
            KinError::Shape {
                name: "s",
                expected: 4,
                got: 6,
                ..
            }
        ),
        "{e:?}"
    );
}

#[test]
fn non_finite_inputs_are_rejected_with_their_state() {
    let model = good_model();
    let frames = all_frames(&model);
    for field in FIELDS {
        for (bad, state) in [(f64::NAN, 0), (f64::INFINITY, 2), (f64::NEG_INFINITY, 4)] {
            let mut b = arrays(5);
            let v = field_mut(&mut b, field);
            let width = v.len() / 5;
            // The last number of the state (for base_pose, the 1 of the last row).
            v[width * state + width - 1] = bad;
            for (q, res) in all_queries(&model, &frames, &b.inputs()) {
                if !reads(q, field) {
                    assert!(res.is_ok(), "{q} does not read {field}: {res:?}");
                    continue;
                }
                match res {
                    Err(ref err @ KinError::NonFinite { name, state: s }) => {
                        assert_eq!((name, s), (field, state), "{q}");
                        assert_mentions(err, &[field, &format!("state {state}")]);
                    }
                    other => panic!("{q}, {field} = {bad} in state {state}: {other:?}"),
                }
            }
        }
    }
}

#[test]
fn non_rigid_base_poses_are_rejected() {
    let model = good_model();
    let frames = all_frames(&model);
    let rigid = Tf::new(
        rot_z(0.3) * rot_x(1.1),
        nalgebra::Vector3::new(1.0, 2.0, 3.0),
    )
    .to_h();
    let mut cases: Vec<(&str, [f64; 16])> = Vec::new();
    let mut scaled = rigid;
    for r in 0..3 {
        for c in 0..3 {
            scaled[4 * r + c] *= 2.0;
        }
    }
    cases.push(("scaled", scaled));
    let mut reflected = rigid;
    for r in 0..3 {
        reflected[4 * r] = -reflected[4 * r];
    }
    cases.push(("reflection", reflected));
    let mut sheared = rigid;
    sheared[1] += 0.01;
    cases.push(("sheared", sheared));
    let mut last_row = rigid;
    last_row[12] = 0.5;
    cases.push(("last row", last_row));
    let mut w = rigid;
    w[15] = 2.0;
    cases.push(("w = 2", w));
    cases.push(("zero", [0.0; 16]));
    for (what, pose) in cases {
        let mut b = arrays(3);
        b.base_pose[16..32].copy_from_slice(&pose);
        for (q, res) in all_queries(&model, &frames, &b.inputs()) {
            match res {
                Err(ref err @ KinError::InvalidBasePose { state, ref reason }) => {
                    assert_eq!(state, 1, "{q}, {what}");
                    assert!(!reason.is_empty());
                    assert_mentions(err, &["state 1"]);
                }
                other => panic!("{q}, {what}: {other:?}"),
            }
        }
    }
    // Float32-level noise on a rigid pose is accepted.
    let mut b = arrays(1);
    for v in b.base_pose.iter_mut().take(11) {
        *v += 1e-7;
    }
    for (q, res) in all_queries(&model, &frames, &b.inputs()) {
        res.unwrap_or_else(|e| panic!("{q}: {e}"));
    }
}

/// Validation must not depend on how many numbers a query returns: with no frames (or, for
/// the VJPs, a model without DoFs) invalid states are currently accepted.
#[test]

fn invalid_states_are_rejected_even_when_the_output_is_empty() {
    let model = good_model();
    let mut b = arrays(2);
    b.base_pose[3] = f64::NAN;
    let e = batch::forward_kinematics_batch(&model, &[], &b.inputs());
    assert!(
        matches!(
            e,
            Err(KinError::NonFinite {
                name: "base_pose",
                state: 0
            })
        ),
        "{e:?}"
    );
    let rigid = parse("<robot name=\"r\"><link name=\"a\"/></robot>").unwrap();
    let (bp, s) = ([2.0; 16], []);
    let i = Inputs {
        base_pose: &bp,
        s: &s,
        ..Default::default()
    };
    let e = batch::poses_vjp_batch(&rigid, &[0], &i, &[0.0; 3], &[0.0; 9]);
    assert!(
        matches!(e, Err(KinError::InvalidBasePose { state: 0, .. })),
        "{e:?}"
    );
}

#[test]
fn unknown_frames() {
    let model = good_model();
    let count = model.link_names().len() + model.sensors().len();
    let b = arrays(2);
    for frames in [vec![count], vec![0, 1, count + 10], vec![usize::MAX]] {
        for (q, res) in all_queries(&model, &frames, &b.inputs()) {
            match res {
                Err(KinError::UnknownFrame { ref name }) => {
                    let bad = frames.iter().find(|&&f| f >= count).unwrap();
                    assert!(name.contains(&bad.to_string()), "{q}: {name}");
                }
                other => panic!("{q} with frames {frames:?}: {other:?}"),
            }
        }
    }
    match model.frame_index("nope") {
        Err(ref err @ KinError::UnknownFrame { ref name }) => {
            assert_eq!(name, "nope");
            assert_mentions(err, &["nope"]);
        }
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        model.frame_indices(&["a", "imu", "zzz"]),
        Err(KinError::UnknownFrame { ref name }) if name == "zzz"
    ));
    assert_eq!(model.frame_indices(&["a", "imu"]).unwrap(), vec![1, 4]);
    // Joint names are not frames.
    assert!(model.frame_index("j1").is_err());
}
