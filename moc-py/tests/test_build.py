"""The extension's one-package build (maturin) must not compile burn or rapier again: every
crate it shares with `cargo build --workspace` must get the same features."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from conftest import REPO


def features(*selection: str) -> dict[str, str]:
    out = subprocess.run(
        ["cargo", "tree", *selection, "-e", "normal,build,features", "--prefix", "none",
         "-f", "{p}|{f}"],
        cwd=REPO, capture_output=True, text=True, check=True,
    ).stdout
    found = {}
    for line in out.splitlines():
        if "|" not in line or "(/" in line.split("|")[0]:  # skip workspace members
            continue
        package, feats = line.removesuffix(" (*)").split("|", 1)
        found[package.strip()] = feats.strip()
    return found


@pytest.mark.skipif(shutil.which("cargo") is None, reason="needs cargo")
def test_moc_py_alone_unifies_features_as_the_workspace():
    workspace, alone = features("--workspace"), features("-p", "moc-py")
    assert "burn v0.22.1" in alone and any(p.startswith("rapier3d ") for p in alone)
    differ = {p: (workspace[p], alone[p]) for p in alone if workspace.get(p) != alone[p]}
    assert not differ, (
        "these crates get other features when maturin builds moc-py alone, so they (and what "
        f"depends on them) would compile twice; pin the features in moc-py/Cargo.toml: {differ}"
    )
