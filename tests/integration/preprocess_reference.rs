//! Preprocessing parity with the reference pipelines' own intermediate arrays
//! (`pre.*` and `x` of shared/reference/*.safetensors).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use graspd::image_io::{read_depth_file, read_rgb_file, Frame};
use graspd::model::Modality;
use graspd::preprocess::{preprocess, to_batch_tensor, InputGeometry, Preprocessed};

fn load(path: &Path) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(path, &Device::Cpu).expect("reference safetensors")
}

fn f32s(t: &HashMap<String, Tensor>, key: &str) -> Vec<f32> {
    t[key].flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

fn u8s(t: &HashMap<String, Tensor>, key: &str) -> Vec<u8> {
    t[key].flatten_all().unwrap().to_vec1::<u8>().unwrap()
}

fn max_err(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// The file in `dir` whose name is `prefix*suffix` (first in name order).
fn find(dir: &Path, prefix: &str, suffix: &str) -> PathBuf {
    let mut hits: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy();
            name.starts_with(prefix) && name.ends_with(suffix)
        })
        .collect();
    hits.sort();
    hits.into_iter()
        .next()
        .unwrap_or_else(|| panic!("no {prefix}*{suffix} in {}", dir.display()))
}

fn cornell_frame(shared: &Path) -> Frame {
    let dir = shared.join("data/cornell/01");
    let rgb = read_rgb_file(&dir.join("pcd0100r.png")).unwrap();
    let depth = read_depth_file(&dir.join("pcd0100d.tiff"), 1.0).unwrap();
    Frame::new(Some(rgb), Some(depth)).unwrap()
}

fn depth_only(frame: &Frame) -> Frame {
    Frame::new(None, frame.depth.clone()).unwrap()
}

#[test]
fn cornell_grconvnet3_centre_crop_224() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("cornell_grconvnet3_centre_crop_224")
    else {
        return;
    };
    let frame = cornell_frame(&shared);
    let p = preprocess(&frame, Modality::Rgbd, 224, &InputGeometry::CenterCrop).unwrap();
    assert_eq!((p.transform.offset_x, p.transform.offset_y), (208.0, 128.0));
    assert_eq!((p.transform.scale_x, p.transform.scale_y), (1.0, 1.0));
    // The Cornell TIFFs are already inpainted: no holes in this crop.
    assert!(p.hole_mask.iter().all(|&h| !h));

    let reference = load(&shared.join("reference/grconvnet3/cornell_pcd0100.safetensors"));
    assert_eq!(
        p.rgb_crop.as_ref().unwrap().data,
        u8s(&reference, "pre.rgb_crop_u8")
    );
    assert_eq!(
        p.depth_crop.as_ref().unwrap().data,
        f32s(&reference, "pre.depth_crop")
    );

    let alt = load(&shared.join("reference/grconvnet3/cornell_pcd0100_altdepthnorm.safetensors"));
    let x = f32s(&alt, "x");
    let err = max_err(&p.data, &x);
    let depth_err = max_err(&p.data[..224 * 224], &x[..224 * 224]);
    eprintln!(
        "grconvnet3 cornell x: max err {err:e} (depth channel {depth_err:e}), depth mean {:?}, rgb mean {:?}",
        p.depth_mean, p.rgb_mean
    );
    assert!(err <= 1e-6, "max err {err}");
    // The .grasps.json records the means the reference used.
    assert_eq!(p.depth_mean, Some(1.157741665840149f64 as f32));
    assert_eq!(p.rgb_mean, Some(0.7866447567939758f64 as f32));

    let batch = to_batch_tensor(&[&p, &p], &Device::Cpu).unwrap();
    assert_eq!(batch.dims(), &[2, 4, 224, 224]);
    let b1 = batch
        .get(1)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert_eq!(b1, p.data);
}

