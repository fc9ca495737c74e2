"""The sha256 of every file a build wrote (its state folder aside: timings live there), to show that a
restructuring changed no product: build the same recipe before and after, and compare.

    .venv/bin/python scripts/build_hashes.py BUILD_DIR > after.txt
    .venv/bin/python scripts/build_hashes.py BUILD_DIR --compare before.txt
"""

from __future__ import annotations

import argparse
import hashlib
import pathlib
import sys


def hashes(folder: pathlib.Path) -> dict[str, str]:
    """Relative path -> sha256 of every file below ``folder`` but ``.usdface/``."""
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = p.relative_to(folder)
        if p.is_file() and rel.parts[0] != ".usdface":
            out[rel.as_posix()] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=pathlib.Path)
    ap.add_argument("--compare", type=pathlib.Path, help="a listing written before: report every difference")
    args = ap.parse_args()
    now = hashes(args.folder)
    if args.compare is None:
        for rel, h in now.items():
            print(f"{h}  {rel}")
        return 0
    before = dict(reversed(line.split("  ", 1)) for line in args.compare.read_text().splitlines() if line)
    differ = sorted(k for k in set(now) | set(before) if now.get(k) != before.get(k))
    layers = [k for k in now if k.endswith((".usda", ".usdc", ".usd"))]
    print(f"{len(now)} files ({len(layers)} layers), {len(differ)} differ")
    for k in differ:
        print(f"  {k}: {before.get(k, 'missing')[:12]} -> {now.get(k, 'missing')[:12]}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
