//! `graspd synth`: determinism, analytic depth, ground-truth rectangles on
//! their objects, Cornell file formats through the project's own decoders, and
//! the committed fixture regenerating byte for byte.

use std::path::{Path, PathBuf};
use std::process::Command;

use graspd::geometry::{CameraProfile, CameraRig};
use graspd::image_io::{read_depth_file, read_rgb_file};
use graspd::synth::record::{encode, SceneRecord};
use graspd::synth::{
    build, builtin_profile, generate, resize_profile, sample_scene, write_dataset, Object,
    ObjectKind, Scene, ScenePaths, SynthConfig,
};
use nalgebra::{Point3, Vector3};

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("graspd-synth-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A camera 0.6 m above (0.5, 0, 0) looking straight down; optical x along
/// robot -Y, optical y along robot -X.
fn top_down(width: u32, height: u32) -> CameraProfile {
    let toml = format!(
        r#"
id = "top-down"
frame_id = "cam"
robot_frame_id = "base_link"
width = {width}
height = {height}
depth_scale = 1.0
[intrinsics]
fx = 300.0
fy = 300.0
cx = {cx}
cy = {cy}
[extrinsics]
matrix = [[0.0, -1.0, 0.0, 0.5], [-1.0, 0.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.6], [0.0, 0.0, 0.0, 1.0]]
[gripper]
max_opening_m = 0.085
jaw_length_m = 0.02
"#,
        cx = f64::from(width) / 2.0 - 0.5,
        cy = f64::from(height) / 2.0 - 0.5,
    );
    CameraProfile::from_toml_str(&toml).unwrap()
}

fn cfg(profile: CameraProfile, seed: u64, noise: f64) -> SynthConfig {
    SynthConfig {
        noise,
        ..SynthConfig::new(profile, seed)
    }
}

fn one_object_scene(obj: Object) -> Scene {
    Scene {
        objects: vec![obj],
        table_albedo: [0.5, 0.45, 0.4],
        light_dir: Vector3::new(0.2, 0.1, 1.0).normalize(),
        ambient: 0.3,
    }
}

fn a_box(x: f64, y: f64, yaw: f64, size: [f64; 3]) -> Object {
    Object::new(
        ObjectKind::Box,
        true,
        0,
        [x, y],
        yaw,
        size,
        0.0,
        [0.8, 0.2, 0.2],
    )
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    let p = resize_profile(&builtin_profile(), 128, 96).unwrap();
    let rig = CameraRig::new(&p).unwrap();
    let files = |seed: u64, index: u64| {
        let c = cfg(p.clone(), seed, 1.0);
        encode(&generate(&c, index).unwrap(), &rig, 1.0).unwrap()
    };
    let a = files(5, 3);
    assert_eq!(a, files(5, 3));
    let b = files(6, 3);
    assert_ne!(a.rgb_png, b.rgb_png);
    assert_ne!(a.depth_tiff, b.depth_tiff);
    assert_ne!(a.json, b.json);
    assert_ne!(a.rgb_png, files(5, 4).rgb_png);
}

#[test]
fn a_scene_does_not_depend_on_its_batch_or_thread_count() {
    let p = resize_profile(&builtin_profile(), 96, 72).unwrap();
    let c = cfg(p, 9, 1.0);
    let (d1, d2) = (temp_dir("batch1"), temp_dir("batch2"));
    let s1 = write_dataset(&c, &d1, 0, 4, 1).unwrap();
    let s2 = write_dataset(&c, &d2, 2, 1, 3).unwrap();
    assert_eq!((s1.scenes, s2.scenes), (4, 1));
    let (a, b) = (ScenePaths::new(&d1, 9, 2), ScenePaths::new(&d2, 9, 2));
    for (x, y) in [
        (a.rgb, b.rgb),
        (a.depth, b.depth),
        (a.cpos, b.cpos),
        (a.json, b.json),
    ] {
        assert_eq!(
            std::fs::read(&x).unwrap(),
            std::fs::read(&y).unwrap(),
            "{}",
            x.display()
        );
    }
}

#[test]
fn noise_free_depth_is_the_analytic_plane_and_box_top() {
    // Top-down: table at 0.6 m everywhere, box top at 0.6 - height.
    let p = top_down(160, 120);
    let rig = CameraRig::new(&p).unwrap();
    let c = cfg(p, 1, 0.0);
    let s = build(
        &c,
        &rig,
        0,
        one_object_scene(a_box(0.5, 0.0, 0.4, [0.08, 0.05, 0.04])),
    );
    let r = &s.rendered;
    let at = |col: usize, row: usize| r.depth[row * r.width + col];
    // The optical axis (pixel centre (79.5, 59.5)) meets the box; pixel (80, 60) is 0.5 px off.
    assert!((at(80, 60) - 0.56).abs() < 1e-6, "{}", at(80, 60));
    for (col, row) in [(0, 0), (159, 0), (5, 110), (150, 100)] {
        assert!(
            (at(col, row) - 0.6).abs() < 1e-6,
            "({col},{row}) {}",
            at(col, row)
        );
    }
    assert_eq!(r.depth, r.clean_depth);
    assert!(r.depth.iter().all(|&z| z > 0.0), "noise 0 leaves no holes");

    // Oblique Cornell camera: T_robot_camera puts the centre at (0.5, -0.8485, 0.8485)
    // looking down 45 deg, so a horizontal plane z = h is seen at camera depth
    // (0.848528 - h) / (0.707107 * (1 + (v - cy) / fy)) at every column.
    let p = builtin_profile();
    let rig = CameraRig::new(&p).unwrap();
    let c = cfg(p.clone(), 1, 0.0);
    let s = build(
        &c,
        &rig,
        0,
        one_object_scene(a_box(0.5, 0.0, 0.0, [0.1, 0.06, 0.05])),
    );
    let r = &s.rendered;
    let plane = |v: f64, h: f64| {
        (0.848528137424 - h)
            / (std::f64::consts::FRAC_1_SQRT_2 * (1.0 + (v - p.intrinsics.cy) / p.intrinsics.fy))
    };
    for (col, row) in [(10usize, 470usize), (600, 300), (320, 20), (100, 240)] {
        let got = f64::from(r.depth[row * 640 + col]);
        assert!(
            (got - plane(row as f64, 0.0)).abs() < 2e-6,
            "table ({col},{row}) {got}"
        );
    }
    let top = rig.robot_to_pixel(&Point3::new(0.5, 0.0, 0.05)).unwrap();
    let (col, row) = (top.x.round() as usize, top.y.round() as usize);
    let got = f64::from(r.depth[row * 640 + col]);
    assert!(
        (got - plane(row as f64, 0.05)).abs() < 2e-6,
        "box top {got}"
    );
}

#[test]
fn sensor_noise_is_small_gaussian_with_holes() {
    let p = builtin_profile();
    let s = generate(&cfg(p, 21, 1.0), 0).unwrap();
    let r = &s.rendered;
    let holes = r.depth.iter().filter(|&&z| z == 0.0).count() as f64 / r.depth.len() as f64;
    assert!(holes > 1e-4 && holes < 0.05, "hole fraction {holes}");
    let diffs: Vec<f64> = r
        .depth
        .iter()
        .zip(&r.clean_depth)
        .filter(|(z, _)| **z > 0.0)
        .map(|(z, c)| f64::from(z - c) / graspd::synth::render::depth_sigma(f64::from(*c)))
        .collect();
    let n = diffs.len() as f64;
    let mean = diffs.iter().sum::<f64>() / n;
    let var = diffs.iter().map(|d| (d - mean) * (d - mean)).sum::<f64>() / n;
    assert!(
        mean.abs() < 0.02 && (var - 1.0).abs() < 0.05,
        "normalised noise mean {mean} var {var}"
    );
}

#[test]
fn objects_never_interpenetrate() {
    let p = builtin_profile();
    let rig = CameraRig::new(&p).unwrap();
    let mut c = cfg(p, 4, 1.0);
    (c.min_objects, c.max_objects) = (6, 6);
    let mut placed = 0;
    for i in 0..40 {
        let s = sample_scene(&c, &rig, i).unwrap();
        placed += s.objects.len();
        let fps: Vec<_> = s.objects.iter().map(|o| o.footprints()).collect();
        for a in 0..fps.len() {
            for b in a + 1..fps.len() {
                let clash = fps[a]
                    .iter()
                    .any(|x| fps[b].iter().any(|y| x.overlaps(y, 0.0)));
                assert!(!clash, "scene {i}: objects {a} and {b} overlap");
            }
        }
    }
    assert!(
        placed >= 40 * 4,
        "rejection sampling placed only {placed} of 240 objects"
    );
}

/// Reads `cpos.txt` the way Cornell loaders do: 4 `x y` lines per rectangle.
fn parse_cpos(text: &str) -> Vec<[[f64; 2]; 4]> {
    let pts: Vec<[f64; 2]> = text
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|t| t.parse().unwrap()).collect();
            assert_eq!(v.len(), 2, "line {l:?}");
            assert!(v.iter().all(|x| x.is_finite()));
            [v[0], v[1]]
        })
        .collect();
    assert_eq!(pts.len() % 4, 0, "cpos.txt has {} lines", pts.len());
    pts.chunks(4).map(|c| [c[0], c[1], c[2], c[3]]).collect()
}

