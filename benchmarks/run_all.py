"""Run every benchmark in benchmarks/ and print one table with the targets beside the figures.

Usage: ``.venv/bin/python benchmarks/run_all.py [--only NAME ...] [--json OUT.json]``

Each ``benchmarks/bench_*.py`` defines ``run() -> list[dict]`` with rows
``{"name", "value", "unit", "target"}`` (target: a string such as "<= 1 s", or None).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import resource
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def machine_description() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 2**20:.0f} GiB RAM"
    except (OSError, ValueError, IndexError):
        pass
    return f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPUs ({cpu}){mem}, Python {platform.python_version()}"


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(HERE.parent))
    spec.loader.exec_module(module)
    return module


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", help="benchmark file stems to run (e.g. bench_tensor_voting)")
    parser.add_argument("--json", type=Path, help="also write the rows as JSON here")
    args = parser.parse_args(argv)
    files = sorted(HERE.glob("bench_*.py"))
    if args.only:
        files = [f for f in files if f.stem in args.only or f.stem.removeprefix("bench_") in args.only]
    print(f"machine: {machine_description()}")
    rows, failed = [], []
    for path in files:
        t0 = time.perf_counter()
        try:
            module_rows = _load(path).run()
        except Exception as exc:  # report and continue: one broken benchmark must not hide the rest
            failed.append(path.stem)
            print(f"{path.stem}: FAILED: {type(exc).__name__}: {exc}", file=sys.stderr)
            continue
        for row in module_rows:
            rows.append({"suite": path.stem.removeprefix("bench_"), **row})
        print(f"  ({path.stem} took {time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    width = max([len(r["name"]) for r in rows] + [10])
    print(f"\n{'suite':<14} {'figure':<{width}} {'value':>12} {'unit':<8} target")
    for r in rows:
        value = r["value"]
        shown = f"{value:12.4g}" if isinstance(value, int | float) else f"{value!s:>12}"
        print(f"{r['suite']:<14} {r['name']:<{width}} {shown} {r.get('unit', ''):<8} {r.get('target') or ''}")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak memory of this process: {peak_mb:.0f} MB")
    if args.json:
        from facemanifold.io.atomic import write_json

        write_json(args.json, {"machine": machine_description(), "rows": rows, "peak_rss_mb": peak_mb})
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
