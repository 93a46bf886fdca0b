"""gtex: multi-layer 3D Gaussian textures from splat captures — texturize, synthesize, bake onto
meshes, render and export glTF (KHR_gaussian_splatting), from Python.

The functions are the gtex library's stages (the same code as the ``gtex`` command line):

    import gtex
    tex = gtex.read("lawn.gtex.exr")              # or gtex.texturize("lawn.ply")
    mesh = gtex.load_mesh("spot.obj")
    baked = gtex.bake(tex, mesh, seed=2)          # keyword options: gtex bake's, snake_case
    baked.write("spot.glb")                       # the same bytes as `gtex bake ... --seed 2`
    img = gtex.render(baked, camera="orbit:30,20", up="y")
    print(gtex.compare(img, img)["psnr"])

Arrays (``Splats.positions``, ``Texture.offsets``, ``Mesh.triangles``, …) are read-only numpy
views of the library's data, not copies. Failures raise :class:`GtexError` with gtex's one-line
message naming the file and what is wrong. Long calls release the GIL, so threads run bakes in
parallel.

Batches: :func:`batch` runs a manifest like ``gtex batch`` (content-hashed outputs, cached,
resumable); :func:`plan` and :func:`run_job` let a distributed engine run its jobs one by one
(see ``examples/ray_bake.py``).
"""

from ._gtex import (
    Bake,
    GtexError,
    Mesh,
    Splats,
    Texture,
    __version__,
    bake,
    bake_file,
    batch,
    compare,
    load_mesh,
    plan,
    read,
    render,
    run_job,
    synth,
    texturize,
    unwrap,
    write,
    write_glb,
)

__all__ = [
    "Bake",
    "GtexError",
    "Mesh",
    "Splats",
    "Texture",
    "__version__",
    "bake",
    "bake_file",
    "batch",
    "compare",
    "load_mesh",
    "plan",
    "read",
    "render",
    "run_job",
    "synth",
    "texturize",
    "unwrap",
    "write",
    "write_glb",
]
