"""Every registered env through Gymnasium: the env checker, bit-for-bit agreement with the
Rust env (`moc env trace`), tasks, seeds and errors."""

from __future__ import annotations

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import moc
from conftest import bits, env_names, hex_f32, moc_cli, rust_trace

ENVS = env_names()

# Warnings of the checker that are advice, not faults: no `gymnasium.make` spec to test render
# modes with, and the recommendation of a [-1, 1] action range (classic/pendulum keeps
# Pendulum-v1's [-2, 2], which gets the same advice). Every other warning (an observation
# outside its box, a wrong dtype, non-determinism) fails the test.
CHECKER_ONLY = (
    "Not able to test alternative render modes",
    "we recommend using a symmetric and normalized space",
)


def test_every_registered_env_is_reachable():
    # The bindings list what the registry has: the five TriFinger tasks are among them.
    for name in ["trifinger/reaching", "trifinger/pushing", "trifinger/picking",
                 "trifinger/pick_and_place", "trifinger/stacking2", "point-maze"]:
        assert name in ENVS


@pytest.mark.parametrize("name", ENVS)
def test_gymnasium_env_checker(name):
    env = moc.make(name)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    problems = [str(w.message) for w in caught
                if not any(s in str(w.message) for s in CHECKER_ONLY)]
    assert not problems, problems


@pytest.mark.parametrize("dim", [3, 4])
def test_point_nd_of_a_chosen_dimension_passes_the_checker(dim):
    env = moc.make("point-nd", dim=dim)
    assert env.observation_space.shape == (3 * dim,)  # position, velocity, goal
    assert env.action_space.shape == (dim,)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    problems = [str(w.message) for w in caught
                if not any(s in str(w.message) for s in CHECKER_ONLY)]
    assert not problems, problems
    # The position bounds [1, 5, 0.3, ...] hold however hard the agent pushes.
    env.reset(seed=0)
    for _ in range(200):
        obs, _, terminated, truncated, _ = env.step(np.ones(dim, dtype=np.float32))
        if terminated or truncated:
            break
    assert np.all(np.abs(obs[:dim]) <= np.array([1.0, 5.0] + [0.3] * (dim - 2)) + 1e-6)


@pytest.mark.parametrize("name", ENVS)
def test_spaces_are_the_rust_spec(name):
    described = json.loads(moc_cli("env", "describe", name).stdout)
    env = moc.make(name)

    def same(space, rust):
        assert space.shape == tuple(rust["shape"])
        for bound, values in (("low", rust["low"]), ("high", rust["high"])):
            want = np.array([{"inf": np.inf, "-inf": -np.inf}.get(v, v) for v in values],
                            dtype=np.float32)
            assert bits(getattr(space, bound)) == bits(want), (bound, name)

    same(env.observation_space, described["observation"])
    same(env.action_space, described["action"])
    assert env.action_space.dtype == env.observation_space.dtype == np.float32
    for part in ("goal", "initial_state"):
        space = getattr(env, f"{part}_space")
        if described[part] is None:
            assert space is None
        else:
            same(space, described[part])
    assert env.episode_length == described["episode_length"]


def replay(env, trace):
    """Drives `env` with the trace's seeds and actions; asserts every value bit for bit."""
    steps = 0
    first = True
    for event in trace:
        if event["event"] == "reset":
            task = {k: hex_f32(v) for k, v in event["task"].items() if v is not None}
            # The first reset is explicitly seeded; later ones continue the seed stream.
            obs, info = env.reset(seed=event["seed"] if first else None,
                                  options={"task": task} if task else None)
            first = False
            assert info["seed"] == event["seed"]
            assert obs.tobytes() == hex_f32(event["obs"]).tobytes()
            continue
        obs, reward, terminated, truncated, info = env.step(hex_f32(event["action"]))
        steps += 1
        assert obs.tobytes() == hex_f32(event["obs"]).tobytes(), f"step {steps}: obs"
        assert bits(reward) == hex_f32(event["reward"]).tobytes(), f"step {steps}: reward"
        assert (terminated, truncated) == (event["terminated"], event["truncated"])
        assert bits(info["fractional_success"]) == hex_f32(event["fractional_success"]).tobytes()
        assert info["success"] == event["success"]
        assert info["achieved_goal"].tobytes() == hex_f32(event["achieved_goal"]).tobytes()
        assert info["desired_goal"].tobytes() == hex_f32(event["desired_goal"]).tobytes()
    return steps


