"""The one home of the add-on's conventions (the Python side of ``src/convention.rs`` and
``src/render/camera.rs``). No other module of the add-on converts axes, quaternion orders, activations,
SH layouts or cameras by hand.

| what        | inside the add-on (Blender attributes)           | gtex / files                                  |
|-------------|--------------------------------------------------|-----------------------------------------------|
| quaternion  | w, x, y, z (Blender ``QUATERNION`` attribute)    | INRIA PLY ``rot_0..3`` = w, x, y, z; glTF x, y, z, w |
| scale       | linear                                           | PLY: natural log                              |
| opacity     | linear in [0, 1]                                 | PLY: logit                                    |
| SH          | ``radiance:base`` = (raw DC r, g, b, opacity), ``radiance:sh_K`` = RGB of coefficient K+1 | PLY ``f_rest`` channel-major |
| colour      | display-referred, 0.5 + C0·dc, ≥ 0, used as linear (Raw view transform) | the same in ``gtex render`` |
| axes        | Blender: right-handed, +Z up                      | glTF: +Y up; (x, y, z) → (x, −z, y)           |
| camera      | Blender: looks down local −Z, +Y up              | gtex JSON: OpenCV (x right, y down, z forward), row-major world→camera |

Everything here works on whole numpy arrays (no per-splat Python loops) and imports nothing from bpy,
so it runs and is tested outside Blender too.
"""

import math

import numpy as np

#: The SH degree-0 constant (3DGS).
SH_C0 = 0.28209479177387814

#: Smallest alpha a splat contributes with (3DGS skips α < 1/255).
ALPHA_MIN = 1.0 / 255.0
#: Largest alpha of one splat (3DGS).
ALPHA_MAX = 0.99

#: OpenCV camera frame ↔ OpenGL/Blender camera frame (its own inverse).
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])

#: glTF (+Y up) → Blender (+Z up): (x, y, z) → (x, −z, y).
GLTF_TO_BLENDER = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


# ---------------------------------------------------------------- activations


def sigmoid(logit):
    """PLY opacity logit → linear opacity."""
    x = np.asarray(logit, dtype=np.float64)
    return 1.0 / (1.0 + np.exp(-x))


def logit(opacity):
    """Linear opacity → PLY logit."""
    o = np.clip(np.asarray(opacity, dtype=np.float64), 1e-12, 1.0 - 1e-12)
    return np.log(o / (1.0 - o))


def exp_scale(log_scale):
    """PLY log scale → linear scale."""
    return np.exp(np.asarray(log_scale, dtype=np.float64))


def log_scale(scale):
    """Linear scale → PLY log scale."""
    return np.log(np.asarray(scale, dtype=np.float64))


def dc_to_color(dc):
    """SH DC coefficient → display-referred colour (0.5 + C0·dc, clamped at 0 as 3DGS does)."""
    return np.maximum(0.0, 0.5 + SH_C0 * np.asarray(dc, dtype=np.float64))


# ---------------------------------------------------------------- quaternions


def quat_xyzw_to_wxyz(q):
    """glTF order (x, y, z, w) → Blender/PLY order (w, x, y, z), per row."""
    q = np.asarray(q)
    return q[:, [3, 0, 1, 2]]


def quat_wxyz_to_xyzw(q):
    q = np.asarray(q)
    return q[:, [1, 2, 3, 0]]


def normalize_quat_wxyz(q):
    """Unit quaternions (w, x, y, z); a zero quaternion becomes the identity."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=1, keepdims=True)
    out = np.where(n > 0, q / np.where(n > 0, n, 1.0), np.array([1.0, 0.0, 0.0, 0.0]))
    return out


def quat_wxyz_to_matrix(q):
    """Rotation matrices (n, 3, 3) of unit quaternions (w, x, y, z)."""
    q = normalize_quat_wxyz(q)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((q.shape[0], 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - w * z)
    r[:, 0, 2] = 2 * (x * z + w * y)
    r[:, 1, 0] = 2 * (x * y + w * z)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - w * x)
    r[:, 2, 0] = 2 * (x * z - w * y)
    r[:, 2, 1] = 2 * (y * z + w * x)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


# ---------------------------------------------------------------- axes


def gltf_to_blender_positions(p):
    """glTF positions → Blender: (x, y, z) → (x, −z, y)."""
    p = np.asarray(p)
    return np.stack([p[:, 0], -p[:, 2], p[:, 1]], axis=1)


def quat_multiply_wxyz(a, b):
    """Hamilton products a ⊗ b of (w, x, y, z) quaternions (rows, or one quaternion broadcast)."""
    a, b = np.broadcast_arrays(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    w1, x1, y1, z1 = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    w2, x2, y2, z2 = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ], axis=-1)


#: The +90° turn about X that takes glTF's frame to Blender's, as (w, x, y, z).
GLTF_TO_BLENDER_QUAT = np.array([math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0])


def gltf_to_blender_quat_wxyz(q_wxyz):
    """A splat's orientation in glTF's frame (w, x, y, z) → Blender's frame: the frame turn applied on the
    left (R_blender = M·R_gltf), because the splat's own scale axes do not change. (A node's rotation, whose
    children are converted too, would be conjugated instead: (w, x, y, z) → (w, x, −z, y).)"""
    return quat_multiply_wxyz(GLTF_TO_BLENDER_QUAT, q_wxyz)


def gltf_to_blender_sh(coeffs):
    """SH coefficients (n, K, 3) without DC (K = (degree+1)² − 1), coefficient-major, expressed in glTF's
    frame → Blender's frame (the bands rotated with the frame turn)."""
    return rotate_sh(coeffs, GLTF_TO_BLENDER)


