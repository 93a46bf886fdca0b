// Start and end (exclusive) of each tile's run in the tile-sorted entry list; tiles with no
// entries keep the (0, 0) the host cleared them to. Sentinel entries (tile id ≥ tiles_x·tiles_y,
// see tiles.wgsl) sort last and are skipped.

@group(0) @binding(0) var<uniform> pass_: Pass;
@group(0) @binding(1) var<storage, read> tile_keys: array<u32>;
@group(0) @binding(2) var<storage, read_write> ranges: array<vec2<u32>>;
@group(0) @binding(3) var<uniform> frame: Frame;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let e = group_index(wg) * WG + lid;
    if e >= pass_.n {
        return;
    }
    let t = tile_keys[e];
    if t >= frame.tiles_x * frame.tiles_y {
        return;
    }
    if e == 0u || tile_keys[e - 1u] != t {
        ranges[t].x = e;
    }
    if e + 1u == pass_.n || tile_keys[e + 1u] != t {
        ranges[t].y = e + 1u;
    }
}
