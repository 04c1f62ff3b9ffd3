#!/usr/bin/env python3
"""The trainer's PPO + BYOL minibatch step for `small` / `byol`, in PyTorch, timed.

A side-by-side reference for `cargo bench -p cawm-trainer --bench update`
(`small/ppo_byol_minibatch_128_steps`, which times `cawm_trainer::train::train_step`): the same
network, the same shapes, the same losses and the same order of operations, written the way
CleanRL writes a PPO script. One step is

    forward   encoder (Nature-DQN convs, fc, ReLU, layer norm) on [8 * 16] glimpses
              -> [z, e(a_{t-1})] -> closed-loop fused LSTM, 16 steps, state reset at episode starts
              -> actor (full + factored dx / dy terms) and critic
              -> open-loop LSTM, K = 8 steps from every (h_t, c_t), predictor MLP
    losses    PPO (clipped surrogate, clipped value, entropy; advantages normalized)
              + wm_coef * BYOL-Explore loss + shortcut_coef * shortcut cross-entropy
    update    backward, global-norm gradient clip, AdamW, EMA of the target encoder

The inputs are random (a synthetic batch laid out as `rollout::build_batch` lays out real
episodes): the timing is the point, not the numbers. `scripts/torch-bench.sh` runs this next
to the Rust bench and prints the ratio table.

    python3 scripts/torch-reference.py --threads 2 [--warmup 5] [--steps 30] [--json]

Only torch and numpy are needed (`pip install torch numpy`).
"""

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))
from cpuinfo import cpu_model  # noqa: E402  (scripts/cpuinfo.py)

# --- The architecture: `ModelArch::new(Preset::Small, Variant::Byol)` (core/src/model/arch.rs) ---
OBS_CHANNELS, OBS_SIZE = 3, 84  # core/src/env: OBS_CHANNELS, OBS_SIZE
NUM_ACTIONS = 81  # core/src/env/action.rs: NUM_ACTIONS = ACTION_SIDE * ACTION_SIDE
ACTION_SIDE = 9  # core/src/env/action.rs: ACTION_SIDE
START_TOKEN = NUM_ACTIONS  # arch.rs: START_TOKEN, the extra embedding row
MAX_STEPS = 25  # core/src/env/episode.rs: MAX_STEPS (the synthetic episodes' length)
# arch.rs NATURE_CONVS: (in, out, kernel, stride), padding 0, each followed by ReLU.
NATURE_CONVS = [(OBS_CHANNELS, 32, 8, 4), (32, 64, 4, 2), (64, 64, 3, 1)]
FEATURE_DIM = 256  # arch.rs, Preset::Small: EncoderArch::Conv { feature_dim: 256 }
ACTION_EMBED_DIM = 128  # arch.rs, Preset::Small: action_embed_dim
HIDDEN = 256  # arch.rs, Preset::Small: lstm.hidden (= open_loop.hidden)
PREDICTOR_HIDDEN = 256  # arch.rs, Preset::Small: predictor_hidden
HORIZON = 8  # arch.rs, Preset::Small: horizon K
CONTEXT_DIM = 0  # arch.rs: context_dim is 0 for Variant::Byol
LAYER_NORM_EPS = 1e-5  # arch.rs: LAYER_NORM_EPS
FORGET_BIAS = 1.0  # trainer/src/nn/lstm.rs: FusedLstmConfig::forget_bias default

# --- The hyper-parameters: `TrainConfig::new(Preset::Small, Variant::Byol)` (trainer/src/config.rs) ---
SEQ_LEN = 16  # seq_len
MINIBATCH_STEPS = 128  # minibatch_steps; the bench's batch is minibatch_steps / seq_len sequences
NUM_SEQS = MINIBATCH_STEPS // SEQ_LEN  # trainer/benches/update.rs: per_mb = 8
LEARNING_RATE = 1e-3  # learning_rate
WEIGHT_DECAY = 1e-4  # weight_decay
CLIP_COEF = 0.2  # clip_coef
CLIP_VLOSS = True  # clip_vloss
VF_COEF = 0.5  # vf_coef
ENT_COEF = 0.01  # ent_coef
NORM_ADV = True  # norm_adv
MAX_GRAD_NORM = 0.5  # max_grad_norm
WM_COEF = 0.1  # wm_coef
SHORTCUT_COEF = 0.5  # shortcut_coef (the bench passes no replayed batch: `train_step(.., None, ..)`)
TARGET_EMA = 0.99  # target_ema
# burn's AdamWConfig defaults (burn-optim 0.22 adamw.rs), which `fresh_learner` keeps: torch's
# default epsilon is 1e-8, burn's 1e-5.
ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-5


