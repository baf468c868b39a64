//! A restricted, data-only unpickler for MANO model files.
//!
//! It interprets the pickle opcode stream as a stack machine that only ever builds *data*: `GLOBAL`,
//! `REDUCE`, `NEWOBJ` and `BUILD` record the class name, the arguments and the state of an object in an
//! opaque [`Value::Object`]; nothing named in the file is ever looked up or called. Afterwards
//! [`to_ndarray`] recognises exactly these shapes of data:
//!
//! * numpy arrays (`numpy.core.multiarray._reconstruct` / `numpy._core.multiarray._reconstruct` with a
//!   `numpy.dtype` object and the raw bytes in the state tuple),
//! * scipy CSC/CSR sparse matrices (`scipy.sparse.csc.csc_matrix`, `scipy.sparse._csc.csc_matrix`, … with
//!   `data`/`indices`/`indptr`/`_shape` in the state dict), densified,
//! * plain Python numbers, strings and (nested) lists/tuples of numbers,
//! * Python-3 protocol-2 byte strings (`_codecs.encode(text, 'latin1')`), decoded without calling anything.
//!
//! A `chumpy` object is reported as such so that the model loader can tell the user how to convert the file.
//! Python-2 `str` values (`SHORT_BINSTRING`/`BINSTRING`) are kept as bytes and decoded as latin1, which is what
//! `pickle.load(f, encoding='latin1')` does.

use std::cell::RefCell;
use std::collections::HashMap;
use std::rc::Rc;

use crate::npz::{NdArray, NdData, decode_raw, fortran_to_c, parse_dtype};

/// An opaque object built by `REDUCE`, `NEWOBJ` or `BUILD`.
#[derive(Debug)]
pub struct Object {
    /// `module.name` of the class or callable.
    pub class: String,
    /// The arguments it was built with.
    pub args: Vec<Value>,
    /// The state set by `BUILD`, if any.
    pub state: Option<Value>,
}

/// A value of the unpickled data model.
#[derive(Debug, Clone)]
pub enum Value {
    /// `None`.
    None,
    /// `True` / `False`.
    Bool(bool),
    /// An integer.
    Int(i64),
    /// A float.
    Float(f64),
    /// A unicode string.
    Str(Rc<str>),
    /// A byte string (Python 2 `str` or Python 3 `bytes`).
    Bytes(Rc<[u8]>),
    /// A tuple.
    Tuple(Rc<Vec<Value>>),
    /// A list (mutable while unpickling).
    List(Rc<RefCell<Vec<Value>>>),
    /// A dict, as ordered key/value pairs (mutable while unpickling).
    Dict(Rc<RefCell<Vec<(Value, Value)>>>),
    /// A class or function reference, `module.name` (never resolved).
    Global(Rc<str>),
    /// An object built from a global (never executed).
    Object(Rc<RefCell<Object>>),
    /// The MARK sentinel on the stack.
    Mark,
}

impl Value {
    /// The value as text if it is a string or byte string (bytes decoded as latin1).
    pub fn as_text(&self) -> Option<String> {
        match self {
            Value::Str(s) => Some(s.to_string()),
            Value::Bytes(b) => Some(b.iter().map(|&c| char::from(c)).collect()),
            _ => None,
        }
    }

    /// The class name if the value is an object.
    pub fn class_name(&self) -> Option<String> {
        match self {
            Value::Object(o) => Some(o.borrow().class.clone()),
            Value::Global(g) => Some(g.to_string()),
            _ => None,
        }
    }

    /// Whether the value is a chumpy object (or contains one at the top level of its class name).
    pub fn is_chumpy(&self) -> bool {
        self.class_name().is_some_and(|c| c.starts_with("chumpy"))
    }

    fn type_name(&self) -> String {
        match self {
            Value::None => "None".into(),
            Value::Bool(_) => "bool".into(),
            Value::Int(_) => "int".into(),
            Value::Float(_) => "float".into(),
            Value::Str(_) => "str".into(),
            Value::Bytes(_) => "bytes".into(),
            Value::Tuple(_) => "tuple".into(),
            Value::List(_) => "list".into(),
            Value::Dict(_) => "dict".into(),
            Value::Global(g) => format!("global {g}"),
            Value::Object(o) => format!("object {}", o.borrow().class),
            Value::Mark => "mark".into(),
        }
    }
}

