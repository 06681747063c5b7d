//! CPU twin of `shaders/copy.wgsl`: writing a tensor into a range of one axis of another.

/// Writes `src` (shape `s`) into `dst` (shape `d`) at index `start` of `axis`, element by element
/// through the multi-index.
pub fn copy_into<T: Copy>(src: &[T], s: &[usize], dst: &mut [T], d: &[usize], axis: usize, start: usize) {
    assert_eq!(src.len(), s.iter().product::<usize>());
    assert_eq!(dst.len(), d.iter().product::<usize>());
    let mut idx = vec![0usize; s.len()];
    for &v in src {
        let mut at = 0;
        for k in 0..d.len() {
            at = at * d[k] + idx[k] + if k == axis { start } else { 0 };
        }
        dst[at] = v;
        // Advance the multi-index, last dimension fastest.
        for k in (0..s.len()).rev() {
            idx[k] += 1;
            if idx[k] < s[k] {
                break;
            }
            idx[k] = 0;
        }
    }
}

/// `[rows, cols]` row-major to `[cols, rows]`.
pub fn transpose<T: Copy>(src: &[T], rows: usize, cols: usize) -> Vec<T> {
    assert_eq!(src.len(), rows * cols);
    (0..cols).flat_map(|j| (0..rows).map(move |i| src[i * cols + j])).collect()
}
