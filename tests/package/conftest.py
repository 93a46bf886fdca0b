import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT.parent / "shared" / "data"
GTEX = os.environ.get("GTEX_BIN", str(ROOT / "target" / "debug" / "gtex"))
MANIFEST = ROOT / "examples" / "batch" / "manifest.json"


def cli(*args, check=True):
    """Runs the gtex binary (the tests' build), returning the completed process."""
    return subprocess.run([GTEX, *map(str, args)], check=check, capture_output=True, text=True)


def outputs(folder):
    """The .glb outputs of a batch folder, name → bytes."""
    return {p.name: p.read_bytes() for p in Path(folder).glob("*.glb")}


@pytest.fixture(scope="session")
def cli_batch(tmp_path_factory):
    """The example manifest baked by `gtex batch` (the reference the package and Ray must match)."""
    out = tmp_path_factory.mktemp("cli_batch")
    cli("batch", MANIFEST, "--output-dir", out, "--workers", "2", "-q")
    return outputs(out)
