"""``VectorEnv``: ``num_envs`` Multi-FoE environments stepped in one native call."""

from __future__ import annotations

import os
from typing import Any, Sequence

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector import VectorEnv as GymVectorEnv
from gymnasium.vector.utils import batch_space

from . import _native
from .env import OBS_SHAPE, load_tasks, seed_from


class VectorEnv(GymVectorEnv):
    """``num_envs`` Multi-FoE environments, stepped in Rust, observations written into one
    preallocated ``(num_envs, 84, 84, 3)`` uint8 array.

    Gymnasium 1.x semantics with ``metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP``: the
    step after a sub-environment's episode ended ignores its action and returns its next
    episode's first observation, reward 0, ``terminated`` and ``truncated`` False.

    Two ways of starting episodes:

    - ``envs_per_task=None`` (default): independent sub-environments. ``reset(seed=s)`` seeds
      sub-environment ``i`` with ``s + i`` (as ``SyncVectorEnv`` does), and sub-environment ``i``
      is then exactly ``MultiFoEEnv`` reset with ``seed=s + i`` and stepped with the same actions.
    - ``envs_per_task=k``: the trainer's rollout rounds (``cawm_core::env::VecEnv``). All
      ``num_envs`` episodes start together; groups of ``k`` consecutive sub-environments share one
      task (drawn uniformly), each with its own start cell. A sub-environment whose episode ended
      waits (``infos["active"]`` False, reward 0, no flags, observation unchanged) until every
      episode of the round has ended; the step after that starts the next round everywhere.

    ``threads`` steps independent sub-environments on that many threads (the GIL released;
    ``None``: one per core, at least 16 sub-environments each; ``1``: the calling thread). Every
    sub-environment is stepped exactly as on one thread, so the numbers do not depend on it. The
    rounds mode always runs on the calling thread.

    ``strips=True`` cuts the scenes of the tasks the environment draws into 33 column strips once,
    at construction (7 MB per scene, 141 MB for the 20 shipped ones, in transparent huge pages
    where Linux allows), so that each glimpse is one contiguous copy: about 1.4-2x faster steps
    when the scenes do not fit in the CPU's cache, the same bytes, in both modes. ``strips=False`` crops the scenes row by row and saves the memory.
    ``strips=None`` (the default) cuts them while they take at most 1 GiB (150 scenes).

    ``infos`` holds arrays (with Gymnasium's ``_key`` masks): ``task``, ``cell`` ``(num_envs, 2)``,
    ``step`` and ``active``. The returned observation array is the same buffer on every call:
    copy it to keep it past the next ``step`` (or pass ``copy=True``).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        task: int | None = None,
        envs_per_task: int | None = None,
        manifest: str | os.PathLike | None = None,
        copy: bool = False,
        threads: int | None = None,
        strips: bool | None = None,
    ):
        self.tasks = load_tasks(manifest)
        self._env = _native.VectorEnv(
            self.tasks, int(num_envs), task, envs_per_task, threads,
            None if strips is None else bool(strips),
        )
        self.num_envs = int(num_envs)
        self.task = task
        self.envs_per_task = envs_per_task
        self.threads = self._env.threads
        self.strips = self._env.strips
        self.copy = copy
        self._seeded = False
        self.single_observation_space = spaces.Box(0, 255, OBS_SHAPE, np.uint8)
        self.single_action_space = spaces.Discrete(_native.NUM_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)

    def _out(self, result):
        obs, rewards, terminated, truncated, task, cell, step, active = result
        mask = np.ones(self.num_envs, dtype=bool)
        infos = {
            "task": task, "_task": mask,
            "cell": cell, "_cell": mask,
            "step": step, "_step": mask,
            "active": active, "_active": mask,
        }
        return (obs.copy() if self.copy else obs), rewards, terminated, truncated, infos

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None):
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}")
        if seed is None:
            # Continue every stream; the first reset seeds from Gymnasium's np_random.
            seeds = [] if self._seeded else [seed_from(self.np_random) + i for i in range(self.num_envs)]
        elif isinstance(seed, (int, np.integer)):
            self._np_random, self._np_random_seed = seeding.np_random(int(seed))
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = [int(s) for s in seed]
        self._seeded = True
        obs, rewards, terminated, truncated, infos = self._out(self._env.reset(seeds))
        return obs, infos

    def step(self, actions):
        a = np.asarray(actions)
        if a.dtype.kind not in "iu":
            raise TypeError(f"actions must be integers (0..81), got an array of dtype {a.dtype}")
        return self._out(self._env.step(np.ascontiguousarray(a, dtype=np.int64).reshape(-1)))
