//! Rectangle geometry of every transform of the full recipe.

use std::f32::consts::{FRAC_PI_2, PI};

use super::*;

const S: usize = 64;

fn draw(angle: f32, scale: f32, flip: bool) -> FullAug {
    FullAug {
        angle,
        scale,
        flip,
        ..FullAug::IDENTITY
    }
}

/// Difference of two grasp angles modulo pi, in [0, pi/2].
fn angle_gap(a: f32, b: f32) -> f32 {
    let d = (a - b).rem_euclid(PI);
    d.min(PI - d)
}

/// A 120 x 100 depth frame at 1 m with a 3 x 3 block at 2 m centred on `mark`,
/// the colour image black with the same block white.
fn marked(mark: (usize, usize)) -> Frame {
    let (w, h) = (120, 100);
    let mut d = Map2::filled(h, w, 1.0);
    let mut rgb = vec![0u8; w * h * 3];
    for y in mark.1 - 1..=mark.1 + 1 {
        for x in mark.0 - 1..=mark.0 + 1 {
            d.set(y, x, 2.0);
            rgb[(y * w + x) * 3..][..3].copy_from_slice(&[255, 255, 255]);
        }
    }
    Frame::new(Some(RgbImage::new(w, h, rgb).unwrap()), Some(d)).unwrap()
}

#[test]
fn forward_and_inverse_are_each_others_inverse() {
    for (a, s, f) in [(0.3, 1.2, false), (-2.5, 0.8, true), (PI, 1.5, true)] {
        let mut t = place_view(&draw(a, s, f), 1.0, (120, 100), &[], S);
        t.src_center = [40.5, 37.25];
        for p in [[0.0, 0.0], [12.5, -3.0], [63.0, 63.0]] {
            let q = t.forward(t.inverse(p));
            assert!(
                (q[0] - p[0]).abs() < 1e-4 && (q[1] - p[1]).abs() < 1e-4,
                "{p:?} {q:?}"
            );
        }
    }
}

#[test]
fn a_rectangle_corner_stays_on_its_pixel_under_any_view() {
    let mark = (70, 45);
    let frame = marked(mark);
    let r = GraspRect::new([[70.0, 45.0], [90.0, 45.0], [90.0, 53.0], [70.0, 53.0]]);
    let mut rng = Rng::new(5);
    for i in 0..40 {
        let mut aug = FullAug::draw(&mut rng, S);
        aug.scale = 1.0; // keep the 3 x 3 mark sharp enough to find
        let t = place_view(&aug, 1.0, frame.size(), &[r], S);
        let view = warp(&frame, &t, S).unwrap();
        let [x, y] = t.rect(&r).corners[0];
        let (xi, yi) = (x.round() as usize, y.round() as usize);
        let d = view.depth.as_ref().unwrap().get(yi, xi);
        assert!(d > 1.5, "draw {i}: corner at ({x}, {y}) reads depth {d}");
        assert!(
            view.rgb.as_ref().unwrap().pixel(yi, xi)[0] > 120,
            "draw {i}"
        );
    }
}

#[test]
fn rotation_turns_the_grasp_angle_and_keeps_its_size() {
    // Horizontal rectangle: angle 0, opening 20, jaw 8.
    let r = GraspRect::new([[50.0, 50.0], [70.0, 50.0], [70.0, 58.0], [50.0, 58.0]]);
    for theta in [0.4f32, FRAC_PI_2, -1.3, 2.9] {
        let t = place_view(&draw(theta, 1.0, false), 1.0, (120, 100), &[r], S);
        let m = t.rect(&r);
        // M rotates (1, 0) to (cos, sin) with rows pointing down: clockwise as
        // seen in the image, and grasp angles count counter-clockwise.
        assert!(
            angle_gap(m.angle(), -theta) < 1e-4,
            "{theta}: {}",
            m.angle()
        );
        assert!((m.length() - 20.0).abs() < 1e-3 && (m.width() - 8.0).abs() < 1e-3);
    }
}

#[test]
fn a_flip_mirrors_the_grasp_angle() {
    let r = GraspRect::from_center(60.0, 50.0, 0.5, 20.0, 8.0);
    let t = place_view(&draw(0.0, 1.0, true), 1.0, (120, 100), &[r], S);
    let m = t.rect(&r);
    assert!(angle_gap(m.angle(), -0.5) < 1e-4, "{}", m.angle());
    assert!((m.length() - 20.0).abs() < 1e-3);
}

