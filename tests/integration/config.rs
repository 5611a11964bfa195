//! `graspd serve` configuration: layering, validation messages, env parsing.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::Duration;

use graspd::config::{Config, LogFormat, Overrides};
use graspd::device::DeviceSpec;
use graspd::model::spec::{Arch, Modality};
use graspd::Error;

fn env(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
    pairs
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

fn message(r: Result<Config, Error>) -> String {
    match r {
        Err(Error::Config(m)) => m,
        other => panic!("expected a config error, got {other:?}"),
    }
}

/// A scratch file unique to this test process and name.
fn scratch(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("graspd-config-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn shipped_file_spells_out_the_defaults() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/graspd.toml");
    let cfg = Config::read_file(&path).unwrap();
    assert_eq!(cfg, Config::default());
    cfg.validate().unwrap();
    assert_eq!(
        cfg.batching.engine_config().max_wait,
        Duration::from_millis(2)
    );
    assert_eq!(cfg.server.grpc_addr.to_string(), "127.0.0.1:50051");
}

#[test]
fn layers_apply_in_order_defaults_file_env_flags() {
    let file = scratch(
        "layers.toml",
        "[server]\nhttp_addr = \"0.0.0.0:9000\"\n\
         [batching]\nmax_batch_size = 16\nmax_wait_ms = 5\n\
         [logging]\nformat = \"json\"\n",
    );
    let vars = env(&[
        ("GRASPD_BATCHING_MAX_BATCH_SIZE", "4"),
        ("GRASPD_SERVER_GRPC_ADDR", "0.0.0.0:6000"),
        ("GRASPD_SERVER_HTTP_ADDR", "0.0.0.0:9100"),
        ("GRASPD_MODEL_ARCH", "grconvnet3"),
        ("GRASPD_SECURITY_INSECURE", "true"),
        ("GRASPD_SHARED", "/work/shared"),
        ("PATH", "/usr/bin"),
    ]);
    let flags = Overrides {
        http_addr: Some("127.0.0.1:7000".parse().unwrap()),
        weights: Some(PathBuf::from("w.safetensors")),
        ..Default::default()
    };
    let cfg = Config::load_from(Some(&file), vars, &flags).unwrap();
    // Env beats file, flags beat env, untouched keys keep file or default values.
    assert_eq!(cfg.batching.max_batch_size, 4);
    assert_eq!(cfg.batching.max_wait_ms, 5.0);
    assert_eq!(
        cfg.batching.queue_capacity,
        Config::default().batching.queue_capacity
    );
    assert_eq!(cfg.server.http_addr.to_string(), "127.0.0.1:7000");
    assert_eq!(cfg.server.grpc_addr.to_string(), "0.0.0.0:6000");
    assert_eq!(cfg.model.arch, Arch::GrConvNet3);
    assert_eq!(cfg.model.weights.as_deref(), Some("w.safetensors".as_ref()));
    assert_eq!(cfg.logging.format, LogFormat::Json);
    assert_eq!(cfg.model.spec().unwrap().id(), "grconvnet3-ch16/rgbd");
}

#[test]
fn validation_names_each_bad_key_with_its_range() {
    let mut cfg = Config::default();
    cfg.batching.max_batch_size = 0;
    cfg.limits.default_top_k = 500;
    cfg.logging.level = "inf".into();
    cfg.cameras.watch_poll_ms = 20;
    let m = cfg.validate().unwrap_err().to_string();
    assert!(
        m.contains("batching.max_batch_size must be 1..=64, got 0"),
        "{m}"
    );
    assert!(
        m.contains("limits.default_top_k must be 1..=100, got 500"),
        "{m}"
    );
    assert!(m.contains("logging.level 'inf' is not one of"), "{m}");
    assert!(
        m.contains("cameras.watch_poll_ms must be 0 (off) or 100..=3600000, got 20"),
        "{m}"
    );
    assert_eq!(m.lines().count(), 4, "{m}");

    let mut cfg = Config::default();
    cfg.batching.max_wait_ms = f64::NAN;
    cfg.batching.max_batch_size = 16;
    cfg.batching.max_in_flight = 8;
    cfg.server.grpc_addr = cfg.server.http_addr;
    cfg.model.arch = Arch::Ggcnn;
    cfg.model.variant = Some(graspd::model::spec::McfgVariant::II);
    let m = cfg.validate().unwrap_err().to_string();
    assert!(
        m.contains("batching.max_wait_ms must be 0..=1000, got NaN"),
        "{m}"
    );
    assert!(
        m.contains("max_in_flight (8) must be at least batching.max_batch_size (16)"),
        "{m}"
    );
    assert!(
        m.contains("server.http_addr and server.grpc_addr are both 127.0.0.1:8080"),
        "{m}"
    );
    assert!(
        m.contains("model.variant applies to mcfg-net only, not ggcnn"),
        "{m}"
    );

    let mut cfg = Config::default();
    cfg.model.input_size = Some(10);
    let m = cfg.validate().unwrap_err().to_string();
    assert!(m.contains("model: ") && m.contains("input_size 10"), "{m}");

    let mut ok = Config::default();
    ok.logging.level = "graspd=debug,tower=warn".into();
    ok.batching.max_wait_ms = 0.5;
    ok.validate().unwrap();
    assert_eq!(
        ok.batching.engine_config().max_wait,
        Duration::from_micros(500)
    );
}

#[test]
fn a_non_loopback_bind_needs_tls_or_tokens_or_insecure() {
    let open = env(&[("GRASPD_SERVER_HTTP_ADDR", "0.0.0.0:8080")]);
    let e = message(Config::load_from(None, open.clone(), &Overrides::default()));
    assert!(
        e.contains("0.0.0.0:8080 is not a loopback address") && e.contains("security.insecure"),
        "{e}"
    );
    let flags = Overrides {
        insecure: true,
        ..Default::default()
    };
    Config::load_from(None, open.clone(), &flags).unwrap();
    let tokens = scratch("tokens", "robot detect 00\n");
    let mut with_tokens = open.clone();
    with_tokens.push((
        "GRASPD_SECURITY_TOKENS_FILE".into(),
        tokens.display().to_string(),
    ));
    Config::load_from(None, with_tokens, &Overrides::default()).unwrap();
    // Half a TLS pair, mTLS without TLS, a missing file: each named.
    let e = message(Config::load_from(
        None,
        env(&[
            ("GRASPD_SECURITY_TLS_CERT", "/nonexistent/server.crt"),
            ("GRASPD_SECURITY_RATE_LIMIT_BURST", "3"),
        ]),
        &Overrides::default(),
    ));
    for needle in [
        "security.tls_cert is set without security.tls_key",
        "security.tls_cert: /nonexistent/server.crt is not a readable file",
        "security.rate_limit_burst is set but rate_limit_per_s is 0",
    ] {
        assert!(e.contains(needle), "{needle}: {e}");
    }
    let ca = scratch("ca.crt", "x");
    let e = message(Config::load_from(
        None,
        env(&[("GRASPD_SECURITY_CLIENT_CA", ca.to_str().unwrap())]),
        &Overrides::default(),
    ));
    assert!(e.contains("security.client_ca (mTLS) needs"), "{e}");
}

#[test]
fn unknown_toml_keys_and_sections_are_errors() {
    let m = message(Config::from_toml_str("[batching]\nmax_batch = 4\n"));
    assert!(m.contains("unknown field `max_batch`"), "{m}");
    assert!(m.contains("max_batch_size"), "lists the known keys: {m}");
    let m = message(Config::from_toml_str(
        "[sever]\nhttp_addr = \"127.0.0.1:1\"\n",
    ));
    assert!(m.contains("unknown field `sever`"), "{m}");
    let m = message(Config::from_toml_str(
        "[batching]\nmax_batch_size = \"eight\"\n",
    ));
    assert!(m.contains("max_batch_size"), "{m}");

    let file = scratch("typo.toml", "[limits]\nmax_topk = 3\n");
    let m = message(Config::load_from(
        Some(&file),
        env(&[]),
        &Overrides::default(),
    ));
    assert!(m.contains("typo.toml") && m.contains("max_topk"), "{m}");
    let missing = file.with_file_name("absent.toml");
    let err = Config::load_from(Some(&missing), env(&[]), &Overrides::default()).unwrap_err();
    assert!(matches!(err, Error::Io { .. }), "{err:?}");
}

#[test]
fn bad_env_values_and_unknown_env_keys_are_errors() {
    let load = |pairs: &[(&str, &str)]| Config::load_from(None, env(pairs), &Overrides::default());

    let m = message(load(&[("GRASPD_BATCHING_MAX_BATCH_SIZE", "four")]));
    assert!(
        m.contains("GRASPD_BATCHING_MAX_BATCH_SIZE (batching.max_batch_size)")
            && m.contains("\"four\""),
        "{m}"
    );
    let m = message(load(&[("GRASPD_BATCHING_MAX_BATCH_SIZE", "0")]));
    assert!(
        m.contains("batching.max_batch_size must be 1..=64, got 0"),
        "{m}"
    );
    let m = message(load(&[("GRASPD_SERVER_HTTP_ADDR", "localhost")]));
    assert!(
        m.contains("GRASPD_SERVER_HTTP_ADDR") && m.contains("server.http_addr"),
        "{m}"
    );
    let m = message(load(&[("GRASPD_MODEL_ARCH", "resnet")]));
    assert!(m.contains("'resnet'") && m.contains("mcfg-net"), "{m}");

    let m = message(load(&[("GRASPD_BATCHING_MAX_BATCH", "4")]));
    assert!(
        m.contains("GRASPD_BATCHING_MAX_BATCH") && m.contains("batching.max_batch"),
        "{m}"
    );
    assert!(
        m.contains("`max_batch_size`, `max_wait_ms`, `queue_capacity`, `max_in_flight`"),
        "{m}"
    );

    // Not config: other GRASPD_ variables pass untouched.
    let cfg = load(&[("GRASPD_SHARED", "/x"), ("GRASPD_CONFIG", "y.toml")]).unwrap();
    assert_eq!(cfg, Config::default());

    let cfg = load(&[
        ("GRASPD_MODEL_MODALITY", "depth"),
        ("GRASPD_MODEL_WEIGHTS", " "),
        ("GRASPD_BATCHING_MAX_WAIT_MS", "0.25"),
        ("GRASPD_LOGGING_FORMAT", "JSON"),
        ("graspd_limits_max_top_k", "7"),
    ])
    .unwrap();
    assert_eq!(cfg.model.modality, Some(Modality::Depth));
    assert_eq!(cfg.model.weights, None, "blank clears an optional key");
    assert_eq!(cfg.batching.max_wait_ms, 0.25);
    assert_eq!(cfg.logging.format, LogFormat::Json);
    assert_eq!(cfg.limits.max_top_k, 100, "the prefix is case-sensitive");
}

#[test]
fn every_key_is_settable_from_the_environment_and_round_trips() {
    // Every value differs from its default, so reaching the key is observable.
    let mut full = Config::default();
    full.server.http_addr = "0.0.0.0:1080".parse().unwrap();
    full.server.grpc_addr = "0.0.0.0:1051".parse().unwrap();
    full.server.drain_timeout_ms = 1234;
    full.server.max_body_bytes = 4096;
    full.server.inference_nice = 5;
    full.model.arch = Arch::Ggcnn2;
    full.model.variant = Some(Default::default());
    full.model.modality = Some(Modality::Depth);
    full.model.weights = Some("w.safetensors".into());
    full.model.input_size = Some(320);
    full.model.channel_size = Some(32);
    full.model.width_scale = Some(100.5);
    full.model.device = DeviceSpec::Cuda(1);
    full.batching.max_batch_size = 3;
    full.batching.max_wait_ms = 1.5;
    full.batching.queue_capacity = 9;
    full.batching.max_in_flight = 11;
    full.limits.max_image_pixels = 1000;
    full.limits.default_top_k = 2;
    full.limits.max_top_k = 3;
    full.limits.default_deadline_ms = 40;
    full.limits.max_deadline_ms = 50;
    full.cameras.dir = "cams".into();
    full.logging.level = "debug".into();
    full.logging.format = LogFormat::Json;
    // Any existing files do: validation checks that they are readable.
    let manifest = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    full.security.tls_cert = Some(manifest.join("Cargo.toml"));
    full.security.tls_key = Some(manifest.join("Cargo.lock"));
    full.security.client_ca = Some(manifest.join("README.md"));
    full.security.tokens_file = Some(manifest.join("build.rs"));
    full.security.tokens = "robot-1 detect 00".into();
    full.security.rate_limit_per_s = 2.5;
    full.security.rate_limit_burst = 7;
    full.security.insecure = true;
    full.security.reload_poll_ms = 500;
    full.cameras.read_only = true;
    full.cameras.watch_poll_ms = 750;
    full.validate().unwrap();
    let text = full.to_toml();
    assert_eq!(Config::from_toml_str(&text).unwrap(), full);

    let table: toml::Table = toml::from_str(&text).unwrap();
    let mut in_file = BTreeSet::new();
    for (section, keys) in &table {
        for key in keys.as_table().expect("sections are tables").keys() {
            in_file.insert(format!("{section}.{key}"));
        }
    }
    // Every key of the file (all of them: every value differs from its
    // default, so none is left out) is settable from the environment.
    assert!(in_file.len() >= 38, "{in_file:?}");
    // And each env variable really reaches its key.
    let vars: Vec<(String, String)> = table
        .iter()
        .flat_map(|(s, keys)| {
            let s = s.clone();
            keys.as_table().unwrap().iter().map(move |(k, v)| {
                let value = v
                    .as_str()
                    .map(str::to_string)
                    .unwrap_or_else(|| v.to_string());
                (format!("GRASPD_{}_{}", s, k).to_uppercase(), value)
            })
        })
        .collect();
    let cfg = Config::load_from(None, vars, &Overrides::default()).unwrap();
    assert_eq!(cfg, full);
}
