// Weights of the matrix-product operators (gemm operands, conv2d, conv_transpose2d, sparse_conv) in either
// storage, bound as array<vec4<u32>> both ways so one shader serves both (the operand part picks the mode
// with an override constant, passed here as `half`):
// - f32 (half false): element i is word i, bitcast.
// - f16 (half true): IEEE halves, two per u32, element 2j in the low 16 bits of word j (what
//   unpack2x16float returns as .x and what the host's little-endian f16 upload writes); arithmetic stays f32.
// Loads index storage directly (vector and component), never a private vector by a dynamic index.

// The vec4 of the binding that holds element i.
fn packed_vec(i: u32, half: bool) -> u32 {
    return i >> select(2u, 3u, half);
}

// The component of that vec4 holding element i.
fn packed_lane(i: u32, half: bool) -> u32 {
    return select(i & 3u, (i >> 1u) & 3u, half);
}

// Element i's value from the word that holds it (see packed_vec, packed_lane).
fn packed_value(word: u32, i: u32, half: bool) -> f32 {
    if (half) {
        let h = unpack2x16float(word);
        return select(h.x, h.y, (i & 1u) != 0u);
    }
    return bitcast<f32>(word);
}

// Elements i..i+3 (i a multiple of 4) from the vec4 that holds them (packed_vec(i, half)).
fn packed_value4(v: vec4<u32>, i: u32, half: bool) -> vec4<f32> {
    if (half) {
        let upper = (i & 4u) != 0u;
        return vec4<f32>(unpack2x16float(select(v.x, v.z, upper)), unpack2x16float(select(v.y, v.w, upper)));
    }
    return bitcast<vec4<f32>>(v);
}

// Elements a binding of n vec4s holds.
fn packed_len(n: u32, half: bool) -> u32 {
    return n << select(2u, 3u, half);
}
