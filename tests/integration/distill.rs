//! Distillation and unlabelled frames: `--teacher` soft targets pull the
//! student toward the teacher, frames without labels train only through
//! teachers, `frames:DIR` lists Cornell- and Jacquard-named pairs, and
//! `--preview-augment` writes what the network will see.

use crate::common;

use crate::tiny_dataset as tiny;

use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use graspd::data::{GraspRect, SplitKind};
use graspd::image_io::{Frame, RgbImage};
use graspd::map::Map2;
use graspd::model::card::card_path;
use graspd::model::weights::{build_random, save_varmap};
use graspd::model::{Arch, ModelCard, ModelSpec};
use graspd::train::step::{train_step, Batch, SoftTargets};
use graspd::train::teacher::TeacherArg;
use graspd::train::{train, MemorySource, Pipeline, RawSample, Recipe, SampleSource, TrainConfig};

const SIZE: usize = 32;

fn spec(arch: Arch) -> ModelSpec {
    let mut s = ModelSpec::preset(arch);
    s.input_size = SIZE;
    s
}

/// A table at 1 m with a box at a seeded place; one grasp across it.
fn scene(k: usize) -> RawSample {
    let (w, h) = (48, 40);
    let (bx, by) = (8 + (k * 7) % 24, 8 + (k * 5) % 20);
    let mut depth = Map2::filled(h, w, 1.0);
    let mut rgb = vec![60u8; w * h * 3];
    for y in by..by + 6 {
        for x in bx..bx + 12 {
            depth.set(y, x, 0.9);
            rgb[(y * w + x) * 3] = 220;
        }
    }
    let (cx, cy) = ((bx + 6) as f32, (by + 3) as f32);
    RawSample {
        id: format!("scene{k}"),
        frame: Frame::new(Some(RgbImage::new(w, h, rgb).unwrap()), Some(depth)).unwrap(),
        rects: vec![GraspRect::from_center(
            cx,
            cy,
            std::f32::consts::FRAC_PI_2,
            12.0,
            4.0,
        )],
    }
}

/// The same scenes without their labels.
struct Unlabelled(MemorySource);

impl SampleSource for Unlabelled {
    fn describe(&self) -> String {
        format!("unlabelled {}", self.0.describe())
    }
    fn len(&self) -> usize {
        self.0.len()
    }
    fn pipeline(&self) -> Pipeline {
        self.0.pipeline()
    }
    fn labelled(&self) -> bool {
        false
    }
    fn load(&self, i: usize) -> graspd::Result<RawSample> {
        let mut s = self.0.load(i)?;
        s.rects.clear();
        Ok(s)
    }
    fn split(&self, _: &SplitKind, n: usize) -> graspd::Result<(Vec<usize>, Vec<usize>)> {
        Ok(((0..n).collect(), Vec::new()))
    }
}

fn memory(n: usize) -> MemorySource {
    MemorySource {
        name: "scenes".into(),
        pipeline: Pipeline::Cornell,
        samples: (0..n).map(scene).collect(),
    }
}

/// A randomly initialised GG-CNN2 at the test size, saved with its card.
fn teacher_file(dir: &Path) -> PathBuf {
    let s = spec(Arch::Ggcnn2);
    let (varmap, _) = build_random(&s, &Device::Cpu).unwrap();
    graspd::train::init::init_varmap(&varmap, &mut graspd::rng::Rng::new(7)).unwrap();
    // Push the teacher's pos head away from zero, so its maps are not what a
    // fresh student already outputs.
    for (name, var) in varmap.data().lock().unwrap().iter() {
        if name == "pos_output.bias" {
            var.set(&Tensor::new(&[0.7f32], &Device::Cpu).unwrap())
                .unwrap();
        }
    }
    let w = dir.join("teacher.safetensors");
    save_varmap(&varmap, &w).unwrap();
    ModelCard::from_spec(&s).save(&card_path(&w)).unwrap();
    w
}

