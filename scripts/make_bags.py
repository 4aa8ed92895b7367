#!/usr/bin/env python3
"""Write the bundled simulated bags into bags/ (deterministic: same bytes every run).

    .venv/bin/python scripts/make_bags.py            # all of them
    .venv/bin/python scripts/make_bags.py demo       # one
"""
import sys
from pathlib import Path

from brain_motion_node.evaluation.synth import bundled_specs, write_stream_bag

ROOT = Path(__file__).resolve().parents[1]


def main(argv):
    specs = bundled_specs()
    names = argv or list(specs)
    for name in names:
        if name not in specs:
            print(f"make_bags: error: unknown bag {name!r} (known: {', '.join(specs)})", file=sys.stderr)
            return 2
        n = write_stream_bag(ROOT / "bags" / f"{name}.mcap", specs[name])
        print(f"bags/{name}.mcap: {n} IMU samples")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
