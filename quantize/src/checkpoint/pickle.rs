//! A pickle interpreter for exactly what a PyTorch state dict needs.
//!
//! It never imports or calls anything: globals are resolved against a fixed
//! whitelist to a [`Global`] tag, and `REDUCE` is interpreted only for those
//! tags (building an empty dict or a tensor *description*). See the
//! [`pytorch`](super::pytorch) module documentation for the supported opcodes.
//!
//! Memory is linear in the input: every opcode pushes at most one small value,
//! strings and tuples are shared (`Rc`) when fetched from the memo, mutable
//! containers live in an arena and are referenced by index (so no reference
//! cycles), and tuple nesting is bounded so that dropping a value cannot
//! overflow the stack.

use std::collections::HashMap;
use std::rc::Rc;

use super::ImportError;

/// Deepest tuple nesting accepted (a state dict nests 3 deep).
const MAX_TUPLE_DEPTH: u8 = 32;
/// Most values on the stack, marks or memo entries.
const MAX_ITEMS: usize = 1 << 22;

/// Element type named by a `torch.*Storage` global.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) enum StorageDtype {
    F32,
    F16,
    BF16,
    I64,
    /// Any other storage class (name kept for the error message).
    Other(Rc<str>),
}

impl StorageDtype {
    fn from_class(name: &str) -> Self {
        match name {
            "FloatStorage" => Self::F32,
            "HalfStorage" => Self::F16,
            "BFloat16Storage" => Self::BF16,
            "LongStorage" => Self::I64,
            other => Self::Other(other.into()),
        }
    }

    /// Bytes per element, for the supported types.
    pub(crate) fn elem_size(&self) -> Option<usize> {
        match self {
            Self::F32 => Some(4),
            Self::F16 | Self::BF16 => Some(2),
            Self::I64 => Some(8),
            Self::Other(_) => None,
        }
    }

    pub(crate) fn name(&self) -> String {
        match self {
            Self::F32 => "float32".into(),
            Self::F16 => "float16".into(),
            Self::BF16 => "bfloat16".into(),
            Self::I64 => "int64".into(),
            Self::Other(n) => format!("torch.{n}"),
        }
    }
}

/// A whitelisted global.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Global {
    OrderedDict,
    RebuildTensorV2,
    RebuildParameter,
    Storage(StorageDtype),
}

/// A storage named by a persistent id: `data/<key>` in the archive.
#[derive(Debug, PartialEq)]
pub(crate) struct StorageRef {
    pub dtype: StorageDtype,
    pub key: Rc<str>,
    /// Elements, as the pickle claims (checked against the record's size).
    pub numel: i64,
}

/// What `_rebuild_tensor_v2` would build: a strided view of a storage.
#[derive(Debug, PartialEq)]
pub(crate) struct TensorRef {
    pub storage: Rc<StorageRef>,
    pub offset: i64,
    pub size: Vec<i64>,
    pub stride: Vec<i64>,
}

#[derive(Clone, Debug)]
pub(crate) enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(#[allow(dead_code)] f64),
    Str(Rc<str>),
    /// Items and nesting depth (1 for a tuple of scalars).
    Tuple(Rc<[Value]>, u8),
    Dict(usize),
    List(usize),
    Global(Global),
    Storage(Rc<StorageRef>),
    Tensor(Rc<TensorRef>),
}

impl Value {
    /// A short description for error messages.
    pub(crate) fn kind(&self) -> &'static str {
        match self {
            Self::None => "None",
            Self::Bool(_) => "a bool",
            Self::Int(_) => "an int",
            Self::Float(_) => "a float",
            Self::Str(_) => "a string",
            Self::Tuple(..) => "a tuple",
            Self::Dict(_) => "a dict",
            Self::List(_) => "a list",
            Self::Global(_) => "a class or function",
            Self::Storage(_) => "a storage",
            Self::Tensor(_) => "a tensor",
        }
    }

    fn depth(&self) -> u8 {
        match self {
            Self::Tuple(_, d) => *d,
            _ => 0,
        }
    }
}