@pytest.mark.parametrize("name", ENVS)
def test_seeded_trajectory_is_the_rust_envs_bit_for_bit(name):
    env = moc.make(name)
    # One full episode and the start of the next: the seed stream of unseeded resets counts.
    steps = env.episode_length + 20
    trace = rust_trace(name, steps=steps, seed=7)
    assert sum(e["event"] == "reset" for e in trace) >= 2
    assert replay(env, trace) == steps
    # A second seed gives another trajectory (a trace that ignored the seed would not).
    other = rust_trace(name, steps=5, seed=8)
    assert other[0]["obs"] != trace[0]["obs"] or other[1]["obs"] != trace[1]["obs"]


def test_trajectory_with_a_given_task_is_the_rust_envs():
    # A teacher-set task reaches the Rust env unchanged (float32 exactly).
    trace = rust_trace("trifinger/pushing", steps=30, seed=3,
                       teacher={"type": "random"}, teacher_seed=5)
    assert trace[0]["task"]["goal"] is not None
    assert replay(moc.make("trifinger/pushing"), trace) == 30


def test_same_seed_same_numbers_and_stream():
    a, b = moc.make("point-maze"), moc.make("point-maze")
    assert a.reset(seed=11)[0].tobytes() == b.reset(seed=11)[0].tobytes()
    # Unseeded resets after a seeded one follow one stream: the same in both envs, and new.
    a1, b1 = a.reset()[0], b.reset()[0]
    assert a1.tobytes() == b1.tobytes()
    assert a.reset()[1]["seed"] != a.reset(seed=11)[1]["seed"]


def test_task_option_sets_the_episode_task():
    env = moc.make("trifinger/pushing")
    goal = np.array([0.05, 1.0, env.goal_space.low[2], 0.3], dtype=np.float32)
    _, info = env.reset(seed=0, options={"task": {"goal": goal}})
    assert info["task"]["goal"].tobytes() == goal.tobytes()
    _, _, _, _, step_info = env.step(np.zeros(9, dtype=np.float32))
    assert step_info["desired_goal"].tobytes() == goal.tobytes()


def test_task_outside_the_box_is_rejected_with_the_field():
    env = moc.make("trifinger/pushing")
    goal = env.goal_space.high.copy()
    goal[0] += 1.0
    with pytest.raises(moc.TaskRejected, match=r"task\.goal\[0\].*outside the bounds"):
        env.reset(seed=0, options={"task": {"goal": goal}})
    with pytest.raises(ValueError, match=r"options.task: unknown key `gaol` \(known: goal, initial_state\)"):
        env.reset(seed=0, options={"task": {"gaol": goal}})
    with pytest.raises(ValueError, match=r"options: unknown key `tsk` \(known: task\)"):
        env.reset(seed=0, options={"tsk": {}})


def test_bad_config_is_a_value_error_naming_field_and_choices():
    with pytest.raises(ValueError) as e:
        moc.make("trifinger/reaching", episode_lenght=5)
    msg = str(e.value)
    assert "field `episode_lenght`" in msg and "episode_length" in msg and "\n" not in msg
    with pytest.raises(ValueError, match=r"unknown env `trifinger/reach` \(registered: .*trifinger/reaching"):
        moc.make("trifinger/reach")
    with pytest.raises(ValueError, match="episode_length"):
        moc.make("point-maze", episode_length="long")


