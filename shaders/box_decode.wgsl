// The DAL head's per-proposal steps around its Conv1d layers (docs/model.md §6.2-6.6), P proposals:
// - split:   top-k flat index i (class * YX + cell) -> prop [2, P] u32 (row 0 class, row 1 cell) and the
//            one-hot class onehot [P, ncls] f32 (the class encoding's Conv1d input);
// - gather:  out [P, C] f32 = map [C, YX] f32 at each proposal's cell (C in the params' `channels`);
// - points:  the sampling point of each proposal, points [P, 3] f32 = (cx, cy, height) with
//            c = (reg.center + (cell x, cell y) + 0.5) * out_size_factor * voxel + range min;
// - decode:  rows [P, 12] words = (x, y, z_bottom, dx, dy, dz, yaw, vx, vy, score f32, label u32, keep u32),
//            score = sigmoid(logit[class]) * H[class, cell], label = class (0 when the score is 0, as the
//            argmax over the one-hot-masked scores), dims = exp(dim), z_bottom = height - dz / 2,
//            yaw = atan2(rot0, rot1), keep = (x, y, z_bottom) inside post_center_range (inclusive);
//            qhs [P, ncls] f32 = H[:, cell];
// - compact: one thread; det [2 + 11 P] words = count K, then the K kept rows (box 9, score, label) in
//            proposal order, and in the last word the number of proposals (kept or not) whose box or score
//            is NaN or infinite: the frame's one readback.
// reg [P, 10] f32 = center 2, height 1, dim 3, rot 2, vel 2; logits [P, ncls] f32; heat H [ncls, YX] f32.
// Every buffer is an array of 32-bit words from element 0 (floats through bitcast), so one declaration per
// binding serves every entry point (each uses a gap-free prefix of the bindings). One thread per proposal
// (64 per workgroup), P <= 1024.

struct Params {
    n: u32,
    ncls: u32,
    nx: u32,
    plane: u32,
    scale_x: f32,
    scale_y: f32,
    voxel_x: f32,
    voxel_y: f32,
    min_x: f32,
    min_y: f32,
    channels: u32,
    _p1: u32,
    range_lo: vec4<f32>,
    range_hi: vec4<f32>,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> b1: array<u32>;
@group(0) @binding(2) var<storage, read_write> b2: array<u32>;
@group(0) @binding(3) var<storage, read_write> b3: array<u32>;
@group(0) @binding(4) var<storage, read_write> b4: array<u32>;
@group(0) @binding(5) var<storage, read_write> b5: array<u32>;
@group(0) @binding(6) var<storage, read_write> b6: array<u32>;

// b1 = top-k indices, b2 = prop, b3 = onehot.
@compute @workgroup_size(64)
fn split(@builtin(global_invocation_id) g: vec3<u32>) {
    let i = g.x;
    if (i >= p.n) {
        return;
    }
    let flat = b1[i];
    let k = flat / p.plane;
    b2[i] = k;
    b2[p.n + i] = flat % p.plane;
    for (var c = 0u; c < p.ncls; c++) {
        b3[i * p.ncls + c] = bitcast<u32>(select(0.0, 1.0, c == k));
    }
}

// b1 = prop, b2 = map, b3 = out. One thread per (proposal, channel), channel fastest.
@compute @workgroup_size(64)
fn gather(@builtin(global_invocation_id) g: vec3<u32>) {
    let t = g.x;
    if (t >= p.n * p.channels) {
        return;
    }
    let i = t / p.channels;
    let c = t % p.channels;
    b3[t] = b2[c * p.plane + b1[p.n + i]];
}

fn world_x(reg_cx: f32, cell: u32) -> f32 {
    return (reg_cx + (f32(cell % p.nx) + 0.5)) * p.scale_x * p.voxel_x + p.min_x;
}

fn world_y(reg_cy: f32, cell: u32) -> f32 {
    return (reg_cy + (f32(cell / p.nx) + 0.5)) * p.scale_y * p.voxel_y + p.min_y;
}

fn f(w: u32) -> f32 {
    return bitcast<f32>(w);
}

// b1 = prop, b2 = reg, b3 = points.
@compute @workgroup_size(64)
fn points(@builtin(global_invocation_id) g: vec3<u32>) {
    let i = g.x;
    if (i >= p.n) {
        return;
    }
    let cell = b1[p.n + i];
    b3[3u * i] = bitcast<u32>(world_x(f(b2[10u * i]), cell));
    b3[3u * i + 1u] = bitcast<u32>(world_y(f(b2[10u * i + 1u]), cell));
    b3[3u * i + 2u] = b2[10u * i + 2u];
}

// b1 = prop, b2 = reg, b3 = logits, b4 = heat, b5 = rows, b6 = qhs.
@compute @workgroup_size(64)
fn decode(@builtin(global_invocation_id) g: vec3<u32>) {
    let i = g.x;
    if (i >= p.n) {
        return;
    }
    let k = b1[i];
    let cell = b1[p.n + i];
    let r = 10u * i;
    let x = world_x(f(b2[r]), cell);
    let y = world_y(f(b2[r + 1u]), cell);
    let dx = exp(f(b2[r + 3u]));
    let dy = exp(f(b2[r + 4u]));
    let dz = exp(f(b2[r + 5u]));
    let z = f(b2[r + 2u]) - dz * 0.5;
    let yaw = atan2(f(b2[r + 6u]), f(b2[r + 7u]));
    let logit = f(b3[i * p.ncls + k]);
    let score = 1.0 / (1.0 + exp(-logit)) * f(b4[k * p.plane + cell]);
    let c = vec3<f32>(x, y, z);
    let inside = all(c >= p.range_lo.xyz) && all(c <= p.range_hi.xyz);
    let o = 12u * i;
    b5[o] = bitcast<u32>(x);
    b5[o + 1u] = bitcast<u32>(y);
    b5[o + 2u] = bitcast<u32>(z);
    b5[o + 3u] = bitcast<u32>(dx);
    b5[o + 4u] = bitcast<u32>(dy);
    b5[o + 5u] = bitcast<u32>(dz);
    b5[o + 6u] = bitcast<u32>(yaw);
    b5[o + 7u] = b2[r + 8u];
    b5[o + 8u] = b2[r + 9u];
    b5[o + 9u] = bitcast<u32>(score);
    b5[o + 10u] = select(0u, k, score > 0.0);
    b5[o + 11u] = select(0u, 1u, inside);
    for (var c2 = 0u; c2 < p.ncls; c2++) {
        b6[i * p.ncls + c2] = b4[c2 * p.plane + cell];
    }
}

// b1 = rows, b2 = det. One thread: P <= 1024 rows in order.
@compute @workgroup_size(1)
fn compact() {
    var kept = 0u;
    var non_finite = 0u;
    for (var i = 0u; i < p.n; i++) {
        // A bit test (all exponent bits set): comparisons of NaN may be folded away by the compiler.
        var bad = false;
        for (var w = 0u; w < 10u; w++) {
            bad = bad || (b1[12u * i + w] & 0x7f800000u) == 0x7f800000u;
        }
        non_finite += select(0u, 1u, bad);
        if (b1[12u * i + 11u] != 0u) {
            for (var w = 0u; w < 11u; w++) {
                b2[1u + 11u * kept + w] = b1[12u * i + w];
            }
            kept++;
        }
    }
    b2[0] = kept;
    b2[1u + 11u * p.n] = non_finite;
}