#[test]
fn scale_multiplies_opening_and_jaw() {
    let r = GraspRect::from_center(60.0, 50.0, 0.2, 20.0, 8.0);
    for s in [0.8f32, 1.5] {
        let t = place_view(&draw(0.7, s, false), 1.0, (120, 100), &[r], S);
        let m = t.rect(&r);
        assert!((m.length() - 20.0 * s).abs() < 1e-3 && (m.width() - 8.0 * s).abs() < 1e-3);
        assert!(angle_gap(m.angle(), 0.2 - 0.7) < 1e-4);
    }
}

#[test]
fn placement_keeps_every_corner_inside_and_moves_the_crop() {
    let rects = [
        GraspRect::from_center(50.0, 40.0, 0.3, 20.0, 8.0),
        GraspRect::from_center(62.0, 48.0, -1.0, 16.0, 6.0),
    ];
    let mut rng = Rng::new(9);
    let mut centres = Vec::new();
    for _ in 0..50 {
        let aug = FullAug::draw(&mut rng, S);
        let t = place_view(&aug, 1.0, (120, 100), &rects, S);
        for r in &rects {
            for [x, y] in t.rect(r).corners {
                let inside = -1e-3..=S as f32 - 1.0 + 1e-3;
                assert!(
                    inside.contains(&x) && inside.contains(&y),
                    "{aug:?}: ({x}, {y})"
                );
            }
        }
        centres.push(t.rect(&rects[0]).center());
    }
    // Not always the middle: the grasps land all over the crop.
    let xs: Vec<f32> = centres.iter().map(|c| c[0]).collect();
    let spread =
        xs.iter().cloned().fold(f32::MIN, f32::max) - xs.iter().cloned().fold(f32::MAX, f32::min);
    assert!(spread > S as f32 / 4.0, "centres {xs:?}");
}

#[test]
fn grasps_too_large_for_the_crop_fall_back_to_centres_then_the_middle() {
    // Corners cannot all fit a 64 crop at scale 1 (opening 100), centres can.
    let rects = [
        GraspRect::from_center(30.0, 50.0, 0.0, 100.0, 6.0),
        GraspRect::from_center(60.0, 50.0, 0.0, 100.0, 6.0),
    ];
    let t = place_view(&draw(0.0, 1.0, false), 1.0, (200, 100), &rects, S);
    for r in &rects {
        let [x, y] = t.rect(r).center();
        assert!((0.0..=63.0).contains(&x) && (0.0..=63.0).contains(&y));
    }
    // Centres 200 px apart cannot fit either: their extent is centred.
    let far = [
        GraspRect::from_center(0.0, 50.0, 0.0, 10.0, 6.0),
        GraspRect::from_center(200.0, 50.0, 0.0, 10.0, 6.0),
    ];
    let t = place_view(&draw(0.0, 1.0, false), 1.0, (200, 100), &far, S);
    let (a, b) = (t.rect(&far[0]).center()[0], t.rect(&far[1]).center()[0]);
    assert!(((a + b) / 2.0 - 31.5).abs() < 1e-3, "{a} {b}");
}

#[test]
fn unlabelled_frames_are_cropped_inside_the_frame() {
    let mut rng = Rng::new(2);
    for _ in 0..30 {
        let aug = FullAug::draw(&mut rng, S);
        let t = place_view(&aug, 1.0, (200, 150), &[], S);
        let half = S as f32 / 2.0 / aug.scale;
        let [cx, cy] = t.src_center;
        assert!(
            cx >= half - 0.5 - 1e-3 && cx <= 200.0 - half - 0.5 + 1e-3,
            "{cx}"
        );
        assert!(
            cy >= half - 0.5 - 1e-3 && cy <= 150.0 - half - 0.5 + 1e-3,
            "{cy}"
        );
    }
}

