//! Diagnostic (labels for measurement only): how well do frozen ImageNet features of one
//! glimpse tell the 20 scenes apart, with the glimpse as is (84) or upsampled to ImageNet's 224?
//!
//! Glimpses at random cells of every scene, split by cell: a fixed random half of the 726 cells
//! gives the fit glimpses, the other half the held-out ones, so no held-out cell was seen in
//! fitting for any scene. Per input side it reports, on the held-out glimpses:
//! - `centroid`: the nearest-centroid probe of `context/probe_acc` (`cawm_trainer::probe`) on
//!   `c_task` (the layer-normed pooled feature, as the world model gets it);
//! - `linear`: a linear softmax classifier on the standardized pooled features, fit with the
//!   scene labels (AdamW, full batch): the ceiling of a linear read-out of a frozen encoder;
//! - the forward time per glimpse (release build; the machine may be shared).
//!
//!
//! With `conv_steps=N` it also trains the `small` preset's context encoder from random init,
//! supervised (a linear head on `c_task`, cross-entropy, AdamW 1e-3, 64 glimpses a step drawn
//! at random fit cells of random scenes) for N steps, and reports its held-out accuracy (the
//! single-glimpse ceiling of that architecture) and the centroid probe of its `c_task`.
//!
//! `cargo run --release -p cawm-trainer --example context_ceiling -- [weights=FILE]
//! [per_scene=60] [sides=84,224] [conv_steps=0]` (weights default:
//! `assets/pretrained/efficientnet-lite0.safetensors` or `$CAWM_EFFICIENTNET`; per_scene
//! glimpses per scene, half fit, half held out).
use std::path::PathBuf;
use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Int, Tensor, TensorData};
use cawm_core::assets::TaskSet;
use cawm_core::env::{Cell, NUM_CELLS, TaskId};
use cawm_core::rng::Rng;
use cawm_trainer::context::{Glimpse, render};
use cawm_trainer::nn::context::context_of;
use cawm_trainer::nn::efficientnet::EfficientNet;
use cawm_trainer::probe::nearest_centroid_accuracy;
use cawm_trainer::rollout::to_vec;

/// The grid's cells in a seeded random order: the first half are fit cells, the rest held out.
fn cell_split(seed: u64) -> Vec<usize> {
    let mut rng = Rng::seed(seed);
    let mut cells: Vec<usize> = (0..NUM_CELLS).collect();
    for i in (1..cells.len()).rev() {
        let j = rng.below(i as u32 + 1) as usize;
        cells.swap(i, j);
    }
    cells
}

/// Fit and held-out glimpses: per scene `per_scene / 2` of each, cells drawn from disjoint
/// halves of the grid.
fn glimpses(scenes: usize, per_scene: usize, seed: u64) -> (Vec<Glimpse>, Vec<Glimpse>) {
    let mut rng = Rng::seed(seed ^ 0x91);
    let cells = cell_split(seed);
    let (fit_cells, test_cells) = cells.split_at(NUM_CELLS / 2);
    let draw = |from: &[usize], rng: &mut Rng| -> Vec<Glimpse> {
        (0..scenes as TaskId)
            .flat_map(|t| {
                (0..per_scene / 2)
                    .map(|_| {
                        let c = from[rng.below(from.len() as u32) as usize];
                        (t, Cell::from_index(c).expect("a cell index"))
                    })
                    .collect::<Vec<_>>()
            })
            .collect()
    };
    let fit = draw(fit_cells, &mut rng);
    let test = draw(test_cells, &mut rng);
    (fit, test)
}

