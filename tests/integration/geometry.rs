//! Camera profiles and robot-frame grasp poses: round trips, a synthetic
//! tilted-camera scene with known grasps, filtering, validation, persistence.

use std::f64::consts::{FRAC_PI_2, PI};
use std::path::PathBuf;

use graspd::geometry::{
    window_median, CameraProfile, CameraRig, Distortion, Extrinsics, FilterReason, Gripper,
    Intrinsics, PinholeCamera, Workspace,
};
use graspd::map::Map2;
use graspd::postprocess::PixelGrasp;
use graspd::Error;
use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

fn cameras_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/cameras")
}

fn mild_distortion() -> Distortion {
    Distortion {
        k1: 0.11,
        k2: -0.24,
        p1: 6e-4,
        p2: -9e-4,
        k3: 0.1,
    }
}

fn strong_distortion() -> Distortion {
    Distortion {
        k1: -0.3,
        k2: 0.1,
        p1: 1.5e-3,
        p2: -1e-3,
        k3: -0.02,
    }
}

/// Looking straight down: optical x = robot +X, optical y = robot -Y.
fn look_down() -> Rotation3<f64> {
    Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
        1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
    ))
}

/// Synthetic hand-eye: 20 deg tilt about the optical x axis, 30 deg about robot Z,
/// principal ray meeting the table at (0.6, 0, 0).
fn tilted_profile(distortion: Option<Distortion>) -> CameraProfile {
    let rot = Rotation3::from_axis_angle(&Vector3::z_axis(), 30f64.to_radians())
        * look_down()
        * Rotation3::from_axis_angle(&Vector3::x_axis(), 20f64.to_radians());
    let iso = Isometry3::from_parts(
        Translation3::new(0.706, -0.183, 0.58),
        UnitQuaternion::from(rot),
    );
    CameraProfile {
        id: "synthetic-tilted".into(),
        frame_id: "cam_optical".into(),
        robot_frame_id: "base_link".into(),
        width: 640,
        height: 480,
        depth_scale: 0.001,
        depth_window_px: 5,
        description: None,
        intrinsics: Intrinsics {
            fx: 612.0,
            fy: 614.5,
            cx: 322.5,
            cy: 236.0,
        },
        distortion,
        extrinsics: Extrinsics::from_isometry(&iso),
        gripper: Gripper {
            max_opening_m: 0.085,
            jaw_length_m: 0.02,
            min_opening_m: 0.005,
        },
        workspace: Some(Workspace {
            min: [0.0, -0.6, -0.05],
            max: [1.0, 0.6, 0.5],
        }),
        roi: None,
    }
}

#[test]
fn example_profiles_load_and_validate() {
    let profiles = CameraProfile::load_dir(cameras_dir()).unwrap();
    let ids: Vec<&str> = profiles.iter().map(|p| p.id.as_str()).collect();
    assert_eq!(ids, ["cornell", "realsense-d435"]);
    for p in &profiles {
        p.validate().unwrap();
        let rig = CameraRig::new(p).unwrap();
        // The optical axis points down towards the table (robot Z up).
        let axis = rig.t_robot_camera.rotation * Vector3::z();
        assert!(axis.z < -0.7, "{}: optical axis {axis:?}", p.id);
    }
    let rs = &profiles[1];
    assert_eq!((rs.width, rs.height, rs.depth_scale), (640, 480, 0.001));
    let rig = CameraRig::new(rs).unwrap();
    // 0.6 m up, nearly vertical: the principal ray at 0.6 m depth lands near the table.
    let p = rig
        .pixel_to_robot(rs.intrinsics.cx, rs.intrinsics.cy, 0.6)
        .unwrap();
    assert!(p.z.abs() < 0.01 && (p.x - 0.5).abs() < 0.05, "{p:?}");
    assert_eq!(profiles[0].depth_scale, 1.0);
    assert!(profiles[0].extrinsics.matrix.is_some());
}

