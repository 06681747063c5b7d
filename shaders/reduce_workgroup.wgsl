// Team reductions through workgroup memory (prelude; portable, no subgroup operations).
// A team is TEAM consecutive invocations (TEAM a power of two) of a 1-D workgroup of WG <= 256
// invocations; `t` is local_invocation_index. Every invocation of the workgroup must call these in
// uniform control flow; each returns the team's sum / max to all its members (a tree of log2(TEAM) steps).

override WG: u32 = 64u;
override TEAM: u32 = 64u;
// Unused here; declared so that both reduction preludes take the same override constants.
override SG: u32 = 8u;

// Row kernels keep at most MAXPER values per invocation in registers (ops::rows::MAXPER).
const MAXPER: u32 = 32u;

var<workgroup> red: array<f32, 256>;

fn team_sum(v: f32, t: u32) -> f32 {
    if (TEAM == 1u) {
        return v;
    }
    // The previous reduction's readers are done before red is overwritten.
    workgroupBarrier();
    red[t] = v;
    workgroupBarrier();
    let lane = t % TEAM;
    for (var s = TEAM / 2u; s > 0u; s = s >> 1u) {
        if (lane < s) {
            red[t] += red[t + s];
        }
        workgroupBarrier();
    }
    return red[t - lane];
}

fn team_max(v: f32, t: u32) -> f32 {
    if (TEAM == 1u) {
        return v;
    }
    workgroupBarrier();
    red[t] = v;
    workgroupBarrier();
    let lane = t % TEAM;
    for (var s = TEAM / 2u; s > 0u; s = s >> 1u) {
        if (lane < s) {
            red[t] = max(red[t], red[t + s]);
        }
        workgroupBarrier();
    }
    return red[t - lane];
}
