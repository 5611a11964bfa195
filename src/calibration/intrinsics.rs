//! Intrinsics files: ROS `camera_calibration` YAML, ROS 2 `CameraInfo` echo,
//! OpenCV `FileStorage` YAML / XML, RealSense intrinsics JSON.

use yaml_rust2::Yaml;

use super::yaml::{self as y, get, has, need};
use super::{finite, CameraIntrinsics, IntrinsicsFormat};
use crate::error::{Error, Result};
use crate::geometry::{Distortion, Intrinsics};

/// Reads an intrinsics file; `format` `None` detects it from the content.
pub fn parse_intrinsics(text: &str, format: Option<IntrinsicsFormat>) -> Result<CameraIntrinsics> {
    let format = match format {
        Some(f) => f,
        None => detect(text)?,
    };
    let what = format!("{format} intrinsics");
    let r = match format {
        IntrinsicsFormat::Ros | IntrinsicsFormat::OpencvYaml => {
            matrix_yaml(&y::load(text, &what)?, format, &what)
        }
        IntrinsicsFormat::Ros2CameraInfo => camera_info(&y::load(text, &what)?, &what),
        IntrinsicsFormat::OpencvXml => opencv_xml(text, &what),
        IntrinsicsFormat::Realsense => realsense(text, &what),
    }?;
    Ok(r)
}

fn detect(text: &str) -> Result<IntrinsicsFormat> {
    let t = text.trim_start();
    if t.starts_with('<') {
        return Ok(IntrinsicsFormat::OpencvXml);
    }
    if t.starts_with('{') {
        return Ok(IntrinsicsFormat::Realsense);
    }
    let doc = y::load(text, "intrinsics")?;
    if has(&doc, "camera_matrix") {
        let opencv = t.starts_with("%YAML") || text.contains("opencv-matrix");
        return Ok(if opencv {
            IntrinsicsFormat::OpencvYaml
        } else {
            IntrinsicsFormat::Ros
        });
    }
    if has(&doc, "k") && has(&doc, "width") && has(&doc, "height") {
        return Ok(IntrinsicsFormat::Ros2CameraInfo);
    }
    Err(Error::invalid(
        "cannot tell the intrinsics format: expected ROS or OpenCV YAML (camera_matrix), a \
         CameraInfo echo (width, height, k), OpenCV XML (<opencv_storage>) or RealSense JSON \
         (fx, fy, ppx, ppy); name it with the format option",
    ))
}

/// ROS `ost.yaml` and OpenCV `FileStorage` YAML: `image_width`,
/// `image_height`, `camera_matrix` and `distortion_coefficients` as
/// `{rows, cols, data}`; ROS adds `distortion_model`.
fn matrix_yaml(doc: &Yaml, format: IntrinsicsFormat, what: &str) -> Result<CameraIntrinsics> {
    let (width, height) = image_size(doc, ("image_width", "image_height"), what)?;
    let (rows, cols, k) = y::matrix(need(doc, "camera_matrix", what)?, "camera_matrix")?;
    if (rows, cols) != (3, 3) {
        return Err(Error::invalid(format!(
            "{what}: camera_matrix is {rows}x{cols}, expected 3x3"
        )));
    }
    let model = get(doc, "distortion_model").and_then(y::string);
    let coeffs = match get(doc, "distortion_coefficients") {
        Some(d) => {
            let (rows, cols, data) = y::matrix(d, "distortion_coefficients")?;
            if rows != 1 && cols != 1 {
                return Err(Error::invalid(format!(
                    "{what}: distortion_coefficients is {rows}x{cols}, expected one row or one column"
                )));
            }
            data
        }
        None => Vec::new(),
    };
    Ok(CameraIntrinsics {
        format,
        width,
        height,
        intrinsics: camera_matrix(&k, what)?,
        distortion: distortion(model.as_deref(), &coeffs, what)?,
        depth_scale: None,
        frame_id: None,
    })
}

