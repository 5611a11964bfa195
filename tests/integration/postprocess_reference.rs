//! Parity of the post-processing with the reference Python (scipy/skimage) on
//! every fixture under shared/reference: the filtered maps from the raw network
//! outputs, and the ranked grasps of each `.grasps.json`.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use graspd::map::Map2;
use graspd::postprocess::{
    angle_map, detect_grasps, post_process_maps, scaled_width_map, PostConfig, PostMaps,
};
use graspd::preprocess::PixelTransform;
use serde_json::Value;

const MAP_TOL: f32 = 1e-6;

struct Fixture {
    tensors: HashMap<String, Tensor>,
    json: Value,
}

fn load(dir: &Path, name: &str) -> Fixture {
    let st = dir.join(format!("{name}.safetensors"));
    let js = dir.join(format!("{name}.grasps.json"));
    let tensors = candle_core::safetensors::load(&st, &Device::Cpu)
        .unwrap_or_else(|e| panic!("{}: {e}", st.display()));
    let text = std::fs::read_to_string(&js).unwrap_or_else(|e| panic!("{}: {e}", js.display()));
    Fixture {
        tensors,
        json: serde_json::from_str(&text).unwrap(),
    }
}

fn map(f: &Fixture, key: &str) -> Option<Map2> {
    f.tensors.get(key).map(|t| Map2::from_tensor(t).unwrap())
}

fn f64_of(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// Post maps from `out.*`, compared with `post.*` and `post_unfiltered.*`.
fn check_maps(name: &str, f: &Fixture) -> PostMaps {
    let cfg = PostConfig::reference();
    let out = |k: &str| map(f, &format!("out.{k}")).unwrap();
    let (pos, cos, sin, width) = (out("pos"), out("cos"), out("sin"), out("width"));
    let maps = post_process_maps(&pos, &cos, &sin, &width, &cfg).unwrap();
    let mut line = format!("{name}: max |err|");
    let mut compare = |key: &str, mine: &Map2| {
        if let Some(want) = map(f, key) {
            let err = mine.max_abs_diff(&want);
            let n = mine
                .data
                .iter()
                .zip(&want.data)
                .filter(|(a, b)| a != b)
                .count();
            line += &format!(" {key} {err:.3e} ({n} px differ)");
            assert!(err < MAP_TOL, "{name} {key}: max error {err}");
        }
    };
    compare("post.q", &maps.q);
    compare("post.angle", &maps.angle);
    compare("post.width", &maps.width);
    compare("post_unfiltered.angle", &angle_map(&cos, &sin).unwrap());
    compare(
        "post_unfiltered.width",
        &scaled_width_map(&width, cfg.width_scale),
    );
    println!("{line}");
    maps
}

/// Both our maps and the reference's own `post.*` maps must give the json grasps.
fn maps_to_check(f: &Fixture, ours: PostMaps) -> Vec<(&'static str, PostMaps)> {
    let reference = PostMaps {
        q: map(f, "post.q").unwrap(),
        angle: map(f, "post.angle").unwrap(),
        width: map(f, "post.width").unwrap(),
    };
    vec![("ours", ours), ("reference maps", reference)]
}

fn check_grconvnet3(dir: &Path, name: &str) {
    let f = load(dir, name);
    let ours = check_maps(name, &f);
    let want = f.json["grasps"].as_array().unwrap();
    assert_eq!(want.len() as u64, f.json["n_grasps"].as_u64().unwrap());
    for (label, maps) in maps_to_check(&f, ours) {
        let got = detect_grasps(&maps, &PostConfig::reference()).unwrap();
        assert_eq!(got.len(), want.len(), "{name} ({label}): grasp count");
        let (mut ea, mut eo, mut ej, mut eq) = (0f64, 0f64, 0f64, 0f64);
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            let row = w["center_row"].as_u64().unwrap() as f32;
            let col = w["center_col"].as_u64().unwrap() as f32;
            assert_eq!(
                (g.center_y, g.center_x),
                (row, col),
                "{name} ({label}) grasp {i} center"
            );
            ea = ea.max((g.angle_rad as f64 - f64_of(&w["angle_rad"])).abs());
            eo = eo.max((g.opening_px as f64 - f64_of(&w["length_px"])).abs());
            ej = ej.max((g.jaw_px as f64 - f64_of(&w["width_px"])).abs());
            eq = eq.max((g.quality as f64 - f64_of(&w["quality"])).abs());
        }
        println!(
            "{name} ({label}): {} grasps, centers exact, max |err| angle {ea:.3e} \
             opening {eo:.3e} jaw {ej:.3e} quality {eq:.3e}",
            got.len()
        );
        assert!(
            ea < 1e-5 && eq < 1e-5,
            "{name} ({label}): angle {ea}, quality {eq}"
        );
        assert!(
            eo < 1e-4 && ej < 1e-4,
            "{name} ({label}): opening {eo}, jaw {ej}"
        );
    }
}

