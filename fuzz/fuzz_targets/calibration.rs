//! Calibration files as `graspd camera import` and the camera API read them
//! (ROS / OpenCV YAML and XML, CameraInfo echoes, RealSense JSON; matrices,
//! hand-eye YAML, static_transform_publisher lines), formats detected from
//! the content. An intrinsics file that imports must survive export in both
//! formats: what graspd writes it must read back as the same calibration.
#![no_main]
use graspd::calibration::{
    export_intrinsics, import_profile, parse_extrinsics, ExportFormat, ImportOptions, Source,
};
use graspd::geometry::Gripper;
use libfuzzer_sys::fuzz_target;

fn source<F>(text: &str) -> Option<Source<'_, F>> {
    Some(Source { text, format: None })
}

const MATRIX: &str = "1 0 0 0.5\n0 1 0 0\n0 0 1 0.8\n0 0 0 1\n";

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let _ = parse_extrinsics(text, None, None, None);
    let _ = parse_extrinsics(text, None, Some("base_link"), Some("cam_optical"));
    let opts = ImportOptions {
        depth_scale: Some(0.001),
        gripper: Some(Gripper {
            max_opening_m: 0.085,
            jaw_length_m: 0.02,
            min_opening_m: 0.0,
        }),
        ..ImportOptions::default()
    };
    let Ok((p, _)) = import_profile("fuzz", None, source(text), source(MATRIX), &opts) else {
        return;
    };
    for f in [ExportFormat::Ros, ExportFormat::Opencv] {
        let out = export_intrinsics(&p, f);
        let (back, _) = import_profile("fuzz", None, source(out.as_str()), source(MATRIX), &opts)
            .unwrap_or_else(|e| panic!("{f:?} export does not import: {e}\n{out}"));
        assert_eq!(
            (back.width, back.height, back.intrinsics),
            (p.width, p.height, p.intrinsics)
        );
        assert_eq!(back.distortion, p.distortion, "{f:?}\n{out}");
    }
});
