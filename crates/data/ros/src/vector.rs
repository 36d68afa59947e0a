//! Numeric vectors (proprioceptive state, actions) from ROS 2 messages.
//!
//! A **vector spec** names a topic and the fields to read, in the order they are concatenated:
//!
//! ```text
//! SPEC      = TOPIC [ ":" FIELD { "," FIELD } ]
//! FIELD     = NAME [ "[" ITEM { "," ITEM } "]" ]
//! ```
//!
//! | message type | FIELD names | ITEMs | default |
//! |---|---|---|---|
//! | `sensor_msgs/msg/JointState` | `position`, `velocity`, `effort` | joint names | `position` of every joint |
//! | `std_msgs/msg/Float64MultiArray`, `Float32MultiArray` | `data` | indices `I` or half-open ranges `I..J` | all of `data` |
//! | `trajectory_msgs/msg/JointTrajectory` (first point) | `positions`, `velocities`, `accelerations`, `effort` | joint names | `positions` of every joint |
//!
//! Examples: `/joint_states:position`, `/joint_states:position[j1,j2],velocity[j1,j2]`,
//! `/cmd:data[0..6]`, `/arm_controller/joint_trajectory:positions,velocities`.
//!
//! Joints are picked **by name**, in the order the spec lists them, whatever the order in the
//! message. A field without a list takes every element of the **first** message (joints in
//! that message's order, then always looked up by those names), so the vector keeps one
//! length and meaning for the whole recording. Every element must be finite.

use std::fmt;

use crate::msg::MsgType;

/// A parsed `TOPIC[:FIELDS]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VectorSpec {
    /// The ROS topic, e.g. `/joint_states`.
    pub topic: String,
    /// The fields, in output order; empty = the type's default.
    pub fields: Vec<FieldSpec>,
}

/// One `NAME[ITEMS]` of a vector spec.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldSpec {
    /// Field name, e.g. `position` or `data`.
    pub name: String,
    /// The items inside `[...]` (joint names or index ranges), `None` for all.
    pub items: Option<Vec<String>>,
}

/// A vector spec that does not parse or does not fit its message type.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("vector spec {spec:?}: {reason}")]
pub struct SpecError {
    /// The spec as given.
    pub spec: String,
    /// What is wrong.
    pub reason: String,
}

impl fmt::Display for VectorSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.topic)?;
        for (i, field) in self.fields.iter().enumerate() {
            f.write_str(if i == 0 { ":" } else { "," })?;
            f.write_str(&field.name)?;
            if let Some(items) = &field.items {
                write!(f, "[{}]", items.join(","))?;
            }
        }
        Ok(())
    }
}

impl std::str::FromStr for VectorSpec {
    type Err = SpecError;
    fn from_str(s: &str) -> Result<Self, SpecError> {
        let bad = |reason: &str| SpecError { spec: s.into(), reason: reason.into() };
        // ROS names have no ':', so the first one ends the topic.
        let (topic, rest) = match s.split_once(':') {
            Some((t, r)) => (t, Some(r)),
            None => (s, None),
        };
        let topic = topic.trim();
        if topic.is_empty() || topic.contains(['[', ']', ',', ' ']) {
            return Err(bad("expected TOPIC[:FIELD[ITEMS],...], e.g. /joint_states:position[j1,j2]"));
        }
        let mut fields = Vec::new();
        if let Some(rest) = rest {
            let mut start = 0;
            let mut depth = 0;
            let mut parts = Vec::new();
            for (i, c) in rest.char_indices() {
                match c {
                    '[' if depth == 0 => depth = 1,
                    '[' => return Err(bad("nested '['")),
                    ']' if depth == 1 => depth = 0,
                    ']' => return Err(bad("']' without '['")),
                    ',' if depth == 0 => {
                        parts.push(&rest[start..i]);
                        start = i + 1;
                    }
                    _ => {}
                }
            }
            if depth != 0 {
                return Err(bad("'[' without ']'"));
            }
            parts.push(&rest[start..]);
            for p in parts {
                let p = p.trim();
                let (name, items) = match p.split_once('[') {
                    Some((n, list)) => {
                        let list = list.strip_suffix(']').ok_or_else(|| bad("text after ']'"))?;
                        let items: Vec<String> = list.split(',').map(|x| x.trim().to_string()).collect();
                        if items.iter().any(String::is_empty) {
                            return Err(bad("an empty item in [...]"));
                        }
                        (n.trim(), Some(items))
                    }
                    None => (p, None),
                };
                if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
                    return Err(bad("a field name is empty or not a ROS field name"));
                }
                fields.push(FieldSpec { name: name.into(), items });
            }
        }
        Ok(Self { topic: topic.into(), fields })
    }
}

