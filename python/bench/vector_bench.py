"""Steps/s of multifoe.VectorEnv against Gymnasium's SyncVectorEnv of the single env and a
pure-numpy implementation of the same rules, at 1, 16 and 64 envs, from one run (a benchmark
script, not a test). Random actions, observations written every step, next-step autoreset.

    python3 python/bench/vector_bench.py [--seconds 2] [--task T]

`--task T` runs every env on one task (`MultiFoE-T{T}-v0`): one 2.9 MB scene, which stays in
the L3 cache, against the 58 MB of all 20 scenes, which do not; the gap between the two is the
cost of reading the glimpses from memory (see `cargo bench -p cawm-core --bench glimpse`).
`VectorEnv` copies its glimpses from the scenes cut into column strips (the default); the
`no strips` column is the same env with `strips=False` (row-by-row crops of the scenes).
`--envs-per-task K` times the rounds mode instead (`VectorEnv(n, envs_per_task=K)`, always one
thread; n = 16 and 64 only): the `SyncVectorEnv` and numpy columns stay independent envs.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import multifoe


class NumpyMultiFoE:
    """Multi-FoE in vectorized numpy (the reference a Python user would write): glimpses by
    fancy indexing into zero-padded scenes, the exact integer hit test by the separating-axis
    theorem on doubled coordinates, next-step autoreset."""

    def __init__(self, num_envs: int, seed: int = 0, task: int | None = None):
        tasks = multifoe.Tasks.shipped()
        self.n = num_envs
        self.targets = np.array(tasks.targets, np.int64)
        scenes = np.stack([tasks.scene(t) for t in range(len(tasks))])
        self.pad = np.zeros((len(tasks), 800 + 2 * 84, 1200 + 2 * 84, 3), np.uint8)
        self.pad[:, 84:884, 84:1284] = scenes
        self.rng = np.random.default_rng(seed)
        self.ar = np.arange(84)
        self.task = np.zeros(num_envs, np.int64)
        self.col = np.zeros(num_envs, np.int64)
        self.row = np.zeros(num_envs, np.int64)
        self.steps = np.zeros(num_envs, np.int64)
        self.ended = np.zeros(num_envs, bool)
        self.fixed_task = task

    def _obs(self):
        x0 = (2 * self.col + 1) * 1200 // 66 - 42 + 84
        y0 = (2 * self.row + 1) * 800 // 44 - 42 + 84
        ys = y0[:, None, None] + self.ar[None, :, None]
        xs = x0[:, None, None] + self.ar[None, None, :]
        return self.pad[self.task[:, None, None], ys, xs]

    def _reset(self, mask):
        k = int(mask.sum())
        drawn = self.rng.integers(0, len(self.targets), k)
        self.task[mask] = drawn if self.fixed_task is None else self.fixed_task
        cells = self.rng.integers(0, 33 * 22, k)
        self.col[mask], self.row[mask] = cells % 33, cells // 33
        self.steps[mask] = 0
        self.ended[mask] = False

    def reset(self):
        self._reset(np.ones(self.n, bool))
        return self._obs()

    def step(self, actions):
        restart = self.ended.copy()
        dx, dy = actions % 9 - 4, actions // 9 - 4
        nc, nr = np.clip(self.col + dx, 0, 32), np.clip(self.row + dy, 0, 21)
        px, py, qx, qy = 2 * self.col + 1, 2 * self.row + 1, 2 * nc + 1, 2 * nr + 1
        tx, ty = 2 * self.targets[self.task, 0], 2 * self.targets[self.task, 1]
        box = (np.minimum(px, qx) <= tx + 2) & (np.maximum(px, qx) >= tx)
        box &= (np.minimum(py, qy) <= ty + 2) & (np.maximum(py, qy) >= ty)
        ex, ey = qx - px, qy - py
        sides = [ex * (cy - py) - ey * (cx - px) for cx in (tx, tx + 2) for cy in (ty, ty + 2)]
        sides = np.stack(sides)
        hit = box & ~((sides > 0).all(0) | (sides < 0).all(0))
        self.col, self.row = np.where(restart, self.col, nc), np.where(restart, self.row, nr)
        self.steps += ~restart
        term = hit & ~restart
        trunc = ~term & ~restart & (self.steps >= 25)
        self.ended = term | trunc
        if restart.any():
            self._reset(restart)
        return self._obs(), term.astype(np.float64), term, trunc


def check_numpy_rules(trials: int = 3000) -> None:
    """The numpy reference gives the core's rewards, cells and glimpses (else its timing means
    nothing): random tasks, starts and actions, compared with MultiFoEEnv."""
    ref, env = NumpyMultiFoE(1), multifoe.MultiFoEEnv()
    rng = np.random.default_rng(7)
    hits = 0
    for _ in range(trials):
        task, cell, action = int(rng.integers(20)), int(rng.integers(726)), int(rng.integers(81))
        start = (cell % 33, cell // 33)
        if rng.integers(2):  # half near the target, so that hits and grazes are many
            tc, tr = multifoe.Tasks.shipped().targets[task]
            start = (int(np.clip(tc + rng.integers(-5, 6), 0, 32)), int(np.clip(tr + rng.integers(-5, 6), 0, 21)))
        want_obs, _ = env.reset(seed=0, options={"task": task, "start": start})
        ref.task[:], ref.col[:], ref.row[:], ref.steps[:], ref.ended[:] = task, start[0], start[1], 0, False
        assert np.array_equal(ref._obs()[0], want_obs)
        obs, rew, term, _ = ref.step(np.array([action]))
        want_obs, r, t, _, info = env.step(action)
        assert (rew[0], term[0], (ref.col[0], ref.row[0])) == (r, t, info["cell"]), (task, start, action)
        assert np.array_equal(obs[0], want_obs)
        hits += t
    print(f"numpy reference checked against the core on {trials} random saccades ({hits} hits)")


def rate(step, actions, seconds, active_only=False):
    """Env steps per second of `step` over pre-drawn actions, best of 3 windows. With
    `active_only`, a step of a rounds-mode env counts only the sub-environments that moved
    (`infos["active"]`), not those waiting for their round to end."""
    n = actions.shape[1]
    best = 0.0
    for _ in range(3):
        t0, steps = time.perf_counter(), 0
        while time.perf_counter() - t0 < seconds / 3:
            if active_only:
                for a in actions:
                    steps += int(np.count_nonzero(step(a)[4]["active"]))
            else:
                for a in actions:
                    step(a)
                steps += len(actions) * n
        best = max(best, steps / (time.perf_counter() - t0))
    return best


def cpu_name():
    try:
        with open("/proc/cpuinfo") as f:
            return next(l.split(":", 1)[1].strip() for l in f if l.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or "unknown CPU"


def huge_pages_mb():
    """Anonymous memory of this process in transparent huge pages, MB (Linux; else None)."""
    try:
        with open("/proc/self/smaps_rollup") as f:
            kb = next(int(l.split()[1]) for l in f if l.startswith("AnonHugePages:"))
        return kb / 1024
    except (OSError, StopIteration, ValueError):
        return None


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=3.0, help="time per measurement")
    p.add_argument("--task", type=int, default=None, help="one task for every env (default: all 20)")
    p.add_argument("--envs-per-task", type=int, default=None,
                   help="time the rounds mode with groups of K envs (default: independent envs)")
    args = p.parse_args()
    task, k = args.task, args.envs_per_task
    print(f"CPU: {cpu_name()}; Python {platform.python_version()}; numpy {np.__version__}; "
          f"tasks: {'all 20' if task is None else task}; "
          f"{'independent envs' if k is None else f'rounds of {k} envs per task'}")
    check_numpy_rules()
    print(f"{'envs':>5} {'threads':>7} {'VectorEnv':>12} {'1 thread':>12} {'no strips':>12} "
          f"{'SyncVectorEnv':>14} {'numpy':>12} {'vs 1 thr':>8} {'vs no str':>9} {'vs Sync':>8} "
          f"{'vs numpy':>9}")
    for n in (1, 16, 64) if k is None else (16, 64):
        actions = np.random.default_rng(0).integers(0, 81, (256, n))
        vec = multifoe.VectorEnv(n, task=task, envs_per_task=k)  # threads left to the env (one per core, >= 16 envs each)
        vec.reset(seed=0)
        native = rate(vec.step, actions, args.seconds, k is not None)
        one = multifoe.VectorEnv(n, task=task, envs_per_task=k, threads=1)
        one.reset(seed=0)
        single = rate(one.step, actions, args.seconds, k is not None)
        del one
        huge = huge_pages_mb()
        rows = multifoe.VectorEnv(n, task=task, envs_per_task=k, strips=False)
        rows.reset(seed=0)
        cropped = rate(rows.step, actions, args.seconds, k is not None)
        del rows
        sync = SyncVectorEnv([lambda: multifoe.MultiFoEEnv(task=task) for _ in range(n)],
                             autoreset_mode=AutoresetMode.NEXT_STEP, copy=False)
        sync.reset(seed=0)
        synced = rate(sync.step, actions[:32], args.seconds)
        ref = NumpyMultiFoE(n, task=task)
        ref.reset()
        nump = rate(ref.step, actions, args.seconds)
        print(f"{n:>5} {vec.threads:>7} {native:>12,.0f} {single:>12,.0f} {cropped:>12,.0f} "
              f"{synced:>14,.0f} {nump:>12,.0f} {native / single:>7.2f}x {native / cropped:>8.2f}x "
              f"{native / synced:>7.1f}x {native / nump:>8.1f}x")
        del vec
    print("env steps/s (one step of one env = 1), observations written every step, best of 3 windows")
    if huge is not None:
        print(f"memory in transparent huge pages with two strip-cut envs alive: {huge:.0f} MB")


if __name__ == "__main__":
    main()
