//! SurfEmb `.ckpt` writing (`torch_ckpt::write_surfemb_ckpt`): members read back bit-identical through posemble's
//! own reader under either encoder name set, the archive has torch.save's records and alignment, the state dict
//! has SurfEmb's 242 + 30·n_objs tensors (spec surfemb.md §1.5), hyper-parameters and every pickled int width
//! round-trip, the same input gives the same bytes, and bad input gives errors naming the key or the path.
//! Loading in real PyTorch is checked by scripts/check_ckpt_torch.py (optional, needs torch).

use crate::common;
use posemble::nets::init;
use posemble::nets::torch_ckpt::{self, HyperValue};
use posemble::nets::weights::{self, BatchNorm, MemberWeights, NetShape};
use posemble::rng::CounterRng;
use std::collections::BTreeMap;
use std::path::Path;

fn uniform(rng: &mut CounterRng, lo: f64, hi: f64) -> f32 {
    (lo + (hi - lo) * rng.next_f64()) as f32
}

fn perturb_bn(bn: &mut BatchNorm, rng: &mut CounterRng) {
    bn.gamma.iter_mut().for_each(|v| *v = uniform(rng, 0.6, 1.4));
    bn.beta.iter_mut().for_each(|v| *v = uniform(rng, -0.2, 0.2));
    bn.mean.iter_mut().for_each(|v| *v = uniform(rng, -0.2, 0.2));
    bn.var.iter_mut().for_each(|v| *v = uniform(rng, 0.5, 2.0));
}

/// A member of `shape` with distinct BatchNorm statistics and non-zero decoder biases, so that a swapped
/// weight/bias/mean/var anywhere changes what is read back.
fn member(seed: u64, n_objects: usize, shape: NetShape) -> MemberWeights {
    let mut m = init::init_member_with(seed, 0, n_objects, shape);
    let mut rng = CounterRng::new(seed, [31, 0, 0]);
    perturb_bn(&mut m.encoder.conv1.bn, &mut rng);
    for blk in m.encoder.layers.iter_mut().flatten() {
        perturb_bn(&mut blk.conv1.bn, &mut rng);
        perturb_bn(&mut blk.conv2.bn, &mut rng);
        if let Some(d) = &mut blk.downsample {
            perturb_bn(&mut d.bn, &mut rng);
        }
    }
    for d in &mut m.decoders {
        for c in d.skip.iter_mut().chain(d.up.iter_mut()).chain([&mut d.original_size]) {
            c.b.iter_mut().for_each(|v| *v = uniform(&mut rng, -0.05, 0.05));
        }
    }
    for h in &mut m.heads {
        h.conv_last.b.iter_mut().for_each(|v| *v = uniform(&mut rng, -0.1, 0.1));
    }
    m
}

fn write(path: &Path, m: &MemberWeights, hyper: &BTreeMap<String, HyperValue>, step: u64) {
    torch_ckpt::write_surfemb_ckpt(path, m, hyper, step).unwrap_or_else(|e| panic!("write {}: {e}", path.display()));
}

#[test]
fn members_read_back_bit_identical_under_either_name_set() {
    let seed = common::seed("ckpt_write_round_trip");
    let dir = common::tmp_dir("ckpt_write_round_trip");
    for (w, h, n_obj) in [(0.125, 64, 2), (0.25, 32, 1)] {
        let shape = NetShape::from_width(w, h).expect("shape");
        let m = member(seed, n_obj, shape);
        let p = dir.join(format!("w{w}.ckpt"));
        write(&p, &m, &BTreeMap::new(), 7);
        let back = weights::load_member(&p).expect("posemble reads its own ckpt");
        assert_eq!(back, m, "w = {w}: the member read back differs");
        assert_eq!(back.net_shape(), shape);
        // The same member through safetensors: the two formats agree.
        let st = dir.join(format!("w{w}.safetensors"));
        weights::write_safetensors(&st, &m.to_state_dict(), BTreeMap::new()).expect("safetensors");
        assert_eq!(weights::load_member(&st).expect("safetensors back"), back);
        // SurfEmb's base_model names alone give the same member (the reader falls back to them), so they map to
        // the same modules as the cnn.layer* names.
        let mut sd = weights::read_state_dict(&p).expect("state dict");
        sd.retain(|k, _| !k.starts_with("cnn.layer"));
        let only_base = MemberWeights::from_state_dict(&sd, &p).expect("base_model names alone");
        assert_eq!(only_base, m, "w = {w}: cnn.base_model.* names hold other tensors");
    }
}

