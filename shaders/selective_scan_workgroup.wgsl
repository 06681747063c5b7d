// Selective-scan variant for devices without (usable) subgroups, prepended to selective_scan.wgsl:
// the workgroup stages STAGE rows of B (and C) at a time in workgroup memory, padded to vec4s, and
// every thread reads them from there as N/4 vec4s per step.

const STAGED: bool = true;

var<workgroup> stage_rows_b: array<vec4<f32>, STAGE * NV>;
var<workgroup> stage_rows_c: array<vec4<f32>, STAGE * NV>;

// Row t of B (or C), states 4v..4v+3, zero past N. (Separate functions: each entry point binds only
// the matrices it reads.)
fn b_row4(t: u32, v: u32) -> vec4<f32> {
    var r = vec4<f32>(0.0);
    for (var j = 0u; j < 4u; j++) {
        let n = 4u * v + j;
        if (n < NS) {
            r[j] = b_mat[p.b_off + t * p.b_ld + n];
        }
    }
    return r;
}

fn c_row4(t: u32, v: u32) -> vec4<f32> {
    var r = vec4<f32>(0.0);
    for (var j = 0u; j < 4u; j++) {
        let n = 4u * v + j;
        if (n < NS) {
            r[j] = c_mat[p.c_off + t * p.c_ld + n];
        }
    }
    return r;
}

// Stages rows s..s1 (s1 - s <= STAGE); called between two barriers by the whole workgroup.
fn stage_b(s: u32, s1: u32, li: u32) {
    for (var i = li; i < (s1 - s) * NV; i += WG) {
        stage_rows_b[i] = b_row4(s + i / NV, i % NV);
    }
}

fn stage_bc(s: u32, s1: u32, li: u32) {
    for (var i = li; i < (s1 - s) * NV; i += WG) {
        stage_rows_b[i] = b_row4(s + i / NV, i % NV);
        stage_rows_c[i] = c_row4(s + i / NV, i % NV);
    }
}

// Row t (the r-th staged) of B as NV vec4s.
fn row_b(t: u32, r: u32, lane: u32) -> array<vec4<f32>, 4> {
    var o: array<vec4<f32>, 4>;
    o[0] = stage_rows_b[r * NV];
    if (NV > 1u) {
        o[1] = stage_rows_b[r * NV + 1u];
    }
    if (NV > 2u) {
        o[2] = stage_rows_b[r * NV + 2u];
    }
    if (NV > 3u) {
        o[3] = stage_rows_b[r * NV + 3u];
    }
    return o;
}

fn row_c(t: u32, r: u32, lane: u32) -> array<vec4<f32>, 4> {
    var o: array<vec4<f32>, 4>;
    o[0] = stage_rows_c[r * NV];
    if (NV > 1u) {
        o[1] = stage_rows_c[r * NV + 1u];
    }
    if (NV > 2u) {
        o[2] = stage_rows_c[r * NV + 2u];
    }
    if (NV > 3u) {
        o[3] = stage_rows_c[r * NV + 3u];
    }
    return o;
}

@compute @workgroup_size(64)
fn chunk_state(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) li: u32) {
    state_body(wg_index(wid, nwg), li, 0u);
}

@compute @workgroup_size(64)
fn chunk_carry(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) li: u32) {
    carry_body(wg_index(wid, nwg) * WG + li);
}

@compute @workgroup_size(64)
fn chunk_output(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
                @builtin(local_invocation_index) li: u32) {
    output_body(wg_index(wid, nwg), li, 0u);
}
