"""What unloading the root's payload saves: open time, memory and bytes of layers opened.

    python benchmarks/payload.py DIR/face.usda [--repeats 5]

Each measurement runs in a fresh process (so the layer registry is empty and the peak resident set
is the stage's own; USD's plugins are loaded before the clock starts): ``Usd.Stage.Open`` with ``LoadAll`` (USD's default, what usdface's commands use)
and with ``LoadNone``, then a traversal of every prim and a read of every attribute's value at the
first time code (what a viewer does to draw a frame), then of every time sample (playing the take).
Reported: the median over the repeats of the times, the peak resident set above that of a process that
imported ``pxr`` (crate layers are read lazily: what is not read is not resident),
and the layers the stage opened with their bytes on disk.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

CHILD = r"""
import json, os, resource, sys, time
from pxr import Sdf, Usd
mode = sys.argv[2]
Usd.Stage.CreateInMemory(); Sdf.Layer.CreateAnonymous(".usdc")  # plugins loaded before the clock starts
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
stage = Usd.Stage.Open(sys.argv[1], Usd.Stage.LoadAll if mode == "all" else Usd.Stage.LoadNone)
t1 = time.perf_counter()
n = 0
for prim in stage.Traverse():
    for attr in prim.GetAttributes():
        attr.Get(stage.GetStartTimeCode())
        n += 1
t2 = time.perf_counter()
rss_frame = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
for prim in stage.Traverse():  # the whole take, as a viewer playing it reads it
    for attr in prim.GetAttributes():
        for t in attr.GetTimeSamples():
            attr.Get(t)
t3 = time.perf_counter()
layers = [l.realPath for l in stage.GetUsedLayers() if not l.anonymous]
print(json.dumps({"open_s": t1 - t0, "read_s": t2 - t0, "play_s": t3 - t0, "attributes": n,
                  "prims": len(list(stage.Traverse())), "rss_mb": (rss_frame - base) / 1024,
                  "rss_play_mb": (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) / 1024,
                  "layers": {os.path.basename(p): os.path.getsize(p) for p in layers}}))
"""


def measure(root: str, mode: str, repeats: int) -> dict:
    runs = []
    for _ in range(repeats):  # a fresh process each: an empty layer registry, its own peak memory
        out = subprocess.run([sys.executable, "-c", CHILD, root, mode], capture_output=True, text=True, check=True)
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    first = runs[0]
    return {"open_s": statistics.median(r["open_s"] for r in runs),
            "read_s": statistics.median(r["read_s"] for r in runs),
            "play_s": statistics.median(r["play_s"] for r in runs),
            "rss_mb": statistics.median(r["rss_mb"] for r in runs),
            "rss_play_mb": statistics.median(r["rss_play_mb"] for r in runs), "prims": first["prims"],
            "attributes": first["attributes"], "layers": first["layers"],
            "bytes": sum(first["layers"].values())}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", help="a composed root layer (face.usda)")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    root = os.path.abspath(args.root)
    results = {mode: measure(root, mode, args.repeats) for mode in ("all", "none")}
    for mode, r in results.items():
        print(f"{'loaded' if mode == 'all' else 'unloaded':>8}: open {r['open_s'] * 1e3:7.1f} ms, + first frame read "
              f"{r['read_s'] * 1e3:7.1f} ms (peak RSS +{r['rss_mb']:.1f} MB), + every time sample "
              f"{r['play_s'] * 1e3:7.1f} ms (+{r['rss_play_mb']:.1f} MB), {r['prims']} prims, "
              f"{r['attributes']} attributes, {len(r['layers'])} layers, {r['bytes'] / 1e6:.2f} MB on disk")
    a, n = results["all"], results["none"]
    print(f"unloading saves {1 - n['open_s'] / a['open_s']:.0%} of the open time, "
          f"{1 - n['read_s'] / a['read_s']:.0%} of open + first frame, {a['rss_mb'] - n['rss_mb']:.1f} MB of memory "
          f"({a['rss_play_mb'] - n['rss_play_mb']:.1f} MB once the take is read), "
          f"{(a['bytes'] - n['bytes']) / 1e6:.2f} MB of layers not opened: "
          f"{', '.join(sorted(set(a['layers']) - set(n['layers'])))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