#[test]
fn cornell_ggcnn_centre_crop_300() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("cornell_ggcnn_centre_crop_300") else {
        return;
    };
    let frame = depth_only(&cornell_frame(&shared));
    let p = preprocess(&frame, Modality::Depth, 300, &InputGeometry::CenterCrop).unwrap();
    assert_eq!((p.transform.offset_x, p.transform.offset_y), (170.0, 90.0));
    assert_eq!(p.hole_mask.iter().filter(|&&h| h).count(), 0);
    assert!(p.rgb_crop.is_none() && p.rgb_mean.is_none());
    for net in ["ggcnn", "ggcnn2"] {
        let reference = load(&shared.join(format!("reference/{net}/cornell_pcd0100.safetensors")));
        assert_eq!(
            p.depth_crop.as_ref().unwrap().data,
            f32s(&reference, "pre.depth_crop")
        );
        let err = max_err(&p.data, &f32s(&reference, "x"));
        eprintln!("{net} cornell x: max err {err:e}");
        assert!(err <= 1e-6, "{net}: max err {err}");
    }
}

/// Counts differing u8 samples and the largest difference.
fn u8_diff(a: &[u8], b: &[u8]) -> (usize, u8) {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).fold((0, 0), |(n, m), (&x, &y)| {
        let d = x.abs_diff(y);
        (n + (d > 0) as usize, m.max(d))
    })
}

#[test]
fn jacquard_grconvnet3_resize_224() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("jacquard_grconvnet3_resize_224") else {
        return;
    };
    let src = shared.join("reference/grconvnet3/src");
    let rgb = read_rgb_file(&find(&src, "", "_RGB.png")).unwrap();
    let depth = read_depth_file(&find(&src, "", "_perfect_depth.tiff"), 1.0).unwrap();
    let frame = Frame::new(Some(rgb), Some(depth)).unwrap();
    let p = preprocess(&frame, Modality::Rgbd, 224, &InputGeometry::Resize).unwrap();
    assert_eq!(p.transform.scale_x, 1024.0 / 224.0);
    assert_eq!((p.transform.offset_x, p.transform.offset_y), (0.0, 0.0));

    let reference = load(&shared.join("reference/grconvnet3/jacquard_1a1ec1cf_0.safetensors"));
    let (n_diff, max_diff) = u8_diff(
        &p.rgb_crop.as_ref().unwrap().data,
        &u8s(&reference, "pre.rgb_crop_u8"),
    );
    let depth_err = max_err(
        &p.depth_crop.as_ref().unwrap().data,
        &f32s(&reference, "pre.depth_crop"),
    );
    // The reference x used the d/255 inference normalisation for depth: compare colour only.
    let x = f32s(&reference, "x");
    let plane = 224 * 224;
    let rgb_err = max_err(&p.data[plane..], &x[plane..]);
    eprintln!(
        "grconvnet3 jacquard resize: rgb u8 {n_diff} samples differ (max {max_diff}), \
         depth_crop max err {depth_err:e}, x rgb channels max err {rgb_err:e}"
    );
    assert!(
        n_diff <= 8 && max_diff <= 1,
        "{n_diff} u8 samples differ, max {max_diff}"
    );
    assert!(depth_err <= 1e-5, "depth_crop max err {depth_err}");
    assert!(rgb_err <= 1e-6, "x rgb max err {rgb_err}");
}

#[test]
fn jacquard_ggcnn2_resize_300() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("jacquard_ggcnn2_resize_300") else {
        return;
    };
    let dir = std::fs::read_dir(shared.join("data/jacquard"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            p.file_name()
                .unwrap()
                .to_string_lossy()
                .starts_with("1a9fa4c2")
        })
        .expect("jacquard object 1a9fa4c2");
    let depth = read_depth_file(&find(&dir, "0_", "_perfect_depth.tiff"), 1.0).unwrap();
    let frame = Frame::new(None, Some(depth)).unwrap();
    let p = preprocess(&frame, Modality::Depth, 300, &InputGeometry::Resize).unwrap();
    assert_eq!(p.transform.scale_x, 1024.0 / 300.0);

    let reference = load(&shared.join("reference/ggcnn2/jacquard_1a9fa4c2_0.safetensors"));
    let crop_err = max_err(
        &p.depth_crop.as_ref().unwrap().data,
        &f32s(&reference, "pre.depth_crop"),
    );
    let x_err = max_err(&p.data, &f32s(&reference, "x"));
    eprintln!("ggcnn2 jacquard resize: depth_crop max err {crop_err:e}, x max err {x_err:e}");
    assert!(crop_err <= 1e-5, "depth_crop max err {crop_err}");
    assert!(x_err <= 1e-6, "x max err {x_err}");
}

