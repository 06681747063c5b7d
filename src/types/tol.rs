//! How far a GPU result may be from its reference.

/// An accepted difference between a GPU result `g` and its reference `r`: `|g - r| <= abs + rel * |r|`.
#[derive(Clone, Copy, Debug)]
pub struct Tol {
    pub abs: f32,
    pub rel: f32,
}
