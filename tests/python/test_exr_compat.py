"""A .gtex.exr written by gtex opens in the reference OpenEXR library (Python bindings) with
the parts, channels, header attributes and values that gtex describes: format version 2 packs
each layer's occupied texels (channel `texel` = i·W + j, `gtex.count` of them, the rest of the
last row padding); the committed sample is version 1, one pixel per texel."""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import OpenEXR
import pytest

ROOT = Path(__file__).resolve().parents[2]
GTEX = os.environ.get("GTEX_BIN", str(ROOT / "target" / "debug" / "gtex"))


def gtex(*args):
    return subprocess.run([GTEX, *map(str, args)], check=True, capture_output=True, text=True).stdout


@pytest.fixture(scope="module")
def textures(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("exr")
    gtex("demo", "-q", "--samples", tmp / "samples", "--out", tmp / "out")
    fresh = tmp / "samples" / "grass_texture.gtex.exr"
    half = tmp / "half.gtex.exr"
    gtex("convert", fresh, half, "--half", "-q")
    return {"committed": ROOT / "samples" / "grass_texture.gtex.exr", "fresh": fresh, "half": half}


def stored(part):
    """Per channel, the stored texels' values in texel order (version 2: the first gtex.count
    packed pixels; version 1: the occupied pixels), and their texel indices."""
    h = part.header
    ch = part.channels
    if h["gtex.format_version"] == 1:
        op = ch["opacity"].pixels.ravel()
        keep = op > 0
        return {k: v.pixels.ravel()[keep] for k, v in ch.items()}, np.nonzero(keep)[0]
    n = h["gtex.count"]
    texel = ch["texel"].pixels.ravel()
    assert ch["texel"].pixels.dtype == np.uint32
    assert np.all(texel[n:] == 0xFFFFFFFF), "padding past gtex.count"
    return {k: v.pixels.ravel()[:n] for k, v in ch.items() if k != "texel"}, texel[:n].astype(np.int64)


@pytest.mark.parametrize("which", ["committed", "fresh", "half"])
def test_parts_channels_and_header(textures, which):
    path = textures[which]
    info = json.loads(gtex("info", "--json", path))
    f = OpenEXR.File(str(path), separate_channels=True)
    assert len(f.parts) == info["layers"]
    expected = {"offset.x", "offset.y", "offset.z", "scale.x", "scale.y", "scale.z",
                "rotation.w", "rotation.x", "rotation.y", "rotation.z", "opacity"}
    per = (info["sh_degree"] + 1) ** 2
    expected |= {f"sh.{k:02}.{c}" for k in range(per) for c in "RGB"}
    version = 1 if which == "committed" else 2
    if version == 2:
        expected |= {"texel"}
    occupied = 0
    for l, part in enumerate(f.parts):
        assert part.name() == f"layer_{l}"
        assert set(part.channels.keys()) == expected
        h = part.header
        assert h["gtex.format"] == "gtex multi-layer Gaussian texture"
        assert h["gtex.format_version"] == version
        assert h["gtex.layer"] == l
        assert (h["gtex.layers"], h["gtex.height"], h["gtex.width"]) == (info["layers"], info["height"], info["width"])
        assert h["gtex.thickness"] == pytest.approx(info["thickness"])
        assert h["gtex.precision"] == ("f16" if which == "half" else "f32")
        values, texel = stored(part)
        if version == 1:
            assert part.channels["opacity"].pixels.shape == (info["height"], info["width"])
        else:
            assert np.all(np.diff(texel) > 0) and np.all(texel < info["height"] * info["width"])
            assert np.all(values["opacity"] > 0)
        op = values["opacity"]
        assert op.dtype == (np.float16 if which == "half" else np.float32)
        occupied += len(op)
        # Unit quaternions, offsets inside the texel cube: the invariants hold as OpenEXR reads them.
        q = np.stack([values[f"rotation.{c}"].astype(np.float64) for c in "wxyz"])
        tol = 2e-3 if which == "half" else 1e-5
        assert np.all(np.abs((q ** 2).sum(axis=0) - 1) < tol)
        ox = values["offset.x"].astype(np.float64)
        assert np.all(np.abs(ox) <= 0.5 / info["width"] * (1 + tol))
    assert occupied == info["occupied"]


def test_sh_channels_group_as_rgb_images(textures):
    # Named <layer>.R/G/B, each SH coefficient shows up as one RGB image in OpenEXR tools.
    info = json.loads(gtex("info", "--json", textures["fresh"]))
    part = OpenEXR.File(str(textures["fresh"])).parts[0]
    per = (info["sh_degree"] + 1) ** 2
    rows, width = part.channels["texel"].pixels.shape
    assert part.header["gtex.count"] <= rows * width
    for k in range(per):
        assert part.channels[f"sh.{k:02}"].pixels.shape == (rows, width, 3)


def test_opacities_match_gtex_texel_for_texel(textures, tmp_path):
    # gtex writes the texture's flat patch as PLY; its opacities (as logits) must be the sigmoid
    # inverse of what OpenEXR reads, texel for texel, in gtex's texel order.
    path = textures["fresh"]
    ply = tmp_path / "patch.ply"
    gtex("convert", path, ply, "-q")
    f = OpenEXR.File(str(path), separate_channels=True)
    occupied = np.concatenate([stored(p)[0]["opacity"] for p in f.parts]).astype(np.float64)
    data = ply.read_bytes()
    header_end = data.index(b"end_header\n") + len(b"end_header\n")
    names = [l.split()[-1] for l in data[:header_end].decode().splitlines() if l.startswith("property")]
    rows = np.frombuffer(data[header_end:], dtype="<f4").reshape(-1, len(names))
    logits = rows[:, names.index("opacity")].astype(np.float64)
    assert len(logits) == len(occupied)
    np.testing.assert_allclose(1 / (1 + np.exp(-logits)), occupied, rtol=1e-6)
