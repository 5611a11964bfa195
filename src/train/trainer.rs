//! The training loop: plan an epoch (shuffle, augmentation draws) from the run's
//! RNG, prepare batches on a worker thread while the previous step runs, step
//! Adam, validate, checkpoint, log.

use std::path::PathBuf;
use std::sync::mpsc::sync_channel;
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};

use super::adam::{Adam, AdamConfig};
use super::augment::{prepare, Aug, Draw, Recipe};
use super::checkpoint::{self, Provenance, RunState};
use super::ema::WeightAverage;
use super::report::{self, EpochRecord, Progress};
use super::step::{train_step, Batch, GraspTerms, LossSettings, SoftTargets};
use super::targets::TargetStyle;
use super::teacher::Teacher;
use super::{init, SampleSource, TrainConfig};
use crate::data::GraspRect;
use crate::error::{Error, Result};
use crate::map::Map2;
use crate::model::layers::{dropout_state, set_dropout_seed, with_frozen_statistics};
use crate::model::{build, GraspNet};
use crate::postprocess::{detect_grasps, post_process_maps, PixelGrasp, PostConfig};
use crate::rng::Rng;

#[derive(Clone, Debug)]
pub struct TrainSummary {
    pub out: PathBuf,
    pub epochs_done: usize,
    pub steps: u64,
    /// (1-based epoch, validation accuracy or -training loss) of `best.*`.
    pub best: Option<(usize, f64)>,
    pub history: Vec<EpochRecord>,
    /// Mean wall time of an optimizer step in the last epoch (batch preparation
    /// overlaps it on the worker thread).
    pub seconds_per_step: f64,
}

/// One planned sample: dataset, index, augmentation.
#[derive(Clone, Copy, Debug)]
struct Item {
    source: usize,
    index: usize,
    aug: Draw,
}