/// Mutable containers, referenced from [`Value`] by index.
#[derive(Debug)]
pub(crate) enum Obj {
    /// Entries in insertion order (later duplicates win, as in Python).
    Dict(Vec<(Value, Value)>),
    List(Vec<Value>),
}

/// The result of running a pickle.
#[derive(Debug)]
pub(crate) struct Unpickled {
    pub root: Value,
    pub objs: Vec<Obj>,
}

/// Whether a module name belongs to user code or `torch.nn`, i.e. a pickled network.
fn is_model_module(module: &str) -> bool {
    // Standard-library and numpy modules: not a network, just not allowed.
    let library = [
        "collections",
        "builtins",
        "__builtin__",
        "copyreg",
        "copy_reg",
        "_codecs",
        "numpy",
        "os",
        "posix",
        "nt",
        "sys",
        "subprocess",
        "shutil",
        "socket",
        "importlib",
        "runpy",
        "pickle",
        "marshal",
        "pty",
        "code",
        "types",
        "operator",
        "functools",
        "io",
        "ctypes",
        "webbrowser",
        "codecs",
    ];
    if module.starts_with("torch.nn.modules") || module == "__main__" {
        return true;
    }
    let root = module.split('.').next().unwrap_or(module);
    root != "torch" && !library.contains(&root)
}

fn resolve_global(module: &str, name: &str) -> Result<Global, ImportError> {
    match (module, name) {
        ("collections", "OrderedDict") => Ok(Global::OrderedDict),
        ("torch._utils", "_rebuild_tensor_v2") => Ok(Global::RebuildTensorV2),
        ("torch._utils", "_rebuild_parameter") => Ok(Global::RebuildParameter),
        ("torch", n) if n.ends_with("Storage") && n.len() > "Storage".len() => {
            Ok(Global::Storage(StorageDtype::from_class(n)))
        }
        _ => {
            let global = format!("{module}.{name}");
            if is_model_module(module) {
                Err(ImportError::FullModel { global })
            } else {
                Err(ImportError::DisallowedGlobal { global })
            }
        }
    }
}

struct Machine<'a> {
    data: &'a [u8],
    pos: usize,
    /// Offset of the opcode being run, for errors.
    op_pos: usize,
    stack: Vec<Value>,
    marks: Vec<usize>,
    memo: HashMap<u32, Value>,
    objs: Vec<Obj>,
}

type R<T> = Result<T, ImportError>;

impl<'a> Machine<'a> {
    fn err<T>(&self, msg: impl Into<String>) -> R<T> {
        Err(ImportError::Pickle {
            offset: self.op_pos,
            msg: msg.into(),
        })
    }

    fn take(&mut self, n: usize) -> R<&'a [u8]> {
        match self.pos.checked_add(n) {
            Some(end) if end <= self.data.len() => {
                let s = &self.data[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            _ => self.err(format!(
                "truncated: the opcode needs {n} more byte(s), {} left",
                self.data.len() - self.pos
            )),
        }
    }

    fn u8(&mut self) -> R<u8> {
        Ok(self.take(1)?[0])
    }

    fn u16(&mut self) -> R<u16> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }

