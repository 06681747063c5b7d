// Workgroup-wide exclusive prefix sums in workgroup memory only (portable prelude, no subgroups).
// wg_scan(v, t) -> vec2(sum of v over invocations < t, sum over the workgroup); wg_scan4 and wg_scan8
// do the same component-wise for one or two vec4<u32>. Sums wrap modulo 2^32. Must be called in uniform
// control flow by all WG invocations of a 1-D workgroup (t = local_invocation_index); the including
// shader defines `const WG` (at most 256). Hillis-Steele doubling; the scratch is reusable on return.

var<workgroup> wgs_buf: array<u32, 256>;
var<workgroup> wgs_buf4: array<vec4<u32>, 256>;

fn wg_scan(v: u32, t: u32) -> vec2<u32> {
    wgs_buf[t] = v;
    workgroupBarrier();
    for (var off = 1u; off < WG; off <<= 1u) {
        var y = 0u;
        if (t >= off) {
            y = wgs_buf[t - off];
        }
        workgroupBarrier();
        wgs_buf[t] += y;
        workgroupBarrier();
    }
    let r = vec2<u32>(wgs_buf[t] - v, wgs_buf[WG - 1u]);
    workgroupBarrier();
    return r;
}

struct Scan4 {
    prefix: vec4<u32>,
    total: vec4<u32>,
}

fn wg_scan4(v: vec4<u32>, t: u32) -> Scan4 {
    wgs_buf4[t] = v;
    workgroupBarrier();
    for (var off = 1u; off < WG; off <<= 1u) {
        var y = vec4<u32>(0u);
        if (t >= off) {
            y = wgs_buf4[t - off];
        }
        workgroupBarrier();
        wgs_buf4[t] += y;
        workgroupBarrier();
    }
    let r = Scan4(wgs_buf4[t] - v, wgs_buf4[WG - 1u]);
    workgroupBarrier();
    return r;
}

struct Scan8 {
    prefix_a: vec4<u32>,
    prefix_b: vec4<u32>,
    total_a: vec4<u32>,
    total_b: vec4<u32>,
}

fn wg_scan8(a: vec4<u32>, b: vec4<u32>, t: u32) -> Scan8 {
    let sa = wg_scan4(a, t);
    let sb = wg_scan4(b, t);
    return Scan8(sa.prefix, sb.prefix, sa.total, sb.total);
}
