//! Issue 12's hostile checkpoints and safetensors (items 1, 4, 6, 7, 10, 21): each gives an error naming the file
//! and the field, never a panic, a stack overflow or an allocation abort. The files are built here, from a tiny
//! pickle writer and the `zip` crate; `POSEMBLE_WRITE_CORPUS=1 cargo test --test it ckpt_hardening` (re)writes
//! them into tests/data/malformed/{ckpt,safetensors}/, where the malformed-corpus test feeds them to the readers.

use crate::common;
use posemble::nets::weights::{self, StateDict, Tensor};
use posemble::nets::{init, torch_ckpt};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;

// ---- a tiny pickle writer (protocol 2, the opcodes torch.save emits) -----------------------------------------

#[derive(Default)]
struct Pkl(Vec<u8>);

impl Pkl {
    fn new() -> Self {
        Pkl(vec![0x80, 0x02])
    }
    fn op(mut self, b: &[u8]) -> Self {
        self.0.extend_from_slice(b);
        self
    }
    fn str(self, s: &str) -> Self {
        let mut b = vec![b'X'];
        b.extend((s.len() as u32).to_le_bytes());
        b.extend(s.as_bytes());
        self.op(&b)
    }
    /// LONG1 with 8 bytes: any i64.
    fn int(self, v: i64) -> Self {
        let mut b = vec![0x8a, 8];
        b.extend(v.to_le_bytes());
        self.op(&b)
    }
    fn global(self, module: &str, name: &str) -> Self {
        self.op(format!("c{module}\n{name}\n").as_bytes())
    }
    fn tuple(mut self, items: &[i64]) -> Self {
        self = self.op(b"(");
        for &i in items {
            self = self.int(i);
        }
        self.op(b"t")
    }
    /// `_rebuild_tensor_v2(storage('0', FloatStorage, numel), offset, size, stride, False, OrderedDict())`.
    fn tensor(self, storage: &str, numel: i64, offset: i64, size: &[i64], stride: &[i64]) -> Self {
        self.global("torch._utils", "_rebuild_tensor_v2")
            .op(b"(")
            .op(b"(")
            .str("storage")
            .global("torch", "FloatStorage")
            .str(storage)
            .str("cpu")
            .int(numel)
            .op(b"tQ")
            .int(offset)
            .tuple(size)
            .tuple(stride)
            .op(&[0x89])
            .global("collections", "OrderedDict")
            .op(b")R")
            .op(b"tR")
    }
    fn end(self) -> Vec<u8> {
        self.op(b".").0
    }
}

/// A state dict `{key: tensor}` pickle.
fn one_tensor(key: &str, numel: i64, offset: i64, size: &[i64], stride: &[i64]) -> Vec<u8> {
    Pkl::new().op(b"}").str(key).tensor("0", numel, offset, size, stride).op(b"s").end()
}

fn floats(n: usize) -> Vec<u8> {
    (0..n).flat_map(|i| (i as f32).to_le_bytes()).collect()
}

/// A torch.save-shaped zip: `archive/data.pkl`, `archive/byteorder`, `archive/data/<key>` (stored unless
/// `deflate`), with fixed timestamps so that the bytes are the same on every run.
fn ckpt(pkl: &[u8], storages: &[(&str, Vec<u8>)], deflate: bool) -> Vec<u8> {
    use zip::write::SimpleFileOptions;
    let method = if deflate { zip::CompressionMethod::Deflated } else { zip::CompressionMethod::Stored };
    let opt = SimpleFileOptions::default().compression_method(method).last_modified_time(zip::DateTime::default());
    let mut z = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let mut put = |name: &str, data: &[u8]| {
        z.start_file(name, opt).expect("zip entry");
        z.write_all(data).expect("zip write");
    };
    put("archive/data.pkl", pkl);
    put("archive/byteorder", b"little");
    for (k, d) in storages {
        put(&format!("archive/data/{k}"), d);
    }
    z.finish().expect("zip finish").into_inner()
}

