"""descpp.heap: large blocks come from the heap once the thresholds are raised, not from fresh mappings."""
import json
import platform
import subprocess
import sys

import pytest

# Where glibc puts a 40 MB block: inside the brk heap (its pages stay mapped when freed) or in a
# fresh mmap (unmapped on free, faulted in again on the next call).
PROBE = """
import ctypes, json, sys
from descpp.heap import retain_freed_memory
retained = retain_freed_memory() if sys.argv[1] == "retain" else False
libc = ctypes.CDLL("libc.so.6")
libc.malloc.restype = libc.sbrk.restype = ctypes.c_void_p
libc.malloc.argtypes, libc.free.argtypes, libc.sbrk.argtypes = (ctypes.c_size_t,), (ctypes.c_void_p,), (ctypes.c_ssize_t,)
p = libc.malloc(40 << 20)
top = libc.sbrk(0)
print(json.dumps({"retained": retained, "in_heap": p < top and p + (40 << 20) <= top}))
libc.free(p)
"""


def _probe(mode: str) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only")
def test_large_blocks_come_from_the_heap_once_retained():
    assert _probe("default") == {"retained": False, "in_heap": False}  # above glibc's mmap threshold
    assert _probe("retain") == {"retained": True, "in_heap": True}


def test_retain_is_idempotent_and_the_enhancer_can_leave_it_alone(monkeypatch):
    import descpp.heap as heap
    from descpp import Enhancer

    calls = []
    monkeypatch.setattr(heap, "_retained", None)
    monkeypatch.setattr(heap, "_set_thresholds", lambda: calls.append(1) or True)
    Enhancer("orb", weights=None, device="cpu", dtype="fp32", retain_memory=False)
    assert calls == []
    Enhancer("orb", weights=None, device="cpu", dtype="fp32")
    assert heap.retain_freed_memory() is True and calls == [1]