#[test]
fn jitter_keeps_holes_punches_new_ones_and_moves_depth() {
    let mut d = Map2::filled(S, S, 0.8);
    d.set(3, 3, 0.0);
    let rgb = RgbImage::new(S, S, vec![100; S * S * 3]).unwrap();
    let mut f = Frame::new(Some(rgb), Some(d)).unwrap();
    let aug = FullAug {
        depth_offset: 0.02,
        noise_seed: 4,
        brightness: 1.2,
        ..FullAug::IDENTITY
    };
    jitter(&mut f, &aug);
    let d = f.depth.as_ref().unwrap();
    assert_eq!(d.get(3, 3), 0.0, "a hole stays a hole");
    let valid: Vec<f32> = d.data.iter().copied().filter(|&v| v > 0.0).collect();
    assert!(valid.iter().all(|&v| (v - 0.82).abs() < 1e-5));
    // Uniform colour: contrast changes nothing, brightness scales.
    assert!(f.rgb.as_ref().unwrap().data.iter().all(|&v| v == 120));
    // The identity leaves a view as it is.
    let before = f.clone();
    jitter(
        &mut f,
        &FullAug {
            noise_seed: 0,
            ..FullAug::IDENTITY
        },
    );
    // (seed 0 may still punch holes: compare only where it did not)
    let (a, b) = (f.depth.as_ref().unwrap(), before.depth.as_ref().unwrap());
    assert!(a.data.iter().zip(&b.data).all(|(x, y)| *x == 0.0 || x == y));
    assert_eq!(f.rgb, before.rgb);
}

/// A `w` x `h` frame whose every pixel differs (depth and colour), so a view
/// shifted by any fraction of a pixel shows.
fn ramp(w: usize, h: usize) -> Frame {
    let mut d = Map2::filled(h, w, 0.0);
    let mut rgb = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            d.set(y, x, 0.5 + 0.001 * (x + 7 * y) as f32);
            rgb[(y * w + x) * 3..][..3].copy_from_slice(&[x as u8, y as u8, (x ^ y) as u8]);
        }
    }
    Frame::new(Some(RgbImage::new(w, h, rgb).unwrap()), Some(d)).unwrap()
}

#[test]
fn the_deployment_view_is_the_centre_crop_pixel_for_pixel() {
    let deploy = FullAug {
        frame_centred: true,
        ..FullAug::IDENTITY
    };
    // Even and odd margins: the crop starts at (n - S) / 2, integer division,
    // as the serving centre crop does; the grasps do not move it.
    for (w, h) in [(120, 100), (121, 101), (S, S)] {
        let frame = ramp(w, h);
        let far = GraspRect::new([[1.0, 1.0], [9.0, 1.0], [9.0, 5.0], [1.0, 5.0]]);
        let t = place_view(&deploy, 1.0, (w, h), &[far], S);
        let (left, top) = ((w - S) / 2, (h - S) / 2);
        let view = warp(&frame, &t, S).unwrap();
        let (vd, fd) = (view.depth.as_ref().unwrap(), frame.depth.as_ref().unwrap());
        let (vc, fc) = (view.rgb.as_ref().unwrap(), frame.rgb.as_ref().unwrap());
        for y in 0..S {
            for x in 0..S {
                assert_eq!(
                    vd.get(y, x),
                    fd.get(y + top, x + left),
                    "{w}x{h} ({x}, {y})"
                );
                assert_eq!(vc.pixel(y, x), fc.pixel(y + top, x + left));
            }
        }
        // Rectangles shift with the crop, even out of it (the targets clip them).
        let r = t.rect(&far).corners[0];
        assert_eq!(r, [1.0 - left as f32, 1.0 - top as f32], "{w}x{h}");
    }
}

#[test]
fn a_deployment_draw_keeps_flip_and_jitter_but_not_rotation_or_scale() {
    let mut rng = Rng::new(11);
    let draws: Vec<FullAug> = (0..200)
        .map(|_| FullAug::draw_deploy(&mut rng, S))
        .collect();
    assert!(draws
        .iter()
        .all(|a| a.frame_centred && a.angle == 0.0 && a.scale == 1.0));
    let flips = draws.iter().filter(|a| a.flip).count();
    assert!((60..140).contains(&flips), "{flips} of 200 flipped");
    assert!(draws
        .iter()
        .any(|a| a.depth_sigma > 0.0 && a.brightness != 1.0));
    // A flipped deployment view mirrors the centre crop about its middle column.
    let flipped = FullAug {
        flip: true,
        ..draws[0]
    };
    let t = place_view(&flipped, 1.0, (120, 100), &[], S);
    let (left, top) = (28.0, 18.0);
    let p = t.forward([left, top]);
    assert!(
        (p[0] - (S as f32 - 1.0)).abs() < 1e-4 && p[1].abs() < 1e-4,
        "{p:?}"
    );
}
