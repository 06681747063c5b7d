//! Every shader's uniform structs against their Rust twins (`ops::shader_params()`): the same name, the same
//! fields in the same order with the same types and offsets, the same size, read from naga's reflection of the
//! shader module. Without a device.

use bevdilation::gpu::ParamsLayout;
use naga::{ArraySize, Module, ScalarKind, Type, TypeInner, VectorSize};

/// A WGSL type as the Rust field type that mirrors it (`vec4<f32>` is `[f32; 4]`), or why it has none.
fn rust_type(module: &Module, ty: &Type) -> Result<String, String> {
    match ty.inner {
        TypeInner::Scalar(s) => scalar(s),
        TypeInner::Vector { size, scalar: s } => {
            let n = match size {
                VectorSize::Bi => 2,
                VectorSize::Tri => 3,
                VectorSize::Quad => 4,
            };
            Ok(format!("[{}; {n}]", scalar(s)?))
        }
        TypeInner::Array { base, size: ArraySize::Constant(n), stride } => {
            let elem = &module.types[base];
            let elem_size = rust_size(module, elem)?;
            if stride as usize != elem_size {
                return Err(format!("array stride {stride} is not its element's size {elem_size}"));
            }
            Ok(format!("[{}; {n}]", rust_type(module, elem)?))
        }
        ref other => Err(format!("no Rust twin for {other:?}")),
    }
}

fn scalar(s: naga::Scalar) -> Result<String, String> {
    match (s.kind, s.width) {
        (ScalarKind::Uint, 4) => Ok("u32".into()),
        (ScalarKind::Sint, 4) => Ok("i32".into()),
        (ScalarKind::Float, 4) => Ok("f32".into()),
        _ => Err(format!("no Rust twin for {s:?}")),
    }
}

/// The bytes of the Rust twin (its elements packed, as `#[repr(C)]` arrays are).
fn rust_size(module: &Module, ty: &Type) -> Result<usize, String> {
    match ty.inner {
        TypeInner::Scalar(_) => Ok(4),
        TypeInner::Vector { size, .. } => Ok(4 * size as usize),
        TypeInner::Array { base, size: ArraySize::Constant(n), .. } => {
            Ok(n.get() as usize * rust_size(module, &module.types[base])?)
        }
        ref other => Err(format!("no Rust twin for {other:?}")),
    }
}

/// Every difference between the WGSL struct `ty` and `layout`, each naming the field.
fn differences(module: &Module, ty: &Type, layout: &ParamsLayout) -> Vec<String> {
    let TypeInner::Struct { members, span } = &ty.inner else {
        return vec![format!("the uniform {:?} is not a struct", ty.name)];
    };
    let mut out = Vec::new();
    if *span as usize != layout.size {
        out.push(format!("size: WGSL {span} bytes, Rust {}", layout.size));
    }
    for i in 0..members.len().max(layout.fields.len()) {
        match (members.get(i), layout.fields.get(i)) {
            (Some(m), Some(f)) => {
                let name = m.name.as_deref().unwrap_or("?");
                if name != f.name {
                    out.push(format!("field {i}: WGSL `{name}`, Rust `{}`", f.name));
                    continue;
                }
                match rust_type(module, &module.types[m.ty]) {
                    Ok(t) if t.replace(' ', "") == f.ty.replace(' ', "") => {}
                    Ok(t) => out.push(format!("field `{name}`: WGSL is `{t}`, Rust `{}`", f.ty)),
                    Err(e) => out.push(format!("field `{name}`: {e}")),
                }
                if m.offset as usize != f.offset {
                    out.push(format!("field `{name}`: WGSL offset {}, Rust {}", m.offset, f.offset));
                }
            }
            (Some(m), None) => out.push(format!("field `{}` is missing in Rust", m.name.as_deref().unwrap_or("?"))),
            (None, Some(f)) => out.push(format!("field `{}` is not in the WGSL struct", f.name)),
            (None, None) => unreachable!(),
        }
    }
    out
}

/// The named types of the shader's `var<uniform>` globals.
fn uniforms(module: &Module) -> Vec<&Type> {
    let mut v: Vec<&Type> = module
        .global_variables
        .iter()
        .filter(|(_, g)| g.space == naga::AddressSpace::Uniform)
        .map(|(_, g)| &module.types[g.ty])
        .collect();
    v.dedup_by_key(|t| t.name.clone());
    v
}

#[test]
fn every_uniform_struct_matches_its_rust_struct() {
    let registered = bevdilation::ops::shader_params();
    let mut problems = Vec::new();
    for shader in bevdilation::ops::shaders() {
        let src = shader.source();
        let module = naga::front::wgsl::parse_str(&src).unwrap_or_else(|e| panic!("{}: {e}", shader.name));
        let layouts: &[ParamsLayout] =
            registered.iter().find(|(s, _)| s.name == shader.name).map_or(&[], |(_, l)| l.as_slice());
        let structs = uniforms(&module);
        for ty in &structs {
            let name = ty.name.as_deref().unwrap_or("?");
            match layouts.iter().find(|l| l.name == name) {
                None => problems
                    .push(format!("{}: uniform struct {name} has no Rust struct in ops::shader_params()", shader.name)),
                Some(layout) => problems.extend(
                    differences(&module, ty, layout).into_iter().map(|d| format!("{}: {name}: {d}", shader.name)),
                ),
            }
        }
        for layout in layouts {
            if !structs.iter().any(|t| t.name.as_deref() == Some(layout.name)) {
                problems.push(format!(
                    "{}: the Rust struct {} has no uniform struct of that name",
                    shader.name, layout.name
                ));
            }
        }
    }
    for (shader, _) in &registered {
        if !bevdilation::ops::shaders().iter().any(|s| s.name == shader.name) {
            problems.push(format!("{}: in ops::shader_params() but not in ops::shaders()", shader.name));
        }
    }
    assert!(problems.is_empty(), "{} mismatches:\n{}", problems.len(), problems.join("\n"));
}

#[test]
fn a_changed_field_is_reported_by_name() {
    // The comparison itself: a WGSL struct with a field renamed, one retyped and one missing.
    let layout = bevdilation::ops::shader_params()
        .into_iter()
        .find(|(s, _)| s.name == "hilbert")
        .map(|(_, l)| l[0])
        .expect("hilbert is registered");
    let module = naga::front::wgsl::parse_str(
        "struct Params { n: u32, coords: u32, keys_off: f32 }
         @group(0) @binding(0) var<uniform> p: Params;
         @compute @workgroup_size(1) fn main() { _ = p.n; }",
    )
    .unwrap();
    let found = differences(&module, uniforms(&module)[0], &layout);
    assert_eq!(
        found,
        [
            "size: WGSL 12 bytes, Rust 16",
            "field 1: WGSL `coords`, Rust `coords_off`",
            "field `keys_off`: WGSL is `f32`, Rust `u32`",
            "field `rank` is not in the WGSL struct",
        ]
    );
}
