//! The values an unpickled checkpoint is made of, and the guards on their graph: [`check_graph`] (acyclic, at
//! most [`MAX_DEPTH`] containers deep) and an iterative drop, so that no walk and no drop recurses per level.

use crate::{Error, Result};
use std::cell::RefCell;
use std::collections::{HashMap, HashSet};
use std::path::Path;
use std::rc::Rc;

/// Deepest container nesting accepted (a state dict is 3–4 levels deep; Lightning's checkpoint dicts under 10).
pub const MAX_DEPTH: usize = 1000;

pub type Shared<T> = Rc<RefCell<T>>;

/// A pickled value. Containers are shared so that memo references see later mutation, as in Python.
#[derive(Clone)]
pub enum Value {
    Mark,
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(Rc<str>),
    /// A bytes object: only its length is kept (posemble reads no raw bytes from the pickle).
    Bytes(usize),
    Tuple(Rc<Seq>),
    List(Shared<Seq>),
    Dict(Shared<Pairs>),
    Global(Rc<(String, String)>),
    /// An instance of an unknown class: its dict-like items (OrderedDict, AttributeDict) and its BUILD state.
    Object(Shared<Object>),
    Storage(Rc<StorageRef>),
    Tensor(Rc<TensorRef>),
}

/// Items of a tuple or list; dropped without recursion.
#[derive(Default)]
pub struct Seq(pub Vec<Value>);

/// Entries of a dict or object; dropped without recursion.
#[derive(Default)]
pub struct Pairs(pub Vec<(Value, Value)>);

/// An instance of a class posemble does not know.
pub struct Object {
    /// The class (module, name).
    pub class: Rc<(String, String)>,
    /// SETITEMS entries (OrderedDict, AttributeDict).
    pub items: Pairs,
    /// BUILD's state.
    pub state: Option<Value>,
}

/// `('storage', <XStorage>, key, location, numel)`: storage `data/<key>` in the archive.
#[derive(Debug)]
pub struct StorageRef {
    pub key: String,
    pub dtype: &'static str,
    pub numel: usize,
}

/// `_rebuild_tensor_v2(storage, offset, size, stride, …)` as read; bounds are checked when it is materialised.
#[derive(Debug)]
pub struct TensorRef {
    pub storage: Rc<StorageRef>,
    pub offset: usize,
    pub size: Vec<usize>,
    pub stride: Vec<usize>,
}

/// Frees `work` and everything only it holds, breadth-first: a container whose last reference this is gives its
/// items to the work list before it is dropped, so no drop recurses.
pub(super) fn teardown(mut work: Vec<Value>) {
    while let Some(v) = work.pop() {
        match v {
            Value::Tuple(rc) => {
                if let Ok(mut s) = Rc::try_unwrap(rc) {
                    work.append(&mut s.0);
                }
            }
            Value::List(rc) => {
                if let Ok(c) = Rc::try_unwrap(rc) {
                    work.append(&mut c.into_inner().0);
                }
            }
            Value::Dict(rc) => {
                if let Ok(c) = Rc::try_unwrap(rc) {
                    work.extend(std::mem::take(&mut c.into_inner().0).into_iter().flat_map(|(k, v)| [k, v]));
                }
            }
            Value::Object(rc) => {
                if let Ok(c) = Rc::try_unwrap(rc) {
                    let mut o = c.into_inner();
                    work.extend(std::mem::take(&mut o.items.0).into_iter().flat_map(|(k, v)| [k, v]));
                    work.extend(o.state.take());
                }
            }
            _ => {}
        }
    }
}

impl Drop for Seq {
    fn drop(&mut self) {
        if !self.0.is_empty() {
            teardown(std::mem::take(&mut self.0));
        }
    }
}

impl Drop for Pairs {
    fn drop(&mut self) {
        if !self.0.is_empty() {
            teardown(std::mem::take(&mut self.0).into_iter().flat_map(|(k, v)| [k, v]).collect());
        }
    }
}

impl Drop for Object {
    fn drop(&mut self) {
        if let Some(s) = self.state.take() {
            teardown(vec![s]);
        }
    }
}

