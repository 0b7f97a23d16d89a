//! URDF files: the kinematic chain of a robot arm from its base link to its tip link
//! (docs/nonlinear.md §9.9), for the `serial_arm` model kind.
//!
//! Only what forward kinematics needs is read: every `<link name>` and, of every
//! `<joint name type>`, its `<parent link>`, `<child link>`, `<origin xyz rpy>`,
//! `<axis xyz>`, `<limit lower upper velocity>` and `<mimic>`. Visual, collision, inertial,
//! transmission and simulator elements are skipped. The XML is read by `quick-xml` as a
//! stream of events (no tree, no entity expansion beyond XML's five); see docs/dependencies.md.

use std::collections::HashMap;
use std::path::Path;

use apcd::nonlinear::{rotation_from_rpy, ChainJoint, JointMotion};
use nalgebra::Vector3;
use quick_xml::events::{BytesStart, Event};
use quick_xml::Reader;

use crate::error::{FormatError, Location, Result};

/// A joint as its URDF element gives it.
#[derive(Debug, Clone, PartialEq)]
struct UrdfJoint {
    name: String,
    kind: String,
    parent: Option<String>,
    child: Option<String>,
    xyz: [f64; 3],
    rpy: [f64; 3],
    axis: [f64; 3],
    limits: Option<[f64; 2]>,
    velocity: Option<f64>,
    mimic: bool,
}

/// The links and joints of a URDF's `<robot>`.
#[derive(Debug, Clone, PartialEq)]
pub struct UrdfRobot {
    /// The `<robot name>`.
    pub name: String,
    links: Vec<String>,
    joints: Vec<UrdfJoint>,
}

fn invalid(path: &Path, element: &str, message: impl Into<String>) -> FormatError {
    FormatError::invalid(path, Location::field(element), message)
}

/// The attribute `key` of element `e`, unescaped.
fn attribute(e: &BytesStart<'_>, key: &str, path: &Path, element: &str) -> Result<Option<String>> {
    for a in e.attributes() {
        let a = a.map_err(|err| invalid(path, element, format!("malformed attribute: {err}")))?;
        if a.key.as_ref() == key.as_bytes() {
            let v = a
                .unescape_value()
                .map_err(|err| invalid(path, element, format!("attribute {key}: {err}")))?;
            return Ok(Some(v.into_owned()));
        }
    }
    Ok(None)
}

/// `n` numbers separated by white space, from attribute `key` of `element`.
fn numbers<const N: usize>(text: &str, path: &Path, element: &str, key: &str) -> Result<[f64; N]> {
    let parts: Vec<&str> = text.split_whitespace().collect();
    let bad = || {
        invalid(
            path,
            element,
            format!("{key}=\"{text}\": expected {N} finite numbers"),
        )
    };
    if parts.len() != N {
        return Err(bad());
    }
    let mut out = [0.0; N];
    for (o, p) in out.iter_mut().zip(parts) {
        *o = p.parse::<f64>().map_err(|_| bad())?;
        if !o.is_finite() {
            return Err(bad());
        }
    }
    Ok(out)
}

/// One number from attribute `key` of `element`.
fn number(text: &str, path: &Path, element: &str, key: &str) -> Result<f64> {
    numbers::<1>(text, path, element, key).map(|[v]| v)
}