def test_bad_action_is_a_value_error_and_changes_nothing():
    env, twin = moc.make("point-maze"), moc.make("point-maze")
    env.reset(seed=2)
    twin.reset(seed=2)
    with pytest.raises(ValueError, match=r"action has 3 values, expected 2"):
        env.step([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match=r"action\[1\] is NaN"):
        env.step([0.1, float("nan")])
    a = np.array([0.3, -0.2], dtype=np.float32)
    assert env.step(a)[0].tobytes() == twin.step(a)[0].tobytes()


def test_step_needs_a_reset():
    env = moc.make("testkit/fake-env", episode_length=2)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step([0.0, 0.0])
    env.reset(seed=0)
    env.step([0.0, 0.0])
    assert env.step([0.0, 0.0])[3]  # truncated
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step([0.0, 0.0])


def test_a_panic_is_a_runtime_error_not_a_crash():
    env = moc.make("testkit/fake-env", panic_at_step=2)
    env.reset(seed=0)
    env.step([0.0, 0.0])
    with pytest.raises(RuntimeError, match="panicked: testkit/fake-env: panic_at_step 2"):
        env.step([0.0, 0.0])
    with pytest.raises(RuntimeError, match="unusable"):
        env.reset(seed=0)
    # The interpreter and other envs carry on.
    assert moc.make("testkit/fake-env").reset(seed=0)[0].shape == (4,)


def test_episode_length_truncates_and_a_wrapper_sees_moc_episodes():
    # moc's own truncation (moc.make adds no TimeLimit): the config's episode_length ends the
    # episode at step 5 and not before, as the Rust env does (`moc env trace`, same seed and
    # actions); a Gymnasium wrapper's episode statistics are the Rust env's rewards, not only
    # what this env handed it (halving every reward in MocEnv.step fails here).
    env = moc.make("classic/pendulum", episode_length=5)
    assert not isinstance(env, gym.wrappers.TimeLimit)
    trace = rust_trace("classic/pendulum", steps=5, seed=0, config={"episode_length": 5})
    steps = [e for e in trace if e["event"] == "step"]
    assert len(steps) == 5 and [e["truncated"] for e in steps] == [False] * 4 + [True]
    wrapped = gym.wrappers.RecordEpisodeStatistics(env)
    wrapped.reset(seed=trace[0]["seed"])
    for t, e in enumerate(steps, 1):
        _, reward, terminated, truncated, info = wrapped.step(hex_f32(e["action"]))
        assert bits(reward) == hex_f32(e["reward"]).tobytes(), t
        assert not terminated, t
        assert truncated == (t == 5), t
    rust_return = sum(float(hex_f32(e["reward"])[0]) for e in steps)
    assert info["episode"]["l"] == 5
    assert info["episode"]["r"] == pytest.approx(rust_return)
    assert rust_return < 0.0  # Pendulum's cost


SHARED_ENV_THREADS = """
import threading, numpy as np, moc
env = moc.make("trifinger/reaching", episode_length=1000)
venv = moc.make_vec("trifinger/reaching", 2, episode_length=1000)
env.reset(seed=0)
venv.reset(seed=0)
def stepper():
    for _ in range(150):
        env.step(np.zeros(9, dtype=np.float32))
        venv.step(np.zeros((2, 9), dtype=np.float32))
def sampler():
    for k in range(150):
        env.sample_task(k)
        venv.set_next_task(0, None)
threads = [threading.Thread(target=f) for f in (stepper, sampler, stepper)]
[t.start() for t in threads]
[t.join() for t in threads]
print("done")
"""


def test_threads_sharing_an_env_do_not_deadlock():
    # A thread waiting for an env's lock must not hold the GIL that the stepping thread (which
    # holds the lock, stepping without the GIL) needs back. In a subprocess with a timeout, so
    # that a deadlock fails the test instead of hanging it.
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c", SHARED_ENV_THREADS], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and "done" in out.stdout, out.stderr
