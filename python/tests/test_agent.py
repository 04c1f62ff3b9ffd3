"""Agent: the core's decisions on the golden vectors of core/tests/golden, and bad files."""

import numpy as np
import pytest
from conftest import GOLDEN, read_safetensors

import multifoe

# cawm_export::golden::GOLDEN_NOISE_SEED: the noise variant's episodes draw from one Rng.
GOLDEN_NOISE_SEED = 2026

GOLDEN_FILES = sorted(GOLDEN.glob("*.golden.safetensors"))


def test_every_variant_and_precision_has_golden_vectors():
    seen = set()
    for path in GOLDEN_FILES:
        agent = multifoe.Agent(GOLDEN / read_safetensors(path)[1]["weights"])
        seen.add((agent.variant, agent.precision))
    assert seen == {(v, p) for v in ["cawm", "byol", "oracle", "noise"] for p in ["f32", "f16", "q8"]}


@pytest.mark.parametrize("path", GOLDEN_FILES, ids=lambda p: p.name)
def test_golden_actions_and_logits(path):
    g, meta = read_safetensors(path)
    agent = multifoe.Agent(str(GOLDEN / meta["weights"]), seed=GOLDEN_NOISE_SEED)
    assert agent.precision == meta["precision"]
    obs = g["obs"].reshape(-1, 84, 84, 3)
    starts = g["episode_start"].reshape(-1)
    tasks = g["task"].reshape(-1) if "task" in g else np.zeros(len(starts), np.int32)
    want_actions = g["actions"].reshape(-1)
    want_logits = g["logits"].reshape(-1, 81)
    for i in range(len(starts)):
        if starts[i]:
            agent.begin_episode(obs[i], task=int(tasks[i]))
        action = agent.step(obs[i])
        logits = agent.logits()
        assert action == want_actions[i], f"step {i}"
        assert logits.dtype == np.float32 and logits.shape == (81,)
        if agent.precision == "q8":
            assert np.array_equal(logits.view(np.uint32), want_logits[i].view(np.uint32)), f"step {i}"
        scale = max(1.0, float(np.abs(want_logits[i]).max()))
        assert np.abs(logits - want_logits[i]).max() <= 1e-5 * scale, f"step {i}"


def test_each_variant_starts_its_own_way():
    by = {}
    for path in GOLDEN_FILES:
        a = multifoe.Agent(GOLDEN / read_safetensors(path)[1]["weights"])
        by[a.variant] = a
    obs = np.zeros((84, 84, 3), np.uint8)
    with pytest.raises(TypeError, match="begin_episode\\(first_obs\\)"):
        by["cawm"].begin_episode()
    with pytest.raises(TypeError, match="task=t"):
        by["oracle"].begin_episode(obs)
    with pytest.raises(ValueError, match="no context given"):
        multifoe.Agent(by["cawm"].source).step(obs)
    by["byol"].begin_episode()
    assert 0 <= by["byol"].step(obs) < 81


def test_bad_files_and_observations_are_value_and_type_errors(tmp_path):
    good = next(p for p in GOLDEN.glob("tiny-f32.safetensors"))
    data = good.read_bytes()
    bad = tmp_path / "corrupt.safetensors"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="corrupt.safetensors"):
        multifoe.Agent(bad)
    with pytest.raises(ValueError):
        multifoe.Agent(data=b"\x00" * 7)
    with pytest.raises(ValueError, match="cannot read"):
        multifoe.Agent(tmp_path / "missing.safetensors")
    agent = multifoe.Agent(good)
    agent.begin_episode()
    with pytest.raises(TypeError, match="uint8 array of shape \\(84, 84, 3\\), got an array of dtype float64"):
        agent.step(np.zeros((84, 84, 3)))
    with pytest.raises(TypeError, match="shape"):
        agent.step(np.zeros((84, 84), np.uint8))
    with pytest.raises(TypeError):
        agent.step([1, 2, 3])
    # Non-contiguous views are read element by element, as a copy would be.
    big = np.random.default_rng(0).integers(0, 256, (168, 84, 3), dtype=np.uint8)
    a1 = multifoe.Agent(good)
    a1.begin_episode()
    x = a1.step(big[::2])
    a2 = multifoe.Agent(good)
    a2.begin_episode()
    assert a2.step(np.ascontiguousarray(big[::2])) == x
    assert np.array_equal(a1.logits(), a2.logits())