def relu_init(layer):
    """He init (trainer/src/nn/encoder.rs `relu_init`: Kaiming normal, gain sqrt 2, fan-in)."""
    nn.init.kaiming_normal_(layer.weight, nonlinearity="relu")
    return layer


class Encoder(nn.Module):
    """Conv + ReLU x3, flatten (C, H, W order), linear, ReLU, layer norm (nn/encoder.rs)."""

    def __init__(self):
        super().__init__()
        self.conv = nn.ModuleList(relu_init(nn.Conv2d(i, o, k, stride=s)) for i, o, k, s in NATURE_CONVS)
        side = OBS_SIZE
        for _, _, k, s in NATURE_CONVS:
            side = (side - k) // s + 1
        self.flat_dim = NATURE_CONVS[-1][1] * side * side  # 64 * 7 * 7 = 3136
        self.fc = relu_init(nn.Linear(self.flat_dim, FEATURE_DIM))
        self.norm = nn.LayerNorm(FEATURE_DIM, eps=LAYER_NORM_EPS)

    def forward(self, obs):  # [N, 3, 84, 84] -> [N, FEATURE_DIM]
        x = obs
        for conv in self.conv:
            x = F.relu(conv(x))
        return self.norm(F.relu(self.fc(x.flatten(1))))


class FusedLstm(nn.Module):
    """The trainer's fused cell (nn/lstm.rs): gates i, f, g, o; weights input-major.

    One input projection `x @ w_ih + b` per sequence, then one recurrent matmul per step,
    exactly as `FusedLstm::forward_sequence` / `step_projected` (not torch.nn.LSTM).
    """

    def __init__(self, d_input, d_hidden):
        super().__init__()
        k = 1.0 / d_hidden**0.5
        self.d_hidden = d_hidden
        self.w_ih = nn.Parameter(torch.empty(d_input, 4 * d_hidden).uniform_(-k, k))
        self.w_hh = nn.Parameter(torch.empty(d_hidden, 4 * d_hidden).uniform_(-k, k))
        b = torch.zeros(4 * d_hidden)
        b[d_hidden : 2 * d_hidden] = FORGET_BIAS
        self.b = nn.Parameter(b)

    def step_projected(self, gates_x, h, c):
        n = self.d_hidden
        gates = gates_x + h @ self.w_hh
        i = torch.sigmoid(gates[:, 0:n])
        f = torch.sigmoid(gates[:, n : 2 * n])
        g = torch.tanh(gates[:, 2 * n : 3 * n])
        o = torch.sigmoid(gates[:, 3 * n : 4 * n])
        c = f * c + i * g
        h = o * torch.tanh(c)
        return h, c

    def forward_sequence(self, x, episode_start, h, c):
        batch, seq, d_input = x.shape
        proj = (x.reshape(batch * seq, d_input) @ self.w_ih + self.b).reshape(batch, seq, -1)
        keep = 1.0 - episode_start  # [batch, seq]
        hs, cs = [], []
        for t in range(seq):
            k = keep[:, t : t + 1]
            h, c = h * k, c * k  # reset before the step where an episode starts
            h, c = self.step_projected(proj[:, t], h, c)
            hs.append(h)
            cs.append(c)
        return torch.stack(hs, 1), torch.stack(cs, 1)


def shift_earlier(x, n):
    """`out[:, t] = x[:, t + n]`, zeros at the end (nn/world_model.rs `shift_earlier`)."""
    if n == 0:
        return x
    seq = x.shape[1]
    zeros = x.new_zeros((x.shape[0], min(n, seq), *x.shape[2:]))
    if n >= seq:
        return zeros
    return torch.cat([x[:, n:], zeros], 1)


