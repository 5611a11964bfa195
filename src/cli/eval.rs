//! `graspd eval`: the rectangle metric over a dataset split.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;

use clap::Args;

use super::{DeviceArgs, Format, ModelArgs};
use crate::data::{split, Dataset, DatasetSpec, SplitKind};
use crate::error::{Error, Result};
use crate::eval::{evaluate, overlay, EvalConfig, EvalReport, ImageResult, Protocol};
use crate::geometry::{detection_region, CameraProfile};
use crate::pipeline::Detector;

#[derive(Args, Debug)]
pub struct EvalArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub device: DeviceArgs,
    /// cornell:DIR (DIR/*/pcd*cpos.txt) or jacquard:DIR (DIR/<object>/*_grasps.txt).
    #[arg(long)]
    pub dataset: String,
    /// reference: the reference dataset crops (GT-centred for Cornell); deploy: the
    /// view `graspd detect` uses (centre crop / resize), placed without the GT;
    /// full: the whole frame at native scale (`graspd detect --geometry full`).
    #[arg(long, default_value = "reference")]
    pub protocol: String,
    /// Which samples: all, image:K/F[@SEED], image:FRAC[@SEED], object:K/F, object:FRAC
    /// (the validation part is evaluated).
    #[arg(long, default_value = "all")]
    pub split: String,
    /// Success if any of the top K grasps matches.
    #[arg(long, default_value_t = 1)]
    pub top_k: usize,
    /// Frames per network forward.
    #[arg(long, default_value_t = 4)]
    pub batch: usize,
    #[arg(long, value_enum, default_value = "text")]
    pub format: Format,
    /// A camera profile whose `roi` places the view instead of the protocol
    /// (as `graspd serve` does for a request naming it): a rectangle, "workspace"
    /// or "full". With --protocol deploy only; GT mapped as under deploy.
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// Write an overlay PNG of every failed image here (GT green, prediction red).
    #[arg(long)]
    pub save_failures: Option<PathBuf>,
    /// What the angle Gaussian smooths: angle (the reference: the angle map)
    /// or vector (the cos 2θ and sin 2θ maps). Default: the service's.
    #[arg(long, value_enum)]
    pub angle_smoothing: Option<crate::postprocess::AngleSmoothing>,
}

pub fn run(a: EvalArgs) -> Result<()> {
    let card = a.model.resolve()?;
    let spec = card.spec();
    let weights = a.model.weights_source()?;
    let ds_spec: DatasetSpec = a.dataset.parse()?;
    let protocol: Protocol = a.protocol.parse()?;
    let split_kind: SplitKind = a.split.parse()?;
    if a.top_k == 0 {
        return Err(Error::invalid("--top-k must be at least 1"));
    }
    let ds = Dataset::open(&ds_spec)?;
    let (_, indices) = split(&ds, &split_kind)?;
    if let Some(dir) = &a.save_failures {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let detector = Detector::load_source(spec.clone(), card.clone(), &weights, a.device.open()?)?;
    let view = match &a.camera {
        None => None,
        Some(_) if protocol != Protocol::Deploy => {
            return Err(Error::invalid(
                "--camera places the view as a deployment would: use it with --protocol deploy",
            ))
        }
        Some(path) => {
            let cam = CameraProfile::load(path)?;
            let view = match detection_region(&cam)? {
                None => {
                    return Err(Error::invalid(format!(
                        "--camera {}: the profile has no roi",
                        path.display()
                    )))
                }
                Some(view) => view.input_geometry(&spec),
            };
            eprintln!("view from {}: {view:?}", path.display());
            Some(view)
        }
    };
    let cfg = EvalConfig {
        protocol,
        top_k: a.top_k,
        batch: a.batch.max(1),
        view,
        angle_smoothing: a.angle_smoothing,
    };
    let tty = std::io::stderr().is_terminal();
    let n = indices.len();
    let mut ok = 0usize;
    let (summary, images) = evaluate(&detector, &ds, &indices, &cfg, |k, r, d| {
        ok += r.success as usize;
        if tty {
            eprint!("\r[{:>4}/{n}] {} ok {ok}   ", k + 1, r.id);
            let _ = std::io::stderr().flush();
        }
        if let (false, Some(dir)) = (r.success, &a.save_failures) {
            let img = overlay::render(d.pre, d.gt, d.preds);
            overlay::save(&img, &dir.join(format!("{}.png", sanitise(&r.id))))?;
        }
        Ok(())
    })?;
    if tty {
        eprintln!();
    }
    let report = EvalReport {
        model: spec.id(),
        dataset: ds_spec.to_string(),
        protocol: match &a.camera {
            None => protocol.to_string(),
            Some(p) => format!("{protocol}, view of camera {}", p.display()),
        },
        split: split_kind.to_string(),
        top_k: a.top_k,
        summary,
        images,
    };
    match a.format {
        Format::Json => println!(
            "{}",
            serde_json::to_string_pretty(&report).expect("serialisable")
        ),
        Format::Text => print_text(&report),
    }
    Ok(())
}

/// Sample ids come from file names; keep overlay names plain.
fn sanitise(id: &str) -> String {
    id.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

fn print_text(r: &EvalReport) {
    println!(
        "model {}  dataset {}  protocol {}  split {}  top-{}",
        r.model, r.dataset, r.protocol, r.split, r.top_k
    );
    println!(
        "{:<40} {:>7} {:>8} {:>9} {:>7}",
        "image", "result", "best_iou", "angle_err", "quality"
    );
    for i in &r.images {
        println!("{}", text_row(i));
    }
    let s = &r.summary;
    if !s.skipped.is_empty() {
        println!("skipped (no ground truth): {}", s.skipped.join(", "));
    }
    println!(
        "accuracy {:.4} ({} / {} images)",
        s.accuracy, s.success, s.total
    );
}

fn text_row(i: &ImageResult) -> String {
    let angle = i
        .angle_error_deg
        .map(|a| format!("{a:.1}"))
        .unwrap_or_else(|| "-".into());
    let q = i
        .top_grasp
        .map(|g| format!("{:.3}", g.quality))
        .unwrap_or_else(|| "none".into());
    format!(
        "{:<40} {:>7} {:>8.3} {:>9} {:>7}",
        i.id,
        if i.success { "ok" } else { "FAIL" },
        i.best_iou,
        angle,
        q
    )
}