/// An unpickling failure: byte offset and reason.
#[derive(Debug, Clone, PartialEq)]
pub struct PickleError {
    /// Offset of the opcode that failed.
    pub offset: usize,
    /// What went wrong.
    pub reason: String,
}

struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self.pos.checked_add(n).ok_or("length overflow")?;
        let s = self.data.get(self.pos..end).ok_or("file is truncated")?;
        self.pos = end;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, String> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self) -> Result<u32, String> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn i32(&mut self) -> Result<i32, String> {
        let b = self.take(4)?;
        Ok(i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self) -> Result<u64, String> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }
    fn line(&mut self) -> Result<&'a [u8], String> {
        let rest = self.data.get(self.pos..).ok_or("file is truncated")?;
        let n = rest.iter().position(|&b| b == b'\n').ok_or("file is truncated (unterminated line)")?;
        let s = &rest[..n];
        self.pos += n + 1;
        Ok(s)
    }
    fn len_usize(&mut self, v: u64) -> Result<usize, String> {
        let n = usize::try_from(v).map_err(|_| "length too large")?;
        if n > self.data.len().saturating_sub(self.pos) {
            return Err("file is truncated".to_string());
        }
        Ok(n)
    }
}

fn latin1(bytes: &[u8]) -> String {
    bytes.iter().map(|&c| char::from(c)).collect()
}

/// Deepest nesting of containers (tuples, lists, dicts, objects) an unpickled value may have: deeper
/// values (or cyclic ones) are refused, so nothing that walks or drops them recursively can overflow.
pub const MAX_NESTING: usize = 256;
/// Most container visits while checking the nesting (shared sub-values are visited once per path).
const MAX_VISITS: usize = 10_000_000;

/// Unpickles `data` into a [`Value`] without executing anything. The result nests at most
/// [`MAX_NESTING`] containers deep and has no cycles; intermediate values are released without recursion,
/// whatever the file holds.
pub fn unpickle(data: &[u8]) -> Result<Value, PickleError> {
    let mut stack: Vec<Value> = Vec::new();
    let mut memo: HashMap<u64, Value> = HashMap::new();
    let result = run_unpickle(data, &mut stack, &mut memo).and_then(|v| match check_nesting(&v) {
        Ok(()) => Ok(v),
        Err(reason) => {
            dismantle(vec![v]);
            Err(PickleError { offset: data.len(), reason })
        }
    });
    let mut rest: Vec<Value> = std::mem::take(&mut stack);
    rest.extend(memo.drain().map(|(_, v)| v));
    dismantle(rest);
    result
}

/// Children of a container value (clones of the `Rc`s), empty for scalars.
fn children(v: &Value) -> Vec<Value> {
    match v {
        Value::Tuple(t) => t.as_ref().clone(),
        Value::List(l) => l.borrow().clone(),
        Value::Dict(d) => d.borrow().iter().flat_map(|(k, v)| [k.clone(), v.clone()]).collect(),
        Value::Object(o) => {
            let o = o.borrow();
            o.args.iter().cloned().chain(o.state.clone()).collect()
        }
        _ => Vec::new(),
    }
}

fn is_container(v: &Value) -> bool {
    matches!(v, Value::Tuple(_) | Value::List(_) | Value::Dict(_) | Value::Object(_))
}

/// Iteratively checks that `v` nests at most [`MAX_NESTING`] containers deep (a cycle never ends, so it
/// fails too).
fn check_nesting(v: &Value) -> Result<(), String> {
    let mut work: Vec<(Value, usize)> = vec![(v.clone(), 1)];
    let mut visits = 0usize;
    while let Some((x, depth)) = work.pop() {
        visits += 1;
        if visits > MAX_VISITS {
            return Err(format!("more than {MAX_VISITS} nested containers"));
        }
        for c in children(&x).into_iter().filter(is_container) {
            if depth + 1 > MAX_NESTING {
                return Err(format!("containers nested deeper than {MAX_NESTING} (or a cycle)"));
            }
            work.push((c, depth + 1));
        }
    }
    Ok(())
}

