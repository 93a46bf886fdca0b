// Relightable materials shaded on the GPU (paper Sec. 3.5), once per frame before `preprocess`:
// per splat, the decoder's forward pass (latents) or the stored Phong values, then the Phong model
// of `core::shading` at the splat's own view direction, written as degree-0 SH into `sh` (the
// other coefficients zeroed), which `preprocess` evaluates as usual. The formulas and their order
// are `core::shading::decode` and `core::shading::shade`, in f32; `render::gpu` tests both
// against the CPU.

// Widest decoder layer the shader takes (tiny-cuda-nn's 8 → 32 → 32 → 8 pads to 16 and 32).
const MAX_WIDTH: u32 = 64u;
const LATENT_DIM: u32 = 8u;

struct Shade {
    // Camera centre in the scene's shifted frame (w unused).
    eye: vec4<f32>,
    count: u32,
    // 1: `values` are latents, decoded here; 0: they are Phong values.
    latent: u32,
    // SH coefficients per splat of the scene's colour buffer.
    sh_dim: u32,
    // Decoder layers (at most 4).
    layers: u32,
    // Per layer: rows, columns, offset of its first weight in `weights` (row-major), unused.
    dims: array<vec4<u32>, 4>,
    // The light's 9 RGB SH coefficients (3DGS basis; w unused).
    light: array<vec4<f32>, 9>,
}

@group(0) @binding(0) var<uniform> shade: Shade;
@group(0) @binding(1) var<storage, read> pos_opacity: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> values: array<f32>;
@group(0) @binding(3) var<storage, read> weights: array<f32>;
@group(0) @binding(4) var<storage, read_write> sh: array<f32>;
@group(0) @binding(5) var<storage, read_write> decoded: array<f32>;

fn sigmoid(x: f32) -> f32 {
    return 1.0 / (1.0 + exp(-x));
}

fn softplus(x: f32) -> f32 {
    // ln(1 + eˣ) without overflow, as on the CPU.
    return max(x, 0.0) + log(1.0 + exp(-abs(x)));
}

// Splat i's 8 Phong values: kd (RGB), ks, gloss, normal.
fn phong_values(i: u32) -> array<f32, 8> {
    var v: array<f32, 8>;
    if shade.latent == 0u {
        for (var k = 0u; k < LATENT_DIM; k++) {
            v[k] = values[i * LATENT_DIM + k];
        }
        return v;
    }
    var x: array<f32, MAX_WIDTH>;
    for (var k = 0u; k < LATENT_DIM; k++) {
        x[k] = sigmoid(values[i * LATENT_DIM + k]);
    }
    var n_in = LATENT_DIM;
    for (var l = 0u; l < shade.layers; l++) {
        let d = shade.dims[l];
        var y: array<f32, MAX_WIDTH>;
        let cols = min(d.y, n_in);
        for (var r = 0u; r < d.x; r++) {
            var acc = 0.0;
            for (var c = 0u; c < cols; c++) {
                acc += weights[d.z + r * d.y + c] * x[c];
            }
            if l + 1u < shade.layers {
                acc = max(acc, 0.0);
            }
            y[r] = acc;
        }
        x = y;
        n_in = d.x;
    }
    let n = vec3<f32>(x[5], x[6], x[7]);
    let nn = n / (length(n) + 1e-4);
    v[0] = sigmoid(x[0]);
    v[1] = sigmoid(x[1]);
    v[2] = sigmoid(x[2]);
    v[3] = sigmoid(x[3]);
    v[4] = softplus(x[4]) + 1.0;
    v[5] = nn.x;
    v[6] = nn.y;
    v[7] = nn.z;
    return v;
}

fn basis9(d: vec3<f32>) -> array<f32, 9> {
    let x = d.x;
    let y = d.y;
    let z = d.z;
    return array<f32, 9>(
        SH_C0,
        -SH_C1 * y,
        SH_C1 * z,
        -SH_C1 * x,
        SH_C2_0 * x * y,
        SH_C2_1 * y * z,
        SH_C2_2 * (2.0 * z * z - x * x - y * y),
        SH_C2_3 * x * z,
        SH_C2_4 * (x * x - y * y),
    );
}

fn band(k: u32) -> u32 {
    if k == 0u {
        return 0u;
    }
    if k < 4u {
        return 1u;
    }
    return 2u;
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = group_index(wg) * WG + lid;
    if i >= shade.count {
        return;
    }
    let v = phong_values(i);
    let kd = vec3<f32>(v[0], v[1], v[2]);
    let ks = v[3];
    let gloss = max(v[4], 1.0);
    var n = vec3<f32>(v[5], v[6], v[7]);
    let nl = length(n);
    // `Phong::from_values`: a zero (or non-finite) normal becomes +z.
    if nl > 0.0 && nl <= 3.4e38 {
        n = n / nl;
    } else {
        n = vec3<f32>(0.0, 0.0, 1.0);
    }
    let p = pos_opacity[i].xyz;
    let to_eye = shade.eye.xyz - p;
    let el = length(to_eye);
    var w = vec3<f32>(0.0, 0.0, 1.0);
    if el > 0.0 {
        w = to_eye / el;
    }
    let r = 2.0 * dot(n, w) * n - w;
    let bn = basis9(n);
    let br = basis9(r);
    let irr = array<f32, 3>(1.0, 2.0 / 3.0, 0.25);
    let att = array<f32, 3>(1.0, exp(-1.0 / (2.0 * gloss)), exp(-4.0 / (2.0 * gloss)));
    var e = vec3<f32>(0.0);
    var s = vec3<f32>(0.0);
    for (var k = 0u; k < 9u; k++) {
        let l = shade.light[k].xyz;
        e += l * (irr[band(k)] * bn[k]);
        s += l * (br[k] * att[band(k)]);
    }
    let c = kd * max(e, vec3<f32>(0.0)) + ks * max(s, vec3<f32>(0.0));
    let dc = (c - vec3<f32>(0.5)) / SH_C0;
    let base = i * shade.sh_dim * 3u;
    sh[base] = dc.x;
    sh[base + 1u] = dc.y;
    sh[base + 2u] = dc.z;
    for (var k = 3u; k < shade.sh_dim * 3u; k++) {
        sh[base + k] = 0.0;
    }
}

// The decoder's output per splat (8 values), for checking it against the CPU.
@compute @workgroup_size(256)
fn decode(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = group_index(wg) * WG + lid;
    if i >= shade.count {
        return;
    }
    let v = phong_values(i);
    for (var k = 0u; k < LATENT_DIM; k++) {
        decoded[i * LATENT_DIM + k] = v[k];
    }
}
