// Per-tile compositing: one workgroup per 16×16 tile, 64 threads, each compositing one column
// of 4 rows (so every splat read from workgroup memory serves 4 pixels), the tile's list (front
// to back, ties by splat index) staged through workgroup memory WG splats at a time. As on the
// CPU, a splat is evaluated only at pixels inside its footprint box (whole columns are skipped).
// The per-pixel arithmetic is `render::cpu`'s formulas (the CPU hoists the per-row terms out of
// its 8-lane loop and uses a Cephes polynomial `exp`, so the two agree to ~1 ulp per pixel, not to
// the bit): α = min(0.99, o·exp(power)),
// skipped when power > 0, power < min_power or α < 1/255; a pixel stops before the splat that
// would bring T·(1 − α) below 1e-4. The workgroup stops when all its pixels have.
//
// **Base mesh.** With `frame.background.w == 1`, `surface` holds per pixel an opaque surface drawn
// before the splats (`render::mesh::rasterize` on the host): RGB and camera depth (+inf where
// there is none). As `render::cpu::render_over` does, a pixel stops at the first splat of its list
// at or beyond the surface's depth, and the surface's colour takes the background's place (alpha
// 1, depth the splats' plus T · the surface's).

// 4 rows per thread: on lavapipe the raster took 1.65 s instead of 2.5 s (1M splats, 1280×720)
// with bit-identical output; 8 rows gains another 8 % there but halves the threads a real GPU
// gets per frame (3600 tiles × 32), so 4 it is.
const ROWS: u32 = 4u;
const THREADS: u32 = 64u; // TILE * TILE / ROWS

@group(0) @binding(0) var<uniform> frame: Frame;
@group(0) @binding(1) var<storage, read> projected: array<Projected>;
@group(0) @binding(2) var<storage, read> tile_values: array<u32>;
@group(0) @binding(3) var<storage, read> ranges: array<vec2<u32>>;
// RGB + coverage alpha (1 − T), and alpha-weighted mean depth, per pixel (row-major).
@group(0) @binding(4) var<storage, read_write> out_color: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> out_depth: array<f32>;
// The base mesh's colour and depth per pixel (one unused entry without a mesh).
@group(0) @binding(6) var<storage, read> surface: array<vec4<f32>>;

fn has_surface() -> bool {
    return frame.background.w == 1.0;
}

// The surface's depth at a pixel (+inf where there is no surface).
fn surface_depth(px: u32, py: u32) -> f32 {
    if has_surface() && px < frame.width && py < frame.height {
        return surface[py * frame.width + px].w;
    }
    return bitcast<f32>(0x7f800000u);
}

// The output of a pixel: over the surface where there is one, else over the background.
fn finish(o: u32, rgb: vec3<f32>, t: f32, depth: f32, sd: f32) {
    let a = 1.0 - t;
    if sd < bitcast<f32>(0x7f800000u) {
        out_color[o] = vec4<f32>(rgb + t * surface[o].xyz, 1.0);
        out_depth[o] = depth + t * sd;
    } else {
        out_color[o] = vec4<f32>(rgb + t * frame.background.xyz, a);
        out_depth[o] = select(0.0, depth / a, a > 0.0);
    }
}

var<workgroup> s_mean: array<vec4<f32>, WG>; // mean x, mean y, opacity, min_power
var<workgroup> s_conic: array<vec4<f32>, WG>; // a, b, c, depth
var<workgroup> s_color: array<vec4<f32>, WG>;
// Footprint box, 16 bits per bound: x0 | x1 << 16 and y0 | y1 << 16 (the host refuses images of
// 65536 px or more on a side).
var<workgroup> s_rect: array<vec2<u32>, WG>;
var<workgroup> s_range: vec2<u32>;
// Pixels of the tile that have stopped (or lie outside the image).
var<workgroup> done_count: atomic<u32>;
// done_count as last seen by thread 0, for a uniform loop exit.
var<workgroup> s_done: u32;

// One pixel's compositing state.
struct Row {
    t: f32,
    rgb: vec3<f32>,
    depth: f32,
    done: bool,
    // The surface's depth (+inf: none).
    sd: f32,
}

// This invocation's column of ROWS = 4 rows, as four values rather than arrays (no indexing, so
// they stay in registers), and how many of them still composite.
struct Column {
    r0: Row,
    r1: Row,
    r2: Row,
    r3: Row,
    live: u32,
}

// **Loops.** llvmpipe (lavapipe, the Vulkan driver CI renders with) ends every loop of an
// invocation once the invocation has run 65535 loop iterations in all, the output loop
// included: a tile with a list of ~64k splats came back black. Lists up to SHORT_LIST entries
// (nearly every tile) take `short_list`, one splat per iteration with the state in arrays, the
// fastest form there; longer ones take `long_list`, which walks the list four splats per
// iteration and has no loop per row or per staged splat: about 0.27 iterations per entry, so
// tiles of up to ~240k splats stay exact there. Both do the same arithmetic in the same order.
// Real GPUs have no such limit.