#[test]
fn state_dict_has_surfembs_tensors_both_name_sets_fc_and_counters() {
    let seed = common::seed("ckpt_write_keys");
    let dir = common::tmp_dir("ckpt_write_keys");
    let n_obj = 3;
    let shape = NetShape::from_width(0.125, 16).expect("shape");
    let m = member(seed, n_obj, shape);
    let p = dir.join("m.ckpt");
    write(&p, &m, &BTreeMap::new(), 0);
    let sd = weights::read_state_dict(&p).expect("state dict");
    // surfemb.md §1.5: 242 + 30·n_objs tensors (120 per encoder name set, fc weight + bias, 30 per object).
    assert_eq!(sd.len(), 242 + 30 * n_obj);
    let ours = m.to_state_dict();
    for (k, t) in &ours {
        assert_eq!(sd.get(k), Some(t), "{k}");
    }
    // Every cnn.layer* tensor under its base_model name too (hand mapping of the U-Net's Sequentials).
    let base = |k: &str| -> String {
        let map = [
            ("cnn.layer0.0.", "cnn.base_model.conv1."),
            ("cnn.layer0.1.", "cnn.base_model.bn1."),
            ("cnn.layer1.1.", "cnn.base_model.layer1."),
            ("cnn.layer2.", "cnn.base_model.layer2."),
            ("cnn.layer3.", "cnn.base_model.layer3."),
            ("cnn.layer4.", "cnn.base_model.layer4."),
        ];
        let (from, to) = map.iter().find(|(f, _)| k.starts_with(f)).expect("encoder key");
        format!("{to}{}", &k[from.len()..])
    };
    let layer_keys: Vec<&String> = sd.keys().filter(|k| k.starts_with("cnn.layer")).collect();
    assert_eq!(layer_keys.len(), 120, "20 convs + 20 BatchNorms × 5");
    for k in layer_keys {
        assert_eq!(sd.get(&base(k)), sd.get(k), "{k} vs {}", base(k));
    }
    let counters: Vec<_> = sd.iter().filter(|(k, _)| k.ends_with(".num_batches_tracked")).collect();
    assert_eq!(counters.len(), 40, "20 BatchNorms, both names");
    assert!(counters.iter().all(|(_, t)| t.shape.is_empty() && t.data == [0.0]), "0-d zeros");
    let fc = &sd["cnn.base_model.fc.weight"];
    assert_eq!(fc.shape, [torch_ckpt::FC_CLASSES, 64]); // 512·w at w = 1/8
    assert!(fc.data.iter().all(|&v| v == 0.0));
    assert_eq!(sd["cnn.base_model.fc.bias"].shape, [torch_ckpt::FC_CLASSES]);

    // The archive: torch.save's records in its order, stored, data aligned to 64 bytes; one storage per unique
    // tensor (shared names stored once): 20 convs + 20 × 5 BN + 2 fc + 30 per object.
    let n_storages = 122 + 30 * n_obj;
    let mut zip = zip::ZipArchive::new(std::fs::File::open(&p).expect("open")).expect("zip");
    let names: Vec<String> = (0..zip.len()).map(|i| zip.by_index(i).expect("entry").name().to_string()).collect();
    let mut want: Vec<String> = ["data.pkl", ".format_version", ".storage_alignment", "byteorder"]
        .iter()
        .map(|s| s.to_string())
        .chain((0..n_storages).map(|i| format!("data/{i}")))
        .chain(["version".to_string(), ".data/serialization_id".to_string()])
        .map(|s| format!("archive/{s}"))
        .collect();
    assert_eq!(names, want);
    for (name, body) in
        [(".format_version", "1"), (".storage_alignment", "64"), ("byteorder", "little"), ("version", "3\n")]
    {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut zip.by_name(&format!("archive/{name}")).expect(name), &mut s).expect("text");
        assert_eq!(s, body, "{name}");
    }
    for name in want.drain(..) {
        let f = zip.by_name(&name).expect("entry");
        assert_eq!(f.compression(), zip::CompressionMethod::Stored, "{name}");
        assert_eq!(f.data_start().expect("data offset") % 64, 0, "{name} not aligned to 64 bytes");
    }
    // Storages in first-use order: conv1 (8×3×7×7 float32), bn1's γ, β, μ, σ² (8 each), its counter (one int64).
    assert_eq!(zip.by_name("archive/data/0").expect("conv1").size(), 8 * 3 * 7 * 7 * 4);
    assert_eq!(zip.by_name("archive/data/4").expect("bn1 var").size(), 8 * 4);
    assert_eq!(zip.by_name("archive/data/5").expect("bn1 counter").size(), 8);
}

