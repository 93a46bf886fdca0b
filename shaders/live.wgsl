// The run-time path (`live::LiveScene`): synthesis (paper Sec. 3.3) and mapping (eq. 3) of a
// bake's Gaussians on the GPU, straight from the unbaked exemplar and the base mesh. Every formula,
// constant and order of operations is that of `synth::Synthesizer::texel_with_patch`,
// `bake::locate` and `bake::TriangleMap::place_at` on the CPU, in f32 (the CPU maps in f64); the
// integer hash and the lag sampler's integer thresholds make every patch choice identical to the
// CPU's.
//
// One thread per covered texel (an entry of the texel list, built once on the CPU in the CPU
// bake's order) visits the texel's layers. `count` writes how many Gaussians the texel keeps;
// after an exclusive scan of those counts, `emit` writes them at their offsets, so the output is
// in exactly the CPU bake's order (triangle, texel, layer) and depth ties render the same.

struct Live {
    ex_w: u32,
    ex_h: u32,
    layers: u32,
    // SH coefficients per Gaussian (1, 4, 9 or 16).
    per: u32,
    // bit 0: `repeat` (one patch, no offsets); bit 1: autocovariance lags; bit 2: variance-preserving
    // blending; bit 3: every non-anchor vertex draws a uniform offset (randomness = 1); bit 4: offsets
    // are snapped to the exemplar's periodic structure (the table behind the lags).
    flags: u32,
    seed: u32,
    n_lags: u32,
    // Entries of the texel list.
    texels: u32,
    // Largest lag index the sampler can return for the hash word 0xffffffff.
    lag_max: u32,
    // Non-anchor vertices whose hash word is below this draw a uniform offset (randomness · 2³²).
    random_below: u32,
    // Unused (kept for alignment).
    groups_x: u32,
    _pad0: u32,
    patch_size: f32,
    sharpness: f32,
    // Opacity-aware threshold o_m (< 0: off).
    om: f32,
    min_opacity: f32,
    // Exemplar → output texture units, the output's half texel extent and scale limit.
    unit: f32,
    half_x: f32,
    half_y: f32,
    half_z: f32,
    limit: f32,
    // Texels per UV unit, and the thickness L' in UV units over the layer count.
    res: f32,
    layer_height: f32,
    _pad1: f32,
}

@group(0) @binding(0) var<uniform> P: Live;
// Per exemplar texel-layer: [offset.xyz, opacity], [ln scale.xyz, 0], rotation xyzw.
@group(0) @binding(1) var<storage, read> ex_geom: array<vec4<f32>>;
// Per exemplar texel-layer: `per` RGB triples.
@group(0) @binding(2) var<storage, read> ex_sh: array<f32>;
// Per layer and batch (transparent, opaque): opacity, ln scale xyz, then `per` RGB means.
@group(0) @binding(3) var<storage, read> means: array<f32>;
// The lag sampler: lag k (dx, dy) and the first hash word that draws beyond k. With flag bit 4,
// entries n_lags + y·ex_w + x are the structure snap of offset (x, y) (`synth::structure`).
@group(0) @binding(4) var<storage, read> lags: array<vec2<i32>>;
@group(0) @binding(5) var<storage, read> lag_thresholds: array<u32>;
// Texel list: triangle, row i, column j.
@group(0) @binding(6) var<storage, read> texels: array<vec4<u32>>;
// Per triangle, 8 vec4s: v0, v1, v2 (shifted world; w the id of the triangle across the edge
// opposite that corner where the chart continues, as an exact float, or −1), n^w (w = S^t), R^t as a
// quaternion, (t0.xy, t1.xy) and (t2.xy, 1/cross, 0) in UV units, and (m.xy, 1, 0) for a mirrored
// triangle (m the texture-plane reflection's normal) or zeros.
@group(0) @binding(7) var<storage, read> tris: array<vec4<f32>>;
// Per triangle, the SH rotation's bands 1–3 (9 + 25 + 49 row-major floats; absent for degree 0).
@group(0) @binding(8) var<storage, read> sh_rot: array<f32>;
// `count`: Gaussians kept per texel. `emit`: their exclusive prefix sums.
@group(0) @binding(9) var<storage, read_write> counts: array<u32>;
@group(0) @binding(10) var<storage, read_write> pos_opacity: array<vec4<f32>>;
@group(0) @binding(11) var<storage, read_write> rotation: array<vec4<f32>>;
@group(0) @binding(12) var<storage, read_write> scale: array<vec4<f32>>;
@group(0) @binding(13) var<storage, read_write> sh: array<f32>;