// ---- the hostile files, by corpus name ------------------------------------------------------------------------

fn binunicode8_huge() -> Vec<u8> {
    ckpt(&Pkl::new().op(b"}").op(&[0x8d]).op(&[0xff; 8]).op(b"x").end(), &[], false)
}

fn binbytes8_huge() -> Vec<u8> {
    ckpt(&Pkl::new().op(b"}").op(&[0x8e]).op(&[0xff; 8]).op(b"x").end(), &[], false)
}

/// 63 · 292805461487453201 = 2⁶⁴ + 47: the bound check wrapped to element 47 of a 64-float storage.
fn stride_wraps() -> Vec<u8> {
    ckpt(&one_tensor("w", 64, 0, &[64], &[292805461487453201]), &[("0", floats(64))], false)
}

/// An OrderedDict whose BUILD state is itself (memo get).
fn ordereddict_state_is_itself() -> Vec<u8> {
    let p = Pkl::new().global("collections", "OrderedDict").op(b")R").op(b"q\x00").op(b"h\x00").op(b"b").end();
    ckpt(&p, &[], false)
}

/// An OrderedDict holding itself under `state_dict`.
fn ordereddict_items_hold_itself() -> Vec<u8> {
    let p = Pkl::new()
        .global("collections", "OrderedDict")
        .op(b")R")
        .op(b"q\x00")
        .str("state_dict")
        .op(b"h\x00")
        .op(b"s")
        .end();
    ckpt(&p, &[], false)
}

const DEEP: usize = 1_000_000;

/// `{"hyper_parameters": [[[…]]]}` nested 10⁶ deep (data.pkl deflated: 2 MB of pickle, a few KB on disk).
fn list_nested_1e6() -> Vec<u8> {
    let mut p = Pkl::new().op(b"}").str("hyper_parameters");
    p.0.extend(std::iter::repeat_n(b']', DEEP));
    p.0.extend(std::iter::repeat_n(b'a', DEEP - 1));
    ckpt(&p.op(b"s").end(), &[], true)
}

/// Size 2⁴⁰, stride 0 on a 1-float storage: 4 TiB asked for.
fn broadcast_2p40() -> Vec<u8> {
    ckpt(&one_tensor("w", 1, 0, &[1 << 40], &[0]), &[("0", floats(1))], false)
}

/// A bias of 5 with stride 2⁶²: (5−1)·2⁶² wraps to 0, and each element's byte offset 4·i·2⁶² wraps to 0.
fn bias_stride_2p62() -> Vec<u8> {
    ckpt(&one_tensor("cnn.decoder0_conv_last.bias", 64, 0, &[5], &[1 << 62]), &[("0", floats(64))], false)
}

/// data.pkl deflated from 17 MiB (beyond MAX_PICKLE_BYTES) to a few KB.
fn pickle_bomb() -> Vec<u8> {
    let mut p = Pkl::new().op(b"}").str("x");
    p.0.extend(std::iter::repeat_n(b'N', (17 << 20) - 40));
    p.0.extend(b"0");
    ckpt(&p.op(b"s").end(), &[], true)
}

/// A 4 MiB all-zero storage deflated ~1000× (MAX_INFLATE_RATIO is 64).
fn storage_bomb() -> Vec<u8> {
    let n = 1 << 20;
    ckpt(&one_tensor("w", n, 0, &[n], &[1]), &[("0", vec![0u8; 4 << 20])], true)
}

/// safetensors headers whose shape product overflows usize, and whose length field is 2⁶⁴ − 1.
fn st_shape_overflow() -> Vec<u8> {
    let h = br#"{"w":{"dtype":"F32","shape":[4294967296,4294967296,4294967296],"data_offsets":[0,4]}}"#;
    let mut b = (h.len() as u64).to_le_bytes().to_vec();
    b.extend(h);
    b.extend([0; 4]);
    b
}

fn st_header_len_huge() -> Vec<u8> {
    let mut b = u64::MAX.to_le_bytes().to_vec();
    b.extend(b"{}");
    b
}

