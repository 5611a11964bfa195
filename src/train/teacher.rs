//! Distillation teachers (`graspd train --teacher ARCH:WEIGHTS[:WEIGHT][@I,J]`): a
//! published network's pos/cos/sin/width maps on exactly the augmented view the
//! student sees are soft targets, everywhere in the frame and on frames that
//! have no labels. Each teacher sees the view through its own modality and
//! input size (the view resized, as deployment resizes a whole frame) and its
//! maps are resized back to the student's size. Teachers run the inference
//! path (folded BatchNorm, the fast kernels), never a gradient.
//!
//! Teachers only ever see training frames: validation runs the student alone,
//! so no label of the validation fold reaches the student through a teacher.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};

use crate::error::{Error, Result};
use crate::image_io::Frame;
use crate::model::layers::resize_bilinear;
use crate::model::weights::load_network;
use crate::model::{Arch, GraspNet, ModelCard, ModelSpec};
use crate::preprocess::{preprocess, InputGeometry};

/// `ARCH:WEIGHTS[:WEIGHT][@I,J,...]` as given on the command line.
#[derive(Clone, Debug, PartialEq)]
pub struct TeacherArg {
    pub arch: Arch,
    pub weights: PathBuf,
    /// Weight of this teacher's loss term against the ground-truth term (1).
    pub weight: f32,
    /// The datasets (0-based, in `--dataset` order) this teacher teaches on;
    /// `None`: every dataset `--distill-on` allows. A network trained on one
    /// camera is a poor teacher on another's frames (GR-ConvNet3's Cornell
    /// weights score 5/48 on Jacquard), so each teacher gets its own.
    pub on: Option<Vec<usize>>,
}

impl std::str::FromStr for TeacherArg {
    type Err = Error;
    fn from_str(s: &str) -> Result<TeacherArg> {
        let bad = || {
            Error::invalid(format!(
                "--teacher '{s}': expected ARCH:WEIGHTS[:WEIGHT][@I,J,...], e.g. \
                 grconvnet3:../shared/weights/grconvnet3-cornell-rgbd-ch16.safetensors:1.0@0,1"
            ))
        };
        // A trailing `@I,J` lists the datasets; an `@` followed by anything
        // else belongs to the path.
        let (s_main, on) = match s.rsplit_once('@') {
            Some((m, list))
                if !list.is_empty()
                    && list.split(',').all(|i| i.trim().parse::<usize>().is_ok()) =>
            {
                let on: Vec<usize> = list
                    .split(',')
                    .map(|i| i.trim().parse().unwrap_or(0))
                    .collect();
                (m, Some(on))
            }
            _ => (s, None),
        };
        let (arch, rest) = s_main.split_once(':').ok_or_else(bad)?;
        let arch: Arch = arch.parse()?;
        // A trailing `:number` is the weight; anything else belongs to the path.
        let (path, weight) = match rest.rsplit_once(':') {
            Some((p, w)) if w.parse::<f32>().is_ok() => (p, w.parse::<f32>().unwrap_or(1.0)),
            _ => (rest, 1.0),
        };
        if path.is_empty() {
            return Err(bad());
        }
        if !(weight.is_finite() && weight > 0.0) {
            return Err(Error::invalid(format!(
                "--teacher '{s}': the weight must be a positive number"
            )));
        }
        Ok(TeacherArg {
            arch,
            weights: PathBuf::from(path),
            weight,
            on,
        })
    }
}

/// A loaded teacher.
pub struct Teacher {
    pub spec: ModelSpec,
    pub weight: f32,
    /// The datasets it teaches on (`None`: all that `--distill-on` allows).
    pub on: Option<Vec<usize>>,
    /// For the model card: weights file, sha256, licence.
    pub describe: String,
    net: Box<dyn GraspNet>,
    /// Where it runs: the student's device (`graspd train --device`).
    device: Device,
}

