//! `POST /v1/detect`: the JSON and multipart bodies as one [`DetectInput`],
//! and the answer as JSON (optionally with the post-processed maps as heat
//! maps or arrays) or as a PNG with the grasps drawn.

use axum::body::Body;
use axum::extract::{FromRequest, Request, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use base64::Engine as _;
use serde::Deserialize;
use tokio::time::{Duration, Instant};

use super::{caller_of, finish, json_response, read_body, ApiError, ApiResult, AppState};
use crate::render::{self, heatmap, heatmap::MapsFormat};
use crate::service::{DetectInput, ImageEncoding, ImageInput, Roi, ServiceError};

fn deadline(h: &HeaderMap, t0: Instant) -> ApiResult<Option<Instant>> {
    let Some(v) = h.get("x-deadline-ms") else {
        return Ok(None);
    };
    let ms: u64 = v
        .to_str()
        .ok()
        .and_then(|s| s.trim().parse().ok())
        .ok_or_else(|| ServiceError::invalid("x-deadline-ms must be whole milliseconds"))?;
    Ok(Some(t0 + Duration::from_millis(ms)))
}

#[derive(Deserialize)]
#[serde(untagged)]
enum JsonImage {
    Base64(String),
    Full {
        data: String,
        #[serde(default)]
        encoding: Option<String>,
        #[serde(default)]
        width: usize,
        #[serde(default)]
        height: usize,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonDetect {
    camera_id: Option<String>,
    rgb: Option<JsonImage>,
    depth: Option<JsonImage>,
    depth_scale: Option<f64>,
    #[serde(default)]
    top_k: u32,
    min_quality: Option<f32>,
    roi: Option<[u32; 4]>,
    /// "crop", "resize" or "full".
    geometry: Option<String>,
    request_id: Option<String>,
    client_id: Option<String>,
    /// "png" or "f32": also answer the post-processed maps.
    maps: Option<String>,
}

fn parse_encoding(name: Option<&str>, w: usize, h: usize) -> Result<ImageEncoding, ServiceError> {
    let (width, height) = (w, h);
    Ok(match name.unwrap_or("auto") {
        "auto" | "" => ImageEncoding::Auto,
        "png" => ImageEncoding::Png,
        "jpeg" | "jpg" => ImageEncoding::Jpeg,
        "png16" => ImageEncoding::Png16,
        "tiff_f32" | "tiff" => ImageEncoding::TiffF32,
        "raw_u16" => ImageEncoding::RawU16 { width, height },
        "raw_f32" => ImageEncoding::RawF32 { width, height },
        "raw_rgb8" => ImageEncoding::RawRgb8 { width, height },
        other => {
            return Err(ServiceError::invalid(format!(
                "unknown image encoding {other:?}"
            )))
        }
    })
}

fn json_image(what: &str, img: Option<JsonImage>) -> Result<Option<ImageInput>, ServiceError> {
    let (data, encoding, (w, h)) = match img {
        None => return Ok(None),
        Some(JsonImage::Base64(d)) => (d, ImageEncoding::Auto, (0, 0)),
        Some(JsonImage::Full {
            data,
            encoding,
            width,
            height,
        }) => (
            data,
            parse_encoding(encoding.as_deref(), width, height)?,
            (width, height),
        ),
    };
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(data.as_bytes())
        .map_err(|e| ServiceError::invalid(format!("{what}: not base64: {e}")))?;
    Ok(Some(ImageInput::with_declared(bytes, encoding, w, h)))
}

/// The JSON body of `POST /v1/detect` as a request (public for the fuzz targets).
pub fn from_json(bytes: &[u8]) -> Result<DetectInput, ServiceError> {
    parse_json(bytes).map(|(input, _)| input)
}

fn maps_format(s: &str) -> Result<MapsFormat, ServiceError> {
    s.parse()
        .map_err(|e: crate::Error| ServiceError::invalid(e.to_string()))
}

/// The request and the maps format it asked for.
fn parse_json(bytes: &[u8]) -> Result<(DetectInput, Option<MapsFormat>), ServiceError> {
    let j: JsonDetect = serde_json::from_slice(bytes)
        .map_err(|e| ServiceError::invalid(format!("malformed JSON: {e}")))?;
    let maps = j.maps.as_deref().map(maps_format).transpose()?;
    let input = DetectInput {
        camera_id: j.camera_id,
        rgb: json_image("rgb", j.rgb)?,
        depth: json_image("depth", j.depth)?,
        depth_scale: j.depth_scale,
        top_k: j.top_k,
        min_quality: j.min_quality,
        roi: j.roi.map(|[x, y, width, height]| Roi {
            x,
            y,
            width,
            height,
        }),
        view: j.geometry.as_deref().map(str::parse).transpose()?,
        request_id: j.request_id,
        client_id: j.client_id,
        principal: None,
        deadline: None,
        want_maps: maps.is_some(),
        trace_parent: None,
        protocol: "http",
    };
    Ok((input, maps))
}

/// A multipart `POST /v1/detect` body as a request, given its content type
/// (public for the fuzz targets).
pub async fn from_multipart_body(
    content_type: &str,
    body: axum::body::Bytes,
) -> Result<DetectInput, ServiceError> {
    let req = axum::http::Request::builder()
        .method("POST")
        .uri("/v1/detect")
        .header(header::CONTENT_TYPE, content_type)
        .body(Body::from(body))
        .map_err(|e| ServiceError::invalid(format!("multipart: {e}")))?;
    from_multipart(req).await.map(|(input, _)| input)
}

async fn from_multipart(req: Request) -> Result<(DetectInput, Option<MapsFormat>), ServiceError> {
    let mut mp = axum::extract::Multipart::from_request(req, &())
        .await
        .map_err(|e| ServiceError::invalid(format!("multipart: {e}")))?;
    let mut input = DetectInput {
        protocol: "http",
        ..DetectInput::default()
    };
    let mut maps = None;
    let bad = |e: axum::extract::multipart::MultipartError| {
        ServiceError::invalid(format!("multipart: {e}"))
    };
    while let Some(field) = mp.next_field().await.map_err(bad)? {
        let name = field.name().unwrap_or_default().to_owned();
        let data = field.bytes().await.map_err(bad)?;
        let text = || {
            std::str::from_utf8(&data)
                .map(|s| s.trim().to_owned())
                .map_err(|_| ServiceError::invalid(format!("field {name:?} is not UTF-8")))
        };
        let num_err = |_: std::num::ParseIntError| {
            ServiceError::invalid(format!("field {name:?} is not a number"))
        };
        let float_err = |_: std::num::ParseFloatError| {
            ServiceError::invalid(format!("field {name:?} is not a number"))
        };
        match name.as_str() {
            "rgb" | "depth" => {
                let img = ImageInput::new(data, ImageEncoding::Auto);
                if name == "rgb" {
                    input.rgb = Some(img);
                } else {
                    input.depth = Some(img);
                }
            }
            "camera_id" => input.camera_id = Some(text()?),
            "request_id" => input.request_id = Some(text()?),
            "client_id" => input.client_id = Some(text()?),
            "top_k" => input.top_k = text()?.parse().map_err(num_err)?,
            "min_quality" => input.min_quality = Some(text()?.parse().map_err(float_err)?),
            "depth_scale" => input.depth_scale = Some(text()?.parse().map_err(float_err)?),
            "geometry" => input.view = Some(text()?.parse()?),
            "maps" => {
                maps = Some(maps_format(&text()?)?);
                input.want_maps = true;
            }
            other => return Err(ServiceError::invalid(format!("unknown field {other:?}"))),
        }
    }
    Ok((input, maps))
}

pub(super) async fn detect(State(s): State<AppState>, req: Request) -> Response {
    let t0 = Instant::now();
    let r = detect_inner(&s, req, t0).await;
    finish(&s, "/v1/detect", t0, r)
}

async fn detect_inner(s: &AppState, req: Request, t0: Instant) -> ApiResult<Response> {
    let ctype = req
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_ascii_lowercase();
    let deadline = deadline(req.headers(), t0)?;
    let (principal, parent) = caller_of(&req);
    let wants_png = req
        .headers()
        .get_all(header::ACCEPT)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .any(|v| v.to_ascii_lowercase().contains("image/png"));
    let is_json = ctype.starts_with("application/json");
    let is_multipart = ctype.starts_with("multipart/form-data");
    if !is_json && !is_multipart {
        return Err(ApiError::unsupported(format!(
            "content type {ctype:?}: use multipart/form-data or application/json"
        )));
    }
    if s.draining.load(std::sync::atomic::Ordering::SeqCst) {
        return Err(ServiceError::Unavailable("draining".into()).into());
    }
    let (parts, body) = req.into_parts();
    let bytes = read_body(body, s.max_body_bytes).await?;
    let (mut input, maps) = if is_json {
        parse_json(&bytes)?
    } else {
        from_multipart(Request::from_parts(parts, Body::from(bytes))).await?
    };
    input.deadline = deadline;
    input.principal = principal;
    input.trace_parent = parent;
    let outcome = s.svc.detect(input).await?;
    if wants_png {
        if maps.is_some() {
            return Err(ServiceError::invalid(
                "maps come in the JSON answer: drop `maps` or ask for Accept: application/json",
            )
            .into());
        }
        return drawn_png(&outcome).await;
    }
    let output = outcome.to_output(s.svc.card());
    let maps = match maps {
        None => None,
        Some(format) => {
            let post = outcome.maps.clone().ok_or_else(|| {
                ServiceError::Internal("the maps were asked for but not kept".into())
            })?;
            let view = outcome.network_view;
            // Three PNGs of a network-sized map: milliseconds of CPU, off the runtime.
            let encoded =
                tokio::task::spawn_blocking(move || heatmap::encode_maps(&post, view, format))
                    .await
                    .map_err(|e| ServiceError::Internal(format!("encoding maps: {e}")))?
                    .map_err(|e| ServiceError::Internal(format!("encoding maps: {e}")))?;
            Some(encoded)
        }
    };
    let answer = DetectAnswer {
        output: &output,
        service_timings_us: outcome.timings,
        batch_size: outcome.batch_size,
        maps: maps.as_ref(),
    };
    Ok(json_response(StatusCode::OK, &answer))
}

/// The HTTP answer: the `graspd detect --format json` document plus what
/// only a served request has.
#[derive(serde::Serialize)]
struct DetectAnswer<'a> {
    #[serde(flatten)]
    output: &'a crate::output::DetectOutput,
    /// Wall time per stage inside the service, the wait for a batch included.
    service_timings_us: crate::service::Timings,
    /// Frames in the forward pass this one shared.
    batch_size: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    maps: Option<&'a heatmap::MapsOutput>,
}

/// The request's frame with its grasps drawn, as a PNG (on the blocking pool:
/// encoding a 640x480 PNG is milliseconds of CPU).
async fn drawn_png(o: &crate::service::DetectOutcome) -> ApiResult<Response> {
    let frame = o.frame.clone();
    let grasps: Vec<render::DrawnGrasp> = o.detections.iter().map(Into::into).collect();
    let png = tokio::task::spawn_blocking(move || {
        let bg = render::frame_background(&frame)?;
        render::encode_png(&render::draw_grasps(&bg, &grasps))
    })
    .await
    .map_err(|e| ServiceError::Internal(format!("drawing: {e}")))?
    .map_err(|e| ServiceError::Internal(format!("drawing: {e}")))?;
    Ok((StatusCode::OK, [(header::CONTENT_TYPE, "image/png")], png).into_response())
}
