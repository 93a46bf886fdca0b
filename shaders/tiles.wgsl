// Binning: after the depth sort, each visible splat claims one (tile, splat) entry per tile its
// footprint ellipse reaches (`tile_hit`, the test preprocess counted with), written in depth order; a stable sort on the tile id (radix.wgsl) then
// leaves every tile's list in depth order, and `ranges` finds where each list starts and ends.

@group(0) @binding(0) var<uniform> frame: Frame;
@group(0) @binding(1) var<uniform> pass_: Pass;
@group(0) @binding(2) var<storage, read> projected: array<Projected>;
@group(0) @binding(3) var<storage, read> sorted_values: array<u32>;
@group(0) @binding(4) var<storage, read> tiles_touched: array<u32>;
// Exclusive scan of tiles_touched in sorted order (gather writes the counts, scan.wgsl scans).
@group(0) @binding(5) var<storage, read_write> offsets: array<u32>;
@group(0) @binding(6) var<storage, read_write> tile_keys: array<u32>;
@group(0) @binding(7) var<storage, read_write> tile_values: array<u32>;
@group(0) @binding(8) var<storage, read_write> total_out: array<u32>;

@compute @workgroup_size(256)
fn gather(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let k = group_index(wg) * WG + lid;
    if k < pass_.n {
        offsets[k] = tiles_touched[sorted_values[k]];
    }
}

// Total number of entries, for the host to size the entry buffers.
@compute @workgroup_size(1)
fn total() {
    let last = pass_.n - 1u;
    total_out[0] = offsets[last] + tiles_touched[sorted_values[last]];
}

@compute @workgroup_size(256)
fn emit(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let k = group_index(wg) * WG + lid;
    if k >= pass_.n {
        return;
    }
    let i = sorted_values[k];
    if tiles_touched[i] == 0u {
        return;
    }
    var o = offsets[k];
    // Never more entries than preprocess counted, whatever a compiler does to the test's
    // rounding in the two shaders; slots left over get the sentinel tile id tiles_x·tiles_y,
    // which sorts after every real tile and which `ranges` ignores.
    let end = o + tiles_touched[i];
    let g = projected[i];
    let r = g.rect;
    let k_ = -2.0 * g.min_power;
    for (var ty = r.y / TILE; ty <= (r.w - 1u) / TILE; ty++) {
        for (var tx = r.x / TILE; tx <= (r.z - 1u) / TILE; tx++) {
            if o < end && tile_hit(g.mean, g.conic_depth.xyz, k_, tx, ty, frame.width, frame.height) {
                tile_keys[o] = ty * frame.tiles_x + tx;
                tile_values[o] = i;
                o++;
            }
        }
    }
    for (; o < end; o++) {
        tile_keys[o] = frame.tiles_x * frame.tiles_y;
        tile_values[o] = i;
    }
}
