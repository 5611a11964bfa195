//! The work around the network for one camera frame: decode a PNG colour
//! image and a float32 TIFF depth image, pre-process to the network input,
//! and post-process four maps (filters, peak finding, NMS). The frame is made
//! here, deterministically, so the measurement needs no data on disk.

use std::io::Cursor;
use std::time::Instant;

use candle_core::{Device, Tensor};
use image::ImageEncoder;
use serde::Serialize;
use tiff::encoder::{colortype, TiffEncoder};

use super::{ms, summarize, RunPlan};
use crate::error::{Error, Result};
use crate::image_io::{decode_depth, decode_rgb, DepthEncoding, Frame, RgbEncoding};
use crate::map::Map2;
use crate::model::ModelSpec;
use crate::postprocess::{detect_grasps, post_process_maps, PostConfig};
use crate::preprocess::{preprocess, to_batch_tensor, InputGeometry};

/// Side lengths of the synthetic camera frame.
pub const FRAME_WIDTH: usize = 640;
pub const FRAME_HEIGHT: usize = 480;

/// Median milliseconds per stage for one frame.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct NonNetwork {
    pub frame: String,
    pub network_input: usize,
    pub geometry: String,
    pub png_bytes: usize,
    pub tiff_bytes: usize,
    pub decode_rgb_png_ms: f64,
    pub decode_depth_tiff_ms: f64,
    /// Crop/resize, inpainting, normalisation and the batch tensor.
    pub preprocess_ms: f64,
    /// Tensors to maps, Gaussian filters, peak finding, NMS, back to image pixels.
    pub postprocess_ms: f64,
    pub total_ms: f64,
    pub grasps_found: usize,
    /// MCFG-Net ms per frame this run measured (when the benched model is MCFG-Net).
    pub mcfg_forward_ms_per_frame: Option<f64>,
    pub percent_of_mcfg_forward: Option<f64>,
}

/// A tabletop scene: a tilted plane at ~0.7 m with three boxes standing on
/// it, sensor-like noise in colour and depth, and a sprinkle of depth holes.
/// Returns (PNG bytes, float32 TIFF bytes in metres).
pub fn synthetic_frame() -> Result<(Vec<u8>, Vec<u8>)> {
    let (w, h) = (FRAME_WIDTH, FRAME_HEIGHT);
    let boxes = [
        (
            120usize,
            140usize,
            110usize,
            90usize,
            0.08f32,
            [200u8, 40, 40],
        ),
        (330, 220, 80, 140, 0.05, [40, 160, 60]),
        (470, 90, 100, 100, 0.11, [50, 70, 200]),
    ];
    let mut rgb = Vec::with_capacity(w * h * 3);
    let mut depth = Vec::with_capacity(w * h);
    for r in 0..h {
        for c in 0..w {
            let noise = hash(r, c);
            let inside = boxes
                .iter()
                .find(|(x, y, bw, bh, _, _)| c >= *x && c < x + bw && r >= *y && r < y + bh);
            let base = match inside {
                Some((_, _, _, _, _, col)) => *col,
                None => [150, 130, (100 + r / 8) as u8],
            };
            for v in base {
                rgb.push(v.saturating_add((noise % 9) as u8));
            }
            let table = 0.70 + 0.0002 * r as f32;
            let d = match inside {
                Some((_, _, _, _, height, _)) => table - height,
                None => table,
            };
            // About one pixel in 64 is a hole (0), as stereo depth has.
            let hole = noise.is_multiple_of(64);
            depth.push(if hole {
                0.0
            } else {
                d + (noise % 7) as f32 * 1e-4
            });
        }
    }
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(&rgb, w as u32, h as u32, image::ExtendedColorType::Rgb8)
        .map_err(|e| Error::decode("synthetic PNG", e))?;
    let mut tiff = Cursor::new(Vec::new());
    TiffEncoder::new(&mut tiff)
        .and_then(|mut enc| enc.write_image::<colortype::Gray32Float>(w as u32, h as u32, &depth))
        .map_err(|e| Error::decode("synthetic TIFF", e))?;
    Ok((png, tiff.into_inner()))
}

fn hash(r: usize, c: usize) -> u32 {
    let mut x = (r as u32).wrapping_mul(0x9E37_79B1) ^ (c as u32).wrapping_mul(0x85EB_CA77);
    x ^= x >> 15;
    x = x.wrapping_mul(0x2C1B_3C6D);
    x ^ (x >> 12)
}

/// Network-sized raw maps with a few clear peaks (so peak finding and NMS do
/// real work), as `[1, 1, S, S]` tensors in the order pos, cos, sin, width.
fn synthetic_maps(size: usize, device: &Device) -> Result<[Tensor; 4]> {
    let peaks = [
        (0.3, 0.3, 0.9),
        (0.6, 0.35, 0.7),
        (0.5, 0.7, 0.8),
        (0.8, 0.8, 0.5),
    ];
    let s = size as f32;
    let mut maps: [Vec<f32>; 4] = std::array::from_fn(|_| Vec::with_capacity(size * size));
    for r in 0..size {
        for c in 0..size {
            let (y, x) = (r as f32 / s, c as f32 / s);
            let q: f32 = peaks
                .iter()
                .map(|(py, px, a)| a * (-((y - py).powi(2) + (x - px).powi(2)) / 0.004).exp())
                .sum();
            let theta = 3.0 * x - 2.0 * y;
            maps[0].push(q);
            maps[1].push((2.0 * theta).cos());
            maps[2].push((2.0 * theta).sin());
            maps[3].push(0.2 + 0.1 * y);
        }
    }
    let [p, c, s, w] = maps.map(|m| Tensor::from_vec(m, (1, 1, size, size), device));
    Ok([p?, c?, s?, w?])
}

