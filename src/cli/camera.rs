//! `graspd camera import` / `export`: camera profiles from and to the
//! calibration files of ROS, OpenCV, RealSense and hand-eye tools
//! (src/calibration). Import writes `DIR/ID.toml` atomically, validated as the
//! server validates profiles; without `--out` it prints the TOML.

use std::path::{Path, PathBuf};

use clap::{Args, Subcommand};

use crate::calibration::{
    export_extrinsics, export_intrinsics, import_profile, ExportFormat, ExtrinsicsFormat,
    ImportOptions, IntrinsicsFormat, Source,
};
use crate::error::{Error, Result};
use crate::geometry::{CameraProfile, Gripper};

#[derive(Subcommand, Debug, Clone)]
pub enum CameraCommand {
    /// A profile from calibration files (ROS, ROS 2 CameraInfo, OpenCV YAML/XML,
    /// RealSense JSON; 4x4 matrix, hand-eye YAML, static_transform_publisher).
    Import(ImportArgs),
    /// A profile's calibration as ROS or OpenCV files (what import reads).
    Export(ExportArgs),
    /// A Kubernetes ConfigMap holding every profile of a directory, for
    /// replicas that watch it read-only (deploy/k8s/cameras-configmap.yaml).
    Configmap(ConfigmapArgs),
}

#[derive(Args, Debug, Clone)]
pub struct ConfigmapArgs {
    /// Profile directory (every `*.toml`, validated first).
    #[arg(long, default_value = "config/cameras")]
    pub dir: PathBuf,
    /// The ConfigMap's name.
    #[arg(long, default_value = "graspd-cameras")]
    pub name: String,
}

#[derive(Args, Debug, Clone)]
pub struct ImportArgs {
    /// Profile id (also the file name under --out).
    #[arg(long)]
    pub id: String,
    /// Intrinsics file; its format is detected unless --intrinsics-format names it.
    #[arg(long)]
    pub intrinsics: Option<PathBuf>,
    /// ros, ros2, opencv-yaml, opencv-xml or realsense.
    #[arg(long)]
    pub intrinsics_format: Option<String>,
    /// Extrinsics file (robot <- camera: the camera's pose in the robot frame).
    #[arg(long)]
    pub extrinsics: Option<PathBuf>,
    /// matrix, handeye or static-transform.
    #[arg(long)]
    pub extrinsics_format: Option<String>,
    /// Profile directory: write (or update) ID.toml there. Without it the
    /// profile is printed as TOML.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// A profile whose other fields (gripper, workspace, frames, depth scale)
    /// are kept; default: `--out`/ID.toml when it exists.
    #[arg(long)]
    pub base: Option<PathBuf>,
    /// Metres per depth unit (0.001 for millimetre 16-bit PNGs, 1 for metres).
    #[arg(long)]
    pub depth_scale: Option<f64>,
    /// Robot frame name (default: the file's, else the base's, else base_link).
    #[arg(long)]
    pub robot_frame: Option<String>,
    /// Camera optical frame name (default: the file's, else the base's).
    #[arg(long)]
    pub camera_frame: Option<String>,
    /// Gripper's maximum opening, metres (new profiles).
    #[arg(long)]
    pub max_opening_m: Option<f64>,
    /// Gripper jaw length, metres (new profiles).
    #[arg(long)]
    pub jaw_length_m: Option<f64>,
    #[arg(long)]
    pub description: Option<String>,
}

#[derive(Args, Debug, Clone)]
pub struct ExportArgs {
    /// Profile id, read from --dir/ID.toml.
    #[arg(long)]
    pub id: String,
    /// Profile directory (the server's cameras.dir).
    #[arg(long, default_value = "config/cameras")]
    pub dir: PathBuf,
    /// Intrinsics format: ros or opencv.
    #[arg(long, default_value = "ros")]
    pub format: String,
    /// Write the intrinsics here (default: stdout).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also write the extrinsics here.
    #[arg(long)]
    pub extrinsics_out: Option<PathBuf>,
    /// matrix, handeye or static-transform (default: handeye for ros, matrix for opencv).
    #[arg(long)]
    pub extrinsics_format: Option<String>,
}

pub fn run(c: CameraCommand) -> Result<()> {
    match c {
        CameraCommand::Import(a) => import(a),
        CameraCommand::Export(a) => export(a),
        CameraCommand::Configmap(a) => configmap(a),
    }
}

