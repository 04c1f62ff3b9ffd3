"""Train Stable-Baselines3 PPO (``CnnPolicy``) on one Multi-FoE task and compare it with the
uniform random policy on the same seeded episodes (an example, not a test: it needs torch and
stable-baselines3, which the package and its test suite do not).

    pip install ./python stable-baselines3      # from the repository root
    python3 python/examples/sb3_ppo.py --task 3 --timesteps 250000 --out runs/sb3-ppo-task3

What it does:

1. ``make_vec_env("multifoe/MultiFoE-T{task}-v0", n_envs)``: SB3's ``DummyVecEnv`` of the
   Gymnasium env (each copy in SB3's ``Monitor``), sub-environment ``i`` seeded ``seed + i``.
   The observation is the ``(84, 84, 3)`` uint8 glimpse; SB3 transposes it to CHW and divides by
   255 itself. ``CnnPolicy`` is SB3's NatureCNN, feed-forward: no memory of earlier glimpses.
2. ``PPO("CnnPolicy", ...)`` for ``--timesteps`` env steps with the Atari-style hyperparameters of
   rl-baselines3-zoo (below), on the CPU, ``torch.set_num_threads(--threads)``.
3. Every ``--eval-every`` steps (and at the end) the policy is evaluated on ``--curve-episodes``
   fixed seeded episodes (sampling actions, ``deterministic=False``): the learning curve.
4. At the end, the trained policy (both ``deterministic=False``, i.e. sampling from the policy, and
   ``deterministic=True``, the argmax) and a uniform random policy play the **same**
   ``--eval-episodes`` episodes: episode ``k`` is ``reset(seed=eval_seed + k)``, so every policy
   starts from the same cell. Success rate with a 95% Wilson interval and mean steps (a failed
   episode counts 25, the truncation) for each.

Writes ``OUT/results.json`` (config, versions, CPU, wall time, fps, the final comparison),
``OUT/curve.csv`` (one row per checkpoint), ``OUT/curve.png`` if matplotlib is installed, and
``OUT/model.zip`` (the trained policy, SB3's format).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import pathlib
import platform
import sys
import time

import gymnasium
import numpy as np
import stable_baselines3
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

import multifoe

MAX_STEPS = multifoe.MAX_STEPS  # 25: an episode without the target is truncated after 25 saccades


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95% Wilson score interval of a binomial proportion ``successes / n``."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def evaluate(act, task: int, n_episodes: int, seed: int) -> dict:
    """Play ``n_episodes`` episodes of task ``task``, episode ``k`` reset with ``seed + k``, all
    at once (``act`` gets the observations of the running episodes as one ``(m, 84, 84, 3)``
    batch and returns ``m`` actions). Success rate, its Wilson interval and mean steps."""
    envs = [gymnasium.make(f"multifoe/MultiFoE-T{task}-v0") for _ in range(n_episodes)]
    obs = np.stack([env.reset(seed=seed + k)[0] for k, env in enumerate(envs)])
    running = np.ones(n_episodes, dtype=bool)
    success = np.zeros(n_episodes, dtype=bool)
    steps = np.zeros(n_episodes, dtype=np.int64)
    while running.any():
        idx = np.flatnonzero(running)
        actions = act(obs[idx])
        for i, a in zip(idx, actions):
            o, reward, terminated, truncated, info = envs[i].step(int(a))
            obs[i] = o
            steps[i] = info["step"]
            if terminated or truncated:
                running[i] = False
                success[i] = bool(terminated and reward > 0)
    for env in envs:
        env.close()
    k = int(success.sum())
    lo, hi = wilson(k, n_episodes)
    return {
        "episodes": n_episodes,
        "successes": k,
        "success": k / n_episodes,
        "success_ci95_wilson": [lo, hi],
        "mean_steps": float(steps.mean()),
        "mean_steps_of_successes": float(steps[success].mean()) if k else None,
    }


def trained(model: PPO, deterministic: bool):
    return lambda obs: model.predict(obs, deterministic=deterministic)[0]


def uniform_random(seed: int):
    rng = np.random.default_rng(seed)
    return lambda obs: rng.integers(0, multifoe.NUM_ACTIONS, size=len(obs))


class Curve(BaseCallback):
    """Evaluates the policy every ``every`` env steps on the same seeded episodes; also records
    the success rate of the last 100 training episodes (SB3's ``Monitor``: reward 1 = success)."""

    def __init__(self, task: int, every: int, episodes: int, seed: int, t0: float):
        super().__init__()
        self.task, self.every, self.episodes, self.seed, self.t0 = task, every, episodes, seed, t0
        self.rows: list[dict] = []
        self.next_at = 0
        self.eval_seconds = 0.0
        self.train_episodes = 0

    def checkpoint(self) -> None:
        t = time.perf_counter()
        r = evaluate(trained(self.model, False), self.task, self.episodes, self.seed)
        self.eval_seconds += time.perf_counter() - t
        buf = self.model.ep_info_buffer
        row = {
            "timesteps": self.num_timesteps,
            "train_episodes": self.train_episodes,
            "eval_success": r["success"],
            "eval_ci_lo": r["success_ci95_wilson"][0],
            "eval_ci_hi": r["success_ci95_wilson"][1],
            "eval_mean_steps": r["mean_steps"],
            "train_success_last100": float(np.mean([e["r"] for e in buf])) if buf else float("nan"),
            "wall_s": time.perf_counter() - self.t0,
        }
        self.rows.append(row)
        print(
            f"  {row['timesteps']:>8} steps  {row['train_episodes']:>6} episodes  eval success "
            f"{row['eval_success']:.3f} [{row['eval_ci_lo']:.3f}, {row['eval_ci_hi']:.3f}]  "
            f"steps {row['eval_mean_steps']:5.2f}  train(last 100) {row['train_success_last100']:.3f}  "
            f"{row['wall_s']:7.0f} s",
            flush=True,
        )

    def _on_step(self) -> bool:
        self.train_episodes += int(np.sum(self.locals["dones"]))
        if self.num_timesteps >= self.next_at:
            self.checkpoint()
            self.next_at += self.every
        return True


def cpu_name() -> str:
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", type=int, default=3, help="the task (0..19): env multifoe/MultiFoE-T{task}-v0")
    p.add_argument("--timesteps", type=int, default=250_000, help="training budget in env steps (all copies together)")
    p.add_argument("--seed", type=int, default=0, help="seeds the vector env (copy i: seed + i), SB3 and torch")
    p.add_argument("--n-envs", type=int, default=8, help="env copies in SB3's DummyVecEnv")
    p.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    p.add_argument("--eval-episodes", type=int, default=1000, help="final comparison: episodes per policy")
    p.add_argument("--eval-seed", type=int, default=1_000_000, help="final episode k is reset(seed=eval_seed + k)")
    p.add_argument("--eval-every", type=int, default=10_000, help="learning-curve checkpoint every N env steps")
    p.add_argument("--curve-episodes", type=int, default=100, help="episodes per learning-curve checkpoint")
    p.add_argument("--out", type=pathlib.Path, default=pathlib.Path("runs/sb3-ppo"), help="output folder")
    args = p.parse_args()

    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    env_id = f"multifoe/MultiFoE-T{args.task}-v0"
    # Learning-curve episodes are seeded apart from the final ones (eval_seed + 10^6 + k).
    curve_seed = args.eval_seed + 1_000_000

    venv = make_vec_env(env_id, n_envs=args.n_envs, seed=args.seed)
    # rl-baselines3-zoo's Atari PPO hyperparameters (constant learning rate and clip range).
    hyper = dict(n_steps=128, batch_size=256, n_epochs=4, learning_rate=2.5e-4, clip_range=0.1,
                 ent_coef=0.01, vf_coef=0.5, gamma=0.99, gae_lambda=0.95, max_grad_norm=0.5)
    model = PPO("CnnPolicy", venv, seed=args.seed, device="cpu", verbose=0, **hyper)

    print(f"{env_id}: SB3 {stable_baselines3.__version__} PPO CnnPolicy, torch {torch.__version__} "
          f"({args.threads} thread(s)), {args.n_envs} envs, {args.timesteps} steps; CPU: {cpu_name()}", flush=True)
    t0 = time.perf_counter()
    curve = Curve(args.task, args.eval_every, args.curve_episodes, curve_seed, t0)
    model.learn(total_timesteps=args.timesteps, callback=curve)
    if curve.rows[-1]["timesteps"] != model.num_timesteps:
        curve.checkpoint()  # at the end of the budget
    wall = time.perf_counter() - t0
    train_seconds = wall - curve.eval_seconds
    model.save(args.out / "model.zip")

    print(f"final comparison on {args.eval_episodes} seeded episodes (episode k: reset(seed={args.eval_seed} + k))", flush=True)
    final = {
        "ppo_sample": evaluate(trained(model, False), args.task, args.eval_episodes, args.eval_seed),
        "ppo_argmax": evaluate(trained(model, True), args.task, args.eval_episodes, args.eval_seed),
        "random": evaluate(uniform_random(args.seed), args.task, args.eval_episodes, args.eval_seed),
    }
    for name, r in final.items():
        lo, hi = r["success_ci95_wilson"]
        print(f"  {name:<11} success {r['success']:.3f} (95% CI {lo:.3f}-{hi:.3f}, {r['successes']}/{r['episodes']})  "
              f"mean steps {r['mean_steps']:.2f}")

    with open(args.out / "curve.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(curve.rows[0]))
        w.writeheader()
        w.writerows(curve.rows)
    results = {
        "command": "python3 " + " ".join([sys.argv[0]] + sys.argv[1:]),
        "env_id": env_id,
        "task": args.task,
        "timesteps": model.num_timesteps,
        "train_episodes": curve.train_episodes,
        "seed": args.seed,
        "n_envs": args.n_envs,
        "policy": "CnnPolicy (SB3 NatureCNN, feed-forward)",
        "hyperparameters": hyper,
        "final_eval": {
            "episodes": args.eval_episodes,
            "seeds": f"episode k: reset(seed={args.eval_seed} + k), the same for every policy",
            "steps_note": "mean_steps counts a failed (truncated) episode as 25",
            "ppo_sample": "deterministic=False (actions sampled from the policy)",
            "ppo_argmax": "deterministic=True (the most likely action)",
            **final,
        },
        "curve": {"every_timesteps": args.eval_every, "episodes": args.curve_episodes,
                  "seeds": f"reset(seed={curve_seed} + k)", "policy": "deterministic=False"},
        "wall_s": wall,
        "train_s_without_curve_evals": train_seconds,
        "fps": model.num_timesteps / train_seconds,
        "threads": args.threads,
        "cpu": cpu_name(),
        "cores_visible": os.cpu_count(),
        "versions": {"python": platform.python_version(), "torch": torch.__version__,
                     "stable_baselines3": stable_baselines3.__version__, "gymnasium": gymnasium.__version__,
                     "numpy": np.__version__},
    }
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    print(f"wall {wall:.0f} s ({train_seconds:.0f} s training, {results['fps']:.0f} env steps/s); wrote {args.out}/")

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    x = [r["timesteps"] for r in curve.rows]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(x, [r["eval_success"] for r in curve.rows], marker="o", label="PPO (sampled), eval")
    ax.fill_between(x, [r["eval_ci_lo"] for r in curve.rows], [r["eval_ci_hi"] for r in curve.rows], alpha=0.2)
    ax.axhline(final["random"]["success"], color="gray", ls="--", label="uniform random")
    ax.set(xlabel="env steps", ylabel="success", ylim=(0, 1), title=f"SB3 PPO CnnPolicy, task {args.task}")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out / "curve.png", dpi=120)


if __name__ == "__main__":
    main()