/// `sensor_msgs/CameraInfo` as echoed: `width`, `height`, `k` (row-major 3x3),
/// `d`, `distortion_model`, `header.frame_id`. ROS 1 spells them `K`, `D`.
fn camera_info(doc: &Yaml, what: &str) -> Result<CameraIntrinsics> {
    let (width, height) = image_size(doc, ("width", "height"), what)?;
    let k = y::numbers(need(doc, "k", what)?, "k")?;
    let d = match get(doc, "d") {
        Some(d) => y::numbers(d, "d")?,
        None => Vec::new(),
    };
    let model = get(doc, "distortion_model").and_then(y::string);
    let frame_id = get(doc, "header")
        .and_then(|h| get(h, "frame_id"))
        .and_then(y::string)
        .filter(|f| !f.is_empty());
    Ok(CameraIntrinsics {
        format: IntrinsicsFormat::Ros2CameraInfo,
        width,
        height,
        intrinsics: camera_matrix(&k, what)?,
        distortion: distortion(model.as_deref(), &d, what)?,
        depth_scale: None,
        frame_id,
    })
}

fn image_size(doc: &Yaml, (w, h): (&str, &str), what: &str) -> Result<(u32, u32)> {
    let size = |key| {
        get(doc, key)
            .ok_or_else(|| {
                Error::invalid(format!(
                    "{what}: `{key}` is missing; intrinsics belong to one image size, so the \
                     file must give it (add {w} and {h})"
                ))
            })
            .and_then(|v| y::count(v, key))
    };
    Ok((size(w)?, size(h)?))
}

/// OpenCV `FileStorage` XML: `<opencv_storage>` holding `image_width`,
/// `image_height` and `opencv-matrix` elements with `rows`, `cols`, `dt`,
/// `data` (whitespace-separated).
fn opencv_xml(text: &str, what: &str) -> Result<CameraIntrinsics> {
    let doc = roxmltree::Document::parse(text)
        .map_err(|e| Error::invalid(format!("{what}: not valid XML: {e}")))?;
    let root = doc.root_element();
    if root.tag_name().name() != "opencv_storage" {
        return Err(Error::invalid(format!(
            "{what}: the root element is <{}>, expected <opencv_storage>",
            root.tag_name().name()
        )));
    }
    let int = |name: &str, node: roxmltree::Node<'_, '_>| -> Result<u32> {
        let n = child(node, name)
            .ok_or_else(|| Error::invalid(format!("{what}: <{name}> is missing")))?;
        text_of(n)
            .trim()
            .parse()
            .map_err(|_| Error::invalid(format!("{what}: <{name}> is not a whole number")))
    };
    let mat = |name: &str| -> Result<Option<(u32, u32, Vec<f64>)>> {
        let Some(m) = child(root, name) else {
            return Ok(None);
        };
        let (rows, cols) = (int("rows", m)?, int("cols", m)?);
        let data_node = child(m, "data")
            .ok_or_else(|| Error::invalid(format!("{what}: <{name}> has no <data>")))?;
        let data = text_of(data_node)
            .split_whitespace()
            .enumerate()
            .map(|(i, s)| {
                s.parse::<f64>()
                    .map_err(|_| {
                        Error::invalid(format!("{what}: {name} data[{i}] {s:?} is not a number"))
                    })
                    .and_then(|v| finite(&format!("{name} data[{i}]"), v))
            })
            .collect::<Result<Vec<_>>>()?;
        y::check_shape(name, rows, cols, &data)?;
        Ok(Some((rows, cols, data)))
    };
    let missing_size = |key: &str| {
        Error::invalid(format!(
            "{what}: <{key}> is missing; intrinsics belong to one image size, so the file must \
             give it (add <image_width> and <image_height>)"
        ))
    };
    let width = int("image_width", root).map_err(|_| missing_size("image_width"))?;
    let height = int("image_height", root).map_err(|_| missing_size("image_height"))?;
    let (rows, cols, k) = mat("camera_matrix")?
        .ok_or_else(|| Error::invalid(format!("{what}: <camera_matrix> is missing")))?;
    if (rows, cols) != (3, 3) {
        return Err(Error::invalid(format!(
            "{what}: camera_matrix is {rows}x{cols}, expected 3x3"
        )));
    }
    let coeffs = match mat("distortion_coefficients")? {
        Some((r, c, _)) if r != 1 && c != 1 => {
            return Err(Error::invalid(format!(
                "{what}: distortion_coefficients is {r}x{c}, expected one row or one column"
            )))
        }
        Some((_, _, d)) => d,
        None => Vec::new(),
    };
    Ok(CameraIntrinsics {
        format: IntrinsicsFormat::OpencvXml,
        width,
        height,
        intrinsics: camera_matrix(&k, what)?,
        distortion: distortion(None, &coeffs, what)?,
        depth_scale: None,
        frame_id: None,
    })
}

