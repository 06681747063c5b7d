// Stream compaction's down-sweep, appended to scan.wgsl (same Params, blocks and flag loads): with src
// the flags of level 0 and c_offsets the exclusive scan of the per-block counts of nonzero flags,
//   compact_down: for each src[src_off + i] != 0, in order of i: dst[dst_off + c_offsets[aux_off + b] +
//                 rank of i among the nonzero flags of its block b] = vals[val_off + i] (or i when has_vals == 0).
// Level 0's reduce runs with FLAGS = true and the top level writes the kept count. ALIGNED also covers
// val_off (vals4 is the vec4 view of vals).

@group(0) @binding(5) var<storage, read> c_offsets: array<u32>;
@group(0) @binding(6) var<storage, read> vals: array<u32>;
@group(0) @binding(7) var<storage, read> vals4: array<vec4<u32>>;

fn load_vals4(i: u32) -> vec4<u32> {
    let a = p.val_off + i;
    if (p.has_vals == 0u) {
        return vec4<u32>(i) + vec4<u32>(0u, 1u, 2u, 3u);
    }
    if (ALIGNED) {
        return vals4[a / 4u];
    }
    return vec4<u32>(vals[a], vals[a + 1u], vals[a + 2u], vals[a + 3u]);
}

// Writes the kept elements of v (flags f) from position *pos on.
fn put4(f: vec4<u32>, v: vec4<u32>, pos: ptr<function, u32>) {
    if (f.x != 0u) {
        dst[p.dst_off + *pos] = v.x;
        *pos += 1u;
    }
    if (f.y != 0u) {
        dst[p.dst_off + *pos] = v.y;
        *pos += 1u;
    }
    if (f.z != 0u) {
        dst[p.dst_off + *pos] = v.z;
        *pos += 1u;
    }
    if (f.w != 0u) {
        dst[p.dst_off + *pos] = v.w;
        *pos += 1u;
    }
}

@compute @workgroup_size(WG)
fn compact_down(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) t: u32) {
    let len = level_len();
    let b = block_index(wid, nwg);
    if (b >= ceil_div(len, B)) {
        return;
    }
    let base = b * B + t * ITEMS;
    let f0 = nonzero4(load4(base, len));
    let f1 = nonzero4(load4(base + 4u, len));
    let f2 = nonzero4(load4(base + 8u, len));
    let f3 = nonzero4(load4(base + 12u, len));
    let v0 = load_vals4(base);
    let v1 = load_vals4(base + 4u);
    let v2 = load_vals4(base + 8u);
    let v3 = load_vals4(base + 12u);
    let r = wg_scan(total4(f0 + f1 + f2 + f3), t);
    var pos = c_offsets[p.aux_off + b] + r.x;
    put4(f0, v0, &pos);
    put4(f1, v1, &pos);
    put4(f2, v2, &pos);
    put4(f3, v3, &pos);
}