    fn u32(&mut self) -> R<u32> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn line(&mut self) -> R<&'a str> {
        let rest = &self.data[self.pos..];
        let Some(n) = rest.iter().take(1024).position(|&b| b == b'\n') else {
            return self.err("GLOBAL: no newline within 1024 bytes");
        };
        let line = &rest[..n];
        self.pos += n + 1;
        match std::str::from_utf8(line) {
            Ok(s) => Ok(s),
            Err(_) => self.err("GLOBAL: name is not UTF-8"),
        }
    }

    fn string(&mut self, n: usize) -> R<Value> {
        let b = self.take(n)?;
        match std::str::from_utf8(b) {
            Ok(s) => Ok(Value::Str(s.into())),
            Err(_) => self.err("string is not valid UTF-8"),
        }
    }

    fn push(&mut self, v: Value) -> R<()> {
        if self.stack.len() >= MAX_ITEMS {
            return self.err("stack too deep");
        }
        self.stack.push(v);
        Ok(())
    }

    fn pop(&mut self) -> R<Value> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return self.err("stack underflow");
        }
        match self.stack.pop() {
            Some(v) => Ok(v),
            None => self.err("stack underflow"),
        }
    }

    fn top(&self) -> R<&Value> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return self.err("stack underflow");
        }
        match self.stack.last() {
            Some(v) => Ok(v),
            None => self.err("stack underflow"),
        }
    }

    /// Pops everything above the last mark, and the mark.
    fn pop_mark(&mut self) -> R<Vec<Value>> {
        let Some(m) = self.marks.pop() else {
            return self.err("no MARK to pop to");
        };
        Ok(self.stack.split_off(m))
    }

    fn tuple(&self, items: Vec<Value>) -> R<Value> {
        let depth = items.iter().map(Value::depth).max().unwrap_or(0) + 1;
        if depth > MAX_TUPLE_DEPTH {
            return self.err("tuples nested too deeply");
        }
        Ok(Value::Tuple(items.into(), depth))
    }

    fn new_obj(&mut self, o: Obj) -> R<usize> {
        if self.objs.len() >= MAX_ITEMS {
            return self.err("too many containers");
        }
        self.objs.push(o);
        Ok(self.objs.len() - 1)
    }

    fn memo_put(&mut self, idx: u32) -> R<()> {
        let v = self.top()?.clone();
        if self.memo.len() >= MAX_ITEMS && !self.memo.contains_key(&idx) {
            return self.err("memo too large");
        }
        self.memo.insert(idx, v);
        Ok(())
    }

    fn memo_get(&mut self, idx: u32) -> R<()> {
        match self.memo.get(&idx) {
            Some(v) => {
                let v = v.clone();
                self.push(v)
            }
            None => self.err(format!("memo entry {idx} was never stored")),
        }
    }

    fn dict_of(&self, v: &Value, op: &str) -> R<usize> {
        match v {
            Value::Dict(i) => Ok(*i),
            other => self.err(format!("{op} on {}, expected a dict", other.kind())),
        }
    }

    fn set_items(&mut self, d: usize, items: Vec<Value>) -> R<()> {
        if items.len() & 1 != 0 {
            return self.err("SETITEMS with an odd number of items");
        }
        let Some(Obj::Dict(entries)) = self.objs.get_mut(d) else {
            return self.err("SETITEM target is not a dict");
        };
        let mut it = items.into_iter();
        while let (Some(k), Some(v)) = (it.next(), it.next()) {
            entries.push((k, v));
        }
        Ok(())
    }

    fn append(&mut self, target: &Value, items: Vec<Value>) -> R<()> {
        let Value::List(l) = target else {
            return self.err(format!("APPEND on {}, expected a list", target.kind()));
        };
        match self.objs.get_mut(*l) {
            Some(Obj::List(v)) => {
                v.extend(items);
                Ok(())
            }
            _ => self.err("APPEND target is not a list"),
        }
    }

    fn int(&self, v: &Value, what: &str) -> R<i64> {
        match v {
            Value::Int(i) => Ok(*i),
            Value::Bool(b) => Ok(i64::from(*b)),
            other => self.err(format!("{what}: expected an int, found {}", other.kind())),
        }
    }

    fn int_tuple(&self, v: &Value, what: &str) -> R<Vec<i64>> {
        match v {
            Value::Tuple(items, _) => items.iter().map(|i| self.int(i, what)).collect(),
            other => self.err(format!("{what}: expected a tuple, found {}", other.kind())),
        }
    }

    fn reduce(&mut self, f: Value, args: Value) -> R<Value> {
        let Value::Tuple(args, _) = args else {
            return self.err(format!("REDUCE arguments are {}, not a tuple", args.kind()));
        };
        match f {
            Value::Global(Global::OrderedDict) => {
                if !args.is_empty() {
                    return self.err("OrderedDict(...) with arguments is not supported");
                }
                Ok(Value::Dict(self.new_obj(Obj::Dict(Vec::new()))?))
            }
            Value::Global(Global::RebuildTensorV2) => {
                // (storage, storage_offset, size, stride, requires_grad,
                //  backward_hooks[, metadata])
                if !(6..=7).contains(&args.len()) {
                    return self.err(format!(
                        "_rebuild_tensor_v2 with {} arguments, expected 6 or 7",
                        args.len()
                    ));
                }
                let Value::Storage(storage) = &args[0] else {
                    return self.err(format!(
                        "_rebuild_tensor_v2 of {}, expected a storage",
                        args[0].kind()
                    ));
                };
                let offset = self.int(&args[1], "storage offset")?;
                let size = self.int_tuple(&args[2], "tensor size")?;
                let stride = self.int_tuple(&args[3], "tensor stride")?;
                Ok(Value::Tensor(Rc::new(TensorRef {
                    storage: storage.clone(),
                    offset,
                    size,
                    stride,
                })))
            }
            Value::Global(Global::RebuildParameter) => {
                // (data, requires_grad, backward_hooks)
                match args.first() {
                    Some(t @ Value::Tensor(_)) if args.len() == 3 => Ok(t.clone()),
                    _ => self.err("_rebuild_parameter expects (tensor, requires_grad, hooks)"),
                }
            }
            Value::Global(Global::Storage(d)) => self.err(format!(
                "calling storage class {} is not supported",
                d.name()
            )),
            other => self.err(format!("REDUCE of {}, which is not callable", other.kind())),
        }
    }

    fn persistent_load(&mut self, pid: Value) -> R<Value> {
        // ('storage', storage_type, key, location, numel)
        let Value::Tuple(items, _) = &pid else {
            return self.err(format!("persistent id is {}, not a tuple", pid.kind()));
        };
        match &items[..] {
            [Value::Str(tag), Value::Global(Global::Storage(dtype)), Value::Str(key), Value::Str(_location), numel]
                if &**tag == "storage" =>
            {
                let numel = self.int(numel, "storage size")?;
                Ok(Value::Storage(Rc::new(StorageRef {
                    dtype: dtype.clone(),
                    key: key.clone(),
                    numel,
                })))
            }
            _ => {
                self.err("persistent id is not ('storage', torch.<T>Storage, key, location, numel)")
            }
        }
    }

    fn run(mut self) -> R<Unpickled> {
        loop {
            self.op_pos = self.pos;
            let op = self.u8().map_err(|_| ImportError::Pickle {
                offset: self.op_pos,
                msg: "truncated: ended before STOP".into(),
            })?;
            match op {
                // PROTO
                0x80 => {
                    let p = self.u8()?;
                    if p > 5 {
                        return self.err(format!("pickle protocol {p} is unknown"));
                    }
                }
                // FRAME: an 8-byte length; frames are only a buffering hint.
                0x95 => {
                    self.take(8)?;
                }
                b'.' => {
                    let root = self.pop()?;
                    return Ok(Unpickled {
                        root,
                        objs: self.objs,
                    });
                }
                b'(' => {
                    if self.marks.len() >= MAX_ITEMS {
                        return self.err("too many MARKs");
                    }
                    self.marks.push(self.stack.len());
                }
                b'}' => {
                    let d = self.new_obj(Obj::Dict(Vec::new()))?;
                    self.push(Value::Dict(d))?;
                }
                b']' => {
                    let l = self.new_obj(Obj::List(Vec::new()))?;
                    self.push(Value::List(l))?;
                }
                b')' => {
                    let t = self.tuple(Vec::new())?;
                    self.push(t)?;
                }
                b'N' => self.push(Value::None)?,
                0x88 => self.push(Value::Bool(true))?,
                0x89 => self.push(Value::Bool(false))?,
                // BININT1, BININT2, BININT
                b'K' => {
                    let v = self.u8()?;
                    self.push(Value::Int(v.into()))?;
                }
                b'M' => {
                    let v = self.u16()?;
                    self.push(Value::Int(v.into()))?;
                }
                b'J' => {
                    let v = self.u32()? as i32;
                    self.push(Value::Int(v.into()))?;
                }
                // LONG1: little-endian two's complement of n bytes.
                0x8a => {
                    let n = self.u8()? as usize;
                    let b = self.take(n)?;
                    if n > 8 {
                        return self.err(format!("LONG1 of {n} bytes does not fit 64 bits"));
                    }
                    let mut buf = if b.last().is_some_and(|&x| x & 0x80 != 0) {
                        [0xff; 8]
                    } else {
                        [0; 8]
                    };
                    buf[..n].copy_from_slice(b);
                    self.push(Value::Int(i64::from_le_bytes(buf)))?;
                }
                // BINFLOAT: big-endian f64.
                b'G' => {
                    let b = self.take(8)?;
                    let mut a = [0u8; 8];
                    a.copy_from_slice(b);
                    self.push(Value::Float(f64::from_be_bytes(a)))?;
                }
                // BINUNICODE, SHORT_BINUNICODE
                b'X' => {
                    let n = self.u32()? as usize;
                    let s = self.string(n)?;
                    self.push(s)?;
                }
                0x8c => {
                    let n = self.u8()? as usize;
                    let s = self.string(n)?;
                    self.push(s)?;
                }
                // GLOBAL "module\nname\n"
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    let g = resolve_global(module, name)?;
                    self.push(Value::Global(g))?;
                }
                // STACK_GLOBAL
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    let (Value::Str(module), Value::Str(name)) = (module, name) else {
                        return self.err("STACK_GLOBAL of non-strings");
                    };
                    let g = resolve_global(&module, &name)?;
                    self.push(Value::Global(g))?;
                }
                b'Q' => {
                    let pid = self.pop()?;
                    let v = self.persistent_load(pid)?;
                    self.push(v)?;
                }
                b't' => {
                    let items = self.pop_mark()?;
                    let t = self.tuple(items)?;
                    self.push(t)?;
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    let t = self.tuple(items)?;
                    self.push(t)?;
                }
                b'R' => {
                    let args = self.pop()?;
                    let f = self.pop()?;
                    let v = self.reduce(f, args)?;
                    self.push(v)?;
                }
                b'b' => {
                    let state = self.pop()?;
                    let obj = self.top()?;
                    // OrderedDict's state is its __dict__ (the state dict's
                    // `_metadata`): irrelevant for the tensors, dropped.
                    match (obj, &state) {
                        (Value::Dict(_), Value::Dict(_) | Value::None) => {}
                        (o, s) => {
                            return self.err(format!(
                                "BUILD of {} with {} state is not supported",
                                o.kind(),
                                s.kind()
                            ))
                        }
                    }
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    let d = self.dict_of(self.top()?, "SETITEM")?;
                    self.set_items(d, vec![k, v])?;
                }
                b'u' => {
                    let items = self.pop_mark()?;
                    let d = self.dict_of(self.top()?, "SETITEMS")?;
                    self.set_items(d, items)?;
                }
                b'a' => {
                    let v = self.pop()?;
                    let target = self.top()?.clone();
                    self.append(&target, vec![v])?;
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    let target = self.top()?.clone();
                    self.append(&target, items)?;
                }
                // BINPUT, LONG_BINPUT, MEMOIZE
                b'q' => {
                    let i = self.u8()?;
                    self.memo_put(i.into())?;
                }
                b'r' => {
                    let i = self.u32()?;
                    self.memo_put(i)?;
                }
                0x94 => {
                    let i = u32::try_from(self.memo.len()).unwrap_or(u32::MAX);
                    self.memo_put(i)?;
                }
                // BINGET, LONG_BINGET
                b'h' => {
                    let i = self.u8()?;
                    self.memo_get(i.into())?;
                }
                b'j' => {
                    let i = self.u32()?;
                    self.memo_get(i)?;
                }
                other => {
                    return self.err(format!(
                        "opcode 0x{other:02x} is outside the subset a state dict uses"
                    ))
                }
            }
        }
    }
}

