//! Writes SurfEmb-compatible PyTorch Lightning `.ckpt` files without Python: the zip archive torch 2.x's
//! `torch.save` writes (`archive/data.pkl`, `.format_version`, `.storage_alignment`, `byteorder`, `data/<key>`,
//! `version`, `.data/serialization_id`; entries stored uncompressed with their data aligned to 64 bytes) holding a
//! protocol-2 pickle of the dict Lightning saves: `epoch`, `global_step`, `pytorch-lightning_version`, `state_dict`
//! and `hyper_parameters`. The state dict is a `collections.OrderedDict` in the order `SurfaceEmbeddingModel`'s
//! `state_dict()` gives: both encoder name sets (`cnn.base_model.*` and `cnn.layer*`, one storage each, as
//! torch.save stores a shared tensor), the unused `cnn.base_model.fc` (zeros), int64 0-d `num_batches_tracked`
//! buffers (0: posemble does not track them), then decoders and SIRENs. That is what SurfEmb's strict
//! `load_from_checkpoint` needs (surfemb-training.md §3). No optimizer state: the file loads, it does not resume
//! a Lightning run. The same input gives the same bytes.

use super::{MAX_PICKLE_BYTES, MAX_STORAGE_BYTES};
use crate::nets::state_dict::StateDict;
use crate::nets::weights::{MemberWeights, EMB_DIM};
use crate::{Error, Result};
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::Path;

mod pickler;
use pickler::Pickle;

/// The Lightning version recorded. SurfEmb trained with Lightning 1.5/1.6. A 1.5 version also loads in Lightning
/// ≥ 1.8, whose 1.6.0 migration builds the `loops` state from `epoch` and `global_step`; a "1.6.x" file without
/// `loops` would fail its 1.6.5 migration.
pub const LIGHTNING_VERSION: &str = "1.5.10";
/// Classes of torchvision resnet18's `fc`, which SurfEmb keeps (unused) in every checkpoint.
pub const FC_CLASSES: usize = 1000;
/// The archive's root folder (what torch.save names it when writing to a buffer, as Lightning does).
const ROOT: &str = "archive/";
/// torch.save's record alignment (`.storage_alignment`).
const ALIGN: u16 = 64;

/// A `hyper_parameters` value (the types SurfEmb's `__init__` arguments and train.py's options have).
#[derive(Clone, Debug, PartialEq)]
pub enum HyperValue {
    /// A Python int.
    Int(i64),
    /// A Python float (finite).
    Float(f64),
    /// A Python str.
    Str(String),
    /// A Python bool.
    Bool(bool),
}

impl HyperValue {
    /// The value as JSON, as [`super::read_checkpoint`] gives it back.
    pub fn to_json(&self) -> serde_json::Value {
        match self {
            HyperValue::Int(i) => (*i).into(),
            HyperValue::Float(f) => serde_json::Number::from_f64(*f).map_or(serde_json::Value::Null, Into::into),
            HyperValue::Str(s) => s.clone().into(),
            HyperValue::Bool(b) => (*b).into(),
        }
    }

    fn kind(&self) -> &'static str {
        match self {
            HyperValue::Int(_) => "an int",
            HyperValue::Float(_) => "a float",
            HyperValue::Str(_) => "a str",
            HyperValue::Bool(_) => "a bool",
        }
    }
}

impl From<i64> for HyperValue {
    fn from(v: i64) -> Self {
        HyperValue::Int(v)
    }
}
impl From<u32> for HyperValue {
    fn from(v: u32) -> Self {
        HyperValue::Int(v.into())
    }
}
impl From<f64> for HyperValue {
    fn from(v: f64) -> Self {
        HyperValue::Float(v)
    }
}
impl From<bool> for HyperValue {
    fn from(v: bool) -> Self {
        HyperValue::Bool(v)
    }
}
impl From<&str> for HyperValue {
    fn from(v: &str) -> Self {
        HyperValue::Str(v.to_string())
    }
}
impl From<String> for HyperValue {
    fn from(v: String) -> Self {
        HyperValue::Str(v)
    }
}

