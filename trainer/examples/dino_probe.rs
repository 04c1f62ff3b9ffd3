//! Diagnostic: does the DINO context module learn to tell the 20 scenes apart, label-free, from
//! groups of random grid crops (one scene per group, as a round's group)? Prints the DINO loss
//! and the context quality (`context/*`: nearest-centroid probe accuracy of `c_task`, NMI of the
//! teacher's prototypes, prototypes in use) every few steps.
//!
//! `cargo run --release -p cawm-trainer --example dino_probe -- [PRESET] [STEPS] [KEY=VALUE ...]`
//! (config overrides as `--set` takes them, e.g. `context_lr=1e-3 dino_num_prototypes=32`).
//!
//! With `supervised` among the arguments the same encoder is instead trained with the true task
//! labels (a linear head, cross-entropy): an upper bound on what one glimpse can tell about the
//! task with this encoder, for diagnosis only (the trainer never does this).
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Int, Tensor, TensorData};
use cawm_core::assets::TaskSet;
use cawm_core::env::{Cell, NUM_CELLS, TaskId};
use cawm_core::model::{ModelArch, Preset, Variant};
use cawm_core::rng::Rng;
use cawm_trainer::config::TrainConfig;
use cawm_trainer::context::{ContextLearner, Glimpse, render};
use cawm_trainer::nn::context::context_of;
use cawm_trainer::nn::ema_update;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let preset = Preset::from_name(args.first().map_or("small", |s| s.as_str())).expect("preset");
    let steps: usize = args.get(1).map_or(400, |s| s.parse().expect("steps"));
    let mut table: toml::Table =
        toml::from_str(&TrainConfig::new(preset, Variant::Cawm).to_toml()).unwrap();
    let supervised = args.iter().any(|a| a == "supervised");
    for kv in args.iter().skip(2).filter(|a| *a != "supervised") {
        let (k, v) = kv.split_once('=').expect("KEY=VALUE");
        let parsed: toml::Table = toml::from_str(&format!("v = {v}")).expect("a TOML value");
        table.insert(k.into(), parsed["v"].clone());
    }
    let cfg = TrainConfig::from_toml(&toml::to_string(&table).unwrap()).expect("config");
    let set = TaskSet::load(std::path::Path::new("assets/tasks.toml")).unwrap();
    let tasks = set.tasks();
    let active: Vec<TaskId> = (0..tasks.len() as TaskId).collect();
    let device = Device::flex().autodiff();
    device.seed(cfg.seed);
    let arch = ModelArch::new(preset, Variant::Cawm);
    let mut learner = ContextLearner::new(&arch, &cfg, tasks.len(), &device);
    let plain = Device::flex();
    let mut rng = Rng::seed(7);
    let report = |l: &ContextLearner, step: usize, loss: f64, secs: f64| {
        let q = l.inference(&cfg).quality(
            &tasks,
            &active,
            cfg.context_probe_starts,
            cfg.eval_seed,
            &plain,
        );
        println!(
            "step {step:5}  loss {loss:.4}  probe_acc {:.3}  nmi {:.3}  prototypes {}  ({secs:.0} s)",
            q.probe_acc.unwrap_or(f64::NAN),
            q.nmi.unwrap_or(f64::NAN),
            q.prototypes_used.unwrap_or(f64::NAN)
        );
    };
    let mut head = burn::nn::LinearConfig::new(arch.context_dim, tasks.len()).init(&device);
    let mut opt_e = AdamWConfig::new().init();
    let mut opt_h = AdamWConfig::new().init();
    let every = (steps / 10).max(1);
    let start = std::time::Instant::now();
    report(&learner, 0, f64::NAN, 0.0);
    let mut sum = 0.0;
    for step in 1..=steps {
        let groups: Vec<Vec<Glimpse>> = (0..cfg.dino_batch_groups)
            .map(|_| {
                let t = active[rng.below(active.len() as u32) as usize];
                (0..cfg.envs_per_task)
                    .map(|_| {
                        (
                            t,
                            Cell::from_index(rng.below(NUM_CELLS as u32) as usize).unwrap(),
                        )
                    })
                    .collect()
            })
            .collect();
        let ContextLearner::Dino(d) = &mut learner else {
            unreachable!()
        };
        d.total_steps = steps as u64;
        if supervised {
            let glimpses: Vec<Glimpse> = groups.iter().flatten().copied().collect();
            let labels: Vec<i64> = glimpses.iter().map(|g| g.0 as i64).collect();
            let n = labels.len();
            let x = render(&glimpses, &tasks, &device);
            let feats = context_of(d.student.encoder.forward(x));
            let logits = head.forward(feats);
            let y = Tensor::<1, Int>::from_data(TensorData::new(labels, [n]), &device);
            let logp = log_softmax(logits, 1);
            let loss = logp.gather(1, y.reshape([n, 1])).mean().neg();
            sum += loss.clone().into_scalar::<f32>() as f64;
            let mut grads = loss.backward();
            let ge = GradientsParams::from_module(&mut grads, &d.student);
            let gh = GradientsParams::from_module(&mut grads, &head);
            d.student = opt_e.step(cfg.context_lr, d.student.clone(), ge);
            head = opt_h.step(cfg.context_lr, head.clone(), gh);
            d.teacher = ema_update(d.teacher.clone(), &d.student, 0.0);
        } else {
            sum += d.step(&groups, &tasks, &cfg, &device);
        }
        if step % every == 0 {
            report(
                &learner,
                step,
                sum / every as f64,
                start.elapsed().as_secs_f64(),
            );
            sum = 0.0;
        }
    }
}
