#![no_main]
//! Default detections: JSON, or the same gzipped (first byte odd), with COCO RLE masks decoded.
use libfuzzer_sys::fuzz_target;
use std::io::Write;
#[path = "common.rs"]
mod common;

fuzz_target!(|data: &[u8]| {
    let Some((&which, body)) = data.split_first() else { return };
    let bytes = if which & 1 == 1 {
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        gz.write_all(body).expect("gzip in memory");
        gz.finish().expect("gzip in memory")
    } else {
        body.to_vec()
    };
    let path = common::scratch("json.gz", &bytes);
    if let Ok(dets) = posemble::io::detections::read_detections(&path) {
        for d in dets.iter().take(8) {
            if let Some(rle) = &d.segmentation {
                let _ = rle.to_mask();
            }
        }
    }
});
