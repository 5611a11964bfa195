use super::*;
use crate::map::Map2;
use crate::postprocess::PixelGrasp;

const BLACK: Rgb<u8> = Rgb([0, 0, 0]);

fn grasp(cx: f32, cy: f32, angle: f32, quality: f32, filtered: bool) -> DrawnGrasp {
    let g = PixelGrasp {
        center_x: cx,
        center_y: cy,
        angle_rad: angle,
        opening_px: 40.0,
        jaw_px: 20.0,
        quality,
    };
    DrawnGrasp {
        corners: g.corners(),
        quality,
        filtered,
    }
}

#[test]
fn quality_runs_red_yellow_green() {
    assert_eq!(quality_colour(0.0), Rgb([255, 0, 0]));
    assert_eq!(quality_colour(0.5), Rgb([255, 255, 0]));
    assert_eq!(quality_colour(1.0), Rgb([0, 255, 0]));
    assert_eq!(quality_colour(f32::NAN), Rgb([255, 0, 0]));
    assert_eq!(quality_colour(7.0), Rgb([0, 255, 0]));
}

#[test]
fn axis_aligned_grasp_edges_corners_and_rank() {
    let bg = RgbImage::new(80, 60);
    // Centre (40, 30), angle 0: corners (20,20) (60,20) (60,40) (20,40); the
    // closing axis is horizontal, so the opening edges are the rows y = 20, 40.
    let out = draw_grasps(&bg, &[grasp(40.0, 30.0, 0.0, 1.0, false)]);
    let green = Rgb([0, 255, 0]);
    assert_eq!(*out.get_pixel(30, 20), OPENING);
    assert_eq!(*out.get_pixel(50, 40), OPENING);
    assert_eq!(*out.get_pixel(60, 30), green, "jaw edge");
    assert_eq!(*out.get_pixel(20, 25), green, "jaw edge");
    for (x, y) in [(20, 20), (60, 20), (60, 40), (20, 40)] {
        assert_eq!(*out.get_pixel(x, y), green, "corner ({x}, {y})");
    }
    // "1" at scale 2 centred on (40, 30): its top stroke covers x 39..=40, y 25..=26.
    assert_eq!(*out.get_pixel(39, 25), LABEL);
    assert_eq!(*out.get_pixel(37, 25), BLACK, "left of the 1's top");
    assert_eq!(*out.get_pixel(30, 30), BLACK, "inside the rectangle");
    assert_eq!(*out.get_pixel(10, 10), BLACK, "outside");
    assert_eq!(*bg.get_pixel(30, 20), BLACK, "the input is not touched");
}

#[test]
fn vertical_grasp_and_quality_coded_jaws() {
    let bg = RgbImage::from_pixel(80, 80, Rgb([10, 10, 10]));
    // Angle pi/2: the closing axis is vertical, opening edges are the columns
    // x = 30 and 50 from y = 20 to 60, jaw edges the rows y = 20 and 60.
    let out = draw_grasps(
        &bg,
        &[grasp(40.0, 40.0, std::f32::consts::FRAC_PI_2, 0.0, false)],
    );
    assert_eq!(*out.get_pixel(30, 50), OPENING);
    assert_eq!(*out.get_pixel(50, 25), OPENING);
    assert_eq!(*out.get_pixel(40, 20), Rgb([255, 0, 0]), "quality 0 jaw");
    assert_eq!(*out.get_pixel(35, 60), Rgb([255, 0, 0]));
    assert_eq!(*out.get_pixel(45, 30), Rgb([10, 10, 10]));
}

#[test]
fn filtered_grasps_are_grey_dashed_and_under_accepted_ones() {
    let bg = RgbImage::new(100, 60);
    let out = draw_grasps(
        &bg,
        &[
            grasp(40.0, 30.0, 0.0, 0.9, false),
            grasp(40.0, 30.0, 0.0, 0.2, true),
        ],
    );
    // Same rectangle twice: the accepted one wins everywhere.
    assert_eq!(*out.get_pixel(30, 20), OPENING);
    let out = draw_grasps(&bg, &[grasp(40.0, 30.0, 0.0, 0.2, true)]);
    // From corner (20, 20) along y = 20: 4 drawn, 4 skipped, 4 drawn...
    for x in 20..24 {
        assert_eq!(*out.get_pixel(x, 20), FILTERED, "dash at {x}");
    }
    for x in 24..28 {
        assert_eq!(*out.get_pixel(x, 20), BLACK, "gap at {x}");
    }
    assert_eq!(*out.get_pixel(28, 20), FILTERED);
    assert_eq!(
        *out.get_pixel(39, 25),
        BLACK,
        "filtered grasps carry no rank"
    );
}

#[test]
fn ranks_count_from_one_in_order_and_off_image_parts_are_skipped() {
    let bg = RgbImage::new(120, 60);
    let gs: Vec<DrawnGrasp> = (0..12)
        .map(|i| grasp(-500.0 + i as f32, 30.0, 0.0, 0.5, false))
        .chain([grasp(60.0, 30.0, 0.0, 0.5, false)])
        .collect();
    let out = draw_grasps(&bg, &gs);
    // Rank 13 centred on (60, 30): "13" is 14 px wide, starting at x = 53;
    // the 1's top stroke is at x 55..=56, the 3's top row spans x 61..=66.
    assert_eq!(*out.get_pixel(55, 25), LABEL);
    assert_eq!(*out.get_pixel(61, 25), LABEL);
    assert_eq!(*out.get_pixel(66, 25), LABEL);
    assert_eq!(*out.get_pixel(58, 25), BLACK, "between the digits");
    // A rectangle partly outside the image still draws its visible part.
    let out = draw_grasps(&bg, &[grasp(110.0, 30.0, 0.0, 0.5, false)]);
    assert_eq!(*out.get_pixel(100, 20), OPENING);
    assert_eq!(*out.get_pixel(119, 20), OPENING);
}

#[test]
fn depth_background_is_near_bright_holes_black_and_png_round_trips() {
    let frame = Frame::new(None, Some(Map2::new(2, 2, vec![1.0, 2.0, 0.0, f32::NAN]))).unwrap();
    let bg = frame_background(&frame).unwrap();
    assert_eq!(bg.dimensions(), (2, 2));
    assert_eq!(*bg.get_pixel(0, 0), Rgb([255, 255, 255]));
    assert_eq!(*bg.get_pixel(1, 0), Rgb([0, 0, 0]));
    assert_eq!(*bg.get_pixel(0, 1), Rgb([0, 0, 0]), "zero is a hole");
    assert_eq!(*bg.get_pixel(1, 1), Rgb([0, 0, 0]), "NaN is a hole");
    let png = encode_png(&bg).unwrap();
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"));
    let back = image::load_from_memory(&png).unwrap().into_rgb8();
    assert_eq!(back, bg);
}