// PCG2D, as `synth::grid::pcg2d`.
fn pcg2d(v: vec2<u32>) -> vec2<u32> {
    var x = v.x * 1664525u + 1013904223u;
    var y = v.y * 1664525u + 1013904223u;
    x = x + y * 1664525u;
    y = y + x * 1664525u;
    x = x ^ (x >> 16u);
    y = y ^ (y >> 16u);
    x = x + y * 1664525u;
    y = y + x * 1664525u;
    x = x ^ (x >> 16u);
    y = y ^ (y >> 16u);
    return vec2<u32>(x, y);
}

fn vertex_hash(v: vec2<i32>, k: u32) -> vec2<u32> {
    return pcg2d(vec2<u32>(bitcast<u32>(v.x) ^ (P.seed * 0x9E3779B9u), (bitcast<u32>(v.y) + k * 0x85EBCA6Bu) ^ P.seed));
}

fn uniform_offset(v: vec2<i32>, k: u32) -> vec2<i32> {
    let h = vertex_hash(v, k);
    return vec2<i32>(i32(h.x % P.ex_w), i32(h.y % P.ex_h));
}

// `LagSampler::sample`: the number of thresholds ≤ u, capped.
fn sample_lag(u: u32) -> vec2<i32> {
    var lo = 0u;
    var hi = P.n_lags;
    while (lo < hi) {
        let mid = (lo + hi) / 2u;
        if (lag_thresholds[mid] <= u) {
            lo = mid + 1u;
        } else {
            hi = mid;
        }
    }
    return lags[min(min(lo, P.lag_max), P.n_lags - 1u)];
}

fn vertex_offset(v: vec2<i32>) -> vec2<i32> {
    if ((P.flags & 2u) == 0u) {
        return uniform_offset(v, 0u);
    }
    // v − v.rem_euclid(2): arithmetic shifts floor towards −∞.
    let anchor = (v >> vec2<u32>(1u)) << vec2<u32>(1u);
    let base = uniform_offset(anchor, 0u);
    var o = base;
    if (any(anchor != v)) {
        let h = vertex_hash(v, 1u);
        if ((P.flags & 8u) != 0u || h.x < P.random_below) {
            o = uniform_offset(v, 2u);
        } else {
            o = base + sample_lag(h.y);
        }
    }
    if ((P.flags & 16u) != 0u) {
        // rem_euclid onto the exemplar, then the table.
        let w = i32(P.ex_w);
        let h = i32(P.ex_h);
        let x = ((o.x % w) + w) % w;
        let y = ((o.y % h) + h) % h;
        return lags[P.n_lags + u32(y * w + x)];
    }
    return o;
}

struct Patch {
    o0: vec2<i32>,
    o1: vec2<i32>,
    o2: vec2<i32>,
    w: vec3<f32>,
    n: u32,
}

fn make_patch(i: u32, j: u32) -> Patch {
    var p: Patch;
    if ((P.flags & 1u) != 0u) {
        p.w = vec3<f32>(1.0, 0.0, 0.0);
        p.n = 1u;
        return p;
    }
    // `grid::triangle`.
    let qx = (f32(j) + 0.5) / P.patch_size;
    let qy = (f32(i) + 0.5) / P.patch_size;
    let sx = qx - qy * 0.57735027;
    let sy = qy * 1.1547005;
    let bx = floor(sx);
    let by = floor(sy);
    let fx = sx - bx;
    let fy = sy - by;
    let z = 1.0 - fx - fy;
    let b = vec2<i32>(i32(bx), i32(by));
    var bw: vec3<f32>;
    if (z > 0.0) {
        bw = vec3<f32>(z, fy, fx);
        p.o0 = vertex_offset(b);
        p.o1 = vertex_offset(b + vec2<i32>(0, 1));
        p.o2 = vertex_offset(b + vec2<i32>(1, 0));
    } else {
        bw = vec3<f32>(-z, 1.0 - fy, 1.0 - fx);
        p.o0 = vertex_offset(b + vec2<i32>(1, 1));
        p.o1 = vertex_offset(b + vec2<i32>(1, 0));
        p.o2 = vertex_offset(b + vec2<i32>(0, 1));
    }
    // pow(0, s) is not defined in WGSL: exact zeros (lattice edges) stay 0, as on the CPU.
    let bc = max(bw, vec3<f32>(0.0));
    var w = select(pow(bc, vec3<f32>(P.sharpness)), vec3<f32>(0.0), bc <= vec3<f32>(0.0));
    let s = w.x + w.y + w.z;
    if (s > 0.0) {
        w = w / s;
    } else {
        w = vec3<f32>(1.0, 0.0, 0.0);
    }
    p.w = w;
    p.n = 3u;
    return p;
}

