// Shared declarations, prepended to every gtex compute shader by `render::gpu::shaders`
// (WGSL has no include). The Rust mirrors of these structs live in `src/render/gpu/layout.rs`;
// a test parses this file with naga and checks every member offset and struct size against them.

// Tile edge in pixels: must equal `render::cpu::TILE`.
const TILE: u32 = 16u;
// Threads per 1-D workgroup, and elements each thread handles in the scan and sort kernels.
const WG: u32 = 256u;
const PER_THREAD: u32 = 4u;
const BLOCK: u32 = 1024u; // WG * PER_THREAD
// Key of a splat that cannot reach any pixel: sorts after every positive float depth.
const CULLED: u32 = 0xffffffffu;

// Per-frame camera and image settings.
struct Frame {
    // World (shifted by the scene origin) → OpenCV camera, column-major.
    view: mat4x4<f32>,
    // Camera centre in the same shifted world frame (w unused).
    centre: vec4<f32>,
    // fx, fy, cx, cy in pixels.
    focal: vec4<f32>,
    width: u32,
    height: u32,
    tiles_x: u32,
    tiles_y: u32,
    count: u32,
    // SH coefficients per splat (1, 4, 9 or 16); each is an RGB triple.
    sh_dim: u32,
    _pad0: u32,
    _pad1: u32,
    // x/z and y/z limits of the EWA Jacobian (1.3 · tan(fov/2)), near plane, dilation (px²).
    lim_x: f32,
    lim_y: f32,
    near: f32,
    dilation: f32,
    background: vec4<f32>,
}

// A splat after projection (the GPU twin of `render::cpu::Projected`).
struct Projected {
    mean: vec2<f32>,
    opacity: f32,
    // ln(1 / (255 o)): below this exponent α < 1/255.
    min_power: f32,
    // Inverse 2-D covariance (a, b, c) and view depth.
    conic_depth: vec4<f32>,
    color: vec4<f32>,
    // Footprint pixel box, clamped to the image: x0, y0, x1, y1 (exclusive).
    rect: vec4<u32>,
}

// Parameters of one scan or sort dispatch.
struct Pass {
    // Elements to process.
    n: u32,
    // Radix pass: bit shift of the 4-bit digit.
    shift: u32,
    // Blocks of BLOCK elements in this dispatch (the histogram's row length).
    blocks: u32,
    _pad: u32,
}

// Workgroups per row of a 2-D dispatch: grids past 65535 groups fold into y.
const GROUPS_X: u32 = 65535u;

fn group_index(wg: vec3<u32>) -> u32 {
    return wg.y * GROUPS_X + wg.x;
}

// Smallest q(d) = a dx² + 2 b dx dy + c dy² over x in [x0, x1], from d = 0 at dx = x0 - mx.
fn edge_min(a: f32, b: f32, c: f32, fixed: f32, lo: f32, hi: f32) -> f32 {
    // q along an edge where one offset is `fixed` (coefficient a) and the other runs over
    // [lo, hi] (coefficient c): minimised at -b·fixed/c, clamped to the edge.
    let t = clamp(-b * fixed / c, lo, hi);
    return a * fixed * fixed + 2.0 * b * fixed * t + c * t * t;
}

// Whether the footprint ellipse q(d) ≤ k of a splat can reach a pixel centre of tile (tx, ty):
// the minimum of q over the rectangle spanned by the tile's pixel centres (clamped to the image).
// Tiles it misses hold no pixel the rasterizer would blend, so skipping them changes no pixel;
// the slack keeps boundary pixels that rounding could otherwise drop.
fn tile_hit(mean: vec2<f32>, conic: vec3<f32>, k: f32, tx: u32, ty: u32, width: u32, height: u32) -> bool {
    let x0 = f32(tx * TILE) + 0.5 - mean.x;
    let x1 = f32(min(tx * TILE + TILE, width) - 1u) + 0.5 - mean.x;
    let y0 = f32(ty * TILE) + 0.5 - mean.y;
    let y1 = f32(min(ty * TILE + TILE, height) - 1u) + 0.5 - mean.y;
    if x0 <= 0.0 && x1 >= 0.0 && y0 <= 0.0 && y1 >= 0.0 {
        return true;
    }
    let a = conic.x;
    let b = conic.y;
    let c = conic.z;
    var m = min(edge_min(a, b, c, x0, y0, y1), edge_min(a, b, c, x1, y0, y1));
    m = min(m, min(edge_min(c, b, a, y0, x0, x1), edge_min(c, b, a, y1, x0, x1)));
    return m <= k * 1.001 + 1e-3;
}
