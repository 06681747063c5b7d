// Workgroup-wide exclusive prefix sums built on subgroup operations (prelude; needs the SUBGROUP feature).
// wg_scan(v, t) -> vec2(sum of v over invocations < t, sum over the workgroup); wg_scan4 and wg_scan8
// do the same component-wise for one or two vec4<u32>. Sums wrap modulo 2^32. Must be called in uniform
// control flow by all WG invocations of a 1-D workgroup (t = local_invocation_index); the including
// shader defines `const WG`. The override SG is the device's fixed subgroup size, and subgroups are
// assumed to be contiguous runs of SG invocations (lane = t % SG), as on lavapipe and desktop GPUs for
// 1-D workgroups. WG / SG <= 64. Each subgroup scans its values, its last lane publishes the
// subgroup's total, and after one barrier every subgroup sums the totals of the subgroups before it
// (each lane a strided share, then a subgroup sum): two barriers per call, scratch reusable on return.

override SG: u32 = 8u;

var<workgroup> wgs_part: array<u32, 64>;
var<workgroup> wgs_part4: array<vec4<u32>, 64>;
var<workgroup> wgs_part8: array<vec4<u32>, 128>;

fn wg_scan(v: u32, t: u32) -> vec2<u32> {
    let lane = t % SG;
    let sg = t / SG;
    let x = subgroupExclusiveAdd(v);
    if (lane == SG - 1u) {
        wgs_part[sg] = x + v;
    }
    workgroupBarrier();
    var before = 0u;
    var all = 0u;
    for (var i = lane; i < WG / SG; i += SG) {
        let y = wgs_part[i];
        all += y;
        before += select(0u, y, i < sg);
    }
    let r = vec2<u32>(subgroupAdd(before) + x, subgroupAdd(all));
    workgroupBarrier();
    return r;
}

struct Scan4 {
    prefix: vec4<u32>,
    total: vec4<u32>,
}

fn wg_scan4(v: vec4<u32>, t: u32) -> Scan4 {
    let lane = t % SG;
    let sg = t / SG;
    let x = subgroupExclusiveAdd(v);
    if (lane == SG - 1u) {
        wgs_part4[sg] = x + v;
    }
    workgroupBarrier();
    var before = vec4<u32>(0u);
    var all = vec4<u32>(0u);
    for (var i = lane; i < WG / SG; i += SG) {
        let y = wgs_part4[i];
        all += y;
        before += select(vec4<u32>(0u), y, i < sg);
    }
    let r = Scan4(subgroupAdd(before) + x, subgroupAdd(all));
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
    let lane = t % SG;
    let sg = t / SG;
    let xa = subgroupExclusiveAdd(a);
    let xb = subgroupExclusiveAdd(b);
    if (lane == SG - 1u) {
        wgs_part8[2u * sg] = xa + a;
        wgs_part8[2u * sg + 1u] = xb + b;
    }
    workgroupBarrier();
    var before_a = vec4<u32>(0u);
    var before_b = vec4<u32>(0u);
    var all_a = vec4<u32>(0u);
    var all_b = vec4<u32>(0u);
    for (var i = lane; i < WG / SG; i += SG) {
        let ya = wgs_part8[2u * i];
        let yb = wgs_part8[2u * i + 1u];
        all_a += ya;
        all_b += yb;
        before_a += select(vec4<u32>(0u), ya, i < sg);
        before_b += select(vec4<u32>(0u), yb, i < sg);
    }
    let r = Scan8(subgroupAdd(before_a) + xa, subgroupAdd(before_b) + xb, subgroupAdd(all_a), subgroupAdd(all_b));
    workgroupBarrier();
    return r;
}
