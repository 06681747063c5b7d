// LiDAR depth maps (docs/model.md §1): every point p = points[i, 0..3] (ego frame) is projected into
// every camera, u = P_cam * (p, 1) with P_cam = K * inverse(sensor2ego) (3x4, computed on the host);
// a = (u.x / u.z, u.y / u.z, u.z); image point = post_rot * a + post_tran; pixel = round (half to even);
// kept when d0 <= depth < d1 (depth = the image point's z) and the pixel lies in the image; each pixel
// keeps its nearest depth, empty pixels are 0.
// Layout: points [N, stride] f32 (x, y, z first), out [ncam, h, w] f32, both from element offsets.
// The calibration sits in the params: per camera 6 vec4 = P rows 0..2, then (post_rot row r, post_tran[r])
// for r = 0..2.
// Bindings: out, then (scatter only) points and count. Entry `clear` zeroes out (one thread per pixel); `scatter` runs one thread per point over all cameras
// and keeps the nearest depth with a compare-and-swap on the f32 bit pattern (positive floats order
// like their bits; 0 marks an empty pixel, d0 > 0 is checked on the host). With HAS_COUNT the number
// of points is read from count[0] (clamped to n), so one prepared dispatch serves frames of any size.
// 256 threads per workgroup; the grid may be split over x, y, z (linear index = x + nx * (y + ny * z)).

override HAS_COUNT: bool = false;

struct Params {
    n: u32,
    stride: u32,
    points_off: u32,
    out_off: u32,
    ncam: u32,
    h: u32,
    w: u32,
    d0: f32,
    d1: f32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    cam: array<vec4<f32>, 96>,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> out: array<atomic<u32>>;
@group(0) @binding(2) var<storage, read> points: array<f32>;
@group(0) @binding(3) var<storage, read> count: array<u32>;

fn linear_id(wid: vec3<u32>, nwg: vec3<u32>, t: u32) -> u32 {
    return (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * 256u + t;
}

@compute @workgroup_size(256)
fn clear(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) t: u32) {
    let i = linear_id(wid, nwg, t);
    if (i >= p.ncam * p.h * p.w) {
        return;
    }
    atomicStore(&out[p.out_off + i], 0u);
}

@compute @workgroup_size(256)
fn scatter(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) t: u32) {
    let i = linear_id(wid, nwg, t);
    var n = p.n;
    if (HAS_COUNT) {
        n = min(count[0], p.n);
    }
    if (i >= n) {
        return;
    }
    let b = p.points_off + i * p.stride;
    let x = vec4<f32>(points[b], points[b + 1u], points[b + 2u], 1.0);
    let wf = f32(p.w);
    let hf = f32(p.h);
    for (var c = 0u; c < p.ncam; c++) {
        let q = 6u * c;
        let u = vec3<f32>(dot(p.cam[q], x), dot(p.cam[q + 1u], x), dot(p.cam[q + 2u], x));
        let a = vec4<f32>(u.x / u.z, u.y / u.z, u.z, 1.0);
        let img = vec3<f32>(dot(p.cam[q + 3u], a), dot(p.cam[q + 4u], a), dot(p.cam[q + 5u], a));
        let px = round(img.x);
        let py = round(img.y);
        let depth = img.z;
        // Written so that a NaN fails every test.
        if (!(depth >= p.d0 && depth < p.d1 && px >= 0.0 && px < wf && py >= 0.0 && py < hf)) {
            continue;
        }
        let at = p.out_off + (c * p.h + u32(py)) * p.w + u32(px);
        let bits = bitcast<u32>(depth);
        var old = atomicLoad(&out[at]);
        loop {
            if (old != 0u && old <= bits) {
                break;
            }
            let r = atomicCompareExchangeWeak(&out[at], old, bits);
            if (r.exchanged) {
                break;
            }
            old = r.old_value;
        }
    }
}