/// SurfEmb's `__init__` arguments in signature order, with the values this member implies (`fixed`: the caller may
/// not change them) or SurfEmb's defaults, then posemble's `width_multiplier` (SurfEmb ignores unknown keys).
fn merged_hyper_parameters(
    member: &MemberWeights,
    user: &BTreeMap<String, HyperValue>,
) -> Result<Vec<(String, HyperValue)>> {
    use HyperValue::*;
    let shape = member.net_shape();
    let defaults: [(&str, HyperValue, bool); 15] = [
        ("n_objs", Int(member.n_objects() as i64), true),
        ("emb_dim", Int(EMB_DIM as i64), true),
        ("n_pos", Int(1024), false),
        ("n_neg", Int(1024), false),
        ("lr_cnn", Float(3e-4), false),
        ("lr_mlp", Float(3e-5), false),
        ("mlp_name", Str("siren".into()), true),
        ("mlp_hidden_features", Int(shape.siren_hidden as i64), true),
        ("mlp_hidden_layers", Int(2), true),
        ("key_noise", Float(1e-3), false),
        ("warmup_steps", Int(2000), false),
        ("separate_decoders", Bool(true), true),
        ("pa_sigma", Float(0.0), false),
        ("align_corners", Bool(false), true),
        ("width_multiplier", Float(shape.width_multiplier()), true),
    ];
    let bad = |k: &str, msg: String| Error::invalid(format!("hyper_parameters[{k:?}]"), msg);
    for (k, v) in user {
        match v {
            Float(f) if !f.is_finite() => return Err(bad(k, format!("{f}: not finite"))),
            Str(s) if s.len() as u64 > MAX_PICKLE_BYTES => return Err(bad(k, format!("a str of {} bytes", s.len()))),
            _ => {}
        }
    }
    let mut out = Vec::new();
    for (k, default, fixed) in defaults {
        let v = match user.get(k) {
            None => default,
            Some(v) if fixed && *v != default => {
                return Err(bad(k, format!("{v:?}: this member implies {default:?}")));
            }
            Some(Int(i)) if matches!(default, Float(_)) => Float(*i as f64),
            Some(v) if std::mem::discriminant(v) != std::mem::discriminant(&default) => {
                return Err(bad(k, format!("{v:?}: must be {} (SurfEmb's type)", default.kind())));
            }
            Some(v) => v.clone(),
        };
        out.push((k.to_string(), v));
    }
    let known: Vec<String> = out.iter().map(|(k, _)| k.clone()).collect();
    out.extend(user.iter().filter(|(k, _)| !known.contains(k)).map(|(k, v)| (k.clone(), v.clone())));
    Ok(out)
}

/// One storage of the archive (`data/<index>`).
enum Storage<'a> {
    /// float32 values of a state-dict tensor.
    F32(&'a [f32]),
    /// `n` float32 zeros (the unused fc).
    Zeros(usize),
    /// One int64 (a BatchNorm's `num_batches_tracked`).
    I64(i64),
}

impl Storage<'_> {
    fn class(&self) -> &'static str {
        match self {
            Storage::I64(_) => "LongStorage",
            _ => "FloatStorage",
        }
    }

    fn numel(&self) -> usize {
        match self {
            Storage::F32(d) => d.len(),
            Storage::Zeros(n) => *n,
            Storage::I64(_) => 1,
        }
    }

    fn bytes(&self) -> u64 {
        self.numel() as u64 * if matches!(self, Storage::I64(_)) { 8 } else { 4 }
    }

    /// Streams the little-endian bytes to `w` in chunks, updating `crc`.
    fn write(&self, w: &mut (impl Write + ?Sized), crc: &mut flate2::Crc) -> std::io::Result<()> {
        let mut put = |b: &[u8]| {
            crc.update(b);
            w.write_all(b)
        };
        match self {
            Storage::F32(d) => {
                let mut buf = Vec::with_capacity(1 << 16);
                for chunk in d.chunks(1 << 14) {
                    buf.clear();
                    buf.extend(chunk.iter().flat_map(|v| v.to_le_bytes()));
                    put(&buf)?;
                }
                Ok(())
            }
            Storage::Zeros(n) => {
                let zeros = [0u8; 1 << 16];
                let mut left = *n as u64 * 4;
                while left > 0 {
                    let k = left.min(zeros.len() as u64) as usize;
                    put(&zeros[..k])?;
                    left -= k as u64;
                }
                Ok(())
            }
            Storage::I64(v) => put(&v.to_le_bytes()),
        }
    }
}

/// The state dict in torch's order: names, each a view of a storage that several names may share.
struct Layout<'a> {
    sd: &'a StateDict,
    storages: Vec<Storage<'a>>,
    /// (name, storage index, shape).
    entries: Vec<(String, usize, Vec<usize>)>,
    /// Storage index by source key (a `to_state_dict` key, or a BN's `num_batches_tracked`).
    by_source: HashMap<String, usize>,
}