/// Every hostile file with its corpus path (relative to tests/data/malformed) and what its error must say.
type Case = (&'static str, fn() -> Vec<u8>, &'static [&'static str]);

fn cases() -> Vec<Case> {
    vec![
        ("ckpt/pickle_binunicode8_len_2p64.ckpt", binunicode8_huge, &["data.pkl", "truncated"]),
        ("ckpt/pickle_binbytes8_len_2p64.ckpt", binbytes8_huge, &["data.pkl", "truncated"]),
        ("ckpt/stride_wraps_bound_check.ckpt", stride_wraps, &["w:", "292805461487453201", "overflow"]),
        ("ckpt/ordereddict_state_is_itself.ckpt", ordereddict_state_is_itself, &["data.pkl", "cyclic"]),
        ("ckpt/ordereddict_items_hold_itself.ckpt", ordereddict_items_hold_itself, &["data.pkl", "cyclic"]),
        ("ckpt/list_nested_1e6_deep.ckpt", list_nested_1e6, &["data.pkl", "deeper than 1000"]),
        ("ckpt/size_2p40_stride_0.ckpt", broadcast_2p40, &["w:", "1099511627776", "MAX_BROADCAST_ELEMS"]),
        ("ckpt/bias_stride_2p62.ckpt", bias_stride_2p62, &["cnn.decoder0_conv_last.bias:", "overflow"]),
        ("ckpt/pickle_deflate_bomb.ckpt", pickle_bomb, &["archive/data.pkl:", "exceeds the limit"]),
        ("ckpt/storage_deflate_bomb.ckpt", storage_bomb, &["archive/data/0:", "exceeds the limit", "tensor w"]),
        ("safetensors/shape_product_overflow.safetensors", st_shape_overflow, &["header"]),
        ("safetensors/header_len_2p64.safetensors", st_header_len_huge, &["header"]),
    ]
}

fn case(name: &str) -> (PathBuf, &'static [&'static str]) {
    let (rel, make, want) = cases().into_iter().find(|c| c.0 == name).expect("case");
    let flat = rel.replace('/', "_");
    let p = common::tmp_dir(&format!("ckpt_hardening_{flat}")).join(flat);
    std::fs::write(&p, make()).expect("write");
    (p, want)
}

/// The error of reading `name` through both entry points; it names the file and each of `want`.
fn refused(name: &str) -> String {
    let (p, want) = case(name);
    let e = weights::read_state_dict(&p).expect_err("hostile file accepted").to_string();
    let file = p.file_name().and_then(|f| f.to_str()).expect("name");
    assert!(e.contains(file), "{e}");
    for w in want {
        assert!(e.contains(w), "{w:?} missing in: {e}");
    }
    if name.ends_with(".ckpt") {
        assert_eq!(torch_ckpt::read_checkpoint(&p).expect_err("accepted").to_string(), e);
    }
    e
}

#[test]
fn item1_pickle_length_of_2p64_is_truncation_not_a_panic() {
    refused("ckpt/pickle_binunicode8_len_2p64.ckpt");
    refused("ckpt/pickle_binbytes8_len_2p64.ckpt");
}

#[test]
fn item1_stride_that_wraps_the_bound_check_is_refused() {
    refused("ckpt/stride_wraps_bound_check.ckpt");
}

#[test]
fn item4_self_referencing_ordereddict_is_a_cycle_error() {
    refused("ckpt/ordereddict_state_is_itself.ckpt");
    refused("ckpt/ordereddict_items_hold_itself.ckpt");
}

#[test]
fn item4_list_nested_a_million_deep_is_a_depth_error() {
    refused("ckpt/list_nested_1e6_deep.ckpt");
}

#[test]
fn item6_broadcast_of_2p40_elements_is_refused_before_allocating() {
    refused("ckpt/size_2p40_stride_0.ckpt");
}

#[test]
fn item10_bias_with_stride_2p62_is_refused() {
    refused("ckpt/bias_stride_2p62.ckpt");
}

#[test]
fn zip_entries_are_bounded_before_inflating() {
    refused("ckpt/pickle_deflate_bomb.ckpt");
    refused("ckpt/storage_deflate_bomb.ckpt");
}

#[test]
fn safetensors_header_overflows_are_errors() {
    refused("safetensors/shape_product_overflow.safetensors");
    refused("safetensors/header_len_2p64.safetensors");
    let e = weights::read_state_dict("/dev/zero").expect_err("a device").to_string();
    assert!(e.contains("/dev/zero") && e.contains("regular file"), "{e}");
}

/// The builder makes files the reader accepts: views, offsets, legal small broadcasts and deflated storages.
#[test]
fn valid_views_and_small_broadcasts_still_load() {
    let dir = common::tmp_dir("ckpt_hardening_ok");
    let p = dir.join("ok.ckpt");
    let pkl = Pkl::new()
        .op(b"}")
        .str("t")
        .tensor("0", 8, 1, &[2, 3], &[1, 2]) // transposed view at offset 1: elements 1 3 5 / 2 4 6
        .op(b"s")
        .str("b")
        .tensor("1", 1, 0, &[4], &[0])
        .op(b"s")
        .end();
    std::fs::write(&p, ckpt(&pkl, &[("0", floats(8)), ("1", floats(1))], true)).expect("write");
    let sd = weights::read_state_dict(&p).expect("valid checkpoint");
    assert_eq!(sd["t"], Tensor { shape: vec![2, 3], data: vec![1.0, 3.0, 5.0, 2.0, 4.0, 6.0] });
    assert_eq!(sd["b"], Tensor { shape: vec![4], data: vec![0.0; 4] });
    // One past the storage is refused, the last element is not.
    let p = dir.join("edge.ckpt");
    std::fs::write(&p, ckpt(&one_tensor("w", 8, 7, &[1], &[1]), &[("0", floats(8))], false)).expect("write");
    assert_eq!(weights::read_state_dict(&p).expect("last element")["w"].data, vec![7.0]);
    std::fs::write(&p, ckpt(&one_tensor("w", 8, 8, &[1], &[1]), &[("0", floats(8))], false)).expect("write");
    let e = weights::read_state_dict(&p).expect_err("one past").to_string();
    assert!(e.contains("edge.ckpt") && e.contains("w:") && e.contains("element 8"), "{e}");
}

// ---- item 7 and 21: init-ensemble ------------------------------------------------------------------------------

fn posemble(args: &[&str]) -> (i32, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_posemble")).args(args).output().expect("run posemble");
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn item7_init_ensemble_refuses_a_million_members_or_objects() {
    let dir = common::tmp_dir("ckpt_hardening_init_big");
    let out = dir.join("ens");
    let out = out.to_str().expect("path");
    let (code, err) = posemble(&["init-ensemble", "--members", "1000000", "--objects", "1", "--out", out]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("--members 1000000") && err.contains(&init::MAX_MEMBERS.to_string()), "{err}");
    let (code, err) = posemble(&["init-ensemble", "--members", "1", "--objects", "1000000", "--out", out]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("--objects 1000000") && err.contains(&init::MAX_OBJECTS.to_string()), "{err}");
    assert!(!std::path::Path::new(out).exists(), "nothing is written");
    let e = init::init_ensemble(&dir, init::MAX_MEMBERS + 1, 1, 0).expect_err("library bound").to_string();
    assert!(e.contains("members") && e.contains("64"), "{e}");
}

/// The metadata keys of a safetensors header in file order (the string tokens of `__metadata__`, every other one).
fn metadata_keys(bytes: &[u8]) -> Vec<String> {
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("len")) as usize;
    let text = std::str::from_utf8(&bytes[8..8 + n]).expect("utf8");
    let start = text.find("\"__metadata__\":{").expect("metadata") + "\"__metadata__\":{".len();
    let mut tokens = Vec::new();
    let mut chars = text[start..].chars();
    while let Some(c) = chars.next() {
        match c {
            '}' => break,
            '"' => {
                let mut tok = String::new();
                while let Some(c) = chars.next() {
                    match c {
                        '\\' => tok.extend(chars.next()),
                        '"' => break,
                        c => tok.push(c),
                    }
                }
                tokens.push(tok);
            }
            _ => {}
        }
    }
    tokens.into_iter().step_by(2).collect()
}

#[test]
fn item21_safetensors_are_byte_identical_with_sorted_metadata() {
    let dir = common::tmp_dir("ckpt_hardening_st");
    let sd: StateDict = [
        ("b".to_string(), Tensor { shape: vec![2], data: vec![1.0, -2.0] }),
        ("a.weight".to_string(), Tensor { shape: vec![2, 1], data: vec![0.5, 4.0] }),
    ]
    .into();
    let meta: BTreeMap<String, String> = ["format", "seed", "member", "n_objs", "init", "zeta", "alpha"]
        .map(|k| (k.to_string(), format!("v{k}")))
        .into();
    let (p1, p2) = (dir.join("1.safetensors"), dir.join("2.safetensors"));
    weights::write_safetensors(&p1, &sd, meta.clone()).expect("write");
    weights::write_safetensors(&p2, &sd, meta.clone()).expect("write");
    let (b1, b2) = (std::fs::read(&p1).expect("read"), std::fs::read(&p2).expect("read"));
    assert_eq!(b1, b2);
    assert_eq!(metadata_keys(&b1), meta.keys().cloned().collect::<Vec<_>>());
    assert_eq!(weights::read_safetensors(&p1).expect("readable"), sd);
    let st = safetensors::SafeTensors::deserialize(&b1).expect("the safetensors crate reads it");
    assert_eq!(st.names().len(), 2);
    // The layout, by hand: metadata first, tensors by key with contiguous offsets, padded with spaces to 8 bytes.
    weights::write_safetensors(&p1, &sd, [("k".to_string(), "v".to_string())].into()).expect("write");
    let h = concat!(
        r#"{"__metadata__":{"k":"v"},"a.weight":{"dtype":"F32","shape":[2,1],"data_offsets":[0,8]},"#,
        r#""b":{"dtype":"F32","shape":[2],"data_offsets":[8,16]}}"#
    );
    let mut want = 144u64.to_le_bytes().to_vec();
    want.extend(format!("{h:<144}").as_bytes());
    want.extend([0.5f32, 4.0, 1.0, -2.0].iter().flat_map(|v| v.to_le_bytes()));
    assert_eq!(std::fs::read(&p1).expect("read"), want);
    // The CLI's member files carry their metadata in sorted order too (was a HashMap's order, new on each run).
    let out = dir.join("ens").to_string_lossy().into_owned();
    let (code, err) = posemble(&["init-ensemble", "--members", "1", "--objects", "1", "--seed", "7", "--out", &out]);
    assert_eq!(code, 0, "{err}");
    let f = std::fs::read(dir.join("ens/member_00.safetensors")).expect("member");
    assert_eq!(metadata_keys(&f), ["format", "init", "member", "n_objs", "seed"]);
}

/// Writes the hostile files into the corpus with POSEMBLE_WRITE_CORPUS=1; otherwise checks that each is there.
#[test]
fn corpus_holds_every_hostile_file() {
    let root = common::data("malformed");
    for (rel, make, _) in cases() {
        let p = root.join(rel);
        let bytes = make();
        if std::env::var_os("POSEMBLE_WRITE_CORPUS").is_some() {
            std::fs::create_dir_all(p.parent().expect("dir")).expect("mkdir");
            std::fs::write(&p, &bytes).expect("write corpus");
        }
        assert!(p.is_file(), "{} missing: rerun with POSEMBLE_WRITE_CORPUS=1", p.display());
        assert!(bytes.len() < 64 << 10, "{rel}: {} bytes", bytes.len());
        assert!(weights::read_state_dict(&p).is_err(), "{rel} accepted");
    }
}