/// Drops values without recursing: the contents of every container this holds the last reference to
/// are moved onto a work list first. (Shared containers are only released, and cycles leak.)
fn dismantle(mut work: Vec<Value>) {
    while let Some(v) = work.pop() {
        match v {
            Value::Tuple(t) => {
                if let Ok(items) = Rc::try_unwrap(t) {
                    work.extend(items);
                }
            }
            Value::List(l) => {
                if let Ok(cell) = Rc::try_unwrap(l) {
                    work.extend(cell.into_inner());
                }
            }
            Value::Dict(d) => {
                if let Ok(cell) = Rc::try_unwrap(d) {
                    for (k, v) in cell.into_inner() {
                        work.push(k);
                        work.push(v);
                    }
                }
            }
            Value::Object(o) => {
                if let Ok(cell) = Rc::try_unwrap(o) {
                    let o = cell.into_inner();
                    work.extend(o.args);
                    work.extend(o.state);
                }
            }
            _ => {}
        }
    }
}

fn run_unpickle(data: &[u8], stack: &mut Vec<Value>, memo: &mut HashMap<u64, Value>) -> Result<Value, PickleError> {
    let mut r = Reader { data, pos: 0 };
    loop {
        let offset = r.pos;
        let fail = |reason: String| PickleError { offset, reason };
        let op = r.u8().map_err(fail)?;
        step(op, &mut r, stack, memo).map_err(fail)?;
        if op == b'.' {
            return match (stack.pop(), stack.is_empty()) {
                (Some(v), true) => Ok(v),
                _ => Err(PickleError { offset, reason: "STOP with an unbalanced stack".into() }),
            };
        }
    }
}

fn pop(stack: &mut Vec<Value>) -> Result<Value, String> {
    match stack.pop() {
        Some(Value::Mark) | None => Err("stack underflow".to_string()),
        Some(v) => Ok(v),
    }
}

fn pop_mark(stack: &mut Vec<Value>) -> Result<Vec<Value>, String> {
    let k = stack.iter().rposition(|v| matches!(v, Value::Mark)).ok_or("no MARK on the stack")?;
    let items = stack.split_off(k + 1);
    stack.pop();
    Ok(items)
}

fn top(stack: &[Value]) -> Result<&Value, String> {
    match stack.last() {
        Some(Value::Mark) | None => Err("stack underflow".to_string()),
        Some(v) => Ok(v),
    }
}

fn push_items(target: &Value, items: Vec<Value>) -> Result<(), String> {
    match target {
        Value::List(l) => {
            l.borrow_mut().extend(items);
            Ok(())
        }
        other => Err(format!("APPEND(S) to a {}", other.type_name())),
    }
}

fn set_items(target: &Value, items: Vec<Value>) -> Result<(), String> {
    if !items.len().is_multiple_of(2) {
        return Err("SETITEMS with an odd number of items".into());
    }
    match target {
        Value::Dict(d) => {
            let mut d = d.borrow_mut();
            let mut it = items.into_iter();
            while let (Some(k), Some(v)) = (it.next(), it.next()) {
                d.push((k, v));
            }
            Ok(())
        }
        other => Err(format!("SETITEM(S) on a {}", other.type_name())),
    }
}

