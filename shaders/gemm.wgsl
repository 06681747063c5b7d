// Dense GEMM operands for the matmul cores: per group g, C = A * B then the fused epilogue.
// A(m, k) = a[a_off + g*a_sg + m*a_sm + k*a_sk]   (row-major: a_sm = K, a_sk = 1; transposed: a_sm = 1, a_sk = M;
//                                                  read as vec4s along k when A_VEC4)
// B(k, n) = b[b_off + g*b_sg + k*b_sk + n*b_sn]   (read as vec4s when B_VEC4)
// C(m, n) = out[out_off + g*M*N + m*N + n], row-major; the epilogue's channel is m (CH_AXIS 0) or n (CH_AXIS 1).
// a and b hold f32 words, or packed halves when A_F16 / B_F16 (a weight stored as f16: packed_weights.wgsl);
// offsets and strides count elements either way.

override CH_AXIS: u32 = 0u;
// B read as whole vec4s (the host checks b_sn = 1 and that b_off, b_sk, b_sg and N are multiples of 4).
override B_VEC4: bool = false;
override A_F16: bool = false;
override B_F16: bool = false;

struct Params {
    m: u32, n: u32, k: u32, groups: u32,
    a_off: u32, a_sg: u32, a_sm: u32, a_sk: u32,
    b_off: u32, b_sg: u32, b_sk: u32, b_sn: u32,
    out_off: u32, res_off: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<vec4<u32>>;
@group(0) @binding(2) var<storage, read> b: array<vec4<u32>>;

fn mm_dims() -> vec4<u32> {
    return vec4<u32>(p.m, p.n, p.k, p.groups);
}

fn load_a(g: u32, m: u32, k: u32) -> f32 {
    // Branch-free: every lane loads (clamped in bounds), lanes outside take 0.
    let i = p.a_off + g * p.a_sg + m * p.a_sm + k * p.a_sk;
    let word = a[min(packed_vec(i, A_F16), arrayLength(&a) - 1u)][packed_lane(i, A_F16)];
    return select(0.0, packed_value(word, i, A_F16), m < p.m && k < p.k);
}

fn load_a4(g: u32, m: u32, k: u32) -> vec4<f32> {
    // Host-checked when A_VEC4: a_sk = 1 and a_off, a_sg, a_sm (= K) multiples of 4.
    let i = p.a_off + g * p.a_sg + m * p.a_sm + k;
    let v = packed_value4(a[min(packed_vec(i, A_F16), arrayLength(&a) - 1u)], i, A_F16);
    return select(vec4<f32>(0.0), v, m < p.m && k < p.k);
}

fn b_at(i: u32) -> f32 {
    let j = min(i, packed_len(arrayLength(&b), B_F16) - 1u);
    return packed_value(b[packed_vec(j, B_F16)][packed_lane(j, B_F16)], j, B_F16);
}

fn load_b4(g: u32, k: u32, n: u32) -> vec4<f32> {
    let i = p.b_off + g * p.b_sg + k * p.b_sk + n * p.b_sn;
    if (B_VEC4) {
        // Host-checked: B rows contiguous, 16-byte aligned, N a multiple of 4, so n < N covers n..n+4.
        let v = packed_value4(b[min(packed_vec(i, B_F16), arrayLength(&b) - 1u)], i, B_F16);
        return select(vec4<f32>(0.0), v, k < p.k && n < p.n);
    }
    let s = p.b_sn;
    let ok = k < p.k;
    return vec4<f32>(select(0.0, b_at(i), ok && n < p.n), select(0.0, b_at(i + s), ok && n + 1u < p.n),
                     select(0.0, b_at(i + 2u * s), ok && n + 2u < p.n), select(0.0, b_at(i + 3u * s), ok && n + 3u < p.n));
}

fn store(g: u32, m: u32, n: u32, v: f32) {
    epilogue_store(g * p.m * p.n + m * p.n + n, select(m, n, CH_AXIS == 1u), v);
}
