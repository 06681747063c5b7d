// LayerNorm over the last dimension with an optional activation epilogue (torch.nn.LayerNorm):
//   out[r, c] = act((x[r, c] - mean_r) * rsqrt(var_r + eps) * w[c] + b[c]),
// var_r the biased variance (mean of squared deviations from the mean, computed in a second pass).
// Sums run over x - x[r, 0] (exact for values within a factor 2 of it), so a large common offset
// does not swamp the f32 mean.
// Layout: x and out [rows, C] row-major (channels-last), w and b [C]; all from element offsets.
// Teams of TEAM invocations (WG / TEAM per workgroup, team reductions from the prelude); workgroup
// g (linear index x + nx * (y + ny * z) of a split grid) covers rows [g * iters * teams, ...), its
// teams taking `iters` rows each in turn. Lane l takes columns l, l + TEAM, ...: with PER > 0 it
// keeps its PER values of x, w and b in registers (x read once, w and b once per `iters` rows);
// with PER = 0 it streams them from memory (three reads) for rows too long for registers.
// ACT: activation.wgsl code.

override PER: u32 = 1u;
override ACT: u32 = 0u;

struct Params { rows: u32, c: u32, x_off: u32, out_off: u32, w_off: u32, b_off: u32, eps: f32, iters: u32 }

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> w: array<f32>;
@group(0) @binding(3) var<storage, read> b: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(WG)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let teams = WG / TEAM;
    let first = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * p.iters * teams + t / TEAM;
    let lane = t % TEAM;
    let inv_c = 1.0 / f32(p.c);
    var wr: array<f32, MAXPER>;
    var br: array<f32, MAXPER>;
    if (PER > 0u) {
        for (var k = 0u; k < PER; k++) {
            let j = lane + k * TEAM;
            if (j < p.c) {
                wr[k] = w[p.w_off + j];
                br[k] = b[p.b_off + j];
            }
        }
    }
    for (var it = 0u; it < p.iters; it++) {
        let row = first + it * teams;
        // A team past the last row reads nothing but still joins the reductions.
        let n = select(0u, p.c, row < p.rows);
        let xb = p.x_off + row * p.c;
        let ob = p.out_off + row * p.c;
        var x0 = 0.0;
        if (n > 0u) {
            x0 = x[xb];
        }
        // v holds x - x0; mean is the mean of x - x0.
        var v: array<f32, MAXPER>;
        var s = 0.0;
        if (PER > 0u) {
            for (var k = 0u; k < PER; k++) {
                let j = lane + k * TEAM;
                if (j < n) {
                    v[k] = x[xb + j] - x0;
                    s += v[k];
                }
            }
        } else {
            for (var j = lane; j < n; j += TEAM) {
                s += x[xb + j] - x0;
            }
        }
        let mean = team_sum(s, t) * inv_c;
        var q = 0.0;
        if (PER > 0u) {
            for (var k = 0u; k < PER; k++) {
                let j = lane + k * TEAM;
                if (j < n) {
                    let d = v[k] - mean;
                    q += d * d;
                }
            }
        } else {
            for (var j = lane; j < n; j += TEAM) {
                let d = (x[xb + j] - x0) - mean;
                q += d * d;
            }
        }
        let rstd = inverseSqrt(team_sum(q, t) * inv_c + p.eps);
        if (PER > 0u) {
            for (var k = 0u; k < PER; k++) {
                let j = lane + k * TEAM;
                if (j < n) {
                    out[ob + j] = activate((v[k] - mean) * rstd * wr[k] + br[k], ACT);
                }
            }
        } else {
            for (var j = lane; j < n; j += TEAM) {
                out[ob + j] = activate(((x[xb + j] - x0) - mean) * rstd * w[p.w_off + j] + b[p.b_off + j], ACT);
            }
        }
    }
}