impl Value {
    /// A one-line description for error messages (never the whole value: it may be huge or cyclic).
    pub fn describe(&self) -> String {
        match self {
            Value::Mark => "MARK".into(),
            Value::None => "None".into(),
            Value::Bool(b) => format!("bool {b}"),
            Value::Int(i) => format!("int {i}"),
            Value::Float(f) => format!("float {f}"),
            Value::Str(s) => {
                let head: String = s.chars().take(60).collect();
                if head.len() < s.len() {
                    format!("str {head:?}…")
                } else {
                    format!("str {head:?}")
                }
            }
            Value::Bytes(n) => format!("{n} bytes"),
            Value::Tuple(t) => format!("tuple of {}", t.0.len()),
            Value::List(l) => format!("list of {}", l.borrow().0.len()),
            Value::Dict(d) => format!("dict of {}", d.borrow().0.len()),
            Value::Global(g) => format!("global {}.{}", short(&g.0), short(&g.1)),
            Value::Object(o) => {
                let o = o.borrow();
                format!("{}.{} object", short(&o.class.0), short(&o.class.1))
            }
            Value::Storage(s) => format!("storage data/{}", short(&s.key)),
            Value::Tensor(t) => format!("tensor of size {:?}", t.size),
        }
    }

    /// The address identifying a container (for cycle and depth checks), with its direct children.
    fn container(&self) -> Option<(usize, Vec<Value>)> {
        let pairs = |p: &Pairs| p.0.iter().flat_map(|(k, v)| [k.clone(), v.clone()]).collect::<Vec<_>>();
        match self {
            Value::Tuple(t) => Some((Rc::as_ptr(t) as *const u8 as usize, t.0.clone())),
            Value::List(l) => Some((Rc::as_ptr(l) as *const u8 as usize, l.borrow().0.clone())),
            Value::Dict(d) => Some((Rc::as_ptr(d) as *const u8 as usize, pairs(&d.borrow()))),
            Value::Object(o) => {
                let b = o.borrow();
                let mut kids = pairs(&b.items);
                kids.extend(b.state.clone());
                Some((Rc::as_ptr(o) as *const u8 as usize, kids))
            }
            _ => None,
        }
    }
}

pub(super) fn short(s: &str) -> String {
    s.chars().take(60).collect()
}

/// Checks that the graph under `root` has no cycle and no path through more than [`MAX_DEPTH`] containers, by an
/// iterative depth-first walk that visits each shared container once (its height is remembered).
pub(super) fn check_graph(root: &Value, path: &Path) -> Result<()> {
    struct Frame {
        ptr: usize,
        kids: Vec<Value>,
        next: usize,
        height: usize,
    }
    let deep = || {
        Error::parse(path, "data.pkl", format!("containers nested deeper than {MAX_DEPTH} levels (limit MAX_DEPTH)"))
    };
    let Some((ptr, kids)) = root.container() else { return Ok(()) };
    let mut done: HashMap<usize, usize> = HashMap::new();
    let mut on_path: HashSet<usize> = HashSet::from([ptr]);
    let mut stack = vec![Frame { ptr, kids, next: 0, height: 1 }];
    while let Some(top) = stack.last_mut() {
        if top.next < top.kids.len() {
            let kid = top.kids[top.next].clone();
            top.next += 1;
            let Some((kp, kk)) = kid.container() else { continue };
            if on_path.contains(&kp) {
                return Err(Error::parse(
                    path,
                    "data.pkl",
                    format!("cyclic reference: a {} contains itself (through the memo)", kid.describe()),
                ));
            }
            if let Some(&h) = done.get(&kp) {
                top.height = top.height.max(h + 1);
                if stack.len() + h > MAX_DEPTH {
                    return Err(deep());
                }
                continue;
            }
            if stack.len() >= MAX_DEPTH {
                return Err(deep());
            }
            on_path.insert(kp);
            stack.push(Frame { ptr: kp, kids: kk, next: 0, height: 1 });
        } else if let Some(f) = stack.pop() {
            on_path.remove(&f.ptr);
            done.insert(f.ptr, f.height);
            if let Some(parent) = stack.last_mut() {
                parent.height = parent.height.max(f.height + 1);
            }
        }
    }
    Ok(())
}
