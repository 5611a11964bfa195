//! `graspd synth`: the project's own synthetic RGB-D tabletop scenes in the
//! Cornell grasping layout (`pcd<stem>r.png`, `pcd<stem>d.tiff`,
//! `pcd<stem>cpos.txt`) plus a `pcd<stem>scene.json` record.
//!
//! A scene is a pure function of (camera profile, seed, index, object range,
//! noise): [`crate::rng::Rng`] streams are derived from those, never from the OS, so the
//! same arguments give the same bytes and scene `i` does not depend on how many
//! others are generated alongside it.

pub mod grasps;
pub mod raycast;
pub mod record;
pub mod render;
pub mod scene;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use nalgebra::Point3;

pub use grasps::{Dropped, Grasp, Labelled};
pub use record::{SceneFiles, SceneRecord};
pub use render::Rendered;
pub use scene::{Object, ObjectKind, Scene};

use crate::error::{Error, Result};
use crate::geometry::{CameraProfile, CameraRig, Intrinsics};
use crate::rng::Rng;

/// The built-in camera: the project's Cornell-like Kinect profile.
pub const BUILTIN_PROFILE_TOML: &str = include_str!("../../config/cameras/cornell.toml");
/// Scenes per Cornell-style numbered subfolder (`01`, `02`, ...).
pub const SCENES_PER_FOLDER: u64 = 100;
/// Upper bound of `max_objects`, to keep rejection sampling cheap.
pub const MAX_OBJECTS: usize = 32;

const STREAM_LAYOUT: u64 = 1;
const STREAM_RENDER: u64 = 2;

pub fn builtin_profile() -> CameraProfile {
    CameraProfile::from_toml_str(BUILTIN_PROFILE_TOML).expect("shipped cornell.toml is valid")
}

/// The same camera at another resolution: focal lengths scale with the size,
/// the principal point keeps its place relative to pixel centres.
pub fn resize_profile(p: &CameraProfile, width: u32, height: u32) -> Result<CameraProfile> {
    if width == 0 || height == 0 || width > 16384 || height > 16384 {
        return Err(Error::invalid(format!(
            "image size {width}x{height} must be 1..=16384 on each side"
        )));
    }
    let (sx, sy) = (
        f64::from(width) / f64::from(p.width),
        f64::from(height) / f64::from(p.height),
    );
    let k = p.intrinsics;
    let mut out = p.clone();
    out.width = width;
    out.height = height;
    out.intrinsics = Intrinsics {
        fx: k.fx * sx,
        fy: k.fy * sy,
        cx: (k.cx + 0.5) * sx - 0.5,
        cy: (k.cy + 0.5) * sy - 0.5,
    };
    out.validate()?;
    Ok(out)
}

#[derive(Clone, Debug, PartialEq)]
pub struct SynthConfig {
    pub profile: CameraProfile,
    pub seed: u64,
    pub min_objects: usize,
    pub max_objects: usize,
    /// Scale of the depth-sensor noise model; 0 renders exact depth.
    pub noise: f64,
}

impl SynthConfig {
    pub fn new(profile: CameraProfile, seed: u64) -> SynthConfig {
        SynthConfig {
            profile,
            seed,
            min_objects: 1,
            max_objects: 5,
            noise: 1.0,
        }
    }

    pub fn validate(&self) -> Result<CameraRig> {
        if self.min_objects == 0
            || self.min_objects > self.max_objects
            || self.max_objects > MAX_OBJECTS
        {
            return Err(Error::invalid(format!(
                "object count {}..{} must satisfy 1 <= min <= max <= {MAX_OBJECTS}",
                self.min_objects, self.max_objects
            )));
        }
        if !(self.noise.is_finite() && (0.0..=10.0).contains(&self.noise)) {
            return Err(Error::invalid(format!(
                "noise scale must be in [0, 10], got {}",
                self.noise
            )));
        }
        CameraRig::new(&self.profile)
    }
}