/// `needle` occurs in `hay`.
fn contains(hay: &[u8], needle: &[u8]) -> bool {
    hay.windows(needle.len()).any(|w| w == needle)
}

/// BINUNICODE `s`.
fn pickled_str(s: &str) -> Vec<u8> {
    let mut b = vec![b'X'];
    b.extend((s.len() as u32).to_le_bytes());
    b.extend(s.as_bytes());
    b
}

#[test]
fn hyper_parameters_and_lightning_keys_round_trip() {
    let dir = common::tmp_dir("ckpt_write_hyper");
    let shape = NetShape::from_width(0.125, 8).expect("shape");
    let m = init::init_member_with(1, 0, 2, shape);
    // Every int opcode width (BININT1/2, BININT, LONG1 of 5 and 8 bytes, negatives), floats, str, bool.
    let ints = [0i64, 255, 256, 65535, 65536, -1, -129, i32::MAX as i64, i32::MIN as i64, 1 << 31, -(1 << 31) - 1];
    let mut hyper: BTreeMap<String, HyperValue> =
        ints.iter().enumerate().map(|(i, &v)| (format!("int{i}"), HyperValue::Int(v))).collect();
    hyper.insert("int_max".into(), i64::MAX.into());
    hyper.insert("int_min".into(), i64::MIN.into());
    hyper.insert("dataset".into(), "tless".into());
    hyper.insert("unicode".into(), "crop → 224² é".into());
    hyper.insert("tiny".into(), 1e-300.into());
    hyper.insert("flag".into(), true.into());
    hyper.insert("n_pos".into(), 256i64.into());
    hyper.insert("key_noise".into(), HyperValue::Int(0)); // an int where SurfEmb has a float: stored as 0.0
    hyper.insert("n_objs".into(), 2i64.into()); // the member's own value is accepted
    let p = dir.join("h.ckpt");
    write(&p, &m, &hyper, 123_456);
    let ck = torch_ckpt::read_checkpoint(&p).expect("read");
    let mut want = serde_json::json!({
        "n_objs": 2, "emb_dim": 12, "n_pos": 256, "n_neg": 1024, "lr_cnn": 3e-4, "lr_mlp": 3e-5,
        "mlp_name": "siren", "mlp_hidden_features": 8, "mlp_hidden_layers": 2, "key_noise": 0.0,
        "warmup_steps": 2000, "separate_decoders": true, "pa_sigma": 0.0, "align_corners": false,
        "width_multiplier": 0.125, "dataset": "tless", "unicode": "crop → 224² é", "tiny": 1e-300, "flag": true,
        "int_max": i64::MAX, "int_min": i64::MIN,
    });
    for (i, &v) in ints.iter().enumerate() {
        want[format!("int{i}")] = v.into();
    }
    assert_eq!(ck.hyper_parameters, want);
    // The Lightning keys, by their pickled bytes: global_step 123456 is BININT, the version a BINUNICODE.
    let mut zip = zip::ZipArchive::new(std::fs::File::open(&p).expect("open")).expect("zip");
    let mut pkl = Vec::new();
    std::io::Read::read_to_end(&mut zip.by_name("archive/data.pkl").expect("pkl"), &mut pkl).expect("read");
    assert_eq!(&pkl[..3], [0x80, 2, b'}'], "protocol 2, a dict");
    let mut step = pickled_str("global_step");
    step.push(b'J');
    step.extend(123_456i32.to_le_bytes());
    assert!(contains(&pkl, &step));
    let mut epoch = pickled_str("epoch");
    epoch.extend([b'K', 0]);
    assert!(contains(&pkl, &epoch));
    let version = [pickled_str("pytorch-lightning_version"), pickled_str(torch_ckpt::LIGHTNING_VERSION)].concat();
    assert!(contains(&pkl, &version));
    assert!(contains(&pkl, b"ccollections\nOrderedDict\n"), "state_dict is an OrderedDict");
    assert!(contains(&pkl, b"ctorch\nLongStorage\n") && contains(&pkl, b"ctorch._utils\n_rebuild_tensor_v2\n"));
    assert!(contains(&pkl, &pickled_str("cnn.base_model.fc.weight")));
}