#[test]
fn project_deproject_round_trips() {
    let k = Intrinsics {
        fx: 615.0,
        fy: 617.0,
        cx: 318.4,
        cy: 243.1,
    };
    for distortion in [None, Some(mild_distortion()), Some(strong_distortion())] {
        let cam = PinholeCamera::new(640, 480, k, distortion);
        let (mut px_err, mut m_err) = (0.0f64, 0.0f64);
        for row in (0..=480).step_by(24) {
            for col in (0..=640).step_by(32) {
                let (u, v) = (col as f64, row as f64);
                let depth = 0.3 + 0.001 * (col + row) as f64;
                let p = cam
                    .deproject(u, v, depth)
                    .expect("deprojects inside the image");
                assert!((p.z - depth).abs() < 1e-15);
                let q = cam.project(&p).unwrap();
                px_err = px_err.max((q.x - u).hypot(q.y - v));
                let back = cam.deproject(q.x, q.y, p.z).unwrap();
                m_err = m_err.max((back - p).norm());
            }
        }
        println!(
            "distortion {distortion:?}: max pixel error {px_err:.3e}, max metre error {m_err:.3e}"
        );
        assert!(px_err < 1e-6, "pixel round trip {px_err}");
        assert!(m_err < 1e-9, "metric round trip {m_err}");
    }
}

/// A box on the table (z = 0): centre (x, y) on the table, yaw, footprint
/// length x width, height.
struct BoxObject {
    center: [f64; 2],
    yaw: f64,
    size: [f64; 3],
}