pub fn train(
    cfg: &TrainConfig,
    sources: &[Box<dyn SampleSource>],
    device: &Device,
) -> Result<TrainSummary> {
    let spec = &cfg.spec;
    spec.validate()?;
    if cfg.batch_size == 0 || cfg.epochs == 0 {
        return Err(Error::invalid("--epochs and --batch-size must be positive"));
    }
    if sources.is_empty() {
        return Err(Error::invalid("no dataset given (--dataset KIND:DIR)"));
    }
    std::fs::create_dir_all(&cfg.out).map_err(|e| Error::io(&cfg.out, e))?;

    let (mut train_items, mut val_items) = (Vec::new(), Vec::new());
    for (s, src) in sources.iter().enumerate() {
        let n = cfg.limit.map_or(src.len(), |l| l.min(src.len()));
        let (t, v) = src.split(&cfg.split, n)?;
        train_items.extend(t.into_iter().map(|i| (s, i)));
        // Frames without labels train (through teachers) but cannot validate.
        if src.labelled() {
            val_items.extend(v.into_iter().map(|index| Item {
                source: s,
                index,
                aug: Aug::NONE.into(),
            }));
        }
    }
    if train_items.is_empty() {
        return Err(Error::invalid("the training split is empty"));
    }
    if let Some(bad) = cfg
        .distill_on
        .iter()
        .flatten()
        .find(|&&i| i >= sources.len())
    {
        return Err(Error::invalid(format!(
            "--distill-on {bad}: there are only {} datasets (0-based, in --dataset order)",
            sources.len()
        )));
    }
    for t in &cfg.teachers {
        if let Some(bad) = t.on.iter().flatten().find(|&&i| i >= sources.len()) {
            return Err(Error::invalid(format!(
                "--teacher {}@...{bad}: there are only {} datasets (0-based, in --dataset order)",
                t.weights.display(),
                sources.len()
            )));
        }
    }
    if cfg.teachers.is_empty() && sources.iter().all(|s| !s.labelled()) {
        return Err(Error::invalid(
            "no dataset has labels and no --teacher is given: nothing to learn from",
        ));
    }
    let teachers = cfg
        .teachers
        .iter()
        .map(|t| Teacher::load(t, device))
        .collect::<Result<Vec<_>>>()?;

    let mut varmap = VarMap::new();
    let net = build(spec, VarBuilder::from_varmap(&varmap, DType::F32, device))?;
    let mut rng = Rng::new(cfg.seed);
    init::init_varmap(&varmap, &mut rng.fork())?;
    if let Some(w) = &cfg.init_weights {
        varmap.load(w)?;
    }
    let mut adam = Adam::new(
        &varmap,
        AdamConfig {
            lr: cfg.schedule.base_lr,
            ..AdamConfig::default()
        },
    )?;
    let data: Vec<String> = sources.iter().map(|s| s.describe()).collect();
    // The card says how much of each dataset was used; the fingerprint keeps
    // the plain descriptions (and the limit separately), so runs started
    // before the card said this still resume.
    let data_used: Vec<String> = sources
        .iter()
        .zip(&data)
        .map(|(src, d)| match cfg.limit {
            Some(l) if l < src.len() => format!("{d}, first {l} used"),
            _ => d.clone(),
        })
        .collect();
    let fingerprint = format!(
        "{} input {} batch {} base_lr {}{} seed {} split {} augment {} limit {:?} max_steps {:?} data [{}]{}{}{}{}{}",
        spec.id(),
        spec.input_size,
        cfg.batch_size,
        cfg.schedule.base_lr,
        cfg.schedule
            .difference()
            .map(|d| format!(" schedule {d}"))
            .unwrap_or_default(),
        cfg.seed,
        cfg.split,
        // The reference recipe and none print as the boolean they were
        // before the full recipe existed, so those runs still resume.
        match cfg.augment {
            Recipe::Reference => "true".to_string(),
            Recipe::None => "false".to_string(),
            Recipe::Full => recipe_name(cfg),
        },
        cfg.limit,
        cfg.max_steps,
        data.join("; "),
        if teachers.is_empty() {
            String::new()
        } else {
            let t: Vec<&str> = teachers.iter().map(|t| t.describe.as_str()).collect();
            let on = cfg
                .distill_on
                .as_ref()
                .map(|on| format!(" on datasets {on:?}"))
                .unwrap_or_default();
            format!(" teachers [{}]{on}", t.join("; "))
        },
        // Named only when set, so earlier runs still resume.
        if cfg.freeze_batchnorm {
            " batchnorm frozen"
        } else {
            ""
        },
        match cfg.grasp_terms {
            GraspTerms::AllPixels | GraspTerms::Weighted(0.0) => String::new(),
            t => format!(" {t}"),
        },
        if cfg.width_weight == 1.0 {
            String::new()
        } else {
            format!(" width weight {}", cfg.width_weight)
        },
        if cfg.target_style == TargetStyle::REFERENCE {
            String::new()
        } else {
            format!(" targets: {}", cfg.target_style)
        }
    );
    let dropout_seed = rng.next_u64();
    let mut state = RunState {
        epochs_done: 0,
        step: 0,
        rng: rng.state(),
        dropout_rng: dropout_seed,
        best: None,
        history: Vec::new(),
        fingerprint: fingerprint.clone(),
    };
    if cfg.resume {
        let r = checkpoint::load_last(&cfg.out, &mut varmap, device)?;
        if r.state.fingerprint != fingerprint {
            return Err(Error::invalid(format!(
                "cannot resume {}: it was a different run\n  saved: {}\n  now:   {fingerprint}",
                cfg.out.display(),
                r.state.fingerprint
            )));
        }
        adam.load_state(&r.moments, r.state.step)?;
        state = r.state;
        rng = Rng::from_state(state.rng);
    }
    // Started after a resume's weights are in, so a run that gains --ema
    // midway averages from where it is; a resumed average is reloaded.
    let mut average = cfg
        .ema
        .map(|d| WeightAverage::new(&varmap, d))
        .transpose()?;
    if let (Some(avg), true) = (&mut average, cfg.resume) {
        let saved = checkpoint::average_path(&cfg.out.join("last.safetensors"));
        if saved.is_file() {
            avg.load(&saved)?;
        }
    }
    let previous_dropout = dropout_state();
    set_dropout_seed(Some(state.dropout_rng));
    let result = run_epochs(
        cfg,
        sources,
        device,
        &*net,
        &varmap,
        average.as_ref(),
        &mut adam,
        &mut rng,
        &mut state,
        &train_items,
        &val_items,
        data_used,
        &teachers,
    );
    set_dropout_seed(previous_dropout);
    let seconds_per_step = result?;
    Ok(TrainSummary {
        out: cfg.out.clone(),
        epochs_done: state.epochs_done,
        steps: state.step,
        best: state.best,
        history: state.history,
        seconds_per_step,
    })
}

/// `--weights` as the card records it: the file and, when a card lies next
/// to it, that card's `source` (so a chain of fine-tunings stays traceable).
fn describe_init(weights: &std::path::Path) -> String {
    let name = weights.display();
    match crate::model::ModelCard::load_toml(&crate::model::card::card_path(weights)) {
        Ok(card) if !card.source.is_empty() => format!("{name} ({})", card.source),
        _ => name.to_string(),
    }
}

