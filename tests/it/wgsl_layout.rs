//! Every registered Rust twin of a WGSL struct (`posemble::twins::all_twins`) has the size, the field names
//! and the field offsets that naga computes for that struct in its shader; and every struct a host binds (a
//! `var<uniform>` block, or the record of a `var<storage>` array) in any shader has a twin.

use naga::{AddressSpace, Module, TypeInner};
use posemble::gpu::layout::TwinLayout;
use posemble::gpu::shaders::{resolve, ALL};
use posemble::twins::all_twins;
use std::collections::BTreeMap;

/// Bound structs that have no registered twin, with the reason: (shader, struct, reason). Each entry must still
/// lack a twin (a stale entry fails the test), so this list only shrinks.
const NO_TWIN: &[(&str, &str, &str)] = &[];

/// A struct as naga lays it out: size and (member name, byte offset) in order.
#[derive(Debug)]
struct Layout {
    span: u32,
    members: Vec<(String, u32)>,
}

fn parse(path: &str, src: &str) -> Module {
    let src = resolve(src);
    match naga::front::wgsl::parse_str(&src) {
        Ok(m) => m,
        Err(e) => panic!("{}", e.emit_to_string_with_path(&src, path)),
    }
}

/// Every named struct of the module.
fn structs(module: &Module) -> BTreeMap<String, Layout> {
    module
        .types
        .iter()
        .filter_map(|(_, ty)| match (&ty.name, &ty.inner) {
            (Some(name), TypeInner::Struct { members, span }) => {
                let members =
                    members.iter().map(|m| (m.name.clone().unwrap_or_else(|| "?".into()), m.offset)).collect();
                Some((name.clone(), Layout { span: *span, members }))
            }
            _ => None,
        })
        .collect()
}

/// The structs the host binds: uniform blocks, and the records of storage arrays (or a storage struct itself).
fn bound_structs(module: &Module) -> Vec<String> {
    let mut out = Vec::new();
    for (_, var) in module.global_variables.iter() {
        if !matches!(var.space, AddressSpace::Uniform | AddressSpace::Storage { .. }) {
            continue;
        }
        let mut ty = &module.types[var.ty];
        if let TypeInner::Array { base, .. } = ty.inner {
            ty = &module.types[base];
        }
        if let (Some(name), TypeInner::Struct { .. }) = (&ty.name, &ty.inner) {
            out.push(name.clone());
        }
    }
    out.sort();
    out.dedup();
    out
}

/// The files `src` names on its `// requires:` line (as `gpu::shaders::resolve` reads it).
fn requires(src: &str) -> Vec<&str> {
    src.lines()
        .find(|l| l.starts_with("// requires:"))
        .map(|l| l.trim_start_matches("// requires:").split(',').map(str::trim).filter(|d| !d.is_empty()).collect())
        .unwrap_or_default()
}

/// The mismatches between `twin` and naga's `wgsl` layout of it, one line each.
fn compare(twin: &TwinLayout, wgsl: &Layout) -> Vec<String> {
    let at = format!("{}: struct {} vs {}", twin.wgsl, twin.wgsl_struct, twin.rust);
    let mut errs = Vec::new();
    if wgsl.span as usize != twin.size {
        errs.push(format!("{at}: size {} bytes in WGSL, {} in Rust", wgsl.span, twin.size));
    }
    for i in 0..wgsl.members.len().max(twin.fields.len()) {
        match (wgsl.members.get(i), twin.fields.get(i)) {
            (Some((wn, wo)), Some((rn, ro))) if wn != rn || *wo as usize != *ro => {
                errs.push(format!("{at}: field {i} is `{wn}` at offset {wo} in WGSL, `{rn}` at offset {ro} in Rust"))
            }
            (Some((wn, wo)), None) => errs.push(format!("{at}: WGSL field {i} `{wn}` (offset {wo}) has no Rust field")),
            (None, Some((rn, ro))) => errs.push(format!("{at}: Rust field {i} `{rn}` (offset {ro}) has no WGSL field")),
            _ => {}
        }
    }
    errs
}

