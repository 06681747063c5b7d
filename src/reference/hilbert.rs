//! CPU twin of `shaders/hilbert.wgsl`, in the classic iterative rotate-and-flip formulation
//! (quadrant by quadrant from the top level down, rotating the remaining coordinates into the
//! sub-square's frame), not Skilling's transpose: the two agree on every cell of the official curve.

/// The index of cell `(y, x)` along the `2^rank x 2^rank` Hilbert curve of the original's template:
/// in the classic `xy2d` recurrence its first axis is `y` and its second `x`. Cells outside the grid
/// give `u32::MAX`, as the shader does.
pub fn hilbert_index(y: i32, x: i32, rank: u32) -> u32 {
    let side = 1i64 << rank;
    let (mut u, mut v) = (y as i64, x as i64);
    if !(0..side).contains(&u) || !(0..side).contains(&v) {
        return u32::MAX;
    }
    let mut d: u64 = 0;
    let mut s = side / 2;
    while s > 0 {
        let hu = (u & s != 0) as u64;
        let hv = (v & s != 0) as u64;
        // Quadrants in curve order: (u, v) bits 00 → 0, 01 → 1, 11 → 2, 10 → 3.
        d += (s * s) as u64 * ((3 * hu) ^ hv);
        if hv == 0 {
            if hu == 1 {
                // Flip both axes within the whole grid (the high bits are dropped by the masks below).
                u = side - 1 - u;
                v = side - 1 - v;
            }
            std::mem::swap(&mut u, &mut v);
        }
        u &= s - 1;
        v &= s - 1;
        s /= 2;
    }
    d as u32
}

/// Keys of `[N, 4]` `(b, z, y, x)` rows.
pub fn hilbert(coords: &[i32], rank: u32) -> Vec<u32> {
    coords.chunks_exact(4).map(|c| hilbert_index(c[2], c[3], rank)).collect()
}
