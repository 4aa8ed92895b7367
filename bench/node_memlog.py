"""brain_motion_node with a memory log, for the soaks (bench/bench_team.py --node-cmd): every 5 s
(at a diagnostics tick) it appends to $BM_MEMLOG one JSON line: t, VmRSS, Python allocated
blocks, glibc mallinfo2 (in use, free, mmapped, arena), impacts and samples so far.

Run: BM_MEMLOG=out/memlog.jsonl .venv/bin/python bench/bench_team.py --soak 300 \
         --node-cmd ".venv/bin/python bench/node_memlog.py"
"""
import ctypes, os, sys, time, json
from brain_motion_node.ros import node as bm

class MI2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                              "fsmblks", "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MI2
path = os.environ["BM_MEMLOG"]
t0 = time.monotonic()
last = [0.0]
orig = bm.BrainMotionShell._publish_diagnostics

def rss():
    for l in open("/proc/self/status"):
        if l.startswith("VmRSS:"):
            return int(l.split()[1]) / 1024

def patched(self):
    orig(self)
    now = time.monotonic()
    if now - last[0] >= 5.0:
        last[0] = now
        m = libc.mallinfo2()
        rec = {"t": now - t0, "rss_mb": rss(), "py_blocks": sys.getallocatedblocks(),
               "malloc_inuse_mb": m.uordblks / 2**20, "malloc_free_mb": m.fordblks / 2**20,
               "malloc_mmap_mb": m.hblkhd / 2**20, "arena_mb": m.arena / 2**20,
               "impacts": sum(len(c.pipeline.impacts) for c in self.channels),
               "samples_in": sum(c.pipeline.counters()["samples_in"] for c in self.channels)}
        with open(path, "a") as f:
            f.write(json.dumps(rec) + "\n")

bm.BrainMotionShell._publish_diagnostics = patched
sys.exit(bm.main())
