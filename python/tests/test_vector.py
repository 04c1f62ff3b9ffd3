"""VectorEnv: equal to single environments in lockstep, the trainer's rounds, bad input."""

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import multifoe


def actions_for(rng, n, steps):
    return rng.integers(0, 81, size=(steps, n))


def test_independent_slots_equal_single_envs_in_lockstep():
    n, seed, steps = 6, 17, 120
    vec = multifoe.VectorEnv(n)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert vec.strips  # the default: glimpses from strips, the singles crop the scenes
    singles = [multifoe.MultiFoEEnv() for _ in range(n)]
    obs, infos = vec.reset(seed=seed)
    ended = [False] * n
    for i, e in enumerate(singles):
        o, info = e.reset(seed=seed + i)
        assert np.array_equal(obs[i], o) and infos["task"][i] == info["task"]
    acts = actions_for(np.random.default_rng(0), n, steps)
    episodes_ended = 0
    for t in range(steps):
        obs, rew, term, trunc, infos = vec.step(acts[t])
        for i, e in enumerate(singles):
            if ended[i]:  # next-step autoreset: the action is ignored
                o, info = e.reset()
                r, te, tr = 0.0, False, False
            else:
                o, r, te, tr, info = e.step(int(acts[t, i]))
            ended[i] = te or tr
            episodes_ended += ended[i]
            assert np.array_equal(obs[i], o), (t, i)
            assert (rew[i], term[i], trunc[i]) == (r, te, tr), (t, i)
            assert infos["task"][i] == info["task"] and tuple(infos["cell"][i]) == info["cell"]
            assert infos["step"][i] == info["step"]
    assert episodes_ended > n, "the run crossed autoresets"


@pytest.mark.parametrize("task,envs_per_task", [(None, None), (5, None), (None, 4), (5, 2)])
def test_strips_give_the_bytes_of_row_crops(task, envs_per_task):
    # task=5 cuts one scene: its strips are the buffer's first block, not the task's index.
    n, steps = 8, 80
    fast = multifoe.VectorEnv(n, task=task, envs_per_task=envs_per_task)
    rows = multifoe.VectorEnv(n, task=task, envs_per_task=envs_per_task, strips=False)
    assert fast.strips and not rows.strips
    a, _ = fast.reset(seed=3)
    b, _ = rows.reset(seed=3)
    assert np.array_equal(a, b)
    for act in actions_for(np.random.default_rng(1), n, steps):
        a, ra, *_, ia = fast.step(act)
        b, rb, *_, ib = rows.step(act)
        assert np.array_equal(a, b) and np.array_equal(ra, rb)
        for k in ("cell", "task", "active"):
            assert np.array_equal(ia[k], ib[k]), k


def test_native_vector_equals_gymnasium_sync_vector_env():
    n, seed = 4, 3
    sync = SyncVectorEnv([lambda: multifoe.MultiFoEEnv(task=None) for _ in range(n)],
                         autoreset_mode=AutoresetMode.NEXT_STEP)
    vec = multifoe.VectorEnv(n, copy=True)
    a, _ = sync.reset(seed=seed)
    b, _ = vec.reset(seed=seed)
    assert np.array_equal(a, b)
    acts = actions_for(np.random.default_rng(1), n, 80)
    for act in acts:
        sa, sb = sync.step(act), vec.step(act)
        for x, y in zip(sa[:4], sb[:4]):
            assert np.array_equal(x, y)


