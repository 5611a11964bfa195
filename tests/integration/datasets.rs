//! Dataset listing and loading: tiny datasets written here, and the real ones in
//! shared/data when present.

use crate::tiny_dataset as tiny;

use graspd::data::{split, Dataset, DatasetFormat, DatasetSpec, SplitKind};

fn spec(s: &str) -> DatasetSpec {
    s.parse().unwrap()
}

#[test]
fn cornell_any_stem_any_size_sorted_like_python() {
    let root = tiny::temp_dir("cornell-list");
    let rect = "10 20\n30 20\n30 30\n10 30\n";
    // Stems need not be 4 digits; sizes need not be 640x480; order is Python's sort
    // of the path strings across folders.
    tiny::cornell_sample(&root.join("b"), "7", 64, 48, rect);
    tiny::cornell_sample(
        &root.join("a"),
        "0100",
        80,
        60,
        &format!("{rect}NaN NaN\n1 1\n1 1\n1 1\n"),
    );
    tiny::cornell_sample(&root.join("a"), "0099x", 32, 32, &format!("{rect}\n\n"));
    std::fs::write(root.join("a/pcd0100cneg.txt"), "1 1\n2 1\n2 2\n1 2\n").unwrap();
    let ds = Dataset::open(&spec(&format!("cornell:{}", root.display()))).unwrap();
    assert_eq!(ds.format, DatasetFormat::Cornell);
    let ids: Vec<_> = ds.samples.iter().map(|s| s.id.as_str()).collect();
    assert_eq!(ids, ["pcd0099x", "pcd0100", "pcd7"]);
    assert_eq!(ds.samples[2].object, "b");
    let s = ds.load(1).unwrap();
    assert_eq!(s.frame.size(), (80, 60));
    assert_eq!(s.rects.len(), 1, "the NaN rectangle is skipped");
    assert_eq!(s.rects[0].corners[1], [30.0, 20.0]);
    assert_eq!(s.neg_rects.len(), 1);
    assert!(ds.load(0).unwrap().neg_rects.is_empty());
    let d = s.frame.depth.unwrap();
    assert_eq!(d.get(30, 40), 0.95);
    assert!(ds.load(3).is_err());
    // The folder itself works as the root too.
    let one = Dataset::open(&spec(&format!("cornell:{}", root.join("b").display()))).unwrap();
    assert_eq!(one.len(), 1);
}

#[test]
fn cornell_errors_are_precise() {
    let root = tiny::temp_dir("cornell-bad");
    tiny::cornell_sample(&root.join("01"), "1", 40, 30, "1 2\n3 4\n5 six\n7 8\n");
    let ds = Dataset::open(&spec(&format!("cornell:{}", root.display()))).unwrap();
    let e = ds.load(0).unwrap_err().to_string();
    assert!(e.contains("pcd1cpos.txt line 3"), "{e}");
    std::fs::remove_file(root.join("01/pcd1d.tiff")).unwrap();
    let e = Dataset::open(&spec(&format!("cornell:{}", root.display())))
        .unwrap_err()
        .to_string();
    assert!(e.contains("pcd1d.tiff"), "{e}");
    let empty = tiny::temp_dir("cornell-empty");
    let e = Dataset::open(&spec(&format!("cornell:{}", empty.display())))
        .unwrap_err()
        .to_string();
    assert!(e.contains("no cornell samples"), "{e}");
    assert!(Dataset::open(&spec("cornell:/no/such/dir")).is_err());
}

#[test]
fn jacquard_objects_and_theta_sign() {
    let root = tiny::temp_dir("jacquard-list");
    tiny::jacquard_sample(&root, "objB", 0, 64, "32;32;90;20;10\n");
    tiny::jacquard_sample(&root, "objA", 1, 64, "32;32;30;20;10\n");
    tiny::jacquard_sample(&root, "objA", 0, 64, "10;12;0;8;4");
    let ds = Dataset::open(&spec(&format!("jacquard:{}", root.display()))).unwrap();
    let ids: Vec<_> = ds.samples.iter().map(|s| s.id.as_str()).collect();
    assert_eq!(ids, ["0_objA", "1_objA", "0_objB"]);
    assert_eq!(ds.samples[1].object, "objA");
    let s = ds.load(1).unwrap();
    assert!((s.rects[0].angle() + std::f32::consts::FRAC_PI_6).abs() < 1e-6);
    let (_, val) = split(&ds, &SplitKind::ObjectFold { fold: 1, folds: 2 }).unwrap();
    assert_eq!(val, vec![2]);
}

#[test]
fn shared_cornell_and_jacquard() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("shared_cornell_and_jacquard") else {
        return;
    };
    let c = Dataset::open(&spec(&format!(
        "cornell:{}",
        shared.join("data/cornell").display()
    )))
    .unwrap();
    assert_eq!(c.len(), 100);
    assert_eq!(c.samples[0].id, "pcd0100");
    let n: usize = (0..c.len()).map(|i| c.load_rects(i).unwrap().len()).sum();
    // 476 rectangles in the files, 3 of them with NaN (2 in pcd0132, 1 in pcd0165):
    //   python: n = 0; for f in sorted(glob('cornell/*/pcd*cpos.txt')): lines = open(f).readlines()
    //     for k in range(0, len(lines), 4): try: [int(round(float(v))) for l in lines[k:k+4]
    //       for v in l.split()]; n += 1  except ValueError: pass   -> 473
    assert_eq!(n, 473);
    let s = c.load(0).unwrap();
    assert_eq!(s.frame.size(), (640, 480));
    assert_eq!(s.rects[0].corners[0], [253.0, 320.0], "319.7 rounds to 320");

    let j = Dataset::open(&spec(&format!(
        "jacquard:{}",
        shared.join("data/jacquard").display()
    )))
    .unwrap();
    assert_eq!(j.len(), 48);
    let n: usize = (0..j.len()).map(|i| j.load_rects(i).unwrap().len()).sum();
    assert_eq!(n, 4832);
    assert_eq!(j.load(0).unwrap().frame.size(), (1024, 1024));
}
