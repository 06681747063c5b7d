// Heatmap local-maximum suppression (docs/model.md §6.2): out = h * (h == max3x3(h)) where the 3x3 max
// (stride 1, no padding) exists only for interior cells, so cells on the outer border become 0; classes
// whose bit is set in `skip` keep h unchanged everywhere. Equal neighbours (plateaus) all survive.
// Layout: heat and out [classes, Y, X] f32 from element offsets; skip is a bit mask over classes
// (class k: bit k % 32 of word k / 32, up to 256 classes). One thread per cell; 256 threads per
// workgroup; the grid may be split over x, y, z (linear index = x + nx * (y + ny * z)).

struct Params { classes: u32, ny: u32, nx: u32, in_off: u32, out_off: u32, _p0: u32, _p1: u32, _p2: u32, skip: array<vec4<u32>, 2> }

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> heat: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let i = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * 256u + t;
    let plane = p.ny * p.nx;
    if (i >= p.classes * plane) {
        return;
    }
    let k = i / plane;
    let y = (i % plane) / p.nx;
    let x = i % p.nx;
    let h = heat[p.in_off + i];
    var v = h;
    if (((p.skip[k / 128u][(k / 32u) % 4u] >> (k % 32u)) & 1u) == 0u) {
        if (x == 0u || y == 0u || x + 1u >= p.nx || y + 1u >= p.ny) {
            v = 0.0;
        } else {
            var m = h;
            for (var dy = 0u; dy < 3u; dy++) {
                let row = p.in_off + i + dy * p.nx - p.nx - 1u;
                m = max(m, max(heat[row], max(heat[row + 1u], heat[row + 2u])));
            }
            v = select(0.0, h, h == m);
        }
    }
    out[p.out_off + i] = v;
}
