#![no_main]
//! PyTorch zip checkpoints. First byte even: the bytes are the whole file (zip layer). Odd: the bytes are the
//! pickle `archive/data.pkl` of a well-formed zip that also holds a 64-float storage `archive/data/0`, so the
//! fuzzer works on the unpickler and the tensor views rather than on zip headers.
use libfuzzer_sys::fuzz_target;
use std::io::Write;
#[path = "common.rs"]
mod common;

fn zip_with_pickle(pickle: &[u8]) -> Vec<u8> {
    let mut zw = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    zw.start_file("archive/data.pkl", opts).expect("zip in memory");
    zw.write_all(pickle).expect("zip in memory");
    zw.start_file("archive/byteorder", opts).expect("zip in memory");
    zw.write_all(b"little").expect("zip in memory");
    zw.start_file("archive/data/0", opts).expect("zip in memory");
    let storage: Vec<u8> = (0..64).flat_map(|i| (i as f32).to_le_bytes()).collect();
    zw.write_all(&storage).expect("zip in memory");
    zw.finish().expect("zip in memory").into_inner()
}

fuzz_target!(|data: &[u8]| {
    let Some((&which, body)) = data.split_first() else { return };
    let bytes = if which & 1 == 1 { zip_with_pickle(body) } else { body.to_vec() };
    let path = common::scratch("ckpt", &bytes);
    if posemble::nets::torch_ckpt::read_checkpoint(&path).is_ok() {
        let _ = posemble::nets::weights::load_member(&path);
    }
});
