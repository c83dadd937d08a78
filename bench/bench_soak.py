"""Memory over time: the RSS slope of a simulated session's nodes alone and of its recorder
alone, side by side over the same hour.

    scripts/in-netns.sh python bench/bench_soak.py                      # 60 min, ~1 h 2 min
    scripts/in-netns.sh python bench/bench_soak.py --minutes 10 --trace --json

Two processes run together: `exo_sim --no-bag` (the four nodes, the plant on a virtual bus,
one process, no recorder) and `exo_record` recording what they publish (the recorder alone, its
bag growing with the session). Every `--interval` s the RSS of each (VmRSS) and the bag's size
on disk are sampled; the slope is the least-squares line through the samples after the first
`--skip` minutes (start-up, DDS discovery, the first bag chunks), in MB/h. Why both: a bag's
index grows with the session by design (one entry per chunk), the loop's own structures must
not (issue 21: nodes ≤ 1 MB/h).

`--trace`: the nodes' process runs under tracemalloc (one frame) and writes, at the end of the
skip and then every `--interval` × 30 s, the allocation sites whose live memory grew most since
the end of the skip (`--trace-out`, default the run's folder): what grows, by file and line.
tracemalloc slows the process (every allocation is recorded), so a traced run's slope is not
the product's; run it to find a growth, and without it to measure one.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import _common  # noqa: F401 - sys.path: exo_ros of this checkout
from _common import ROOT

MB = 1024.0 * 1024.0


def rss_bytes(pid: int) -> float:
    """VmRSS of `pid` in bytes (NaN once it has exited)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return float(line.split()[1]) * 1024.0
    except OSError:
        pass
    return float("nan")


def dir_bytes(path: Path) -> float:
    """Bytes on disk under `path` (0 before it exists)."""
    return float(sum(p.stat().st_size for p in path.rglob("*") if p.is_file())) \
        if path.exists() else 0.0


def slope_mb_per_h(samples: list[tuple[float, float]]) -> float:
    """Least-squares slope of (s, bytes) in MB/h; NaN with fewer than 3 samples."""
    points = [(t, v) for t, v in samples if v == v]
    if len(points) < 3:
        return float("nan")
    n = len(points)
    mt = sum(t for t, _ in points) / n
    mv = sum(v for _, v in points) / n
    var = sum((t - mt) ** 2 for t, _ in points)
    cov = sum((t - mt) * (v - mv) for t, v in points)
    return cov / var * 3600.0 / MB if var > 0 else float("nan")


def _describe(obj: Any) -> str:
    """A referrer in one line: its type, and where it helps, what it is."""
    kind = type(obj).__qualname__
    if isinstance(obj, dict):
        return f"dict with keys {sorted(map(str, obj))[:8]}"
    if isinstance(obj, (list, tuple)):
        return f"{kind} of {len(obj)}"
    if hasattr(obj, "__dict__") or hasattr(obj, "__slots__"):
        return f"{type(obj).__module__}.{kind}"
    return kind


def _holders(top: list[Any], sites: int = 3, depth: int = 3) -> list[str]:
    """For the growing exo_ros sites among `top`, what holds one object allocated there (a
    chain of referrers, `depth` deep): who keeps the growth alive."""
    import gc
    import tracemalloc

    wanted = [(s.traceback[0].filename, s.traceback[0].lineno) for s in top
              if s.size_diff > 0 and "/exo_ros/" in s.traceback[0].filename][:sites]
    if not wanted:
        return []
    found: dict[tuple[str, int], Any] = {}
    objects = gc.get_objects()
    for obj in objects:
        tb = tracemalloc.get_object_traceback(obj)
        if tb is not None and (tb[0].filename, tb[0].lineno) in wanted:
            found.setdefault((tb[0].filename, tb[0].lineno), obj)
            if len(found) == len(wanted):
                break
    lines = []
    for (filename, lineno), obj in found.items():
        chain, current = [], obj
        for _ in range(depth):
            refs = [r for r in gc.get_referrers(current)
                    if r is not found and r is not objects and type(r).__name__ != "frame"]
            if not refs:
                break
            current = refs[0]
            chain.append(_describe(current))
        lines.append(f"  held: {filename}:{lineno} {_describe(obj)} <- " + " <- ".join(chain))
    del objects
    return lines


