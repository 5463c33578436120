//! The pickle writer behind [`super::write_surfemb_ckpt`]: protocol 2, the opcodes torch.save emits for a
//! checkpoint dict (the reader in `torch_ckpt::pickle` takes them all back).

use super::{HyperValue, Storage};
use std::collections::HashMap;

/// Python batches SETITEMS by this many items.
const BATCH: usize = 1000;

/// A protocol-2 pickle of the opcodes torch.save emits. Globals and the constant strings `'storage'` and `'cpu'`
/// are memoised (BINPUT once, BINGET after), as Python's pickler does for objects it sees again.
pub(super) struct Pickle {
    /// The pickle so far.
    pub out: Vec<u8>,
    memo: HashMap<String, u32>,
}

impl Pickle {
    pub(super) fn new() -> Self {
        Pickle { out: vec![0x80, 2], memo: HashMap::new() }
    }

    pub(super) fn op(&mut self, b: &[u8]) {
        self.out.extend_from_slice(b);
    }

    /// BINGET of `id` if memoised (true), else false.
    pub(super) fn memo_get(&mut self, id: &str) -> bool {
        match self.memo.get(id).copied() {
            Some(i) if i < 256 => self.op(&[b'h', i as u8]),
            Some(i) => {
                self.op(b"j");
                self.op(&i.to_le_bytes());
            }
            None => return false,
        }
        true
    }

    /// BINPUT of the value on top of the stack under the next memo index.
    pub(super) fn memo_put(&mut self, id: String) {
        let i = self.memo.len() as u32;
        if i < 256 {
            self.op(&[b'q', i as u8]);
        } else {
            self.op(b"r");
            self.op(&i.to_le_bytes());
        }
        self.memo.insert(id, i);
    }

    pub(super) fn global(&mut self, module: &str, name: &str) {
        let id = format!("global {module}.{name}");
        if !self.memo_get(&id) {
            self.op(format!("c{module}\n{name}\n").as_bytes());
            self.memo_put(id);
        }
    }

    /// BINUNICODE (strings are checked to be far below 4 GiB before they get here).
    pub(super) fn str(&mut self, s: &str) {
        self.op(b"X");
        self.op(&(s.len() as u32).to_le_bytes());
        self.op(s.as_bytes());
    }

    pub(super) fn const_str(&mut self, s: &str) {
        let id = format!("str {s}");
        if !self.memo_get(&id) {
            self.str(s);
            self.memo_put(id);
        }
    }

    /// BININT1, BININT2, BININT or LONG1 (minimal two's complement), as Python chooses.
    pub(super) fn int(&mut self, v: i64) {
        match v {
            0..=0xff => self.op(&[b'K', v as u8]),
            0x100..=0xffff => {
                self.op(b"M");
                self.op(&(v as u16).to_le_bytes());
            }
            _ if i32::try_from(v).is_ok() => {
                self.op(b"J");
                self.op(&(v as i32).to_le_bytes());
            }
            _ => {
                let mut b = v.to_le_bytes().to_vec();
                while b.len() > 1 {
                    let (last, prev) = (b[b.len() - 1], b[b.len() - 2]);
                    if (last == 0 && prev & 0x80 == 0) || (last == 0xff && prev & 0x80 != 0) {
                        b.pop();
                    } else {
                        break;
                    }
                }
                self.op(&[0x8a, b.len() as u8]);
                self.op(&b);
            }
        }
    }

    pub(super) fn value(&mut self, v: &HyperValue) {
        match v {
            HyperValue::Int(i) => self.int(*i),
            HyperValue::Float(f) => {
                self.op(b"G");
                self.op(&f.to_be_bytes());
            }
            HyperValue::Str(s) => self.str(s),
            HyperValue::Bool(b) => self.op(if *b { &[0x88] } else { &[0x89] }),
        }
    }

    /// A tuple of ints: EMPTY_TUPLE, TUPLE1..3 or MARK … TUPLE.
    pub(super) fn int_tuple(&mut self, v: &[usize]) {
        if v.len() > 3 {
            self.op(b"(");
        }
        for &x in v {
            self.int(x as i64); // tensor dims and strides are far below 2^63
        }
        match v.len() {
            0 => self.op(b")"),
            n @ 1..=3 => self.op(&[0x84 + n as u8]),
            _ => self.op(b"t"),
        }
    }

    /// Opens item `i` of a dict of `n` items being filled (MARK at the start of a batch of several).
    pub(super) fn item_start(&mut self, i: usize, n: usize) {
        if i % BATCH == 0 && (n - i).min(BATCH) > 1 {
            self.op(b"(");
        }
    }

    /// Closes item `i` of `n`: SETITEMS at the end of a batch, SETITEM for a batch of one.
    pub(super) fn item_end(&mut self, i: usize, n: usize) {
        let start = i - i % BATCH;
        if i + 1 == n || i % BATCH == BATCH - 1 {
            self.op(if (n - start).min(BATCH) > 1 { b"u" } else { b"s" });
        }
    }

    /// `collections.OrderedDict()` (REDUCE of the class on an empty tuple), left open for items.
    pub(super) fn ordered_dict(&mut self) {
        self.global("collections", "OrderedDict");
        self.op(b")R");
    }

    /// `torch._utils._rebuild_tensor_v2(storage, 0, size, stride, False, OrderedDict())` of a contiguous tensor.
    pub(super) fn tensor(&mut self, storage_key: usize, s: &Storage, shape: &[usize]) {
        let mut stride = vec![1usize; shape.len()];
        for d in (0..shape.len().saturating_sub(1)).rev() {
            stride[d] = stride[d + 1] * shape[d + 1];
        }
        self.global("torch._utils", "_rebuild_tensor_v2");
        self.op(b"(");
        self.op(b"(");
        self.const_str("storage");
        self.global("torch", s.class());
        self.str(&storage_key.to_string());
        self.const_str("cpu");
        self.int(s.numel() as i64);
        self.op(b"tQ");
        self.int(0);
        self.int_tuple(shape);
        self.int_tuple(&stride);
        self.op(&[0x89]);
        self.ordered_dict();
        self.op(b"tR");
    }
}