#[allow(clippy::too_many_arguments)]
fn run_epochs(
    cfg: &TrainConfig,
    sources: &[Box<dyn SampleSource>],
    device: &Device,
    net: &dyn GraspNet,
    varmap: &VarMap,
    average: Option<&WeightAverage>,
    adam: &mut Adam,
    rng: &mut Rng,
    state: &mut RunState,
    train_items: &[(usize, usize)],
    val_items: &[Item],
    data: Vec<String>,
    teachers: &[Teacher],
) -> Result<f64> {
    let spec = &cfg.spec;
    let init = cfg.init_weights.as_deref().map(describe_init);
    let mut progress = Progress::new(cfg.progress);
    let mut seconds_per_step = 0.0;
    for epoch in state.epochs_done..cfg.epochs {
        let started = Instant::now();
        progress.start_epoch();
        let lr = cfg.schedule.lr(epoch);
        adam.set_lr(lr);
        let mut order = train_items.to_vec();
        rng.shuffle(&mut order);
        let plan: Vec<Item> = order
            .iter()
            .map(|&(source, index)| {
                let aug = cfg.augment.draw(
                    sources[source].pipeline(),
                    rng,
                    spec.input_size,
                    cfg.deploy_views,
                );
                Item { source, index, aug }
            })
            .collect();
        let mut batches: Vec<&[Item]> = plan.chunks(cfg.batch_size).collect();
        if let Some(m) = cfg.max_steps {
            batches.truncate(m.max(1));
        }
        let steps = batches.len();
        let mut sums = [0f64; 4];
        let mut teacher_sum = 0f64;
        let mut peak_sum = 0f64;
        let step_clock = Instant::now();
        let loss = LossSettings {
            peak: cfg.peak_loss,
            grasp_terms: cfg.grasp_terms,
            width_weight: cfg.width_weight,
        };
        std::thread::scope(|scope| -> Result<()> {
            let (tx, rx) = sync_channel::<Result<Batch>>(1);
            let plan = &batches;
            scope.spawn(move || {
                for b in plan {
                    if tx
                        .send(assemble(
                            sources,
                            b,
                            spec,
                            teachers,
                            cfg.distill_on.as_deref(),
                            loss,
                            cfg.target_style,
                        ))
                        .is_err()
                    {
                        break;
                    }
                }
            });
            for i in 0..steps {
                let batch = rx
                    .recv()
                    .map_err(|_| Error::invalid("batch preparation thread stopped"))??;
                let micro = cfg.micro_batch.unwrap_or(cfg.batch_size);
                let mut step = || train_step(net, adam, &batch, spec, micro, device);
                let parts = if cfg.freeze_batchnorm {
                    with_frozen_statistics(step)?
                } else {
                    step()?
                };
                if let Some(avg) = average {
                    avg.update(varmap)?;
                }
                for (s, p) in sums.iter_mut().zip(parts.terms) {
                    *s += p;
                }
                teacher_sum += parts.teacher;
                peak_sum += parts.peak;
                state.step = adam.step_count();
                let total: f64 =
                    (sums.iter().sum::<f64>() + teacher_sum + peak_sum) / (i + 1) as f64;
                progress.step(epoch + 1, cfg.epochs, i + 1, steps, total, lr);
            }
            Ok(())
        })?;
        seconds_per_step = step_clock.elapsed().as_secs_f64() / steps as f64;
        let val_accuracy = if val_items.is_empty() {
            None
        } else {
            Some(validate(net, sources, val_items, cfg, device)?)
        };
        let m = sums.map(|s| s / steps as f64);
        let record = EpochRecord {
            epoch: epoch + 1,
            step: state.step,
            lr,
            loss_pos: m[0],
            loss_cos: m[1],
            loss_sin: m[2],
            loss_width: m[3],
            loss: m.iter().sum::<f64>() + (teacher_sum + peak_sum) / steps as f64,
            loss_teacher: (!teachers.is_empty()).then(|| teacher_sum / steps as f64),
            loss_peak: cfg.peak_loss.map(|_| peak_sum / steps as f64),
            val_accuracy,
            seconds: started.elapsed().as_secs_f64(),
        };
        progress.end_epoch(&record);
        let score = val_accuracy.unwrap_or(-record.loss);
        let improved = state.best.is_none_or(|(_, b)| score > b);
        if improved {
            state.best = Some((epoch + 1, score));
        }
        state.history.push(record.clone());
        state.epochs_done = epoch + 1;
        state.rng = rng.state();
        state.dropout_rng = dropout_state().unwrap_or(state.dropout_rng);
        let prov = Provenance {
            data: data.clone(),
            split: cfg.split.to_string(),
            epochs: epoch + 1,
            steps: state.step,
            batch_size: cfg.batch_size,
            base_lr: cfg.schedule.base_lr,
            schedule: cfg.schedule.difference(),
            seed: cfg.seed,
            augment: recipe_name(cfg),
            teachers: teachers.iter().map(|t| t.describe.clone()).collect(),
            distill_on: match (&cfg.distill_on, teachers.is_empty()) {
                (Some(on), false) => on.iter().map(|&i| data[i].clone()).collect(),
                _ => Vec::new(),
            },
            input_geometry: input_geometry(cfg),
            init: init.clone(),
            averaged: None,
            peak_loss: cfg.peak_loss.map(|p| p.to_string()),
            grasp_pixel_weight: match cfg.grasp_terms {
                GraspTerms::Weighted(w) if w > 0.0 => Some(w),
                _ => None,
            },
            grasp_terms: (cfg.grasp_terms == GraspTerms::GraspPixelsOnly)
                .then(|| cfg.grasp_terms.to_string()),
            width_weight: (cfg.width_weight != 1.0).then_some(cfg.width_weight),
            targets: (cfg.target_style != TargetStyle::REFERENCE)
                .then(|| cfg.target_style.to_string()),
            batchnorm: cfg.freeze_batchnorm.then(|| {
                "frozen: trained with the running statistics it started from, unchanged".into()
            }),
            val_accuracy,
            train_loss: Some(record.loss),
        };
        checkpoint::save_weights(
            varmap,
            spec,
            &prov,
            &checkpoint::epoch_path(&cfg.out, epoch + 1),
        )?;
        if improved {
            checkpoint::save_weights(varmap, spec, &prov, &cfg.out.join("best.safetensors"))?;
        }
        if let Some(avg) = average {
            let prov = Provenance {
                averaged: cfg.ema.map(|d| {
                    format!("exponential moving average of the weights, decay {d} per step")
                }),
                ..prov.clone()
            };
            for name in [
                checkpoint::epoch_path(&cfg.out, epoch + 1),
                cfg.out.join("last.safetensors"),
            ] {
                checkpoint::save_weights(
                    avg.weights(),
                    spec,
                    &prov,
                    &checkpoint::average_path(&name),
                )?;
            }
        }
        checkpoint::save_last(&cfg.out, varmap, spec, &prov, &adam.state_tensors(), state)?;
        report::write_csv(&cfg.out.join("log.csv"), &state.history)?;
        report::write_plots(&cfg.out, &state.history)?;
    }
    Ok(seconds_per_step)
}

