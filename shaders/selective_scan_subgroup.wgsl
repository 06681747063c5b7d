// Selective-scan variant for devices with subgroups of at least 8 lanes, prepended to
// selective_scan.wgsl: at each step lanes 0..7 of every subgroup load B[t, lane] and B[t, lane + 8]
// (and C), and all lanes take the N values by subgroupBroadcast from those constant lanes, so a
// subgroup issues 2 (or 4) loads per step instead of every lane loading N (or 2N). All lanes of a
// subgroup run every step together (uniform control flow), lanes past D included.

const STAGED: bool = false;

fn stage_b(s: u32, s1: u32, li: u32) {}

fn stage_bc(s: u32, s1: u32, li: u32) {}

// Lanes 0..3 and 4..7's values of v.
fn lanes_lo(v: f32) -> vec4<f32> {
    return vec4<f32>(subgroupBroadcast(v, 0u), subgroupBroadcast(v, 1u), subgroupBroadcast(v, 2u),
                     subgroupBroadcast(v, 3u));
}

fn lanes_hi(v: f32) -> vec4<f32> {
    return vec4<f32>(subgroupBroadcast(v, 4u), subgroupBroadcast(v, 5u), subgroupBroadcast(v, 6u),
                     subgroupBroadcast(v, 7u));
}

fn row_b(t: u32, r: u32, lane: u32) -> array<vec4<f32>, 4> {
    var lo = 0.0;
    var hi = 0.0;
    if (lane < 8u && lane < NS) {
        lo = b_mat[p.b_off + t * p.b_ld + lane];
    }
    if (lane < 8u && lane + 8u < NS) {
        hi = b_mat[p.b_off + t * p.b_ld + lane + 8u];
    }
    var o: array<vec4<f32>, 4>;
    o[0] = lanes_lo(lo);
    if (NV > 1u) {
        o[1] = lanes_hi(lo);
    }
    if (NV > 2u) {
        o[2] = lanes_lo(hi);
    }
    if (NV > 3u) {
        o[3] = lanes_hi(hi);
    }
    return o;
}

fn row_c(t: u32, r: u32, lane: u32) -> array<vec4<f32>, 4> {
    var lo = 0.0;
    var hi = 0.0;
    if (lane < 8u && lane < NS) {
        lo = c_mat[p.c_off + t * p.c_ld + lane];
    }
    if (lane < 8u && lane + 8u < NS) {
        hi = c_mat[p.c_off + t * p.c_ld + lane + 8u];
    }
    var o: array<vec4<f32>, 4>;
    o[0] = lanes_lo(lo);
    if (NV > 1u) {
        o[1] = lanes_hi(lo);
    }
    if (NV > 2u) {
        o[2] = lanes_lo(hi);
    }
    if (NV > 3u) {
        o[3] = lanes_hi(hi);
    }
    return o;
}

@compute @workgroup_size(64)
fn chunk_state(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) li: u32, @builtin(subgroup_invocation_id) lane: u32) {
    state_body(wg_index(wid, nwg), li, lane);
}

@compute @workgroup_size(64)
fn chunk_carry(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) li: u32) {
    carry_body(wg_index(wid, nwg) * WG + li);
}

@compute @workgroup_size(64)
fn chunk_output(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) li: u32, @builtin(subgroup_invocation_id) lane: u32) {
    output_body(wg_index(wid, nwg), li, lane);
}
