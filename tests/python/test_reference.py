"""The reference implementation's outputs read into a texture (`gtex import-reference`), and
the material decoder evaluated by gtex against an independent numpy forward pass of the same
weights (REFERENCES §2: 8 → 32 → 32 → 8, ReLU, no biases, tiny-cuda-nn padding to 16; input
sigmoid(latent); kd, ks = sigmoid, gloss = softplus + 1, normal = o / (|o| + 1e-4))."""

import json
import os
import struct
import subprocess
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
GTEX = os.environ.get("GTEX_BIN", str(ROOT / "target" / "debug" / "gtex"))


def gtex(*args):
    return subprocess.run([GTEX, *map(str, args)], check=True, capture_output=True, text=True)


def write_reference_ply(path, res, layers, latents, rng):
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"] + [f"f_rest_{k}" for k in range(45)]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"] + [f"latent_{k}" for k in range(8)]
    n = res * res * layers
    a = np.zeros(n, dtype=[(k, "<f4") for k in names])
    g = np.arange(n)
    l, j, i = g % layers, (g // layers) % res, g // (layers * res)
    a["x"] = (j + 0.5) * 2 / res - 1
    a["y"] = (i + 0.5) * 2 / res - 1
    a["z"] = (l + 0.5) * 2 / layers - 1
    a["opacity"] = 2.0
    for k in range(3):
        a[f"scale_{k}"] = np.log(0.3 / res)
    a["rot_0"] = 1.0
    for k in range(8):
        a[f"latent_{k}"] = latents[:, k]
    header = "ply\nformat binary_little_endian 1.0\nelement vertex %d\n" % n
    header += "".join(f"property float {k}\n" for k in names) + "end_header\n"
    path.write_bytes(header.encode() + a.tobytes())


def read_ply_columns(path):
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    lines = data[:end].decode().splitlines()
    n = int(next(x for x in lines if x.startswith("element vertex")).split()[2])
    props = [x.split()[2] for x in lines if x.startswith("property float")]
    return np.frombuffer(data[end:], dtype=[(p, "<f4") for p in props], count=n)


def forward(params, latents):
    """The decoder, from the format description alone, in float64."""
    p = params.astype(np.float64)
    w0, w1, w2 = p[:512].reshape(32, 16), p[512:1536].reshape(32, 32), p[1536:].reshape(16, 32)
    x = np.zeros((len(latents), 16))
    x[:, :8] = 1 / (1 + np.exp(-latents.astype(np.float64)))
    h = np.maximum(x @ w0.T, 0)
    h = np.maximum(h @ w1.T, 0)
    o = (h @ w2.T)[:, :8]
    sig = lambda v: 1 / (1 + np.exp(-v))
    nrm = o[:, 5:8] / (np.linalg.norm(o[:, 5:8], axis=1, keepdims=True) + 1e-4)
    return np.column_stack([sig(o[:, :3]), sig(o[:, 3]), np.log1p(np.exp(o[:, 4])) + 1, nrm])


def test_decoder_matches_numpy(tmp_path):
    rng = np.random.default_rng(3)
    res, layers = 8, 2
    n = res * res * layers
    latents = rng.normal(0, 1.5, (n, 8)).astype(np.float32)
    params = rng.normal(0, 0.35, 2048).astype(np.float16)
    write_reference_ply(tmp_path / "point_cloud.ply", res, layers, latents, rng)
    np.save(tmp_path / "decoder.npy", params)
    np.save(tmp_path / "light.npy", np.array([[1.2] + [0.1] * 15], dtype=np.float32))
    out = tmp_path / "ref.gtex.exr"
    gtex("import-reference", tmp_path / "point_cloud.ply", "--light", tmp_path / "light.npy",
         "--decoder", tmp_path / "decoder.npy", "-o", out, "-q")
    info = gtex("info", out, "--json").stdout
    assert '"appearance": "latent"' in info or '"appearance":"latent"' in info
    gtex("convert", out, tmp_path / "decoded.ply", "-q")
    cols = read_ply_columns(tmp_path / "decoded.ply")
    names = ["kd_0", "kd_1", "kd_2", "ks", "gloss", "normal_0", "normal_1", "normal_2"]
    ours = np.column_stack([cols[k] for k in names]).astype(np.float64)
    # gtex's splats follow texel order (l·H + i)·W + j; the reference grid is (i·res + j)·layers + l.
    g = np.arange(n)
    l, j, i = g % layers, (g // layers) % res, g // (layers * res)
    order = np.argsort((l * res + i) * res + j)
    want = forward(params, latents)[order]
    err = np.abs(ours - want).max()
    print("decoder: largest difference to numpy", err)
    assert err <= 1e-5, err


def write_safetensors(path, tensors):
    """A .safetensors file from its format description (8-byte little-endian header length, the JSON
    header, then the tensors' bytes), without the safetensors package."""
    header, blobs, at = {"__metadata__": {"format": "pt"}}, [], 0
    for name, arr in tensors.items():
        b = np.ascontiguousarray(arr).astype(arr.dtype.newbyteorder("<")).tobytes()
        dtype = {"float16": "F16", "float32": "F32", "float64": "F64"}[arr.dtype.name]
        header[name] = {"dtype": dtype, "shape": list(arr.shape), "data_offsets": [at, at + len(b)]}
        blobs.append(b)
        at += len(b)
    h = json.dumps(header).encode()
    h += b" " * (-len(h) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(h)) + h + b"".join(blobs))


def small_reference(tmp_path, seed):
    """A 4 × 4 × 2 reference texture-space PLY (``p.ply``), its ``light.npy`` and fp16 decoder parameters, also
    saved as ``decoder.npy``; returns the parameters."""
    rng = np.random.default_rng(seed)
    res, layers = 4, 2
    latents = rng.normal(0, 1.5, (res * res * layers, 8)).astype(np.float32)
    params = rng.normal(0, 0.35, 2048).astype(np.float16)
    write_reference_ply(tmp_path / "p.ply", res, layers, latents, rng)
    np.save(tmp_path / "light.npy", np.array([[1.0] + [0.05] * 15], dtype=np.float32))
    np.save(tmp_path / "decoder.npy", params)
    return params


def imported_with(tmp_path, names):
    """The decoded splats (PLY bytes) of ``p.ply`` imported with each decoder file of ``names``."""
    outs = {}
    for name in names:
        out = tmp_path / (name + ".gtex.exr")
        gtex("import-reference", tmp_path / "p.ply", "--light", tmp_path / "light.npy", "--decoder", tmp_path / name, "-o", out, "-q")
        gtex("convert", out, tmp_path / (name + ".ply"), "-q")
        outs[name] = (tmp_path / (name + ".ply")).read_bytes()
    return outs


def test_safetensors_decoder_imports_as_the_npy_one(tmp_path):
    params = small_reference(tmp_path, 5)
    # A state dict's name for it, beside another tensor; and an F32 file with the only tensor.
    write_safetensors(tmp_path / "state.safetensors", {"mlp.params": params, "step": np.array([7.0], dtype=np.float32)})
    write_safetensors(tmp_path / "only.safetensors", {"w": params.astype(np.float32)})
    outs = imported_with(tmp_path, ("decoder.npy", "state.safetensors", "only.safetensors"))
    assert outs["decoder.npy"] == outs["state.safetensors"] == outs["only.safetensors"]
    # Two tensors and neither is `params`: one line naming the file.
    write_safetensors(tmp_path / "two.safetensors", {"a": params, "b": params})
    r = subprocess.run([GTEX, "import-reference", tmp_path / "p.ply", "--light", tmp_path / "light.npy",
                        "--decoder", tmp_path / "two.safetensors", "-o", tmp_path / "x.gtex.exr"], capture_output=True, text=True)
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "two.safetensors" in r.stderr and "params" in r.stderr, r.stderr
    assert not (tmp_path / "x.gtex.exr").exists()


def write_torch_pth(path, tensors, parameter=False):
    """A PyTorch checkpoint as ``torch.save(state_dict, path)`` writes it, from the format alone (no torch): a
    zip holding ``<name>/data.pkl`` (protocol-2 pickle of an OrderedDict whose tensors reduce to
    ``torch._utils._rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks)``, each storage a
    persistent id ``("storage", torch.<Type>Storage, key, "cpu", numel)``), the storages' bytes under
    ``<name>/data/<key>``, ``<name>/byteorder`` and ``<name>/version``. With ``parameter`` each tensor is wrapped
    as ``torch._utils._rebuild_parameter`` wraps an ``nn.Parameter`` (a whole-module save)."""
    import collections
    import io
    import pickle
    import sys
    import types
    import zipfile

    torch, utils = types.ModuleType("torch"), types.ModuleType("torch._utils")

    def named(obj, module, name):
        obj.__module__, obj.__qualname__, obj.__name__ = module, name, name
        setattr(sys.modules[module], name, obj)
        return obj

    saved = {k: sys.modules.get(k) for k in ("torch", "torch._utils")}
    sys.modules["torch"], sys.modules["torch._utils"] = torch, utils
    try:
        rebuild = named(lambda *a: None, "torch._utils", "_rebuild_tensor_v2")
        rebuild_param = named(lambda *a: None, "torch._utils", "_rebuild_parameter")
        kinds = {"float16": named(type("HalfStorage", (), {}), "torch", "HalfStorage"),
                 "float32": named(type("FloatStorage", (), {}), "torch", "FloatStorage"),
                 "float64": named(type("DoubleStorage", (), {}), "torch", "DoubleStorage")}

        class Storage:
            def __init__(self, key, arr):
                self.key, self.arr = key, arr

        class Tensor:
            def __init__(self, storage):
                self.storage = storage

            def __reduce__(self):
                a = self.storage.arr
                return rebuild, (self.storage, 0, tuple(a.shape), tuple(s // a.itemsize for s in a.strides), False,
                                 collections.OrderedDict())

        class Param:
            def __init__(self, t):
                self.t = t

            def __reduce__(self):
                return rebuild_param, (self.t, True, collections.OrderedDict())

        class Pickler(pickle.Pickler):
            def persistent_id(self, obj):
                if isinstance(obj, Storage):
                    return ("storage", kinds[obj.arr.dtype.name], obj.key, "cpu", obj.arr.size)
                return None

        storages = {str(k): Storage(str(k), np.ascontiguousarray(a)) for k, a in enumerate(tensors.values())}
        state = collections.OrderedDict()
        for (name, _), st in zip(tensors.items(), storages.values()):
            state[name] = Param(Tensor(st)) if parameter else Tensor(st)
        buf = io.BytesIO()
        Pickler(buf, protocol=2).dump(state)
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    stem = Path(path).stem
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        z.writestr(f"{stem}/data.pkl", buf.getvalue())
        z.writestr(f"{stem}/byteorder", "little")
        for key, st in storages.items():
            z.writestr(f"{stem}/data/{key}", st.arr.astype(st.arr.dtype.newbyteorder("<")).tobytes())
        z.writestr(f"{stem}/version", "3\n")


def test_pytorch_decoder_params_import_as_the_npy_one(tmp_path):
    """The reference code's own ``decoder_params.pth`` (tiny-cuda-nn's flat ``params`` tensor in a state dict),
    read without PyTorch: the same texture as the ``.npy`` of the same values, fp16 and fp32, a plain state dict
    and a parameter-wrapped one."""
    params = small_reference(tmp_path, 6)
    write_torch_pth(tmp_path / "decoder_params.pth", {"params": params})
    write_torch_pth(tmp_path / "decoder_f32.pth", {"params": params.astype(np.float32)}, parameter=True)
    write_torch_pth(tmp_path / "state.pth", {"step": np.array([3.0]), "mlp.params": params})
    outs = imported_with(tmp_path, ("decoder.npy", "decoder_params.pth", "decoder_f32.pth", "state.pth"))
    assert outs["decoder.npy"] == outs["decoder_params.pth"] == outs["decoder_f32.pth"] == outs["state.pth"]
    # A truncated checkpoint: one line naming the file, no output.
    (tmp_path / "cut.pth").write_bytes((tmp_path / "decoder_params.pth").read_bytes()[:300])
    r = subprocess.run([GTEX, "import-reference", tmp_path / "p.ply", "--light", tmp_path / "light.npy",
                        "--decoder", tmp_path / "cut.pth", "-o", tmp_path / "x.gtex.exr"], capture_output=True, text=True)
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "cut.pth" in r.stderr, r.stderr
    assert not (tmp_path / "x.gtex.exr").exists()


def test_bad_reference_files_fail_in_one_line(tmp_path):
    rng = np.random.default_rng(4)
    write_reference_ply(tmp_path / "p.ply", 4, 2, rng.normal(size=(32, 8)).astype(np.float32), rng)
    np.save(tmp_path / "short.npy", np.zeros(100, dtype=np.float32))
    np.save(tmp_path / "light.npy", np.ones((1, 16), dtype=np.float32))
    r = subprocess.run([GTEX, "import-reference", tmp_path / "p.ply", "--light", tmp_path / "light.npy",
                        "--decoder", tmp_path / "short.npy", "-o", tmp_path / "x.gtex.exr"], capture_output=True, text=True)
    assert r.returncode == 1 and len(r.stderr.strip().splitlines()) == 1 and "short.npy" in r.stderr, r.stderr
    assert not (tmp_path / "x.gtex.exr").exists()