fn child<'a, 'i>(node: roxmltree::Node<'a, 'i>, name: &str) -> Option<roxmltree::Node<'a, 'i>> {
    node.children()
        .find(|c| c.is_element() && c.tag_name().name().eq_ignore_ascii_case(name))
}

fn text_of(node: roxmltree::Node<'_, '_>) -> String {
    node.children()
        .filter(|c| c.is_text())
        .filter_map(|c| c.text())
        .collect()
}

/// `rs2_intrinsics` as pyrealsense2 users dump it: `width`, `height`, `ppx`,
/// `ppy`, `fx`, `fy`, `model`, `coeffs`, and the depth sensor's
/// `depth_scale` beside them.
fn realsense(text: &str, what: &str) -> Result<CameraIntrinsics> {
    let v: serde_json::Value = serde_json::from_str(text)
        .map_err(|e| Error::invalid(format!("{what}: not valid JSON: {e}")))?;
    let num = |key: &str| -> Result<f64> {
        let x = v
            .get(key)
            .ok_or_else(|| Error::invalid(format!("{what}: `{key}` is missing")))?;
        let f = x
            .as_f64()
            .ok_or_else(|| Error::invalid(format!("{what}: `{key}` is not a number")))?;
        finite(key, f)
    };
    let size = |key: &str| -> Result<u32> {
        v.get(key)
            .and_then(|x| x.as_u64())
            .and_then(|x| u32::try_from(x).ok())
            .ok_or_else(|| {
                Error::invalid(format!("{what}: `{key}` is missing or not a whole number"))
            })
    };
    let coeffs: Vec<f64> = match v.get("coeffs") {
        None => Vec::new(),
        Some(c) => c
            .as_array()
            .ok_or_else(|| Error::invalid(format!("{what}: `coeffs` is not a list")))?
            .iter()
            .enumerate()
            .map(|(i, x)| {
                x.as_f64()
                    .ok_or_else(|| Error::invalid(format!("{what}: coeffs[{i}] is not a number")))
            })
            .collect::<Result<_>>()?,
    };
    let model = v.get("model").and_then(|m| m.as_str()).map(|m| {
        m.to_ascii_lowercase()
            .trim_start_matches("distortion.")
            .trim_start_matches("rs2_distortion_")
            .replace([' ', '-'], "_")
    });
    let depth_scale = match v.get("depth_scale") {
        None => None,
        Some(_) => Some(num("depth_scale")?),
    };
    Ok(CameraIntrinsics {
        format: IntrinsicsFormat::Realsense,
        width: size("width")?,
        height: size("height")?,
        intrinsics: Intrinsics {
            fx: num("fx")?,
            fy: num("fy")?,
            cx: num("ppx")?,
            cy: num("ppy")?,
        },
        distortion: realsense_distortion(model.as_deref(), &coeffs, what)?,
        depth_scale,
        frame_id: None,
    })
}