#[test]
fn files_round_trip_through_the_project_decoders() {
    let p = resize_profile(&builtin_profile(), 320, 240).unwrap();
    let c = cfg(p, 13, 1.0);
    let dir = temp_dir("roundtrip");
    write_dataset(&c, &dir, 0, 3, 2).unwrap();
    for i in 0..3 {
        let s = generate(&c, i).unwrap();
        let paths = ScenePaths::new(&dir, 13, i);
        assert!(paths.rgb.ends_with(format!("01/pcds13_{i:05}r.png")));
        let rgb = read_rgb_file(&paths.rgb).unwrap();
        assert_eq!((rgb.width, rgb.height), (320, 240));
        assert_eq!(rgb.data, s.rendered.rgb);
        let depth = read_depth_file(&paths.depth, 1.0).unwrap();
        assert_eq!((depth.width, depth.height), (320, 240));
        assert!(depth
            .data
            .iter()
            .zip(&s.rendered.depth)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
        let rects = parse_cpos(&std::fs::read_to_string(&paths.cpos).unwrap());
        let rec: SceneRecord =
            serde_json::from_str(&std::fs::read_to_string(&paths.json).unwrap()).unwrap();
        assert_eq!(rects.len(), rec.grasps.len());
        assert_eq!((rec.seed, rec.index, rec.camera.width), (13, i, 320));
        for (r, g) in rects.iter().zip(&rec.grasps) {
            for (a, b) in r.iter().zip(&g.rect_px) {
                assert!((a[0] - b[0]).abs() <= 5e-4 && (a[1] - b[1]).abs() <= 5e-4);
            }
        }
    }
}

#[test]
fn rectangles_follow_the_cornell_convention_and_the_gripper() {
    // Top-down camera, fx = 300: a rectangle's length is the opening and its
    // width the jaw, both at fx / depth pixels per metre, at right angles.
    let p = top_down(320, 240);
    let rig = CameraRig::new(&p).unwrap();
    let c = cfg(p, 1, 0.0);
    let s = build(
        &c,
        &rig,
        0,
        one_object_scene(a_box(0.5, 0.0, 0.3, [0.12, 0.04, 0.03])),
    );
    assert!(s.grasps.len() >= 5, "{} grasps", s.grasps.len());
    for g in &s.grasps {
        let k = &g.corners;
        let (e0, e1) = (
            [k[1][0] - k[0][0], k[1][1] - k[0][1]],
            [k[2][0] - k[1][0], k[2][1] - k[1][1]],
        );
        let ppm = 300.0 / g.camera_depth_m;
        assert!((e0[0].hypot(e0[1]) - g.grasp.opening_m * ppm).abs() < 0.05);
        assert!((e1[0].hypot(e1[1]) - g.grasp.jaw_m * ppm).abs() < 0.05);
        assert!((e0[0] * e1[0] + e0[1] * e1[1]).abs() < 1e-9);
        assert!(g.grasp.opening_m <= 0.085 && g.grasp.opening_m > 0.04);
        assert!((g.camera_depth_m - 0.57).abs() < 1e-12);
    }
    // Across the 4 cm side at several places along the box, plus across the
    // 12 cm side: too wide for the 85 mm gripper, so none.
    let across_narrow = s
        .grasps
        .iter()
        .filter(|g| (g.grasp.opening_m - 0.064).abs() < 1e-9)
        .count();
    assert_eq!(across_narrow, s.grasps.len());
}

#[test]
fn rectangle_centres_lie_on_their_objects_top() {
    let p = resize_profile(&builtin_profile(), 320, 240).unwrap();
    let rig = CameraRig::new(&p).unwrap();
    let c = cfg(p, 17, 0.0);
    let dir = temp_dir("ontop");
    let sum = write_dataset(&c, &dir, 0, 6, 2).unwrap();
    assert!(sum.grasps >= 12, "{sum:?}");
    for i in 0..6 {
        let paths = ScenePaths::new(&dir, 17, i);
        let depth = read_depth_file(&paths.depth, 1.0).unwrap();
        let rec: SceneRecord =
            serde_json::from_str(&std::fs::read_to_string(&paths.json).unwrap()).unwrap();
        for r in parse_cpos(&std::fs::read_to_string(&paths.cpos).unwrap())
            .iter()
            .zip(&rec.grasps)
        {
            let (rect, g) = r;
            let u = rect.iter().map(|p| p[0]).sum::<f64>() / 4.0;
            let v = rect.iter().map(|p| p[1]).sum::<f64>() / 4.0;
            let (col, row) = (u.round(), v.round());
            let z = f64::from(depth.get(row as usize, col as usize));
            let p3 = rig.pixel_to_robot(col, row, z).unwrap();
            let obj = &rec.objects[g.object];
            assert!(
                (p3.z - obj.top_m).abs() < 0.004,
                "scene {i}: z {} vs top {}",
                p3.z,
                obj.top_m
            );
            let d = ((p3.x - g.center_m[0]).powi(2) + (p3.y - g.center_m[1]).powi(2)).sqrt();
            assert!(
                d < 0.006,
                "scene {i}: centre pixel sees a point {d} m from the grasp"
            );
        }
    }
}

#[test]
fn occluded_and_blocked_grasps_are_dropped() {
    // Cornell camera looks along +Y: a tall box at y = -0.12 hides a flat one at y = 0.
    let p = builtin_profile();
    let rig = CameraRig::new(&p).unwrap();
    let c = cfg(p, 1, 0.0);
    let mut scene = one_object_scene(a_box(0.5, -0.12, 0.0, [0.12, 0.06, 0.25]));
    scene.objects.push(a_box(0.5, 0.0, 0.0, [0.1, 0.04, 0.02]));
    let s = build(&c, &rig, 0, scene);
    assert!(s.grasps.iter().all(|g| g.grasp.object == 0));
    assert!(s.dropped.occluded >= 3, "{:?}", s.dropped);

    // Two bars 4 mm apart, side by side: the jaws of grasps across them hit the neighbour.
    let mut scene = one_object_scene(a_box(0.5, 0.0, 0.0, [0.15, 0.03, 0.03]));
    scene
        .objects
        .push(a_box(0.5, 0.034, 0.0, [0.15, 0.03, 0.03]));
    let s = build(&c, &rig, 0, scene);
    assert!(s.dropped.collision >= 8, "{:?}", s.dropped);
    assert!(s.grasps.is_empty(), "{} grasps kept", s.grasps.len());
}

fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/synth")
}