/// Parses the contents of a URDF file; `path` is only used in messages.
///
/// # Errors
/// Malformed XML, no `<robot>` root, a link or joint without a name or a name used twice,
/// a joint without `type`, `<parent>` or `<child>`, malformed numbers — each naming the
/// element (`joint panda_joint3`, `link panda_link2`).
pub fn parse_urdf(bytes: &[u8], path: &Path) -> Result<UrdfRobot> {
    let mut reader = Reader::from_reader(crate::io::without_bom(bytes));
    reader.config_mut().trim_text(true);
    let mut robot: Option<String> = None;
    let mut links: Vec<String> = Vec::new();
    let mut joints: Vec<UrdfJoint> = Vec::new();
    // The open elements' names, the root first.
    let mut stack: Vec<Vec<u8>> = Vec::new();
    let mut buf = Vec::new();
    loop {
        let event = reader.read_event_into(&mut buf).map_err(|e| {
            invalid(
                path,
                "(XML)",
                format!("malformed XML at byte {}: {e}", reader.error_position()),
            )
        })?;
        let (e, empty) = match &event {
            Event::Start(e) => (e.clone(), false),
            Event::Empty(e) => (e.clone(), true),
            Event::End(_) => {
                stack.pop();
                buf.clear();
                continue;
            }
            Event::Eof => {
                if let Some(open) = stack.last() {
                    return Err(invalid(
                        path,
                        "(XML)",
                        format!(
                            "the file ends inside <{}> (truncated?)",
                            String::from_utf8_lossy(open)
                        ),
                    ));
                }
                break;
            }
            _ => {
                buf.clear();
                continue;
            }
        };
        let name = e.local_name().as_ref().to_vec();
        let depth = stack.len();
        match (depth, name.as_slice()) {
            (0, b"robot") => {
                robot = Some(attribute(&e, "name", path, "robot")?.unwrap_or_default());
            }
            (0, other) => {
                return Err(invalid(
                    path,
                    "(root)",
                    format!(
                        "expected a <robot> element, found <{}>",
                        String::from_utf8_lossy(other)
                    ),
                ))
            }
            (1, b"link") => {
                let n = attribute(&e, "name", path, "link")?
                    .ok_or_else(|| invalid(path, "link", "a <link> without a name"))?;
                if links.contains(&n) {
                    return Err(invalid(
                        path,
                        &format!("link {n}"),
                        "the name is used twice",
                    ));
                }
                links.push(n);
            }
            (1, b"joint") => {
                let n = attribute(&e, "name", path, "joint")?
                    .ok_or_else(|| invalid(path, "joint", "a <joint> without a name"))?;
                let element = format!("joint {n}");
                if joints.iter().any(|j| j.name == n) {
                    return Err(invalid(path, &element, "the name is used twice"));
                }
                let kind = attribute(&e, "type", path, &element)?
                    .ok_or_else(|| invalid(path, &element, "no type"))?;
                joints.push(UrdfJoint {
                    name: n,
                    kind,
                    parent: None,
                    child: None,
                    xyz: [0.0; 3],
                    rpy: [0.0; 3],
                    axis: [1.0, 0.0, 0.0],
                    limits: None,
                    velocity: None,
                    mimic: false,
                });
            }
            (2, child) if stack[1].as_slice() == b"joint" => {
                let j = joints.last_mut().expect("inside a joint");
                let element = format!("joint {}", j.name);
                let attr = |key: &str| attribute(&e, key, path, &element);
                match child {
                    b"parent" => j.parent = attr("link")?,
                    b"child" => j.child = attr("link")?,
                    b"origin" => {
                        if let Some(t) = attr("xyz")? {
                            j.xyz = numbers(&t, path, &element, "origin xyz")?;
                        }
                        if let Some(t) = attr("rpy")? {
                            j.rpy = numbers(&t, path, &element, "origin rpy")?;
                        }
                    }
                    b"axis" => {
                        if let Some(t) = attr("xyz")? {
                            j.axis = numbers(&t, path, &element, "axis xyz")?;
                        }
                    }
                    b"limit" => {
                        let lower = attr("lower")?;
                        let upper = attr("upper")?;
                        if lower.is_some() || upper.is_some() {
                            let lo = number(
                                lower.as_deref().unwrap_or("0"),
                                path,
                                &element,
                                "limit lower",
                            )?;
                            let hi = number(
                                upper.as_deref().unwrap_or("0"),
                                path,
                                &element,
                                "limit upper",
                            )?;
                            j.limits = Some([lo, hi]);
                        }
                        if let Some(v) = attr("velocity")? {
                            j.velocity = Some(number(&v, path, &element, "limit velocity")?);
                        }
                    }
                    b"mimic" => j.mimic = true,
                    _ => {}
                }
            }
            _ => {}
        }
        if !empty {
            stack.push(name);
        }
        buf.clear();
    }
    let Some(name) = robot else {
        return Err(invalid(path, "(root)", "no <robot> element"));
    };
    for j in &joints {
        let element = format!("joint {}", j.name);
        if j.parent.is_none() {
            return Err(invalid(path, &element, "no <parent link=\"…\"/>"));
        }
        if j.child.is_none() {
            return Err(invalid(path, &element, "no <child link=\"…\"/>"));
        }
    }
    Ok(UrdfRobot {
        name,
        links,
        joints,
    })
}

