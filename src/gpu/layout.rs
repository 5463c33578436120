//! The Rust twins of WGSL structs (uniform blocks, storage records), registered so that one test
//! (tests/it/wgsl_layout.rs) can hold each against naga's layout of its shader: size, then every field's name and
//! byte offset in order. A layout written twice by hand, once in Rust and once in WGSL, drifts apart silently
//! otherwise; the kernel then reads the wrong words and nothing fails.

/// One `#[repr(C)]` Rust struct that mirrors a WGSL struct byte for byte.
#[doc(hidden)]
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TwinLayout {
    /// The shader as named in [`crate::gpu::shaders::ALL`] (e.g. "nets/conv.wgsl"); the struct is looked up in
    /// its resolved source, so one that the shader pulls in through `// requires:` is found too.
    pub wgsl: &'static str,
    /// The struct's name in the shader.
    pub wgsl_struct: &'static str,
    /// The Rust type, with its module path.
    pub rust: &'static str,
    /// `size_of` the Rust type in bytes.
    pub size: usize,
    /// Every field's (name, byte offset), in declaration order; the names are the WGSL member names.
    pub fields: Vec<(&'static str, usize)>,
}

/// `gpu_twin!(Type, "shader/file.wgsl", "WgslStruct", [field_a, field_b, ..])`: the [`TwinLayout`] of `Type`.
/// Every field of `Type` must be listed, in declaration order (a missing or unknown field is a compile error),
/// and carry the WGSL member's name.
macro_rules! gpu_twin {
    ($ty:ident, $wgsl:expr, $wgsl_struct:expr, [$($field:ident),+ $(,)?]) => {{
        // Exhaustive destructuring: leaving a field out of the list fails to compile.
        #[allow(dead_code)]
        fn every_field_listed(v: &$ty) {
            let $ty { $($field: _),+ } = v;
        }
        $crate::gpu::layout::TwinLayout {
            wgsl: $wgsl,
            wgsl_struct: $wgsl_struct,
            rust: concat!(module_path!(), "::", stringify!($ty)),
            size: ::std::mem::size_of::<$ty>(),
            fields: vec![$((stringify!($field), ::std::mem::offset_of!($ty, $field))),+],
        }
    }};
}
pub(crate) use gpu_twin;