class OpenLoop(nn.Module):
    """The BYOL-Explore open-loop LSTM and predictor (nn/world_model.rs `OpenLoop`)."""

    def __init__(self):
        super().__init__()
        self.lstm = FusedLstm(ACTION_EMBED_DIM, HIDDEN)
        self.fc0 = nn.Linear(HIDDEN, PREDICTOR_HIDDEN)
        self.fc1 = nn.Linear(PREDICTOR_HIDDEN, FEATURE_DIM)

    def forward(self, h_seq, c_seq, action_embeds):  # -> [batch, seq, HORIZON, FEATURE_DIM]
        batch, seq, d_hidden = h_seq.shape
        rows = batch * seq
        proj = action_embeds.reshape(rows, -1) @ self.lstm.w_ih + self.lstm.b
        proj = proj.reshape(batch, seq, -1)
        h, c = h_seq.reshape(rows, d_hidden), c_seq.reshape(rows, d_hidden)
        preds = []
        for k in range(1, HORIZON + 1):
            x = shift_earlier(proj, k - 1).reshape(rows, -1)  # e(a_{t+k-1}) W_ih + b
            h, c = self.lstm.step_projected(x, h, c)
            preds.append(self.fc1(F.relu(self.fc0(h))).reshape(batch, seq, -1))
        return torch.stack(preds, 2)


class Agent(nn.Module):
    """`nn::agent::Agent` for small / byol: encoder, action embedding, two LSTMs, heads."""

    def __init__(self):
        super().__init__()
        self.encoder = Encoder()
        self.action_embed = nn.Embedding(NUM_ACTIONS + 1, ACTION_EMBED_DIM)  # N(0, 1) init
        self.lstm = FusedLstm(FEATURE_DIM + ACTION_EMBED_DIM + CONTEXT_DIM, HIDDEN)
        self.open_loop = OpenLoop()
        k = 1.0 / HIDDEN**0.5  # nn/heads.rs: actor uniform in +-actor_init_scale / sqrt(hidden)
        self.actor = nn.Linear(HIDDEN, NUM_ACTIONS)
        self.actor_col = nn.Linear(HIDDEN, ACTION_SIDE, bias=False)  # dx term
        self.actor_row = nn.Linear(HIDDEN, ACTION_SIDE, bias=False)  # dy term
        for layer in (self.actor, self.actor_col, self.actor_row):
            nn.init.uniform_(layer.weight, -k, k)
        nn.init.zeros_(self.actor.bias)
        self.critic = nn.Linear(HIDDEN, 1)

    def logits(self, b):  # nn/heads.rs `PolicyHeads::logits`
        rows = b.shape[:-1].numel()
        flat = b.reshape(rows, -1)
        col = self.actor_col(flat).reshape(rows, 1, ACTION_SIDE)
        row = self.actor_row(flat).reshape(rows, ACTION_SIDE, 1)
        factored = (col + row).reshape(rows, NUM_ACTIONS)  # a = dy * 9 + dx
        return (self.actor(flat) + factored).reshape(*b.shape[:-1], NUM_ACTIONS)

    def forward(self, obs, prev_actions, episode_start, h0, c0):
        batch, seq = prev_actions.shape
        z = self.encoder(obs.reshape(batch * seq, *obs.shape[2:])).reshape(batch, seq, -1)
        e = self.action_embed(prev_actions)
        x = torch.cat([z, e], 2)
        h_seq, c_seq = self.lstm.forward_sequence(x, episode_start, h0, c0)
        logits = self.logits(h_seq)
        values = self.critic(h_seq).squeeze(2)
        return h_seq, c_seq, logits, values

    def predict(self, h_seq, c_seq, actions):
        return self.open_loop(h_seq, c_seq, self.action_embed(actions))


def masked_mean(x, mask):
    return (x * mask).sum() / mask.sum().clamp_min(1.0)