fn assemble(
    sources: &[Box<dyn SampleSource>],
    items: &[Item],
    spec: &crate::model::ModelSpec,
    teachers: &[Teacher],
    distill_on: Option<&[usize]>,
    loss: LossSettings,
    style: TargetStyle,
) -> Result<Batch> {
    let plane = spec.input_size * spec.input_size;
    let mut b = Batch {
        n: items.len(),
        input: Vec::with_capacity(items.len() * spec.in_channels() * plane),
        maps: std::array::from_fn(|_| Vec::with_capacity(items.len() * plane)),
        rects: Vec::with_capacity(items.len()),
        labelled: Vec::with_capacity(items.len()),
        teachers: Vec::with_capacity(teachers.len()),
        loss,
    };
    let mut views = Vec::with_capacity(if teachers.is_empty() { 0 } else { items.len() });
    for it in items {
        let src = &sources[it.source];
        let raw = src.load(it.index)?;
        let p =
            prepare(&raw.frame, &raw.rects, src.pipeline(), spec, it.aug, style).map_err(|e| {
                Error::invalid(format!(
                    "{} sample {} ({}): {e}",
                    src.describe(),
                    it.index,
                    raw.id
                ))
            })?;
        b.input.extend_from_slice(&p.input);
        let t = p.targets;
        for (dst, m) in b.maps.iter_mut().zip([t.pos, t.cos, t.sin, t.width]) {
            dst.extend_from_slice(&m);
        }
        b.rects.push(p.rects);
        b.labelled.push(src.labelled());
        if !teachers.is_empty() {
            views.push(p.view);
        }
    }
    for t in teachers {
        // --distill-on and the teacher's own datasets both have to allow a frame.
        let allows = |on: Option<&[usize]>, s: usize| on.is_none_or(|on| on.contains(&s));
        let covers: Vec<bool> = items
            .iter()
            .map(|it| allows(distill_on, it.source) && allows(t.on.as_deref(), it.source))
            .collect();
        // The teacher runs on the frames it covers only; the rest stay zero.
        let taught: Vec<&crate::image_io::Frame> = views
            .iter()
            .zip(&covers)
            .filter_map(|(v, &c)| c.then_some(v))
            .collect();
        let mut maps: [Vec<f32>; 4] = std::array::from_fn(|_| vec![0f32; items.len() * plane]);
        if !taught.is_empty() {
            let soft = t.soft_targets(&taught, spec.input_size)?;
            // The j-th taught view is batch frame i.
            let frames = covers.iter().enumerate().filter(|(_, &c)| c);
            for (j, (i, _)) in frames.enumerate() {
                for (dst, src) in maps.iter_mut().zip(&soft) {
                    dst[i * plane..(i + 1) * plane]
                        .copy_from_slice(&src[j * plane..(j + 1) * plane]);
                }
            }
        }
        b.teachers.push(SoftTargets {
            maps,
            weight: t.weight,
            covers,
        });
    }
    Ok(b)
}

