//! `graspd detect`: one frame from files, grasps on stdout.

use std::path::PathBuf;

use clap::Args;

use super::{DeviceArgs, Format, ModelArgs};
use crate::error::{Error, Result};
use crate::geometry::{detection_region, CameraProfile};
use crate::image_io::{read_depth_file, read_rgb_file, Frame};
use crate::output::DetectOutput;
use crate::pipeline::Detector;
use crate::preprocess::InputGeometry;

#[derive(Args, Debug)]
pub struct DetectArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub device: DeviceArgs,
    /// RGB image (PNG or JPEG, 8-bit).
    #[arg(long)]
    pub rgb: Option<PathBuf>,
    /// Depth image: 16-bit PNG (times --depth-scale), float32 TIFF in metres.
    #[arg(long)]
    pub depth: Option<PathBuf>,
    /// Metres per unit of a 16-bit depth PNG (default: the camera's, else 0.001).
    #[arg(long)]
    pub depth_scale: Option<f32>,
    /// Camera profile (TOML): adds robot-frame poses.
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// How the network input is cut from the frame. Default: the camera
    /// profile's `roi` when --camera has one, else the centre crop.
    #[arg(long, value_enum)]
    pub geometry: Option<GeometryArg>,
    /// Region of interest `x,y,width,height` (original pixels) for --geometry roi.
    #[arg(long)]
    pub roi: Option<String>,
    /// Number of grasps to return.
    #[arg(long, default_value_t = 5)]
    pub top_k: usize,
    /// Drop grasps below this quality.
    #[arg(long)]
    pub min_quality: Option<f32>,
    /// Rectangle non-maximum suppression IoU (off by default).
    #[arg(long)]
    pub nms_iou: Option<f32>,
    /// What the angle Gaussian smooths: vector (the default: the cos 2θ and
    /// sin 2θ maps) or angle (the reference code's: the angle map itself).
    #[arg(long, value_enum)]
    pub angle_smoothing: Option<crate::postprocess::AngleSmoothing>,
    #[arg(long, value_enum, default_value = "json")]
    pub format: Format,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
pub enum GeometryArg {
    /// Centre crop of the network size (Cornell style).
    Crop,
    /// Whole frame resized to the network size (Jacquard style).
    Resize,
    /// The --roi rectangle, resized to the network size.
    Roi,
    /// The whole frame at native scale (padded to what the network needs):
    /// every pixel searched in one pass, at several times the cost.
    Full,
}

pub fn run(a: DetectArgs) -> Result<()> {
    let card = a.model.resolve()?;
    let spec = card.spec();
    let weights = a.model.weights_source()?;
    let camera = a.camera.as_deref().map(CameraProfile::load).transpose()?;
    let depth_scale = a
        .depth_scale
        .or(camera.as_ref().map(|c| c.depth_scale as f32))
        .unwrap_or(0.001);

    let rgb = match (&a.rgb, spec.modality.uses_rgb()) {
        (Some(p), _) => Some(read_rgb_file(p)?),
        (None, true) => return Err(Error::invalid(format!("{} needs --rgb", spec.id()))),
        (None, false) => None,
    };
    let depth = match (&a.depth, spec.modality.uses_depth() || camera.is_some()) {
        (Some(p), _) => Some(read_depth_file(p, depth_scale)?),
        (None, true) => {
            return Err(Error::invalid(format!(
                "{} (or --camera) needs --depth",
                spec.id()
            )))
        }
        (None, false) => None,
    };
    let frame = Frame::new(rgb, depth)?;
    let (width, height) = frame_size(&frame);
    let camera_roi = camera.as_ref().map(detection_region).transpose()?.flatten();
    let geometry = match (a.geometry, camera_roi) {
        (Some(GeometryArg::Crop), _) | (None, None) => InputGeometry::CenterCrop,
        (Some(GeometryArg::Resize), _) => InputGeometry::Resize,
        (Some(GeometryArg::Roi), _) => parse_roi(a.roi.as_deref())?,
        (Some(GeometryArg::Full), _) => InputGeometry::full_for(&spec),
        (None, Some(view)) => view.input_geometry(&spec),
    };

    let detector = Detector::load_source(spec.clone(), card.clone(), &weights, a.device.open()?)?;
    let mut post = detector.default_post_config();
    post.top_k = a.top_k;
    post.min_quality = a.min_quality;
    post.nms_iou = a.nms_iou;
    if let Some(s) = a.angle_smoothing {
        post.angle_smoothing = s;
    }
    let res = detector.detect(&frame, &geometry, &post, camera.as_ref())?;
    let out = DetectOutput::new(&card, spec.id(), width, height, &res);
    match a.format {
        Format::Json => println!(
            "{}",
            serde_json::to_string_pretty(&out).expect("serialisable")
        ),
        Format::Text => print_text(&out),
    }
    Ok(())
}

fn frame_size(f: &Frame) -> (usize, usize) {
    match (&f.rgb, &f.depth) {
        (Some(r), _) => (r.width, r.height),
        (None, Some(d)) => (d.width, d.height),
        (None, None) => (0, 0),
    }
}

fn parse_roi(s: Option<&str>) -> Result<InputGeometry> {
    let s = s.ok_or_else(|| Error::invalid("--geometry roi needs --roi x,y,width,height"))?;
    let v: Vec<usize> = s
        .split(',')
        .map(|p| p.trim().parse::<usize>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| {
            Error::invalid(format!(
                "--roi '{s}': expected four non-negative integers x,y,width,height"
            ))
        })?;
    match v.as_slice() {
        &[x, y, width, height] if width > 0 && height > 0 => Ok(InputGeometry::Roi {
            x,
            y,
            width,
            height,
        }),
        _ => Err(Error::invalid(format!(
            "--roi '{s}': expected x,y,width,height with width, height > 0"
        ))),
    }
}

fn print_text(out: &DetectOutput) {
    println!(
        "model {}  image {}x{}  crop x={} y={} {}x{}  holes {}",
        out.model.id,
        out.image.width,
        out.image.height,
        out.image.crop.x,
        out.image.crop.y,
        out.image.crop.width,
        out.image.crop.height,
        out.image.depth_holes
    );
    if out.grasps.is_empty() {
        println!("no grasps above threshold");
    }
    for (i, g) in out.grasps.iter().enumerate() {
        print!(
            "#{i} q={:.3} centre=({:.1}, {:.1}) angle={:.1}deg opening={:.1}px jaw={:.1}px",
            g.quality,
            g.center_px[0],
            g.center_px[1],
            g.angle_rad.to_degrees(),
            g.opening_px,
            g.jaw_px
        );
        if let Some(p) = &g.pose {
            print!(
                "  {} xyz=({:.4}, {:.4}, {:.4}) m yaw={:.1}deg opening={:.4} m",
                p.frame,
                p.position_m[0],
                p.position_m[1],
                p.position_m[2],
                p.yaw_rad.to_degrees(),
                p.opening_m
            );
        }
        if let Some(r) = &g.filtered_reason {
            print!("  FILTERED: {r}");
        }
        println!();
    }
    let t = &out.timings_us;
    println!(
        "timings: preprocess {} us, inference {} us, postprocess {} us",
        t.preprocess_us, t.inference_us, t.postprocess_us
    );
}
