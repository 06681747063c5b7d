// Softmax along one axis, numerically stable: out[k] = exp(x[k] - max) / sum_j exp(x[j] - max).
// Layout: the input is seen as [outer, A, inner] (row-major, from element offsets); a "line" is one
// (o, i) pair and its elements are the `len` values of the axis range [c0, c0 + len), element k at
//   x_off + o * x_stride + i + k * inner        (x_off already includes c0 * inner, x_stride = A * inner)
// and is written at the same place of the output (out_off, out_stride), which may be the full
// [outer, A, inner] tensor (the rest is not written) or the compact [outer, len, inner] range.
// Workgroup grid split over x, y, z; linear workgroup index = x + nx * (y + ny * z).
//
// `rows` (inner = 1): one team of TEAM invocations per line (WG / TEAM lines per workgroup, team
// reductions from the prelude); lane l takes elements l, l + TEAM, ... and keeps its PER of them in
// registers (one read), or with PER = 0 streams them (online max/sum pass, then the write pass).
// `columns` (inner > 1): one invocation per line, adjacent invocations reading adjacent addresses;
// an online max/sum pass then the write pass.

override PER: u32 = 1u;

struct Params { lines: u32, len: u32, inner: u32, x_off: u32, x_stride: u32, out_off: u32, out_stride: u32 }

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(WG)
fn rows(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let line = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * (WG / TEAM) + t / TEAM;
    let lane = t % TEAM;
    // A team past the last line reads nothing but still joins the reductions.
    let n = select(0u, p.len, line < p.lines);
    let xb = p.x_off + (line / p.inner) * p.x_stride + line % p.inner;
    let ob = p.out_off + (line / p.inner) * p.out_stride + line % p.inner;
    var v: array<f32, MAXPER>;
    var m = -3.40282347e38;
    if (PER > 0u) {
        for (var k = 0u; k < PER; k++) {
            let j = lane + k * TEAM;
            if (j < n) {
                v[k] = x[xb + j * p.inner];
                m = max(m, v[k]);
            }
        }
        let mx = team_max(m, t);
        var s = 0.0;
        for (var k = 0u; k < PER; k++) {
            let j = lane + k * TEAM;
            if (j < n) {
                v[k] = exp(v[k] - mx);
                s += v[k];
            }
        }
        let inv = 1.0 / team_sum(s, t);
        for (var k = 0u; k < PER; k++) {
            let j = lane + k * TEAM;
            if (j < n) {
                out[ob + j * p.inner] = v[k] * inv;
            }
        }
    } else {
        // Online: rescale the running sum whenever the running maximum grows.
        var s = 0.0;
        for (var j = lane; j < n; j += TEAM) {
            let a = x[xb + j * p.inner];
            if (a > m) {
                s = s * exp(m - a) + 1.0;
                m = a;
            } else {
                s += exp(a - m);
            }
        }
        let mx = team_max(m, t);
        let inv = 1.0 / team_sum(s * exp(m - mx), t);
        for (var j = lane; j < n; j += TEAM) {
            out[ob + j * p.inner] = exp(x[xb + j * p.inner] - mx) * inv;
        }
    }
}

@compute @workgroup_size(WG)
fn columns(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) t: u32) {
    let line = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * WG + t;
    if (line >= p.lines) {
        return;
    }
    let xb = p.x_off + (line / p.inner) * p.x_stride + line % p.inner;
    let ob = p.out_off + (line / p.inner) * p.out_stride + line % p.inner;
    var m = x[xb];
    var s = 1.0;
    for (var k = 1u; k < p.len; k++) {
        let a = x[xb + k * p.inner];
        if (a > m) {
            s = s * exp(m - a) + 1.0;
            m = a;
        } else {
            s += exp(a - m);
        }
    }
    let inv = 1.0 / s;
    for (var k = 0u; k < p.len; k++) {
        out[ob + k * p.inner] = exp(x[xb + k * p.inner] - m) * inv;
    }
}
