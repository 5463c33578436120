//! Every .wgsl under src/ is listed in `posemble::gpu::shaders::ALL` and passes naga's validator.

use std::path::Path;

fn wgsl_files(dir: &Path, out: &mut Vec<String>, root: &Path) {
    for e in std::fs::read_dir(dir).expect("read shaders dir") {
        let p = e.expect("dir entry").path();
        if p.is_dir() {
            wgsl_files(&p, out, root);
        } else if p.extension().is_some_and(|x| x == "wgsl") {
            out.push(p.strip_prefix(root).expect("prefix").to_string_lossy().replace('\\', "/"));
        }
    }
}

#[test]
fn every_shader_file_is_embedded() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    wgsl_files(&root, &mut files, &root);
    files.sort();
    let mut listed: Vec<String> = posemble::gpu::shaders::ALL.iter().map(|(p, _)| p.to_string()).collect();
    listed.sort();
    assert_eq!(files, listed, "src/ and gpu::shaders::ALL disagree");
    for (p, src) in posemble::gpu::shaders::ALL {
        let on_disk = std::fs::read_to_string(root.join(p)).expect("read shader");
        assert_eq!(&on_disk, src, "{p}: embedded source differs from the file");
    }
}

#[test]
fn every_shader_validates_with_naga() {
    use naga::valid::{Capabilities, ValidationFlags, Validator};
    for (path, src) in posemble::gpu::shaders::ALL {
        let src = &posemble::gpu::shaders::resolve(src);
        let module = match naga::front::wgsl::parse_str(src) {
            Ok(m) => m,
            Err(e) => panic!("{}", e.emit_to_string_with_path(src, path)),
        };
        let mut v = Validator::new(ValidationFlags::all(), Capabilities::empty());
        if let Err(e) = v.validate(&module) {
            panic!("{}", e.emit_to_string_with_path(src, path));
        }
    }
}
