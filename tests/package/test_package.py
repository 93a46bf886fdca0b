"""The Python package over the library: bakes byte-identical to `gtex bake`, numpy views of the
library's data (no copies), one-line exceptions, the GIL released in long calls, batches equal to
`gtex batch`, and no Python loop in the package."""

import ast
import json
import threading
from pathlib import Path

import numpy as np
import pytest

import gtex
from conftest import DATA, MANIFEST, ROOT, cli, outputs

LAWN = DATA / "splats" / "lawn_patch_A_15cm.ply"
SPOT = DATA / "meshes" / "spot.obj"


@pytest.fixture(scope="module")
def lawn_texture(tmp_path_factory):
    """Lawn A texturized by the package with the defaults, written as a .gtex.exr."""
    tex = gtex.texturize(LAWN)
    path = tmp_path_factory.mktemp("lawn") / "lawn.gtex.exr"
    tex.write(path)
    return path


def test_bake_of_the_lawn_on_spot_is_the_cli_bake(lawn_texture, tmp_path):
    opts = dict(seed=3, method="full", sh_degree="auto")
    cli("bake", "--texture", lawn_texture, "--mesh", SPOT, "-o", tmp_path / "cli.glb", "--seed", "3", "-q")
    tex = gtex.read(lawn_texture)
    mesh = gtex.load_mesh(SPOT)
    baked = gtex.bake(tex, mesh, **opts)
    rep = baked.write(tmp_path / "py.glb")
    assert (tmp_path / "py.glb").read_bytes() == (tmp_path / "cli.glb").read_bytes()
    assert rep["splats"] == len(baked) > 50_000
    # The file-level call and another format give the CLI's bytes too.
    r = gtex.bake_file(lawn_texture, SPOT, tmp_path / "file.glb", **opts)
    assert (tmp_path / "file.glb").read_bytes() == (tmp_path / "cli.glb").read_bytes()
    assert r["gaussians"] == len(baked)
    cli("bake", "--texture", lawn_texture, "--mesh", SPOT, "-o", tmp_path / "cli.ply", "--seed", "3", "-q")
    gtex.write(baked, tmp_path / "py.ply")
    assert (tmp_path / "py.ply").read_bytes() == (tmp_path / "cli.ply").read_bytes()
    # And the package's own texture equals the CLI's texturize of the same capture.
    cli("texturize", LAWN, "-o", tmp_path / "cli.gtex.exr", "--no-eval", "-q")
    t_cli = gtex.read(tmp_path / "cli.gtex.exr")
    assert (t_cli.layers, t_cli.height, t_cli.width) == (tex.layers, tex.height, tex.width)
    assert np.array_equal(t_cli.offsets, tex.offsets) and np.array_equal(t_cli.sh, tex.sh)


def ply_columns(path):
    """An INRIA PLY's float32 columns, read with numpy alone."""
    raw = Path(path).read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode().splitlines()
    n = next(int(l.split()[2]) for l in header if l.startswith("element vertex"))
    names = [l.split()[2] for l in header if l.startswith("property float")]
    assert len(names) == sum(l.startswith("property") for l in header), "not an all-float PLY"
    return np.frombuffer(raw, dtype=[(k, "<f4") for k in names], count=n, offset=end)


def test_arrays_are_views_of_the_files_values():
    path = DATA / "splats" / "lawn_patch_tiny_5cm.ply"
    s = gtex.read(path)
    cols = ply_columns(path)
    assert len(s) == len(cols) == 2285 and s.sh_degree == 2
    assert np.array_equal(s.positions, np.stack([cols["x"], cols["y"], cols["z"]], 1))
    np.testing.assert_allclose(s.scales, np.exp(np.stack([cols[f"scale_{k}"] for k in range(3)], 1).astype(np.float64)), rtol=1e-6)
    np.testing.assert_allclose(s.opacities, 1 / (1 + np.exp(-cols["opacity"].astype(np.float64))), rtol=1e-6)
    q = np.stack([cols[f"rot_{k}"] for k in (1, 2, 3, 0)], 1)  # file w, x, y, z → x, y, z, w
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    sign = np.sign(np.sum(q * s.rotations, axis=1, keepdims=True))
    np.testing.assert_allclose(s.rotations, q * sign, atol=1e-6)
    assert s.sh.shape == (2285, 9, 3)
    np.testing.assert_array_equal(s.sh[:, 0, :], np.stack([cols[f"f_dc_{k}"] for k in range(3)], 1))
    # Views, not copies: two reads of an attribute share memory, owned by the Splats, read-only.
    a, b = s.positions, s.positions
    assert np.shares_memory(a, b) and not a.flags.writeable and not a.flags.owndata
    with pytest.raises(ValueError):
        a[0, 0] = 1.0
    del s
    assert np.isfinite(a).all()  # the view keeps its owner alive
    tex = gtex.read(ROOT / "samples" / "grass_texture.gtex.exr")
    assert tex.offsets.shape == (tex.layers, tex.height, tex.width, 3)
    assert np.shares_memory(tex.opacities, tex.opacities)
    mesh = gtex.load_mesh(SPOT)
    assert mesh.triangles.dtype == np.uint32 and mesh.triangles.max() < len(mesh.positions)
    assert np.shares_memory(mesh.positions, mesh.positions) and mesh.uvs.shape[1] == 2
    baked = gtex.bake(tex, mesh, seed=1)
    assert np.shares_memory(baked.splats.positions, baked.splats.positions)
    assert baked.splats.positions.shape == (len(baked), 3)


