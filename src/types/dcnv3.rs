//! The shape parameters of a DCNv3 layer.

/// Shape parameters of a DCNv3 layer (square kernel, as InternImage builds it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dcnv3 {
    pub kernel: usize,
    pub stride: usize,
    pub pad: usize,
    pub dilation: usize,
    pub groups: usize,
    pub offset_scale: f32,
    /// The mask tensor holds logits: softmax over each group's `K*K` values inside the kernel
    /// (the original applies `F.softmax(mask, -1)` before the core). False: already normalised.
    pub softmax_mask: bool,
    /// Elements per thread (4-channel vectors on the vec4 path, else channels), 1..=4; `None` = 4, the
    /// fastest measured on lavapipe. A group's elements are spread evenly over `ceil(elems / this)`
    /// threads; each reads the group's offsets and masks once.
    pub elems_per_thread: Option<usize>,
}

impl Dcnv3 {
    /// The model's configuration: 3x3, stride 1, pad 1, dilation 1, offset scale 1, normalised masks.
    pub fn model(groups: usize) -> Dcnv3 {
        Dcnv3 {
            kernel: 3,
            stride: 1,
            pad: 1,
            dilation: 1,
            groups,
            offset_scale: 1.0,
            softmax_mask: false,
            elems_per_thread: None,
        }
    }
    /// Kernel points per group, `K*K`.
    pub fn points(&self) -> usize {
        self.kernel * self.kernel
    }
    /// Output size for an `h x w` input: `(h + 2*pad - (dilation*(K-1) + 1)) / stride + 1`, or
    /// `None` when the dilated kernel does not fit (or a parameter is zero).
    pub fn out_size(&self, h: usize, w: usize) -> Option<(usize, usize)> {
        if self.kernel == 0 || self.stride == 0 || self.dilation == 0 {
            return None;
        }
        let span = self.dilation * (self.kernel - 1) + 1;
        let f = |n: usize| (n + 2 * self.pad).checked_sub(span).map(|d| d / self.stride + 1);
        Some((f(h)?, f(w)?))
    }
}