def ppo_loss(logits, values, actions, old_logprobs, old_values, advantages, returns, mask):
    """trainer/src/ppo.rs `ppo_loss` (CleanRL's ppo_atari_lstm.py objective, masked means)."""
    logp = F.log_softmax(logits, 1)
    p = F.softmax(logp, 1)
    entropy = -(p * logp).sum(1)
    logprob = logp.gather(1, actions.unsqueeze(1)).squeeze(1)
    logratio = logprob - old_logprobs
    ratio = logratio.exp()
    approx_kl = masked_mean((ratio - 1) - logratio, mask).detach()
    clip_frac = masked_mean(((ratio - 1).abs() > CLIP_COEF).float(), mask).detach()
    if NORM_ADV:  # (A - mean) / (std + 1e-8) over the masked steps, std unbiased
        centered = advantages - masked_mean(advantages, mask)
        std = ((centered.square() * mask).sum() / (mask.sum() - 1).clamp_min(1.0)).sqrt()
        advantages = centered / (std + 1e-8)
    pg1 = -advantages * ratio
    pg2 = -advantages * ratio.clamp(1 - CLIP_COEF, 1 + CLIP_COEF)
    policy_loss = masked_mean(torch.max(pg1, pg2), mask)
    unclipped = (values - returns).square()
    if CLIP_VLOSS:
        v_clipped = old_values + (values - old_values).clamp(-CLIP_COEF, CLIP_COEF)
        value_loss = 0.5 * masked_mean(torch.max(unclipped, (v_clipped - returns).square()), mask)
    else:
        value_loss = 0.5 * masked_mean(unclipped, mask)
    entropy = masked_mean(entropy, mask)
    loss = policy_loss - ENT_COEF * entropy + VF_COEF * value_loss
    return loss, policy_loss, value_loss, entropy, approx_kl, clip_frac


def open_loop_targets(z, horizon):  # byol.rs: out[:, t, k-1] = z[:, t + k], detached
    z = z.detach()
    return torch.stack([shift_earlier(z, k) for k in range(1, horizon + 1)], 2)


def normalized_l2(preds, targets):  # byol.rs: || p/|p| - sg(y/|y|) ||^2, norms floored at 1e-6
    def unit(x):
        return x / x.square().sum(3, keepdim=True).sqrt().clamp_min(1e-6)

    return (unit(preds) - unit(targets.detach())).square().sum(3)


def open_loop_valid_mask(episode_start, batch, seq, horizon):  # byol.rs, same loops
    out = np.zeros((batch, seq, horizon), np.float32)
    for b in range(batch):
        for t in range(seq):
            for k in range(1, horizon + 1):
                if t + k >= seq or episode_start[b, t + k]:
                    break
                out[b, t, k - 1] = 1.0
    return out


