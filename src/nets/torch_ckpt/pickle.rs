//! The unpickler behind [`super::read_checkpoint`]: pickle protocols 2–5 as torch.save and Lightning write them,
//! into inert [`Value`]s (nothing is executed). Hostile input is bounded: every length read from the pickle is
//! checked against the bytes left, the value stack holds at most [`MAX_STACK`] values, strings are shared (a memo
//! reference never copies one), and the finished value graph is checked to be acyclic and at most [`super::value::MAX_DEPTH`]
//! containers deep before anything walks it. Containers are dropped iteratively, so even a list nested millions
//! deep is freed without recursion.

use super::value::{check_graph, short, teardown, Object, Pairs, Seq, StorageRef, TensorRef, Value};
use crate::{Error, Result};
use std::cell::RefCell;
use std::collections::HashMap;
use std::path::Path;
use std::rc::Rc;

/// Most values on the unpickler's stack at once (pickle batches SETITEMS/APPENDS by 1000).
pub const MAX_STACK: usize = 1 << 20;

/// Unpickles `data` (the `data.pkl` of `path`) and checks the result's graph (see [`check_graph`]).
pub fn unpickle(data: &[u8], path: &Path) -> Result<Value> {
    let mut u = Unpickler { data, pos: 0, stack: Vec::new(), memo: HashMap::new(), path };
    let r = u.run().and_then(|v| check_graph(&v, path).map(|()| v));
    if r.is_err() {
        u.break_cycles();
    }
    r
}

struct Unpickler<'a> {
    data: &'a [u8],
    pos: usize,
    stack: Vec<Value>,
    memo: HashMap<u32, Value>,
    path: &'a Path,
}

fn u64_to_usize(n: u64) -> usize {
    usize::try_from(n).unwrap_or(usize::MAX)
}

impl<'a> Unpickler<'a> {
    fn err(&self, msg: impl std::fmt::Display) -> Error {
        Error::parse(self.path, "data.pkl", format!("at byte {}: {msg}", self.pos))
    }

    /// Empties every container the memo and stack hold, so that cycles (which all pass through the memo) are
    /// broken and freed when a malicious pickle is refused.
    fn break_cycles(&mut self) {
        let mut work = Vec::new();
        for v in self.memo.values().chain(&self.stack) {
            match v {
                Value::List(l) => work.append(&mut l.borrow_mut().0),
                Value::Dict(d) => {
                    work.extend(std::mem::take(&mut d.borrow_mut().0).into_iter().flat_map(|(k, v)| [k, v]))
                }
                Value::Object(o) => {
                    let mut o = o.borrow_mut();
                    work.extend(std::mem::take(&mut o.items.0).into_iter().flat_map(|(k, v)| [k, v]));
                    work.extend(o.state.take());
                }
                _ => {}
            }
        }
        teardown(work);
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = match self.pos.checked_add(n) {
            Some(end) if end <= self.data.len() => end,
            _ => {
                let left = self.data.len() - self.pos;
                return Err(self.err(format!("truncated pickle (a field of {n} bytes, {left} left)")));
            }
        };
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }

    fn u32le(&mut self) -> Result<u32> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64le(&mut self) -> Result<u64> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    fn line(&mut self) -> Result<String> {
        let start = self.pos;
        let end = self.data[start..].iter().position(|&c| c == b'\n').ok_or_else(|| self.err("unterminated line"))?;
        self.pos = start + end + 1;
        Ok(String::from_utf8_lossy(&self.data[start..start + end]).into_owned())
    }

    fn string(&mut self, n: usize) -> Result<Value> {
        let b = self.take(n)?;
        let s = std::str::from_utf8(b).map_err(|e| self.err(e))?;
        Ok(Value::Str(s.into()))
    }

    fn push(&mut self, v: Value) -> Result<()> {
        if self.stack.len() >= MAX_STACK {
            return Err(self.err(format!("more than {MAX_STACK} values on the stack (limit MAX_STACK)")));
        }
        self.stack.push(v);
        Ok(())
    }

    fn pop(&mut self) -> Result<Value> {
        self.stack.pop().ok_or_else(|| self.err("stack underflow"))
    }

    fn pop_mark(&mut self) -> Result<Vec<Value>> {
        let i = self.stack.iter().rposition(|v| matches!(v, Value::Mark)).ok_or_else(|| self.err("no MARK"))?;
        let items = self.stack.split_off(i + 1);
        self.stack.pop();
        Ok(items)
    }

    fn top(&mut self) -> Result<&mut Value> {
        let pos = self.pos;
        self.stack.last_mut().ok_or_else(|| Error::parse(self.path, "data.pkl", format!("at byte {pos}: empty stack")))
    }

    fn set_items(&mut self, kv: Vec<Value>) -> Result<()> {
        if kv.len() % 2 != 0 {
            return Err(self.err("odd number of SETITEMS values"));
        }
        let mut it = kv.into_iter();
        let pairs: Vec<(Value, Value)> = std::iter::from_fn(|| Some((it.next()?, it.next()?))).collect();
        match self.top()? {
            Value::Dict(d) => d.borrow_mut().0.extend(pairs),
            Value::Object(o) => o.borrow_mut().items.0.extend(pairs),
            _ => return Err(self.err("SETITEMS on a non-dict")),
        }
        Ok(())
    }

