"""Fixtures of the Blender add-on tests (bpy 4.5 from PyPI, headless; EEVEE on Mesa llvmpipe via EGL).

Environment (scripts/test sets it): GTEX_BIN (the gtex binary), GTEX_ADDON_ZIP (the extension zip built by
scripts/build-addon), GTEX_BLENDER_OUT (where the verification images and numbers are kept; default a temporary
folder).
"""

import json
import os
import subprocess
import sys
import tempfile

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DATA = os.path.join(REPO, "..", "shared", "data")
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="gtex_blender_user_"))
sys.path.insert(0, os.path.join(REPO, "scripts"))

import verify_blender  # noqa: E402  (imports bpy after BLENDER_USER_RESOURCES is set)


@pytest.fixture(scope="session")
def gtex():
    path = os.environ.get("GTEX_BIN") or os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(REPO, "target")), "debug", "gtex")
    assert os.access(path, os.X_OK), f"gtex binary {path} missing (set GTEX_BIN)"
    return path


@pytest.fixture(scope="session")
def addon(gtex):
    zip_path = os.environ.get("GTEX_ADDON_ZIP")
    if not zip_path:
        zip_path = subprocess.run([os.path.join(REPO, "scripts", "build-addon")], check=True, capture_output=True, text=True).stdout.strip()
        zip_path = os.path.join(REPO, zip_path)
    os.environ["GTEX_BIN"] = gtex
    return verify_blender.load_addon(zip_path)


@pytest.fixture(scope="session")
def out_dir():
    d = os.environ.get("GTEX_BLENDER_OUT") or tempfile.mkdtemp(prefix="gtex_blender_out_")
    os.makedirs(d, exist_ok=True)
    return d


@pytest.fixture(scope="session")
def lawn_texture(gtex, out_dir):
    """The lawn texture (texturized from lawn_patch_A_15cm.ply with the defaults)."""
    path = os.path.join(out_dir, "lawn.gtex.exr")
    if not os.path.exists(path):
        subprocess.run([gtex, "texturize", os.path.join(DATA, "splats", "lawn_patch_A_15cm.ply"), "-o", path, "--no-eval", "-q"], check=True)
    return path


def gtex_json(gtex, *args):
    return json.loads(subprocess.run([gtex, *map(str, args)], check=True, capture_output=True, text=True).stdout)


@pytest.fixture(autouse=True)
def empty_scene():
    verify_blender.clear_scene()
    yield


def record(out_dir, key, value):
    """Keep a measured number in OUT/numbers.json (printed by scripts/test)."""
    p = os.path.join(out_dir, "numbers.json")
    d = json.load(open(p)) if os.path.exists(p) else {}
    d[key] = value
    with open(p, "w") as f:
        json.dump(d, f, indent=1, sort_keys=True)


def pytest_unconfigure(config):
    # bpy 4.5 can hang in its exit handlers after rendering: leave at once with pytest's status.
    status = getattr(config, "_gtex_status", 0)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


def pytest_sessionfinish(session, exitstatus):
    session.config._gtex_status = int(exitstatus)