/// Top-1 rectangle accuracy: the best grasp of each frame is correct when some
/// ground-truth rectangle is within 30° of its angle and overlaps it with IoU > 0.25.
fn validate(
    net: &dyn GraspNet,
    sources: &[Box<dyn SampleSource>],
    items: &[Item],
    cfg: &TrainConfig,
    device: &Device,
) -> Result<f64> {
    let spec = &cfg.spec;
    let s = spec.input_size;
    let post = PostConfig {
        top_k: 1,
        width_scale: spec.width_scale,
        ..PostConfig::default()
    };
    let mut correct = 0usize;
    for chunk in items.chunks(cfg.batch_size) {
        // Validation scores the rectangles, not the maps: any target style.
        let b = assemble(
            sources,
            chunk,
            spec,
            &[],
            None,
            LossSettings::default(),
            TargetStyle::REFERENCE,
        )?;
        let x = Tensor::from_slice(&b.input, (b.n, spec.in_channels(), s, s), device)?;
        let out = net.forward_t(&x, false)?;
        for i in 0..b.n {
            let f = out.frame(i)?;
            let map = |t: &Tensor| -> Result<Map2> {
                Ok(Map2::new(
                    s,
                    s,
                    t.flatten_all()?.to_dtype(DType::F32)?.to_vec1()?,
                ))
            };
            let maps = post_process_maps(
                &map(&f.pos)?,
                &map(&f.cos)?,
                &map(&f.sin)?,
                &map(&f.width)?,
                &post,
            )?;
            let grasps = detect_grasps(&maps, &post)?;
            if grasps.first().is_some_and(|g| matches_any(g, &b.rects[i])) {
                correct += 1;
            }
        }
    }
    Ok(correct as f64 / items.len() as f64)
}

/// The reference rectangle metric ([`crate::eval::match_grasps`], top 1).
fn matches_any(g: &PixelGrasp, gts: &[GraspRect]) -> bool {
    let pred = GraspRect::from_center(g.center_x, g.center_y, g.angle_rad, g.opening_px, g.jaw_px);
    crate::eval::match_grasps(&[pred], gts, 1).success
}

/// The recipe as the card and the resume fingerprint name it; a share of
/// deployment views is named only when there is one, so earlier runs resume.
fn recipe_name(cfg: &TrainConfig) -> String {
    match cfg.deploy_views {
        p if p > 0.0 && cfg.augment == Recipe::Full => format!("full, deploy views {p}"),
        _ => cfg.augment.to_string(),
    }
}

/// What the card says the network was shown.
fn input_geometry(cfg: &TrainConfig) -> String {
    if cfg.augment != Recipe::Full {
        return "cornell: crop of the input size around the grasps; jacquard: whole frame resized"
            .into();
    }
    let placed = "cornell: crop of the input size placed anywhere that keeps the grasps, \
                  rotated, scaled and flipped; jacquard: whole frame resized, then the same";
    if cfg.deploy_views > 0.0 {
        format!(
            "{placed}; a share {} of the views is the deployment view (cornell: centre crop; \
             jacquard: whole frame resized), only flipped",
            cfg.deploy_views
        )
    } else {
        placed.into()
    }
}
