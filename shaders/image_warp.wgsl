// Test-time image preparation (docs/model.md §1): the 8-bit RGB source images of every camera warped
// by one affine map into the network input, OpenCV 4.x `warpAffine` INTER_LINEAR with a constant-0
// border, bit for bit. The source position of output pixel (x, y) is quantised to 1/32 px:
//   X = (row_x[y] + col_x[x]) >> 5,  Y = (row_y[y] + col_y[x]) >> 5   (arithmetic shifts)
// where the host computed, in float64 with rint (half to even), from the inverse map (A11 A12 b1; A21 A22 b2):
//   row_x[y] = rint((A12*y + b1)*1024) + 16,  col_x[x] = rint(A11*x*1024)   (likewise row_y, col_y with A22, b2, A21).
// Integer source pixel (X >> 5, Y >> 5), fractions fx = X & 31, fy = Y & 31; the four corners weigh
// (32-fy)(32-fx), (32-fy)fx, fy(32-fx), fy fx (/1024); a corner outside the image counts 0. The weighted sum
// of 8-bit values is an integer below 2^18 and /1024 is exact, so this equals OpenCV's float32 sum exactly.
// Output: f32 0..255, RGB order (no channel reversal, no normalisation: the camera branch does both).
// Layout: src = u32 words holding the bytes of all cameras' HWC images back to back, little-endian
// (byte b in word b >> 2, bits 8 (b & 3)); table i32 [col_x (win), col_y (win), row_x (hin), row_y (hin)];
// out [ncam, 3, hin, win] f32 from element offset out_off. One thread per output pixel (all 3 channels),
// 256 threads per workgroup; the grid may be split over x, y, z (linear index = x + nx * (y + ny * z)).

struct Params {
    ncam: u32,
    hs: u32,
    ws: u32,
    hin: u32,
    win: u32,
    out_off: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> out: array<f32>;
@group(0) @binding(2) var<storage, read> src: array<u32>;
@group(0) @binding(3) var<storage, read> table: array<i32>;

fn src_byte(b: u32) -> u32 {
    return (src[b >> 2u] >> ((b & 3u) * 8u)) & 255u;
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let i = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * 256u + t;
    let plane = p.hin * p.win;
    if (i >= p.ncam * plane) {
        return;
    }
    let x = i % p.win;
    let y = (i / p.win) % p.hin;
    let cam = i / plane;
    let sx = (table[2u * p.win + y] + table[x]) >> 5u;
    let sy = (table[2u * p.win + p.hin + y] + table[p.win + x]) >> 5u;
    let ix = sx >> 5u;
    let iy = sy >> 5u;
    let fx = sx & 31;
    let fy = sy & 31;
    var acc = vec3<i32>(0);
    for (var dy = 0; dy < 2; dy++) {
        let yy = iy + dy;
        let wy = select(32 - fy, fy, dy == 1);
        if (yy < 0 || yy >= i32(p.hs) || wy == 0) {
            continue;
        }
        for (var dx = 0; dx < 2; dx++) {
            let xx = ix + dx;
            let wx = select(32 - fx, fx, dx == 1);
            if (xx < 0 || xx >= i32(p.ws) || wx == 0) {
                continue;
            }
            let b = ((cam * p.hs + u32(yy)) * p.ws + u32(xx)) * 3u;
            let v = vec3<i32>(i32(src_byte(b)), i32(src_byte(b + 1u)), i32(src_byte(b + 2u)));
            acc += v * (wy * wx);
        }
    }
    let o = p.out_off + cam * 3u * plane + y * p.win + x;
    let f = vec3<f32>(acc) * (1.0 / 1024.0);
    out[o] = f.x;
    out[o + plane] = f.y;
    out[o + 2u * plane] = f.z;
}