/// Every profile file of the directory, byte for byte, as a ConfigMap key
/// each (block scalars keep the comments). Files are validated first, so a
/// ConfigMap that replicas would refuse is never produced.
fn configmap(a: ConfigmapArgs) -> Result<()> {
    let paths = CameraProfile::files_in(&a.dir)?;
    CameraProfile::load_dir(&a.dir)?;
    let mut out = format!(
        "# Camera profiles for replicas that watch them read-only ([cameras] read_only,\n\
         # watch_poll_ms). Made by `graspd camera configmap --dir {dir} --name {name}`;\n\
         # regenerate it after `graspd camera import --out {dir}`.\n\
         apiVersion: v1\nkind: ConfigMap\nmetadata:\n  name: {name}\n  labels:\n    \
         app.kubernetes.io/name: graspd\ndata:\n",
        dir = a.dir.display(),
        name = a.name
    );
    for p in &paths {
        let text = read(p)?;
        let key = p.file_name().and_then(|n| n.to_str()).unwrap_or_default();
        if text
            .lines()
            .any(|l| l.starts_with(' ') && l.trim().is_empty())
            || text.contains('\t')
        {
            return Err(Error::invalid(format!(
                "{}: tabs or whitespace-only lines cannot go into a YAML block scalar",
                p.display()
            )));
        }
        out.push_str(&format!("  {key}: |\n"));
        for line in text.lines() {
            if line.is_empty() {
                out.push('\n');
            } else {
                out.push_str(&format!("    {line}\n"));
            }
        }
    }
    print!("{out}");
    Ok(())
}

fn read(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| Error::io(path, e))
}

fn import(a: ImportArgs) -> Result<()> {
    crate::geometry::profile::validate_id(&a.id)?;
    let base_path = a
        .base
        .clone()
        .or_else(|| a.out.as_ref().map(|d| d.join(format!("{}.toml", a.id))))
        .filter(|p| a.base.is_some() || p.exists());
    let base = base_path.as_deref().map(CameraProfile::load).transpose()?;
    let intr_text = a.intrinsics.as_deref().map(read).transpose()?;
    let extr_text = a.extrinsics.as_deref().map(read).transpose()?;
    let gripper = match (a.max_opening_m, a.jaw_length_m) {
        (Some(max_opening_m), Some(jaw_length_m)) => Some(Gripper {
            max_opening_m,
            jaw_length_m,
            min_opening_m: 0.0,
        }),
        (None, None) => None,
        _ => {
            return Err(Error::invalid(
                "give both --max-opening-m and --jaw-length-m, or neither",
            ))
        }
    };
    let opts = ImportOptions {
        depth_scale: a.depth_scale,
        robot_frame_id: a.robot_frame.clone(),
        frame_id: a.camera_frame.clone(),
        gripper,
        description: a.description.clone(),
    };
    let intrinsics = intr_text
        .as_deref()
        .map(|text| -> Result<_> {
            Ok(Source {
                text,
                format: a
                    .intrinsics_format
                    .as_deref()
                    .map(str::parse::<IntrinsicsFormat>)
                    .transpose()?,
            })
        })
        .transpose()?;
    let extrinsics = extr_text
        .as_deref()
        .map(|text| -> Result<_> {
            Ok(Source {
                text,
                format: a
                    .extrinsics_format
                    .as_deref()
                    .map(str::parse::<ExtrinsicsFormat>)
                    .transpose()?,
            })
        })
        .transpose()?;
    if intrinsics.is_none() && extrinsics.is_none() {
        return Err(Error::invalid("give --intrinsics, --extrinsics or both"));
    }
    let (profile, notes) = import_profile(&a.id, base, intrinsics, extrinsics, &opts)?;
    if let Some(p) = &base_path {
        eprintln!("kept the other fields of {}", p.display());
    }
    for n in &notes {
        eprintln!("{n}");
    }
    match &a.out {
        Some(dir) => {
            let path = profile.save_atomic(dir)?;
            eprintln!("wrote {}", path.display());
        }
        None => print!("{}", profile.to_toml_string()?),
    }
    Ok(())
}

fn export(a: ExportArgs) -> Result<()> {
    crate::geometry::profile::validate_id(&a.id)?;
    let profile = CameraProfile::load(a.dir.join(format!("{}.toml", a.id)))?;
    let format: ExportFormat = a.format.parse()?;
    let intrinsics = export_intrinsics(&profile, format);
    match &a.out {
        Some(p) => std::fs::write(p, &intrinsics).map_err(|e| Error::io(p, e))?,
        None => print!("{intrinsics}"),
    }
    if let Some(p) = &a.extrinsics_out {
        let xf = match &a.extrinsics_format {
            Some(f) => f.parse()?,
            None if format == ExportFormat::Ros => ExtrinsicsFormat::HandEye,
            None => ExtrinsicsFormat::Matrix,
        };
        let text = export_extrinsics(&profile, xf)?;
        std::fs::write(p, text).map_err(|e| Error::io(p, e))?;
    }
    Ok(())
}
