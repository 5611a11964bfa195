use super::*;

fn plane_depth(w: usize, h: usize) -> Map2 {
    let data = (0..w * h)
        .map(|i| 0.9 + 0.0005 * (i % w) as f32 + 0.0003 * (i / w) as f32)
        .collect();
    Map2::new(h, w, data)
}

fn rgb(w: usize, h: usize) -> RgbImage {
    RgbImage::new(
        w,
        h,
        (0..w * h * 3).map(|i| ((i * 13) % 256) as u8).collect(),
    )
    .unwrap()
}

/// Punches NaN and zero holes into a 40x30 block and a few single pixels.
fn with_holes(mut d: Map2) -> Map2 {
    for y in 200..230 {
        for x in 300..340 {
            d.set(y, x, if (x + y) % 2 == 0 { 0.0 } else { f32::NAN });
        }
    }
    d.set(130, 210, f32::NAN);
    d.set(300, 400, -1.0);
    d
}

#[test]
fn holes_are_inpainted_masked_and_never_reach_the_network() {
    let truth = plane_depth(640, 480);
    let frame = Frame::new(Some(rgb(640, 480)), Some(with_holes(truth.clone()))).unwrap();
    let p = preprocess(&frame, Modality::Rgbd, 224, &InputGeometry::CenterCrop).unwrap();
    assert!(p.data.iter().all(|v| v.is_finite()));
    let (ox, oy) = (208, 128);
    let crop = p.depth_crop.as_ref().unwrap();
    let mean = p.depth_mean.unwrap();
    let mut max_err = 0.0f32;
    for r in 0..224 {
        for c in 0..224 {
            let (y, x) = (r + oy, c + ox);
            let hole = (200..230).contains(&y) && (300..340).contains(&x)
                || (y, x) == (130, 210)
                || (y, x) == (300, 400);
            assert_eq!(p.hole_mask[r * 224 + c], hole, "mask at ({r}, {c})");
            // depth_crop keeps the file's values, holes included.
            let raw = frame.depth.as_ref().unwrap().get(y, x);
            assert!(crop.get(r, c) == raw || (raw.is_nan() && crop.get(r, c).is_nan()));
            // The network sees the plane (|d - mean| < 1 here, so no clipping).
            max_err = max_err.max((p.data[r * 224 + c] + mean - truth.get(y, x)).abs());
        }
    }
    assert!(max_err < 1e-3, "inpainting error {max_err} m");
    assert_eq!(p.hole_mask.iter().filter(|&&h| h).count(), 30 * 40 + 2);
}

#[test]
fn resized_holes_are_filled_before_resizing() {
    let truth = plane_depth(640, 480);
    let frame = Frame::new(None, Some(with_holes(truth))).unwrap();
    let p = preprocess(&frame, Modality::Depth, 300, &InputGeometry::Resize).unwrap();
    assert!(p.data.iter().all(|v| v.is_finite()));
    let holes = p.hole_mask.iter().filter(|&&h| h).count();
    // 40x30 source pixels shrink by 640/300 x 480/300 to about 19x19.
    assert!((300..=450).contains(&holes), "{holes} hole pixels");
    let crop = p.depth_crop.as_ref().unwrap();
    for (i, &h) in p.hole_mask.iter().enumerate() {
        assert!(crop.data[i].is_finite());
        assert_eq!(h, crop.data[i] == 0.0, "pixel {i}");
    }
    // A plane stays a plane through the resize: all values inside its range.
    let mean = p.depth_mean.unwrap();
    assert!(p.data.iter().all(|&v| (0.89..1.4).contains(&(v + mean))));
    assert_eq!(p.transform.scale_x, 640.0 / 300.0);
    assert_eq!(p.transform.scale_y, 480.0 / 300.0);
}

#[test]
fn all_hole_depth_is_refused() {
    let mut d = Map2::filled(480, 640, 0.0);
    d.set(0, 0, f32::NAN);
    let frame = Frame::new(None, Some(d)).unwrap();
    let err = preprocess(&frame, Modality::Depth, 300, &InputGeometry::CenterCrop).unwrap_err();
    assert!(matches!(err, Error::InvalidInput(_)), "{err}");
}

#[test]
fn roi_equal_to_the_centre_crop_gives_the_same_input() {
    let frame = Frame::new(Some(rgb(640, 480)), Some(plane_depth(640, 480))).unwrap();
    let centre = preprocess(&frame, Modality::Rgbd, 224, &InputGeometry::CenterCrop).unwrap();
    let roi = InputGeometry::Roi {
        x: 208,
        y: 128,
        width: 224,
        height: 224,
    };
    assert_eq!(
        preprocess(&frame, Modality::Rgbd, 224, &roi).unwrap(),
        centre
    );
    let at = InputGeometry::CropAt {
        center_x: 320.9,
        center_y: 240.0,
    };
    assert_eq!(
        preprocess(&frame, Modality::Rgbd, 224, &at).unwrap(),
        centre
    );
}