/// Builds an object from a callable and its arguments, recognising the one pure function we emulate.
fn reduce(callable: Value, args: Value) -> Result<Value, String> {
    let args = match args {
        Value::Tuple(t) => t.as_ref().clone(),
        other => return Err(format!("REDUCE arguments are a {}, not a tuple", other.type_name())),
    };
    let class = match &callable {
        Value::Global(g) => g.to_string(),
        other => return Err(format!("REDUCE on a {}", other.type_name())),
    };
    if class == "_codecs.encode" {
        // Python 3 writes protocol-2 `bytes` as `_codecs.encode(text, 'latin1')`.
        let text = args.first().and_then(Value::as_text).ok_or("_codecs.encode without text")?;
        let encoding = args.get(1).and_then(Value::as_text).unwrap_or_else(|| "utf-8".into());
        let bytes: Vec<u8> = if encoding.eq_ignore_ascii_case("latin1") || encoding.eq_ignore_ascii_case("latin-1") {
            text.chars().map(|c| u8::try_from(u32::from(c)).map_err(|_| "non-latin1 text")).collect::<Result<_, _>>()?
        } else {
            text.into_bytes()
        };
        return Ok(Value::Bytes(bytes.into()));
    }
    Ok(Value::Object(Rc::new(RefCell::new(Object { class, args, state: None }))))
}

