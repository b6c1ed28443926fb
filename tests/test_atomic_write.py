"""The one atomic writer: whole file or old file, modes from the umask, no temporary file left behind."""

from __future__ import annotations

import os
import stat

import pytest

from perception.data import atomic
from perception.data.atomic import write_bytes_atomic
from sim.recording import prepare_output, write_json_atomic


@pytest.fixture
def umask():
    old = os.umask(0o022)
    yield lambda m: os.umask(m)
    os.umask(old)


def _mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


def test_modes_follow_the_umask(tmp_path, umask):
    write_bytes_atomic(tmp_path / "a.bin", b"x")
    assert _mode(tmp_path / "a.bin") == 0o644
    umask(0o027)
    write_json_atomic(tmp_path / "b.json", {"k": 1})
    assert _mode(tmp_path / "b.json") == 0o640
    umask(0o022)
    assert _mode(prepare_output(tmp_path / "rec", overwrite=False)) == 0o755


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "report.json"
    target.write_bytes(b"old")

    def broken_replace(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(atomic.os, "replace", broken_replace)
    with pytest.raises(OSError, match="No space"):
        write_bytes_atomic(target, b"new and longer")
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]


def test_two_writers_never_share_a_temporary_name(tmp_path, monkeypatch):
    seen = []
    real = atomic.os.replace

    def spy(src, dst):
        seen.append(os.path.basename(src))
        real(src, dst)

    monkeypatch.setattr(atomic.os, "replace", spy)
    for k in range(20):
        write_bytes_atomic(tmp_path / "same.bin", str(k).encode())
    assert len(set(seen)) == 20 and (tmp_path / "same.bin").read_bytes() == b"19"
