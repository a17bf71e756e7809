"""moc's task-level teachers (ALP-GMM, GoalGAN, ...) from Python, in the spirit of Syllabus'
curriculum API, and a Gymnasium wrapper that lets a teacher set each episode's task."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _moc
from ._convert import config_json, task_dict, task_parts, vector
from .envs import MocEnv, TaskRejected

OUTCOME_KEYS = (
    "episode_return",
    "fractional_success",
    "success",
    "length",
    "final_obs",
    "achieved_goal",
)


class Teacher:
    """A moc teacher (``moc.teacher(name, ...)``).

    ``propose()`` returns the next task as a dict (``{"goal": array}`` or
    ``{"initial_state": array}``, as ``reset(options={"task": ...})`` takes it);
    ``update(task, outcome)`` learns from a finished episode; ``task_rejected(task)`` reports a
    task the env refused; ``state()`` / ``load_state(state)`` round-trip the whole state (RNG
    included). ``sample(k)`` and ``update_on_episode(...)`` follow Syllabus' ``Curriculum``.
    """

    def __init__(self, name: str, core):
        self.name = name
        self._core = core

    def propose(self) -> dict:
        """The next task to train on."""
        return task_dict(*self._core.propose())

    def sample(self, k: int = 1) -> list[dict]:
        """``k`` proposals (Syllabus' ``Curriculum.sample``)."""
        return [self.propose() for _ in range(k)]

    def update(self, task: dict, outcome: dict | None = None, **fields) -> None:
        """Learns from an episode run on ``task``. ``outcome`` (or keyword arguments) has
        ``episode_return``, ``fractional_success``, ``success``, ``length``, ``final_obs``,
        ``achieved_goal``; missing numbers are 0, missing vectors empty."""
        outcome = {**(outcome or {}), **fields}
        unknown = sorted(set(outcome) - set(OUTCOME_KEYS))
        if unknown:
            raise ValueError(
                f"outcome: unknown key `{unknown[0]}` (known: {', '.join(OUTCOME_KEYS)})"
            )
        goal, initial_state = task_parts(task)
        self._core.observe(
            goal,
            initial_state,
            float(outcome.get("episode_return", 0.0)),
            float(outcome.get("fractional_success", 0.0)),
            bool(outcome.get("success", False)),
            int(outcome.get("length", 0)),
            vector(outcome.get("final_obs", []), "outcome.final_obs"),
            vector(outcome.get("achieved_goal", []), "outcome.achieved_goal"),
        )

    def update_on_episode(self, episode_return, length, task, progress, env_id=None) -> None:
        """Syllabus' ``Curriculum.update_on_episode``: ``progress`` is the fractional success
        (``True`` or ``>= 1`` counts as solved)."""
        progress = float(progress)
        self.update(
            task,
            episode_return=episode_return,
            length=length,
            fractional_success=progress,
            success=progress >= 1.0,
        )

    def task_rejected(self, task: dict) -> None:
        """The env refused ``task``: no episode ran."""
        self._core.task_rejected(*task_parts(task))

    def state(self) -> dict:
        """The complete state (JSON-compatible)."""
        return json.loads(self._core.save())

    def load_state(self, state: dict) -> None:
        """Restores a state from ``state()``."""
        self._core.load(json.dumps(state))

    def __repr__(self) -> str:
        return f"Teacher({self.name!r})"


def _bounds(task_box):
    if isinstance(task_box, spaces.Box):
        return vector(task_box.low, "task_box.low"), vector(task_box.high, "task_box.high")
    try:
        low, high = task_box
    except (TypeError, ValueError):
        raise ValueError(
            "task_box: expected a gymnasium Box or a (low, high) pair of vectors"
        ) from None
    return vector(low, "task_box.low"), vector(high, "task_box.high")


def _moc_env(env) -> MocEnv:
    inner = getattr(env, "unwrapped", env)
    if not isinstance(inner, MocEnv):
        raise ValueError(f"env: expected an env of moc.make, got {type(inner).__name__}")
    return inner


def teacher(
    name: str,
    task_box=None,
    *,
    env=None,
    seed: int = 0,
    feasible_task: dict | None = None,
    **config,
) -> Teacher:
    """The teacher registered as ``name`` (``moc.plugins("teacher")``), config fields as
    keyword arguments (e.g. ``target="initial-state"``, ``fit_rate=100``).

    Give the task space as ``task_box`` (a gymnasium Box or ``(low, high)``: the teacher sees a
    spec whose goal and initial-state boxes are that box) or as ``env`` (an env of
    ``moc.make``: the teacher gets its whole spec, and ``feasible_task`` defaults to a task of
    the env's distribution drawn as moc's trainer draws it).
    """
    if (task_box is None) == (env is None):
        raise ValueError("moc.teacher: give exactly one of task_box=(low, high) or env=")
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")
    text = config_json("teacher", name, config)
    goal, initial_state = task_parts(feasible_task, "feasible_task")
    if env is not None:
        core = _moc.TeacherCore.for_env(text, _moc_env(env)._core, int(seed), goal, initial_state)
    else:
        low, high = _bounds(task_box)
        core = _moc.TeacherCore.for_box(text, low, high, int(seed), goal, initial_state)
    return Teacher(name, core)


class TeacherWrapper(gym.Wrapper):
    """Lets a teacher set each episode's task.

    ``reset`` asks the teacher for a task and resets the env on it; a task the env refuses
    (``TaskRejected``) is reported with ``teacher.task_rejected`` and another one is asked for,
    at most ``max_rejections`` times, after which the episode runs on the env's own
    distribution (and is not reported); ``info["rejected"]`` lists the refused tasks. When an
    episode ends, ``teacher.update`` gets its
    outcome: the return summed in float32, the last step's fractional success, success,
    observation and achieved goal. A task given explicitly in ``options["task"]`` is used as
    is and not reported. ``info["task"]`` is the episode's task.

    Wrap the moc env directly (before wrappers that change rewards), so that the teacher
    learns from the env's own reward.
    """

    def __init__(self, env: gym.Env, teacher: Teacher, max_rejections: int = _moc.MAX_REJECTIONS):
        super().__init__(env)
        if max_rejections < 0:
            raise ValueError(f"max_rejections: expected >= 0, got {max_rejections}")
        self.teacher = teacher
        self.max_rejections = max_rejections
        self._task = None
        self._return = np.float32(0.0)
        self._length = 0

    def reset(self, *, seed=None, options=None):
        options = dict(options or {})
        self._return, self._length = np.float32(0.0), 0
        if "task" in options:
            self._task = None
            obs, info = self.env.reset(seed=seed, options=options)
            return obs, info
        rejected = []
        for _ in range(self.max_rejections):
            proposal = self.teacher.propose()
            try:
                obs, info = self.env.reset(seed=seed, options={**options, "task": proposal})
            except TaskRejected:
                self.teacher.task_rejected(proposal)
                rejected.append(proposal)
                continue
            self._task = proposal
            info["task"], info["rejected"] = proposal, rejected
            return obs, info
        self._task = None
        obs, info = self.env.reset(seed=seed, options=options)
        info["rejected"] = rejected
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["task"] = self._task
        if self._task is not None:
            self._return = np.float32(self._return + np.float32(reward))
            self._length += 1
            if terminated or truncated:
                self.teacher.update(
                    self._task,
                    episode_return=float(self._return),
                    fractional_success=info["fractional_success"],
                    success=info["success"],
                    length=self._length,
                    final_obs=obs,
                    achieved_goal=info["achieved_goal"],
                )
                self._task = None
        return obs, reward, terminated, truncated, info
