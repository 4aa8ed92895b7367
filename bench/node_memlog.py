"""brain_motion_node with a memory log, for the soaks (bench/bench_team.py --node-cmd): every 5 s
(at a diagnostics tick) it appends to $BM_MEMLOG one JSON line: t, VmRSS, Python allocated
blocks, glibc mallinfo2 (in use, free, mmapped, arena), impacts and samples so far.

Run: BM_MEMLOG=out/memlog.jsonl .venv/bin/python bench/bench_team.py --soak 300 \
         --node-cmd ".venv/bin/python bench/node_memlog.py"
     .venv/bin/python bench/node_memlog.py --plot FIG.png "LABEL=LOG.jsonl" ...   # RSS and heap
"""
import ctypes, os, sys, time, json


def plot(out, specs):
    """VmRSS and the glibc heap in use over time, one line per LABEL=LOG.jsonl."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharex=True)
    for k, spec in enumerate(specs):
        label, path = spec.rsplit("=", 1)  # labels may hold "="
        recs = [json.loads(l) for l in open(path) if l.strip()]
        t = [r["t"] for r in recs]
        axes[0].plot(t, [r["rss_mb"] for r in recs], color=f"C{k}", label=label)
        axes[1].plot(t, [r["malloc_inuse_mb"] for r in recs], color=f"C{k}", label=label)
    axes[0].set_ylabel("node VmRSS, MB")
    axes[1].set_ylabel("glibc heap in use (mallinfo2), MB")
    for ax in axes:
        ax.set_xlabel("time since start, s")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7.5)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


if len(sys.argv) > 2 and sys.argv[1] == "--plot":
    plot(sys.argv[2], sys.argv[3:])
    sys.exit(0)

from brain_motion_node.ros import node as bm  # noqa: E402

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
