#!/usr/bin/env python3
"""A Monte Carlo on Ray: `fsvd montecarlo --runs N` as K shards, one Ray task each, merged.

    tools/ray_montecarlo.py --runs N --shards K [--out DIR] [--address ADDR] [...]
        [-- or any further flags of `fsvd montecarlo`, e.g. --case varied --aiding full]

Each task runs `fsvd montecarlo --runs N --shard I/K` in a temporary folder of its node and
returns the shard file through Ray's object store, so the nodes need the `fsvd` binary (the
same --fsvd path) but no shared file system. A task whose `fsvd` process dies (killed, out of
memory) is retried up to --max-retries times, as is one whose Ray worker dies; a shard that
`fsvd` refuses (bad flags, a scenario it cannot read) fails at once. The driver writes the
shards to DIR/shards/ and runs `fsvd montecarlo merge` into DIR: the summary, curves and plots
of `fsvd montecarlo --runs N` (README, "Monte Carlo in shards").

Without --address a local Ray instance is started (and stopped at the end); --address auto
joins a running one.
"""

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import ray

REPO = Path(__file__).resolve().parent.parent
# What `fsvd montecarlo merge` writes into DIR (and what an earlier campaign left there).
RESULTS = ("summary.json", "summary.md", "mean_curves.csv", "runs.csv", "shards")


class ShardDied(Exception):
    """The shard's `fsvd` process ended by a signal: worth another attempt."""


def shard_task(fsvd, runs, index, count, jobs, passthrough):
    """Flies shard `index` of `count`: (index, fsvd's report, the shard file's bytes), or
    (index, None, fsvd's refusal). Only a death raises, so only a death is retried."""
    folder = tempfile.mkdtemp(prefix=f"fsvd-shard-{index}-of-{count}-")
    try:
        command = [fsvd, "montecarlo", "--runs", str(runs), "--shard", f"{index}/{count}",
                   "--jobs", str(jobs), "--out", folder, "--json", *passthrough]
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode < 0:
            raise ShardDied(f"shard {index}/{count}: fsvd ended by signal {-done.returncode}")
        if done.returncode != 0:
            return index, None, done.stderr.strip() or f"shard {index}/{count}: exit {done.returncode}"
        return index, json.loads(done.stdout), (Path(folder) / "shard.bin").read_bytes()
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def fail(message):
    print(f"ray_montecarlo: error: {message}", file=sys.stderr)
    sys.exit(1)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, required=True, help="runs N (seeds 1..=N)")
    parser.add_argument("--shards", type=int, required=True, help="shards K (1 ≤ K ≤ N)")
    parser.add_argument("--out", type=Path, help="output folder (default logs/montecarlo-ray)")
    parser.add_argument("--address", help="a running Ray instance (`auto`, or HOST:PORT)")
    parser.add_argument("--cpus-per-shard", type=int, default=1,
                        help="Ray CPUs per task and the shard's `--jobs` (default 1)")
    parser.add_argument("--max-retries", type=int, default=3,
                        help="attempts after a shard's process dies (default 3)")
    parser.add_argument("--fsvd", default=None,
                        help="the fsvd binary (default target/release/fsvd, else fsvd on PATH)")
    parser.add_argument("--force", action="store_true", help="overwrite an earlier campaign in --out")
    parser.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    args, passthrough = parser.parse_known_args()
    passthrough = [a for a in passthrough if a != "--"]
    owned = {"--shard", "--out", "--runs", "--jobs", "--json", "--force"}
    clash = [a for a in passthrough if a.split("=")[0] in owned]
    if clash:
        fail(f"{clash[0]} is this script's to set, not passed through")
    if not 1 <= args.shards <= args.runs:
        fail(f"--shards {args.shards} must lie in [1, --runs {args.runs}]")
    if args.cpus_per_shard < 1 or args.max_retries < 0:
        fail("--cpus-per-shard must be at least 1 and --max-retries at least 0")
    built = REPO / "target" / "release" / "fsvd"
    fsvd = args.fsvd or (str(built) if built.is_file() else shutil.which("fsvd"))
    if not fsvd or not Path(fsvd).is_file():
        fail(f"no fsvd binary at {args.fsvd or built} (build it: cargo build --release)")
    fsvd = str(Path(fsvd).resolve())
    out = args.out or Path("logs/montecarlo-ray")
    earlier = [name for name in RESULTS if (out / name).exists()]
    if earlier and not args.force:
        fail(f"{out} already holds {earlier[0]} of an earlier campaign (--force overwrites)")

    # Ray prints its notices (a retried task, a dead worker) on stdout: everything but the one
    # JSON object goes to stderr.
    result = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    started = time.monotonic()
    if args.address:
        ray.init(address=args.address, log_to_driver=False, logging_level="WARNING")
    else:
        ray.init(include_dashboard=False, log_to_driver=False, logging_level="WARNING")
    try:
        task = ray.remote(num_cpus=args.cpus_per_shard, max_retries=args.max_retries,
                          retry_exceptions=True)(shard_task)
        pending = [task.remote(fsvd, args.runs, i, args.shards, args.cpus_per_shard, passthrough)
                   for i in range(args.shards)]
        shards = out / "shards"
        if shards.exists():
            shutil.rmtree(shards)
        shards.mkdir(parents=True)
        reports = []
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            try:
                index, report, data = ray.get(ready[0])
            except ray.exceptions.RayError as e:
                fail(str(e).strip().splitlines()[-1])
            if report is None:
                fail(data)
            folder = shards / f"shard-{index:04}"
            folder.mkdir()
            (folder / "shard.bin").write_bytes(data)
            reports.append(report)
            print(f"ray_montecarlo: {len(reports)}/{args.shards} shards done "
                  f"(shard {index}: seeds {report['seeds'][0]}..={report['seeds'][1]}, "
                  f"{report['wall_s']:.1f} s)", file=sys.stderr)
    finally:
        ray.shutdown()

    merge = [fsvd, "montecarlo", "merge", *sorted(str(p) for p in shards.iterdir()),
             "--out", str(out), "--force", "--json"]
    done = subprocess.run(merge, capture_output=True, text=True)
    if done.returncode != 0:
        fail(done.stderr.strip())
    summary = json.loads(done.stdout)
    wall_s = time.monotonic() - started
    if args.json:
        print(json.dumps({"summary": summary, "shards": sorted(reports, key=lambda r: r["shard"]),
                          "wall_s": wall_s}), file=result)
    else:
        print(f"ray_montecarlo: {args.runs} runs in {args.shards} shards, {wall_s:.1f} s; "
              f"merged into {out}/summary.md, summary.json, mean_curves.csv, runs.csv and plots",
              file=sys.stderr)


if __name__ == "__main__":
    main()
