"""examples/ray_bake.py in Ray's local mode (ray.init(num_cpus=2)): the manifest's outputs
byte-identical to `gtex batch`, a rerun all cache hits, and the wall times of both printed."""

import json
import os
import subprocess
import sys
import time

import pytest

from conftest import GTEX, MANIFEST, ROOT, outputs

if os.environ.get("GTEX_REQUIRE_RAY") != "1":
    pytest.importorskip("ray")


def ray_bake(out):
    p = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "ray_bake.py"), str(MANIFEST), "--output-dir", str(out), "--num-cpus", "2", "--json"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_ray_outputs_equal_gtex_batch(tmp_path):
    t0 = time.perf_counter()
    subprocess.run([GTEX, "batch", str(MANIFEST), "--output-dir", str(tmp_path / "batch"), "--workers", "2", "-q"], check=True)
    batch_s = time.perf_counter() - t0
    rep = ray_bake(tmp_path / "ray")
    assert (rep["baked"], rep["cached"], rep["failed"]) == (12, 0, 0)
    reference = outputs(tmp_path / "batch")
    assert len(reference) == 12 and outputs(tmp_path / "ray") == reference
    again = ray_bake(tmp_path / "ray")
    assert (again["baked"], again["cached"]) == (0, 12)
    print(f"\n12 jobs: gtex batch --workers 2 {batch_s:.2f} s; ray_bake.py (local, 2 CPUs) {rep['seconds']:.2f} s, rerun {again['seconds']:.2f} s")