def synthetic_batch(rng):
    """A `SeqBatch` as `rollout::build_batch` lays out episodes, with random numbers.

    Episodes of MAX_STEPS transitions (MAX_STEPS + 1 observations) cut into chunks of SEQ_LEN
    (`rollout::sequences`: 16 + 10, then padding); every other episode "succeeded", so it has
    shortcut labels. Arrays are numpy (host memory), converted to tensors inside each step as
    the Rust step converts its `Vec`s (`TensorData::new(v.to_vec(), ..)`).
    """
    seqs = []
    episode = 0
    while len(seqs) < NUM_SEQS:
        n, start = MAX_STEPS + 1, 0
        while start < n and len(seqs) < NUM_SEQS:
            seqs.append((episode, start, min(SEQ_LEN, n - start)))
            start += SEQ_LEN
        episode += 1
    b, t = NUM_SEQS, SEQ_LEN
    obs = np.zeros((b, t, OBS_CHANNELS, OBS_SIZE, OBS_SIZE), np.float32)
    prev_actions = np.full((b, t), START_TOKEN, np.int64)
    episode_start = np.ones((b, t), np.float32)  # 1 at padding too
    actions = np.zeros((b, t), np.int64)
    ppo_mask = np.zeros((b, t), np.float32)
    shortcut_actions = np.zeros((b, t), np.int64)
    shortcut_mask = np.zeros((b, t), np.float32)
    wm_starts = np.ones((b, t), bool)
    h0 = np.zeros((b, HIDDEN), np.float32)
    c0 = np.zeros((b, HIDDEN), np.float32)
    acts = rng.integers(0, NUM_ACTIONS, size=(episode, MAX_STEPS))
    for j, (ep, start, length) in enumerate(seqs):
        if start > 0:  # the rollout's recorded state before the chunk
            h0[j] = rng.uniform(-0.5, 0.5, HIDDEN)
            c0[j] = rng.uniform(-1.0, 1.0, HIDDEN)
        obs[j, :length] = rng.random((length, OBS_CHANNELS, OBS_SIZE, OBS_SIZE), np.float32)
        for s in range(length):
            e = start + s
            wm_starts[j, s] = e == 0
            episode_start[j, s] = float(e == 0)
            prev_actions[j, s] = START_TOKEN if e == 0 else acts[ep, e - 1]
            if e < MAX_STEPS:
                actions[j, s] = acts[ep, e]
                ppo_mask[j, s] = 1.0
                if ep % 2 == 0:
                    shortcut_actions[j, s] = rng.integers(0, NUM_ACTIONS)
                    shortcut_mask[j, s] = 1.0
    steps = b * t
    return {
        "obs": obs,
        "prev_actions": prev_actions,
        "episode_start": episode_start,
        "actions": actions,
        "old_logprobs": np.log(rng.uniform(0.005, 0.05, steps)).astype(np.float32),
        "old_values": rng.normal(0.0, 0.1, steps).astype(np.float32),
        "advantages": rng.normal(0.0, 0.1, steps).astype(np.float32),
        "returns": rng.normal(0.0, 0.1, steps).astype(np.float32),
        "ppo_mask": ppo_mask.reshape(steps),
        "shortcut_actions": shortcut_actions.reshape(steps, 1),
        "shortcut_mask": shortcut_mask.reshape(steps),
        "target_z": rng.normal(0.0, 1.0, (b, t, FEATURE_DIM)).astype(np.float32),
        "wm_mask": open_loop_valid_mask(wm_starts, b, t, HORIZON),
        "h0": h0,
        "c0": c0,
    }


def train_step(agent, target, optimizer, batch):
    """One minibatch step, in the order of `cawm_trainer::train::train_step`."""
    tt = {k: torch.tensor(v) for k, v in batch.items()}  # host buffers -> tensors (copies)
    nb, t = tt["prev_actions"].shape
    h_seq, c_seq, logits, values = agent(
        tt["obs"], tt["prev_actions"], tt["episode_start"], tt["h0"], tt["c0"]
    )
    loss_ppo, pg, vl, ent, kl, cf = ppo_loss(
        logits.reshape(nb * t, NUM_ACTIONS),
        values.reshape(nb * t),
        tt["actions"].reshape(nb * t),
        tt["old_logprobs"],
        tt["old_values"],
        tt["advantages"],
        tt["returns"],
        tt["ppo_mask"],
    )
    preds = agent.predict(h_seq, c_seq, tt["actions"])
    byol = normalized_l2(preds, open_loop_targets(tt["target_z"], HORIZON))
    byol = (byol * tt["wm_mask"]).sum() / tt["wm_mask"].sum().clamp_min(1.0)
    loss = loss_ppo + WM_COEF * byol
    # The shortcut cross-entropy (train.rs `shortcut_nll`): log-softmax again, on the labels.
    logp = F.log_softmax(logits.reshape(nb * t, NUM_ACTIONS), 1)
    nll = -(logp.gather(1, tt["shortcut_actions"]).reshape(nb * t) * tt["shortcut_mask"]).sum()
    ce = nll / max(float(batch["shortcut_mask"].sum()), 1.0)
    shortcut = ce.item()
    loss = loss + SHORTCUT_COEF * ce

    optimizer.zero_grad()
    loss.backward()
    grad_norm = nn.utils.clip_grad_norm_(agent.parameters(), MAX_GRAD_NORM)
    optimizer.step()
    with torch.no_grad():  # target <- ema * target + (1 - ema) * online
        for p_t, p in zip(target.parameters(), agent.encoder.parameters()):
            p_t.mul_(TARGET_EMA).add_(p, alpha=1.0 - TARGET_EMA)
    return {
        "policy": pg.item(),
        "value": vl.item(),
        "entropy": ent.item(),
        "approx_kl": kl.item(),
        "clip_frac": cf.item(),
        "byol": byol.item(),
        "grad_norm": float(grad_norm),
        "shortcut": shortcut,
    }


