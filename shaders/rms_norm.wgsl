// RMSNorm over the last dimension (mamba-ssm): out[r, c] = x[r, c] * rsqrt(mean_c(x[r, c]^2) + eps) * w[c].
// Layout: x and out [rows, C] row-major (channels-last), w [C]; all from element offsets.
// Teams of TEAM invocations (WG / TEAM per workgroup, team reductions from the prelude); workgroup
// g (linear index x + nx * (y + ny * z) of a split grid) covers rows [g * iters * teams, ...), its
// teams taking `iters` rows each in turn. Lane l takes columns l, l + TEAM, ...: with PER > 0 it
// keeps its PER values of x and w in registers (x read once, w once per `iters` rows); with
// PER = 0 it streams them from memory (two reads) for rows too long for registers.

override PER: u32 = 1u;

struct Params { rows: u32, c: u32, x_off: u32, out_off: u32, w_off: u32, eps: f32, iters: u32 }

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> w: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let teams = WG / TEAM;
    let first = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * p.iters * teams + t / TEAM;
    let lane = t % TEAM;
    var wr: array<f32, MAXPER>;
    if (PER > 0u) {
        for (var k = 0u; k < PER; k++) {
            let j = lane + k * TEAM;
            if (j < p.c) {
                wr[k] = w[p.w_off + j];
            }
        }
    }
    for (var it = 0u; it < p.iters; it++) {
        let row = first + it * teams;
        // A team past the last row reads nothing but still joins the reduction.
        let n = select(0u, p.c, row < p.rows);
        let xb = p.x_off + row * p.c;
        let ob = p.out_off + row * p.c;
        var v: array<f32, MAXPER>;
        var q = 0.0;
        if (PER > 0u) {
            for (var k = 0u; k < PER; k++) {
                let j = lane + k * TEAM;
                if (j < n) {
                    v[k] = x[xb + j];
                    q += v[k] * v[k];
                }
            }
        } else {
            for (var j = lane; j < n; j += TEAM) {
                let a = x[xb + j];
                q += a * a;
            }
        }
        let rstd = inverseSqrt(team_sum(q, t) / f32(p.c) + p.eps);
        if (PER > 0u) {
            for (var k = 0u; k < PER; k++) {
                let j = lane + k * TEAM;
                if (j < n) {
                    out[ob + j] = v[k] * rstd * wr[k];
                }
            }
        } else {
            for (var j = lane; j < n; j += TEAM) {
                out[ob + j] = x[xb + j] * rstd * w[p.w_off + j];
            }
        }
    }
}