/// Dicts of more than 1000 items are pickled in SETITEMS batches of 1000, a last batch of one as SETITEM.
#[test]
fn dicts_over_a_thousand_items_are_batched() {
    let dir = common::tmp_dir("ckpt_write_batches");
    let m = init::init_member_with(3, 0, 27, NetShape::from_width(0.125, 4).expect("shape"));
    // 15 SurfEmb keys + 986 others = 1001 hyper-parameters: a batch of 1000 and a SETITEM.
    let hyper: BTreeMap<String, HyperValue> = (0..986).map(|i| (format!("extra{i:04}"), HyperValue::Int(i))).collect();
    let p = dir.join("big.ckpt");
    write(&p, &m, &hyper, 0);
    let ck = torch_ckpt::read_checkpoint(&p).expect("read");
    assert_eq!(ck.state_dict.len(), 242 + 30 * 27, "1052 tensors: batches of 1000 and 52");
    assert_eq!(weights::load_member(&p).expect("member"), m);
    let hp = ck.hyper_parameters.as_object().expect("dict");
    assert_eq!(hp.len(), 1001);
    assert!((0..986).all(|i| hp[&format!("extra{i:04}")] == i));
}

#[test]
fn same_input_gives_the_same_bytes() {
    let dir = common::tmp_dir("ckpt_write_determinism");
    let m = member(5, 1, NetShape::from_width(0.125, 16).expect("shape"));
    let hyper = BTreeMap::from([("dataset".to_string(), HyperValue::from("ycbv"))]);
    let (a, b, c) = (dir.join("a.ckpt"), dir.join("b.ckpt"), dir.join("c.ckpt"));
    write(&a, &m, &hyper, 42);
    write(&b, &m, &hyper, 42);
    write(&c, &m, &hyper, 43);
    let (ba, bb, bc) = (std::fs::read(&a).expect("a"), std::fs::read(&b).expect("b"), std::fs::read(&c).expect("c"));
    assert_eq!(ba, bb, "the same member, hyper-parameters and step give the same bytes");
    assert_ne!(ba, bc, "the step is in the file");
    assert!(!dir.join("a.ckpt.partial").exists(), "no temporary file left behind");
}

