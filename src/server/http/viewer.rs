//! The web viewer: `GET /` and `/ui/*`. A page, a script and a style sheet
//! compiled into the binary (no CDN, no build step, works offline), plus a few
//! example frames. The page only calls the public API (`/v1/detect` with
//! `maps`, `/v1/cameras`, `/v1/model`, `/readyz`, `/metrics`), so it shows
//! what any client would get.
//!
//! The example frames are synthetic scenes that `graspd synth` makes for the
//! shipped `cornell` camera (fixed seed), rendered on first request and kept:
//! no frame from a dataset is in the binary, and the pixels are the same on
//! every machine.

use std::sync::OnceLock;

use axum::extract::Path;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;

use super::{json_response, ApiError, AppState};
use crate::service::ServiceError;
use crate::synth;

const INDEX_HTML: &str = include_str!("viewer/index.html");
const APP_JS: &str = include_str!("viewer/app.js");
const APP_CSS: &str = include_str!("viewer/app.css");

/// The synthetic scenes offered as examples: seed and indices of `graspd synth`.
const EXAMPLE_SEED: u64 = 2026;
const EXAMPLE_SCENES: [u64; 3] = [0, 1, 2];

pub(super) fn routes() -> Router<AppState> {
    Router::new()
        .route(
            "/",
            get(|| async { page("text/html; charset=utf-8", INDEX_HTML) }),
        )
        .route(
            "/ui/app.js",
            get(|| async { page("text/javascript; charset=utf-8", APP_JS) }),
        )
        .route(
            "/ui/app.css",
            get(|| async { page("text/css; charset=utf-8", APP_CSS) }),
        )
        .route("/ui/examples", get(list_examples))
        .route("/ui/examples/{n}/{file}", get(example_file))
}

fn page(content_type: &'static str, body: &'static str) -> Response {
    (
        [
            (header::CONTENT_TYPE, content_type),
            // The assets change with the binary; a browser must not keep an
            // older page against a newer API.
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response()
}

struct Example {
    name: String,
    camera_id: String,
    // Bytes: each download shares the kept frame instead of copying ~1.6 MB.
    rgb_png: bytes::Bytes,
    depth_tiff: bytes::Bytes,
}

static EXAMPLES: OnceLock<Result<Vec<Example>, String>> = OnceLock::new();

/// Renders the examples once (a few hundred milliseconds of ray casting), on
/// the blocking pool; later calls return the kept bytes.
async fn examples() -> Result<&'static [Example], ApiError> {
    let r = tokio::task::spawn_blocking(|| EXAMPLES.get_or_init(render_examples).as_deref())
        .await
        .map_err(|e| ServiceError::Internal(format!("example frames: {e}")))?;
    r.map_err(|e| ServiceError::Internal(format!("example frames: {e}")).into())
}

fn render_examples() -> Result<Vec<Example>, String> {
    let cfg = synth::SynthConfig::new(synth::builtin_profile(), EXAMPLE_SEED);
    let rig = cfg.validate().map_err(|e| e.to_string())?;
    EXAMPLE_SCENES
        .iter()
        .map(|&i| {
            let scene = synth::generate(&cfg, i).map_err(|e| e.to_string())?;
            let files =
                synth::record::encode(&scene, &rig, cfg.noise).map_err(|e| e.to_string())?;
            Ok(Example {
                name: format!(
                    "synthetic scene {} ({} objects)",
                    scene.stem,
                    scene.scene.objects.len()
                ),
                camera_id: scene.camera_id.clone(),
                rgb_png: files.rgb_png.into(),
                depth_tiff: files.depth_tiff.into(),
            })
        })
        .collect()
}

async fn list_examples() -> Response {
    match examples().await {
        Ok(ex) => {
            let list: Vec<_> = ex
                .iter()
                .enumerate()
                .map(|(n, e)| {
                    serde_json::json!({
                        "name": e.name,
                        "camera_id": e.camera_id,
                        "rgb": format!("/ui/examples/{n}/rgb.png"),
                        "depth": format!("/ui/examples/{n}/depth.tiff"),
                    })
                })
                .collect();
            json_response(StatusCode::OK, &serde_json::json!({ "examples": list }))
        }
        Err(e) => e.into_response(),
    }
}

async fn example_file(Path((n, file)): Path<(usize, String)>) -> Response {
    let ex = match examples().await {
        Ok(ex) => ex,
        Err(e) => return e.into_response(),
    };
    let not_found = || {
        ApiError::from(ServiceError::NotFound(format!(
            "no example file {n}/{file}"
        )))
        .into_response()
    };
    let Some(e) = ex.get(n) else {
        return not_found();
    };
    let (ctype, bytes) = match file.as_str() {
        "rgb.png" => ("image/png", &e.rgb_png),
        "depth.tiff" => ("image/tiff", &e.depth_tiff),
        _ => return not_found(),
    };
    ([(header::CONTENT_TYPE, ctype)], bytes.clone()).into_response()
}