/// One message's vector could not be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum VectorError {
    /// A joint the spec names is not in the message.
    #[error("joint {joint:?} is not in the message (it has {available:?})")]
    MissingJoint {
        /// The joint asked for.
        joint: String,
        /// The names the message has.
        available: Vec<String>,
    },
    /// An array is shorter than the names or indices need.
    #[error("{field} has {found} elements, {expected} needed")]
    Length {
        /// The field.
        field: String,
        /// Elements needed.
        expected: usize,
        /// Elements present.
        found: usize,
    },
    /// A NaN or infinite value.
    #[error("{field}[{element}] is {value} (not finite)")]
    NonFinite {
        /// The field.
        field: String,
        /// Element index in that field.
        element: usize,
        /// The value.
        value: f64,
    },
    /// A `JointTrajectory` with no points.
    #[error("the trajectory has no points")]
    NoPoints,
}

/// How one output field is read.
#[derive(Debug, Clone)]
enum Pick {
    /// Joint names (from the spec, or from the first message).
    Names(Option<Vec<String>>),
    /// Indices into `data` (from the spec, or all of the first message).
    Indices(Option<Vec<usize>>),
}

/// Reads the vector a [`VectorSpec`] asks for from one decoded message type.
#[derive(Debug, Clone)]
pub struct VectorPicker {
    msg_type: MsgType,
    fields: Vec<(String, Pick)>,
}

impl VectorPicker {
    /// Checks `spec` against `msg_type`.
    pub fn new(spec: &VectorSpec, msg_type: MsgType) -> Result<Self, SpecError> {
        let bad = |reason: String| SpecError { spec: spec.to_string(), reason };
        let (names, default, by_name): (&[&str], &str, bool) = match msg_type {
            MsgType::JointState => (&["position", "velocity", "effort"], "position", true),
            MsgType::JointTrajectory => (&["positions", "velocities", "accelerations", "effort"], "positions", true),
            MsgType::Float64MultiArray | MsgType::Float32MultiArray => (&["data"], "data", false),
            other => return Err(bad(format!("{other} is not a numeric message type"))),
        };
        let asked = if spec.fields.is_empty() {
            vec![FieldSpec { name: default.into(), items: None }]
        } else {
            spec.fields.clone()
        };
        let mut fields = Vec::new();
        for f in asked {
            if !names.contains(&f.name.as_str()) {
                return Err(bad(format!("{msg_type} has no field {:?} (choose from {})", f.name, names.join(", "))));
            }
            let pick = if by_name {
                Pick::Names(f.items)
            } else {
                Pick::Indices(f.items.map(|items| parse_indices(&items)).transpose().map_err(bad)?)
            };
            fields.push((f.name, pick));
        }
        Ok(Self { msg_type, fields })
    }

    /// The message type it reads.
    pub fn msg_type(&self) -> MsgType {
        self.msg_type
    }

    /// The vector length, once known (always after the first successful message).
    pub fn dim(&self) -> Option<usize> {
        let mut n = 0;
        for (_, p) in &self.fields {
            n += match p {
                Pick::Names(Some(v)) => v.len(),
                Pick::Indices(Some(v)) => v.len(),
                _ => return None,
            };
        }
        Some(n)
    }