def test_errors_are_one_line_gtex_errors(tmp_path):
    tex = gtex.read(ROOT / "samples" / "grass_texture.gtex.exr")
    mesh = gtex.load_mesh(SPOT)
    cases = [
        (lambda: gtex.read(tmp_path / "missing.ply"), ["missing.ply", "No such file"]),
        (lambda: gtex.bake(tex, mesh, sed=2), ["unknown field `sed`"]),
        (lambda: gtex.bake(tex, mesh, texel_size=-0.5), ["texel_size=-0.5", "positive"]),
        (lambda: gtex.bake(tex, mesh, lod=1, budget_db=30), ["lod and budget_db"]),
        (lambda: gtex.load_mesh(DATA / "splats" / "lawn_patch_tiny_5cm.ply"), ["lawn_patch_tiny_5cm.ply"]),
        (lambda: gtex.bake_file(tmp_path / "none.gtex.exr", SPOT, tmp_path / "x.glb"), ["none.gtex.exr"]),
        (lambda: gtex.run_job(MANIFEST, "no-such-job"), ["manifest.json", "no-such-job"]),
    ]
    for call, parts in cases:
        with pytest.raises(gtex.GtexError) as e:
            call()
        msg = str(e.value)
        assert "\n" not in msg and all(p in msg for p in parts), msg
    assert not (tmp_path / "x.glb").exists()
    with pytest.raises(TypeError):
        gtex.write("not splats", tmp_path / "y.ply")


def test_threads_bake_in_parallel_and_agree():
    tex = gtex.read(ROOT / "samples" / "bricks.gtex.exr")
    mesh = gtex.load_mesh(DATA / "meshes" / "Duck.glb")
    results = {}

    def work(seed):
        results[seed] = gtex.bake(tex, mesh, seed=seed).splats.positions.copy()

    threads = [threading.Thread(target=work, args=(s,)) for s in (1, 2, 1)]
    [t.start() for t in threads]
    [t.join() for t in threads]
    alone = gtex.bake(tex, mesh, seed=1).splats.positions
    assert np.array_equal(results[1], alone) and len(results) == 2


def test_render_and_compare():
    tex = gtex.read(ROOT / "samples" / "grass_texture.gtex.exr")
    img = gtex.render(tex, camera="top", width=96)
    assert img.shape == (96, 96, 3) and img.dtype == np.float32 and img.mean() > 0.02
    rgba = gtex.render(tex.to_splats(), camera="top", width=96, up="z", alpha=True)
    assert rgba.shape == (96, 96, 4) and np.array_equal(rgba[..., :3], img)
    same = gtex.compare(img, img)
    assert same["psnr"] == 100.0 and same["ssim"] == pytest.approx(1.0)
    assert gtex.compare(img, img * 0.5)["psnr"] < 40.0
    with pytest.raises(gtex.GtexError):
        gtex.compare(img, img[:10])


def test_batch_and_jobs_match_the_cli(cli_batch, tmp_path):
    rep = gtex.batch(MANIFEST, workers=2, output_dir=tmp_path)
    assert (rep["baked"], rep["cached"], rep["failed"]) == (12, 0, 0)
    assert outputs(tmp_path) == cli_batch
    again = gtex.batch(MANIFEST, output_dir=tmp_path)
    assert again["cached"] == 12
    plan = gtex.plan(MANIFEST, output_dir=tmp_path)
    job = plan["jobs"][4]
    Path(job["output"]).unlink()
    r = gtex.run_job(MANIFEST, job["name"], output_dir=tmp_path)
    assert r["status"] == "baked" and r["name"] == job["name"]
    assert gtex.run_job(MANIFEST, job["name"], output_dir=tmp_path)["status"] == "cached"
    assert outputs(tmp_path) == cli_batch
    kept = json.loads(Path(job["output"] + ".json").read_text())
    assert kept["gaussians"] == r["gaussians"] > 10_000


def test_no_python_loop_in_the_package():
    """The package is the library: its Python files hold no loop (and no comprehension)."""
    package = Path(gtex.__file__).parent
    files = list(package.glob("*.py")) + list(package.glob("*.pyi"))
    assert files
    for f in files:
        for node in ast.walk(ast.parse(f.read_text())):
            assert not isinstance(node, (ast.For, ast.While, ast.ListComp, ast.GeneratorExp, ast.DictComp, ast.SetComp)), f"{f}:{node.lineno}"


def test_spz_inside_glb_through_the_package(tmp_path):
    s = gtex.read(DATA / "splats" / "lawn_patch_tiny_5cm.ply")
    gtex.write_glb(s, tmp_path / "f.glb")
    gtex.write_glb(s, tmp_path / "c.glb", compress="spz")
    back = gtex.read(tmp_path / "c.glb")
    assert len(back) == len(s) and back.sh_degree == s.sh_degree
    assert np.abs(back.positions - s.positions).max() <= 0.5 / 4096 + 1e-7
    assert (tmp_path / "c.glb").stat().st_size * 4 < (tmp_path / "f.glb").stat().st_size
    with pytest.raises(ValueError):
        gtex.write_glb(s, tmp_path / "x.glb", compress="zip")
    # All 8 SH bits: closer SH, more bytes; the same option as a bake keyword.
    gtex.write_glb(s, tmp_path / "c8.glb", compress="spz", spz_sh_bits="8")
    assert (tmp_path / "c8.glb").stat().st_size > (tmp_path / "c.glb").stat().st_size
    err8 = np.abs(gtex.read(tmp_path / "c8.glb").sh - s.sh).mean()
    assert err8 < np.abs(back.sh - s.sh).mean()
    with pytest.raises(ValueError, match="spz_sh_bits"):
        gtex.write_glb(s, tmp_path / "y.glb", compress="spz", spz_sh_bits="9")
    assert not (tmp_path / "y.glb").exists()