/// Median stage times over `plan` for a `FRAME_WIDTH x FRAME_HEIGHT` RGB-D
/// frame brought to `spec`'s input size by the default geometry (centre crop).
pub fn non_network_costs(spec: &ModelSpec, plan: RunPlan, device: &Device) -> Result<NonNetwork> {
    plan.validate()?;
    let (png, tiff) = synthetic_frame()?;
    let maps = synthetic_maps(spec.input_size, device)?;
    let geometry = InputGeometry::default();
    let post = PostConfig {
        width_scale: spec.width_scale,
        nms_iou: Some(0.3),
        ..PostConfig::default()
    };
    let mut t = [Vec::new(), Vec::new(), Vec::new(), Vec::new()];
    let mut found = 0;
    for i in 0..plan.warmup + plan.runs {
        let t0 = Instant::now();
        let rgb = decode_rgb(&png, RgbEncoding::Png)?;
        let t1 = Instant::now();
        let depth = decode_depth(&tiff, DepthEncoding::TiffF32, 1.0)?;
        let t2 = Instant::now();
        let frame = Frame::new(Some(rgb), Some(depth))?;
        let pre = preprocess(&frame, spec.modality, spec.input_size, &geometry)?;
        let x = to_batch_tensor(&[&pre], device)?;
        let t3 = Instant::now();
        let [pos, cos, sin, width] = maps
            .each_ref()
            .map(|m| Map2::from_tensor(m).map_err(Error::from));
        let pm = post_process_maps(&pos?, &cos?, &sin?, &width?, &post)?;
        let grasps: Vec<_> = detect_grasps(&pm, &post)?
            .into_iter()
            .map(|g| g.to_original(&pre.transform))
            .collect();
        let t4 = Instant::now();
        found = grasps.len();
        drop(x);
        if i >= plan.warmup {
            for (k, (a, b)) in [(t0, t1), (t1, t2), (t2, t3), (t3, t4)].iter().enumerate() {
                t[k].push(ms(b.duration_since(*a)));
            }
        }
    }
    let med = |v: &Vec<f64>| summarize(v).0;
    let stages = [med(&t[0]), med(&t[1]), med(&t[2]), med(&t[3])];
    Ok(NonNetwork {
        frame: format!("{FRAME_WIDTH}x{FRAME_HEIGHT} RGB-D"),
        network_input: spec.input_size,
        geometry: "center_crop".into(),
        png_bytes: png.len(),
        tiff_bytes: tiff.len(),
        decode_rgb_png_ms: stages[0],
        decode_depth_tiff_ms: stages[1],
        preprocess_ms: stages[2],
        postprocess_ms: stages[3],
        total_ms: stages.iter().sum(),
        grasps_found: found,
        mcfg_forward_ms_per_frame: None,
        percent_of_mcfg_forward: None,
    })
}

impl NonNetwork {
    /// Relate the total to an MCFG-Net forward measured in the same run.
    pub fn relate_to(&mut self, mcfg_ms_per_frame: f64) {
        self.mcfg_forward_ms_per_frame = Some(mcfg_ms_per_frame);
        self.percent_of_mcfg_forward = Some(100.0 * self.total_ms / mcfg_ms_per_frame);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Arch;

    #[test]
    fn synthetic_frame_decodes_to_the_scene() {
        let (png, tiff) = synthetic_frame().unwrap();
        let rgb = decode_rgb(&png, RgbEncoding::Auto).unwrap();
        let d = decode_depth(&tiff, DepthEncoding::Auto, 1.0).unwrap();
        assert_eq!((rgb.width, rgb.height), (FRAME_WIDTH, FRAME_HEIGHT));
        assert_eq!((d.width, d.height), (FRAME_WIDTH, FRAME_HEIGHT));
        // Inside the first box the surface is 8 cm above the table.
        let (on_box, table) = (d.get(150, 130), d.get(150, 20));
        assert!(on_box > 0.0 && table > 0.0);
        assert!((table - on_box - 0.08).abs() < 0.02, "{table} {on_box}");
        assert!(rgb.pixel(150, 130)[0] >= 200);
        let holes = d.data.iter().filter(|v| **v == 0.0).count();
        assert!(holes > 1000 && holes < 20_000, "{holes}");
        assert_eq!(synthetic_frame().unwrap().0, png, "deterministic");
    }

    #[test]
    fn non_network_costs_finds_the_planted_peaks() {
        let spec = ModelSpec::preset(Arch::McfgNet);
        let plan = RunPlan { warmup: 0, runs: 1 };
        let mut nn = non_network_costs(&spec, plan, &Device::Cpu).unwrap();
        assert!(nn.grasps_found >= 3, "{nn:?}");
        assert!(nn.total_ms > 0.0);
        nn.relate_to(nn.total_ms * 10.0);
        assert!((nn.percent_of_mcfg_forward.unwrap() - 10.0).abs() < 1e-9);
    }
}
