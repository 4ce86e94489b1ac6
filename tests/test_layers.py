"""The packages' layering holds: import-linter checks pyproject.toml's contracts (the layers, the
four service packages independent, `methods` and `schemas` importing none of ours, no MuJoCo in
the orchestrator or the store, no import circle inside any package) over the real import graph,
and those contracts cover every package."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def test_every_import_keeps_the_layering_contracts() -> None:
    """`lint-imports` exits 0; otherwise the failure lists each broken contract and the import
    chains that break it."""
    run = subprocess.run([str(LINT_IMPORTS), "--no-cache", "--no-logo", "pyproject.toml"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "COLUMNS": "1000"})  # one line per contract
    broken = [line for line in run.stdout.splitlines() if line.endswith("BROKEN")]
    assert run.returncode == 0, (f"broken contracts: {broken or 'none named'}\n"
                                 f"{run.stdout}{run.stderr}")
    assert "BROKEN" not in run.stdout and "Contracts: 6 kept, 0 broken." in run.stdout


def test_the_contracts_cover_every_installed_package() -> None:
    """A new top-level package must join the layering: the contracts' root packages, the layers
    and the acyclic ancestors are exactly the packages pyproject.toml installs."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    installed = {p.rstrip("*") for p in config["tool"]["setuptools"]["packages"]["find"]["include"]}
    lint = config["tool"]["importlinter"]
    contracts = {c["type"]: c for c in lint["contracts"]}
    layered = {name.strip() for layer in contracts["layers"]["layers"]
               for name in layer.replace(":", "|").split("|")}
    assert set(lint["root_packages"]) == layered == set(contracts["acyclic_siblings"]["ancestors"])
    assert layered == installed


def test_the_image_copies_every_installed_package() -> None:
    """The Dockerfile copies each package by name, so a new one must be added there too (the
    image once lacked shape identity's package and could not run a novelty job)."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    installed = {p.rstrip("*") for p in config["tool"]["setuptools"]["packages"]["find"]["include"]}
    copied = {line.split()[1] for line in (ROOT / "Dockerfile").read_text().splitlines()
              if line.startswith("COPY ") and line.split()[1] == line.split()[2]}
    assert copied == installed
