"""The output policy of every command that writes a result folder: refuse to replace an earlier result
unless asked, build the new one beside it, swap it in only when complete (docs/output-policy.md)."""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path

from perception.data.atomic import partial_dir, swap_in
from sim.errors import ConfigError


def check_out(out: Path, outputs: Sequence[str], overwrite: bool, flag: str = "--out") -> Path:
    """`out` may be new, or a folder; if it holds any of `outputs` they are replaced only with overwrite."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(flag, str(out), "exists and is not a folder")
    held = [n for n in outputs if (out / n).exists()]
    if held and not overwrite:
        raise ConfigError(flag, str(out), f"already holds {', '.join(held)} of an earlier run "
                                          "(--overwrite replaces them once the new run is complete)")
    return out


@contextlib.contextmanager
def staged_output(out: Path, outputs: Sequence[str], overwrite: bool, flag: str = "--out") -> Iterator[Path]:
    """Yield a fresh sibling folder to write into; on success its contents replace `outputs` in `out` (other
    files there stay); on any error, Ctrl-C or SIGTERM it is removed and `out` is untouched."""
    out = check_out(out, outputs, overwrite, flag)
    build = partial_dir(out)
    try:
        yield build
        swap_in(build, out, keep=lambda name: name not in outputs)
    except BaseException:
        shutil.rmtree(build, ignore_errors=True)
        raise