fn step(op: u8, r: &mut Reader<'_>, stack: &mut Vec<Value>, memo: &mut HashMap<u64, Value>) -> Result<(), String> {
    match op {
        0x80 => {
            let proto = r.u8()?;
            if proto > 5 {
                return Err(format!("unsupported pickle protocol {proto}"));
            }
        }
        0x95 => {
            r.u64()?; // FRAME length: frames are only a hint for buffered readers.
        }
        b'.' => {}
        b'(' => stack.push(Value::Mark),
        b'0' => {
            stack.pop().ok_or("stack underflow")?;
        }
        b'1' => {
            pop_mark(stack)?;
        }
        b'2' => {
            let v = top(stack)?.clone();
            stack.push(v);
        }
        b'N' => stack.push(Value::None),
        0x88 => stack.push(Value::Bool(true)),
        0x89 => stack.push(Value::Bool(false)),
        b'J' => {
            let v = r.i32()?;
            stack.push(Value::Int(i64::from(v)));
        }
        b'K' => {
            let v = r.u8()?;
            stack.push(Value::Int(i64::from(v)));
        }
        b'M' => {
            let v = r.u16()?;
            stack.push(Value::Int(i64::from(v)));
        }
        0x8a => {
            let n = usize::from(r.u8()?);
            let b = r.take(n)?;
            if n > 8 {
                return Err("LONG1 wider than 64 bits".into());
            }
            let mut v: i64 = 0;
            for (i, &byte) in b.iter().enumerate() {
                v |= i64::from(byte) << (8 * i);
            }
            if n > 0 && n < 8 && b[n - 1] & 0x80 != 0 {
                v -= 1i64 << (8 * n);
            }
            stack.push(Value::Int(v));
        }
        b'I' => {
            let line = latin1(r.line()?);
            let v = match line.as_str() {
                "00" => Value::Bool(false),
                "01" => Value::Bool(true),
                s => Value::Int(s.parse().map_err(|_| format!("bad INT `{s}`"))?),
            };
            stack.push(v);
        }
        b'G' => {
            let b = r.take(8)?;
            let mut a = [0u8; 8];
            a.copy_from_slice(b);
            stack.push(Value::Float(f64::from_be_bytes(a)));
        }
        b'U' => {
            let n = usize::from(r.u8()?);
            stack.push(Value::Bytes(r.take(n)?.into()));
        }
        b'T' => {
            let n = r.i32()?;
            let n = r.len_usize(u64::try_from(n).map_err(|_| "negative BINSTRING length")?)?;
            stack.push(Value::Bytes(r.take(n)?.into()));
        }
        b'C' => {
            let n = usize::from(r.u8()?);
            stack.push(Value::Bytes(r.take(n)?.into()));
        }
        b'B' => {
            let n = u64::from(r.u32()?);
            let n = r.len_usize(n)?;
            stack.push(Value::Bytes(r.take(n)?.into()));
        }
        0x8e => {
            let n = r.u64()?;
            let n = r.len_usize(n)?;
            stack.push(Value::Bytes(r.take(n)?.into()));
        }
        0x8c => {
            let n = usize::from(r.u8()?);
            let s = std::str::from_utf8(r.take(n)?).map_err(|_| "invalid UTF-8")?;
            stack.push(Value::Str(s.into()));
        }
        b'X' => {
            let n = u64::from(r.u32()?);
            let n = r.len_usize(n)?;
            let s = std::str::from_utf8(r.take(n)?).map_err(|_| "invalid UTF-8")?;
            stack.push(Value::Str(s.into()));
        }
        0x8d => {
            let n = r.u64()?;
            let n = r.len_usize(n)?;
            let s = std::str::from_utf8(r.take(n)?).map_err(|_| "invalid UTF-8")?;
            stack.push(Value::Str(s.into()));
        }
        b')' => stack.push(Value::Tuple(Rc::new(Vec::new()))),
        b't' => {
            let items = pop_mark(stack)?;
            stack.push(Value::Tuple(Rc::new(items)));
        }
        0x85 => {
            let a = pop(stack)?;
            stack.push(Value::Tuple(Rc::new(vec![a])));
        }
        0x86 => {
            let b = pop(stack)?;
            let a = pop(stack)?;
            stack.push(Value::Tuple(Rc::new(vec![a, b])));
        }
        0x87 => {
            let c = pop(stack)?;
            let b = pop(stack)?;
            let a = pop(stack)?;
            stack.push(Value::Tuple(Rc::new(vec![a, b, c])));
        }
        b']' => stack.push(Value::List(Rc::new(RefCell::new(Vec::new())))),
        b'l' => {
            let items = pop_mark(stack)?;
            stack.push(Value::List(Rc::new(RefCell::new(items))));
        }
        b'a' => {
            let v = pop(stack)?;
            push_items(top(stack)?, vec![v])?;
        }
        b'e' => {
            let items = pop_mark(stack)?;
            push_items(top(stack)?, items)?;
        }
        b'}' => stack.push(Value::Dict(Rc::new(RefCell::new(Vec::new())))),
        b'd' => {
            let items = pop_mark(stack)?;
            let d = Value::Dict(Rc::new(RefCell::new(Vec::new())));
            set_items(&d, items)?;
            stack.push(d);
        }
        b's' => {
            let v = pop(stack)?;
            let k = pop(stack)?;
            set_items(top(stack)?, vec![k, v])?;
        }
        b'u' => {
            let items = pop_mark(stack)?;
            set_items(top(stack)?, items)?;
        }
        b'c' => {
            let module = latin1(r.line()?);
            let name = latin1(r.line()?);
            stack.push(Value::Global(format!("{module}.{name}").into()));
        }
        0x93 => {
            let name = pop(stack)?.as_text().ok_or("STACK_GLOBAL name is not a string")?;
            let module = pop(stack)?.as_text().ok_or("STACK_GLOBAL module is not a string")?;
            stack.push(Value::Global(format!("{module}.{name}").into()));
        }
        b'R' => {
            let args = pop(stack)?;
            let callable = pop(stack)?;
            stack.push(reduce(callable, args)?);
        }
        0x81 => {
            let args = pop(stack)?;
            let cls = pop(stack)?;
            stack.push(reduce(cls, args)?);
        }
        0x92 => {
            let _kwargs = pop(stack)?;
            let args = pop(stack)?;
            let cls = pop(stack)?;
            stack.push(reduce(cls, args)?);
        }
        b'b' => {
            let state = pop(stack)?;
            match top(stack)? {
                Value::Object(o) => o.borrow_mut().state = Some(state),
                other => return Err(format!("BUILD on a {}", other.type_name())),
            }
        }
        b'q' => {
            let k = u64::from(r.u8()?);
            memo.insert(k, top(stack)?.clone());
        }
        b'r' => {
            let k = u64::from(r.u32()?);
            memo.insert(k, top(stack)?.clone());
        }
        0x94 => {
            let k = memo.len() as u64;
            memo.insert(k, top(stack)?.clone());
        }
        b'p' => {
            let line = latin1(r.line()?);
            let k: u64 = line.parse().map_err(|_| format!("bad PUT `{line}`"))?;
            memo.insert(k, top(stack)?.clone());
        }
        b'h' => {
            let k = u64::from(r.u8()?);
            stack.push(memo.get(&k).cloned().ok_or(format!("memo {k} is not set"))?);
        }
        b'j' => {
            let k = u64::from(r.u32()?);
            stack.push(memo.get(&k).cloned().ok_or(format!("memo {k} is not set"))?);
        }
        b'g' => {
            let line = latin1(r.line()?);
            let k: u64 = line.parse().map_err(|_| format!("bad GET `{line}`"))?;
            stack.push(memo.get(&k).cloned().ok_or(format!("memo {k} is not set"))?);
        }
        other => return Err(format!("unsupported pickle opcode 0x{other:02x}")),
    }
    Ok(())
}