fn rem(a: i32, m: u32) -> u32 {
    let r = a % i32(m);
    return u32(select(r, r + i32(m), r < 0));
}

fn source(l: u32, i: u32, j: u32, o: vec2<i32>) -> u32 {
    let si = rem(i32(i) + o.y, P.ex_h);
    let sj = rem(i32(j) + o.x, P.ex_w);
    return (l * P.ex_h + si) * P.ex_w + sj;
}

// x* = Σ wᵢ (xᵢ − m) / √(Σ wᵢ²) + m (variance-preserving), or Σ wᵢ xᵢ; summed in the CPU's order.
fn blend(vp: bool, w: vec3<f32>, n: u32, norm2: f32, x: vec3<f32>, m: f32) -> f32 {
    var acc = 0.0;
    if (vp) {
        for (var k = 0u; k < n; k++) {
            acc = acc + w[k] * (x[k] - m);
        }
        return acc / norm2 + m;
    }
    for (var k = 0u; k < n; k++) {
        acc = acc + w[k] * x[k];
    }
    return acc;
}

// v rotated by unit quaternion q (xyzw).
fn qrot(q: vec4<f32>, v: vec3<f32>) -> vec3<f32> {
    let t = 2.0 * cross(q.xyz, v);
    return v + q.w * t + cross(q.xyz, t);
}

fn qmul(a: vec4<f32>, b: vec4<f32>) -> vec4<f32> {
    return vec4<f32>(
        a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
        a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
        a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w,
        a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z,
    );
}

fn finite3(v: vec3<f32>) -> bool {
    return all(abs(v) <= vec3<f32>(3.4e38));
}

struct Gaussian {
    keep: bool,
    pos: vec3<f32>,
    opacity: f32,
    scale: vec3<f32>,
    rot: vec4<f32>,
    // Source texels and blend weights, for the colour (blended only when written).
    src: vec3<u32>,
    w: vec3<f32>,
    n: u32,
    vp: bool,
    norm2: f32,
    batch: u32,
    // The triangle that maps it (whose SH rotation its colour takes).
    tri: u32,
}

fn mean_base(l: u32, batch: u32) -> u32 {
    return (l * 2u + batch) * (4u + 3u * P.per);
}

// Unclamped barycentrics of `uv` in triangle `t`, as `bake::TriangleMap::barycentrics`.
fn barycentrics(t: u32, uv: vec2<f32>) -> vec3<f32> {
    let tb = 8u * t;
    let t01 = tris[tb + 5u];
    let t2i = tris[tb + 6u];
    let t0 = t01.xy;
    let d = uv - t0;
    let e1 = t01.zw - t0;
    let e2 = t2i.xy - t0;
    let b1 = (d.x * e2.y - d.y * e2.x) * t2i.z;
    let b2 = (e1.x * d.y - e1.y * d.x) * t2i.z;
    return vec3<f32>(1.0 - b1 - b2, b1, b2);
}

