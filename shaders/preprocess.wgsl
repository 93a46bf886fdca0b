// Per-splat projection: the same formulas, order of operations and constants as
// `render::cpu::project` (which runs them in f64; here f32 on positions already shifted to the
// scene origin). Writes the projected splat, its depth key and how many tiles its footprint
// ellipse reaches (0 when culled).

@group(0) @binding(0) var<uniform> frame: Frame;
// xyz position (shifted), w opacity (linear).
@group(0) @binding(1) var<storage, read> pos_opacity: array<vec4<f32>>;
// Unit quaternion x, y, z, w.
@group(0) @binding(2) var<storage, read> rotation: array<vec4<f32>>;
// Linear scale xyz.
@group(0) @binding(3) var<storage, read> scale: array<vec4<f32>>;
// sh_dim RGB triples per splat, coefficient-major (DC first).
@group(0) @binding(4) var<storage, read> sh: array<f32>;
@group(0) @binding(5) var<storage, read_write> projected: array<Projected>;
@group(0) @binding(6) var<storage, read_write> keys: array<u32>;
@group(0) @binding(7) var<storage, read_write> values: array<u32>;
@group(0) @binding(8) var<storage, read_write> tiles_touched: array<u32>;

fn cull(i: u32) {
    keys[i] = CULLED;
    values[i] = i;
    tiles_touched[i] = 0u;
}

fn finite(v: f32) -> bool {
    // NaN fails both comparisons; ±inf fails the magnitude test.
    return abs(v) <= 3.4e38;
}

fn sh_color(i: u32, d: vec3<f32>) -> vec3<f32> {
    let x = d.x;
    let y = d.y;
    let z = d.z;
    let xx = x * x;
    let yy = y * y;
    let zz = z * z;
    let xy = x * y;
    let yz = y * z;
    let xz = x * z;
    var b = array<f32, 16>(
        SH_C0,
        -SH_C1 * y,
        SH_C1 * z,
        -SH_C1 * x,
        SH_C2_0 * xy,
        SH_C2_1 * yz,
        SH_C2_2 * (2.0 * zz - xx - yy),
        SH_C2_3 * xz,
        SH_C2_4 * (xx - yy),
        SH_C3_0 * y * (3.0 * xx - yy),
        SH_C3_1 * xy * z,
        SH_C3_2 * y * (4.0 * zz - xx - yy),
        SH_C3_3 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
        SH_C3_4 * x * (4.0 * zz - xx - yy),
        SH_C3_5 * z * (xx - yy),
        SH_C3_6 * x * (xx - 3.0 * yy),
    );
    var c = vec3<f32>(0.5);
    let base = i * frame.sh_dim * 3u;
    for (var k = 0u; k < frame.sh_dim; k++) {
        let o = base + 3u * k;
        c += b[k] * vec3<f32>(sh[o], sh[o + 1u], sh[o + 2u]);
    }
    return max(c, vec3<f32>(0.0));
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = group_index(wg) * WG + lid;
    if i >= frame.count {
        return;
    }
    let po = pos_opacity[i];
    let o = po.w;
    if !(o * 255.0 > 1.0) {
        cull(i);
        return;
    }
    let p = po.xyz;
    let t = (frame.view * vec4<f32>(p, 1.0)).xyz;
    if !(t.z > frame.near) || !finite(t.x) || !finite(t.y) || !finite(t.z) {
        cull(i);
        return;
    }
    // R from the unit quaternion (glam's from_quat).
    let q = rotation[i];
    let s = scale[i].xyz;
    let x2 = q.x + q.x;
    let y2 = q.y + q.y;
    let z2 = q.z + q.z;
    let xx = q.x * x2;
    let xy = q.x * y2;
    let xz = q.x * z2;
    let yy = q.y * y2;
    let yz = q.y * z2;
    let zz = q.z * z2;
    let wx = q.w * x2;
    let wy = q.w * y2;
    let wz = q.w * z2;
    let r = mat3x3<f32>(
        vec3<f32>(1.0 - (yy + zz), xy + wz, xz - wy),
        vec3<f32>(xy - wz, 1.0 - (xx + zz), yz + wx),
        vec3<f32>(xz + wy, yz - wx, 1.0 - (xx + yy)),
    );
    // Σ = (R S)(R S)ᵀ, so J W Σ Wᵀ Jᵀ = (J M)(J M)ᵀ with M = W R S: positive semi-definite
    // by construction, which f32 needs for thin splats (the expanded product can lose it).
    let w = mat3x3<f32>(frame.view[0].xyz, frame.view[1].xyz, frame.view[2].xyz);
    let mt = transpose(w * mat3x3<f32>(r[0] * s.x, r[1] * s.y, r[2] * s.z));
    let fx = frame.focal.x;
    let fy = frame.focal.y;
    let tx = clamp(t.x / t.z, -frame.lim_x, frame.lim_x) * t.z;
    let ty = clamp(t.y / t.z, -frame.lim_y, frame.lim_y) * t.z;
    let z = t.z;
    let z2t = t.z * t.z;
    let j0 = vec3<f32>(fx / z, 0.0, -fx * tx / z2t);
    let j1 = vec3<f32>(0.0, fy / z, -fy * ty / z2t);
    let t0 = mt * j0;
    let t1 = mt * j1;
    let a = dot(t0, t0) + frame.dilation;
    let b = dot(t0, t1);
    let c = dot(t1, t1) + frame.dilation;
    let det = a * c - b * b;
    if !(det > 1e-30) || !finite(det) {
        cull(i);
        return;
    }
    let k = 2.0 * log(255.0 * o);
    let rx = sqrt(k * a);
    let ry = sqrt(k * c);
    let mx = fx * t.x / z + frame.focal.z;
    let my = fy * t.y / z + frame.focal.w;
    if !(finite(rx) && finite(ry) && finite(mx) && finite(my)) {
        cull(i);
        return;
    }
    let wf = f32(frame.width);
    let hf = f32(frame.height);
    let x0 = clamp(ceil(mx - rx - 0.5), 0.0, wf);
    let x1 = clamp(floor(mx + rx - 0.5), -1.0, wf - 1.0) + 1.0;
    let y0 = clamp(ceil(my - ry - 0.5), 0.0, hf);
    let y1 = clamp(floor(my + ry - 0.5), -1.0, hf - 1.0) + 1.0;
    if x1 <= x0 || y1 <= y0 {
        cull(i);
        return;
    }
    let rect = vec4<u32>(u32(x0), u32(y0), u32(x1), u32(y1));
    let dir = normalize(p - frame.centre.xyz);
    var out: Projected;
    out.mean = vec2<f32>(mx, my);
    out.opacity = o;
    out.min_power = -k / 2.0;
    out.conic_depth = vec4<f32>(c / det, -b / det, a / det, z);
    out.color = vec4<f32>(sh_color(i, dir), 0.0);
    out.rect = rect;
    projected[i] = out;
    keys[i] = bitcast<u32>(z);
    values[i] = i;
    // Tiles of the footprint box that the ellipse itself reaches (tiles.wgsl emits the same).
    var tiles = 0u;
    let conic = out.conic_depth.xyz;
    for (var ty = rect.y / TILE; ty <= (rect.w - 1u) / TILE; ty++) {
        for (var tx = rect.x / TILE; tx <= (rect.z - 1u) / TILE; tx++) {
            tiles += u32(tile_hit(out.mean, conic, k, tx, ty, frame.width, frame.height));
        }
    }
    tiles_touched[i] = tiles;
}