#[test]
fn bad_members_hyper_parameters_and_paths_are_errors() {
    let dir = common::tmp_dir("ckpt_write_errors");
    let m = init::init_member_with(2, 0, 1, NetShape::from_width(0.125, 8).expect("shape"));
    let ok = dir.join("ok.ckpt");
    let err = |p: &Path, m: &MemberWeights, h: &BTreeMap<String, HyperValue>, step: u64| {
        torch_ckpt::write_surfemb_ckpt(p, m, h, step).expect_err("accepted").to_string()
    };
    let one = |k: &str, v: HyperValue| BTreeMap::from([(k.to_string(), v)]);
    let e = err(&ok, &m, &one("n_objs", 3i64.into()), 0);
    assert!(e.contains("n_objs") && e.contains("Int(1)"), "{e}");
    let e = err(&ok, &m, &one("mlp_hidden_features", 256i64.into()), 0);
    assert!(e.contains("mlp_hidden_features") && e.contains("Int(8)"), "{e}");
    let e = err(&ok, &m, &one("key_noise", "high".into()), 0);
    assert!(e.contains("key_noise") && e.contains("a float"), "{e}");
    let e = err(&ok, &m, &one("lr", f64::NAN.into()), 0);
    assert!(e.contains("\"lr\"") && e.contains("not finite"), "{e}");
    let e = err(&ok, &m, &BTreeMap::new(), u64::MAX);
    assert!(e.contains("global_step") && e.contains(&u64::MAX.to_string()), "{e}");
    let mut biased = m.clone();
    biased.encoder.layers[1][0].conv1.conv.b[3] = 0.5;
    let e = err(&ok, &biased, &BTreeMap::new(), 0);
    assert!(e.contains("encoder.layer2.0.conv1") && e.contains("bias"), "{e}");
    let mut nan = m.clone();
    nan.sirens[0].layers[2].w[5] = f32::NAN;
    let e = err(&ok, &nan, &BTreeMap::new(), 0);
    assert!(e.contains("mlps.0.net.2.linear.weight") && e.contains("flat index 5"), "{e}");
    let mut cut = m.clone();
    cut.decoders[0].up[1].w.pop();
    let e = err(&ok, &cut, &BTreeMap::new(), 0);
    assert!(e.contains("decoder0.up1 weights and bias"), "{e}");
    assert!(!ok.exists(), "nothing written for refused input");
    // Paths: a missing folder, a folder as the target, a file as the parent; each error names the path.
    let missing = dir.join("no/such/dir/m.ckpt");
    let e = err(&missing, &m, &BTreeMap::new(), 0);
    assert!(e.contains(&missing.display().to_string()), "{e}");
    let e = err(&dir, &m, &BTreeMap::new(), 0);
    assert!(e.contains(&dir.display().to_string()), "{e}");
    let file = dir.join("plain");
    std::fs::write(&file, b"x").expect("file");
    let under = file.join("m.ckpt");
    let e = err(&under, &m, &BTreeMap::new(), 0);
    assert!(e.contains(&under.display().to_string()), "{e}");
    // A failed write leaves an earlier checkpoint intact.
    write(&ok, &m, &BTreeMap::new(), 1);
    let before = std::fs::read(&ok).expect("ok");
    let _ = err(&ok, &biased, &BTreeMap::new(), 2);
    assert_eq!(std::fs::read(&ok).expect("ok"), before);
    assert!(!dir.join("ok.ckpt.partial").exists());
}

fn posemble(args: &[&str]) -> (i32, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_posemble")).args(args).output().expect("run posemble");
    (out.status.code().unwrap_or(-1), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn init_ensemble_writes_ckpt_and_narrow_members() {
    let dir = common::tmp_dir("ckpt_write_cli");
    let out = dir.join("ens").display().to_string();
    let (code, err) = posemble(&[
        "init-ensemble",
        "--members",
        "2",
        "--objects",
        "1",
        "--seed",
        "9",
        "--width",
        "0.125",
        "--siren-hidden",
        "16",
        "--format",
        "ckpt",
        "--out",
        &out,
    ]);
    assert_eq!(code, 0, "{err}");
    let shape = NetShape::from_width(0.125, 16).expect("shape");
    for m in 0..2u32 {
        let p = dir.join(format!("ens/member_{m:02}.ckpt"));
        assert_eq!(weights::load_member(&p).expect("member"), init::init_member_with(9, m, 1, shape), "{m}");
        let hp = torch_ckpt::read_checkpoint(&p).expect("ckpt").hyper_parameters;
        assert_eq!((hp["posemble_member"].as_i64(), hp["posemble_seed"].as_str()), (Some(m as i64), Some("9")));
    }
    let st = dir.join("st").display().to_string();
    let (code, err) = posemble(&["init-ensemble", "--members", "1", "--objects", "2", "--width", "0.25", "--out", &st]);
    assert_eq!(code, 0, "{err}");
    let w = weights::load_member(dir.join("st/member_00.safetensors")).expect("safetensors member");
    assert_eq!(w.net_shape(), NetShape::from_width(0.25, 256).expect("shape"));
    let (code, err) = posemble(&["init-ensemble", "--members", "1", "--objects", "1", "--width", "0.3", "--out", &st]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("--width 0.3") && err.contains("0.125"), "{err}");
    let (code, err) =
        posemble(&["init-ensemble", "--members", "1", "--objects", "1", "--siren-hidden", "0", "--out", &st]);
    assert_eq!(code, 1, "{err}");
    assert!(err.contains("--siren-hidden 0") && err.contains("4096"), "{err}");
}
