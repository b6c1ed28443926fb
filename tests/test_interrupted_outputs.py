"""Nothing already written is lost: a dataset or recording rebuilt over an old one and interrupted (an
error, SIGINT or SIGTERM mid-write) leaves the old one byte-identical and no temporary folder behind."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from perception.data.sample import Instance, Sample
from perception.data.writer import write_dataset


def _tree_digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _samples(n: int, seed: int, fail_at: int | None = None):
    rng = np.random.default_rng(seed)
    for k in range(n):
        if k == fail_at:
            raise RuntimeError("renderer crashed")
        kp = np.column_stack([rng.uniform(20, 100, 8), rng.uniform(20, 80, 8)])
        yield Sample(rng.integers(0, 255, (96, 128, 3), dtype=np.uint8),
                     (Instance(np.array([10.0, 10.0, 100.0, 80.0]), kp, np.full(8, 2)),), f"img{k:03d}.png")


def test_a_failed_overwrite_keeps_the_old_dataset(tmp_path):
    out = tmp_path / "ds"
    write_dataset(_samples(4, 0), out)
    (out / "notes.txt").write_text("mine")  # a user's own file beside the dataset
    before = _tree_digest(out)
    with pytest.raises(RuntimeError, match="crashed"):
        write_dataset(_samples(6, 1, fail_at=3), out, overwrite=True)
    assert _tree_digest(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    write_dataset(_samples(5, 2), out, overwrite=True)  # a complete overwrite replaces it, keeping notes.txt
    after = _tree_digest(out)
    assert after != before and after["notes.txt"] == before["notes.txt"]
    assert sum(k.startswith("images/") for k in after) == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def _teasim(*args) -> list[str]:
    return [sys.executable, "-c", "import sys; from harvest.cli import main; sys.exit(main(sys.argv[1:]))", *args]


def _as_from_a_terminal() -> None:
    """A child of a process that ignores SIGINT inherits the ignoring (pytest-xdist's workers do, as does a
    background job of a non-interactive shell); the user pressing Ctrl-C in a terminal runs teasim with the default."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_teasim_dataset_killed_mid_render_leaves_the_old_dataset(tmp_path, sig):
    out = tmp_path / "ds"
    write_dataset(_samples(3, 0), out)
    before = _tree_digest(out)
    proc = subprocess.Popen(_teasim("dataset", "--images", "40", "--images-per-tree", "40", "--seed", "5",
                                    "--out", str(out), "--overwrite"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env={**os.environ, "MUJOCO_GL": "egl"},
                            preexec_fn=_as_from_a_terminal)
    deadline = time.monotonic() + 120
    staged = []
    while time.monotonic() < deadline and proc.poll() is None and not staged:  # wait for images being written
        staged = [p for d in tmp_path.glob(".ds.partial-*") for p in d.rglob("*.png")]
        time.sleep(0.1)
    assert staged, "the render never started writing"
    proc.send_signal(sig)
    proc.wait(timeout=60)
    assert proc.returncode != 0
    assert _tree_digest(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    err = proc.stderr.read()
    assert b"Traceback" not in err and (b"interrupted" in err or proc.returncode == 128 + signal.SIGTERM)


EPISODE = ["episode", "--config", "assets/scenes/ci.toml", "--detector", "oracle", "--targets", "1", "--frames", "4"]


@pytest.mark.slow
def test_an_earlier_episode_is_never_replaced_silently_nor_lost_to_an_interrupt(tmp_path):
    from harvest.cli import main

    out = tmp_path / "ep"
    assert main([*EPISODE, "--out", str(out)]) == 0
    before = _tree_digest(out)
    assert set(before) == {"report.json", "episode.rrd"}
    assert main([*EPISODE, "--seed", "1", "--out", str(out)]) == 2  # no --overwrite: refused, nothing touched
    assert _tree_digest(out) == before
    # 20 frames per target: a run several seconds long, so the signal lands mid-episode even on a quiet machine
    proc = subprocess.Popen(_teasim(*EPISODE, "--seed", "1", "--targets", "3", "--frames", "20", "--overwrite",
                                    "--out", str(out)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, preexec_fn=_as_from_a_terminal)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None and not list(tmp_path.glob(".ep.partial-*/.*rrd*")):
        time.sleep(0.1)
    time.sleep(1.0)  # mid-episode: the recording is being written
    assert proc.poll() is None, "the episode ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=60)
    err = proc.stderr.read()
    assert proc.returncode == 130 and b"Traceback" not in err, err.decode()[-2000:]
    assert _tree_digest(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep"]
