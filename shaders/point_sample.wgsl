// Image feature per 3-D point (the head's proposals, docs/model.md §6.4). For point p (ego frame):
// per camera q = A_cam * (p, 1) (A = inverse(sensor2keyego), 3x4 from the host), valid if q.z > 0.5,
// u = K * (q.x / q.z, q.y / q.z, 1); the camera minimising |u.x * valid - K[0][2]| is chosen (the first
// on ties; an invalid camera scores |K[0][2]|). Its image point post_rot[0..2] * u + post_tran[0..2],
// divided by the feature downsample, is where the camera's feature map is sampled bilinearly with
// align_corners=True (feature column j at that coordinate j), corners outside the map counting 0.
// Layout: points [P, 3] f32; features [ncam, C, h, w] f32; out [P, C] or [C, P] f32 (strides out_sp,
// out_sc); cams [P] u32 gets the chosen camera. All from element offsets.
// The calibration sits in the params: per camera 8 vec4 = A rows 0..2, K rows 0..2 (xyz), then
// (post_rot row r, post_tran[r]) for r = 0, 1.
// One thread per (point, channel), channel fastest; each thread repeats the camera choice (arithmetic on
// the params only) and the channel-0 thread writes the camera index. 256 threads per workgroup; the grid
// may be split over x, y, z (linear index = x + nx * (y + ny * z)).

struct Params {
    n: u32,
    ncam: u32,
    channels: u32,
    h: u32,
    w: u32,
    points_off: u32,
    feat_off: u32,
    out_off: u32,
    out_sp: u32,
    out_sc: u32,
    cams_off: u32,
    downsample: f32,
    cam: array<vec4<f32>, 128>,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> points: array<f32>;
@group(0) @binding(2) var<storage, read> features: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;
@group(0) @binding(4) var<storage, read_write> cams: array<u32>;

fn corner(base: u32, x: i32, y: i32) -> f32 {
    if (x < 0 || y < 0 || x >= i32(p.w) || y >= i32(p.h)) {
        return 0.0;
    }
    return features[base + u32(y) * p.w + u32(x)];
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let i = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * 256u + t;
    if (i >= p.n * p.channels) {
        return;
    }
    let pt = i / p.channels;
    let ch = i % p.channels;
    let b = p.points_off + 3u * pt;
    let x = vec4<f32>(points[b], points[b + 1u], points[b + 2u], 1.0);
    var best = 0u;
    var best_score = 0.0;
    var best_u = vec3<f32>(0.0);
    for (var c = 0u; c < p.ncam; c++) {
        let m = 8u * c;
        let q = vec3<f32>(dot(p.cam[m], x), dot(p.cam[m + 1u], x), dot(p.cam[m + 2u], x));
        let nrm = vec3<f32>(q.x / q.z, q.y / q.z, 1.0);
        let u = vec3<f32>(dot(p.cam[m + 3u].xyz, nrm), dot(p.cam[m + 4u].xyz, nrm), dot(p.cam[m + 5u].xyz, nrm));
        let score = abs(select(0.0, u.x, q.z > 0.5) - p.cam[m + 3u].z);
        if (c == 0u || score < best_score) {
            best = c;
            best_score = score;
            best_u = u;
        }
    }
    if (ch == 0u) {
        cams[p.cams_off + pt] = best;
    }
    let m = 8u * best;
    let fx = (dot(p.cam[m + 6u].xyz, best_u) + p.cam[m + 6u].w) / p.downsample;
    let fy = (dot(p.cam[m + 7u].xyz, best_u) + p.cam[m + 7u].w) / p.downsample;
    var v = 0.0;
    // A point on a camera's plane (q.z = 0) gives no finite position: it samples nothing.
    if (abs(fx) < 1e7 && abs(fy) < 1e7) {
        let x0 = floor(fx);
        let y0 = floor(fy);
        let wx1 = fx - x0;
        let wy1 = fy - y0;
        let wx0 = x0 + 1.0 - fx;
        let wy0 = y0 + 1.0 - fy;
        let xi = i32(x0);
        let yi = i32(y0);
        let base = p.feat_off + (best * p.channels + ch) * p.h * p.w;
        v = corner(base, xi, yi) * (wx0 * wy0) + corner(base, xi + 1, yi) * (wx1 * wy0)
            + corner(base, xi, yi + 1) * (wx0 * wy1) + corner(base, xi + 1, yi + 1) * (wx1 * wy1);
    }
    out[p.out_off + pt * p.out_sp + ch * p.out_sc] = v;
}