#[test]
fn preprocessing_refuses_missing_channels() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("preprocessing_refuses_missing_channels")
    else {
        return;
    };
    let frame = cornell_frame(&shared);
    let depth = depth_only(&frame);
    let err = preprocess(&depth, Modality::Rgbd, 224, &InputGeometry::CenterCrop).unwrap_err();
    assert!(matches!(err, graspd::Error::InvalidInput(_)), "{err}");
    let rgb = Frame::new(frame.rgb.clone(), None).unwrap();
    assert!(preprocess(&rgb, Modality::Depth, 300, &InputGeometry::CenterCrop).is_err());
    // RGB-only uses the same colour normalisation as RGB-D.
    let p_rgb = preprocess(&rgb, Modality::Rgb, 224, &InputGeometry::CenterCrop).unwrap();
    let p_rgbd = preprocess(&frame, Modality::Rgbd, 224, &InputGeometry::CenterCrop).unwrap();
    assert_eq!(p_rgb.data[..], p_rgbd.data[224 * 224..]);
    let mixed: Vec<&Preprocessed> = vec![&p_rgb, &p_rgbd];
    assert!(to_batch_tensor(&mixed, &Device::Cpu).is_err());
}

/// Prints (never asserts) how long decoding and preprocessing take on real frames.
#[test]
fn timing_report() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("timing_report") else {
        return;
    };
    let time = |label: &str, f: &mut dyn FnMut()| {
        f();
        let n = 10;
        let t = std::time::Instant::now();
        for _ in 0..n {
            f();
        }
        eprintln!(
            "{label}: {:.2} ms",
            t.elapsed().as_secs_f64() * 1e3 / n as f64
        );
    };
    let dir = shared.join("data/cornell/01");
    let (png, tif) = (
        std::fs::read(dir.join("pcd0100r.png")).unwrap(),
        std::fs::read(dir.join("pcd0100d.tiff")).unwrap(),
    );
    time("decode cornell 640x480 PNG + float TIFF", &mut || {
        let rgb = graspd::image_io::decode_rgb(&png, Default::default()).unwrap();
        let d = graspd::image_io::decode_depth(&tif, Default::default(), 1.0).unwrap();
        assert_eq!((rgb.width, d.height), (640, 480));
    });
    let frame = cornell_frame(&shared);
    time("preprocess cornell RGB-D centre crop 224", &mut || {
        preprocess(&frame, Modality::Rgbd, 224, &InputGeometry::CenterCrop).unwrap();
    });
    let mut holes = frame.clone();
    let d = holes.depth.as_mut().unwrap();
    for i in (0..d.data.len()).filter(|i| i % 7 == 0 || (i / 640) % 50 < 5) {
        d.data[i] = 0.0;
    }
    time(
        "preprocess cornell RGB-D centre crop 224, ~25% holes",
        &mut || {
            preprocess(&holes, Modality::Rgbd, 224, &InputGeometry::CenterCrop).unwrap();
        },
    );
    let src = shared.join("reference/grconvnet3/src");
    let rgb = read_rgb_file(&find(&src, "", "_RGB.png")).unwrap();
    let depth = read_depth_file(&find(&src, "", "_perfect_depth.tiff"), 1.0).unwrap();
    let jac = Frame::new(Some(rgb), Some(depth)).unwrap();
    time("preprocess jacquard RGB-D 1024 -> 224 resize", &mut || {
        preprocess(&jac, Modality::Rgbd, 224, &InputGeometry::Resize).unwrap();
    });
}