// Stages entry `k` (< WG) of the batch starting at `start` into workgroup memory.
fn stage(k: u32, start: u32, end: u32) {
    let idx = start + k;
    if idx < end {
        let g = projected[tile_values[idx]];
        s_mean[k] = vec4<f32>(g.mean, g.opacity, g.min_power);
        s_conic[k] = g.conic_depth;
        s_color[k] = g.color;
        s_rect[k] = vec2<u32>(g.rect.x | (g.rect.z << 16u), g.rect.y | (g.rect.w << 16u));
    }
}

// Composites staged splat `j` over pixel row `py` of this invocation's column (offset `dx`).
fn blend_row(j: u32, py: u32, dx: f32, y_lo: u32, y_hi: u32, row: Row) -> Row {
    var r = row;
    if r.done || py < y_lo || py >= y_hi {
        return r;
    }
    let m = s_mean[j];
    let co = s_conic[j];
    if co.w >= r.sd {
        // Behind the surface, as every later splat of the list is.
        r.done = true;
        atomicAdd(&done_count, 1u);
        return r;
    }
    let dy = f32(py) + 0.5 - m.y;
    let power = -0.5 * (co.x * dx * dx + co.z * dy * dy) - co.y * dx * dy;
    if power > 0.0 || power < m.w {
        return r;
    }
    let alpha = min(m.z * exp(power), 0.99);
    if alpha < 1.0 / 255.0 {
        return r;
    }
    let next = r.t * (1.0 - alpha);
    if next < 1e-4 {
        r.done = true;
        atomicAdd(&done_count, 1u);
        return r;
    }
    let w = alpha * r.t;
    r.rgb += s_color[j].xyz * w;
    r.depth += co.w * w;
    r.t = next;
    return r;
}

// Composites staged splat `j` (if `j < n`) over the column at `px`, rows `py0 ..`.
fn blend_splat(j: u32, n: u32, px: u32, py0: u32, column: Column) -> Column {
    var c = column;
    if j >= n || c.live == 0u {
        return c;
    }
    // Only pixels inside the splat's footprint box, as on the CPU: a whole column of this
    // invocation's rows is skipped at once.
    let rect = s_rect[j];
    if px < (rect.x & 0xffffu) || px >= (rect.x >> 16u) {
        return c;
    }
    let y_lo = rect.y & 0xffffu;
    let y_hi = rect.y >> 16u;
    if py0 + ROWS <= y_lo || py0 >= y_hi {
        return c;
    }
    let dx = f32(px) + 0.5 - s_mean[j].x;
    c.r0 = blend_row(j, py0, dx, y_lo, y_hi, c.r0);
    c.r1 = blend_row(j, py0 + 1u, dx, y_lo, y_hi, c.r1);
    c.r2 = blend_row(j, py0 + 2u, dx, y_lo, y_hi, c.r2);
    c.r3 = blend_row(j, py0 + 3u, dx, y_lo, y_hi, c.r3);
    c.live = u32(!c.r0.done) + u32(!c.r1.done) + u32(!c.r2.done) + u32(!c.r3.done);
    return c;
}

fn new_row(px: u32, py: u32) -> Row {
    return Row(1.0, vec3<f32>(0.0), 0.0, px >= frame.width || py >= frame.height, surface_depth(px, py));
}

fn write_row(px: u32, py: u32, r: Row) {
    if px < frame.width && py < frame.height {
        finish(py * frame.width + px, r.rgb, r.t, r.depth, r.sd);
    }
}

// Tiles with lists short enough for llvmpipe's loop limit (see "Loops"): one splat per
// iteration, state in arrays, the fastest form there.
const SHORT_LIST: u32 = 60000u;

