//! The web viewer (`GET /`) in a real browser: Debian's Chromium, headless,
//! driven by Playwright from PyPI (tests/peers/viewer_playwright.py), against
//! the real `graspd serve` on its embedded default model, as the README's first
//! command starts it. The screenshots are kept in
//! `target/viewer-screenshots/` as the test's artefacts.
//!
//! The cheaper checks of the assets and the maps option run in-process below.

use std::path::{Path, PathBuf};
use std::process::Command;

use base64::Engine as _;

use crate::common;
use common::*;

#[test]
fn viewer_in_chromium_uploads_a_cornell_frame_shows_grasps_overlays_poses_and_imports_a_camera() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("web_viewer") else {
        return;
    };
    ensure_debian("chromium", &["chromium"]);
    let python = python_venv(
        "py-playwright",
        &["playwright==1.66.1", "pillow==13.0.0"],
        "import playwright.sync_api, PIL",
    );
    let cameras = camera_dir("viewer", "browser");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_graspd"));
    cmd.args(["serve", "--cameras"])
        .arg(&cameras)
        .args(["--log-level", "warn"])
        .env("GRASPD_SERVER_THREADS", "1");
    let (mut child, http, _grpc) = serve_child(cmd);

    let out_dir = target_dir().join("viewer-screenshots");
    let _ = std::fs::remove_dir_all(&out_dir);
    let cornell = shared.join("data/cornell/01");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/viewer_playwright.py");
    let out = Command::new(python)
        .arg(script)
        .arg(format!("http://{http}"))
        .arg(which("chromium"))
        .arg(cornell.join("pcd0100r.png"))
        .arg(cornell.join("pcd0100d.tiff"))
        .arg(&out_dir)
        .output()
        .unwrap();
    let _ = child.kill();
    let _ = child.wait();
    let text = output_text(&out);
    println!("{text}");
    assert!(out.status.success(), "the browser test failed:\n{text}");
    assert!(text.contains("ok: no script errors"), "{text}");
    // The artefacts are there to be looked at.
    for f in [
        "viewer-detect-1280.png",
        "viewer-grasps.png",
        "viewer-overlay-quality.png",
        "viewer-overlay-angle.png",
        "viewer-overlay-opening.png",
        "viewer-detect-1024.png",
        "viewer-detect-phone.png",
        "viewer-cameras.png",
    ] {
        let p = out_dir.join(f);
        let img = image::open(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert!(
            img.width() >= 300,
            "{f} is {}x{}",
            img.width(),
            img.height()
        );
    }
}

/// The absolute path of a program on PATH, for Playwright's `executable_path`.
fn which(program: &str) -> PathBuf {
    std::env::var_os("PATH")
        .into_iter()
        .flat_map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
        .map(|d| d.join(program))
        .find(|p| p.is_file())
        .unwrap_or_else(|| panic!("{program} is not on PATH"))
}

#[tokio::test]
async fn viewer_assets_are_served_without_a_token_and_examples_are_frames() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("viewer_assets") else {
        return;
    };
    let server = Server::start(config(&shared, &camera_dir("viewer", "assets"))).await;
    for (path, ctype) in [
        ("/", "text/html"),
        ("/ui/app.js", "text/javascript"),
        ("/ui/app.css", "text/css"),
    ] {
        let r = get(server.http, path).await.unwrap();
        assert_eq!(r.status, 200, "{path}");
        assert!(
            r.header("content-type").unwrap().starts_with(ctype),
            "{path}"
        );
        // Nothing is fetched from elsewhere: the page works offline.
        let body = String::from_utf8(r.body).unwrap();
        assert!(
            !body.contains("http://") && !body.contains("https://"),
            "{path} links out"
        );
    }
    let list = get(server.http, "/ui/examples").await.unwrap().json();
    let ex = &list["examples"][0];
    assert_eq!(ex["camera_id"], "cornell");
    let rgb = get(server.http, ex["rgb"].as_str().unwrap()).await.unwrap();
    let img = image::load_from_memory(&rgb.body).unwrap();
    assert_eq!((img.width(), img.height()), (640, 480));
    let depth = get(server.http, ex["depth"].as_str().unwrap())
        .await
        .unwrap();
    assert_eq!(depth.header("content-type"), Some("image/tiff"));
    assert_eq!(
        get(server.http, "/ui/examples/9/rgb.png")
            .await
            .unwrap()
            .status,
        404
    );
    assert_eq!(
        get(server.http, "/ui/examples/0/x.bin")
            .await
            .unwrap()
            .status,
        404
    );

    // An example frame through the API with the maps the viewer asks for.
    let r = post_multipart(
        server.http,
        &[("rgb", &rgb.body), ("depth", &depth.body)],
        &[("camera_id", "cornell"), ("maps", "png"), ("top_k", "3")],
        &[],
    )
    .await;
    assert_eq!(r.status, 200, "{}", r.text());
    let v = r.json();
    let crop = &v["image"]["crop"];
    let maps = &v["maps"];
    assert_eq!(maps["format"], "png");
    // GG-CNN2 sees a 300 px centre crop at scale 1: the maps cover exactly it.
    assert_eq!(maps["width"].as_f64(), crop["width"].as_f64());
    assert_eq!(maps["height"].as_f64(), crop["height"].as_f64());
    for k in ["quality", "angle", "opening"] {
        let png = base64::engine::general_purpose::STANDARD
            .decode(maps[k]["data"].as_str().unwrap())
            .unwrap();
        let m = image::load_from_memory(&png).unwrap();
        assert_eq!(u64::from(m.width()), maps["width"].as_u64().unwrap(), "{k}");
    }
    assert!(v["service_timings_us"]["inference_us"].as_u64().unwrap() > 0);
    assert!(v["batch_size"].as_u64().unwrap() >= 1);

    // Raw values: the best grasp sits on the quality map's maximum.
    let v = post_multipart(
        server.http,
        &[("depth", &depth.body)],
        &[("maps", "f32"), ("top_k", "1")],
        &[],
    )
    .await
    .json();
    let w = v["maps"]["width"].as_u64().unwrap() as usize;
    let q: Vec<f32> = base64::engine::general_purpose::STANDARD
        .decode(v["maps"]["quality"]["data"].as_str().unwrap())
        .unwrap()
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let best = q
        .iter()
        .enumerate()
        .fold((0, f32::MIN), |b, (i, &x)| if x > b.1 { (i, x) } else { b });
    let g = &v["grasps"][0];
    assert!((g["quality"].as_f64().unwrap() - f64::from(best.1)).abs() < 1e-5);
    let c = &v["image"]["crop"];
    let (col, row) = (best.0 % w, best.0 / w);
    let sx = c["scale_x"].as_f64().unwrap();
    let x = c["x"].as_f64().unwrap() + sx * col as f64;
    assert!(
        (g["center_px"][0].as_f64().unwrap() - x).abs() <= sx,
        "{g} vs col {col} row {row}"
    );

    // Unknown formats, and maps with a PNG answer, are refused.
    let r = post_multipart(
        server.http,
        &[("depth", &depth.body)],
        &[("maps", "jpeg")],
        &[],
    )
    .await;
    assert_eq!(r.status, 400);
    assert!(r.text().contains("unknown maps format"), "{}", r.text());
    let r = post_multipart(
        server.http,
        &[("depth", &depth.body)],
        &[("maps", "png")],
        &[("Accept", "image/png")],
    )
    .await;
    assert_eq!(r.status, 400);
    server.stop().await;
}