/// ggcnn / ggcnn2 jsons: grasps in original pixels, `center_px` = [x, y].
/// Their `opening_px` is the network-frame opening (post.width at the peak),
/// *not* scaled to the original image: checked here, so a changed fixture shows up.
fn check_ggcnn(dir: &Path, name: &str) {
    let f = load(dir, name);
    let ours = check_maps(name, &f);
    let off = f.json["crop_offset_px"].as_array().unwrap();
    let scale = f64_of(&f.json["scale_to_original"]);
    let t = PixelTransform {
        offset_x: f64_of(&off[0]),
        offset_y: f64_of(&off[1]),
        scale_x: scale,
        scale_y: scale,
    };
    let want = f.json["grasps_original_px"].as_array().unwrap();
    for (label, maps) in maps_to_check(&f, ours) {
        let got = detect_grasps(&maps, &PostConfig::reference()).unwrap();
        assert_eq!(got.len(), want.len(), "{name} ({label}): grasp count");
        let (mut ec, mut ea, mut eq, mut eo_net, mut eo_orig) = (0f64, 0f64, 0f64, 0f64, 0f64);
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            let o = g.to_original(&t);
            let c = w["center_px"].as_array().unwrap();
            let dc = (o.center_x as f64 - f64_of(&c[0]))
                .abs()
                .max((o.center_y as f64 - f64_of(&c[1])).abs());
            assert!(dc < 1e-3, "{name} ({label}) grasp {i}: center off by {dc}");
            ec = ec.max(dc);
            ea = ea.max((o.angle_rad as f64 - f64_of(&w["angle_rad"])).abs());
            eq = eq.max((o.quality as f64 - f64_of(&w["quality"])).abs());
            let opening = f64_of(&w["opening_px"]);
            eo_net = eo_net.max((g.opening_px as f64 - opening).abs());
            eo_orig = eo_orig.max((o.opening_px as f64 - opening).abs());
        }
        println!(
            "{name} ({label}): {} grasps, max |err| center {ec:.3e} px, angle {ea:.3e}, \
             quality {eq:.3e}; json opening vs network opening {eo_net:.3e}, \
             vs opening scaled x{scale} {eo_orig:.3e}",
            got.len()
        );
        assert!(
            ea < 1e-5 && eq < 1e-5,
            "{name} ({label}): angle {ea}, quality {eq}"
        );
        assert!(
            eo_net < 1e-4,
            "{name} ({label}): json opening is not the network opening"
        );
    }
}

#[test]
fn grconvnet3_fixtures_match_reference_postprocessing() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("grconvnet3 postprocess parity") else {
        return;
    };
    let dir = shared.join("reference/grconvnet3");
    for name in [
        "cornell_pcd0100",
        "cornell_pcd0100_altdepthnorm",
        "jacquard_1a1ec1cf_0",
    ] {
        check_grconvnet3(&dir, name);
    }
}

#[test]
fn ggcnn_fixture_matches_reference_postprocessing() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("ggcnn postprocess parity") else {
        return;
    };
    check_ggcnn(&shared.join("reference/ggcnn"), "cornell_pcd0100");
}

#[test]
fn ggcnn2_fixtures_match_reference_postprocessing() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("ggcnn2 postprocess parity") else {
        return;
    };
    let dir = shared.join("reference/ggcnn2");
    for name in ["cornell_pcd0100", "jacquard_1a9fa4c2_0"] {
        check_ggcnn(&dir, name);
    }
}

#[test]
fn grconvnet3_jacquard_orig_lengths_are_scaled() {
    // Unlike the ggcnn jsons, the grconvnet3 jacquard json gives `length_orig_px`
    // = length_px * 1024/224: our to_original must reproduce that.
    let Some(shared) = graspd::shared::shared_dir_or_skip("grconvnet3 orig lengths") else {
        return;
    };
    let f = load(&shared.join("reference/grconvnet3"), "jacquard_1a1ec1cf_0");
    let maps = check_maps("jacquard_1a1ec1cf_0", &f);
    let s = f64_of(&f.json["preprocessing"]["scale_224_to_original"]);
    let t = PixelTransform {
        offset_x: 0.0,
        offset_y: 0.0,
        scale_x: s,
        scale_y: s,
    };
    let got = detect_grasps(&maps, &PostConfig::reference()).unwrap();
    for (g, w) in got.iter().zip(f.json["grasps"].as_array().unwrap()) {
        let o = g.to_original(&t);
        assert!((o.opening_px as f64 - f64_of(&w["length_orig_px"])).abs() < 1e-3);
        assert!((o.center_x as f64 - f64_of(&w["center_col_orig_px"])).abs() < 1e-3);
        assert!((o.center_y as f64 - f64_of(&w["center_row_orig_px"])).abs() < 1e-3);
    }
}
