"""`moc.plugins`, `moc.load_plugin` and `moc.run`: the same registry and runner as the CLI."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import pytest

import moc
from conftest import moc_cli, target_dir

MANIFEST = """
name = "py-sweep"
seeds = [0, 1]
budget = 1600
n_envs = 2
eval = { every = 400, episodes = 3 }
checkpoint_every = 800
tasks = ["testkit/fake-env"]
agent = { type = "testkit/fake-agent", noise = 0.2 }
reference = "plain"

[[methods]]
name = "plain"

[[methods]]
name = "random-goals"
teacher = { type = "random" }
"""


def test_plugins_are_the_cli_listing():
    cli = json.loads(moc_cli("plugins", "--json").stdout)
    mine = moc.plugins()
    assert [(p["kind"], p["name"], p["config"]) for p in mine] == [
        (p["kind"], p["name"], p["config"]) for p in cli
    ]
    assert {p["name"] for p in moc.plugins("teacher")} >= {"alp-gmm", "goal-gan", "random"}
    with pytest.raises(ValueError, match=r"unknown kind `envs` \(known: env, "):
        moc.plugins("envs")


def rows(path):
    with open(path) as f:
        # Everything but the wall clock.
        return [{k: v for k, v in r.items() if k != "wall_seconds"} for r in csv.DictReader(f)]


def test_run_is_moc_run(tmp_path):
    manifest = tmp_path / "m.toml"
    manifest.write_text(MANIFEST)
    result = moc.run(manifest, out=tmp_path / "py", jobs=1)
    assert (result.done, result.skipped, result.failed) == (4, 0, [])
    assert os.path.exists(result.report)
    moc_cli("run", str(manifest), "--out", str(tmp_path / "cli"), "--jobs", "1")
    runs = sorted(os.listdir(tmp_path / "py" / "runs"))
    assert runs == sorted(os.listdir(tmp_path / "cli" / "runs")) and len(runs) == 4
    for run_id in runs:
        py_rows = rows(tmp_path / "py" / "runs" / run_id / "metrics.csv")
        assert py_rows and py_rows == rows(tmp_path / "cli" / "runs" / run_id / "metrics.csv")
    # A second call is refused without resume (as the CLI), and with it finds every run
    # finished.
    with pytest.raises(RuntimeError, match="--resume"):
        moc.run(manifest, out=tmp_path / "py", jobs=1)
    again = moc.run(manifest, out=tmp_path / "py", jobs=1, resume=True)
    assert (again.done, again.skipped) == (0, 4)


def test_run_errors_are_the_cli_errors(tmp_path):
    manifest = tmp_path / "bad.toml"
    manifest.write_text(MANIFEST.replace("budget = 1600", "budget = 0"))
    cli = moc_cli("run", str(manifest), "--out", str(tmp_path / "o"), check=False)
    assert cli.returncode == 2
    expected = cli.stderr.strip().removeprefix("moc: error: ")
    with pytest.raises(ValueError) as e:
        moc.run(manifest, out=tmp_path / "o2")
    assert str(e.value) == expected
    assert "budget" in expected
    with pytest.raises(OSError, match="cannot read"):
        moc.run(tmp_path / "missing.toml")
    with pytest.raises(ValueError, match=r"shard 3/2: expected i/n with 0 <= i < n"):
        moc.run(manifest, shard="3/2")
    with pytest.raises(ValueError, match=r"jobs: expected a positive integer"):
        moc.run(manifest, jobs=0)


def plugin_lib(name):
    return target_dir() / "debug" / f"lib{name.replace('-', '_')}.so"


def test_native_plugin_loads_and_is_listed():
    code = (
        "import moc, sys; "
        f"moc.load_plugin({str(plugin_lib('hello-curriculum'))!r}); "
        "print([p['source'] for p in moc.plugins('curriculum-module') "
        "if p['name'] == 'hello-curriculum'])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "native" in out.stdout


def test_faulty_native_plugin_is_an_exception():
    code = (
        "import moc\n"
        "try:\n"
        f"    moc.load_plugin({str(plugin_lib('faulty-plugin'))!r})\n"
        "except RuntimeError as e:\n"
        "    print('RuntimeError:', e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "MOC_FAULTY_MODE": "abi"})
    assert out.returncode == 0, out.stderr
    assert "RuntimeError:" in out.stdout and "ABI" in out.stdout.upper()
    with pytest.raises(RuntimeError, match="no such file"):
        moc.load_plugin("/nonexistent/libnothing.so")
