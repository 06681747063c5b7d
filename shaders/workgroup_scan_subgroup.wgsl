// Workgroup-wide exclusive prefix sums built on subgroup operations (prelude; needs the SUBGROUP feature).
// wg_scan(v, t) -> vec2(sum of v over invocations < t, sum over the workgroup); wg_scan4 does the
// same component-wise for vec4<u32>. Sums wrap modulo 2^32. Must be called in uniform control flow by
// all WG invocations of a 1-D workgroup (t = local_invocation_index); the including shader defines
// `const WG`. The override SG is the device's fixed subgroup size, and subgroups are assumed to be
// contiguous runs of SG invocations (lane = t % SG), as on lavapipe and desktop GPUs for 1-D
// workgroups. WG / SG <= 64. Three workgroup barriers per call; the scratch is reusable on return.

override SG: u32 = 8u;

var<workgroup> wgs_part: array<u32, 65>;
var<workgroup> wgs_part4: array<vec4<u32>, 65>;

fn wg_scan(v: u32, t: u32) -> vec2<u32> {
    let nsg = WG / SG;
    let x = subgroupExclusiveAdd(v);
    if (t % SG == SG - 1u) {
        wgs_part[t / SG] = x + v;
    }
    workgroupBarrier();
    // The first subgroup scans the per-subgroup totals, each lane a contiguous run of them.
    if (t < SG) {
        let per = (nsg + SG - 1u) / SG;
        var s = 0u;
        for (var j = 0u; j < per; j++) {
            let i = t * per + j;
            if (i < nsg) {
                let y = wgs_part[i];
                wgs_part[i] = s;
                s += y;
            }
        }
        let pre = subgroupExclusiveAdd(s);
        for (var j = 0u; j < per; j++) {
            let i = t * per + j;
            if (i < nsg) {
                wgs_part[i] += pre;
            }
        }
        if (t == SG - 1u) {
            wgs_part[nsg] = pre + s;
        }
    }
    workgroupBarrier();
    let r = vec2<u32>(wgs_part[t / SG] + x, wgs_part[nsg]);
    workgroupBarrier();
    return r;
}

struct Scan4 {
    prefix: vec4<u32>,
    total: vec4<u32>,
}

fn wg_scan4(v: vec4<u32>, t: u32) -> Scan4 {
    let nsg = WG / SG;
    let x = subgroupExclusiveAdd(v);
    if (t % SG == SG - 1u) {
        wgs_part4[t / SG] = x + v;
    }
    workgroupBarrier();
    if (t < SG) {
        let per = (nsg + SG - 1u) / SG;
        var s = vec4<u32>(0u);
        for (var j = 0u; j < per; j++) {
            let i = t * per + j;
            if (i < nsg) {
                let y = wgs_part4[i];
                wgs_part4[i] = s;
                s += y;
            }
        }
        let pre = subgroupExclusiveAdd(s);
        for (var j = 0u; j < per; j++) {
            let i = t * per + j;
            if (i < nsg) {
                wgs_part4[i] += pre;
            }
        }
        if (t == SG - 1u) {
            wgs_part4[nsg] = pre + s;
        }
    }
    workgroupBarrier();
    let r = Scan4(wgs_part4[t / SG] + x, wgs_part4[nsg]);
    workgroupBarrier();
    return r;
}