impl<'a> Layout<'a> {
    /// Adds `name` as a view of `to_state_dict` tensor `src` (its storage written once, however many names).
    fn float(&mut self, name: String, src: &str) -> Result<()> {
        let t =
            self.sd.get(src).ok_or_else(|| Error::invalid("member", format!("no tensor {src} in its state dict")))?;
        let idx = match self.by_source.get(src) {
            Some(&i) => i,
            None => {
                if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
                    return Err(Error::invalid(
                        format!("member tensor {src}"),
                        format!("non-finite value {} at flat index {i}", t.data[i]),
                    ));
                }
                self.storages.push(Storage::F32(&t.data));
                self.by_source.insert(src.to_string(), self.storages.len() - 1);
                self.storages.len() - 1
            }
        };
        self.entries.push((name, idx, t.shape.clone()));
        Ok(())
    }

    /// Adds a BatchNorm's `num_batches_tracked` (0-d int64, one storage per BN shared by its names).
    fn counter(&mut self, name: String, src: String) {
        let n = self.storages.len();
        let idx = *self.by_source.entry(src).or_insert(n);
        if idx == n {
            self.storages.push(Storage::I64(0));
        }
        self.entries.push((name, idx, vec![]));
    }

    fn zeros(&mut self, name: String, shape: Vec<usize>) {
        self.storages.push(Storage::Zeros(shape.iter().product()));
        self.entries.push((name, self.storages.len() - 1, shape));
    }
}

/// The encoder's modules in resnet18's registration order: (base_model name, U-Net name, is a BatchNorm).
fn encoder_modules() -> Vec<(String, String, bool)> {
    let mut v = vec![
        ("cnn.base_model.conv1".to_string(), "cnn.layer0.0".to_string(), false),
        ("cnn.base_model.bn1".to_string(), "cnn.layer0.1".to_string(), true),
    ];
    for l in 0..4 {
        for b in 0..2 {
            let base = format!("cnn.base_model.layer{}.{b}", l + 1);
            // Index 0 of the U-Net's layer1 is the max-pool, so ResNet's layer1 is cnn.layer1.1.
            let unet = if l == 0 { format!("cnn.layer1.1.{b}") } else { format!("cnn.layer{}.{b}", l + 1) };
            let mut subs = vec![("conv1", false), ("bn1", true), ("conv2", false), ("bn2", true)];
            if l > 0 && b == 0 {
                subs.extend([("downsample.0", false), ("downsample.1", true)]);
            }
            v.extend(subs.into_iter().map(|(s, bn)| (format!("{base}.{s}"), format!("{unet}.{s}"), bn)));
        }
    }
    v
}

/// Decoder modules in ResNetUNet's registration order (`.0` is the conv inside convrelu's Sequential).
const DECODER_MODULES: [&str; 11] = [
    "layer0_1x1.0",
    "layer1_1x1.0",
    "layer2_1x1.0",
    "layer3_1x1.0",
    "layer4_1x1.0",
    "conv_up3.0",
    "conv_up2.0",
    "conv_up1.0",
    "conv_up0.0",
    "conv_original_size.0",
    "conv_last",
];

/// Lays out `sd` (from [`MemberWeights::to_state_dict`]) in `SurfaceEmbeddingModel.state_dict()` order.
fn layout<'a>(sd: &'a StateDict, member: &MemberWeights) -> Result<Layout<'a>> {
    let mut l = Layout { sd, storages: Vec::new(), entries: Vec::new(), by_source: HashMap::new() };
    let modules = encoder_modules();
    for base_pass in [true, false] {
        for (base, unet, bn) in &modules {
            let name = if base_pass { base } else { unet };
            if *bn {
                for p in ["weight", "bias", "running_mean", "running_var"] {
                    l.float(format!("{name}.{p}"), &format!("{unet}.{p}"))?;
                }
                l.counter(format!("{name}.num_batches_tracked"), format!("{unet}.num_batches_tracked"));
            } else {
                l.float(format!("{name}.weight"), &format!("{unet}.weight"))?;
            }
        }
        if base_pass {
            let c4 = member.net_shape().layer_ch()[3];
            l.zeros("cnn.base_model.fc.weight".into(), vec![FC_CLASSES, c4]);
            l.zeros("cnn.base_model.fc.bias".into(), vec![FC_CLASSES]);
        }
    }
    for i in 0..member.heads.len() {
        for m in DECODER_MODULES {
            for p in ["weight", "bias"] {
                let k = format!("cnn.decoder{i}_{m}.{p}");
                l.float(k.clone(), &k)?;
            }
        }
    }
    for i in 0..member.sirens.len() {
        for m in ["net.0.linear", "net.1.linear", "net.2.linear", "net.3"] {
            for p in ["weight", "bias"] {
                let k = format!("mlps.{i}.{m}.{p}");
                l.float(k.clone(), &k)?;
            }
        }
    }
    let used = l.by_source.keys().filter(|k| sd.contains_key(*k)).count();
    if used != sd.len() {
        let left: Vec<&String> = sd.keys().filter(|k| !l.by_source.contains_key(*k)).take(3).collect();
        return Err(Error::invalid("member", format!("state-dict tensors not placed in the checkpoint: {left:?}")));
    }
    Ok(l)
}

