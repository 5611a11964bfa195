//! Bad input over both transports on a real server: each kind gets its precise
//! status (the one error table: INVALID_ARGUMENT/400, 413, NOT_FOUND/404, 415)
//! and a message naming the problem, and the server still answers correctly
//! afterwards. One table; each row is sent as a gRPC `DetectRequest` and as the
//! equivalent HTTP JSON body.

use base64::Engine as _;
use graspd::proto::v1 as pb;
use serde_json::Value;
use tonic::Code;

use crate::common;
use common::*;

#[derive(Clone)]
struct Img {
    data: Vec<u8>,
    /// The JSON encoding name; `bogus` is sent to gRPC as enum value 99.
    enc: &'static str,
    w: u32,
    h: u32,
}

fn auto(data: Vec<u8>) -> Img {
    Img {
        data,
        enc: "auto",
        w: 0,
        h: 0,
    }
}

fn raw(enc: &'static str, w: u32, h: u32, data: Vec<u8>) -> Img {
    Img { data, enc, w, h }
}

impl Img {
    fn proto(&self) -> pb::Image {
        use pb::ImageEncoding as E;
        let encoding = match self.enc {
            "auto" => E::Unspecified as i32,
            "png" => E::Png as i32,
            "jpeg" => E::Jpeg as i32,
            "tiff_f32" => E::TiffF32 as i32,
            "raw_u16" => E::RawU16 as i32,
            "raw_f32" => E::RawF32 as i32,
            "raw_rgb8" => E::RawRgb8 as i32,
            _ => 99,
        };
        pb::Image {
            data: self.data.clone().into(),
            encoding,
            width: self.w,
            height: self.h,
        }
    }
    fn json(&self) -> Value {
        let data = base64::engine::general_purpose::STANDARD.encode(&self.data);
        serde_json::json!({"data": data, "encoding": self.enc, "width": self.w, "height": self.h})
    }
}

#[derive(Clone, Default)]
struct Case {
    name: &'static str,
    rgb: Option<Img>,
    depth: Option<Img>,
    camera: &'static str,
    top_k: u32,
    min_quality: Option<f32>,
    roi: Option<[u32; 4]>,
    depth_scale: Option<f64>,
    status: u16,
    needle: &'static str,
}

impl Case {
    fn grpc(&self) -> pb::DetectRequest {
        pb::DetectRequest {
            camera_id: self.camera.into(),
            rgb: self.rgb.as_ref().map(Img::proto),
            depth: self.depth.as_ref().map(Img::proto),
            top_k: self.top_k,
            min_quality: self.min_quality,
            depth_scale: self.depth_scale,
            roi: self.roi.map(|[x, y, width, height]| pb::Roi {
                x,
                y,
                width,
                height,
            }),
            ..Default::default()
        }
    }
    fn json(&self) -> Value {
        let mut v = serde_json::json!({"top_k": self.top_k});
        let o = v.as_object_mut().unwrap();
        if !self.camera.is_empty() {
            o.insert("camera_id".into(), self.camera.into());
        }
        if let Some(i) = &self.rgb {
            o.insert("rgb".into(), i.json());
        }
        if let Some(i) = &self.depth {
            o.insert("depth".into(), i.json());
        }
        if let Some(q) = self.min_quality {
            o.insert("min_quality".into(), q.into());
        }
        if let Some(s) = self.depth_scale {
            o.insert("depth_scale".into(), s.into());
        }
        if let Some(r) = self.roi {
            o.insert("roi".into(), serde_json::json!(r));
        }
        v
    }
    fn code(&self) -> Code {
        match self.status {
            404 => Code::NotFound,
            _ => Code::InvalidArgument,
        }
    }
}