    fn append(&mut self, items: Vec<Value>) -> Result<()> {
        match self.top()? {
            Value::List(l) => l.borrow_mut().0.extend(items),
            Value::Object(_) => teardown(items), // list subclasses of unknown classes: their items are not needed
            _ => return Err(self.err("APPENDS on a non-list")),
        }
        Ok(())
    }

    fn non_negative(&self, v: &Value, what: &str) -> Result<usize> {
        match v {
            Value::Int(n) => usize::try_from(*n).map_err(|_| self.err(format!("{what}: negative ({n})"))),
            o => Err(self.err(format!("{what}: {} (an int expected)", o.describe()))),
        }
    }

    fn persistent_load(&self, pid: Value) -> Result<Value> {
        // ('storage', <torch XStorage global>, key, location, numel)
        let t = match pid {
            Value::Tuple(t) if t.0.len() >= 5 => t,
            other => return Err(self.err(format!("unsupported persistent id {}", other.describe()))),
        };
        let dtype = match &t.0[1] {
            Value::Global(g) => match g.1.as_str() {
                "FloatStorage" => "f32",
                "DoubleStorage" => "f64",
                "HalfStorage" => "f16",
                "BFloat16Storage" => "bf16",
                "LongStorage" => "i64",
                "IntStorage" => "i32",
                "ShortStorage" => "i16",
                "BoolStorage" | "ByteStorage" | "CharStorage" => "u8",
                other => return Err(self.err(format!("unsupported storage type {}", short(other)))),
            },
            other => return Err(self.err(format!("storage type {}", other.describe()))),
        };
        let key = match &t.0[2] {
            Value::Str(s) => s.to_string(),
            other => return Err(self.err(format!("storage key {}", other.describe()))),
        };
        let numel = self.non_negative(&t.0[4], "storage size")?;
        Ok(Value::Storage(Rc::new(StorageRef { key, dtype, numel })))
    }

    fn usize_tuple(&self, v: &Value, what: &str) -> Result<Vec<usize>> {
        match v {
            Value::Tuple(t) => t.0.iter().map(|x| self.non_negative(x, what)).collect(),
            o => Err(self.err(format!("{what}: {} (a tuple expected)", o.describe()))),
        }
    }

    fn reduce(&mut self, callable: Value, args: Value) -> Result<Value> {
        let g = match &callable {
            Value::Global(g) => g.clone(),
            other => return Err(self.err(format!("REDUCE on {}", other.describe()))),
        };
        let args_v = match &args {
            Value::Tuple(t) => t.clone(),
            o => return Err(self.err(format!("REDUCE args {}", o.describe()))),
        };
        let args_v = &args_v.0;
        match (g.0.as_str(), g.1.as_str()) {
            ("torch._utils", "_rebuild_tensor_v2" | "_rebuild_tensor") => {
                if args_v.len() < 4 {
                    return Err(self.err("_rebuild_tensor_v2 with fewer than 4 arguments"));
                }
                let storage = match &args_v[0] {
                    Value::Storage(s) => s.clone(),
                    o => return Err(self.err(format!("tensor storage {}", o.describe()))),
                };
                let offset = self.non_negative(&args_v[1], "storage offset")?;
                let size = self.usize_tuple(&args_v[2], "tensor size")?;
                let stride = self.usize_tuple(&args_v[3], "tensor stride")?;
                if size.len() != stride.len() {
                    return Err(self.err("tensor size and stride differ in length"));
                }
                Ok(Value::Tensor(Rc::new(TensorRef { storage, offset, size, stride })))
            }
            ("torch._utils", "_rebuild_parameter" | "_rebuild_parameter_with_state") => {
                args_v.first().cloned().ok_or_else(|| self.err("_rebuild_parameter without data"))
            }
            _ => Ok(Value::Object(Rc::new(RefCell::new(Object { class: g, items: Pairs::default(), state: None })))),
        }
    }