/// One generated scene, before encoding.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthScene {
    pub seed: u64,
    pub index: u64,
    pub stem: String,
    pub camera_id: String,
    pub scene: Scene,
    pub rendered: Rendered,
    pub grasps: Vec<Labelled>,
    pub dropped: Dropped,
}

/// `s<seed>_<index:05>`: the part between `pcd` and `r.png` / `d.tiff` / `cpos.txt`.
pub fn stem(seed: u64, index: u64) -> String {
    format!("s{seed}_{index:05}")
}

/// Cornell-style numbered folder of scene `index`.
pub fn subfolder(index: u64) -> String {
    format!("{:02}", index / SCENES_PER_FOLDER + 1)
}

/// Where the camera's ray through pixel (u, v) meets the table plane z = 0.
fn table_point(rig: &CameraRig, u: f64, v: f64) -> Option<Point3<f64>> {
    let o = Point3::from(rig.t_robot_camera.translation.vector);
    let d = rig.t_robot_camera.rotation * rig.camera.ray(u, v)?;
    let t = -o.z / d.z;
    (o.z > 0.0 && d.z < 0.0 && t.is_finite()).then(|| o + d * t)
}

/// Samples the layout of scene `index`: objects, table colour and light.
pub fn sample_scene(cfg: &SynthConfig, rig: &CameraRig, index: u64) -> Result<Scene> {
    let mut rng = Rng::derive(cfg.seed, index, STREAM_LAYOUT);
    let (w, h) = (f64::from(rig.camera.width), f64::from(rig.camera.height));
    let span = (cfg.max_objects - cfg.min_objects + 1) as u64;
    let n = cfg.min_objects + rng.below_mod(span) as usize;
    let (u, v) = (
        w * rng.uniform_in(0.35, 0.65),
        h * rng.uniform_in(0.35, 0.65),
    );
    let cluster = table_point(rig, u, v).ok_or_else(|| {
        Error::invalid(format!(
            "camera {} does not see the table plane z = 0 near the image centre",
            cfg.profile.id
        ))
    })?;
    let spread = 0.03 + 0.03 * n as f64;
    let max_opening = rig.gripper.max_opening_m;
    let visible = |p: &Point3<f64>| {
        rig.robot_to_pixel(p).is_some_and(|q| {
            q.x >= 0.08 * w && q.x <= 0.92 * w && q.y >= 0.08 * h && q.y <= 0.92 * h
        })
    };
    let mut shape = |r: &mut Rng| scene::sample_shape(r, max_opening, 0.006);
    let objects = scene::place_objects(
        &mut rng,
        n,
        [cluster.x, cluster.y],
        spread,
        0.003,
        &mut shape,
        &visible,
    );
    let table_albedo = scene::hsv(
        rng.uniform_in(0.04, 0.14),
        rng.uniform_in(0.0, 0.45),
        rng.uniform_in(0.35, 0.8),
    );
    let light_dir = render::light_direction(
        rng.uniform_in(0.9, 1.45),
        rng.uniform_in(0.0, std::f64::consts::TAU),
    );
    Ok(Scene {
        objects,
        table_albedo,
        light_dir,
        ambient: rng.uniform_in(0.25, 0.45),
    })
}

/// Renders `scene` and labels its grasps (the seed only drives noise streams).
pub fn build(cfg: &SynthConfig, rig: &CameraRig, index: u64, scene: Scene) -> SynthScene {
    let render_seed = Rng::derive(cfg.seed, index, STREAM_RENDER).next_u64();
    let rendered = render::render(&scene, rig, cfg.noise, render_seed);
    let cands = grasps::candidates(&scene, &rig.gripper);
    let (grasps, dropped) = grasps::label(&scene, rig, &rendered, cands);
    SynthScene {
        seed: cfg.seed,
        index,
        stem: stem(cfg.seed, index),
        camera_id: cfg.profile.id.clone(),
        scene,
        rendered,
        grasps,
        dropped,
    }
}

