"""MultiFoEEnv: Gymnasium's checker, the core's rules, seeding, options, bad input."""

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import multifoe


def test_check_env_passes_without_warnings():
    for env_id in ["multifoe/MultiFoE-v0", "multifoe/MultiFoE-T7-v0"]:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_env(gymnasium.make(env_id).unwrapped)


def test_registered_ids_make_the_right_env():
    env = gymnasium.make("multifoe/MultiFoE-T3-v0")
    _, info = env.reset(seed=0)
    assert info["task"] == 3
    assert env.observation_space == gymnasium.spaces.Box(0, 255, (84, 84, 3), np.uint8)
    assert env.action_space == gymnasium.spaces.Discrete(81)
    tasks = set()
    env = gymnasium.make("multifoe/MultiFoE-v0")
    env.reset(seed=1)
    for _ in range(60):
        tasks.add(env.reset()[1]["task"])
    assert len(tasks) > 10, "a new uniformly drawn task per episode"


def rollout(env, seed, steps=200):
    rng = np.random.default_rng(99)
    obs, info = env.reset(seed=seed)
    out = [(obs.copy(), info)]
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(int(rng.integers(81)))
        out.append((obs.copy(), r, term, trunc, info))
        if term or trunc:
            obs, info = env.reset()
            out.append((obs.copy(), info))
    return out


def same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert np.array_equal(x[0], y[0]) and x[1:] == y[1:]


def test_same_seed_same_episodes_and_other_seed_others():
    env = multifoe.MultiFoEEnv()
    first = rollout(env, 5)
    same(first, rollout(multifoe.MultiFoEEnv(), 5))
    other = rollout(env, 6)
    assert any(x[1] != y[1] for x, y in zip(first, other) if len(x) == 2 and len(y) == 2)


def test_rules_follow_the_core():
    env = multifoe.MultiFoEEnv()
    tx, ty = env.tasks.targets[4]
    start = (max(tx - 4, 0), ty)
    obs, info = env.reset(seed=0, options={"task": 4, "start": start})
    assert info == {"task": 4, "cell": start, "step": 0}
    scene = env.tasks.scene(4)
    # The glimpse: top-left = floor of the cell centre - 42, zero outside the scene.
    col, row = start
    x0, y0 = (2 * col + 1) * 1200 // 66 - 42, (2 * row + 1) * 800 // 44 - 42
    want = np.zeros((84, 84, 3), np.uint8)
    ys, xs = slice(max(y0, 0), min(y0 + 84, 800)), slice(max(x0, 0), min(x0 + 84, 1200))
    want[ys.start - y0 : ys.stop - y0, xs.start - x0 : xs.stop - x0] = scene[ys, xs]
    assert np.array_equal(obs, want)
    # (dx, dy) = (tx - col, 0) lands on the target: reward 1, terminated.
    a = (tx - col + 4) + 9 * 4
    obs, r, term, trunc, info = env.step(a)
    assert (r, term, trunc) == (1.0, True, False)
    assert info == {"task": 4, "cell": (tx, ty), "step": 1}
    with pytest.raises(ValueError, match="already ended"):
        env.step(40)


def test_budget_truncates_after_25_steps():
    env = multifoe.MultiFoEEnv(task=0)
    tx, ty = env.tasks.targets[0]
    far = (0 if tx > 16 else 32, 0 if ty > 10 else 21)
    env.reset(seed=0, options={"start": far})
    for i in range(1, 26):
        _, r, term, trunc, info = env.step(40)
        assert r == 0.0 and not term and trunc == (i == 25) and info["step"] == i
    assert env.scanpath == [far] * 26


def test_bad_input_raises_with_the_core_message():
    env = multifoe.MultiFoEEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action index 81 is out of range \(0..81\)"):
        env.step(81)
    with pytest.raises(ValueError, match=r"action index -1 is out of range"):
        env.step(-1)
    with pytest.raises(TypeError):
        env.step(1.5)
    with pytest.raises(ValueError, match=r"task 20 is out of range \(0..20\)"):
        multifoe.MultiFoEEnv(task=20)
    with pytest.raises(ValueError, match=r"task 20 is out of range"):
        env.reset(options={"task": 20})
    with pytest.raises(ValueError, match=r"cell \(33, 0\) is off the 33x22 grid"):
        env.reset(options={"start": (33, 0)})
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"cue": 1})
    # The env is still usable after every refused input.
    env.reset(seed=0)
    env.step(40)


def test_user_manifest(tmp_path):
    from conftest import REPO

    scene = (REPO / "assets" / "scenes" / "scene_03.jpg").resolve()
    (tmp_path / "tasks.toml").write_text(
        f'version = 1\n[[task]]\nname = "mine"\nscene = "{scene}"\ntarget = {{ col = 2, row = 3 }}\n'
    )
    env = multifoe.MultiFoEEnv(manifest=tmp_path / "tasks.toml")
    _, info = env.reset(seed=0)
    assert env.tasks.names == ["mine"] and env.tasks.targets == [(2, 3)] and info["task"] == 0
    shipped = multifoe.MultiFoEEnv(task=3)
    a, _ = env.reset(seed=0, options={"start": (9, 9)})
    b, _ = shipped.reset(seed=0, options={"start": (9, 9)})
    assert np.array_equal(a, b)
    (tmp_path / "bad.toml").write_text("version = 1\n[[task]]\nscene = \"nope.png\"\ntarget = { col = 2, row = 3 }\n")
    with pytest.raises(ValueError, match=r"nope.png: cannot read"):
        multifoe.MultiFoEEnv(manifest=tmp_path / "bad.toml")