# ---------------------------------------------------------------- SH basis and rotation

SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154, -0.4570457994644658,
         1.445305721320277, -0.5900435899266435)


def sh_basis(d):
    """The 16 real SH basis values (3DGS order and signs, as gtex's ``sh::basis``) at unit directions
    ``d`` (n, 3) → (n, 16)."""
    d = np.asarray(d, dtype=np.float64)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
    c1, c2, c3 = SH_C1, SH_C2, SH_C3
    return np.stack([
        np.full_like(x, SH_C0), -c1 * y, c1 * z, -c1 * x,
        c2[0] * xy, c2[1] * yz, c2[2] * (2 * zz - xx - yy), c2[3] * xz, c2[4] * (xx - yy),
        c3[0] * y * (3 * xx - yy), c3[1] * xy * z, c3[2] * y * (4 * zz - xx - yy),
        c3[3] * z * (2 * zz - 3 * xx - 3 * yy), c3[4] * x * (4 * zz - xx - yy), c3[5] * z * (xx - yy),
        c3[6] * x * (xx - 3 * yy),
    ], axis=1)


def sh_eval(coeffs, d):
    """Colour (n, 3) of coefficients (n, K, 3) including DC, seen along unit directions d (n, 3):
    max(0, 0.5 + Σ basis·coeff)."""
    k = coeffs.shape[1]
    b = sh_basis(d)[:, :k]
    return np.maximum(0.0, 0.5 + np.einsum("nk,nkc->nc", b, coeffs))