/// Refuses a member SurfEmb's modules cannot hold: widths or tensors that disagree, or an encoder convolution with
/// a bias (SurfEmb's have none; the state dict has no key for it).
fn check_member(member: &MemberWeights) -> Result<()> {
    member.check_shape()?;
    let e = &member.encoder;
    let mut convs = vec![("conv1".to_string(), &e.conv1.conv)];
    for (l, stage) in e.layers.iter().enumerate() {
        for (b, blk) in stage.iter().enumerate() {
            let n = format!("layer{}.{b}", l + 1);
            convs.push((format!("{n}.conv1"), &blk.conv1.conv));
            convs.push((format!("{n}.conv2"), &blk.conv2.conv));
            if let Some(d) = &blk.downsample {
                convs.push((format!("{n}.downsample.0"), &d.conv));
            }
        }
    }
    if let Some((n, _)) = convs.iter().find(|(_, c)| c.b.iter().any(|&v| v != 0.0)) {
        return Err(Error::invalid(
            format!("member encoder.{n}"),
            "a non-zero conv bias: SurfEmb's encoder convolutions have none (fold it into the BatchNorm's mean)",
        ));
    }
    Ok(())
}

/// The pickle of Lightning's checkpoint dict.
fn pickle(l: &Layout, hyper: &[(String, HyperValue)], global_step: i64) -> Vec<u8> {
    let mut p = Pickle::new();
    p.op(b"}(");
    p.str("epoch");
    p.int(0);
    p.str("global_step");
    p.int(global_step);
    p.str("pytorch-lightning_version");
    p.str(LIGHTNING_VERSION);
    p.str("state_dict");
    p.ordered_dict();
    let n = l.entries.len();
    for (i, (name, s, shape)) in l.entries.iter().enumerate() {
        p.item_start(i, n);
        p.str(name);
        p.tensor(*s, &l.storages[*s], shape);
        p.item_end(i, n);
    }
    p.str("hyper_parameters");
    p.op(b"}");
    for (i, (k, v)) in hyper.iter().enumerate() {
        p.item_start(i, hyper.len());
        p.str(k);
        p.value(v);
        p.item_end(i, hyper.len());
    }
    p.op(b"u.");
    p.out
}

/// torch's `.data/serialization_id` layout (20 digits of a hash of the record names, 20 of their combined
/// CRC-32s). The hashes are posemble's (FNV-1a, boost's hash_combine), not torch's `std::hash`: the id only has to
/// be deterministic; torch.load does not check it.
fn serialization_id(records: &[(String, u32)]) -> String {
    let combine =
        |a: u64, b: u64| a ^ (b.wrapping_add(0x9e37_79b9_7f4a_7c15).wrapping_add(a << 6).wrapping_add(a >> 2));
    let fnv = |s: &str| s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, c| (h ^ c as u64).wrapping_mul(0x100_0000_01b3));
    let mut sorted: Vec<&str> = records.iter().map(|(n, _)| n.as_str()).collect();
    sorted.sort();
    let names_hash = sorted.iter().fold(0u64, |a, n| combine(a, fnv(n)));
    let crc_hash = records.iter().fold(0u64, |a, (_, c)| combine(a, *c as u64));
    format!("{names_hash:020}{crc_hash:020}")
}

type Zip = zip::ZipWriter<std::io::BufWriter<std::fs::File>>;

/// Adds record `name` (under [`ROOT`]) whose bytes `body` writes, logging its name and CRC-32.
fn record(
    z: &mut Zip,
    log: &mut Vec<(String, u32)>,
    name: &str,
    body: impl FnOnce(&mut dyn Write, &mut flate2::Crc) -> std::io::Result<()>,
) -> std::result::Result<(), String> {
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Stored)
        .last_modified_time(zip::DateTime::DEFAULT)
        .unix_permissions(0o644)
        .with_alignment(ALIGN);
    z.start_file(format!("{ROOT}{name}"), opts).map_err(|e| format!("record {name}: {e}"))?;
    let mut crc = flate2::Crc::new();
    body(z, &mut crc).map_err(|e| format!("record {name}: {e}"))?;
    log.push((name.to_string(), crc.sum()));
    Ok(())
}

