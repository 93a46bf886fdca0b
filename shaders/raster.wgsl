// Per-tile compositing: one workgroup per 16×16 tile, one thread per pixel, the tile's list
// (front to back, ties by splat index) staged through workgroup memory WG splats at a time.
// The per-pixel arithmetic is `render::cpu`'s, in the same order: α = min(0.99, o·exp(power)),
// skipped when power > 0, power < min_power or α < 1/255; a pixel stops before the splat that
// would bring T·(1 − α) below 1e-4. The workgroup stops when all its pixels have.

@group(0) @binding(0) var<uniform> frame: Frame;
@group(0) @binding(1) var<storage, read> projected: array<Projected>;
@group(0) @binding(2) var<storage, read> tile_values: array<u32>;
@group(0) @binding(3) var<storage, read> ranges: array<vec2<u32>>;
// RGB + coverage alpha (1 − T), and alpha-weighted mean depth, per pixel (row-major).
@group(0) @binding(4) var<storage, read_write> out_color: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> out_depth: array<f32>;

var<workgroup> s_mean: array<vec4<f32>, WG>; // mean x, mean y, opacity, min_power
var<workgroup> s_conic: array<vec4<f32>, WG>; // a, b, c, depth
var<workgroup> s_color: array<vec4<f32>, WG>;
var<workgroup> s_range: vec2<u32>;
var<workgroup> done_count: atomic<u32>;
// done_count as last seen by thread 0, for a uniform loop exit.
var<workgroup> s_done: u32;

@compute @workgroup_size(16, 16)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) l: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let px = wg.x * TILE + l.x;
    let py = wg.y * TILE + l.y;
    let inside = px < frame.width && py < frame.height;
    let tile = wg.y * frame.tiles_x + wg.x;
    if lid == 0u {
        s_range = ranges[tile];
        atomicStore(&done_count, 0u);
    }
    workgroupBarrier();
    var done = !inside;
    if done {
        atomicAdd(&done_count, 1u);
    }
    let range = workgroupUniformLoad(&s_range);
    let fx = f32(px) + 0.5;
    let fy = f32(py) + 0.5;
    var t = 1.0;
    var rgb = vec3<f32>(0.0);
    var depth = 0.0;
    for (var start = range.x; start < range.y; start += WG) {
        if lid == 0u {
            s_done = atomicLoad(&done_count);
        }
        if workgroupUniformLoad(&s_done) == WG {
            break;
        }
        let idx = start + lid;
        if idx < range.y {
            let g = projected[tile_values[idx]];
            s_mean[lid] = vec4<f32>(g.mean, g.opacity, g.min_power);
            s_conic[lid] = g.conic_depth;
            s_color[lid] = g.color;
        }
        workgroupBarrier();
        if !done {
            let n = min(WG, range.y - start);
            for (var j = 0u; j < n; j++) {
                let m = s_mean[j];
                let co = s_conic[j];
                let dx = fx - m.x;
                let dy = fy - m.y;
                let power = -0.5 * (co.x * dx * dx + co.z * dy * dy) - co.y * dx * dy;
                if power > 0.0 || power < m.w {
                    continue;
                }
                let alpha = min(m.z * exp(power), 0.99);
                if alpha < 1.0 / 255.0 {
                    continue;
                }
                let next = t * (1.0 - alpha);
                if next < 1e-4 {
                    done = true;
                    atomicAdd(&done_count, 1u);
                    break;
                }
                let w = alpha * t;
                rgb += s_color[j].xyz * w;
                depth += co.w * w;
                t = next;
            }
        }
        workgroupBarrier();
    }
    if inside {
        let a = 1.0 - t;
        let o = py * frame.width + px;
        out_color[o] = vec4<f32>(rgb + t * frame.background.xyz, a);
        out_depth[o] = select(0.0, depth / a, a > 0.0);
    }
}