/// Runs a pickle stream (never executing anything).
pub(crate) fn unpickle(data: &[u8]) -> Result<Unpickled, ImportError> {
    Machine {
        data,
        pos: 0,
        op_pos: 0,
        stack: Vec::new(),
        marks: Vec::new(),
        memo: HashMap::new(),
        objs: Vec::new(),
    }
    .run()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(p: &[u8]) -> Result<Unpickled, ImportError> {
        unpickle(p)
    }

    #[test]
    fn scalars_and_containers() {
        // {'a': [1, -2, 300, 70000], 'b': ...}
        let mut p = vec![0x80, 2, b'}', b'q', 0, b'(', b'X'];
        p.extend(1u32.to_le_bytes());
        p.extend(b"a]q\x01(K\x01J");
        p.extend((-2i32).to_le_bytes());
        p.extend(b"M\x2c\x01\x8a\x03\x70\x11\x01e");
        p.extend(b"\x8c\x01b\x88NG");
        p.extend(1.5f64.to_be_bytes());
        // 'b': ((True, (None, 1.5, 'xx')), ('xx',)): TUPLE1/2/3, MEMOIZE, BINGET.
        p.extend(b"\x8c\x02xx\x94\x87\x86h\x02\x85\x86u.");
        let u = run(&p).unwrap();
        let Value::Dict(d) = u.root else {
            panic!("{:?}", u.root)
        };
        let Obj::Dict(entries) = &u.objs[d] else {
            panic!()
        };
        assert_eq!(entries.len(), 2);
        let Value::List(l) = entries[0].1 else {
            panic!()
        };
        let Obj::List(items) = &u.objs[l] else {
            panic!()
        };
        let ints: Vec<i64> = items
            .iter()
            .map(|v| match v {
                Value::Int(i) => *i,
                _ => panic!(),
            })
            .collect();
        assert_eq!(ints, [1, -2, 300, 70000]);
    }

    #[test]
    fn long1_sign() {
        let u = run(b"\x8a\x02\x00\xff.").unwrap();
        assert!(matches!(u.root, Value::Int(-256)));
        let u = run(b"\x8a\x00.").unwrap();
        assert!(matches!(u.root, Value::Int(0)));
        assert!(run(b"\x8a\x09\x01\x01\x01\x01\x01\x01\x01\x01\x01.").is_err());
    }

    #[test]
    fn globals_are_whitelisted() {
        let e = run(b"\x80\x02c__main__\nSwinTransformerSys\n)R.").unwrap_err();
        assert!(matches!(e, ImportError::FullModel { .. }), "{e}");
        assert!(e.to_string().contains("state_dict()"), "{e}");
        let e = run(b"cmodels.swin_transformer\nSwinTransformerSys\n.").unwrap_err();
        assert!(matches!(e, ImportError::FullModel { .. }), "{e}");
        let e = run(b"ctorch.nn.modules.linear\nLinear\n.").unwrap_err();
        assert!(matches!(e, ImportError::FullModel { .. }), "{e}");
        let e = run(b"cos\nsystem\n.").unwrap_err();
        assert!(matches!(e, ImportError::DisallowedGlobal { .. }), "{e}");
        let e = run(b"cbuiltins\neval\n.").unwrap_err();
        assert!(matches!(e, ImportError::DisallowedGlobal { .. }), "{e}");
        let e = run(b"\x8c\x08builtins\x8c\x04exec\x93.").unwrap_err();
        assert!(matches!(e, ImportError::DisallowedGlobal { .. }), "{e}");
        assert!(run(b"ccollections\nOrderedDict\n)R.").is_ok());
    }

    #[test]
    fn malformed_inputs_are_errors() {
        for p in [
            &b""[..],
            b"\x80",
            b"\x80\x02",
            b"X\xff\xff\xff\xff",
            b"s.",
            b"(u.",
            b"t.",
            b"h\x05.",
            b"K\x01K\x02R.",
            b"\xff",
            b"N)b.",
            b"(K\x01(K\x02K\x03u.",
            b"X\x02\x00\x00\x00\xc3\x28.",
            b"(.",
            b"N\x85Q.",
        ] {
            assert!(run(p).is_err(), "{p:?}");
        }
    }

    #[test]
    fn deep_tuples_are_refused_not_overflowed() {
        let mut p = vec![b')'];
        p.extend(std::iter::repeat_n(0x85u8, 100_000));
        p.push(b'.');
        assert!(run(&p).is_err());
    }

    #[test]
    fn mark_is_a_floor() {
        // MARK then SETITEM must not reach below the mark.
        assert!(run(b"}K\x01(K\x02s.").is_err());
    }
}
