//! The YAML that calibration tools write, read through `yaml-rust2` with the
//! quirks of each tool smoothed over: OpenCV's `%YAML:1.0` header (not valid
//! YAML 1.2 syntax), a trailing `---` after `ros2 topic echo`, keys written in
//! either case (`K` in ROS 1, `k` in ROS 2), numbers written as `0.` or
//! `6.5e+002`.

use yaml_rust2::{Yaml, YamlLoader};

use crate::error::{Error, Result};

/// The first non-empty document of `text`.
pub(crate) fn load(text: &str, what: &str) -> Result<Yaml> {
    // OpenCV writes `%YAML:1.0` (a colon where YAML has a space); a YAML
    // directive carries nothing graspd needs, so the line is dropped.
    let body: String = text
        .lines()
        .map(|l| if l.starts_with("%YAML") { "" } else { l })
        .collect::<Vec<_>>()
        .join("\n");
    let docs = YamlLoader::load_from_str(&body)
        .map_err(|e| Error::invalid(format!("{what}: not valid YAML: {e}")))?;
    docs.into_iter()
        .find(|d| !matches!(d, Yaml::Null | Yaml::BadValue))
        .ok_or_else(|| Error::invalid(format!("{what}: the file holds no YAML document")))
}

/// `node[key]`, the key matched without regard to case.
pub(crate) fn get<'a>(node: &'a Yaml, key: &str) -> Option<&'a Yaml> {
    node.as_hash()?
        .iter()
        .find(|(k, _)| k.as_str().is_some_and(|k| k.eq_ignore_ascii_case(key)))
        .map(|(_, v)| v)
}

pub(crate) fn has(node: &Yaml, key: &str) -> bool {
    get(node, key).is_some()
}

pub(crate) fn need<'a>(node: &'a Yaml, key: &str, what: &str) -> Result<&'a Yaml> {
    get(node, key).ok_or_else(|| Error::invalid(format!("{what}: `{key}` is missing")))
}

/// A number however the writer spelled it (integer, real, or a quoted number).
pub(crate) fn number(node: &Yaml, what: &str) -> Result<f64> {
    let v = match node {
        Yaml::Integer(i) => Some(*i as f64),
        Yaml::Real(s) | Yaml::String(s) => s.trim().parse::<f64>().ok(),
        _ => None,
    };
    let v = v.ok_or_else(|| Error::invalid(format!("{what}: {node:?} is not a number")))?;
    super::finite(what, v)
}

/// A non-negative integer (image sizes, matrix rows and columns).
pub(crate) fn count(node: &Yaml, what: &str) -> Result<u32> {
    match node {
        Yaml::Integer(i) if (0..=i64::from(u32::MAX)).contains(i) => Ok(*i as u32),
        _ => Err(Error::invalid(format!(
            "{what}: {node:?} is not a whole number"
        ))),
    }
}

pub(crate) fn numbers(node: &Yaml, what: &str) -> Result<Vec<f64>> {
    let items = node
        .as_vec()
        .ok_or_else(|| Error::invalid(format!("{what}: expected a list of numbers")))?;
    items
        .iter()
        .enumerate()
        .map(|(i, v)| number(v, &format!("{what}[{i}]")))
        .collect()
}

/// A `{rows, cols, data}` matrix (ROS and OpenCV YAML both write them so);
/// rows x cols must be the length of data.
pub(crate) fn matrix(node: &Yaml, what: &str) -> Result<(u32, u32, Vec<f64>)> {
    let rows = count(need(node, "rows", what)?, &format!("{what}.rows"))?;
    let cols = count(need(node, "cols", what)?, &format!("{what}.cols"))?;
    let data = numbers(need(node, "data", what)?, &format!("{what}.data"))?;
    check_shape(what, rows, cols, &data)?;
    Ok((rows, cols, data))
}

pub(crate) fn check_shape(what: &str, rows: u32, cols: u32, data: &[f64]) -> Result<()> {
    if u64::from(rows) * u64::from(cols) != data.len() as u64 {
        return Err(Error::invalid(format!(
            "{what}: rows x cols is {rows} x {cols} = {} but data holds {} numbers",
            u64::from(rows) * u64::from(cols),
            data.len()
        )));
    }
    Ok(())
}

pub(crate) fn string(node: &Yaml) -> Option<String> {
    match node {
        Yaml::String(s) => Some(s.clone()),
        _ => None,
    }
}