def _fibonacci_dirs(n=64):
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    phi = np.pi * (3 - np.sqrt(5)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def rotate_sh(rest, m):
    """Higher SH coefficients (n, K, 3) (no DC; K = 3, 8 or 15) of splats whose frame is turned by the rotation
    matrix ``m``: per band l the (2l+1)² matrix R_l with Y_l(m·d)·R_l = Y_l(d), fitted exactly by least squares
    on fixed directions (as gtex's ``sh::ShRotation``)."""
    rest = np.asarray(rest, dtype=np.float64)
    return rotate_sh_grouped(rest, np.asarray(m, dtype=np.float64)[None], np.zeros(rest.shape[0], dtype=np.int64))


def rotate_sh_grouped(rest, ms, group):
    """``rotate_sh`` with one rotation per group: ``ms`` (T, 3, 3), ``group`` (n,) the group of each splat.
    The band matrices are fitted once per group (T least-squares fits, stacked), then applied per splat."""
    rest = np.asarray(rest, dtype=np.float64)
    k = rest.shape[1]
    if k == 0:
        return rest
    d = _fibonacci_dirs()
    b_old = sh_basis(d)  # Y(d), (D, 16)
    ms = np.asarray(ms, dtype=np.float64)
    b_new = sh_basis((d[None, :, :] @ ms.transpose(0, 2, 1)).reshape(-1, 3)).reshape(ms.shape[0], d.shape[0], 16)
    out = np.empty_like(rest)
    start = 1
    for l in (1, 2, 3):
        n = 2 * l + 1
        if start - 1 >= k:
            break
        sl = slice(start, start + n)
        r = np.linalg.pinv(b_new[:, :, sl]) @ b_old[None, :, sl]  # (T, n, n)
        band = slice(start - 1, start - 1 + n)
        out[:, band, :] = np.einsum("nij,njc->nic", r[group], rest[:, band, :])
        start += n
    return out


def matrix_to_quat_wxyz(m):
    """Unit quaternions (w, x, y, z) of rotation matrices (n, 3, 3) (Shepperd's method: the largest of
    the four squared components picks the stable formula)."""
    m = np.asarray(m, dtype=np.float64)
    t = np.stack([m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2], m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    k = np.argmax(t, axis=1)
    q = np.empty((m.shape[0], 4))
    for case in range(4):
        i = k == case
        if not i.any():
            continue
        a = m[i]
        if case == 0:
            r = np.sqrt(np.maximum(1.0 + a[:, 0, 0] + a[:, 1, 1] + a[:, 2, 2], 1e-300)) * 2
            q[i] = np.stack([r / 4, (a[:, 2, 1] - a[:, 1, 2]) / r, (a[:, 0, 2] - a[:, 2, 0]) / r, (a[:, 1, 0] - a[:, 0, 1]) / r], 1)
        elif case == 1:
            r = np.sqrt(np.maximum(1.0 + a[:, 0, 0] - a[:, 1, 1] - a[:, 2, 2], 1e-300)) * 2
            q[i] = np.stack([(a[:, 2, 1] - a[:, 1, 2]) / r, r / 4, (a[:, 0, 1] + a[:, 1, 0]) / r, (a[:, 0, 2] + a[:, 2, 0]) / r], 1)
        elif case == 2:
            r = np.sqrt(np.maximum(1.0 - a[:, 0, 0] + a[:, 1, 1] - a[:, 2, 2], 1e-300)) * 2
            q[i] = np.stack([(a[:, 0, 2] - a[:, 2, 0]) / r, (a[:, 0, 1] + a[:, 1, 0]) / r, r / 4, (a[:, 1, 2] + a[:, 2, 1]) / r], 1)
        else:
            r = np.sqrt(np.maximum(1.0 - a[:, 0, 0] - a[:, 1, 1] + a[:, 2, 2], 1e-300)) * 2
            q[i] = np.stack([(a[:, 1, 0] - a[:, 0, 1]) / r, (a[:, 0, 2] + a[:, 2, 0]) / r, (a[:, 1, 2] + a[:, 2, 1]) / r, r / 4], 1)
    return normalize_quat_wxyz(q)


def surface_frames(p0, p1, p2):
    """gtex's triangle surface frame (``core::geometry::surface_frame``, what a bake's binding holds
    rotations in): columns [ê, n × ê, n], ê the unit first edge, n the unit normal; (n, 3, 3), the normals,
    and which triangles are degenerate (those get the identity)."""
    e1, e2 = p1 - p0, p2 - p0
    n = np.cross(e1, e2)
    scale = np.maximum(np.sum(e1 * e1, axis=1), np.sum(e2 * e2, axis=1))
    ok = (np.sum(n * n, axis=1) > 1e-24 * scale * scale) & (np.sum(e1 * e1, axis=1) > 0)
    n = n / np.where(ok, np.linalg.norm(n, axis=1), 1.0)[:, None]
    e = e1 / np.where(ok, np.linalg.norm(e1, axis=1), 1.0)[:, None]
    f = np.stack([e, np.cross(n, e), n], axis=2)
    f[~ok] = np.eye(3)
    n[~ok] = 0.0
    return f, n, ~ok


# ---------------------------------------------------------------- SH layout


def sh_rest_from_ply(rest, degree):
    """PLY ``f_rest_*`` (n, 3·(K−1)), channel-major → (n, K−1, 3) coefficient-major RGB triples."""
    k = (degree + 1) ** 2 - 1
    if k == 0:
        return np.zeros((rest.shape[0], 0, 3), dtype=np.float32)
    return np.asarray(rest).reshape(rest.shape[0], 3, k).transpose(0, 2, 1)


def sh_degree_for_rest(n_rest):
    """SH degree of a PLY with ``n_rest`` ``f_rest_*`` columns, or None."""
    for d in range(4):
        if 3 * ((d + 1) ** 2 - 1) == n_rest:
            return d
    return None


# ---------------------------------------------------------------- covariance and footprint


def covariance(q_wxyz, scale):
    """3-D covariances Σ = R S Sᵀ Rᵀ, (n, 3, 3)."""
    r = quat_wxyz_to_matrix(q_wxyz)
    s = np.asarray(scale, dtype=np.float64)
    rs = r * s[:, None, :]
    return rs @ rs.transpose(0, 2, 1)


def inverse_covariance(q_wxyz, scale, min_scale=1e-7):
    """Σ⁻¹ = R S⁻² Rᵀ as (diagonal xx, yy, zz) and (off-diagonal xy, xz, yz), each (n, 3).
    Scales are floored at ``min_scale`` so a flat splat stays invertible."""
    r = quat_wxyz_to_matrix(q_wxyz)
    s = np.maximum(np.asarray(scale, dtype=np.float64), min_scale)
    rs = r / s[:, None, :]
    a = rs @ rs.transpose(0, 2, 1)
    diag = np.stack([a[:, 0, 0], a[:, 1, 1], a[:, 2, 2]], axis=1)
    off = np.stack([a[:, 0, 1], a[:, 0, 2], a[:, 1, 2]], axis=1)
    return diag, off


def footprint_radius(scale, opacity):
    """World radius beyond which a splat's alpha stays below 1/255: σ_max·√(2 ln(255·o)) (0 where
    255·o ≤ 1: such a splat never reaches a pixel)."""
    s = np.max(np.asarray(scale, dtype=np.float64), axis=1)
    o = np.asarray(opacity, dtype=np.float64)
    k2 = 2.0 * np.log(np.maximum(255.0 * o, 1.0))
    return s * np.sqrt(k2)


# ---------------------------------------------------------------- cameras


def blender_camera_to_opencv(matrix_world, lens, sensor_width, width, height, shift_x=0.0, shift_y=0.0):
    """A Blender camera (sensor fit AUTO, square pixels) → the gtex camera JSON dict.

    world→camera = diag(1, −1, −1) · matrix_world⁻¹ (Blender cameras look down −Z with +Y up);
    fx = fy = lens / sensor_width · max(W, H); principal point at the centre (moved by the lens shift,
    which Blender measures in units of max(W, H))."""
    m = np.asarray(matrix_world, dtype=np.float64).reshape(4, 4)
    w2c = CV_TO_GL @ np.linalg.inv(m)
    f = lens / sensor_width * max(width, height)
    return {
        "width": int(width),
        "height": int(height),
        "fx": float(f),
        "fy": float(f),
        "cx": float(width / 2.0 - shift_x * max(width, height)),
        "cy": float(height / 2.0 + shift_y * max(width, height)),
        "world_to_camera": [float(v) for v in w2c.reshape(-1)],
    }


def opencv_to_blender_camera(cam, sensor_width=36.0):
    """The gtex camera JSON dict → (matrix_world 4×4, lens mm, sensor_width mm, width, height).
    Needs fx = fy and the principal point at the image centre (what a Blender camera can express
    without lens shift)."""
    w, h = int(cam["width"]), int(cam["height"])
    if abs(cam["fx"] - cam["fy"]) > 1e-9 * abs(cam["fx"]):
        raise ValueError("a Blender camera needs fx = fy")
    if abs(cam["cx"] - w / 2.0) > 1e-6 or abs(cam["cy"] - h / 2.0) > 1e-6:
        raise ValueError("a Blender camera without lens shift needs the principal point at the centre")
    w2c = np.asarray(cam["world_to_camera"], dtype=np.float64).reshape(4, 4)
    matrix_world = np.linalg.inv(CV_TO_GL @ w2c)
    lens = cam["fx"] * sensor_width / max(w, h)
    return matrix_world, lens, sensor_width, w, h


def camera_change_world(cam, m):
    """The same camera for points expressed in another world frame: given p_new = m·p_old (3×3), returns the
    camera dict whose world_to_camera takes p_old, i.e. W·[m 0; 0 1] (pass m⁻¹ for the other direction)."""
    m4 = np.eye(4)
    m4[:3, :3] = np.asarray(m, dtype=np.float64)
    w2c = np.asarray(cam["world_to_camera"], dtype=np.float64).reshape(4, 4) @ m4
    out = dict(cam)
    out["world_to_camera"] = [float(v) for v in w2c.reshape(-1)]
    return out


def file_to_blender_matrix(axes):
    """The 3×3 frame turn the importer applies for ``axes`` ("NONE" or "GLTF")."""
    return GLTF_TO_BLENDER if axes == "GLTF" else np.eye(3)


def project_opencv(cam, points):
    """Pixel coordinates (n, 2) and camera depth (n,) of world points under a gtex camera dict."""
    w2c = np.asarray(cam["world_to_camera"], dtype=np.float64).reshape(4, 4)
    p = np.asarray(points, dtype=np.float64)
    c = p @ w2c[:3, :3].T + w2c[:3, 3]
    z = c[:, 2]
    uv = np.stack([cam["fx"] * c[:, 0] / z + cam["cx"], cam["fy"] * c[:, 1] / z + cam["cy"]], axis=1)
    return uv, z


def look_at_matrix_world(eye, target, up=(0.0, 0.0, 1.0)):
    """A Blender camera's matrix_world looking from ``eye`` at ``target`` (−Z forward, +Y up)."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    if np.linalg.norm(right) < 1e-9:
        right = np.cross(np.array([0.0, 1.0, 0.0]), back)
    right /= np.linalg.norm(right)
    cam_up = np.cross(back, right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, cam_up, back, eye
    return m


def quad_half_size(radius, distance):
    """Half-size of a camera-facing square at the splat centre that covers the perspective outline of the
    sphere of ``radius`` seen from ``distance``: r / √(1 − (r/D)²)."""
    ratio = np.minimum(np.asarray(radius) / np.maximum(distance, 1e-12), 0.99)
    return radius / np.sqrt(1.0 - ratio * ratio)


__all__ = [n for n in dir() if not n.startswith("_") and n not in ("math", "np")]
