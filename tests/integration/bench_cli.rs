//! `graspd bench forward` end to end on a cheap model (GG-CNN at a small input),
//! and the global `--threads` flag. No wall-time asserts: only shapes, fields
//! and that numbers are sane.

use std::process::{Command, Output};

fn graspd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_graspd"))
        .args(args)
        .env_remove("GRASPD_THREADS")
        .output()
        .expect("run graspd")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A cheap run: GG-CNN at 96 px, a small sgemm.
const CHEAP: [&str; 12] = [
    "bench",
    "forward",
    "--model",
    "ggcnn",
    "--size",
    "96",
    "--runs",
    "2",
    "--warmup",
    "1",
    "--sgemm-size",
    "128",
];

#[test]
fn json_has_every_field_per_batch() {
    let mut args = CHEAP.to_vec();
    args.extend(["--batch", "1,2", "--threads", "2", "--format", "json"]);
    let o = graspd(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("stdout is JSON");
    let results = v["results"].as_array().expect("results array");
    assert_eq!(results.len(), 2);
    for (r, batch) in results.iter().zip([1, 2]) {
        assert_eq!(r["model"], "ggcnn/depth");
        assert_eq!(r["batch"], batch);
        assert_eq!(r["threads"], 2);
        let med = r["ms_per_frame_median"].as_f64().unwrap();
        let min = r["ms_per_frame_min"].as_f64().unwrap();
        let max = r["ms_per_frame_max"].as_f64().unwrap();
        assert!(min > 0.0 && min <= med && med <= max, "{r}");
        assert!(r["gflops"].as_f64().unwrap() > 0.0, "{r}");
        let keys: Vec<&String> = r.as_object().unwrap().keys().collect();
        assert_eq!(keys.len(), 7, "exactly the documented keys: {keys:?}");
    }
    assert!(v["sgemm_peak_gflops"].as_f64().unwrap() > 0.0);
    let nn = &v["non_network"];
    for k in [
        "decode_rgb_png_ms",
        "decode_depth_tiff_ms",
        "preprocess_ms",
        "postprocess_ms",
        "total_ms",
    ] {
        assert!(nn[k].as_f64().unwrap() > 0.0, "{k}: {nn}");
    }
    assert_eq!(nn["frame"], "640x480 RGB-D");
    // Only an MCFG-Net run can relate the costs to the MCFG-Net forward.
    assert!(nn["percent_of_mcfg_forward"].is_null());
    assert!(v.get("layers").is_none(), "layers only with --layers");
}

#[test]
fn layers_prints_one_row_per_layer_fused_and_unfused() {
    let table = |extra: &[&str]| {
        let mut args = CHEAP.to_vec();
        args.push("--layers");
        args.extend(extra);
        let o = graspd(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let out = stdout(&o);
        let header = out
            .lines()
            .position(|l| l.starts_with("layer ") && l.contains("GFLOP/s"))
            .unwrap_or_else(|| panic!("no layer table in:\n{out}"));
        let rows: Vec<String> = out.lines().skip(header + 1).map(String::from).collect();
        // GG-CNN: four convs and two transposed convs, then four heads.
        let convs = rows.iter().filter(|l| l.contains("Conv")).count();
        assert!(convs >= 10, "{out}");
        assert!(rows.iter().any(|l| l.starts_with("conv1 ")), "{out}");
        assert!(rows.last().unwrap().starts_with("total"), "{out}");
        let pct: f64 = rows
            .iter()
            .filter(|l| !l.starts_with("total"))
            .map(|l| l.split_whitespace().last().unwrap().parse::<f64>().unwrap())
            .sum();
        assert!((pct - 100.0).abs() < 0.5, "percentages add to {pct}");
        rows.iter()
            .map(|l| l.split_whitespace().next().unwrap().to_string())
            .collect::<Vec<_>>()
    };
    // The fused forward (default) reports the same layers, in the same order,
    // as the layer-by-layer one.
    assert_eq!(table(&[]), table(&["--unfused"]));
}

#[test]
fn save_weights_writes_a_loadable_file() {
    let dir = std::env::temp_dir().join(format!("graspd-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let w = dir.join("ggcnn.safetensors");
    let ws = w.to_str().unwrap();
    let o = graspd(&["bench", "forward", "--model", "ggcnn", "--save-weights", ws]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut args = CHEAP.to_vec();
    args.extend(["--weights", ws, "--format", "json"]);
    let o = graspd(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_flags_are_clear_errors() {
    let cases: [(&[&str], &str); 6] = [
        (&["--input-size", "120"], "disagree"),
        (&["--batch", "1,0"], "batch"),
        (&["--batch", "two"], "batch"),
        (&["--runs", "0"], "--runs"),
        (&["--threads", "0"], "--threads"),
        (&["--format", "yaml"], "yaml"),
    ];
    for (extra, needle) in cases {
        let mut args = CHEAP.to_vec();
        args.extend_from_slice(extra);
        let o = graspd(&args);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {}", stderr(&o));
        let err = stderr(&o);
        assert!(err.contains(needle), "{extra:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    // GG-CNN's strides need a side divisible by 12.
    let o = graspd(&["bench", "forward", "--model", "ggcnn", "--size", "100"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("divisible by 12"), "{}", stderr(&o));
    let o = graspd(&["bench", "forward", "--model", "resnet"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("'resnet'"), "{}", stderr(&o));
    // clap rejects unknown flags itself (exit 2 too).
    let mut args = CHEAP.to_vec();
    args.push("--no-such-flag");
    let o = graspd(&args);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--no-such-flag"));
}

#[test]
fn threads_from_env_reach_the_report() {
    let mut args = CHEAP.to_vec();
    args.extend(["--format", "json"]);
    let o = Command::new(env!("CARGO_BIN_EXE_graspd"))
        .args(&args)
        .env("GRASPD_THREADS", "1")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["results"][0]["threads"], 1);
}

#[test]
fn serve_config_threads_key_parses_and_is_range_checked() {
    use graspd::config::Config;
    let ok = Config::from_toml_str("[server]\nthreads = 2\n").unwrap();
    assert_eq!(ok.server.threads, 2);
    ok.validate().unwrap();
    assert_eq!(Config::default().server.threads, 0, "0 = every core");
    let bad = Config::from_toml_str("[server]\nthreads = 5000\n").unwrap();
    let err = bad.validate().unwrap_err().to_string();
    assert!(err.contains("server.threads"), "{err}");
}

#[test]
fn fused_layer_table_folds_batch_norm_into_the_conv_before_it() {
    // GR-ConvNet3 at 32 px: BatchNorm after every conv.
    let bn_gflops = |extra: &[&str]| {
        let mut args: Vec<&str> = CHEAP
            .iter()
            .map(|&a| match a {
                "ggcnn" => "grconvnet3",
                "96" => "32",
                a => a,
            })
            .collect();
        args.extend(["--layers", "--format", "json"]);
        args.extend(extra);
        let o = graspd(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("stdout is JSON");
        let rows = v["layers"].as_array().expect("layers").clone();
        rows.iter()
            .filter(|r| r["kind"] == "BatchNorm2d")
            .map(|r| r["gflops"].as_f64().unwrap())
            .collect::<Vec<_>>()
    };
    let fused = bn_gflops(&[]);
    let unfused = bn_gflops(&["--unfused"]);
    assert_eq!(fused.len(), unfused.len());
    assert!(fused.len() >= 13, "{fused:?}");
    // Folded: no time of its own. On its own: some work at some rate.
    assert!(fused.iter().all(|&g| g == 0.0), "{fused:?}");
    assert!(unfused.iter().all(|&g| g > 0.0), "{unfused:?}");
}

#[test]
fn bench_train_reports_steps_and_peak_memory_per_batch() {
    let o = graspd(&[
        "bench",
        "train",
        "--model",
        "grconvnet3",
        "--channel-size",
        "4",
        "--size",
        "32",
        "--batch",
        "1,2",
        "--runs",
        "2",
        "--threads",
        "1",
        "--format",
        "json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).expect("stdout is JSON");
    let rows = v.as_array().expect("one row per batch size");
    assert_eq!(rows.len(), 2);
    for (r, batch) in rows.iter().zip([1, 2]) {
        assert_eq!(r["model"], "grconvnet3-ch4/rgbd");
        assert_eq!(r["batch"], batch);
        assert_eq!(r["threads"], 1);
        assert_eq!(r["input_size"], 32);
        let med = r["ms_per_step_median"].as_f64().unwrap();
        let min = r["ms_per_step_min"].as_f64().unwrap();
        let max = r["ms_per_step_max"].as_f64().unwrap();
        assert!(min > 0.0 && min <= med && med <= max, "{r}");
        assert!(r["ms_first_step"].as_f64().unwrap() > 0.0, "{r}");
        assert!(r["peak_rss_mib"].as_f64().unwrap() > 1.0, "{r}");
    }
    let bad = graspd(&["bench", "train", "--model", "ggcnn", "--batch", "0"]);
    assert!(!bad.status.success());
    assert!(stderr(&bad).contains("--batch"), "{}", stderr(&bad));
}
