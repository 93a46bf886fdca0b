#!/usr/bin/env python3
"""Runs a `gtex batch` manifest's jobs as Ray tasks, through the gtex Python package.

    python examples/ray_bake.py examples/batch/manifest.json --output-dir baked/
    python examples/ray_bake.py jobs.json --address auto      # on a running Ray cluster

Each job is one task: it plans the manifest (cheap: file hashes) and bakes its job with
`gtex.run_job`, which skips an output that exists. Outputs are named by the content hash of
their inputs and options and written atomically, so the outputs are byte-identical to
`gtex batch` and to `gtex bake` with the same options, whatever the order the tasks run in or
the machines they run on, and a rerun after an interruption bakes only what is missing.

On a cluster the manifest, its inputs and the output folder must be on storage every node mounts
at the same path (the paths are made absolute here), and every node needs the package
(`pip install .` from the gtex repository, or its wheel via a runtime_env). Without Ray the same
jobs map onto any array-job engine: `gtex.plan(manifest)["jobs"][i]["name"]` for task index i,
then `gtex.run_job(manifest, name)` (or `gtex batch` on one machine) - see README, "Batches".
"""

import argparse
import json
import os
import sys
import time

import ray

import gtex


@ray.remote
def bake_job(manifest, name, output_dir):
    """One job; a failure comes back as a report so the other jobs go on."""
    import gtex as g  # imported in the worker process

    try:
        return g.run_job(manifest, name, output_dir)
    except g.GtexError as e:
        return {"name": name, "status": "failed", "error": str(e)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("manifest")
    ap.add_argument("--output-dir", help="instead of the manifest's output_dir")
    ap.add_argument("--address", help="a Ray cluster's address (default: start Ray locally)")
    ap.add_argument("--num-cpus", type=int, default=2, help="CPUs of the local Ray instance")
    ap.add_argument("--json", action="store_true", help="print the run's report as one JSON object")
    a = ap.parse_args(argv)

    t0 = time.perf_counter()
    manifest = os.path.abspath(a.manifest)
    output_dir = os.path.abspath(a.output_dir) if a.output_dir else None
    plan = gtex.plan(manifest, output_dir)
    if a.address:
        ray.init(address=a.address)
    else:
        ray.init(num_cpus=a.num_cpus, include_dashboard=False, log_to_driver=False)
    try:
        reports = ray.get([bake_job.remote(manifest, j["name"], output_dir) for j in plan["jobs"]])
    finally:
        ray.shutdown()
    reports += [{"name": j["name"], "status": "failed", "error": j["error"]} for j in plan["invalid"]]
    counts = {s: sum(r["status"] == s for r in reports) for s in ("baked", "cached", "failed")}
    summary = {"manifest": manifest, "output_dir": plan["output_dir"], **counts, "seconds": time.perf_counter() - t0, "jobs": reports}
    [print(f"ray_bake: error: {r['error']}", file=sys.stderr) for r in reports if r["status"] == "failed"]
    if a.json:
        print(json.dumps(summary))
    else:
        print(
            f"{len(reports)} jobs: {counts['baked']} baked, {counts['cached']} cached, {counts['failed']} failed "
            f"({summary['seconds']:.2f} s with Ray); outputs in {plan['output_dir']}",
            file=sys.stderr,
        )
    return 1 if counts["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