#[test]
fn unlabelled_frames_learn_the_teachers_maps() {
    let out = common::temp_dir("distill", "unlabelled");
    let w = teacher_file(&out);
    let mut cfg = TrainConfig::paper(spec(Arch::Ggcnn2), out.join("run"));
    cfg.epochs = 6;
    cfg.batch_size = 4;
    cfg.split = SplitKind::All;
    cfg.schedule.base_lr = 1e-2;
    // The same views every epoch, so the teacher term measures learning alone.
    cfg.augment = Recipe::None;
    let sources: Vec<Box<dyn SampleSource>> = vec![Box::new(Unlabelled(memory(8)))];

    // Without a teacher there is nothing to learn from.
    let e = train(&cfg, &sources, &Device::Cpu).unwrap_err().to_string();
    assert!(e.contains("no --teacher"), "{e}");

    cfg.teachers = vec![TeacherArg {
        arch: Arch::Ggcnn2,
        weights: w.clone(),
        weight: 1.0,
        on: None,
    }];
    let s = train(&cfg, &sources, &Device::Cpu).unwrap();
    let (first, last) = (&s.history[0], s.history.last().unwrap());
    println!(
        "teacher term epoch 1 {:?} -> epoch 6 {:?}",
        first.loss_teacher, last.loss_teacher
    );
    // No labels: the ground-truth terms are zero, all the loss is the teacher's.
    for r in &s.history {
        assert_eq!([r.loss_pos, r.loss_cos, r.loss_sin, r.loss_width], [0.0; 4]);
        assert!((r.loss - r.loss_teacher.unwrap()).abs() < 1e-12);
    }
    // (0.229 -> 0.155 when written: learning, where a term that trained
    // nothing would stay at 1x.)
    assert!(last.loss_teacher.unwrap() < 0.8 * first.loss_teacher.unwrap());

    // The card names the teacher with its sha256.
    let card = std::fs::read_to_string(card_path(&out.join("run/last.safetensors"))).unwrap();
    assert!(
        card.contains("teachers") && card.contains("sha256"),
        "{card}"
    );
    assert!(card.contains("augment = \"none\""), "{card}");
    let log = std::fs::read_to_string(out.join("run/log.csv")).unwrap();
    assert!(
        log.lines().next().unwrap().contains(",loss_teacher,"),
        "{log}"
    );
}

#[test]
fn the_ground_truth_term_ignores_unlabelled_frames() {
    let s = spec(Arch::Ggcnn2);
    let plane = SIZE * SIZE;
    let input: Vec<f32> = (0..2 * plane)
        .map(|i| ((i * 37) % 101) as f32 / 101.0 - 0.5)
        .collect();
    let targets = |second: f32| -> [Vec<f32>; 4] {
        std::array::from_fn(|_| {
            let mut m = vec![0.25f32; 2 * plane];
            m[plane..].fill(second);
            m
        })
    };
    let step_with = |labelled: Vec<bool>, maps: [Vec<f32>; 4], teachers: Vec<SoftTargets>| {
        graspd::model::layers::set_dropout_seed(Some(1));
        let (varmap, net) = build_random(&s, &Device::Cpu).unwrap();
        graspd::train::init::init_varmap(&varmap, &mut graspd::rng::Rng::new(3)).unwrap();
        let mut adam = graspd::train::adam::Adam::new(&varmap, Default::default()).unwrap();
        let b = Batch {
            n: 2,
            input: input.clone(),
            maps,
            rects: vec![Vec::new(); 2],
            labelled,
            teachers,
            loss: Default::default(),
        };
        train_step(&*net, &mut adam, &b, &s, 2, &Device::Cpu).unwrap()
    };
    let step = |labelled, maps| step_with(labelled, maps, Vec::new());
    // Frame 1 unlabelled: its targets do not matter.
    let a = step(vec![true, false], targets(0.9));
    let b = step(vec![true, false], targets(-3.0));
    assert_eq!(a.terms, b.terms);
    // Both labelled: its targets do.
    let c = step(vec![true, true], targets(-3.0));
    assert!(
        c.terms[0] > a.terms[0] + 0.1,
        "{:?} vs {:?}",
        c.terms,
        a.terms
    );
    // Nothing labelled and no teacher: no loss and no step.
    let d = step(vec![false, false], targets(0.0));
    assert_eq!(d.terms, [0.0; 4]);

    // --distill-on: the teacher term skips frames it does not cover...
    let t = |second: f32, covers: Vec<bool>| SoftTargets {
        maps: targets(second),
        weight: 0.5,
        covers,
    };
    let e = step_with(
        vec![true, true],
        targets(0.0),
        vec![t(0.9, vec![true, false])],
    );
    let f = step_with(
        vec![true, true],
        targets(0.0),
        vec![t(-3.0, vec![true, false])],
    );
    assert_eq!(e.teacher, f.teacher);
    assert!(e.teacher > 0.0);
    // ...and covers them when asked (empty = every frame).
    let g = step_with(vec![true, true], targets(0.0), vec![t(-3.0, Vec::new())]);
    assert!(
        g.teacher > f.teacher + 0.1,
        "{} vs {}",
        g.teacher,
        f.teacher
    );
    // Two teachers with their own frames (`@I,J`): each term sees only its
    // own, so a change on the frame one teacher does not cover leaves it alone.
    let two = |second_of_a: f32| {
        vec![
            t(second_of_a, vec![true, false]),
            t(-3.0, vec![false, true]),
        ]
    };
    let h = step_with(vec![true, true], targets(0.0), two(0.9));
    let i = step_with(vec![true, true], targets(0.0), two(5.0));
    assert_eq!(h.teacher, i.teacher);
    // The second teacher's term on frame 1 alone is the one-teacher term
    // there, so the sum exceeds the first teacher's term by it.
    let j = step_with(
        vec![true, true],
        targets(0.0),
        vec![t(-3.0, vec![false, true])],
    );
    assert!(
        (h.teacher - (e.teacher + j.teacher)).abs() < 1e-6 * h.teacher.max(1.0),
        "{} vs {} + {}",
        h.teacher,
        e.teacher,
        j.teacher
    );
}

