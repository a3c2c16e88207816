"""Time to generate the default dataset (the paper's 400 robots x 200 targets), as `armfleet generate` does.

Usage: python benchmarks/generate.py [--per-platform 100] [--targets 200] [--again]
"""

import argparse
import time

from armfleet.data import GenerateConfig, TargetConfig, generate, summarize


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--per-platform", type=int, default=100)
    parser.add_argument("--targets", type=int, default=200)
    parser.add_argument("--again", action="store_true", help="generate a second time, with the programs compiled")
    args = parser.parse_args()
    t = time.perf_counter()
    ds = generate(GenerateConfig(per_platform=args.per_platform, targets=TargetConfig(count=args.targets)))
    dt = time.perf_counter() - t
    for row in summarize(ds):
        print(row)
    print(f"robots={len(ds.robots)} targets={len(ds.targets)} valid={ds.valid.mean():.4f}")
    print(f"generate_seconds={dt:.1f}")
    if args.again:  # the same dataset again in this process: its programs compiled, the rest of the cost
        t = time.perf_counter()
        generate(GenerateConfig(per_platform=args.per_platform, targets=TargetConfig(count=args.targets)))
        dt2 = time.perf_counter() - t
        print(f"generate_seconds_compiled={dt2:.1f}  (the second run in this process: {dt - dt2:.1f} s of the "
              f"first was compiling and first-call costs)")


if __name__ == "__main__":
    main()
