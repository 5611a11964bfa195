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