def test_threads_change_no_number():
    # 13 envs: blocks of 7 + 6 on 2 threads, 5 + 5 + 3 on 3; every step equal to one thread.
    n, seed, steps = 13, 5, 150
    envs = [multifoe.VectorEnv(n, copy=True, threads=t) for t in (1, 2, 3)]
    assert [e.threads for e in envs] == [1, 2, 3]
    outs = [e.reset(seed=seed) for e in envs]
    for o in outs[1:]:
        assert np.array_equal(o[0], outs[0][0])
    ends = 0
    for act in actions_for(np.random.default_rng(2), n, steps):
        outs = [e.step(act) for e in envs]
        ends += int(outs[0][2].sum() + outs[0][3].sum())
        for o in outs[1:]:
            for x, y in zip(o[:4], outs[0][:4]):
                assert np.array_equal(x, y)
            for k in ("task", "cell", "step", "active"):
                assert np.array_equal(o[4][k], outs[0][4][k])
    assert ends > n, "the run crossed autoresets"
    # A bad action in the second thread's block is refused with its env's index.
    act = np.full(n, 40)
    act[11] = 81
    with pytest.raises(ValueError, match=r"env 11: action index 81"):
        envs[1].step(act)
    with pytest.raises(ValueError, match="threads must be at least 1"):
        multifoe.VectorEnv(4, threads=0)


def test_rounds_share_tasks_in_groups_and_wait_for_the_round():
    n, k = 8, 4
    vec = multifoe.VectorEnv(n, envs_per_task=k, copy=True)
    obs, infos = vec.reset(seed=11)
    rng = np.random.default_rng(2)
    rounds = 0
    while rounds < 3:
        tasks, starts = infos["task"].copy(), [tuple(c) for c in infos["cell"]]
        assert all(len(set(tasks[g : g + k])) == 1 for g in range(0, n, k))
        # Each slot of the round is a single env started on its task and start cell.
        singles = [multifoe.MultiFoEEnv() for _ in range(n)]
        for i, e in enumerate(singles):
            o, _ = e.reset(seed=0, options={"task": int(tasks[i]), "start": starts[i]})
            assert np.array_equal(o, obs[i])
        ended = [False] * n
        for _ in range(25):
            act = rng.integers(0, 81, n)
            prev = obs.copy()
            obs, rew, term, trunc, infos = vec.step(act)
            for i, e in enumerate(singles):
                assert infos["active"][i] == (not ended[i])
                if ended[i]:
                    assert (rew[i], term[i], trunc[i]) == (0.0, False, False)
                    assert np.array_equal(obs[i], prev[i])
                    continue
                o, r, te, tr, info = e.step(int(act[i]))
                assert np.array_equal(obs[i], o) and (rew[i], term[i], trunc[i]) == (r, te, tr)
                ended[i] = te or tr
        assert all(ended)
        obs, rew, term, trunc, infos = vec.step(np.zeros(n, np.int64))  # the next round starts
        assert infos["active"].all() and (infos["step"] == 0).all() and not rew.any()
        rounds += 1


def test_same_seed_same_rounds():
    def run(seed):
        v = multifoe.VectorEnv(8, envs_per_task=2)
        _, infos = v.reset(seed=seed)
        return infos["task"].tolist(), infos["cell"].tolist()

    assert run(4) == run(4)
    assert run(4) != run(5)


def test_bad_input_is_refused_and_moves_nothing():
    vec = multifoe.VectorEnv(4, copy=True)
    obs, infos = vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"env 2: action index 81 is out of range \(0..81\)"):
        vec.step(np.array([40, 40, 81, 40]))
    with pytest.raises(ValueError, match=r"env 0: action index -1 is out of range"):
        vec.step(np.array([-1, 40, 40, 40]))
    with pytest.raises(TypeError, match="dtype float64"):
        vec.step(np.full(4, 40.0))
    with pytest.raises(TypeError, match=r"shape \(4,\)"):
        vec.step(np.full(3, 40))
    _, _, _, _, after = vec.step(np.full(4, 40))
    assert (after["step"] == 1).all()
    with pytest.raises(ValueError, match="multiple of envs_per_task"):
        multifoe.VectorEnv(6, envs_per_task=4)
    with pytest.raises(ValueError, match="task 20 is out of range"):
        multifoe.VectorEnv(2, task=20)