def arch_num_params():
    """`ModelArch::num_params(false)` for small / byol, from the tensor list of arch.rs
    (`for_each_tensor`), plus the trainer-only factored actor terms (2 x [hidden, 9]), which the
    Rust test `module_parameter_counts_match_the_core` (nn/agent.rs) checks against burn's
    module: the count the Rust step trains."""
    n, side = 0, OBS_SIZE
    for i, o, k, s in NATURE_CONVS:
        n += o * i * k * k + o
        side = (side - k) // s + 1
    flat = NATURE_CONVS[-1][1] * side * side
    n += FEATURE_DIM * flat + FEATURE_DIM + 2 * FEATURE_DIM  # encoder.fc, encoder.norm
    n += (NUM_ACTIONS + 1) * ACTION_EMBED_DIM  # wm.action_embed.w
    gates = 4 * HIDDEN
    n += gates * (FEATURE_DIM + ACTION_EMBED_DIM + CONTEXT_DIM) + gates * HIDDEN + gates  # wm.lstm
    n += NUM_ACTIONS * HIDDEN + NUM_ACTIONS + HIDDEN + 1  # policy.actor, policy.critic
    n += gates * ACTION_EMBED_DIM + gates * HIDDEN + gates  # wm.open_loop
    n += PREDICTOR_HIDDEN * HIDDEN + PREDICTOR_HIDDEN + FEATURE_DIM * PREDICTOR_HIDDEN + FEATURE_DIM
    return n, 2 * ACTION_SIDE * HIDDEN


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=2, help="torch.set_num_threads (default 2)")
    ap.add_argument("--warmup", type=int, default=5, help="untimed steps first (default 5)")
    ap.add_argument("--steps", type=int, default=30, help="timed steps (default 30)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="one JSON line on stdout, nothing else")
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    agent = Agent()
    target = Encoder()
    target.load_state_dict(agent.encoder.state_dict())
    target.requires_grad_(False)
    optimizer = torch.optim.AdamW(
        agent.parameters(), lr=LEARNING_RATE, betas=ADAM_BETAS, eps=ADAM_EPS, weight_decay=WEIGHT_DECAY
    )
    batch = synthetic_batch(np.random.default_rng(args.seed))

    n_torch = sum(p.numel() for p in agent.parameters())
    n_arch, n_factored = arch_num_params()
    if n_torch != n_arch + n_factored:
        raise SystemExit(f"parameter count {n_torch} != arch.rs {n_arch} + factored {n_factored}")

    for _ in range(args.warmup):
        metrics = train_step(agent, target, optimizer, batch)
    times = []
    for _ in range(args.steps):
        t0 = time.perf_counter()
        metrics = train_step(agent, target, optimizer, batch)
        times.append((time.perf_counter() - t0) * 1e3)
    if not all(np.isfinite(v) for v in metrics.values()):
        raise SystemExit(f"non-finite metrics: {metrics}")

    out = {
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cpu": cpu_model(),
        "batch": [NUM_SEQS, SEQ_LEN],
        "steps": args.steps,
        "median_ms": statistics.median(times),
        "min_ms": min(times),
        "params_torch": n_torch,
        "params_rust": n_arch + n_factored,
        "last_metrics": metrics,
    }
    if args.json:
        print(json.dumps(out))
        return
    print(f"torch {out['torch']}, {out['threads']} thread(s), {out['cpu']}")
    print(f"parameters: torch {n_torch}, Rust trainer {n_arch + n_factored} "
          f"(arch.rs num_params(false) {n_arch} + factored actor {n_factored})")
    print(f"batch {NUM_SEQS} sequences x {SEQ_LEN} steps; {args.warmup} warm-up + {args.steps} timed steps")
    print(f"ms per step: median {out['median_ms']:.1f}, min {out['min_ms']:.1f}")
    print("last step: " + ", ".join(f"{k} {v:.4g}" for k, v in metrics.items()))


if __name__ == "__main__":
    main()
