//! Tiny on-disk Cornell / Jacquard datasets for the data and eval tests.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// A fresh temporary directory for this test process.
pub fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("graspd-data-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A float32 single-channel TIFF (uncompressed).
pub fn write_depth_tiff(path: &Path, w: u32, h: u32, f: impl Fn(u32, u32) -> f32) {
    let data: Vec<f32> = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .map(|(x, y)| f(x, y))
        .collect();
    let file = std::fs::File::create(path).unwrap();
    let mut enc = tiff::encoder::TiffEncoder::new(file).unwrap();
    enc.write_image::<tiff::encoder::colortype::Gray32Float>(w, h, &data)
        .unwrap();
}

pub fn write_rgb_png(path: &Path, w: u32, h: u32, f: impl Fn(u32, u32) -> [u8; 3]) {
    let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb(f(x, y)));
    img.save(path).unwrap();
}

/// A table top at 1 m with a box 5 cm closer; its outline is what a network could grasp.
pub fn scene_depth(x: u32, y: u32, cx: u32, cy: u32) -> f32 {
    if x.abs_diff(cx) < 20 && y.abs_diff(cy) < 40 {
        0.95
    } else {
        1.0
    }
}

/// Cornell-style sample `pcd<stem>` in `dir` (w x h), rectangles as `x y` text.
pub fn cornell_sample(dir: &Path, stem: &str, w: u32, h: u32, cpos: &str) {
    std::fs::create_dir_all(dir).unwrap();
    let (cx, cy) = (w / 2, h / 2);
    write_rgb_png(&dir.join(format!("pcd{stem}r.png")), w, h, |x, y| {
        [(x % 256) as u8, (y % 256) as u8, 128]
    });
    write_depth_tiff(&dir.join(format!("pcd{stem}d.tiff")), w, h, |x, y| {
        scene_depth(x, y, cx, cy)
    });
    std::fs::write(dir.join(format!("pcd{stem}cpos.txt")), cpos).unwrap();
}

/// Jacquard-style sample `<n>_<object>` under `root/<object>/`.
pub fn jacquard_sample(root: &Path, object: &str, n: usize, size: u32, grasps: &str) {
    let dir = root.join(object);
    std::fs::create_dir_all(&dir).unwrap();
    let id = format!("{n}_{object}");
    let c = size / 2;
    write_rgb_png(&dir.join(format!("{id}_RGB.png")), size, size, |x, y| {
        [(x % 256) as u8, (y % 256) as u8, 90]
    });
    write_depth_tiff(
        &dir.join(format!("{id}_perfect_depth.tiff")),
        size,
        size,
        |x, y| scene_depth(x, y, c, c),
    );
    std::fs::write(dir.join(format!("{id}_grasps.txt")), grasps).unwrap();
}

/// Cornell frames under `root/c/01`, one per rectangle file of `cornell`,
/// and `jacquard` frames of one object under `root/j` with the grasp lines
/// `grasps`: the root and its `cornell:DIR` and `jacquard:DIR` arguments.
pub fn cornell_and_jacquard(
    name: &str,
    cornell: &[String],
    jacquard: usize,
    grasps: &str,
) -> (PathBuf, String, String) {
    let root = temp_dir(name);
    for (k, rect) in cornell.iter().enumerate() {
        cornell_sample(&root.join("c/01"), &format!("01{k:02}"), 320, 304, rect);
    }
    for n in 0..jacquard {
        jacquard_sample(&root.join("j"), "mug", n, 256, grasps);
    }
    let c = format!("cornell:{}", root.join("c").display());
    let j = format!("jacquard:{}", root.join("j").display());
    (root, c, j)
}

/// Every tensor of a safetensors file.
pub fn load_tensors(p: &Path) -> std::collections::HashMap<String, candle_core::Tensor> {
    candle_core::safetensors::load(p, &candle_core::Device::Cpu).unwrap()
}

/// A tensor's elements as f32.
pub fn values(t: &candle_core::Tensor) -> Vec<f32> {
    t.to_dtype(candle_core::DType::F32)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap()
}
