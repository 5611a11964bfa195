//! `--device` and `model.device` as a user meets them: `cpu` runs, a bad name
//! is one clear error line, and a build without the `cuda` feature refuses
//! `cuda` at start (exit 2, naming tools/cuda_build.sh), never with a panic.

use std::process::{Command, Output};

fn graspd(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_graspd"));
    cmd.args(args).env_remove("GRASPD_MODEL_DEVICE");
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.output().expect("run graspd")
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Exit code 2 and one `error:` line containing every needle, no panic.
fn refused(out: &Output, needles: &[&str]) {
    let e = stderr(out);
    assert_eq!(out.status.code(), Some(2), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    assert!(e.contains("error: "), "{e}");
    for n in needles {
        assert!(e.contains(n), "missing {n:?} in: {e}");
    }
}

/// `serve` on ephemeral ports (it must fail before it would serve anything).
const SERVE: &[&str] = &[
    "serve",
    "--http-addr",
    "127.0.0.1:0",
    "--grpc-addr",
    "127.0.0.1:0",
];

fn serve_with(extra: &[&str], env: &[(&str, &str)]) -> Output {
    let mut args = SERVE.to_vec();
    args.extend_from_slice(extra);
    graspd(&args, env)
}

#[test]
fn model_info_runs_on_cpu() {
    let out = graspd(&["model-info", "--model", "ggcnn", "--device", "cpu"], &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(String::from_utf8_lossy(&out.stdout).contains("ggcnn"));
}

#[test]
fn bad_device_names_are_one_clear_error() {
    let out = graspd(
        &["model-info", "--model", "ggcnn", "--device", "metal"],
        &[],
    );
    refused(&out, &["unknown device 'metal'", "cpu, cuda, cuda:N"]);
    let out = serve_with(&["--device", "cuda:x"], &[]);
    refused(&out, &["unknown device 'cuda:x'"]);
    let out = serve_with(&[], &[("GRASPD_MODEL_DEVICE", "tpu")]);
    refused(&out, &["unknown device 'tpu'"]);
}

#[cfg(not(feature = "cuda"))]
#[test]
fn a_cpu_build_refuses_cuda_at_start() {
    let why = ["built without CUDA support", "tools/cuda_build.sh"];
    refused(&serve_with(&["--device", "cuda"], &[]), &why);
    refused(
        &serve_with(&["--device", "cuda:1"], &[]),
        &["cuda:1", why[1]],
    );
    // The config key (here from the environment) is refused the same way.
    refused(&serve_with(&[], &[("GRASPD_MODEL_DEVICE", "cuda")]), &why);
    let out = graspd(&["model-info", "--model", "ggcnn", "--device", "cuda"], &[]);
    refused(&out, &why);
    let out = graspd(
        &[
            "bench", "forward", "--model", "ggcnn", "--size", "72", "--device", "cuda",
        ],
        &[],
    );
    refused(&out, &why);
}
