"""Scale-out: a fleet of ROBOTS x TARGETS generated as shards by the local executor (this process), by worker
processes (``processes``, the CLI's default) and by Ray, same machine.

Prints, per executor, robots per second and the peak resident memory of the driver process (each executor runs
in a fresh child process so the peaks are its own), then the ratios against local and the check that all wrote
the same data (the shards' bytes). The driver's memory must not grow with the number of robots: the shards are
written by the work units, only small counts come back.

Usage: python benchmarks/scale.py [--robots 10000] [--targets 200] [--workers 2] [--shard-robots 64]
                                  [--executors local,processes,ray]
       python benchmarks/scale.py --one local|processes|ray --out DIR ...   (the child: one executor, one run)
"""

import argparse
import hashlib
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def child(args):
    from armfleet.data import GenerateConfig, TargetConfig
    from armfleet.data.shards import write_dataset
    from armfleet.executors import ExecutorConfig, make_executor

    platforms = ("yumi", "gen3", "panda", "baxter")
    cfg = GenerateConfig(platforms=platforms, per_platform=args.robots // len(platforms),
                         targets=TargetConfig(count=args.targets))
    executor = make_executor(ExecutorConfig(name=args.one, workers=None if args.one == "local" else args.workers))
    start = time.perf_counter()
    counts = write_dataset(cfg, args.out, executor=executor, shard_robots=args.shard_robots)
    seconds = time.perf_counter() - start
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"robots": sum(c["robots"] for c in counts.values()), "seconds": seconds, "peak_mb": peak_mb}))


def digest(directory: Path) -> str:
    h = hashlib.sha256()
    for f in sorted((directory / "shards").glob("*.npz")):
        h.update(f.read_bytes())
    return h.hexdigest()


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--robots", type=int, default=10_000)
    parser.add_argument("--targets", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--shard-robots", type=int, default=64)
    parser.add_argument("--executors", default="local,processes,ray")
    parser.add_argument("--one", choices=("local", "processes", "ray"))
    parser.add_argument("--out")
    args = parser.parse_args()
    if args.one:
        return child(args)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.executors.split(","):
            out = Path(tmp) / name
            proc = subprocess.run([sys.executable, __file__, "--one", name, "--out", str(out), "--robots",
                                   str(args.robots), "--targets", str(args.targets), "--workers", str(args.workers),
                                   "--shard-robots", str(args.shard_robots)], capture_output=True, text=True)
            if proc.returncode != 0:
                sys.exit(f"{name} failed:\n{proc.stderr[-3000:]}")
            results[name] = json.loads(proc.stdout.strip().splitlines()[-1])
            results[name]["digest"] = digest(out)
            r = results[name]
            print(f"{name}: robots={r['robots']} targets={args.targets} seconds={r['seconds']:.1f} "
                  f"robots_per_s={r['robots'] / r['seconds']:.2f} driver_peak_rss_mb={r['peak_mb']:.0f}")
    for name in results:
        if name != "local" and "local" in results:
            print(f"{name}_over_local_speed={results['local']['seconds'] / results[name]['seconds']:.2f}x  "
                  f"(workers={args.workers})")
    print(f"same_data={len({r['digest'] for r in results.values()}) == 1}")
    for name in ("ray", "processes"):
        if name in results:
            per_robot = results[name]["seconds"] * args.workers / results[name]["robots"]
            print(f"cpu_seconds_per_robot={per_robot:.3f}  ({name}, {args.targets} targets)")
            break

if __name__ == "__main__":
    main()