fn png<P: image::PixelWithColorType>(img: image::ImageBuffer<P, Vec<P::Subpixel>>) -> Vec<u8>
where
    [P::Subpixel]: image::EncodableLayout,
{
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

/// Raw frames big enough for the 300 px centre crop, so pre-processing reaches
/// the depth checks.
const W: usize = 320;
const H: usize = 300;

fn f32s(n: usize, v: f32) -> Vec<u8> {
    (0..n).flat_map(|_| v.to_le_bytes()).collect()
}

#[rustfmt::skip] // one row per kind of bad input reads better than rustfmt's layout
fn cases(tiff: &[u8]) -> Vec<Case> {
    let d = |i: Img| Some(i);
    let good = || d(auto(tiff.to_vec()));
    let png16 = png(image::ImageBuffer::<image::Luma<u16>, _>::from_pixel(64, 48, image::Luma([900])));
    let grey8 = png(image::GrayImage::from_pixel(64, 48, image::Luma([90])));
    let rgba = png(image::RgbaImage::from_pixel(64, 48, image::Rgba([1, 2, 3, 4])));
    let small_rgb = png(image::RgbImage::from_pixel(320, 240, image::Rgb([9, 9, 9])));
    let mut jpeg = std::io::Cursor::new(Vec::new());
    image::RgbImage::from_pixel(64, 48, image::Rgb([9, 9, 9]))
        .write_to(&mut jpeg, image::ImageFormat::Jpeg)
        .unwrap();
    let two_page_tiff = {
        use tiff::encoder::{colortype::Gray32Float, TiffEncoder};
        let mut out = std::io::Cursor::new(Vec::new());
        let mut enc = TiffEncoder::new(&mut out).unwrap();
        for v in [0.8f32, 0.9] {
            enc.write_image::<Gray32Float>(W as u32, H as u32, &vec![v; W * H]).unwrap();
        }
        out.into_inner()
    };
    let mut corrupt = png16[..8].to_vec();
    corrupt.extend_from_slice(b"this is not a chunk stream at all");
    let c = |name, depth: Option<Img>, status, needle| Case { name, depth, status, needle, ..Case::default() };
    let ones = |n: usize| f32s(n, 1.0);
    // The fuzz finding of docs/fuzzing.md: bytes 5.. of the corpus file are the
    // image. Its size was unreadable to a generic probe but not to the JPEG
    // decoder, which decoded 76 MP before the fix.
    let jpeg_76mp = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/fuzz/corpus/image_decode/regress-jpeg-76mp-header-unread")).unwrap()[5..].to_vec();
    vec![
        c("garbage bytes", d(auto(b"not an image".to_vec())), 400, "unknown magic bytes"),
        c("corrupt PNG", d(auto(corrupt)), 400, "cannot decode 16-bit PNG depth"),
        c("truncated PNG", d(auto(png16[..png16.len() / 2].to_vec())), 400, "16-bit PNG"),
        c("truncated TIFF", d(auto(tiff[..tiff.len() / 3].to_vec())), 400, "TIFF depth"),
        c("8-bit depth PNG", d(auto(grey8)), 400, "8-bit greyscale"),
        c("RGBA depth PNG", d(auto(rgba)), 400, "colour type"),
        c("JPEG depth", d(auto(jpeg.into_inner())), 400, "JPEG cannot carry depth"),
        Case { rgb: d(auto(small_rgb)), ..c("RGB/depth size mismatch", good(), 400, "they must match") },
        Case { rgb: d(raw("jpeg", 0, 0, jpeg_76mp)), ..c("JPEG declaring 76 MP behind a bad marker", good(), 400, "76462640 pixels, the limit is") },
        Case { rgb: d(auto(png16.clone())), ..c("16-bit grey PNG as RGB", good(), 400, "16-bit greyscale, which is a depth image") },
        c("multi-page TIFF depth", d(auto(two_page_tiff)), 400, "more than one page"),
        c("declared size not the decoded one", d(raw("auto", 320, 240, tiff.to_vec())), 400, "declared 320x240 but decodes to 640x480"),
        c("all-NaN depth", d(raw("raw_f32", W as u32, H as u32, f32s(W * H, f32::NAN))), 400, "no valid pixel"),
        c("all-inf depth", d(raw("raw_f32", W as u32, H as u32, f32s(W * H, f32::INFINITY))), 400, "no valid pixel"),
        c("all-zero depth", d(raw("raw_u16", W as u32, H as u32, vec![0; W * H * 2])), 400, "no valid pixel"),
        c("0x0 raw", d(raw("raw_f32", 0, 0, ones(1))), 400, "non-zero width and height"),
        c("huge raw (w*h overflows)", d(raw("raw_f32", u32::MAX, u32::MAX, ones(4))), 400, "pixels, the limit is"),
        c("raw over the pixel limit", d(raw("raw_u16", 5000, 5000, vec![1; 8])), 400, "pixels, the limit is"),
        c("raw length mismatch", d(raw("raw_f32", 64, 48, ones(100))), 400, "bytes given but"),
        c("colour encoding for depth", d(raw("raw_rgb8", 64, 48, vec![0; 64 * 48 * 3])), 400, "not a depth encoding"),
        c("unknown encoding", d(raw("bogus", 0, 0, tiff.to_vec())), 400, "unknown image encoding"),
        c("no image at all", None, 400, "needs an RGB image, a depth image or both"),
        Case { rgb: d(auto(png(image::RgbImage::new(64, 48)))), ..c("colour only, depth model", None, 400, "needs a depth image") },
        Case { camera: "no-such-camera", ..c("unknown camera", good(), 404, "no-such-camera") },
        Case { camera: "cornell", ..c("not the camera's size", d(raw("raw_f32", 64, 48, ones(64 * 48))), 400, "calibrated for 640x480") },
        Case { top_k: 1_000_000_000, ..c("absurd top_k", good(), 400, "top_k 1000000000") },
        Case { min_quality: Some(1.5), ..c("min_quality above 1", good(), 400, "min_quality") },
        Case { min_quality: Some(-0.1), ..c("min_quality below 0", good(), 400, "min_quality") },
        Case { roi: Some([600, 400, 100, 100]), ..c("roi outside the frame", good(), 400, "roi 100x100") },
        Case { roi: Some([0, 0, 0, 10]), ..c("empty roi", good(), 400, "is empty or not inside") },
        Case { depth_scale: Some(-1.0), ..c("negative depth scale", good(), 400, "depth_scale") },
    ]
}

/// Sends `body` to /v1/detect with the given content type (and extra headers).
async fn post(
    addr: std::net::SocketAddr,
    ctype: &str,
    extra: &[(&str, &str)],
    body: &[u8],
) -> HttpResponse {
    let mut h = vec![("Content-Type", ctype)];
    h.extend_from_slice(extra);
    http(addr, "POST", "/v1/detect", &h, body).await.unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_inputs_get_precise_errors_on_both_transports_and_the_server_stays_healthy() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_bad_input") else {
        return;
    };
    let srv = Server::start(config(&shared, &camera_dir("srv-bad", "table"))).await;
    let tiff = depth(&shared, 102);
    let mut client = srv.client().await;
    let table = cases(&tiff);
    assert!(table.len() >= 25, "{} kinds", table.len());
    let mut http_400 = 0;
    for k in &table {
        let e = client.detect(k.grpc()).await.unwrap_err();
        assert_eq!(e.code(), k.code(), "gRPC {}: {e:?}", k.name);
        assert!(
            e.message().contains(k.needle),
            "gRPC {}: {:?} lacks {:?}",
            k.name,
            e.message(),
            k.needle
        );
        let r = post_json(srv.http, "/v1/detect", &k.json()).await;
        assert_eq!(r.status, k.status, "HTTP {}: {}", k.name, r.text());
        let want_kind = if k.status == 404 {
            "not_found"
        } else {
            "invalid_input"
        };
        assert_eq!(r.kind(), want_kind, "HTTP {}", k.name);
        let msg = r.json()["error"].as_str().unwrap().to_owned();
        assert!(
            msg.contains(k.needle),
            "HTTP {}: {msg:?} lacks {:?}",
            k.name,
            k.needle
        );
        http_400 += usize::from(k.status == 400);
    }

    // gRPC only: values JSON cannot carry, and a message over the body limit.
    let mut nan = table[0].grpc();
    nan.depth = Some(auto(tiff.clone()).proto());
    nan.min_quality = Some(f32::NAN);
    let e = client.detect(nan.clone()).await.unwrap_err();
    assert_eq!(
        (e.code(), e.message().contains("min_quality")),
        (Code::InvalidArgument, true)
    );
    nan.min_quality = None;
    nan.depth_scale = Some(f64::NAN);
    let e = client.detect(nan).await.unwrap_err();
    assert_eq!(
        (e.code(), e.message().contains("depth_scale")),
        (Code::InvalidArgument, true)
    );
    let big = pb::DetectRequest {
        depth: Some(auto(vec![0; BODY_LIMIT as usize + 1024]).proto()),
        ..Default::default()
    };
    let e = client.detect(big).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert!(e.message().contains("the limit is"), "{e:?}");

    // HTTP only: bodies, content types, multipart and headers. (status, kind, needle)
    let b64 = base64::engine::general_purpose::STANDARD.encode(&tiff);
    let json = "application/json";
    let (mp_type, no_image) = multipart(&[], &[("camera_id", "cornell")]);
    let (_, unknown_field) = multipart(&[("depth", &tiff)], &[("colour", "red")]);
    let (_, nan_top_k) = multipart(&[("depth", &tiff)], &[("top_k", "many")]);
    let (_, bad_part) = multipart(&[("depth", b"GIF89a....")], &[]);
    let unknown_key = format!("{{\"depth\": \"{b64}\", \"colour\": 1}}");
    let negative_k = format!("{{\"depth\": \"{b64}\", \"top_k\": -3}}");
    let over = vec![b'a'; BODY_LIMIT as usize + 1024];
    type Row<'a> = (
        &'a str,
        &'a str,
        &'a [(&'a str, &'a str)],
        &'a [u8],
        u16,
        &'a str,
        &'a str,
    );
    #[rustfmt::skip]
    let rows: [Row; 13] = [
        ("malformed JSON", json, &[], b"{\"depth\": ", 400, "invalid_input", "malformed JSON"),
        ("JSON array", json, &[], b"[1, 2]", 400, "invalid_input", "malformed JSON"),
        ("unknown JSON key", json, &[], unknown_key.as_bytes(), 400, "invalid_input", "unknown field"),
        ("negative top_k", json, &[], negative_k.as_bytes(), 400, "invalid_input", "malformed JSON"),
        ("bad base64", json, &[], b"{\"depth\": \"%%% not base64\"}", 400, "invalid_input", "not base64"),
        ("text/plain", "text/plain", &[], b"hello", 415, "unsupported_media_type", "multipart/form-data or application/json"),
        ("image/png body", "image/png", &[], &tiff, 415, "unsupported_media_type", "content type"),
        ("missing image part", &mp_type, &[], &no_image, 400, "invalid_input", "robot-frame poses need a depth image"),
        ("unknown multipart field", &mp_type, &[], &unknown_field, 400, "invalid_input", "unknown field \"colour\""),
        ("top_k not a number", &mp_type, &[], &nan_top_k, 400, "invalid_input", "is not a number"),
        ("undecodable part", &mp_type, &[], &bad_part, 400, "invalid_input", "unknown magic bytes"),
        ("bad deadline header", json, &[("x-deadline-ms", "soon")], b"{}", 400, "invalid_input", "x-deadline-ms"),
        ("oversize body", json, &[], &over, 413, "payload_too_large", "byte limit"),
    ];
    for (what, ctype, extra, body, status, kind, needle) in rows {
        let r = post(srv.http, ctype, extra, body).await;
        assert_eq!(
            (r.status, r.kind().as_str()),
            (status, kind),
            "{what}: {}",
            r.text()
        );
        let msg = r.json()["error"].as_str().unwrap().to_owned();
        assert!(msg.contains(needle), "{what}: {msg:?} lacks {needle:?}");
        http_400 += usize::from(status == 400);
    }
    let r = http(srv.http, "POST", "/v1/detect", &[], &tiff)
        .await
        .unwrap();
    assert_eq!(
        (r.status, r.kind().as_str()),
        (415, "unsupported_media_type"),
        "no content type"
    );
    let r = http(
        srv.http,
        "PUT",
        "/v1/cameras/x",
        &[("Content-Type", json)],
        b"[1,2",
    )
    .await
    .unwrap();
    assert_eq!(
        (r.status, r.kind().as_str()),
        (400, "invalid_input"),
        "malformed camera JSON"
    );
    let r = http(
        srv.http,
        "PUT",
        "/v1/cameras/x",
        &[("Content-Type", "text/csv")],
        b"a,b",
    )
    .await
    .unwrap();
    assert_eq!(r.status, 415, "camera as CSV");

    // Still healthy and still answering correctly, and every refusal was counted.
    assert_eq!(get(srv.http, "/healthz").await.unwrap().status, 200);
    assert_eq!(get(srv.http, "/readyz").await.unwrap().status, 200);
    let ok = client
        .detect(grpc_request(&tiff, "cornell"))
        .await
        .unwrap()
        .into_inner();
    assert!(!ok.grasps.is_empty());
    let ok = post_multipart(srv.http, &[("depth", &tiff)], &[], &[]).await;
    assert_eq!(ok.status, 200, "{}", ok.text());
    let text = metrics_text(srv.http).await;
    assert_eq!(
        requests_total(&text, "/v1/detect\",code=\"400\""),
        http_400 as f64,
        "{text}"
    );
    assert_eq!(
        requests_total(&text, "/v1/detect\",code=\"404\""),
        1.0,
        "{text}"
    );
    assert_eq!(
        requests_total(&text, "/v1/detect\",code=\"413\""),
        1.0,
        "{text}"
    );
    assert_eq!(
        metric(&text, "graspd_inferences_total"),
        2.0,
        "bad input never reached the model"
    );
    srv.stop().await;
}
