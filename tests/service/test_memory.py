"""Memory the allocator keeps free goes back to the system (service.memory)."""

import subprocess
import sys

FRAGMENTED = """
from service import memory

def rss_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1]) / 1024

# 160 MB of heap blocks (each below malloc's mmap threshold), freed but for one in 50:
# those pin the heap, so free() alone gives almost none of it back.
blocks = [bytearray(4000) for _ in range(40_000)]
kept = blocks[::50]
del blocks
before = rss_mb()
print(memory.trim(), before, rss_mb())
"""


def test_a_trim_gives_back_the_free_pages_a_fragmented_heap_holds():
    out = subprocess.run([sys.executable, "-c", FRAGMENTED], capture_output=True, text=True,
                         check=True).stdout.split()
    trimmed, before, after = out[0] == "True", float(out[1]), float(out[2])
    assert trimmed  # glibc, as on every machine the service is built for
    assert before > 150 and after < before - 100
