//! `graspd train --preview-augment DIR`: a few training samples as the network
//! will see them, for a person to look at before spending CPU-hours. Each PNG
//! is one sample, side by side: the augmented colour view with its ground-truth
//! rectangles, the depth view (near = bright, holes black), then the target
//! maps pos, angle (cos 2θ, mid-grey = 0) and width, then each teacher's pos.

use std::path::Path;

use image::{Rgb, RgbImage};

use super::augment::prepare;
use super::teacher::Teacher;
use super::{SampleSource, TrainConfig};
use crate::error::{Error, Result};
use crate::image_io::Frame;
use crate::render::{draw_grasps, encode_png, frame_background, DrawnGrasp};
use crate::rng::Rng;

/// How many samples a preview writes.
pub const PREVIEW_SAMPLES: usize = 8;

/// Write [`PREVIEW_SAMPLES`] samples drawn as the run's first epoch would draw
/// them (same recipe, seed-derived choice of frames); returns how many.
pub fn write_preview(
    cfg: &TrainConfig,
    sources: &[Box<dyn SampleSource>],
    dir: &Path,
) -> Result<usize> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let spec = &cfg.spec;
    let size = spec.input_size;
    let teachers = cfg
        .teachers
        .iter()
        .map(|t| Teacher::load(t, &candle_core::Device::Cpu))
        .collect::<Result<Vec<_>>>()?;
    let mut rng = Rng::new(cfg.seed);
    for i in 0..PREVIEW_SAMPLES {
        let src = &sources[i % sources.len()];
        let index = rng.below(src.len());
        let raw = src.load(index)?;
        let draw = cfg
            .augment
            .draw(src.pipeline(), &mut rng, size, cfg.deploy_views);
        let p = prepare(
            &raw.frame,
            &raw.rects,
            src.pipeline(),
            spec,
            draw,
            cfg.target_style,
        )?;
        let rects: Vec<DrawnGrasp> = p
            .rects
            .iter()
            .map(|r| DrawnGrasp {
                corners: r.corners,
                quality: 1.0,
                filtered: false,
            })
            .collect();
        let depth_only = Frame::new(None, p.view.depth.clone())?;
        let mut panels = vec![
            draw_grasps(&frame_background(&p.view)?, &rects),
            frame_background(&depth_only)?,
            grey(&p.targets.pos, size, 0.0, 1.0),
            grey(&p.targets.cos, size, -1.0, 1.0),
            grey(&p.targets.width, size, 0.0, 1.0),
        ];
        for t in &teachers {
            let [pos, ..] = t.soft_targets(&[&p.view], size)?;
            panels.push(grey(&pos, size, 0.0, 1.0));
        }
        let path = dir.join(format!("sample_{i:02}_{}.png", raw.id));
        std::fs::write(&path, encode_png(&side_by_side(&panels))?)
            .map_err(|e| Error::io(&path, e))?;
    }
    Ok(PREVIEW_SAMPLES)
}

/// A map as grey, `lo` black and `hi` white.
fn grey(m: &[f32], size: usize, lo: f32, hi: f32) -> RgbImage {
    RgbImage::from_fn(size as u32, size as u32, |x, y| {
        let v = m[y as usize * size + x as usize];
        let g = (255.0 * (v - lo) / (hi - lo)).round().clamp(0.0, 255.0) as u8;
        Rgb([g, g, g])
    })
}

fn side_by_side(panels: &[RgbImage]) -> RgbImage {
    let gap = 4u32;
    let h = panels.iter().map(|p| p.height()).max().unwrap_or(0);
    let w = panels.iter().map(|p| p.width() + gap).sum::<u32>();
    let mut out = RgbImage::from_pixel(w, h, Rgb([40, 40, 40]));
    let mut x0 = 0;
    for p in panels {
        image::imageops::replace(&mut out, p, x0 as i64, 0);
        x0 += p.width() + gap;
    }
    out
}
