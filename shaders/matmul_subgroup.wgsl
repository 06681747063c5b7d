// Register-blocked matrix product core that shares the A operand through subgroup shuffles (what
// lavapipe wants: its cost follows the number of memory loads, not FLOPs). For each group g it
// computes C[g] (M x N) = A[g] (M x K) * B[g] (K x N) through the op part's mm_dims() -> (M, N, K, G),
// load_a(g, m, k), load_b4(g, k, n) (B[k, n..n+4], zeros outside) and store(g, m, n, value).
// Workgroup: 64 threads in 1-D; output tile 64 x 64; thread t owns rows 16*(t/16)..+16 and
// columns 4*(t%16)..+4. Lane l of a subgroup loads A[row, k0 + l] for its 16 rows and every lane takes
// A[row, k0 + j] from lane j, so A is read once per subgroup instead of once per thread.
// Needs a fixed subgroup size SG that divides 16 (a subgroup then never straddles two row groups).
// Tiles are numbered g * tiles_m * tiles_n + tm * tiles_n + tn over a split grid.

override SG: u32 = 8u;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32, @builtin(subgroup_invocation_id) lane: u32) {
    let d = mm_dims();
    let tiles_m = (d.x + 63u) / 64u;
    let tiles_n = (d.y + 63u) / 64u;
    let tile = wid.x + nwg.x * (wid.y + nwg.y * wid.z);
    if (tile >= tiles_m * tiles_n * d.w) {
        return;
    }
    let tn = tile % tiles_n;
    let tm = (tile / tiles_n) % tiles_m;
    let g = tile / (tiles_n * tiles_m);
    let row0 = tm * 64u + (t / 16u) * 16u;
    let col = tn * 64u + (t % 16u) * 4u;

    var acc: array<vec4<f32>, 16>;
    for (var r = 0u; r < 16u; r++) {
        acc[r] = vec4<f32>(0.0);
    }
    for (var k0 = 0u; k0 < d.z; k0 += SG) {
        var a: array<f32, 16>;
        for (var r = 0u; r < 16u; r++) {
            a[r] = load_a(g, row0 + r, k0 + lane);
        }
        let kn = min(SG, d.z - k0);
        for (var j = 0u; j < kn; j++) {
            let b = load_b4(g, k0 + j, col);
            for (var r = 0u; r < 16u; r++) {
                acc[r] += subgroupShuffle(a[r], j) * b;
            }
        }
    }
    for (var r = 0u; r < 16u; r++) {
        let row = row0 + r;
        if (row >= d.x) {
            break;
        }
        for (var c = 0u; c < 4u; c++) {
            if (col + c < d.y) {
                store(g, row, col + c, acc[r][c]);
            }
        }
    }
}