    /// Reads one message's vector from its CDR-decoded form.
    pub(crate) fn pick(&mut self, msg: &Numeric<'_>) -> Result<Vec<f32>, VectorError> {
        // Resolve "all" from the first message, then read.
        for (_, pick) in &mut self.fields {
            match (pick, msg) {
                (Pick::Names(p @ None), Numeric::Joints { names, .. }) => *p = Some(names.to_vec()),
                (Pick::Indices(p @ None), Numeric::Array(data)) => *p = Some((0..data.len()).collect()),
                _ => {}
            }
        }
        let mut out = Vec::with_capacity(self.dim().unwrap_or(0));
        for (field, pick) in &self.fields {
            match (pick, msg) {
                (Pick::Names(Some(want)), Numeric::Joints { names, arrays }) => {
                    let values = arrays(field);
                    for joint in want {
                        let i = names.iter().position(|n| n == joint).ok_or_else(|| VectorError::MissingJoint {
                            joint: joint.clone(),
                            available: names.to_vec(),
                        })?;
                        let v = *values.get(i).ok_or_else(|| VectorError::Length {
                            field: field.clone(),
                            expected: names.len(),
                            found: values.len(),
                        })?;
                        push_finite(&mut out, field, i, v)?;
                    }
                }
                (Pick::Indices(Some(want)), Numeric::Array(data)) => {
                    let need = want.iter().max().map_or(0, |m| m + 1);
                    if data.len() < need {
                        return Err(VectorError::Length { field: field.clone(), expected: need, found: data.len() });
                    }
                    for &i in want {
                        push_finite(&mut out, field, i, data[i])?;
                    }
                }
                _ => unreachable!("picks are resolved for this message type above"),
            }
        }
        Ok(out)
    }
}

/// A decoded numeric message, seen the way a picker reads it.
pub(crate) enum Numeric<'a> {
    /// Joint names and the arrays by field name.
    Joints { names: &'a [String], arrays: &'a dyn Fn(&str) -> &'a Vec<f64> },
    /// A flat array.
    Array(&'a [f64]),
}

fn push_finite(out: &mut Vec<f32>, field: &str, element: usize, v: f64) -> Result<(), VectorError> {
    if !v.is_finite() || !(v as f32).is_finite() {
        return Err(VectorError::NonFinite { field: field.into(), element, value: v });
    }
    out.push(v as f32);
    Ok(())
}

/// `["0..3", "5"]` → `[0, 1, 2, 5]`.
fn parse_indices(items: &[String]) -> Result<Vec<usize>, String> {
    let mut out = Vec::new();
    for it in items {
        let bad = || format!("index item {it:?} is not I or I..J (half-open)");
        if let Some((a, b)) = it.split_once("..") {
            let (a, b): (usize, usize) = (a.trim().parse().map_err(|_| bad())?, b.trim().parse().map_err(|_| bad())?);
            if a >= b {
                return Err(format!("index range {it:?} is empty (I..J takes I up to J-1)"));
            }
            out.extend(a..b);
        } else {
            out.push(it.parse().map_err(|_| bad())?);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests fail loudly
    use super::*;

    fn spec(s: &str) -> VectorSpec {
        s.parse().unwrap()
    }

    #[test]
    fn specs_parse_and_print_back() {
        let s = spec("/joint_states:position[j1,j2],velocity[j1, j2]");
        assert_eq!(s.topic, "/joint_states");
        assert_eq!(s.fields.len(), 2);
        assert_eq!(s.fields[1].items.as_deref().unwrap(), ["j1", "j2"]);
        assert_eq!(s.to_string(), "/joint_states:position[j1,j2],velocity[j1,j2]");
        assert_eq!(spec("/a").fields, []);
        assert_eq!(spec("/cmd:data[0..3,5]").fields[0].items.as_deref().unwrap(), ["0..3", "5"]);
        for bad in ["", ":position", "/j:position[a", "/j:position]a", "/j:pos[a]x", "/j:position[]", "/j:po-s"] {
            assert!(bad.parse::<VectorSpec>().is_err(), "{bad:?} parsed");
        }
    }

    #[test]
    fn specs_are_checked_against_the_type() {
        let e = VectorPicker::new(&spec("/j:positions"), MsgType::JointState).unwrap_err();
        assert!(e.reason.contains("choose from position, velocity, effort"), "{e}");
        let e = VectorPicker::new(&spec("/c:data[3..3]"), MsgType::Float64MultiArray).unwrap_err();
        assert!(e.reason.contains("empty"), "{e}");
        assert!(VectorPicker::new(&spec("/c"), MsgType::Image).is_err());
        let p = VectorPicker::new(&spec("/c:data[0..2,7]"), MsgType::Float64MultiArray).unwrap();
        assert_eq!(p.dim(), Some(3));
        assert_eq!(VectorPicker::new(&spec("/j"), MsgType::JointState).unwrap().dim(), None);
    }
}