/// Held-out accuracy of a linear softmax classifier on standardized features.
fn linear_probe(
    fit: &[f32],
    fit_y: &[TaskId],
    test: &[f32],
    test_y: &[TaskId],
    dim: usize,
    classes: usize,
) -> f64 {
    let n = fit_y.len();
    let mut mean = vec![0f64; dim];
    let mut sd = vec![0f64; dim];
    for row in fit.chunks_exact(dim) {
        for (m, &v) in mean.iter_mut().zip(row) {
            *m += v as f64 / n as f64;
        }
    }
    for row in fit.chunks_exact(dim) {
        for ((s, &v), m) in sd.iter_mut().zip(row).zip(&mean) {
            *s += (v as f64 - m).powi(2) / n as f64;
        }
    }
    let z = |x: &[f32]| -> Vec<f32> {
        x.chunks_exact(dim)
            .flat_map(|row| {
                row.iter()
                    .zip(&mean)
                    .zip(&sd)
                    .map(|((&v, m), s)| ((v as f64 - m) / (s.sqrt() + 1e-6)) as f32)
                    .collect::<Vec<_>>()
            })
            .collect()
    };
    let device = Device::default().autodiff();
    device.seed(0);
    let x = Tensor::<2>::from_data(TensorData::new(z(fit), [n, dim]), &device);
    let y = Tensor::<1, Int>::from_data(
        TensorData::new(fit_y.iter().map(|&t| t as i64).collect(), [n]),
        &device,
    );
    let mut head = burn::nn::LinearConfig::new(dim, classes).init(&device);
    let mut opt = AdamWConfig::new().with_weight_decay(1e-2).init();
    for _ in 0..300 {
        let logp = log_softmax(head.forward(x.clone()), 1);
        let loss = logp.gather(1, y.clone().reshape([n, 1])).mean().neg();
        let mut grads = loss.backward();
        let g = GradientsParams::from_module(&mut grads, &head);
        head = opt.step(1e-2, head, g);
    }
    let m = test_y.len();
    let xt = Tensor::<2>::from_data(TensorData::new(z(test), [m, dim]), &device);
    let pred = to_vec(head.forward(xt));
    let correct = pred
        .chunks_exact(classes)
        .zip(test_y)
        .filter(|(row, t)| {
            let best = row
                .iter()
                .enumerate()
                .fold((0, f32::MIN), |b, (i, &v)| if v > b.1 { (i, v) } else { b });
            best.0 == **t as usize
        })
        .count();
    correct as f64 / m as f64
}

/// Index of the largest value of each row of `classes`.
fn argmax_rows(x: &[f32], classes: usize) -> Vec<usize> {
    x.chunks_exact(classes)
        .map(|row| {
            row.iter()
                .enumerate()
                .fold((0, f32::MIN), |b, (i, &v)| if v > b.1 { (i, v) } else { b })
                .0
        })
        .collect()
}