/// Reads a URDF file (see [`parse_urdf`]).
///
/// # Errors
/// An unreadable file, or what [`parse_urdf`] rejects.
pub fn read_urdf(path: &Path) -> Result<UrdfRobot> {
    parse_urdf(&crate::io::read_file(path)?, path)
}

impl UrdfRobot {
    /// The joints on the path from `base_link` to `tip_link`, base first, as the library's
    /// chain: `revolute` and `continuous` joints rotate (a `continuous` one without
    /// limits), `prismatic` ones translate, `fixed` ones only carry their origin. Joints
    /// off the path (a gripper's fingers, say) are ignored.
    ///
    /// # Errors
    /// Naming the URDF element: a base or tip link that is not in the file, a tip that
    /// does not descend from the base, a link that is the child of two joints (a loop), a
    /// joint on the path that is a mimic joint, or of type `floating` or `planar` (or
    /// another type).
    pub fn chain(&self, base_link: &str, tip_link: &str, path: &Path) -> Result<Vec<ChainJoint>> {
        for (field, link) in [("base_link", base_link), ("tip_link", tip_link)] {
            if !self.links.iter().any(|l| l == link) {
                return Err(invalid(
                    path,
                    &format!("link {link}"),
                    format!("the {field} is not a <link> of robot \"{}\"", self.name),
                ));
            }
        }
        let mut parent_joint: HashMap<&str, &UrdfJoint> = HashMap::new();
        for j in &self.joints {
            let child = j.child.as_deref().expect("checked when parsed");
            if let Some(other) = parent_joint.insert(child, j) {
                return Err(invalid(
                    path,
                    &format!("link {child}"),
                    format!(
                        "the child of two joints ({} and {}): a kinematic loop, not a tree",
                        other.name, j.name
                    ),
                ));
            }
        }
        let mut path_joints: Vec<&UrdfJoint> = Vec::new();
        let mut link = tip_link;
        while link != base_link {
            let Some(j) = parent_joint.get(link) else {
                return Err(invalid(
                    path,
                    &format!("link {tip_link}"),
                    format!("the tip_link does not descend from the base_link {base_link}"),
                ));
            };
            if path_joints.len() > self.joints.len() {
                return Err(invalid(
                    path,
                    &format!("joint {}", j.name),
                    "a kinematic loop",
                ));
            }
            path_joints.push(j);
            link = j.parent.as_deref().expect("checked when parsed");
        }
        path_joints.reverse();
        path_joints
            .into_iter()
            .map(|j| {
                let element = format!("joint {}", j.name);
                if j.mimic {
                    return Err(invalid(
                        path,
                        &element,
                        "a mimic joint on the chain (its position follows another joint's): not supported",
                    ));
                }
                let motion = match j.kind.as_str() {
                    "revolute" => JointMotion::Revolute,
                    "continuous" => JointMotion::Revolute,
                    "prismatic" => JointMotion::Prismatic,
                    "fixed" => JointMotion::Fixed,
                    "floating" | "planar" => {
                        return Err(invalid(
                            path,
                            &element,
                            format!(
                                "a {} joint on the chain: only revolute, continuous, prismatic and fixed joints are supported (a fixed base)",
                                j.kind
                            ),
                        ))
                    }
                    other => {
                        return Err(invalid(path, &element, format!("unknown joint type \"{other}\"")))
                    }
                };
                Ok(ChainJoint {
                    name: j.name.clone(),
                    motion,
                    origin_rotation: rotation_from_rpy(j.rpy[0], j.rpy[1], j.rpy[2]),
                    origin_translation: Vector3::from(j.xyz),
                    axis: Vector3::from(j.axis),
                    limits: if j.kind == "continuous" { None } else { j.limits },
                    velocity_limit: j.velocity,
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const URDF: &str = r#"<?xml version="1.0"?>
<robot name="toy" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <link name="base"/>
  <link name="l1"><visual><geometry><box size="1 1 1"/></geometry></visual></link>
  <link name="l2"/>
  <link name="tip"/>
  <link name="finger"/>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="87" velocity="2.1"/>
  </joint>
  <joint name="j2" type="prismatic">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0.1 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.5"/>
  </joint>
  <joint name="j3" type="fixed">
    <parent link="l2"/><child link="tip"/><origin xyz="0 0 0.1"/>
  </joint>
  <joint name="f" type="prismatic">
    <parent link="tip"/><child link="finger"/><mimic joint="j2"/>
  </joint>
</robot>"#;

    fn p() -> &'static Path {
        Path::new("toy.urdf")
    }

    fn err(text: &str, base: &str, tip: &str) -> String {
        match parse_urdf(text.as_bytes(), p()) {
            Err(e) => e.to_string(),
            Ok(r) => r.chain(base, tip, p()).unwrap_err().to_string(),
        }
    }

    #[test]
    fn reads_the_chain_from_base_to_tip() {
        let robot = parse_urdf(URDF.as_bytes(), p()).unwrap();
        let chain = robot.chain("base", "tip", p()).unwrap();
        let names: Vec<&str> = chain.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names, ["j1", "j2", "j3"]);
        assert_eq!(chain[0].motion, JointMotion::Revolute);
        assert_eq!(chain[0].limits, Some([-2.9, 2.9]));
        assert_eq!(chain[0].velocity_limit, Some(2.1));
        assert_eq!(chain[1].velocity_limit, None);
        assert_eq!(chain[1].motion, JointMotion::Prismatic);
        assert_eq!(chain[2].motion, JointMotion::Fixed);
        assert_eq!(chain[0].origin_translation, Vector3::new(0.0, 0.0, 0.3));
        // rpy = (π/2, 0, 0): y becomes z.
        let r = chain[1].origin_rotation;
        assert!((r * Vector3::y() - Vector3::z()).amax() < 1e-15);
        // A sub-chain; the finger's mimic joint is off the path.
        assert_eq!(robot.chain("l1", "tip", p()).unwrap().len(), 2);
    }

    #[test]
    fn errors_name_the_element() {
        let e = err(URDF, "base", "hand");
        assert!(
            e.starts_with("toy.urdf: link hand: the tip_link is not a <link>"),
            "{e}"
        );
        let e = err(URDF, "tip", "base");
        assert!(
            e.contains("link base: the tip_link does not descend"),
            "{e}"
        );
        let e = err(URDF, "base", "finger");
        assert!(e.contains("joint f: a mimic joint"), "{e}");
        let e = err(
            &URDF.replace(
                "\"prismatic\">\n    <parent link=\"l1\"",
                "\"floating\">\n    <parent link=\"l1\"",
            ),
            "base",
            "tip",
        );
        assert!(e.contains("joint j2: a floating joint"), "{e}");
        let e = err(
            &URDF.replace("xyz=\"0.1 0 0\"", "xyz=\"0.1 0\""),
            "base",
            "tip",
        );
        assert!(
            e.contains("joint j2: origin xyz=\"0.1 0\": expected 3 finite numbers"),
            "{e}"
        );
        let e = err(
            &URDF.replace("<child link=\"tip\"/>", "<child link=\"l1\"/>"),
            "base",
            "tip",
        );
        assert!(e.contains("link l1: the child of two joints"), "{e}");
        let e = err(
            &URDF
                .replace("<robot name=\"toy\"", "<robt name=\"toy\"")
                .replace("</robot>", "</robt>"),
            "base",
            "tip",
        );
        assert!(e.contains("expected a <robot> element"), "{e}");
        let e = err(&URDF.replace("</robot>", ""), "base", "tip");
        assert!(e.contains("the file ends inside <robot>"), "{e}");
        let e = err(
            "<robot name=\"x\"><link name=\"a\"/><link name=\"a\"/></robot>",
            "a",
            "a",
        );
        assert!(e.contains("link a: the name is used twice"), "{e}");
        let e = err(&URDF.replace("<parent link=\"l2\"/>", ""), "base", "tip");
        assert!(e.contains("joint j3: no <parent"), "{e}");
    }

    #[test]
    fn hostile_bytes_are_errors_not_panics() {
        // Every prefix and single-byte corruption of a valid file is read or refused.
        let bytes = URDF.as_bytes();
        for cut in 0..bytes.len() {
            let _ = parse_urdf(&bytes[..cut], p()).map(|r| r.chain("base", "tip", p()));
        }
        for i in 0..bytes.len() {
            for b in [b'<', b'>', b'"', b'&', 0u8, 0xff] {
                let mut v = bytes.to_vec();
                v[i] = b;
                let _ = parse_urdf(&v, p()).map(|r| r.chain("base", "tip", p()));
            }
        }
    }
}