/// Returns the entries of a top-level dict with text keys.
pub fn dict_entries(value: &Value) -> Result<Vec<(String, Value)>, String> {
    match value {
        Value::Dict(d) => {
            d.borrow().iter().map(|(k, v)| Ok((k.as_text().ok_or("a dict key is not a string")?, v.clone()))).collect()
        }
        other => Err(format!("the pickle holds a {}, not a dict", other.type_name())),
    }
}

fn as_usize_list(v: &Value) -> Result<Vec<usize>, String> {
    let items: Vec<Value> = match v {
        Value::Tuple(t) => t.as_ref().clone(),
        Value::List(l) => l.borrow().clone(),
        Value::Int(_) => vec![v.clone()],
        other => return Err(format!("expected a shape tuple, found a {}", other.type_name())),
    };
    items
        .iter()
        .map(|x| match x {
            Value::Int(i) => usize::try_from(*i).map_err(|_| "negative dimension".to_string()),
            other => Err(format!("shape entry is a {}", other.type_name())),
        })
        .collect()
}

fn numeric(v: &Value, what: &str) -> Result<Vec<f64>, String> {
    match to_ndarray_at(v, 0)?.data {
        NdData::Numeric(x) => Ok(x),
        NdData::Text(_) => Err(format!("{what} is text, not numbers")),
    }
}

/// Deepest list nesting accepted (guards the recursion against crafted files).
const MAX_DEPTH: usize = 32;

/// Interprets a value as an n-dimensional array (see the module docs for what is recognised).
pub fn to_ndarray(v: &Value) -> Result<NdArray, String> {
    to_ndarray_at(v, 0)
}

fn to_ndarray_at(v: &Value, depth: usize) -> Result<NdArray, String> {
    if depth > MAX_DEPTH {
        return Err(format!("lists nested deeper than {MAX_DEPTH}"));
    }
    match v {
        Value::Int(i) => Ok(NdArray { shape: vec![], data: NdData::Numeric(vec![*i as f64]) }),
        Value::Float(x) => Ok(NdArray { shape: vec![], data: NdData::Numeric(vec![*x]) }),
        Value::Bool(b) => Ok(NdArray { shape: vec![], data: NdData::Numeric(vec![f64::from(u8::from(*b))]) }),
        Value::Str(_) | Value::Bytes(_) => {
            Ok(NdArray { shape: vec![], data: NdData::Text(vec![v.as_text().unwrap_or_default()]) })
        }
        Value::List(_) | Value::Tuple(_) => {
            let items: Vec<Value> = match v {
                Value::List(l) => l.borrow().clone(),
                Value::Tuple(t) => t.as_ref().clone(),
                _ => Vec::new(),
            };
            let mut shape_inner: Option<Vec<usize>> = None;
            let mut data = Vec::new();
            for it in &items {
                let a = to_ndarray_at(it, depth + 1)?;
                match &shape_inner {
                    None => shape_inner = Some(a.shape.clone()),
                    Some(s) if *s != a.shape => return Err("ragged nested list".into()),
                    Some(_) => {}
                }
                match a.data {
                    NdData::Numeric(x) => data.extend(x),
                    NdData::Text(_) => return Err("list of strings".into()),
                }
            }
            let mut shape = vec![items.len()];
            shape.extend(shape_inner.unwrap_or_default());
            Ok(NdArray { shape, data: NdData::Numeric(data) })
        }
        Value::Object(o) => {
            let o = o.borrow();
            let class = o.class.as_str();
            if class.ends_with("multiarray._reconstruct") && class.starts_with("numpy") {
                ndarray_from_state(o.state.as_ref().ok_or("numpy array without state")?)
            } else if class.starts_with("scipy.sparse")
                && (class.ends_with("csc_matrix") || class.ends_with("csr_matrix"))
                || class.ends_with("csc_array")
                || class.ends_with("csr_array")
            {
                sparse_from_state(class, o.state.as_ref().ok_or("sparse matrix without state")?)
            } else if class.starts_with("chumpy") {
                Err("chumpy object".into())
            } else {
                Err(format!("unsupported object of class `{class}`"))
            }
        }
        other => Err(format!("cannot read a {} as an array", other.type_name())),
    }
}

