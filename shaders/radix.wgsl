// One pass of a stable least-significant-digit radix sort of (key, value) pairs on the 4-bit
// digit at `pass_.shift`. Each workgroup owns a block of RADIX_BLOCK consecutive elements, each
// thread RADIX_PER_THREAD consecutive elements of it. `count` builds per-block digit
// histograms, laid out digit-major (`hist[d * blocks + b]`) so that their exclusive scan
// (scan.wgsl) is each block's first output slot per digit; `scatter` ranks each element among
// the equal digits before it in its block: its thread's earlier elements (counted serially) plus
// all earlier threads' (one workgroup scan of packed per-digit counters). Stability across
// passes makes the final order (key, original position): with the original position the splat
// index, ties in depth are broken by index, as on the CPU.

const RADIX_PER_THREAD: u32 = 16u;
const RADIX_BLOCK: u32 = 4096u; // WG * RADIX_PER_THREAD

@group(0) @binding(0) var<uniform> pass_: Pass;
@group(0) @binding(1) var<storage, read> keys_in: array<u32>;
@group(0) @binding(2) var<storage, read> values_in: array<u32>;
@group(0) @binding(3) var<storage, read_write> hist: array<u32>;
@group(0) @binding(4) var<storage, read_write> keys_out: array<u32>;
@group(0) @binding(5) var<storage, read_write> values_out: array<u32>;

var<workgroup> counts: array<atomic<u32>, 16>;
// Per-digit 16-bit counters packed two to a word (word w: digit 2w low, 2w + 1 high); a block
// holds at most 4096 elements, so no counter overflows.
var<workgroup> packed: array<array<u32, WG>, 8>;
var<workgroup> base: array<u32, 16>;

@compute @workgroup_size(256)
fn count(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let b = group_index(wg);
    if lid < 16u {
        atomicStore(&counts[lid], 0u);
    }
    workgroupBarrier();
    var local_counts: array<u32, 8>;
    for (var j = 0u; j < RADIX_PER_THREAD; j++) {
        let e = b * RADIX_BLOCK + lid * RADIX_PER_THREAD + j;
        if e < pass_.n {
            let d = (keys_in[e] >> pass_.shift) & 15u;
            local_counts[d >> 1u] += 1u << ((d & 1u) * 16u);
        }
    }
    for (var d = 0u; d < 16u; d++) {
        let c = (local_counts[d >> 1u] >> ((d & 1u) * 16u)) & 0xffffu;
        if c > 0u {
            atomicAdd(&counts[d], c);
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
    let first = b * RADIX_BLOCK + lid * RADIX_PER_THREAD;
    var mine: array<u32, 8>;
    for (var j = 0u; j < RADIX_PER_THREAD; j++) {
        let e = first + j;
        if e < pass_.n {
            let d = (keys_in[e] >> pass_.shift) & 15u;
            mine[d >> 1u] += 1u << ((d & 1u) * 16u);
        }
    }
    for (var w = 0u; w < 8u; w++) {
        packed[w][lid] = mine[w];
    }
    workgroupBarrier();
    // Inclusive Hillis–Steele scan over the threads, all 16 digits at once.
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
    // Exclusive prefix (earlier threads), then this thread's own elements in order.
    var next: array<u32, 8>;
    for (var w = 0u; w < 8u; w++) {
        next[w] = packed[w][lid] - mine[w];
    }
    for (var j = 0u; j < RADIX_PER_THREAD; j++) {
        let e = first + j;
        if e < pass_.n {
            let key = keys_in[e];
            let d = (key >> pass_.shift) & 15u;
            let sh = (d & 1u) * 16u;
            let rank = (next[d >> 1u] >> sh) & 0xffffu;
            next[d >> 1u] += 1u << sh;
            let dst = base[d] + rank;
            keys_out[dst] = key;
            values_out[dst] = values_in[e];
        }
    }
}