    fn run(&mut self) -> Result<Value> {
        loop {
            let op = self.u8()?;
            match op {
                0x80 => {
                    let p = self.u8()?;
                    if p > 5 {
                        return Err(self.err(format!("pickle protocol {p} unsupported")));
                    }
                }
                0x95 => {
                    self.take(8)?;
                } // FRAME
                b'.' => return self.pop(),
                b'(' => self.push(Value::Mark)?,
                b'}' => self.push(Value::Dict(Default::default()))?,
                b']' | 0x8f => self.push(Value::List(Default::default()))?, // 0x8f EMPTY_SET (as a list)
                b')' => self.push(Value::Tuple(Default::default()))?,
                b'N' => self.push(Value::None)?,
                0x88 => self.push(Value::Bool(true))?,
                0x89 => self.push(Value::Bool(false))?,
                b'K' => {
                    let v = self.u8()? as i64;
                    self.push(Value::Int(v))?
                }
                b'M' => {
                    let b = self.take(2)?;
                    self.push(Value::Int(u16::from_le_bytes([b[0], b[1]]) as i64))?
                }
                b'J' => {
                    let v = self.u32le()? as i32 as i64;
                    self.push(Value::Int(v))?
                }
                0x8a | 0x8b => {
                    let n = if op == 0x8a { self.u8()? as usize } else { self.u32le()? as usize };
                    if n > 8 {
                        return Err(self.err(format!("integer of {n} bytes (wider than 64 bits)")));
                    }
                    let b = self.take(n)?;
                    let mut a = [if b.last().is_some_and(|&x| x & 0x80 != 0) { 0xff } else { 0 }; 8];
                    a[..n].copy_from_slice(b);
                    self.push(Value::Int(i64::from_le_bytes(a)))?
                }
                b'G' => {
                    let b = self.take(8)?;
                    let mut a = [0u8; 8];
                    a.copy_from_slice(b);
                    self.push(Value::Float(f64::from_be_bytes(a)))?
                }
                b'X' | 0x8c | 0x8d => {
                    let n = match op {
                        b'X' => self.u32le()? as usize,
                        0x8c => self.u8()? as usize,
                        _ => u64_to_usize(self.u64le()?),
                    };
                    let v = self.string(n)?;
                    self.push(v)?
                }
                b'U' | b'C' => {
                    let n = self.u8()? as usize;
                    let b = self.take(n)?;
                    let v = if op == b'U' { Value::Str(String::from_utf8_lossy(b).into()) } else { Value::Bytes(n) };
                    self.push(v)?
                }
                b'T' | b'B' => {
                    let n = self.u32le()? as usize;
                    let b = self.take(n)?;
                    let v = if op == b'T' { Value::Str(String::from_utf8_lossy(b).into()) } else { Value::Bytes(n) };
                    self.push(v)?
                }
                0x8e => {
                    let n = u64_to_usize(self.u64le()?);
                    self.take(n)?;
                    self.push(Value::Bytes(n))?
                }
                b'c' => {
                    let m = self.line()?;
                    let n = self.line()?;
                    self.push(Value::Global(Rc::new((m, n))))?
                }
                0x93 => {
                    let n = self.pop()?;
                    let m = self.pop()?;
                    match (m, n) {
                        (Value::Str(m), Value::Str(n)) => {
                            self.push(Value::Global(Rc::new((m.to_string(), n.to_string()))))?
                        }
                        _ => return Err(self.err("STACK_GLOBAL needs two strings")),
                    }
                }
                b'q' | b'r' | 0x94 => {
                    let i = match op {
                        b'q' => self.u8()? as u32,
                        b'r' => self.u32le()?,
                        _ => self.memo.len() as u32,
                    };
                    let v = self.top()?.clone();
                    self.memo.insert(i, v);
                }
                b'h' | b'j' => {
                    let i = if op == b'h' { self.u8()? as u32 } else { self.u32le()? };
                    let v = self.memo.get(&i).cloned().ok_or_else(|| self.err(format!("memo {i} unset")))?;
                    self.push(v)?
                }
                b't' => {
                    let items = self.pop_mark()?;
                    self.push(Value::Tuple(Rc::new(Seq(items))))?
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    if self.stack.len() < n {
                        return Err(self.err("stack underflow in TUPLEn"));
                    }
                    let items = self.stack.split_off(self.stack.len() - n);
                    self.push(Value::Tuple(Rc::new(Seq(items))))?
                }
                b'l' | 0x91 => {
                    // LIST; FROZENSET (as a list)
                    let items = self.pop_mark()?;
                    self.push(Value::List(Rc::new(RefCell::new(Seq(items)))))?
                }
                b'd' => {
                    let items = self.pop_mark()?;
                    self.push(Value::Dict(Default::default()))?;
                    self.set_items(items)?;
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    self.set_items(items)?;
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    self.set_items(vec![k, v])?;
                }
                b'e' | 0x90 => {
                    let items = self.pop_mark()?;
                    self.append(items)?;
                }
                b'a' => {
                    let v = self.pop()?;
                    self.append(vec![v])?;
                }
                b'Q' => {
                    let pid = self.pop()?;
                    let v = self.persistent_load(pid)?;
                    self.push(v)?
                }
                b'R' | 0x81 | 0x92 => {
                    // REDUCE, NEWOBJ: callable, args; NEWOBJ_EX: cls, args, kwargs
                    if op == 0x92 {
                        self.pop()?;
                    }
                    let args = self.pop()?;
                    let callable = self.pop()?;
                    let v = self.reduce(callable, args)?;
                    self.push(v)?
                }
                b'b' => {
                    let state = self.pop()?;
                    match self.top()? {
                        Value::Object(o) => o.borrow_mut().state = Some(state),
                        Value::Dict(_) | Value::Tensor(_) | Value::List(_) => {} // e.g. OrderedDict._metadata
                        _ => return Err(self.err("BUILD on an unsupported value")),
                    }
                }
                b'0' => {
                    self.pop()?;
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'2' => {
                    let v = self.top()?.clone();
                    self.push(v)?
                }
                other => return Err(self.err(format!("unsupported pickle opcode 0x{other:02x}"))),
            }
        }
    }
}