// Texel (l, i, j) of the synthesized texture, lying in triangle `t`.
fn gaussian(p: Patch, t: u32, l: u32, i: u32, j: u32) -> Gaussian {
    var g: Gaussian;
    g.keep = false;
    let n = p.n;
    var w = p.w;
    var src = vec3<u32>(source(l, i, j, p.o0), 0u, 0u);
    if (n > 1u) {
        src.y = source(l, i, j, p.o1);
        src.z = source(l, i, j, p.o2);
    }
    let op3 = vec3<f32>(ex_geom[3u * src.x].w, ex_geom[3u * src.y].w, ex_geom[3u * src.z].w);
    // Opacity-aware weights (eq. 1).
    var batch = 1u;
    if (P.om >= 0.0 && n > 1u) {
        var sum_w = 0.0;
        for (var k = 0u; k < n; k++) {
            if (op3[k] >= P.om) {
                sum_w = sum_w + w[k];
            }
        }
        let keep_opaque = sum_w >= 0.5;
        batch = select(0u, 1u, keep_opaque);
        let norm = select(1.0 - sum_w, sum_w, keep_opaque);
        for (var k = 0u; k < n; k++) {
            let opaque = op3[k] >= P.om;
            w[k] = select(0.0, w[k] / norm, opaque == keep_opaque && norm > 0.0);
        }
    } else if (n == 1u) {
        batch = select(0u, 1u, op3.x >= max(P.om, 0.0));
    }
    let vp = (P.flags & 4u) != 0u && n > 1u;
    var ss = 0.0;
    for (var k = 0u; k < n; k++) {
        ss = ss + w[k] * w[k];
    }
    let norm2 = max(sqrt(ss), 1e-6);
    let mb = mean_base(l, batch);
    let opacity = clamp(blend(vp, w, n, norm2, op3, means[mb]), 0.0, 1.0);
    if (opacity < P.min_opacity) {
        return g;
    }
    var off = vec3<f32>(0.0);
    var ls = array<vec3<f32>, 3>();
    var q0 = ex_geom[3u * src.x + 2u];
    var qsum = vec4<f32>(0.0);
    var heaviest = 0u;
    for (var k = 0u; k < 3u; k++) {
        ls[k] = ex_geom[3u * src[k] + 1u].xyz;
    }
    for (var k = 0u; k < n; k++) {
        off = off + ex_geom[3u * src[k]].xyz * w[k];
        let q = ex_geom[3u * src[k] + 2u];
        qsum = qsum + select(q, -q, dot(q, q0) < 0.0) * w[k];
        if (w[k] > w[heaviest]) {
            heaviest = k;
        }
    }
    off = off * P.unit;
    let lsb = vec3<f32>(
        blend(vp, w, n, norm2, vec3<f32>(ls[0].x, ls[1].x, ls[2].x), means[mb + 1u]),
        blend(vp, w, n, norm2, vec3<f32>(ls[0].y, ls[1].y, ls[2].y), means[mb + 2u]),
        blend(vp, w, n, norm2, vec3<f32>(ls[0].z, ls[1].z, ls[2].z), means[mb + 3u]),
    );
    var rot: vec4<f32>;
    if (length(qsum) > 1e-6) {
        rot = normalize(qsum);
    } else {
        rot = ex_geom[3u * src[heaviest] + 2u];
    }
    let half = vec3<f32>(P.half_x, P.half_y, P.half_z);
    off = clamp(off, -half, half);
    let sc = clamp(exp(lsb) * P.unit, vec3<f32>(0.0), vec3<f32>(P.limit));
    // Mapping (eq. 3), as `bake::locate` and `bake::TriangleMap::place_at`: by the triangle whose
    // UV holds the Gaussian's UV, walking from the texel's triangle across the edge opposite the
    // most negative barycentric (at most 8 steps; −1: the chart ends there).
    let c = vec3<f32>((f32(j) + 0.5) / P.res, (f32(i) + 0.5) / P.res, (f32(l) + 0.5) * P.layer_height);
    let uv = c.xy + off.xy;
    var tri = t;
    var b = barycentrics(tri, uv);
    for (var step = 0u; step < 8u; step++) {
        var k = 2u;
        if (b.x <= b.y && b.x <= b.z) {
            k = 0u;
        } else if (b.y <= b.z) {
            k = 1u;
        }
        if (b[k] >= 0.0) {
            break;
        }
        let next = tris[8u * tri + k].w;
        if (next < 0.0) {
            break;
        }
        tri = u32(next);
        b = barycentrics(tri, uv);
    }
    let tb = 8u * tri;
    b = max(b, vec3<f32>(0.0));
    let bs = b.x + b.y + b.z;
    let nw = tris[tb + 3u];
    let mz = c.z + off.z;
    let pos = tris[tb].xyz * (b.x / bs) + tris[tb + 1u].xyz * (b.y / bs) + tris[tb + 2u].xyz * (b.z / bs) + nw.xyz * (nw.w * mz);
    let scl = sc * nw.w;
    // A mirrored triangle (`bake::TriangleMap::unmirror`): (m ⊗ n) · rot, n = rot · ẑ.
    let mir = tris[tb + 7u];
    var r = rot;
    if (mir.z != 0.0) {
        let m = vec3<f32>(mir.xy, 0.0);
        let n = qrot(rot, vec3<f32>(0.0, 0.0, 1.0));
        r = qmul(vec4<f32>(cross(m, n), -dot(m, n)), rot);
    }
    let q = normalize(qmul(tris[tb + 4u], r));
    if (!(finite3(pos) && finite3(scl) && finite3(q.xyz) && abs(q.w) <= 3.4e38)) {
        return g;
    }
    g.keep = true;
    g.pos = pos;
    g.opacity = opacity;
    g.scale = scl;
    g.rot = q;
    g.src = src;
    g.w = w;
    g.n = n;
    g.vp = vp;
    g.norm2 = norm2;
    g.batch = batch;
    g.tri = tri;
    return g;
}