/// Scene `index` of `cfg`, sampled, rendered and labelled.
pub fn generate(cfg: &SynthConfig, index: u64) -> Result<SynthScene> {
    let rig = cfg.validate()?;
    let scene = sample_scene(cfg, &rig, index)?;
    Ok(build(cfg, &rig, index, scene))
}

/// Paths of one written scene.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ScenePaths {
    pub rgb: PathBuf,
    pub depth: PathBuf,
    pub cpos: PathBuf,
    pub json: PathBuf,
}

impl ScenePaths {
    pub fn new(out: &Path, seed: u64, index: u64) -> ScenePaths {
        let base = out
            .join(subfolder(index))
            .join(format!("pcd{}", stem(seed, index)));
        let with = |suffix: &str| PathBuf::from(format!("{}{suffix}", base.display()));
        ScenePaths {
            rgb: with("r.png"),
            depth: with("d.tiff"),
            cpos: with("cpos.txt"),
            json: with("scene.json"),
        }
    }
}

pub fn write_files(paths: &ScenePaths, files: &SceneFiles) -> Result<()> {
    if let Some(dir) = paths.rgb.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    for (p, bytes) in [
        (&paths.rgb, files.rgb_png.as_slice()),
        (&paths.depth, files.depth_tiff.as_slice()),
        (&paths.cpos, files.cpos.as_bytes()),
        (&paths.json, files.json.as_bytes()),
    ] {
        std::fs::write(p, bytes).map_err(|e| Error::io(p, e))?;
    }
    Ok(())
}

/// Totals of a [`write_dataset`] run.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Summary {
    pub scenes: u64,
    pub objects: u64,
    pub grasps: u64,
    pub scenes_without_grasps: u64,
    pub dropped: Dropped,
    pub bytes: u64,
    pub elapsed_s: f64,
}

/// Generates and writes scenes `start..start + count` under `out`, on `jobs`
/// threads (the bytes do not depend on `jobs`).
pub fn write_dataset(
    cfg: &SynthConfig,
    out: &Path,
    start: u64,
    count: u64,
    jobs: usize,
) -> Result<Summary> {
    let rig = cfg.validate()?;
    let t0 = Instant::now();
    let next = AtomicU64::new(start);
    let end = start
        .checked_add(count)
        .ok_or_else(|| Error::invalid("scene index range overflows"))?;
    let total = Mutex::new((Summary::default(), None::<Error>));
    std::thread::scope(|s| {
        for _ in 0..jobs.max(1) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= end || total.lock().map(|t| t.1.is_some()).unwrap_or(true) {
                    break;
                }
                let res = sample_scene(cfg, &rig, i).and_then(|scene| {
                    let sc = build(cfg, &rig, i, scene);
                    let files = record::encode(&sc, &rig, cfg.noise)?;
                    write_files(&ScenePaths::new(out, cfg.seed, i), &files)?;
                    Ok((sc, files))
                });
                let Ok(mut t) = total.lock() else { break };
                match res {
                    Ok((sc, files)) => {
                        let sum = &mut t.0;
                        sum.scenes += 1;
                        sum.objects += sc.scene.objects.len() as u64;
                        sum.grasps += sc.grasps.len() as u64;
                        sum.scenes_without_grasps += u64::from(sc.grasps.is_empty());
                        sum.dropped.outside_image += sc.dropped.outside_image;
                        sum.dropped.occluded += sc.dropped.occluded;
                        sum.dropped.collision += sc.dropped.collision;
                        sum.bytes += (files.rgb_png.len()
                            + files.depth_tiff.len()
                            + files.cpos.len()
                            + files.json.len()) as u64;
                    }
                    Err(e) => {
                        t.1.get_or_insert(e);
                    }
                }
            });
        }
    });
    let (mut summary, err) = total
        .into_inner()
        .map_err(|_| Error::invalid("a synth worker panicked"))?;
    if let Some(e) = err {
        return Err(e);
    }
    summary.elapsed_s = t0.elapsed().as_secs_f64();
    Ok(summary)
}