/// The `small` context encoder trained with labels on fit cells; held-out accuracy of its
/// head and the centroid probe of its `c_task` on `(fit, test)`.
fn supervised_conv(
    tasks: &[cawm_core::env::Task<'_>],
    fit: &[Glimpse],
    test: &[Glimpse],
    steps: usize,
) -> (f64, f64, f64) {
    use cawm_core::model::{ContextArch, Preset};
    use cawm_trainer::nn::context::ContextEncoder;
    let device = Device::default().autodiff();
    device.seed(3);
    let arch = ContextArch::new(Preset::Small);
    let mut enc = cawm_trainer::nn::init::module(|| ContextEncoder::init(&arch.encoder, &device));
    let mut head = burn::nn::LinearConfig::new(arch.context_dim(), tasks.len()).init(&device);
    let (mut opt_e, mut opt_h) = (AdamWConfig::new().init(), AdamWConfig::new().init());
    let fit_cells: Vec<usize> = cell_split(12)[..NUM_CELLS / 2].to_vec();
    let mut rng = Rng::seed(5);
    let start = Instant::now();
    for _ in 0..steps {
        let batch: Vec<Glimpse> = (0..64)
            .map(|_| {
                let t = rng.below(tasks.len() as u32) as TaskId;
                let c = fit_cells[rng.below(fit_cells.len() as u32) as usize];
                (t, Cell::from_index(c).expect("a cell index"))
            })
            .collect();
        let y: Vec<i64> = batch.iter().map(|g| g.0 as i64).collect();
        let logits = head.forward(context_of(enc.forward(render(&batch, tasks, &device))));
        let y = Tensor::<1, Int>::from_data(TensorData::new(y, [64]), &device);
        let loss = log_softmax(logits, 1)
            .gather(1, y.reshape([64, 1]))
            .mean()
            .neg();
        let mut grads = loss.backward();
        let ge = GradientsParams::from_module(&mut grads, &enc);
        let gh = GradientsParams::from_module(&mut grads, &head);
        enc = opt_e.step(1e-3, enc, ge);
        head = opt_h.step(1e-3, head, gh);
    }
    let secs = start.elapsed().as_secs_f64();
    let plain = Device::default();
    let (enc, head) = (enc.valid(), head.valid());
    let c = |g: &[Glimpse]| -> Vec<f32> {
        g.chunks(64)
            .flat_map(|p| to_vec(context_of(enc.forward(render(p, tasks, &plain)))))
            .collect()
    };
    let (fc, tc) = (c(fit), c(test));
    let dim = arch.context_dim();
    let tx = Tensor::<2>::from_data(TensorData::new(tc.clone(), [test.len(), dim]), &plain);
    let pred = argmax_rows(&to_vec(head.forward(tx)), tasks.len());
    let acc = pred
        .iter()
        .zip(test)
        .filter(|(p, g)| **p == g.0 as usize)
        .count() as f64
        / test.len() as f64;
    let fy: Vec<TaskId> = fit.iter().map(|g| g.0).collect();
    let ty: Vec<TaskId> = test.iter().map(|g| g.0).collect();
    (
        acc,
        nearest_centroid_accuracy(&fc, &fy, &tc, &ty, dim),
        secs,
    )
}

fn main() {
    let mut weights = std::env::var_os("CAWM_EFFICIENTNET")
        .map(PathBuf::from)
        .unwrap_or_else(|| "assets/pretrained/efficientnet-lite0.safetensors".into());
    let (mut per_scene, mut sides, mut conv_steps) = (60usize, vec![84usize, 224], 0usize);
    for kv in std::env::args().skip(1) {
        let (k, v) = kv.split_once('=').expect("KEY=VALUE");
        match k {
            "weights" => weights = v.into(),
            "per_scene" => per_scene = v.parse().expect("per_scene"),
            "sides" => sides = v.split(',').map(|s| s.parse().expect("sides")).collect(),
            "conv_steps" => conv_steps = v.parse().expect("conv_steps"),
            _ => panic!("{k}: expected weights, per_scene, sides or conv_steps"),
        }
    }
    let set = TaskSet::load(std::path::Path::new("assets/tasks.toml")).expect("assets/tasks.toml");
    let tasks = set.tasks();
    let (fit, test) = glimpses(tasks.len(), per_scene, 12);
    let device = Device::default();
    println!(
        "{} scenes, {} fit and {} held-out glimpses (disjoint cells), weights {}",
        tasks.len(),
        fit.len(),
        test.len(),
        weights.display()
    );
    println!("| input side | centroid probe (c_task) | linear probe (labels) | ms per glimpse |");
    println!("|---:|---:|---:|---:|");
    for side in sides {
        let net = EfficientNet::load(&weights, side, false, &device).expect("weights");
        let features = |g: &[Glimpse]| -> (Vec<f32>, Vec<f32>) {
            let (mut raw, mut ctx) = (Vec::new(), Vec::new());
            for piece in g.chunks(32) {
                let p = net.forward(render(piece, &tasks, &device));
                raw.extend(to_vec(p.clone()));
                ctx.extend(to_vec(context_of(p)));
            }
            (raw, ctx)
        };
        let start = Instant::now();
        let (fit_raw, fit_c) = features(&fit);
        let (test_raw, test_c) = features(&test);
        let ms = start.elapsed().as_secs_f64() * 1e3 / (fit.len() + test.len()) as f64;
        let dim = fit_raw.len() / fit.len();
        let fy: Vec<TaskId> = fit.iter().map(|g| g.0).collect();
        let ty: Vec<TaskId> = test.iter().map(|g| g.0).collect();
        let centroid = nearest_centroid_accuracy(&fit_c, &fy, &test_c, &ty, dim);
        let linear = linear_probe(&fit_raw, &fy, &test_raw, &ty, dim, tasks.len());
        println!("| {side} | {centroid:.3} | {linear:.3} | {ms:.1} |");
    }
    if conv_steps > 0 {
        let (acc, centroid, secs) = supervised_conv(&tasks, &fit, &test, conv_steps);
        println!(
            "small conv encoder, random init, supervised {conv_steps} steps x 64 glimpses ({secs:.0} s): \
             held-out head accuracy {acc:.3}, centroid probe of c_task {centroid:.3}"
        );
    }
}
