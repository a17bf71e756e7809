"""Conversions between Python values and what the native module takes."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from gymnasium import spaces

TASK_KEYS = ("goal", "initial_state")


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def config_json(kind: str, name: str, config: dict) -> str:
    """A plugin config as moc reads it: ``{"type": name, **config}`` as JSON text."""
    if not isinstance(name, str):
        raise ValueError(f"{kind} name: expected a string, got {name!r}")
    if "type" in config:
        raise ValueError(f"{kind} `{name}`: give the name as the first argument, not `type`")
    try:
        return json.dumps({"type": name, **config}, default=_json_default)
    except TypeError as e:
        raise ValueError(f"{kind} `{name}`: config is not JSON: {e}") from None


def f32(buffer) -> np.ndarray:
    """A float32 array viewing the bytes the native module returned (writable, no copy)."""
    return np.frombuffer(buffer, dtype=np.float32)


def box(space: dict | None) -> spaces.Box | None:
    """A gymnasium Box from a native ``{"low", "high"}`` (float32 bounds)."""
    if space is None:
        return None
    low, high = f32(space["low"]).copy(), f32(space["high"]).copy()
    return spaces.Box(low=low, high=high, dtype=np.float32)


def vector(value, field: str) -> list[float] | None:
    """A task part as a list of float32 values (exactly what the env will see)."""
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=np.float32)
    except (TypeError, ValueError):
        raise ValueError(f"{field}: expected a vector of numbers, got {value!r}") from None
    if arr.ndim > 1:
        raise ValueError(f"{field}: expected a vector, got an array of shape {arr.shape}")
    return arr.reshape(-1).tolist()


def task_parts(task, field: str = "task") -> tuple[list[float] | None, list[float] | None]:
    """``(goal, initial_state)`` of a task dict; unknown keys are an error naming the choices."""
    if task is None:
        return None, None
    if not isinstance(task, dict):
        raise ValueError(
            f"{field}: expected a dict with keys {', '.join(TASK_KEYS)}, got {type(task).__name__}"
        )
    unknown = sorted(set(task) - set(TASK_KEYS))
    if unknown:
        raise ValueError(
            f"{field}: unknown key `{unknown[0]}` (known: {', '.join(TASK_KEYS)})"
        )
    return (
        vector(task.get("goal"), f"{field}.goal"),
        vector(task.get("initial_state"), f"{field}.initial_state"),
    )


def task_dict(goal, initial_state) -> dict:
    """A task dict with float32 arrays for the parts that are set."""
    out = {}
    if goal is not None:
        out["goal"] = np.asarray(goal, dtype=np.float32)
    if initial_state is not None:
        out["initial_state"] = np.asarray(initial_state, dtype=np.float32)
    return out
