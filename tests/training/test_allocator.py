"""keep_freed_memory: a discriminator's updates reuse their freed blocks instead of faulting in fresh pages."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

# In a fresh process, a thread runs 10 updates of a run4-sized discriminator (2 x 1024 nets, a
# 60-frame global window: its first layer is 31 MB; weight decay in the loss, as autograd does it) and prints each update's minor page faults
# (a first touch of a fresh 4 KB page).
PROBE = """
import json, resource, sys, threading
import torch
if sys.argv[1] == "kept":
    from sb3_tempo.training.allocator import keep_freed_memory
    assert keep_freed_memory() and keep_freed_memory()
from sb3_tempo.discriminators import TempoDiscriminator
torch.set_num_threads(1)
torch.manual_seed(0)
disc = TempoDiscriminator(windows=(1, 60), weight_decay=1e-4)
optimizer = torch.optim.Adam(disc.parameters(), lr=1e-4)
ref, pol = (torch.randn(32, 60, disc.character.state_size) for _ in range(2))
faults = []
def updates():
    for _ in range(10):
        before = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
        loss, _ = disc.loss(ref, pol)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        faults.append(resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - before)
thread = threading.Thread(target=updates)
thread.start()
thread.join()
print(json.dumps(faults))
"""


def update_faults(mode: str) -> list[int]:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_kept_memory_spares_the_updates_page_faults():
    system, kept = update_faults("system"), update_faults("kept")
    first_layer_pages = 1024 * 60 * 127 * 4 // 4096
    # after three updates to settle in: glibc's settings fault in about a first layer's worth of
    # fresh pages or more on every update; kept, the blocks are taken again (rarely one fresh one)
    assert sum(system[3:]) > 5 * first_layer_pages
    assert sum(kept[3:]) < sum(system[3:]) / 4
