//! An OIP request's input tensors as frames: checked for name, datatype,
//! shape and size, and cut into batch rows of colour and depth images.

use super::model;
use super::tensor::{split_bytes, Datatype, Tensor};
use crate::service::{ImageEncoding, ImageInput, ServiceError};

/// One batch row's images.
#[derive(Default)]
pub(super) struct Row {
    pub rgb: Option<ImageInput>,
    pub depth: Option<ImageInput>,
}

fn dims(t: &Tensor, rank: usize, what: &str) -> Result<Vec<usize>, ServiceError> {
    if t.shape.len() != rank || t.shape.iter().any(|&d| d < 0) {
        return Err(ServiceError::invalid(format!(
            "input {:?} must have shape {what}, got {:?}",
            t.name, t.shape
        )));
    }
    Ok(t.shape.iter().map(|&d| d as usize).collect())
}

fn want_type(t: &Tensor, allowed: &[Datatype]) -> Result<(), ServiceError> {
    if allowed.contains(&t.datatype) {
        return Ok(());
    }
    let names: Vec<_> = allowed.iter().map(|d| d.name()).collect();
    Err(ServiceError::invalid(format!(
        "input {:?} must be {}, got {}",
        t.name,
        names.join(" or "),
        t.datatype.name()
    )))
}

