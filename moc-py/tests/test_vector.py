"""`moc.make_vec`: N copies stepped in Rust, each exactly the single env it stands for."""

from __future__ import annotations

import numpy as np
import pytest

import moc


def drive_vec(venv, seed, steps, rng):
    obs, info = venv.reset(seed=seed)
    record = [("reset", obs.copy())]
    for _ in range(steps):
        actions = rng.uniform(-1, 1, venv.action_space.shape).astype(np.float32)
        obs, reward, term, trunc, infos = venv.step(actions)
        record.append((actions, obs.copy(), reward.copy(), term.copy(), trunc.copy(), infos))
    return record


@pytest.mark.parametrize("name,config", [
    ("testkit/fake-env", {"episode_length": 7}),
    ("trifinger/reaching", {"episode_length": 6}),
])
def test_each_copy_is_the_single_env_with_seed_plus_index(name, config):
    n, seed, steps = 3, 40, 15
    venv = moc.make_vec(name, n, threads=2, **config)
    record = drive_vec(venv, seed, steps, np.random.default_rng(0))
    for i in range(n):
        env = moc.make(name, **config)
        obs, _ = env.reset(seed=seed + i)
        assert obs.tobytes() == record[0][1][i].tobytes()
        episodes = 0
        for actions, vobs, reward, term, trunc, infos in record[1:]:
            o, r, te, tr, info = env.step(actions[i])
            assert np.float32(r).tobytes() == reward[i].tobytes()
            assert (te, tr) == (term[i], trunc[i])
            assert info["fractional_success"] == infos["fractional_success"][i]
            assert info["achieved_goal"].tobytes() == infos["achieved_goal"][i].tobytes()
            if te or tr:
                episodes += 1
                # Same-step autoreset: the final observation is in infos, the first of the
                # next episode (seed stream) is returned.
                assert infos["_final_obs"][i]
                assert infos["final_obs"][i].tobytes() == o.tobytes()
                assert infos["final_info"][i]["fractional_success"] == info["fractional_success"]
                o, reset_info = env.reset()
                assert infos["reset_seed"][i] == reset_info["seed"]
            else:
                assert "_final_obs" not in infos or not infos["_final_obs"][i]
            assert vobs[i].tobytes() == o.tobytes()
        assert episodes >= 2


def test_thread_count_does_not_change_the_numbers():
    runs = [drive_vec(moc.make_vec("trifinger/reaching", 4, threads=t, episode_length=5), 1, 8,
                      np.random.default_rng(3)) for t in (1, 2)]
    for a, b in zip(runs[0][1:], runs[1][1:]):
        assert a[1].tobytes() == b[1].tobytes() and a[2].tobytes() == b[2].tobytes()


def test_copies_differ():
    obs, _ = moc.make_vec("point-maze", 3).reset(seed=0)
    assert len({row.tobytes() for row in obs}) == 3


def test_bad_actions_are_checked_before_any_copy_steps():
    venv = moc.make_vec("testkit/fake-env", 2)
    twin = moc.make_vec("testkit/fake-env", 2)
    venv.reset(seed=5)
    twin.reset(seed=5)
    bad = np.zeros((2, 2), dtype=np.float32)
    bad[1, 0] = np.inf
    with pytest.raises(ValueError, match=r"env copy 1: .*action\[0\] is inf"):
        venv.step(bad)
    with pytest.raises(ValueError, match=r"actions have 2 values, expected 2 copies x 2"):
        venv.step(np.zeros(2, dtype=np.float32))
    good = np.full((2, 2), 0.5, dtype=np.float32)
    assert venv.step(good)[0].tobytes() == twin.step(good)[0].tobytes()


def test_next_task_is_used_at_the_automatic_reset():
    venv = moc.make_vec("testkit/fake-env", 2, episode_length=2)
    venv.reset(seed=0)
    goal = np.array([0.25, -0.5], dtype=np.float32)
    venv.set_next_task(1, {"goal": goal})
    zeros = np.zeros((2, 2), dtype=np.float32)
    venv.step(zeros)
    obs, *_ = venv.step(zeros)  # both copies end and reset
    assert obs[1, 2:].tobytes() == goal.tobytes()  # fake-env observation: [position, goal]
    assert obs[0, 2:].tobytes() != goal.tobytes()
    with pytest.raises(ValueError, match=r"task\.goal\[0\] = 3 is outside"):
        venv.set_next_task(0, {"goal": [3.0, 0.0]})


def test_vector_panic_is_a_runtime_error():
    venv = moc.make_vec("testkit/fake-env", 2, panic_at_step=1)
    venv.reset(seed=0)
    with pytest.raises(RuntimeError, match="panicked"):
        venv.step(np.zeros((2, 2), dtype=np.float32))
