// Dense GEMM operands for the matmul cores: per group g, C = A * B then the fused epilogue.
// A(m, k) = a[a_off + g*a_sg + m*a_sm + k*a_sk]   (row-major: a_sm = K, a_sk = 1; transposed: a_sm = 1, a_sk = M)
// B(k, n) = b[b_off + g*b_sg + k*b_sk + n*b_sn]   (read as vec4s when b_sn = 1 and the row start is 16-byte aligned)
// C(m, n) = out[out_off + g*M*N + m*N + n], row-major; the epilogue's channel is m (CH_AXIS 0) or n (CH_AXIS 1).

override CH_AXIS: u32 = 0u;

struct Params {
    m: u32, n: u32, k: u32, groups: u32,
    a_off: u32, a_sg: u32, a_sm: u32, a_sk: u32,
    b_off: u32, b_sg: u32, b_sk: u32, b_sn: u32,
    out_off: u32, res_off: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<vec4<f32>>;

fn mm_dims() -> vec4<u32> {
    return vec4<u32>(p.m, p.n, p.k, p.groups);
}

fn load_a(g: u32, m: u32, k: u32) -> f32 {
    if (m >= p.m || k >= p.k) {
        return 0.0;
    }
    return a[p.a_off + g * p.a_sg + m * p.a_sm + k * p.a_sk];
}

fn b_at(i: u32) -> f32 {
    return b[i >> 2u][i & 3u];
}

fn load_b4(g: u32, k: u32, n: u32) -> vec4<f32> {
    if (k >= p.k) {
        return vec4<f32>(0.0);
    }
    let i = p.b_off + g * p.b_sg + k * p.b_sk + n * p.b_sn;
    if (p.b_sn == 1u && (i & 3u) == 0u && n + 3u < p.n) {
        return b[i >> 2u];
    }
    var v = vec4<f32>(0.0);
    for (var c = 0u; c < 4u; c++) {
        if (n + c < p.n) {
            v[c] = b_at(i + c * p.b_sn);
        }
    }
    return v;
}

fn store(g: u32, m: u32, n: u32, v: f32) {
    epilogue_store(g * p.m * p.n + m * p.n + n, select(m, n, CH_AXIS == 1u), v);
}
