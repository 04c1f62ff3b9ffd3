"""Multi-FoE for Python: the gaze-search benchmark of Context-Aware World Models.

The rules, the network and the weight format live once, in the Rust crate ``cawm-core``; this
package binds them (``multifoe._native``) and wraps them in Gymnasium's classes:

- :class:`MultiFoEEnv`, a ``gymnasium.Env`` (ids ``multifoe/MultiFoE-v0`` and
  ``multifoe/MultiFoE-T{0..19}-v0``);
- :class:`VectorEnv`, a native ``gymnasium.vector.VectorEnv`` (next-step autoreset);
- :class:`Agent`, the core's inference on a file written by ``cawm-export``;
- :class:`Tasks`, the shipped task set (compiled into the module) or a user's manifest.
"""

from __future__ import annotations

import gymnasium

from . import _native
from ._native import Agent, Tasks
from .env import MultiFoEEnv
from .vector import VectorEnv

__all__ = ["Agent", "MultiFoEEnv", "Tasks", "VectorEnv", "NUM_ACTIONS", "MAX_STEPS", "action_offset", "replay"]

NUM_ACTIONS: int = _native.NUM_ACTIONS
MAX_STEPS: int = _native.MAX_STEPS


def action_offset(action: int) -> tuple[int, int]:
    """The saccade ``(dx, dy)`` of action ``action``: ``(a % 9 - 4, a // 9 - 4)``; 40 is ``(0, 0)``."""
    a = int(action)
    if not 0 <= a < NUM_ACTIONS:
        raise ValueError(f"action index {a} is out of range (0..81)")
    return a % 9 - 4, a // 9 - 4


def replay(task: int, start: tuple[int, int], actions, manifest=None) -> list[dict]:
    """The per-step records of ``cawm-scanpath replay`` (``cawm-train replay``) for the scanpath
    ``start`` ``(col, row)`` + ``actions`` (indices 0..81) on task ``task``: one dict per step,
    step 0 the start, with ``task``, ``step``, ``col``, ``row``, ``reward``, ``terminated``,
    ``truncated``. Saccades after the episode ended are not played. ``manifest``: a user's task set."""
    from .env import load_tasks

    return load_tasks(manifest).replay(int(task), tuple(start), [int(a) for a in actions])


def _register() -> None:
    gymnasium.register(id="multifoe/MultiFoE-v0", entry_point="multifoe.env:MultiFoEEnv")
    for t in range(20):
        gymnasium.register(
            id=f"multifoe/MultiFoE-T{t}-v0",
            entry_point="multifoe.env:MultiFoEEnv",
            kwargs={"task": t},
        )


_register()
