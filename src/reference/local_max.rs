//! CPU twin of `shaders/local_max.wgsl`: the head's 3x3 local-maximum suppression, as the original
//! builds it (a zero map, the unpadded 3x3 max pool written into its interior, skipped classes copied).

/// `heat [classes, ny, nx]` → `heat * (heat == local_max)`; classes in `skip` are returned unchanged.
pub fn local_max(heat: &[f32], classes: usize, ny: usize, nx: usize, skip: &[usize]) -> Vec<f32> {
    let mut local = vec![0.0f32; heat.len()];
    for k in 0..classes {
        let at = |y: usize, x: usize| heat[(k * ny + y) * nx + x];
        if skip.contains(&k) {
            for y in 0..ny {
                for x in 0..nx {
                    local[(k * ny + y) * nx + x] = at(y, x);
                }
            }
            continue;
        }
        for y in 1..ny.saturating_sub(1) {
            for x in 1..nx.saturating_sub(1) {
                let mut m = f32::NEG_INFINITY;
                for yy in y - 1..=y + 1 {
                    for xx in x - 1..=x + 1 {
                        m = m.max(at(yy, xx));
                    }
                }
                local[(k * ny + y) * nx + x] = m;
            }
        }
    }
    heat.iter().zip(&local).map(|(&h, &m)| if h == m { h } else { 0.0 }).collect()
}
