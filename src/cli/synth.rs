//! `graspd synth`: write synthetic Cornell-format RGB-D scenes with ground-truth grasps.

use std::path::PathBuf;

use clap::Args;

use super::Format;
use crate::error::{Error, Result};
use crate::geometry::CameraProfile;
use crate::synth::{builtin_profile, resize_profile, write_dataset, SynthConfig, MAX_OBJECTS};

#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Output directory (scenes go to DIR/01, DIR/02, ... 100 per folder).
    #[arg(long)]
    out: PathBuf,
    /// Number of scenes.
    #[arg(long, default_value_t = 10)]
    count: u64,
    /// Seed; scene i of a seed is always the same bytes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Index of the first scene (to extend a set without regenerating it).
    #[arg(long, default_value_t = 0)]
    start: u64,
    /// Camera profile TOML (default: the built-in Cornell-like Kinect profile).
    #[arg(long)]
    camera: Option<PathBuf>,
    /// Objects per scene, MIN..MAX (inclusive) or N.
    #[arg(long, default_value = "1..5")]
    objects: String,
    /// Image size WxH; intrinsics are scaled from the profile's size.
    #[arg(long)]
    size: Option<String>,
    /// Jaw size of the ground-truth rectangles in metres (default: the profile's
    /// gripper.jaw_length_m); Cornell's hand labels are about 0.045 m at 1.2 m.
    #[arg(long)]
    jaw_m: Option<f64>,
    /// Depth-noise scale (0: exact depth, no holes).
    #[arg(long, default_value_t = 1.0)]
    noise: f64,
    /// Worker threads (default: available cores); output does not depend on it.
    #[arg(long)]
    jobs: Option<usize>,
    #[arg(long, value_enum, default_value_t)]
    format: Format,
}

/// `MIN..MAX`, `MIN..=MAX` or a single `N`.
pub fn parse_objects(s: &str) -> Result<(usize, usize)> {
    let bad = || {
        Error::invalid(format!(
            "--objects {s:?}: expected MIN..MAX or N with 1 <= MIN <= MAX <= {MAX_OBJECTS}"
        ))
    };
    let num = |t: &str| t.trim().parse::<usize>().map_err(|_| bad());
    let (lo, hi) = match s.split_once("..") {
        Some((a, b)) => (num(a)?, num(b.strip_prefix('=').unwrap_or(b))?),
        None => {
            let n = num(s)?;
            (n, n)
        }
    };
    if lo == 0 || lo > hi || hi > MAX_OBJECTS {
        return Err(bad());
    }
    Ok((lo, hi))
}

/// `WxH` given to the flag `flag`.
pub fn parse_size(flag: &str, s: &str) -> Result<(u32, u32)> {
    let bad = || Error::invalid(format!("{flag} {s:?}: expected WxH, e.g. 640x480"));
    let (w, h) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let w = w.trim().parse::<u32>().map_err(|_| bad())?;
    let h = h.trim().parse::<u32>().map_err(|_| bad())?;
    Ok((w, h))
}

pub fn run(a: SynthArgs) -> Result<()> {
    let mut profile = match &a.camera {
        Some(p) => CameraProfile::load(p)?,
        None => builtin_profile(),
    };
    if let Some(s) = &a.size {
        let (w, h) = parse_size("--size", s)?;
        profile = resize_profile(&profile, w, h)?;
    }
    if let Some(j) = a.jaw_m {
        if !(j.is_finite() && j > 0.0 && j <= 0.5) {
            return Err(Error::invalid(format!(
                "--jaw-m must be in (0, 0.5] metres, got {j}"
            )));
        }
        profile.gripper.jaw_length_m = j;
    }
    let (min_objects, max_objects) = parse_objects(&a.objects)?;
    let (width, height, camera) = (profile.width, profile.height, profile.id.clone());
    let cfg = SynthConfig {
        min_objects,
        max_objects,
        noise: a.noise,
        ..SynthConfig::new(profile, a.seed)
    };
    let jobs = a
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let s = write_dataset(&cfg, &a.out, a.start, a.count, jobs)?;
    let per_scene = |v: u64| {
        if s.scenes == 0 {
            0.0
        } else {
            v as f64 / s.scenes as f64
        }
    };
    let rate = if s.elapsed_s > 0.0 {
        s.scenes as f64 / s.elapsed_s
    } else {
        0.0
    };
    match a.format {
        super::Format::Json => {
            let v = serde_json::json!({
                "out": a.out, "seed": a.seed, "start": a.start, "camera": camera,
                "width": width, "height": height, "summary": s, "scenes_per_s": rate,
                "grasps_per_scene": per_scene(s.grasps),
            });
            println!("{v:#}");
        }
        super::Format::Text => {
            println!(
                "wrote {} scenes ({}..{}) of seed {} to {} ({camera}, {width}x{height})",
                s.scenes,
                a.start,
                a.start + a.count,
                a.seed,
                a.out.display()
            );
            println!(
                "objects {} ({:.2}/scene), grasps {} ({:.2}/scene), {} scenes without a grasp",
                s.objects,
                per_scene(s.objects),
                s.grasps,
                per_scene(s.grasps),
                s.scenes_without_grasps
            );
            println!(
                "dropped candidates: {} occluded, {} jaw collision, {} outside the image",
                s.dropped.occluded, s.dropped.collision, s.dropped.outside_image
            );
            println!(
                "{:.1} MB in {:.2} s ({rate:.1} scenes/s, {jobs} threads)",
                s.bytes as f64 / 1e6,
                s.elapsed_s
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn object_ranges_and_sizes_parse() {
        assert_eq!(parse_objects("1..5").unwrap(), (1, 5));
        assert_eq!(parse_objects("2..=3").unwrap(), (2, 3));
        assert_eq!(parse_objects("4").unwrap(), (4, 4));
        for bad in ["0..2", "3..1", "a..b", "1..99", ""] {
            assert!(parse_objects(bad).is_err(), "{bad}");
        }
        assert_eq!(parse_size("--size", "160x120").unwrap(), (160, 120));
        assert!(parse_size("--size", "160").is_err() && parse_size("--size", "ax1").is_err());
    }
}