/// librealsense's `brown_conrady` is OpenCV's model, coefficients in the same
/// order. `modified_` and `inverse_brown_conrady` apply them differently
/// (tangential after radial; undistorting instead of distorting), so non-zero
/// coefficients in those are refused rather than misread. D400 depth streams
/// report `inverse_brown_conrady` with zeros, which is no distortion.
fn realsense_distortion(
    model: Option<&str>,
    coeffs: &[f64],
    what: &str,
) -> Result<Option<Distortion>> {
    match model {
        None | Some("none" | "brown_conrady") => distortion(None, coeffs, what),
        Some(_) if coeffs.iter().all(|&c| c == 0.0) => Ok(None),
        Some(m) => Err(Error::invalid(format!(
            "{what}: distortion model {m:?} with non-zero coefficients is not OpenCV's \
             Brown-Conrady model, which is the one graspd implements; use the stream's \
             rectified intrinsics (zero coefficients) or calibrate with OpenCV's 5-coefficient model"
        ))),
    }
}

/// A 3x3 row-major pinhole matrix without skew.
fn camera_matrix(k: &[f64], what: &str) -> Result<Intrinsics> {
    if k.len() != 9 {
        return Err(Error::invalid(format!(
            "{what}: the camera matrix has {} numbers, expected 9 (3x3, row-major)",
            k.len()
        )));
    }
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * (1.0 + b.abs());
    if !close(k[1], 0.0) {
        return Err(Error::invalid(format!(
            "{what}: the camera matrix has skew {} (K[0][1]); graspd's pinhole model has none",
            k[1]
        )));
    }
    if !(close(k[3], 0.0) && close(k[6], 0.0) && close(k[7], 0.0) && close(k[8], 1.0)) {
        return Err(Error::invalid(format!(
            "{what}: the camera matrix {k:?} is not of the form [fx 0 cx; 0 fy cy; 0 0 1]"
        )));
    }
    Ok(Intrinsics {
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
    })
}

/// OpenCV / ROS distortion coefficients to graspd's `k1 k2 p1 p2 k3`.
/// Longer vectors (8: rational, 12 and 14: thin prism and tilt) are read only
/// when their extra terms are zero, since dropping a non-zero term would
/// silently move every point; fisheye models are refused.
pub(crate) fn distortion(model: Option<&str>, c: &[f64], what: &str) -> Result<Option<Distortion>> {
    let model = model.map(|m| m.trim().to_ascii_lowercase());
    match model.as_deref() {
        None | Some("" | "plumb_bob" | "radtan" | "rational_polynomial" | "brown_conrady") => {}
        Some(m @ ("equidistant" | "fisheye" | "kannala_brandt" | "kannala_brandt4" | "ftheta")) => {
            return Err(Error::invalid(format!(
                "{what}: distortion model {m:?} (fisheye) is not supported; graspd implements \
                 plumb_bob (k1 k2 p1 p2 k3). Rectify the images and send them with the \
                 rectified camera matrix and zero distortion"
            )))
        }
        Some(m) => {
            return Err(Error::invalid(format!(
            "{what}: unknown distortion model {m:?}; graspd implements plumb_bob (k1 k2 p1 p2 k3)"
        )))
        }
    }
    for (i, &v) in c.iter().enumerate() {
        finite(&format!("{what}: distortion coefficient {i}"), v)?;
    }
    let d = match c.len() {
        0 => return Ok(None),
        4 | 5 | 8 | 12 | 14 => {
            if let Some(i) = (5..c.len()).find(|&i| c[i] != 0.0) {
                return Err(Error::invalid(format!(
                    "{what}: {} distortion coefficients with a non-zero term {i} (k4 and beyond: \
                     rational, thin-prism or tilt model); graspd implements k1 k2 p1 p2 k3, and \
                     dropping a term would move every point. Recalibrate with the 5-coefficient \
                     model (OpenCV without CALIB_RATIONAL_MODEL; ROS plumb_bob)",
                    c.len()
                )));
            }
            Distortion {
                k1: c[0],
                k2: c[1],
                p1: c[2],
                p2: c[3],
                k3: c.get(4).copied().unwrap_or(0.0),
            }
        }
        n => {
            return Err(Error::invalid(format!(
                "{what}: {n} distortion coefficients; OpenCV and ROS write 4, 5, 8, 12 or 14"
            )))
        }
    };
    Ok((!d.is_zero()).then_some(d))
}
