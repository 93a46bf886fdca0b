// One pass of a stable least-significant-digit radix sort of (key, value) pairs on the 4-bit
// digit at `pass_.shift`. `count` builds per-block digit histograms, laid out digit-major
// (`hist[d * blocks + b]`) so that their exclusive scan (scan.wgsl) is each block's first output
// slot per digit; `scatter` then ranks each element among the equal digits before it in its
// block. Stability across passes makes the final order (key, original position): with the
// original position the splat index, ties in depth are broken by index, as on the CPU.

@group(0) @binding(0) var<uniform> pass_: Pass;
@group(0) @binding(1) var<storage, read> keys_in: array<u32>;
@group(0) @binding(2) var<storage, read> values_in: array<u32>;
@group(0) @binding(3) var<storage, read_write> hist: array<u32>;
@group(0) @binding(4) var<storage, read_write> keys_out: array<u32>;
@group(0) @binding(5) var<storage, read_write> values_out: array<u32>;

var<workgroup> counts: array<atomic<u32>, 16>;
// Per-digit 16-bit counters packed two to a word: word w holds digits 2w (low) and 2w+1 (high).
var<workgroup> packed: array<array<u32, WG>, 8>;
var<workgroup> base: array<u32, 16>;

@compute @workgroup_size(256)
fn count(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let b = group_index(wg);
    if lid < 16u {
        atomicStore(&counts[lid], 0u);
    }
    workgroupBarrier();
    for (var j = 0u; j < PER_THREAD; j++) {
        let e = b * BLOCK + j * WG + lid;
        if e < pass_.n {
            atomicAdd(&counts[(keys_in[e] >> pass_.shift) & 15u], 1u);
        }
    }
    workgroupBarrier();
    if lid < 16u && b < pass_.blocks {
        hist[lid * pass_.blocks + b] = atomicLoad(&counts[lid]);
    }
}

@compute @workgroup_size(256)
fn scatter(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let b = group_index(wg);
    if lid < 16u && b < pass_.blocks {
        base[lid] = hist[lid * pass_.blocks + b];
    }
    workgroupBarrier();
    // Chunks of WG consecutive elements in order; within a chunk, by thread index: the element
    // order of the block.
    for (var j = 0u; j < PER_THREAD; j++) {
        let e = b * BLOCK + j * WG + lid;
        let valid = e < pass_.n;
        var key = 0u;
        var digit = 16u;
        if valid {
            key = keys_in[e];
            digit = (key >> pass_.shift) & 15u;
        }
        let word = digit >> 1u;
        let bit = (digit & 1u) * 16u;
        for (var w = 0u; w < 8u; w++) {
            packed[w][lid] = select(0u, 1u << bit, valid && word == w);
        }
        workgroupBarrier();
        for (var off = 1u; off < WG; off <<= 1u) {
            var add: array<u32, 8>;
            for (var w = 0u; w < 8u; w++) {
                add[w] = 0u;
                if lid >= off {
                    add[w] = packed[w][lid - off];
                }
            }
            workgroupBarrier();
            for (var w = 0u; w < 8u; w++) {
                packed[w][lid] += add[w];
            }
            workgroupBarrier();
        }
        if valid {
            let rank = ((packed[word][lid] >> bit) & 0xffffu) - 1u;
            let dst = base[digit] + rank;
            keys_out[dst] = key;
            values_out[dst] = values_in[e];
        }
        workgroupBarrier();
        // The chunk's totals (inclusive scan at the last thread) move each digit's base on.
        if lid < 16u {
            base[lid] += (packed[lid >> 1u][WG - 1u] >> ((lid & 1u) * 16u)) & 0xffffu;
        }
        workgroupBarrier();
    }
}
