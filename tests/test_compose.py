"""compose.yaml: the pinned router image matches our zenoh package; every service is there."""

from __future__ import annotations

import shutil
import subprocess
from importlib.metadata import version
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]


def test_compose_file_describes_the_stack():
    doc = yaml.safe_load((ROOT / "compose.yaml").read_text())
    services = doc["services"]
    assert set(services) >= {"router", "orchestrator", "store", "recorder", "worker"}
    assert services["router"]["image"] == f"eclipse/zenoh:{version('eclipse-zenoh')}"
    assert services["worker"]["deploy"]["replicas"] >= 2
    for name in ("orchestrator", "store", "recorder", "worker"):
        command = services[name]["command"]
        assert command[0] == name and "tcp/router:7447" in command
    assert "dexlab-data" in doc["volumes"]
    shards = [services["orchestrator"]["command"], services["orchestrator-1"]["command"]]
    assert [c[c.index("--shard") + 1] for c in shards] == ["0/${DEXLAB_SHARDS:-1}",
                                                          "1/${DEXLAB_SHARDS:-2}"]
    assert services["orchestrator-1"]["profiles"] == ["sharded"]
    recorders = [services["recorder"]["command"], services["recorder-1"]["command"]]
    assert [c[c.index("--shard") + 1] for c in recorders] == ["0/${DEXLAB_RECORDERS:-1}",
                                                             "1/${DEXLAB_RECORDERS:-2}"]
    assert services["recorder-1"]["profiles"] == ["sharded"]


@pytest.mark.skipif(shutil.which("docker-compose") is None,
                    reason="docker-compose v1 not installed")
def test_docker_compose_parses_it():
    out = subprocess.run(["docker-compose", "-f", str(ROOT / "compose.yaml"), "config", "-q"],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
