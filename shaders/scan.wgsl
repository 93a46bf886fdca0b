// Exclusive prefix sum of a u32 array, in place, in blocks of BLOCK elements: `scan_blocks`
// scans each block and writes its total to `sums`; the host scans `sums` the same way (one
// level per factor of BLOCK) and `add_sums` adds each block's offset back. Integer sums, so
// the result is exact and independent of scheduling.

@group(0) @binding(0) var<uniform> pass_: Pass;
@group(0) @binding(1) var<storage, read_write> data: array<u32>;
@group(0) @binding(2) var<storage, read_write> sums: array<u32>;

var<workgroup> partial: array<u32, WG>;

@compute @workgroup_size(256)
fn scan_blocks(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let b = group_index(wg);
    let first = b * BLOCK + lid * PER_THREAD;
    var v: array<u32, PER_THREAD>;
    var total = 0u;
    for (var j = 0u; j < PER_THREAD; j++) {
        let e = first + j;
        var x = 0u;
        if e < pass_.n {
            x = data[e];
        }
        v[j] = total;
        total += x;
    }
    // Inclusive Hillis–Steele scan of the per-thread totals.
    partial[lid] = total;
    workgroupBarrier();
    for (var off = 1u; off < WG; off <<= 1u) {
        var add = 0u;
        if lid >= off {
            add = partial[lid - off];
        }
        workgroupBarrier();
        partial[lid] += add;
        workgroupBarrier();
    }
    let before = partial[lid] - total;
    for (var j = 0u; j < PER_THREAD; j++) {
        let e = first + j;
        if e < pass_.n {
            data[e] = before + v[j];
        }
    }
    if lid == WG - 1u && b < pass_.blocks {
        sums[b] = partial[lid];
    }
}

@compute @workgroup_size(256)
fn add_sums(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let b = group_index(wg);
    let offset = sums[b];
    for (var j = 0u; j < PER_THREAD; j++) {
        let e = b * BLOCK + lid * PER_THREAD + j;
        if e < pass_.n {
            data[e] += offset;
        }
    }
}
