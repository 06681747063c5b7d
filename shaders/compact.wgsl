// Stream compaction's down-sweep, appended to scan.wgsl (same Params, bindings and blocks): with src
// the flags of level 0 and aux the exclusive scan of the per-block counts of nonzero flags,
//   compact_down: for each src[src_off + i] != 0, in order of i: dst[dst_off + aux[aux_off + b] + rank of
//                 i among the nonzero flags of its block b] = vals[val_off + i] (or i when has_vals == 0).
// Level 0's reduce runs with FLAGS = true and the top level writes the kept count.

@group(0) @binding(5) var<storage, read> vals: array<u32>;

@compute @workgroup_size(WG)
fn compact_down(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) t: u32) {
    let len = level_len();
    let b = block_index(wid, nwg);
    if (b >= ceil_div(len, B)) {
        return;
    }
    let base = b * B + t * ITEMS;
    // Bit j of `keep`: element base + j is kept.
    var keep = 0u;
    for (var j = 0u; j < ITEMS; j++) {
        let i = base + j;
        if (i < len && src[p.src_off + i] != 0u) {
            keep |= 1u << j;
        }
    }
    let r = wg_scan(countOneBits(keep), t);
    var pos = aux[p.aux_off + b] + r.x;
    for (var j = 0u; j < ITEMS; j++) {
        if ((keep & (1u << j)) != 0u) {
            let i = base + j;
            var v = i;
            if (p.has_vals != 0u) {
                v = vals[p.val_off + i];
            }
            dst[p.dst_off + pos] = v;
            pos += 1u;
        }
    }
}
