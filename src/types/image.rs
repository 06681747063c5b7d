//! An 8-bit RGB image in memory.

/// An 8-bit RGB image, row-major `[height, width, 3]`.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `height * width * 3` bytes, `R, G, B` per pixel.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// The image borrowed as an [`RgbView`].
    pub fn view(&self) -> RgbView<'_> {
        RgbView { width: self.width, height: self.height, data: &self.data }
    }
}

/// A borrowed 8-bit RGB image, row-major `[height, width, 3]`: a camera's buffer as it delivers it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RgbView<'a> {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// `height * width * 3` bytes, `R, G, B` per pixel.
    pub data: &'a [u8],
}