fn entry(wg: vec3<u32>, lid: vec3<u32>) -> u32 {
    return group_index(wg) * WG + lid.x;
}

@compute @workgroup_size(256)
fn count(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let e = entry(wg, lid);
    if (e >= P.texels) {
        return;
    }
    let tx = texels[e];
    let p = make_patch(tx.y, tx.z);
    var kept = 0u;
    for (var l = 0u; l < P.layers; l++) {
        if (gaussian(p, tx.x, l, tx.y, tx.z).keep) {
            kept++;
        }
    }
    counts[e] = kept;
}

@compute @workgroup_size(256)
fn emit(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let e = entry(wg, lid);
    if (e >= P.texels) {
        return;
    }
    let tx = texels[e];
    let p = make_patch(tx.y, tx.z);
    var out = counts[e];
    // What `count` kept: never write past it, should a driver evaluate a borderline test
    // differently in the two pipelines.
    let end = counts[e + 1u];
    for (var l = 0u; l < P.layers; l++) {
        if (out >= end) {
            break;
        }
        let g = gaussian(p, tx.x, l, tx.y, tx.z);
        if (!g.keep) {
            continue;
        }
        pos_opacity[out] = vec4<f32>(g.pos, g.opacity);
        rotation[out] = g.rot;
        scale[out] = vec4<f32>(g.scale, 0.0);
        // Colour: blended like the other attributes, then rotated band by band with R^t.
        let mb = mean_base(l, g.batch) + 4u;
        var c = array<vec3<f32>, 16>();
        for (var k = 0u; k < P.per; k++) {
            for (var ch = 0u; ch < 3u; ch++) {
                let x = vec3<f32>(
                    ex_sh[(g.src.x * P.per + k) * 3u + ch],
                    ex_sh[(g.src.y * P.per + k) * 3u + ch],
                    ex_sh[(g.src.z * P.per + k) * 3u + ch],
                );
                c[k][ch] = blend(g.vp, g.w, g.n, g.norm2, x, means[mb + 3u * k + ch]);
            }
        }
        let rb = g.tri * 83u;
        var m0 = 0u;
        for (var band = 1u; band <= 3u; band++) {
            let lo = band * band;
            let nb = 2u * band + 1u;
            if (lo + nb > P.per) {
                break;
            }
            var rotated = array<vec3<f32>, 7>();
            for (var r = 0u; r < nb; r++) {
                var acc = vec3<f32>(0.0);
                for (var s = 0u; s < nb; s++) {
                    acc = acc + sh_rot[rb + m0 + r * nb + s] * c[lo + s];
                }
                rotated[r] = acc;
            }
            for (var r = 0u; r < nb; r++) {
                c[lo + r] = rotated[r];
            }
            m0 = m0 + nb * nb;
        }
        for (var k = 0u; k < P.per; k++) {
            let o = (out * P.per + k) * 3u;
            sh[o] = c[k].x;
            sh[o + 1u] = c[k].y;
            sh[o + 2u] = c[k].z;
        }
        out++;
    }
}
