//! CPU twins of the SVDB sequence helpers (`ops::svdb_seq`, docs/model.md §4.5): the position-embedding
//! input and the branch sort keys.

/// The 8 numbers of each `(b, z, y, x)` row: `y//P, x//P, y%P, x%P, (y+P/2)//P, (x+P/2)//P, (y+P/2)%P, (x+P/2)%P`.
pub fn svdb_pos_input(coords: &[i32], period: i32) -> Vec<f32> {
    let half = period / 2;
    let mut out = Vec::with_capacity(coords.len() * 2);
    for row in coords.chunks_exact(4) {
        let (y, x) = (row[2].div_euclid(period), row[3].div_euclid(period));
        let (ym, xm) = (row[2].rem_euclid(period), row[3].rem_euclid(period));
        let (ys, xs) = (row[2] + half, row[3] + half);
        out.extend(
            [y, x, ym, xm, ys.div_euclid(period), xs.div_euclid(period), ys.rem_euclid(period), xs.rem_euclid(period)]
                .map(|v| v as f32),
        );
    }
    out
}

/// The two branches' sort keys of `ops::svdb_seq::branch_keys` for `keys[..cap]`, `n` valid rows, `bits` key bits.
pub fn branch_keys(keys: &[u32], n: usize, bits: u32) -> (Vec<u32>, Vec<u32>) {
    let mask = (1u64 << bits) as u32 - 1;
    let pad = 1u32 << bits;
    let fwd = keys.iter().enumerate().map(|(i, &k)| if i < n { k & mask } else { pad }).collect();
    let bwd = keys.iter().enumerate().map(|(i, &k)| if i < n { mask - (k & mask) } else { pad }).collect();
    (fwd, bwd)
}
