//! Diagnostic: how fast can the `small` agent learn, supervised, the greedy action toward one
//! task's target from a single glimpse? (Upper bound on what PPO can do with the same steps.)
//!
//! `cargo run --release -p cawm-trainer --example localize_probe -- [TASK] [LR]` prints the loss,
//! the accuracy and the mean |z| and |h| every 25 steps of 128 random cells. Switches (env vars):
//! `NORM=1` standardizes the input, `DIRECT=1` reads the logits from `z` by a fresh linear layer
//! (no LSTM), `HEADH=1` from `h` by a fresh plain-init linear layer. The README's "what was found"
//! list quotes its measurements (27% -> 41% -> 79% after 300 steps).
use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::{Device, Int, Tensor, TensorData};
use cawm_core::assets::TaskSet;
use cawm_core::env::{Action, Cell, OBS_LEN, foveate, hwc_to_chw_f32};
use cawm_core::model::{ModelArch, Preset, START_TOKEN, Variant};
use cawm_core::rng::Rng;
use cawm_trainer::nn::init_agent;

fn main() {
    let task: usize = std::env::args().nth(1).map_or(3, |s| s.parse().unwrap());
    let lr: f64 = std::env::args().nth(2).map_or(3e-4, |s| s.parse().unwrap());
    let set = TaskSet::load(std::path::Path::new("assets/tasks.toml")).unwrap();
    let tasks = set.tasks();
    let t = &tasks[task];
    let device = Device::flex().autodiff();
    device.seed(0);
    let arch = ModelArch::new(Preset::Small, Variant::Byol);
    let mut agent = init_agent(&arch, &device);
    let mut optim = AdamWConfig::new().with_weight_decay(1e-4).init();
    let mut rng = Rng::seed(1);
    let mut head = burn::nn::LinearConfig::new(256, 81).init(&device);
    let mut optim2 = AdamWConfig::new().init();
    let label = |c: Cell| {
        let dx = (t.target.col() as i32 - c.col() as i32).clamp(-4, 4);
        let dy = (t.target.row() as i32 - c.row() as i32).clamp(-4, 4);
        Action::from_offset(dx, dy).unwrap().index() as i64
    };
    let b = 128;
    let mut obs = [0u8; OBS_LEN];
    let start = std::time::Instant::now();
    for step in 0..=300 {
        let mut chw = vec![0f32; b * OBS_LEN];
        let mut ys = vec![0i64; b];
        for i in 0..b {
            let c = Cell::from_index(rng.below(726) as usize).unwrap();
            foveate(&t.scene, c, &mut obs);
            hwc_to_chw_f32(&obs, &mut chw[i * OBS_LEN..(i + 1) * OBS_LEN]).unwrap();
            ys[i] = label(c);
        }
        if std::env::var("NORM").is_ok() {
            for v in chw.iter_mut() {
                *v = (*v - 0.45) / 0.25;
            }
        }
        let o = Tensor::<5>::from_data(TensorData::new(chw, [b, 1, 3, 84, 84]), &device);
        let prev = Tensor::<2, Int>::full([b, 1], START_TOKEN as i64, &device);
        let starts = Tensor::<2>::ones([b, 1], &device);
        let (out, _) = agent.forward(o, prev, starts, None, None);
        let logits = if std::env::var("DIRECT").is_ok() {
            head.forward(out.z.clone().reshape([b, 256]))
        } else if std::env::var("HEADH").is_ok() {
            head.forward(out.belief.h.clone().reshape([b, 256]))
        } else {
            out.logits.reshape([b, 81])
        };
        let y = Tensor::<1, Int>::from_data(TensorData::new(ys.clone(), [b]), &device);
        let logp = burn::tensor::activation::log_softmax(logits.clone(), 1);
        let nll = -logp.gather(1, y.clone().reshape([b, 1])).mean();
        let pred = logits.argmax(1).reshape([b]);
        let acc: f32 = pred.equal(y).float().mean().into_scalar();
        if step % 25 == 0 {
            let l: f32 = nll.clone().into_scalar();
            let zm: f32 = out.z.clone().abs().mean().into_scalar();
            let hm: f32 = out.belief.h.clone().abs().mean().into_scalar();
            println!(
                "step {step:4} |z| {zm:.3} |h| {hm:.3} nll {l:.3} acc {acc:.3}  {:.0}s",
                start.elapsed().as_secs_f32()
            );
        }
        let g = nll.backward();
        let mut g = g;
        let grads = GradientsParams::from_module(&mut g, &agent);
        agent = optim.step(lr, agent, grads);
        let hg = GradientsParams::from_module(&mut g, &head);
        head = optim2.step(lr, head, hg);
    }
    let _ = agent.valid();
}