#[test]
fn frames_dir_lists_rgbd_pairs_of_either_naming() {
    let root = common::temp_dir("distill", "frames");
    tiny::cornell_sample(&root.join("a"), "0100", 48, 40, "1 1\n5 1\n5 3\n1 3\n");
    tiny::cornell_sample(&root.join("a"), "0101", 48, 40, "");
    // An RGB image without its depth is not a frame.
    tiny::write_rgb_png(&root.join("a/pcd0102r.png"), 48, 40, |_, _| [1, 2, 3]);
    let src = graspd::train::sources::open(&format!("frames:{}", root.display())).unwrap();
    assert_eq!(src.len(), 2);
    assert!(!src.labelled());
    assert_eq!(src.pipeline(), Pipeline::Cornell);
    let s = src.load(1).unwrap();
    assert_eq!((s.id.as_str(), s.rects.len()), ("pcd0101", 0));
    assert_eq!(s.frame.size(), (48, 40));
    let (train_idx, val) = src.split(&"image:0/5".parse().unwrap(), 2).unwrap();
    assert_eq!((train_idx, val), (vec![0, 1], vec![]));

    let jroot = common::temp_dir("distill", "frames-j");
    tiny::jacquard_sample(&jroot, "obj", 0, 40, "10;10;0;8;4\n");
    let src = graspd::train::sources::open(&format!("frames:{}", jroot.display())).unwrap();
    assert_eq!((src.len(), src.pipeline()), (1, Pipeline::Jacquard));

    // Both namings in one folder: refused with what to do instead.
    tiny::jacquard_sample(&root.join("a"), "obj", 0, 40, "");
    std::fs::rename(root.join("a/obj"), root.join("b")).unwrap();
    let e = graspd::train::sources::open(&format!("frames:{}", root.display()))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("one frames:DIR per kind"), "{e}");
    let empty = common::temp_dir("distill", "frames-empty");
    assert!(graspd::train::sources::open(&format!("frames:{}", empty.display())).is_err());
}

#[test]
fn preview_augment_writes_one_png_per_sample() {
    let root = common::temp_dir("distill", "preview-data");
    for k in 0..3 {
        tiny::cornell_sample(
            &root.join("01"),
            &format!("01{k:02}"),
            64,
            48,
            "26 14\n38 14\n38 34\n26 34\n",
        );
    }
    let dir = common::temp_dir("distill", "preview");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_graspd"))
        .args([
            "train",
            "--model",
            "ggcnn",
            "--input-size",
            "36",
            "--dataset",
        ])
        .arg(format!("cornell:{}", root.display()))
        .arg("--preview-augment")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut pngs: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    pngs.sort();
    assert_eq!(pngs.len(), graspd::train::preview::PREVIEW_SAMPLES);
    let img = image::open(&pngs[0]).unwrap();
    // Five panels of 36 px (view, depth, pos, angle, width) and their gaps.
    assert_eq!((img.width(), img.height()), (5 * (36 + 4), 36));
    // No checkpoint: a preview does not train.
    assert!(!dir.join("last.safetensors").exists());
}

#[test]
fn published_teachers_carry_their_licence_onto_the_card() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("published_teachers_carry_their_licence")
    else {
        return;
    };
    // GR-ConvNet3's JSON card states no licence (`../shared/README.md` does);
    // GG-CNN2's Jacquard card states its own.
    for (arch, file, licence) in [
        (
            Arch::GrConvNet3,
            "grconvnet3-cornell-rgbd-ch16.safetensors",
            "BSD-3-Clause",
        ),
        (
            Arch::Ggcnn2,
            "ggcnn2-jacquard-d.safetensors",
            "UNKNOWN for these weights",
        ),
    ] {
        let arg = TeacherArg {
            arch,
            weights: shared.join("weights").join(file),
            weight: 1.0,
            on: None,
        };
        let t = graspd::train::teacher::Teacher::load(&arg, &Device::Cpu).unwrap();
        assert!(
            t.describe.contains(&format!("licence: {licence}")),
            "{}",
            t.describe
        );
    }
}