impl Teacher {
    pub fn load(arg: &TeacherArg, device: &Device) -> Result<Teacher> {
        let card = ModelCard::for_weights(arg.arch, &arg.weights)?;
        let spec = card.spec();
        let net = load_network(&spec, &arg.weights, device)?;
        let sha256 = sha256_file(&arg.weights)?;
        Ok(Teacher {
            describe: format!(
                "{} {} (sha256 {}, licence: {}), weight {}{}",
                spec.id(),
                arg.weights.display(),
                sha256,
                if card.licence.is_empty() {
                    "not stated"
                } else {
                    &card.licence
                },
                arg.weight,
                arg.on
                    .as_ref()
                    .map(|on| format!(", on datasets {on:?}"))
                    .unwrap_or_default()
            ),
            spec,
            weight: arg.weight,
            on: arg.on.clone(),
            net,
            device: device.clone(),
        })
    }

    /// The teacher's four maps on `views`, each `[n * size * size]` at the
    /// student's `size`.
    pub fn soft_targets(&self, views: &[&Frame], size: usize) -> Result<[Vec<f32>; 4]> {
        let ts = self.spec.input_size;
        let device = &self.device;
        let mut input = Vec::with_capacity(views.len() * self.spec.in_channels() * ts * ts);
        for v in views {
            let pre = preprocess(v, self.spec.modality, ts, &InputGeometry::Resize)?;
            input.extend_from_slice(&pre.data);
        }
        let x = Tensor::from_vec(
            input,
            (views.len(), self.spec.in_channels(), ts, ts),
            device,
        )?;
        let out = self.net.forward_t(&x, false)?;
        let maps = [&out.pos, &out.cos, &out.sin, &out.width].map(|m| -> Result<Vec<f32>> {
            let m = if ts == size {
                m.clone()
            } else {
                resize_bilinear(m, size, size, false)?
            };
            Ok(m.flatten_all()?.to_dtype(DType::F32)?.to_vec1()?)
        });
        let [a, b, c, d] = maps;
        Ok([a?, b?, c?, d?])
    }
}

fn sha256_file(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    Ok(crate::model::embedded::hex_sha256(&bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn teacher_arguments() {
        let t: TeacherArg = "grconvnet3:w/gr.safetensors".parse().unwrap();
        assert_eq!(t.arch, Arch::GrConvNet3);
        assert_eq!(t.weights, PathBuf::from("w/gr.safetensors"));
        assert_eq!(t.weight, 1.0);
        let t: TeacherArg = "ggcnn2:w/g2.safetensors:0.5".parse().unwrap();
        assert_eq!((t.arch, t.weight), (Arch::Ggcnn2, 0.5));
        assert_eq!(t.weights, PathBuf::from("w/g2.safetensors"));
        // A colon inside the path that is not followed by a number stays in it.
        let t: TeacherArg = "ggcnn:a:b.safetensors".parse().unwrap();
        assert_eq!(t.weights, PathBuf::from("a:b.safetensors"));
        assert_eq!(t.on, None);
        // `@I,J` after the weight (or the path) names the datasets.
        let t: TeacherArg = "ggcnn2:w/g2.safetensors:0.5@2,3".parse().unwrap();
        assert_eq!((t.weight, t.on.clone()), (0.5, Some(vec![2, 3])));
        assert_eq!(t.weights, PathBuf::from("w/g2.safetensors"));
        let t: TeacherArg = "ggcnn2:w/g2.safetensors@1".parse().unwrap();
        assert_eq!((t.weight, t.on.clone()), (1.0, Some(vec![1])));
        // An `@` not followed by indices stays in the path.
        let t: TeacherArg = "ggcnn:w@x/b.safetensors".parse().unwrap();
        assert_eq!(
            (t.weights, t.on),
            (PathBuf::from("w@x/b.safetensors"), None)
        );
        for bad in [
            "grconvnet3",
            "nonet:w.safetensors",
            "ggcnn:",
            "ggcnn:w:0",
            "ggcnn:w:-1",
            "ggcnn:@1",
        ] {
            assert!(bad.parse::<TeacherArg>().is_err(), "{bad}");
        }
    }
}