/// The arguments the committed fixture was generated with.
const FIXTURE_ARGS: &[&str] = &[
    "--count",
    "2",
    "--seed",
    "11",
    "--size",
    "128x96",
    "--objects",
    "1..3",
];

fn run_synth(out: &Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_graspd"))
        .arg("synth")
        .arg("--out")
        .arg(out)
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn committed_fixture_regenerates_byte_identically() {
    let out = temp_dir("fixture");
    let o = run_synth(&out, FIXTURE_ARGS);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("wrote 2 scenes"), "{text}");
    let mut names: Vec<_> = std::fs::read_dir(fixture_dir().join("01"))
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    names.sort();
    assert_eq!(names.len(), 8, "{names:?}");
    for n in names {
        let want = std::fs::read(fixture_dir().join("01").join(&n)).unwrap();
        let got = std::fs::read(out.join("01").join(&n)).unwrap();
        assert!(
            want == got,
            "{n:?} differs from the committed fixture; if the generator changed on purpose, \
             regenerate with `graspd synth --out tests/fixtures/synth {}`",
            FIXTURE_ARGS.join(" ")
        );
    }
}

#[test]
fn cli_rejects_bad_arguments_with_exit_code_2() {
    let out = temp_dir("badargs");
    for args in [
        &["--objects", "0..3"][..],
        &["--size", "0x10"],
        &["--noise=-1"],
        &["--size", "abc"],
        &["--jaw-m", "0"],
    ] {
        let o = run_synth(&out, args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.starts_with("error: invalid input"), "{args:?}: {err}");
    }
}