#[test]
fn roi_is_resized_and_carries_its_transform() {
    let frame = Frame::new(Some(rgb(640, 480)), Some(plane_depth(640, 480))).unwrap();
    let roi = InputGeometry::Roi {
        x: 100,
        y: 40,
        width: 400,
        height: 360,
    };
    let p = preprocess(&frame, Modality::Rgbd, 224, &roi).unwrap();
    assert_eq!(p.data.len(), 4 * 224 * 224);
    assert_eq!(p.transform.to_original(0.0, 0.0), (100.0, 40.0));
    assert_eq!(p.transform.to_original(224.0, 224.0), (500.0, 400.0));
    // Upsampling a small ROI works too (no anti-aliasing).
    let small = InputGeometry::Roi {
        x: 10,
        y: 10,
        width: 50,
        height: 60,
    };
    let p = preprocess(&frame, Modality::Depth, 300, &small).unwrap();
    let mean = p.depth_mean.unwrap();
    assert!(p.data.iter().all(|&v| (0.9..0.96).contains(&(v + mean))));
}

#[test]
fn small_frames_need_resize_or_roi() {
    let frame = Frame::new(None, Some(plane_depth(200, 150))).unwrap();
    let err = preprocess(&frame, Modality::Depth, 300, &InputGeometry::CenterCrop).unwrap_err();
    assert!(err.to_string().contains("200x150"), "{err}");
    let at = InputGeometry::CropAt {
        center_x: 10.0,
        center_y: 10.0,
    };
    assert!(preprocess(&frame, Modality::Depth, 300, &at).is_err());
    assert!(preprocess(&frame, Modality::Depth, 300, &InputGeometry::Resize).is_ok());
    assert!(preprocess(&frame, Modality::Depth, 0, &InputGeometry::Resize).is_err());
}

#[test]
fn rgb_only_channels_are_planar_r_g_b() {
    let img = rgb(640, 480);
    let frame = Frame::new(Some(img.clone()), None).unwrap();
    let p = preprocess(&frame, Modality::Rgb, 224, &InputGeometry::CenterCrop).unwrap();
    assert_eq!(p.channels, 3);
    assert!(p.depth_crop.is_none() && p.depth_mean.is_none());
    assert!(p.hole_mask.iter().all(|&h| !h));
    let m = p.rgb_mean.unwrap();
    let px = img.pixel(128 + 5, 208 + 7);
    for (c, &v) in px.iter().enumerate() {
        assert_eq!(p.data[c * 224 * 224 + 5 * 224 + 7], v as f32 / 255.0 - m);
    }
}

#[test]
fn hand_built_inconsistent_frames_are_refused_not_panicked_on() {
    let frame = Frame {
        rgb: Some(rgb(640, 480)),
        depth: Some(plane_depth(320, 240)),
    };
    let err = preprocess(&frame, Modality::Rgbd, 224, &InputGeometry::CenterCrop).unwrap_err();
    assert!(err.to_string().contains("320x240"), "{err}");
    let frame = Frame {
        rgb: Some(RgbImage {
            width: 640,
            height: 480,
            data: vec![0; 9],
        }),
        depth: None,
    };
    assert!(preprocess(&frame, Modality::Rgb, 224, &InputGeometry::CenterCrop).is_err());
}

#[test]
fn full_frame_keeps_native_scale_and_repeats_edges_into_the_padding() {
    // 640x470 with a multiple of 12: 648x480, the frame in the top-left.
    let (w, h) = (640, 470);
    let frame = Frame::new(Some(rgb(w, h)), Some(with_holes(plane_depth(w, h)))).unwrap();
    let full = InputGeometry::Full { multiple: 12 };
    let p = preprocess(&frame, Modality::Rgbd, 300, &full).unwrap();
    assert_eq!(
        (p.height, p.width, p.valid_height, p.valid_width),
        (480, 648, h, w)
    );
    assert_eq!(p.data.len(), 4 * 480 * 648);
    assert_eq!(p.hole_mask.len(), w * h);
    assert_eq!(
        p.depth_crop.as_ref().map(|d| (d.height, d.width)),
        Some((h, w))
    );
    let t = p.transform;
    assert_eq!(
        (t.offset_x, t.offset_y, t.scale_x, t.scale_y),
        (0.0, 0.0, 1.0, 1.0)
    );
    // The frame part equals the same frame cut by a ROI of its own size (no
    // resize, so the same crop, inpainting and normalisation).
    let roi = InputGeometry::Roi {
        x: 0,
        y: 0,
        width: w,
        height: h,
    };
    let r = preprocess(&frame, Modality::Rgbd, 300, &roi).unwrap();
    assert_eq!(r.valid_width, 300);
    let same = preprocess(
        &frame,
        Modality::Rgbd,
        300,
        &InputGeometry::Full { multiple: 1 },
    )
    .unwrap();
    assert_eq!((same.height, same.width), (h, w));
    for c in 0..4 {
        let padded = &p.data[c * 480 * 648..][..480 * 648];
        let plain = &same.data[c * h * w..][..h * w];
        for y in 0..480 {
            for x in 0..648 {
                // Right and bottom padding repeat the last column and row.
                let src = plain[y.min(h - 1) * w + x.min(w - 1)];
                assert_eq!(padded[y * 648 + x], src, "channel {c} at ({x}, {y})");
            }
        }
    }
    assert!(p.data.iter().all(|v| v.is_finite()));
}
