"""`teasim episode --threads`: torch's thread count is the flag's for the episode only (a later caller in the same
process gets its own back), and the oracle never imports torch for it."""

import subprocess
import sys

import torch

from harvest.commands.episode import torch_threads


def test_the_thread_count_is_set_for_the_block_and_restored():
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        with torch_threads(1):
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2
        with torch_threads(None):
            assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_no_torch_import_when_untouched():
    code = ("import sys; from harvest.commands.episode import torch_threads\n"
            "with torch_threads(None): pass\n"
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