/// Angle difference modulo pi (a grasp and its flip are the same grasp).
fn angle_gap(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::PI);
    d.min(std::f64::consts::PI - d)
}

#[test]
fn synth_output_loads_through_the_cornell_dataset_reader() {
    use graspd::data::{Dataset, DatasetSpec};
    let fixture: DatasetSpec = format!("cornell:{}", fixture_dir().display())
        .parse()
        .unwrap();
    assert_eq!(Dataset::open(&fixture).unwrap().len(), 2);

    let p = resize_profile(&builtin_profile(), 320, 240).unwrap();
    let dir = temp_dir("dataset");
    write_dataset(&cfg(p, 23, 1.0), &dir, 0, 3, 2).unwrap();
    let ds = Dataset::open(&format!("cornell:{}", dir.display()).parse().unwrap()).unwrap();
    assert_eq!(ds.len(), 3);
    for i in 0..3 {
        assert_eq!(ds.samples[i].id, format!("pcds23_{i:05}"));
        let sample = ds.load(i).unwrap();
        let (rgb, depth) = (
            sample.frame.rgb.as_ref().unwrap(),
            sample.frame.depth.as_ref().unwrap(),
        );
        assert_eq!(
            (rgb.width, rgb.height, depth.width, depth.height),
            (320, 240, 320, 240)
        );
        let json = std::fs::read_to_string(ScenePaths::new(&dir, 23, i as u64).json).unwrap();
        let rec: SceneRecord = serde_json::from_str(&json).unwrap();
        assert!(!sample.rects.is_empty());
        assert_eq!(sample.rects.len(), rec.grasps.len());
        // The reader rounds corners to whole pixels, as the reference loaders do.
        for (r, g) in sample.rects.iter().zip(&rec.grasps) {
            let c = r.center();
            assert!((f64::from(c[0]) - g.center_px[0]).abs() <= 0.5 + 1e-6);
            assert!((f64::from(c[1]) - g.center_px[1]).abs() <= 0.5 + 1e-6);
            assert!((f64::from(r.length()) - g.length_px).abs() <= 1.5);
            assert!((f64::from(r.width()) - g.width_px).abs() <= 1.5);
            let tol = (1.5 / g.length_px).atan() + 1e-6;
            assert!(
                angle_gap(f64::from(r.angle()), g.angle_rad) <= tol,
                "{} vs {}",
                r.angle(),
                g.angle_rad
            );
        }
    }
}

#[test]
fn cli_jaw_option_sets_the_rectangle_jaw() {
    let out = temp_dir("jaw");
    let o = run_synth(
        &out,
        &[
            "--count", "1", "--seed", "3", "--size", "320x240", "--jaw-m", "0.045",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let json = std::fs::read_to_string(ScenePaths::new(&out, 3, 0).json).unwrap();
    let rec: SceneRecord = serde_json::from_str(&json).unwrap();
    assert!(!rec.grasps.is_empty());
    assert_eq!(rec.gripper.jaw_length_m, 0.045);
    assert!(rec
        .grasps
        .iter()
        .all(|g| g.jaw_m == 0.045 && g.width_px > 8.0));
}