fn short_list(px: u32, py0: u32, lid: u32, range: vec2<u32>) {
    var done: array<bool, ROWS>;
    var t: array<f32, ROWS>;
    var rgb: array<vec3<f32>, ROWS>;
    var depth: array<f32, ROWS>;
    var sd: array<f32, ROWS>;
    var live = 0u;
    for (var r = 0u; r < ROWS; r++) {
        done[r] = px >= frame.width || py0 + r >= frame.height;
        t[r] = 1.0;
        rgb[r] = vec3<f32>(0.0);
        depth[r] = 0.0;
        sd[r] = surface_depth(px, py0 + r);
        live += u32(!done[r]);
    }
    if live < ROWS {
        atomicAdd(&done_count, ROWS - live);
    }
    let fx = f32(px) + 0.5;
    for (var start = range.x; start < range.y; start += WG) {
        if lid == 0u {
            s_done = atomicLoad(&done_count);
        }
        if workgroupUniformLoad(&s_done) == TILE * TILE {
            break;
        }
        for (var k = lid; k < WG; k += THREADS) {
            let idx = start + k;
            if idx < range.y {
                let g = projected[tile_values[idx]];
                s_mean[k] = vec4<f32>(g.mean, g.opacity, g.min_power);
                s_conic[k] = g.conic_depth;
                s_color[k] = g.color;
                s_rect[k] = vec2<u32>(g.rect.x | (g.rect.z << 16u), g.rect.y | (g.rect.w << 16u));
            }
        }
        workgroupBarrier();
        if live > 0u {
            let n = min(WG, range.y - start);
            for (var j = 0u; j < n && live > 0u; j++) {
                // Only pixels inside the splat's footprint box, as on the CPU: a whole column
                // of this thread's rows is skipped at once.
                let rect = s_rect[j];
                if px < (rect.x & 0xffffu) || px >= (rect.x >> 16u) {
                    continue;
                }
                let y_lo = rect.y & 0xffffu;
                let y_hi = rect.y >> 16u;
                if py0 + ROWS <= y_lo || py0 >= y_hi {
                    continue;
                }
                let m = s_mean[j];
                let co = s_conic[j];
                let dx = fx - m.x;
                for (var r = 0u; r < ROWS; r++) {
                    if done[r] || py0 + r < y_lo || py0 + r >= y_hi {
                        continue;
                    }
                    if co.w >= sd[r] {
                        // Behind the surface, as every later splat of the list is.
                        done[r] = true;
                        live -= 1u;
                        atomicAdd(&done_count, 1u);
                        continue;
                    }
                    let dy = f32(py0 + r) + 0.5 - m.y;
                    let power = -0.5 * (co.x * dx * dx + co.z * dy * dy) - co.y * dx * dy;
                    if power > 0.0 || power < m.w {
                        continue;
                    }
                    let alpha = min(m.z * exp(power), 0.99);
                    if alpha < 1.0 / 255.0 {
                        continue;
                    }
                    let next = t[r] * (1.0 - alpha);
                    if next < 1e-4 {
                        done[r] = true;
                        live -= 1u;
                        atomicAdd(&done_count, 1u);
                        continue;
                    }
                    let w = alpha * t[r];
                    rgb[r] += s_color[j].xyz * w;
                    depth[r] += co.w * w;
                    t[r] = next;
                }
            }
        }
        workgroupBarrier();
    }
    for (var r = 0u; r < ROWS; r++) {
        let py = py0 + r;
        if px < frame.width && py < frame.height {
            finish(py * frame.width + px, rgb[r], t[r], depth[r], sd[r]);
        }
    }
}

// Longer lists: four splats per iteration (see "Loops").
fn long_list(px: u32, py0: u32, lid: u32, range: vec2<u32>) {
    var c = Column(new_row(px, py0), new_row(px, py0 + 1u), new_row(px, py0 + 2u), new_row(px, py0 + 3u), 0u);
    c.live = u32(!c.r0.done) + u32(!c.r1.done) + u32(!c.r2.done) + u32(!c.r3.done);
    if c.live < ROWS {
        atomicAdd(&done_count, ROWS - c.live);
    }
    for (var start = range.x; start < range.y; start += WG) {
        if lid == 0u {
            s_done = atomicLoad(&done_count);
        }
        if workgroupUniformLoad(&s_done) == TILE * TILE {
            break;
        }
        // WG = 4 · THREADS entries per batch.
        stage(lid, start, range.y);
        stage(lid + THREADS, start, range.y);
        stage(lid + 2u * THREADS, start, range.y);
        stage(lid + 3u * THREADS, start, range.y);
        workgroupBarrier();
        if c.live > 0u {
            let n = min(WG, range.y - start);
            for (var j = 0u; j < n && c.live > 0u; j += 4u) {
                c = blend_splat(j, n, px, py0, c);
                c = blend_splat(j + 1u, n, px, py0, c);
                c = blend_splat(j + 2u, n, px, py0, c);
                c = blend_splat(j + 3u, n, px, py0, c);
            }
        }
        workgroupBarrier();
    }
    write_row(px, py0, c.r0);
    write_row(px, py0 + 1u, c.r1);
    write_row(px, py0 + 2u, c.r2);
    write_row(px, py0 + 3u, c.r3);
}

@compute @workgroup_size(16, 4)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) l: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let px = wg.x * TILE + l.x;
    // This invocation's rows: py0 .. py0 + ROWS.
    let py0 = wg.y * TILE + l.y * ROWS;
    let tile = wg.y * frame.tiles_x + wg.x;
    if lid == 0u {
        s_range = ranges[tile];
        atomicStore(&done_count, 0u);
    }
    workgroupBarrier();
    let range = workgroupUniformLoad(&s_range);
    // Uniform over the workgroup, so both branches may hold barriers.
    if range.y - range.x <= SHORT_LIST {
        short_list(px, py0, lid, range);
    } else {
        long_list(px, py0, lid, range);
    }
}