/// A `record` body writing `b`.
fn bytes(b: &[u8]) -> impl FnOnce(&mut dyn Write, &mut flate2::Crc) -> std::io::Result<()> + '_ {
    move |w, crc| {
        crc.update(b);
        w.write_all(b)
    }
}

/// Writes the archive into `file`, records in torch.save's order; returns the file, flushed.
fn write_zip(file: std::fs::File, pkl: &[u8], storages: &[Storage]) -> std::result::Result<std::fs::File, String> {
    let mut z = zip::ZipWriter::new(std::io::BufWriter::new(file));
    let mut log = Vec::new();
    record(&mut z, &mut log, "data.pkl", bytes(pkl))?;
    record(&mut z, &mut log, ".format_version", bytes(b"1"))?;
    record(&mut z, &mut log, ".storage_alignment", bytes(ALIGN.to_string().as_bytes()))?;
    record(&mut z, &mut log, "byteorder", bytes(b"little"))?;
    for (i, s) in storages.iter().enumerate() {
        record(&mut z, &mut log, &format!("data/{i}"), |w, crc| s.write(w, crc))?;
    }
    record(&mut z, &mut log, "version", bytes(b"3\n"))?;
    let id = serialization_id(&log);
    record(&mut z, &mut log, ".data/serialization_id", bytes(id.as_bytes()))?;
    let w = z.finish().map_err(|e| format!("zip central directory: {e}"))?;
    w.into_inner().map_err(|e| format!("flush: {}", e.error()))
}

/// Writes `member` as a SurfEmb `SurfaceEmbeddingModel` Lightning checkpoint at `path` (see the module doc), with
/// `hyper_parameters` = SurfEmb's `__init__` arguments (those the member implies, `n_objs`, `emb_dim`, `mlp_name`,
/// `mlp_hidden_features`, `mlp_hidden_layers`, `separate_decoders`, `align_corners`, `width_multiplier`, may not
/// be changed; the others default to SurfEmb's and may be overridden with a value of their type) followed by the
/// caller's other keys, `global_step` (≤ i64::MAX) and `epoch` 0. SurfEmb's own code builds only w = 1 networks;
/// other widths load where the modules are built with the width (scripts/check_ckpt_torch.py). The file is written
/// next to `path` and renamed into place, so a failed write leaves any earlier file intact; errors name `path`.
pub fn write_surfemb_ckpt(
    path: impl AsRef<Path>,
    member: &MemberWeights,
    hyper_parameters: &BTreeMap<String, HyperValue>,
    global_step: u64,
) -> Result<()> {
    let path = path.as_ref();
    let step = i64::try_from(global_step)
        .map_err(|_| Error::invalid("global_step", format!("{global_step}: must be at most {}", i64::MAX)))?;
    check_member(member)?;
    let hyper = merged_hyper_parameters(member, hyper_parameters)?;
    let sd = member.to_state_dict();
    let l = layout(&sd, member)?;
    let pkl = pickle(&l, &hyper, step);
    let storage_bytes: u64 = l.storages.iter().map(Storage::bytes).sum();
    if pkl.len() as u64 > MAX_PICKLE_BYTES || storage_bytes > MAX_STORAGE_BYTES {
        return Err(Error::invalid(
            format!("checkpoint {}", path.display()),
            format!(
                "{} pickle bytes and {storage_bytes} storage bytes: more than posemble reads back \
                 (MAX_PICKLE_BYTES {MAX_PICKLE_BYTES}, MAX_STORAGE_BYTES {MAX_STORAGE_BYTES})",
                pkl.len()
            ),
        ));
    }
    let name = path
        .file_name()
        .ok_or_else(|| Error::io(path, std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a file path")))?;
    let mut tmp_name = name.to_os_string();
    tmp_name.push(".partial");
    let tmp = path.with_file_name(tmp_name);
    let io = |e: std::io::Error| Error::io(path, e);
    let result = std::fs::File::create(&tmp).map_err(io).and_then(|f| {
        let f = write_zip(f, &pkl, &l.storages).map_err(|m| io(std::io::Error::other(m)))?;
        f.sync_all().map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    });
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp); // nothing to clean if it was never created
    }
    result
}
