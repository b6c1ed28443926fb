"""A non-editable install (the wheel) carries the shipped weights and scene files and runs the default episode."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_wheel_install_runs_the_default_episode_on_the_shipped_weights(tmp_path):
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", str(REPO), "--no-deps", "--no-build-isolation", "-w", str(tmp_path / "wheel")],
                   check=True, cwd=tmp_path)
    (wheel,) = (tmp_path / "wheel").glob("teasim-*.whl")
    site = tmp_path / "site"
    subprocess.run([*pip, "install", "--no-deps", "--target", str(site), str(wheel)], check=True, cwd=tmp_path)
    assert (site / "assets" / "weights" / "ecs-tea.pt").is_file() and (site / "assets" / "scenes" / "ci.toml").is_file()
    env = {**os.environ, "PYTHONPATH": str(site)}
    where = subprocess.run([sys.executable, "-c", "import harvest, perception, sim, assets; "
                            "print(harvest.__file__, perception.__file__, sim.__file__, assets.__file__)"],
                           env=env, cwd=tmp_path, capture_output=True, text=True, check=True).stdout.split()
    assert all(p.startswith(str(site)) for p in where), where  # not the source tree
    out = tmp_path / "ep"
    run = subprocess.run([sys.executable, "-c", "import sys; from harvest.cli import main; sys.exit(main(sys.argv[1:]))",
                          "episode", "--config", str(site / "assets/scenes/ci.toml"), "--targets", "1", "--frames", "4",
                          "--no-rrd", "--out", str(out)], env=env, cwd=tmp_path, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["config"]["detector"] == "ecs-tea" and report["targets"]


def test_missing_weights_are_an_error_not_a_silent_oracle(monkeypatch, tmp_path):
    import harvest.detectors as D
    from sim.errors import ConfigError

    monkeypatch.setattr(D, "ECS_TEA_WEIGHTS", tmp_path / "gone.pt")
    with pytest.raises(ConfigError, match="gone.pt are missing"):
        D.resolve_detector(None)
    assert D.resolve_detector("oracle") == "oracle"