#[test]
fn every_rust_twin_matches_its_wgsl_layout() {
    let shaders: BTreeMap<&str, BTreeMap<String, Layout>> =
        ALL.iter().map(|(path, src)| (*path, structs(&parse(path, src)))).collect();
    let twins = all_twins();
    assert!(twins.len() >= 4, "the registry lost its twins: {} left", twins.len());
    let mut errs = Vec::new();
    for (i, t) in twins.iter().enumerate() {
        if twins[..i].iter().any(|u| (u.wgsl, u.wgsl_struct) == (t.wgsl, t.wgsl_struct)) {
            errs.push(format!("{}: struct {} has two twins (the second is {})", t.wgsl, t.wgsl_struct, t.rust));
        }
        let Some(structs) = shaders.get(t.wgsl) else {
            errs.push(format!("{}: twin {} names a shader that gpu::shaders::ALL lacks", t.wgsl, t.rust));
            continue;
        };
        match structs.get(t.wgsl_struct) {
            Some(layout) => errs.extend(compare(t, layout)),
            None => errs.push(format!("{}: no struct {} (the twin of {})", t.wgsl, t.wgsl_struct, t.rust)),
        }
    }
    assert!(errs.is_empty(), "Rust twins disagree with WGSL:\n{}", errs.join("\n"));
}

#[test]
fn every_bound_struct_has_a_twin() {
    let twins = all_twins();
    // A struct a shader binds is covered by a twin registered for that shader or for a file it requires.
    let covered = |path: &str, src: &str, name: &str| {
        let homes: Vec<&str> = std::iter::once(path).chain(requires(src)).collect();
        twins.iter().any(|t| t.wgsl_struct == name && homes.contains(&t.wgsl))
    };
    let mut errs = Vec::new();
    let mut bound = Vec::new();
    for (path, src) in ALL {
        for name in bound_structs(&parse(path, src)) {
            let home = NO_TWIN.iter().find(|(p, s, _)| *s == name && (*p == *path || requires(src).contains(p)));
            match (covered(path, src, &name), home) {
                (false, None) => {
                    errs.push(format!("{path}: struct {name} is bound but has no Rust twin in twins::all_twins"))
                }
                (true, Some((p, _, why))) => errs.push(format!(
                    "{p}: struct {name} has a twin now; remove its NO_TWIN entry (\"{why}\") from this test"
                )),
                _ => {}
            }
            if let Some((p, s, _)) = home {
                bound.push((*p, *s));
            }
        }
    }
    for (p, s, _) in NO_TWIN {
        if !bound.contains(&(*p, *s)) {
            errs.push(format!("{p}: NO_TWIN lists struct {s}, which no shader binds"));
        }
    }
    assert!(errs.is_empty(), "bound WGSL structs without twins:\n{}", errs.join("\n"));
}

/// The comparison itself catches a reordered field: the fill kernel's twin with its first two fields swapped
/// (what reordering them in the Rust struct does to the registered offsets) must be reported, naming both.
#[test]
fn a_reordered_field_is_reported() {
    let mut twin = all_twins().into_iter().find(|t| t.wgsl == "gpu/fill.wgsl").expect("the fill kernel's twin");
    let (path, src) = ALL.iter().find(|(p, _)| *p == twin.wgsl).expect("fill shader");
    let layout = structs(&parse(path, src)).remove(twin.wgsl_struct).expect("fill's Params");
    assert_eq!(compare(&twin, &layout), Vec::<String>::new(), "the real twin must match");
    let (a, b) = (twin.fields[0].1, twin.fields[1].1);
    twin.fields[0].1 = b;
    twin.fields[1].1 = a;
    let errs = compare(&twin, &layout);
    assert_eq!(errs.len(), 2, "{errs:?}");
    assert!(errs[0].contains("`len` at offset 0 in WGSL, `len` at offset 4 in Rust"), "{}", errs[0]);
}