/// Splits the inputs into batch rows. Every input must agree on N.
pub(super) fn rows(inputs: &[Tensor], max_batch: usize) -> Result<Vec<Row>, ServiceError> {
    let mut seen = Vec::new();
    let mut batch: Option<(usize, &str)> = None;
    let mut rows: Vec<Row> = Vec::new();
    for t in inputs {
        if seen.contains(&t.name.as_str()) {
            return Err(ServiceError::invalid(format!(
                "input {:?} given twice",
                t.name
            )));
        }
        seen.push(&t.name);
        let d = match t.name.as_str() {
            model::RGB => {
                want_type(t, &[Datatype::Uint8])?;
                let d = dims(t, 4, "[N, H, W, 3]")?;
                if d[3] != 3 {
                    return Err(ServiceError::invalid(format!(
                        "input \"RGB\" must have 3 channels (shape [N, H, W, 3]), got {:?}",
                        t.shape
                    )));
                }
                d
            }
            model::DEPTH => {
                want_type(t, &[Datatype::Fp32, Datatype::Uint16])?;
                dims(t, 3, "[N, H, W]")?
            }
            model::RGB_ENCODED | model::DEPTH_ENCODED => {
                want_type(t, &[Datatype::Bytes])?;
                dims(t, 1, "[N]")?
            }
            other => {
                return Err(ServiceError::invalid(format!(
                    "unknown input {other:?}; the inputs are RGB, DEPTH, RGB_ENCODED, DEPTH_ENCODED"
                )))
            }
        };
        t.check_size()?;
        let n = d[0];
        match batch {
            None => {
                if n == 0 || n > max_batch {
                    return Err(ServiceError::invalid(format!(
                        "input {:?}: batch size {n} outside 1..={max_batch} (max_batch_size)",
                        t.name
                    )));
                }
                batch = Some((n, &t.name));
                rows.resize_with(n, Row::default);
            }
            Some((m, first)) if m != n => {
                return Err(ServiceError::invalid(format!(
                    "input {:?} has batch size {n} but {first:?} has {m}",
                    t.name
                )))
            }
            Some(_) => {}
        }
        let images: Vec<ImageInput> = match t.name.as_str() {
            model::RGB => {
                let (h, w) = (d[1], d[2]);
                t.data
                    .chunks_exact((h * w * 3).max(1))
                    .take(n)
                    .map(|c| {
                        ImageInput::new(
                            c.to_vec(),
                            ImageEncoding::RawRgb8 {
                                width: w,
                                height: h,
                            },
                        )
                    })
                    .collect()
            }
            model::DEPTH => {
                let (h, w) = (d[1], d[2]);
                let size = t.datatype.element_size().unwrap_or(4);
                let enc = match t.datatype {
                    Datatype::Uint16 => ImageEncoding::RawU16 {
                        width: w,
                        height: h,
                    },
                    _ => ImageEncoding::RawF32 {
                        width: w,
                        height: h,
                    },
                };
                t.data
                    .chunks_exact((h * w * size).max(1))
                    .take(n)
                    .map(|c| ImageInput::new(c.to_vec(), enc))
                    .collect()
            }
            _ => split_bytes(&t.name, &t.data)?
                .into_iter()
                .map(|b| ImageInput::new(b.to_vec(), ImageEncoding::Auto))
                .collect(),
        };
        if images.len() != n {
            // A zero-sized image: the per-frame decode would refuse it less clearly.
            return Err(ServiceError::invalid(format!(
                "input {:?}: shape {:?} holds an empty image",
                t.name, t.shape
            )));
        }
        let is_rgb = matches!(t.name.as_str(), model::RGB | model::RGB_ENCODED);
        for (row, img) in rows.iter_mut().zip(images) {
            let slot = if is_rgb { &mut row.rgb } else { &mut row.depth };
            if slot.is_some() {
                return Err(ServiceError::invalid(format!(
                    "input {:?}: give either the raw or the encoded {} image, not both",
                    t.name,
                    if is_rgb { "colour" } else { "depth" }
                )));
            }
            *slot = Some(img);
        }
    }
    if rows.is_empty() {
        return Err(ServiceError::invalid(
            "no inputs: send RGB and/or DEPTH (raw) or RGB_ENCODED and/or DEPTH_ENCODED",
        ));
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tensor(name: &str, dt: Datatype, shape: &[i64], data: Vec<u8>) -> Tensor {
        Tensor {
            name: name.into(),
            datatype: dt,
            shape: shape.to_vec(),
            data,
        }
    }

    #[test]
    fn rows_pair_colour_and_depth_per_frame() {
        let rgb = tensor("RGB", Datatype::Uint8, &[2, 2, 3, 3], (0..36).collect());
        let depth = tensor("DEPTH", Datatype::Fp32, &[2, 2, 3], vec![0; 48]);
        let r = rows(&[rgb, depth], 4).unwrap();
        assert_eq!(r.len(), 2);
        let second = r[1].rgb.as_ref().unwrap();
        assert_eq!(second.bytes[0], 18);
        assert_eq!(
            second.encoding,
            ImageEncoding::RawRgb8 {
                width: 3,
                height: 2
            }
        );
        assert_eq!(
            r[1].depth.as_ref().unwrap().encoding,
            ImageEncoding::RawF32 {
                width: 3,
                height: 2
            }
        );
    }

    #[test]
    fn precise_errors_for_bad_tensors() {
        let err = |ts: Vec<Tensor>| rows(&ts, 4).err().unwrap().to_string();
        let rgb = |shape: &[i64], n: usize| tensor("RGB", Datatype::Uint8, shape, vec![0; n]);
        assert!(err(vec![rgb(&[1, 2, 2, 4], 16)]).contains("3 channels"));
        assert!(err(vec![rgb(&[1, 2, 2], 4)]).contains("[N, H, W, 3]"));
        assert!(err(vec![rgb(&[5, 1, 1, 3], 15)]).contains("outside 1..=4"));
        assert!(err(vec![rgb(&[1, 2, 2, 3], 11)]).contains("needs 12 bytes, got 11"));
        let fp64 = tensor("DEPTH", Datatype::Fp64, &[1, 1, 1], vec![0; 8]);
        assert!(err(vec![fp64]).contains("must be FP32 or UINT16, got FP64"));
        let other = tensor("IMAGE", Datatype::Uint8, &[1], vec![0]);
        assert!(err(vec![other]).contains("unknown input \"IMAGE\""));
        let d1 = tensor("DEPTH", Datatype::Fp32, &[1, 1, 1], vec![0; 4]);
        let r2 = rgb(&[2, 1, 1, 3], 6);
        assert!(err(vec![r2, d1.clone()]).contains("batch size 1 but \"RGB\" has 2"));
        let enc = tensor(
            "DEPTH_ENCODED",
            Datatype::Bytes,
            &[1],
            super::super::tensor::join_bytes([&b"x"[..]]),
        );
        assert!(err(vec![d1, enc]).contains("not both"));
        assert!(err(vec![]).contains("no inputs"));
    }
}
