"""Type stubs of the gtex package (the extension module gtex._gtex)."""

from os import PathLike
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

_Path = str | PathLike[str]
_ShDegree = Literal["auto", "keep", 0, 1, 2, 3]

__version__: str

class GtexError(Exception):
    """A gtex failure: one line naming the file and what is wrong."""

class Splats:
    """A set of 3D Gaussians; every array is a read-only view (no copy)."""

    def __init__(
        self,
        positions: npt.ArrayLike,
        scales: npt.ArrayLike,
        rotations: npt.ArrayLike,
        opacities: npt.ArrayLike,
        sh: npt.ArrayLike | None = None,
    ) -> None: ...
    def __len__(self) -> int: ...
    @property
    def sh_degree(self) -> int: ...
    @property
    def positions(self) -> npt.NDArray[np.float32]:
        """(n, 3) means."""
    @property
    def scales(self) -> npt.NDArray[np.float64]:
        """(n, 3) linear standard deviations."""
    @property
    def rotations(self) -> npt.NDArray[np.float32]:
        """(n, 4) unit quaternions, x, y, z, w."""
    @property
    def opacities(self) -> npt.NDArray[np.float64]:
        """(n,) linear opacities in [0, 1]."""
    @property
    def sh(self) -> npt.NDArray[np.float32]:
        """(n, (degree + 1)², 3) SH coefficients in the 3DGS basis order."""
    @property
    def columns(self) -> dict[str, npt.NDArray[np.float32]]:
        """Extra float columns by name, (n,) each."""

class Texture:
    """A multi-layer Gaussian texture; arrays are indexed [layer, row, column, ...]."""

    @property
    def layers(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def width(self) -> int: ...
    @property
    def thickness(self) -> float: ...
    @property
    def appearance(self) -> Literal["sh", "phong", "latent"]: ...
    @property
    def source(self) -> str: ...
    @property
    def offsets(self) -> npt.NDArray[np.float32]: ...
    @property
    def scales(self) -> npt.NDArray[np.float32]: ...
    @property
    def rotations(self) -> npt.NDArray[np.float32]: ...
    @property
    def opacities(self) -> npt.NDArray[np.float32]: ...
    @property
    def sh(self) -> npt.NDArray[np.float32] | None: ...
    @property
    def values(self) -> npt.NDArray[np.float32] | None: ...
    def to_splats(self) -> Splats: ...
    def write(self, path: _Path, precision: Literal["f32", "f24"] = "f32") -> None: ...

class Mesh:
    """A loaded, cleaned triangle mesh; arrays are read-only views."""

    @property
    def path(self) -> str: ...
    @property
    def clean(self) -> dict[str, Any]: ...
    @property
    def positions(self) -> npt.NDArray[np.float64]: ...
    @property
    def triangles(self) -> npt.NDArray[np.uint32]: ...
    @property
    def uvs(self) -> npt.NDArray[np.float64] | None: ...
    @property
    def uv_triangles(self) -> npt.NDArray[np.uint32] | None: ...

class Bake:
    """A finished bake with the texture and mesh it came from."""

    def __len__(self) -> int: ...
    @property
    def splats(self) -> Splats: ...
    @property
    def report(self) -> dict[str, Any]: ...
    def write(self, path: _Path) -> dict[str, Any]: ...

def read(path: _Path) -> Splats | Texture: ...
def write(splats: Splats | Bake, path: _Path, sh_degree: _ShDegree | None = None) -> dict[str, Any]: ...
def write_glb(
    splats: Splats | Bake,
    path: _Path,
    sh_degree: _ShDegree | None = None,
    quantize: bool = False,
    compress: Literal["none", "spz"] = "none",
    spz_sh_bits: str = "5,4",
) -> dict[str, Any]: ...
def texturize(capture: Splats | _Path, res: int | Literal["auto"] | None = None, layers: int | Literal["auto"] | None = None) -> Texture: ...
def synth(
    texture: Texture, size: int, method: Literal["repeat", "random", "variance", "autocov", "full"] = "full", seed: int = 1
) -> Texture: ...
def load_mesh(path: _Path) -> Mesh: ...
def unwrap(mesh: Mesh, uv: Literal["auto", "keep", "xatlas"] = "xatlas", pack_attempts: int = 32, chart_triangles: int = 300) -> Mesh: ...
def bake(texture: Texture, mesh: Mesh, **options: Any) -> Bake:
    """Options: texel_size, method, seed, uv, min_opacity, sh_degree, charts, bind, lod,
    max_gaussians, screen_size, budget_db, budget_size, light, pack_attempts, chart_triangles,
    compress ("none" or "spz": a glTF output's splats as SPZ inside), spz_sh_bits ("B" or "B1,B2": the
    higher SH bands' bits in SPZ, default "5,4"), max_loss_db."""

def bake_file(texture: _Path, mesh: _Path, output: _Path, **options: Any) -> dict[str, Any]: ...
def render(
    scene: Splats | Texture | Bake,
    camera: str = "top",
    width: int = 512,
    height: int | None = None,
    up: str = "auto",
    background: tuple[float, float, float] = (0.0, 0.0, 0.0),
    alpha: bool = False,
) -> npt.NDArray[np.float32]: ...
def compare(a: npt.ArrayLike, b: npt.ArrayLike) -> dict[str, float]: ...
def plan(manifest: _Path, output_dir: _Path | None = None) -> dict[str, Any]: ...
def batch(manifest: _Path, workers: int = 1, output_dir: _Path | None = None) -> dict[str, Any]: ...
def run_job(manifest: _Path, name: str, output_dir: _Path | None = None) -> dict[str, Any]: ...
