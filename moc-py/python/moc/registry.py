"""moc's plugin registry and its manifest runner from Python."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

from . import _moc

KINDS = ("env", "curriculum-module", "curriculum", "teacher", "agent", "objective")


def plugins(kind: str | None = None) -> list[dict]:
    """Every registered plugin (as ``moc plugins --json``): ``kind``, ``name``,
    ``description``, default ``config``, ``source``; only those of ``kind`` if given."""
    if kind is not None and kind not in KINDS:
        raise ValueError(f"kind: unknown kind `{kind}` (known: {', '.join(KINDS)})")
    found = json.loads(_moc.plugins_json())
    return [p for p in found if kind is None or p["kind"] == kind]


def load_plugin(path: str | os.PathLike) -> list[dict]:
    """Loads a native plugin library (as ``moc --plugin PATH``); returns what it registered."""
    return json.loads(_moc.load_plugin(os.fspath(path)))


@dataclass
class RunResult:
    """What ``moc.run`` did."""

    out: str
    report: str | None
    done: int
    skipped: int
    failed: list[tuple[str, str]] = field(default_factory=list)


def _shard(shard):
    if shard is None:
        return None
    bad = ValueError(f"shard {shard}: expected i/n with 0 <= i < n (e.g. 0/4)")
    try:
        i, n = (int(x) for x in (shard.split("/") if isinstance(shard, str) else shard))
    except (TypeError, ValueError):
        raise bad from None
    if not 0 <= i < n:
        raise bad
    return i, n


def run(
    manifest: str | os.PathLike | None = None,
    out: str | os.PathLike | None = None,
    *,
    jobs: int | None = None,
    shard=None,
    resume: bool = False,
    no_report: bool = False,
) -> RunResult:
    """Runs a manifest exactly as ``moc run MANIFEST --out OUT`` (``manifest=None``: the
    built-in quickstart): validates it, runs (this ``shard`` ``"i/n"`` of) the sweep and
    writes ``out/report.md`` (unless ``no_report``, as ``--no-report``). Runs that already
    have a directory in ``out`` are an error unless ``resume`` (as ``--resume``: finished
    runs are skipped, the others continue from their last checkpoint). Blocks until done,
    with the GIL released."""
    if jobs is not None and (not isinstance(jobs, int) or jobs < 1):
        raise ValueError(f"jobs: expected a positive integer, got {jobs!r}")
    r = _moc.run(
        None if manifest is None else os.fspath(manifest),
        None if out is None else os.fspath(out),
        jobs,
        _shard(shard),
        bool(resume),
        bool(no_report),
    )
    return RunResult(*r[:4], failed=list(r[4]))