fn ndarray_from_state(state: &Value) -> Result<NdArray, String> {
    let Value::Tuple(t) = state else {
        return Err("numpy array state is not a tuple".into());
    };
    // (version, shape, dtype, is_fortran, rawdata)
    let (shape_v, dtype_v, fortran_v, raw_v) = match t.len() {
        5 => (&t[1], &t[2], &t[3], &t[4]),
        4 => (&t[0], &t[1], &t[2], &t[3]),
        n => return Err(format!("numpy array state has {n} entries")),
    };
    let shape = as_usize_list(shape_v)?;
    let Value::Object(d) = dtype_v else {
        return Err("numpy array dtype is not a dtype object".into());
    };
    let d = d.borrow();
    if !d.class.ends_with(".dtype") {
        return Err(format!("numpy array dtype is a `{}`", d.class));
    }
    let descr = d.args.first().and_then(Value::as_text).ok_or("dtype without a type string")?;
    let order = match &d.state {
        Some(Value::Tuple(s)) => s.get(1).and_then(Value::as_text).unwrap_or_else(|| "|".into()),
        _ => "|".into(),
    };
    let descr = if order == "<" || order == ">" { format!("{order}{descr}") } else { descr };
    let dtype = parse_dtype(&descr)?;
    let fortran = matches!(fortran_v, Value::Bool(true) | Value::Int(1));
    let raw = match raw_v {
        Value::Bytes(b) => b.clone(),
        Value::Str(s) => s.chars().map(|c| u8::try_from(u32::from(c)).unwrap_or(0)).collect::<Vec<u8>>().into(),
        Value::List(_) => return Err("object array (pickled as a list); save it with a numeric dtype".into()),
        other => return Err(format!("numpy array data is a {}", other.type_name())),
    };
    let count: usize = shape.iter().try_fold(1usize, |a, &x| a.checked_mul(x)).ok_or("shape overflows")?;
    let data = decode_raw(dtype, count, &raw)?;
    let data = if fortran {
        match data {
            NdData::Numeric(v) => NdData::Numeric(fortran_to_c(&shape, &v)),
            NdData::Text(v) => NdData::Text(fortran_to_c(&shape, &v)),
        }
    } else {
        data
    };
    Ok(NdArray { shape, data })
}

