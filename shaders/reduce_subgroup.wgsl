// Team reductions with subgroup operations (prelude; the device has SUBGROUP with one fixed size SG).
// A team is TEAM consecutive invocations (TEAM = 1, or SG times a power of two) of a 1-D workgroup of
// WG invocations; `t` is local_invocation_index. Assumes subgroups are aligned runs of SG consecutive
// invocations (true for 1-D workgroups on the drivers we know). Every invocation of the workgroup must call these
// in uniform control flow; each returns the team's sum / max to all its members.

override WG: u32 = 64u;
override TEAM: u32 = 64u;
override SG: u32 = 8u;

// One partial per subgroup: WG <= 256.
// Row kernels keep at most MAXPER values per invocation in registers (ops::rows::MAXPER).
const MAXPER: u32 = 32u;

var<workgroup> red: array<f32, 256>;

fn team_sum(v: f32, t: u32) -> f32 {
    var r = v;
    if (TEAM == 1u) {
        return r;
    }
    r = subgroupAdd(r);
    if (TEAM == SG) {
        return r;
    }
    // TEAM > SG: the TEAM / SG subgroup partials of each team meet in workgroup memory.
    workgroupBarrier();
    if (t % SG == 0u) {
        red[t / SG] = r;
    }
    workgroupBarrier();
    let nsub = TEAM / SG;
    let base = (t / TEAM) * nsub;
    var acc = 0.0;
    for (var j = 0u; j < nsub; j += SG) {
        let k = j + t % SG;
        if (k < nsub) {
            acc += red[base + k];
        }
    }
    return subgroupAdd(acc);
}

fn team_max(v: f32, t: u32) -> f32 {
    var r = v;
    if (TEAM == 1u) {
        return r;
    }
    r = subgroupMax(r);
    if (TEAM == SG) {
        return r;
    }
    workgroupBarrier();
    if (t % SG == 0u) {
        red[t / SG] = r;
    }
    workgroupBarrier();
    let nsub = TEAM / SG;
    let base = (t / TEAM) * nsub;
    var acc = -3.40282347e38;
    for (var j = 0u; j < nsub; j += SG) {
        let k = j + t % SG;
        if (k < nsub) {
            acc = max(acc, red[base + k]);
        }
    }
    return subgroupMax(acc);
}
