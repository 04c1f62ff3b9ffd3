"""replay() and render(): cawm-scanpath's records and picture through the package."""

import numpy as np
import pytest

import multifoe


def test_replay_gives_the_cli_records():
    # Task 0's target is (15, 13): two saccades of (+4, 0) from (7, 13) meet it on the second.
    right4 = 4 + 4 + 9 * 4
    steps = multifoe.replay(0, (7, 13), [right4, right4, right4])
    assert [(s["step"], s["col"], s["row"]) for s in steps] == [(0, 7, 13), (1, 11, 13), (2, 15, 13)]
    assert steps[2]["terminated"] and steps[2]["reward"] == 1.0 and not steps[1]["terminated"]
    assert all(s["task"] == 0 for s in steps)


def test_replay_equals_the_env():
    env = multifoe.MultiFoEEnv()
    rng = np.random.default_rng(3)
    for _ in range(20):
        _, info = env.reset(seed=int(rng.integers(1000)))
        start, actions, rewards = info["cell"], [], []
        while True:
            a = int(rng.integers(81))
            _, r, term, trunc, info = env.step(a)
            actions.append(a)
            rewards.append(r)
            if term or trunc:
                break
        steps = multifoe.replay(info["task"], start, actions)
        assert [s["reward"] for s in steps[1:]] == rewards
        assert (steps[-1]["col"], steps[-1]["row"]) == info["cell"]


def test_replay_bad_input():
    with pytest.raises(ValueError, match="task 20 is out of range"):
        multifoe.replay(20, (0, 0), [])
    with pytest.raises(ValueError, match="saccade 1: action index 81"):
        multifoe.replay(0, (0, 0), [40, 81])
    with pytest.raises(ValueError, match="off the 33x22 grid"):
        multifoe.replay(0, (0, 22), [40])


def test_render_rgb_array_draws_over_the_scene():
    env = multifoe.MultiFoEEnv(task=2, render_mode="rgb_array")
    env.reset(seed=0, options={"start": (5, 5)})
    first = env.render()
    assert first.shape == (800, 1200, 3) and first.dtype == np.uint8
    scene = env.tasks.scene(2)
    assert not np.array_equal(first, scene), "grid, target and gaze drawn"
    env.step(4 + 4 + 9 * 4)
    assert not np.array_equal(env.render(), first), "the scanpath grows"
    assert multifoe.MultiFoEEnv().render() is None