impl BoxObject {
    /// Ray (robot frame) entry distance, slab method in the box frame.
    fn hit(&self, origin: &Point3<f64>, dir: &Vector3<f64>) -> Option<f64> {
        let to_box = Isometry3::new(
            Vector3::new(self.center[0], self.center[1], 0.0),
            Vector3::z() * self.yaw,
        )
        .inverse();
        let (o, d) = (to_box * origin, to_box * dir);
        let lo = [-self.size[0] / 2.0, -self.size[1] / 2.0, 0.0];
        let hi = [self.size[0] / 2.0, self.size[1] / 2.0, self.size[2]];
        let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
        for i in 0..3 {
            let (a, b) = ((lo[i] - o[i]) / d[i], (hi[i] - o[i]) / d[i]);
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
        (t0 <= t1).then_some(t0)
    }

    /// Top-down grasp across the box's width at the centre of its top face.
    fn grasp(&self) -> (Point3<f64>, f64, f64) {
        let c = Point3::new(self.center[0], self.center[1], self.size[2]);
        (c, self.yaw + FRAC_PI_2, self.size[1])
    }
}

/// Camera-z depth of the table plane plus boxes, by ray casting every pixel.
fn render(rig: &CameraRig, objects: &[BoxObject]) -> Map2 {
    let (w, h) = (rig.camera.width as usize, rig.camera.height as usize);
    let origin = Point3::from(rig.t_robot_camera.translation.vector);
    let mut depth = Map2::filled(h, w, 0.0);
    for row in 0..h {
        for col in 0..w {
            let Some(ray_cam) = rig.camera.ray(col as f64, row as f64) else {
                continue;
            };
            let dir = rig.t_robot_camera.rotation * ray_cam;
            // ray_cam has z = 1, so the ray parameter is the camera depth.
            let mut t = if dir.z < 0.0 {
                -origin.z / dir.z
            } else {
                f64::INFINITY
            };
            for o in objects {
                if let Some(tb) = o.hit(&origin, &dir) {
                    t = t.min(tb);
                }
            }
            if t.is_finite() {
                depth.set(row, col, t as f32);
            }
        }
    }
    depth
}

/// The pixel grasp a perfect detector would output for a known 3-D grasp.
fn pixel_grasp(rig: &CameraRig, c: &Point3<f64>, yaw: f64, opening: f64) -> PixelGrasp {
    let axis = Vector3::new(yaw.cos(), yaw.sin(), 0.0) * (opening / 2.0);
    let pc = rig.robot_to_pixel(c).unwrap();
    let (pa, pb) = (
        rig.robot_to_pixel(&(c + axis)).unwrap(),
        rig.robot_to_pixel(&(c - axis)).unwrap(),
    );
    let d = pa - pb;
    let angle = graspd::geometry::normalize_yaw((-d.y).atan2(d.x));
    PixelGrasp {
        center_x: pc.x as f32,
        center_y: pc.y as f32,
        angle_rad: angle as f32,
        opening_px: d.norm() as f32,
        jaw_px: 10.0,
        quality: 0.9,
    }
}

fn yaw_diff(a: f64, b: f64) -> f64 {
    graspd::geometry::normalize_yaw(a - b).abs()
}

fn scene() -> Vec<BoxObject> {
    vec![
        BoxObject {
            center: [0.62, 0.05],
            yaw: 0.3,
            size: [0.07, 0.04, 0.05],
        },
        BoxObject {
            center: [0.52, -0.12],
            yaw: -1.1,
            size: [0.09, 0.055, 0.03],
        },
        BoxObject {
            center: [0.72, -0.05],
            yaw: 2.4,
            size: [0.06, 0.03, 0.08],
        },
        BoxObject {
            center: [0.75, 0.1],
            yaw: 1.45,
            size: [0.05, 0.02, 0.1],
        },
    ]
}

#[test]
fn synthetic_scene_recovers_known_grasps() {
    for distortion in [None, Some(mild_distortion())] {
        let profile = tilted_profile(distortion);
        let rig = CameraRig::new(&profile).unwrap();
        let objects = scene();
        let mut depth = render(&rig, &objects);
        // Holes on the table far from any grasp must not matter.
        for i in 0..40 {
            depth.set(10 + i, 20 + 3 * i, if i % 2 == 0 { 0.0 } else { f32::NAN });
        }
        let (mut pos_err, mut yaw_err, mut open_err, mut naive_yaw, mut naive_open) =
            (0f64, 0f64, 0f64, 0f64, 0f64);
        for o in &objects {
            let (c, yaw, opening) = o.grasp();
            let g = pixel_grasp(&rig, &c, yaw, opening);
            let r = rig.grasp_pose(&g, &depth).unwrap();
            assert!(r.is_accepted(), "{:?}", r.filtered_reason);
            let pose = r.pose.unwrap();
            assert_eq!(pose.frame_id, "base_link");
            let p = Point3::from(pose.position_m);
            pos_err = pos_err.max((p - c).norm());
            yaw_err = yaw_err.max(yaw_diff(pose.yaw_rad, yaw));
            open_err = open_err.max((pose.opening_m - opening).abs());
            // The orientation's closing axis (tool y) is the grasp axis, approach (tool z) is down.
            let [x, y, z, w] = pose.orientation_xyzw;
            let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
            assert!((q * Vector3::z() + Vector3::z()).norm() < 1e-9);
            let ty = q * Vector3::y();
            assert!(ty.z.abs() < 1e-9 && yaw_diff(ty.y.atan2(ty.x), yaw) < 2e-3);
            // For comparison: jaw ends at the centre's camera depth instead of the grasp plane.
            let (du, dv) = ((g.angle_rad as f64).cos(), -(g.angle_rad as f64).sin());
            let h = g.opening_px as f64 / 2.0;
            let (u, v) = (g.center_x as f64, g.center_y as f64);
            let a = rig
                .pixel_to_robot(u + h * du, v + h * dv, pose.depth_m)
                .unwrap();
            let b = rig
                .pixel_to_robot(u - h * du, v - h * dv, pose.depth_m)
                .unwrap();
            naive_yaw = naive_yaw.max(yaw_diff((a.y - b.y).atan2(a.x - b.x), yaw));
            naive_open = naive_open.max(((a - b).norm() - opening).abs());
        }
        println!(
            "distortion {:?}: max position error {:.4} mm, yaw error {:.2e} deg, opening error {:.4} mm \
             (jaws at centre camera depth instead: yaw {:.3} deg, opening {:.3} mm)",
            distortion.is_some(),
            pos_err * 1e3,
            yaw_err.to_degrees(),
            open_err * 1e3,
            naive_yaw.to_degrees(),
            naive_open * 1e3
        );
        assert!(pos_err < 0.5e-3, "position error {pos_err}");
        assert!(yaw_err < 0.1f64.to_radians(), "yaw error {yaw_err}");
        assert!(open_err < 0.5e-3, "opening error {open_err}");
    }
}

#[test]
fn windowed_depth_ignores_holes() {
    let mut m = Map2::filled(9, 9, 0.0);
    // 5x5 window around (4, 4): valid depths 0.5, 0.7, 0.9, 0.6 among holes; a valid
    // value just outside the window must be ignored.
    m.set(2, 2, 0.5);
    m.set(4, 4, f32::NAN);
    m.set(3, 5, 0.7);
    m.set(6, 6, 0.9);
    m.set(5, 3, 0.6);
    m.set(4, 1, f32::INFINITY);
    m.set(4, 7, 0.1);
    let d = window_median(&m, 4.2, 3.8, 5).unwrap();
    assert!((d - 0.65).abs() < 1e-6, "{d}");
    m.set(2, 3, 0.8);
    let d = window_median(&m, 4.0, 4.0, 5).unwrap();
    assert!((d - 0.7).abs() < 1e-6, "{d}");
    assert_eq!(
        window_median(&Map2::filled(9, 9, f32::NAN), 4.0, 4.0, 5),
        None
    );
    // Even window sizes are widened to stay centred: 4 behaves as 5.
    assert_eq!(
        window_median(&m, 4.0, 4.0, 4),
        window_median(&m, 4.0, 4.0, 5)
    );
}

#[test]
fn filtering_reasons() {
    let profile = tilted_profile(None);
    let rig = CameraRig::new(&profile).unwrap();
    let objects = vec![
        BoxObject {
            center: [0.6, 0.0],
            yaw: 0.2,
            size: [0.15, 0.12, 0.04],
        },
        BoxObject {
            center: [0.5, -0.15],
            yaw: 0.0,
            size: [0.05, 0.003, 0.06],
        },
    ];
    let mut depth = render(&rig, &objects);

    let (c, yaw, opening) = objects[0].grasp();
    let r = rig
        .grasp_pose(&pixel_grasp(&rig, &c, yaw, opening), &depth)
        .unwrap();
    match r.filtered_reason {
        Some(FilterReason::WiderThanGripper { opening_m, max_m }) => {
            assert!((opening_m - 0.12).abs() < 1e-3 && max_m == 0.085);
        }
        other => panic!("expected WiderThanGripper, got {other:?}"),
    }
    assert!(r.pose.is_some(), "filtered grasps keep their pose");
    assert!(r.filtered_reason.unwrap().to_string().contains("wider"));

    let (c, yaw, opening) = objects[1].grasp();
    let r = rig
        .grasp_pose(&pixel_grasp(&rig, &c, yaw, opening), &depth)
        .unwrap();
    assert!(
        matches!(
            r.filtered_reason,
            Some(FilterReason::NarrowerThanGripperMin { .. })
        ),
        "{r:?}"
    );

    // A point on the table outside the workspace box (x < 0.4 here).
    let mut narrow = profile.clone();
    narrow.workspace = Some(Workspace {
        min: [0.4, -0.6, -0.05],
        max: [1.0, 0.6, 0.5],
    });
    let rig_ws = CameraRig::new(&narrow).unwrap();
    let table = Point3::new(0.38, 0.0, 0.0);
    let r = rig_ws
        .grasp_pose(&pixel_grasp(&rig_ws, &table, 0.0, 0.03), &depth)
        .unwrap();
    match &r.filtered_reason {
        Some(FilterReason::OutsideWorkspace { position }) => {
            assert!((position[0] - 0.38).abs() < 1e-3)
        }
        other => panic!("expected OutsideWorkspace, got {other:?}"),
    }
    assert!(r.pose.is_some());

    // Knock out the depth around the first grasp: no pose at all.
    let g = pixel_grasp(&rig, &objects[0].grasp().0, 0.0, 0.03);
    let (col, row) = (g.center_x.round() as usize, g.center_y.round() as usize);
    for r in row - 3..=row + 3 {
        for c in col - 3..=col + 3 {
            depth.set(r, c, if (r + c) % 2 == 0 { 0.0 } else { f32::NAN });
        }
    }
    let r = rig.grasp_pose(&g, &depth).unwrap();
    assert_eq!(r.filtered_reason, Some(FilterReason::NoValidDepth));
    assert!(r.pose.is_none());

    let bad = PixelGrasp {
        center_x: f32::NAN,
        ..g
    };
    assert_eq!(
        rig.grasp_pose(&bad, &depth).unwrap().filtered_reason,
        Some(FilterReason::InvalidGrasp)
    );
    // A depth map of the wrong size is the caller's error, not a filtered grasp.
    assert!(matches!(
        rig.grasp_pose(&g, &Map2::filled(10, 10, 1.0)),
        Err(Error::InvalidInput(_))
    ));
}

fn config_error(p: &CameraProfile) -> String {
    match p.validate() {
        Err(Error::Config(m)) => m,
        other => panic!("expected a config error, got {other:?}"),
    }
}

#[test]
fn validation_errors() {
    let good = CameraProfile::load(cameras_dir().join("cornell.toml")).unwrap();
    let m = good.extrinsics.matrix.unwrap();

    let mut p = good.clone();
    let mut skewed = m;
    skewed[0][0] = 1.01;
    p.extrinsics.matrix = Some(skewed);
    assert!(config_error(&p).contains("orthonormal"));

    let mut reflected = m;
    for row in reflected.iter_mut().take(3) {
        row[0] = -row[0];
    }
    p.extrinsics.matrix = Some(reflected);
    assert!(config_error(&p).contains("determinant"));

    let mut last = m;
    last[3] = [0.0, 0.0, 1.0, 1.0];
    p.extrinsics.matrix = Some(last);
    assert!(config_error(&p).contains("last row"));

    let mut p = good.clone();
    p.intrinsics.fx = -585.0;
    assert!(config_error(&p).contains("fx"));
    let mut p = good.clone();
    p.intrinsics.cy = 480.0;
    assert!(config_error(&p).contains("principal point"));

    for id in ["", "../evil", "a b", "cam/1", ".hidden", "caméra"] {
        let mut p = good.clone();
        p.id = id.into();
        assert!(config_error(&p).contains("id"), "{id:?}");
    }
    let mut p = good.clone();
    p.id = "Cell_2.d435-left".into();
    p.validate().unwrap();

    let mut p = good.clone();
    p.extrinsics = Extrinsics {
        translation: Some([0.0; 3]),
        rotation_xyzw: Some([0.0, 0.0, 0.1, 0.9]),
        matrix: None,
    };
    assert!(config_error(&p).contains("norm"));
    p.extrinsics.rotation_xyzw = Some([0.0, 0.0, 0.6, 0.8005]);
    p.validate().unwrap();
    let q = p.t_robot_camera().unwrap().rotation;
    assert!(
        (q.coords.norm() - 1.0).abs() < 1e-12,
        "quaternions are normalised"
    );
    p.extrinsics.matrix = Some(m);
    assert!(config_error(&p).contains("either"));

    let mut p = good.clone();
    p.depth_scale = 0.0;
    assert!(config_error(&p).contains("depth_scale"));
    p.depth_scale = 2.0;
    assert!(config_error(&p).contains("depth_scale"));
    let mut p = good.clone();
    p.gripper.max_opening_m = -0.01;
    assert!(config_error(&p).contains("max_opening_m"));
    let mut p = good.clone();
    p.workspace = Some(Workspace {
        min: [0.0, 0.0, 0.5],
        max: [1.0, 1.0, 0.5],
    });
    assert!(config_error(&p).contains("workspace"));

    // Unknown or missing fields are rejected when parsing.
    let text = good.to_toml_string().unwrap();
    let typo = text.replace("depth_scale", "depth_scal");
    assert!(matches!(
        CameraProfile::from_toml_str(&typo),
        Err(Error::Config(_))
    ));
}

#[test]
fn toml_and_json_round_trips() {
    let mut profiles = CameraProfile::load_dir(cameras_dir()).unwrap();
    profiles.push(tilted_profile(Some(strong_distortion())));
    for p in &profiles {
        let text = p.to_toml_string().unwrap();
        let back = CameraProfile::from_toml_str(&text).unwrap();
        assert_eq!(&back, p, "TOML:\n{text}");
        let json = p.to_json_string().unwrap();
        assert_eq!(&CameraProfile::from_json_str(&json).unwrap(), p);
    }
    // Defaults apply when omitted.
    let text = std::fs::read_to_string(cameras_dir().join("cornell.toml")).unwrap();
    let text = text.replace("depth_window_px = 5\n", "");
    let p = CameraProfile::from_toml_str(&text).unwrap();
    assert_eq!((p.depth_window_px, p.gripper.min_opening_m), (5, 0.0));
}

#[test]
fn atomic_save_then_load() {
    let dir = std::env::temp_dir().join(format!("graspd-geom-{}-{}", std::process::id(), line!()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let mut p = tilted_profile(Some(mild_distortion()));
    let path = p.save_atomic(&dir).unwrap();
    assert_eq!(path, dir.join("synthetic-tilted.toml"));
    assert_eq!(CameraProfile::load(&path).unwrap(), p);

    p.description = Some("re-calibrated".into());
    p.save_atomic(&dir).unwrap();
    let loaded = CameraProfile::load_dir(&dir).unwrap();
    assert_eq!(loaded, vec![p.clone()]);
    let names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "no temporary files left: {names:?}");

    // An invalid profile is never written.
    let mut bad = p.clone();
    bad.intrinsics.fx = f64::NAN;
    assert!(bad.save_atomic(&dir).is_err());
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);

    // Two files with the same id are a configuration error.
    std::fs::copy(&path, dir.join("copy.toml")).unwrap();
    match CameraProfile::load_dir(&dir) {
        Err(Error::Config(m)) => assert!(m.contains("duplicate"), "{m}"),
        other => panic!("expected duplicate-id error, got {other:?}"),
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn yaw_is_normalised_for_any_axis_direction() {
    let rig = CameraRig::new(&tilted_profile(None)).unwrap();
    let obj = [BoxObject {
        center: [0.6, 0.0],
        yaw: 0.0,
        size: [0.2, 0.2, 0.02],
    }];
    let depth = render(&rig, &obj);
    let c = Point3::new(0.6, 0.0, 0.02);
    for k in 0..12 {
        let yaw = -PI + k as f64 * PI / 6.0 + 0.05;
        let r = rig
            .grasp_pose(&pixel_grasp(&rig, &c, yaw, 0.04), &depth)
            .unwrap();
        let got = r.pose.unwrap().yaw_rad;
        assert!((-FRAC_PI_2..FRAC_PI_2).contains(&got), "{got}");
        assert!(yaw_diff(got, yaw) < 1e-4, "{yaw} -> {got}");
    }
}
