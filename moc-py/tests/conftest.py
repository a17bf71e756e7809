"""Shared helpers: the workspace's `moc` binary (the Rust side of every comparison) and its
traces."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]


def target_dir() -> Path:
    return Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))


def moc_bin() -> Path:
    """`target/debug/moc`, built by `cargo build --workspace` before the Python tests."""
    path = target_dir() / "debug" / "moc"
    if not path.exists():
        pytest.fail(f"{path} is missing: run `cargo build --workspace` first")
    return path


def moc_cli(*args: str, check: bool = True, env=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(moc_bin()), *args], capture_output=True, text=True, check=check, env=env
    )


def hex_f32(s: str | None) -> np.ndarray | None:
    """The float32 vector of a trace field (hex of little-endian bytes)."""
    if s is None:
        return None
    return np.frombuffer(bytes.fromhex(s), dtype="<f4")


def bits(x) -> bytes:
    """The bytes of `x` as float32: equal bytes, equal bits."""
    return np.asarray(x, dtype=np.float32).tobytes()


def rust_trace(name: str, steps: int, seed: int, config: dict | None = None, teacher=None,
               teacher_seed: int = 0) -> list[dict]:
    """`moc env trace` as a list of events."""
    args = ["env", "trace", name, "--steps", str(steps), "--seed", str(seed)]
    if config:
        args += ["--config", json.dumps(config)]
    if teacher is not None:
        args += ["--teacher", json.dumps(teacher), "--teacher-seed", str(teacher_seed)]
    out = moc_cli(*args).stdout
    return [json.loads(line) for line in out.splitlines()]


def env_names() -> list[str]:
    import moc

    return [p["name"] for p in moc.plugins("env")]


def teacher_names() -> list[str]:
    import moc

    return [p["name"] for p in moc.plugins("teacher")]
