"""``MultiFoEEnv``: one Multi-FoE episode at a time, as a ``gymnasium.Env``."""

from __future__ import annotations

import operator
import os
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from . import _native

OBS_SHAPE = (_native.OBS_SIZE, _native.OBS_SIZE, 3)


def load_tasks(manifest: str | os.PathLike | None) -> _native.Tasks:
    """The shipped task set (``None``), or the manifest at ``manifest`` (as the CLIs' ``--manifest``)."""
    return _native.Tasks.shipped() if manifest is None else _native.Tasks.load(os.fspath(manifest))


def seed_from(np_random: np.random.Generator) -> int:
    """A 64-bit seed for the core's generator, drawn from Gymnasium's ``np_random``."""
    return int(np_random.integers(0, 2**63, dtype=np.int64))


class MultiFoEEnv(gymnasium.Env):
    """The Multi-FoE gaze search (DESIGN.md "Multi-FoE, exactly"; the rules are ``cawm-core``'s).

    - observation: the ``(84, 84, 3)`` uint8 glimpse (HWC, RGB) centred on the gaze cell;
    - action: ``Discrete(81)``, action ``a`` moves the gaze by ``(a % 9 - 4, a // 9 - 4)``
      cells, clipped to the 33x22 grid;
    - reward 1 and ``terminated`` on the saccade whose segment meets the hidden target cell;
      ``truncated`` after 25 steps without it;
    - ``info``: ``task`` (for evaluation: never part of the observation), ``cell`` ``(col, row)``
      and ``step``.

    ``task=None`` draws a new task uniformly for every episode (the paper's setting, no cue);
    ``task=t`` fixes it. ``reset(seed=s)`` seeds the core's generator that draws tasks and start
    cells; ``reset(options={"task": t, "start": (col, row)})`` overrides the draws for one episode.
    ``manifest`` reads a user's task set (TOML, as ``assets/tasks.toml``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, task: int | None = None, manifest: str | os.PathLike | None = None, render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not one of {self.metadata['render_modes']}")
        self.render_mode = render_mode
        self.tasks = load_tasks(manifest)
        self.task = task
        self._env = _native.Env(self.tasks, task)
        self._seeded = False
        self.observation_space = spaces.Box(0, 255, OBS_SHAPE, np.uint8)
        self.action_space = spaces.Discrete(_native.NUM_ACTIONS)

    def _info(self) -> dict[str, Any]:
        return {"task": self._env.task, "cell": self._env.cell, "step": self._env.steps}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._env.seed(seed)
            self._seeded = True
        elif not self._seeded:
            self._env.seed(seed_from(self.np_random))
            self._seeded = True
        options = options or {}
        unknown = set(options) - {"task", "start"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; known: 'task', 'start'")
        task = options.get("task")
        start = options.get("start")
        if task is not None:
            task = operator.index(task)
        if start is not None:
            col, row = start
            start = (operator.index(col), operator.index(row))
        obs = self._env.reset(task, start)
        return obs, self._info()

    def step(self, action):
        obs, reward, terminated, truncated = self._env.step(operator.index(action))
        return obs, reward, terminated, truncated, self._info()

    def render(self):
        """``render_mode="rgb_array"``: the ``(800, 1200, 3)`` scene with the grid, the target, the
        gaze and the scanpath so far (``cawm-scanpath render``'s picture); else ``None``."""
        if self.render_mode == "rgb_array":
            return self._env.render()
        return None

    @property
    def scanpath(self) -> list[tuple[int, int]]:
        """The gaze cells of the current episode so far, start first."""
        return self._env.scanpath