def trace_child(argv: list[str]) -> int:
    """`--child-sim`: exo_sim's main under tracemalloc, growth reports on a thread."""
    import tracemalloc

    out = Path(os.environ["EXO_SOAK_TRACE_OUT"])
    skip, every = float(os.environ["EXO_SOAK_SKIP_S"]), float(os.environ["EXO_SOAK_EVERY_S"])
    tracemalloc.start(1)

    def report() -> None:
        time.sleep(skip)
        base = tracemalloc.take_snapshot()
        started = time.monotonic()
        while True:
            time.sleep(every)
            snap = tracemalloc.take_snapshot()
            top = snap.compare_to(base, "lineno")[:25]
            lines = [f"# {time.monotonic() - started:.0f} s after the skip; traced "
                     f"{tracemalloc.get_traced_memory()[0] / MB:.1f} MB"]
            lines += [f"{s.size_diff / 1024:+10.1f} KiB {s.count_diff:+8d} blocks  "
                      f"{s.traceback[0].filename}:{s.traceback[0].lineno}" for s in top]
            lines += _holders(top)
            with out.open("a") as f:
                f.write("\n".join(lines) + "\n\n")

    threading.Thread(target=report, daemon=True).start()
    from exo_ros.cli.exo_sim import main

    return main(argv)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=60.0, help="soak length (60)")
    p.add_argument("--skip", type=float, default=3.0, help="minutes left out of the slope (3)")
    p.add_argument("--interval", type=float, default=10.0, help="s between samples (10)")
    p.add_argument("--rate", type=float, default=500.0, help="the nodes' rate, Hz (500)")
    p.add_argument("--trace", action="store_true", help="tracemalloc the nodes (see above)")
    p.add_argument("--trace-out", type=Path, help="where --trace writes (default: run folder)")
    p.add_argument("--keep", action="store_true", help="keep the run's folder (bag, logs)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    args = p.parse_args(argv)
    if os.environ.get("EXO_IN_NETNS") != "1":
        raise SystemExit("run it in a network namespace: scripts/in-netns.sh python "
                         "bench/bench_soak.py")
    seconds = args.minutes * 60.0
    run = Path(tempfile.mkdtemp(prefix="exo_soak_"))
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", OPENBLAS_NUM_THREADS="1",
               PYTHONUNBUFFERED="1")
    sim_args = ["--no-bag", "--quiet", "--out", str(run / "sim"), "--rate", f"{args.rate:g}",
                "--duration", f"{seconds + 30.0:g}"]
    trace_out = args.trace_out or run / "tracemalloc.txt"
    if args.trace:
        env.update(EXO_SOAK_TRACE_OUT=str(trace_out), EXO_SOAK_SKIP_S=str(args.skip * 60.0),
                   EXO_SOAK_EVERY_S=str(args.interval * 30.0))
        sim_cmd = [sys.executable, str(Path(__file__)), "--child-sim", *sim_args]
    else:
        sim_cmd = [sys.executable, "-m", "exo_ros.cli.exo_sim", *sim_args]
    bag = run / "bag"
    rec_cmd = [sys.executable, "-m", "exo_ros.cli.exo_record", "--out", str(bag),
               "--duration", f"{seconds + 10.0:g}"]
    logs = {name: (run / f"{name}.log").open("w") for name in ("nodes", "recorder")}
    procs = {"nodes": subprocess.Popen(sim_cmd, cwd=ROOT, env=env, stdout=logs["nodes"],
                                       stderr=subprocess.STDOUT)}
    time.sleep(5.0)  # the nodes first: the recorder discovers their topics' types
    procs["recorder"] = subprocess.Popen(rec_cmd, cwd=ROOT, env=env, stdout=logs["recorder"],
                                         stderr=subprocess.STDOUT)
    samples: dict[str, list[tuple[float, float]]] = {"nodes": [], "recorder": [], "bag": []}
    t0 = time.monotonic()
    try:
        while (t := time.monotonic() - t0) < seconds:
            for name, proc in procs.items():
                samples[name].append((t, rss_bytes(proc.pid)))
            samples["bag"].append((t, dir_bytes(bag)))
            dead = [n for n, pr in procs.items() if pr.poll() is not None]
            if dead:
                raise SystemExit(f"{dead} ended early; logs in {run}")
            if not args.json:
                print(f"{t / 60:5.1f} min  nodes {samples['nodes'][-1][1] / MB:6.1f} MB  "
                      f"recorder {samples['recorder'][-1][1] / MB:6.1f} MB  bag "
                      f"{samples['bag'][-1][1] / MB:7.1f} MB", flush=True)
            time.sleep(args.interval)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.terminate()
        for proc in procs.values():
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
        for f in logs.values():
            f.close()
    skip = args.skip * 60.0
    result: dict[str, Any] = {"minutes": args.minutes, "skip_minutes": args.skip,
                              "rate_hz": args.rate, "traced": args.trace,
                              "load_average": os.getloadavg()}
    for name, series in samples.items():
        kept = [(t, v) for t, v in series if t >= skip]
        result[name] = {"slope_mb_per_h": slope_mb_per_h(kept),
                        "first_mb": kept[0][1] / MB if kept else float("nan"),
                        "last_mb": kept[-1][1] / MB if kept else float("nan"),
                        "samples": len(kept)}
    if args.trace:
        result["trace"] = str(trace_out)
    if args.keep or args.trace:
        result["folder"] = str(run)
    else:
        import shutil

        shutil.rmtree(run, ignore_errors=True)
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"\n| process | RSS after {args.skip:g} min (MB) | at {args.minutes:g} min (MB) "
          "| slope (MB/h) |\n| --- | ---: | ---: | ---: |")
    for name, label in (("nodes", "exo_sim --no-bag (the nodes)"),
                        ("recorder", "exo_record (the recorder)"), ("bag", "the bag on disk")):
        r = result[name]
        print(f"| {label} | {r['first_mb']:.1f} | {r['last_mb']:.1f} "
              f"| {r['slope_mb_per_h']:.2f} |")
    if args.trace:
        print(f"\ntracemalloc growth: {trace_out}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child-sim":
        raise SystemExit(trace_child(sys.argv[2:]))
    raise SystemExit(main())