fn sparse_from_state(class: &str, state: &Value) -> Result<NdArray, String> {
    let entries = dict_entries(state)?;
    let get = |k: &str| entries.iter().find(|(n, _)| n == k).map(|(_, v)| v.clone());
    let shape = as_usize_list(&get("_shape").or_else(|| get("shape")).ok_or("sparse matrix without _shape")?)?;
    let &[rows, cols] = shape.as_slice() else {
        return Err("sparse matrix is not 2-D".into());
    };
    let data = numeric(&get("data").ok_or("sparse matrix without data")?, "sparse data")?;
    let indices = numeric(&get("indices").ok_or("sparse matrix without indices")?, "sparse indices")?;
    let indptr = numeric(&get("indptr").ok_or("sparse matrix without indptr")?, "sparse indptr")?;
    let csc = class.contains("csc");
    let (major, minor) = if csc { (cols, rows) } else { (rows, cols) };
    if indptr.len() != major + 1 || indices.len() != data.len() {
        return Err("sparse matrix arrays have inconsistent lengths".into());
    }
    let mut dense = vec![0.0; rows.checked_mul(cols).ok_or("shape overflows")?];
    for m in 0..major {
        let (a, b) = (indptr[m] as usize, indptr[m + 1] as usize);
        if a > b || b > data.len() {
            return Err("sparse indptr is out of range".into());
        }
        for k in a..b {
            let n = indices[k] as usize;
            if indices[k] < 0.0 || n >= minor {
                return Err("sparse index is out of range".into());
            }
            let (r, c) = if csc { (n, m) } else { (m, n) };
            dense[r * cols + c] += data[k];
        }
    }
    Ok(NdArray { shape, data: NdData::Numeric(dense) })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Found by the mutation suite: deeply nested containers overflowed the stack when dropped.
    #[test]
    fn deep_nesting_is_refused_without_recursion() {
        for (open, close) in [(b'(', b't'), (b']', b'a')] {
            let n = 300_000;
            let mut p = vec![0x80, 2];
            p.extend(std::iter::repeat_n(open, n));
            p.extend(std::iter::repeat_n(close, if open == b']' { n - 1 } else { n }));
            p.push(b'.');
            let err = unpickle(&p).unwrap_err();
            assert!(err.reason.contains("nested deeper"), "{err:?}");
            // Truncated: the error path releases the half-built stack without recursion too.
            assert!(unpickle(&p[..p.len() - 1]).is_err());
        }
        // A list that contains itself (through the memo) is a cycle: refused, not looped over.
        let cyclic = [0x80, 2, b']', b'q', 0, b'h', 0, b'a', b'.'];
        assert!(unpickle(&cyclic).is_err());
        // Nesting within the bound still reads.
        let mut p = vec![0x80, 2];
        p.extend(std::iter::repeat_n(b'(', 100));
        p.extend(std::iter::repeat_n(b't', 100));
        p.push(b'.');
        assert!(unpickle(&p).is_ok());
    }

    #[test]
    fn builds_plain_containers() {
        // {'a': [1, 2.5], 'b': (True, None)} in protocol 2, written by hand.
        let mut p = vec![0x80, 2, b'}', b'(', b'U', 1, b'a', b']', b'(', b'K', 1, b'G'];
        p.extend_from_slice(&2.5f64.to_be_bytes());
        p.extend_from_slice(&[b'e', b'U', 1, b'b', 0x88, b'N', 0x86, b'u', b'.']);
        let v = unpickle(&p).unwrap();
        let e = dict_entries(&v).unwrap();
        assert_eq!(e.len(), 2);
        assert_eq!(e[0].0, "a");
        let a = to_ndarray(&e[0].1).unwrap();
        assert_eq!(a.shape, vec![2]);
        assert_eq!(a.data, NdData::Numeric(vec![1.0, 2.5]));
        assert!(to_ndarray(&e[1].1).is_err());
    }

    #[test]
    fn truncated_and_unknown_opcodes_are_errors() {
        assert!(unpickle(&[0x80, 2, b'}']).unwrap_err().reason.contains("truncated"));
        assert!(unpickle(&[0x80, 2, b'U', 10, b'a']).unwrap_err().reason.contains("truncated"));
        let e = unpickle(&[0x80, 2, b'}', b'i']).unwrap_err();
        assert_eq!(e.offset, 3);
        assert!(unpickle(b".").is_err());
        assert!(unpickle(&[0x80, 2, b'b', b'.']).is_err());
    }

    #[test]
    fn globals_are_never_resolved() {
        // os.system('echo hi') — recorded as an inert object, never run, and not an array.
        let p = b"\x80\x02cos\nsystem\nU\x07echo hi\x85R.";
        let v = unpickle(p).unwrap();
        assert_eq!(v.class_name().as_deref(), Some("os.system"));
        assert!(to_ndarray(&v).unwrap_err().contains("unsupported object"));
    }
}
