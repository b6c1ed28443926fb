"""Writing where one cannot (an --out that is a file, a read-only folder) is a clear error naming the path."""

from __future__ import annotations

import pytest

from harvest.cli import main


@pytest.mark.parametrize("argv", [
    ["scene", "--seconds", "0.02", "--fps", "50"],
    ["batch", "--seeds", "0", "--detector", "oracle", "--config", "assets/scenes/ci.toml", "--targets", "1"],
])
def test_out_that_is_a_file(tmp_path, capsys, argv):
    f = tmp_path / "taken"
    f.write_text("precious")
    code = main([*argv, "--out", str(f)])
    err = capsys.readouterr().err
    assert code == 2 and str(f) in err and "Traceback" not in err
    assert f.read_text() == "precious"



@pytest.mark.parametrize("sub", ["", "below/it"])
def test_episode_out_on_a_file_is_an_os_error_named_not_a_traceback(tmp_path, capsys, sub):
    f = tmp_path / "taken"
    f.write_text("precious")
    out = f / sub if sub else f
    code = main(["episode", "--detector", "oracle", "--config", "assets/scenes/ci.toml", "--targets", "1",
                 "--no-rrd", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "taken" in err and "Traceback" not in err
    assert f.read_text() == "precious"
