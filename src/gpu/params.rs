//! Kernel parameters: each shader's `Params` uniform (binding 0) as one `#[repr(C)]` Pod struct, declared with
//! [`shader_params!`] so that it carries a description of its fields. `tests/it/shader_params.rs` compares every
//! description with the WGSL struct of the same name through naga's reflection of the shader.

/// A shader's uniform struct as Rust: the bytes [`super::Gpu::kernel`] uploads.
pub trait ShaderParams: bytemuck::Pod {
    const LAYOUT: ParamsLayout;
}

/// A [`ShaderParams`] struct as its WGSL twin must be: the struct's name, its fields and its size in bytes.
#[derive(Clone, Copy, Debug)]
pub struct ParamsLayout {
    pub name: &'static str,
    pub fields: &'static [ParamsField],
    pub size: usize,
}

/// One field: its name, its Rust type as written (`u32`, `f32`, `[f32; 4]` for a `vec4<f32>`, `[[u32; 4]; 2]`
/// for an `array<vec4<u32>, 2>`) and its byte offset.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ParamsField {
    pub name: &'static str,
    pub ty: &'static str,
    pub offset: usize,
}

/// Defines a `#[repr(C)]` Pod params struct (named like the WGSL struct it mirrors) and its [`ShaderParams`]
/// description together:
/// `shader_params! { /// docs \n pub struct Params { pub n: u32, pub scale: f32 } }`.
#[macro_export]
macro_rules! shader_params {
    ($(#[$meta:meta])* pub struct $name:ident { $(pub $field:ident: $ty:ty),* $(,)? }) => {
        $(#[$meta])*
        #[repr(C)]
        #[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
        pub struct $name {
            $(pub $field: $ty),*
        }

        impl $crate::gpu::ShaderParams for $name {
            const LAYOUT: $crate::gpu::ParamsLayout = $crate::gpu::ParamsLayout {
                name: stringify!($name),
                fields: &[$($crate::gpu::ParamsField {
                    name: stringify!($field),
                    ty: stringify!($ty),
                    offset: std::mem::offset_of!($name, $field),
                }),*],
                size: std::mem::size_of::<$name>(),
            };
        }
    };
}
