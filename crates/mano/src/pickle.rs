//! A small pickle reader (protocols 0–2, plus the framing-free parts of 3–5) that keeps what
//! MANO files need and other readers lose.
//!
//! Why our own: candle's pickle reader stops at SHORT_BINSTRING (opcode 85), which Python 2
//! writes for every `str`, so it cannot open the real MANO file; it also memoises objects before
//! BUILD, so a second reference to an object sees it without its state. serde-pickle reads the
//! file but drops class names and re-referenced dtypes. Here every mutable object (list, dict,
//! instance) is shared by reference, so memo hits see BUILD's state, and class names are kept.
//!
//! Nothing is executed: globals become [`Value::Global`], REDUCE/NEWOBJ/INST/OBJ become
//! [`Value::Object`] holding the callable and its arguments, and BUILD stores the state on it.
//! Interpreting those (numpy arrays, scipy matrices) is the caller's business ([`crate::import`]).

use std::cell::RefCell;
use std::collections::HashMap;
use std::rc::Rc;

use crate::ManoError;

/// A shared, mutable object (the pickle memo may refer to it many times).
pub type Shared<T> = Rc<RefCell<T>>;

/// A pickled value.
#[derive(Debug, Clone)]
pub enum Value {
    /// `None`.
    None,
    /// `True` / `False`.
    Bool(bool),
    /// An integer that fits in i64.
    Int(i64),
    /// A float.
    Float(f64),
    /// A byte string (Python 2 `str`, Python 3 `bytes`).
    Bytes(Rc<Vec<u8>>),
    /// A text string (Python 2 `unicode`, Python 3 `str`).
    Str(Rc<String>),
    /// A tuple.
    Tuple(Rc<Vec<Value>>),
    /// A list.
    List(Shared<Vec<Value>>),
    /// A dict, in insertion order.
    Dict(Shared<Vec<(Value, Value)>>),
    /// A global reference `module.name` (a class or function), not resolved.
    Global(Rc<(String, String)>),
    /// The result of calling a global (REDUCE, NEWOBJ, INST, OBJ), with BUILD's state if any.
    Object(Shared<Object>),
    /// The MARK sentinel (internal; never in a finished value).
    Mark,
}

/// An object made by calling `callable(*args)`, then `__setstate__(state)`.
#[derive(Debug, Clone)]
pub struct Object {
    /// The callable as `(module, name)`; for NEWOBJ, the class.
    pub callable: (String, String),
    /// Positional arguments.
    pub args: Vec<Value>,
    /// The BUILD state, if any.
    pub state: Option<Value>,
}

impl Value {
    /// The text of a Bytes or Str value (bytes decoded as latin-1, as Python 2 files need).
    pub fn as_text(&self) -> Option<String> {
        match self {
            Value::Str(s) => Some(s.to_string()),
            Value::Bytes(b) => Some(b.iter().map(|&c| c as char).collect()),
            _ => None,
        }
    }

    /// Looks `key` up in a dict whose keys are strings.
    pub fn dict_get(&self, key: &str) -> Option<Value> {
        match self {
            Value::Dict(d) => d
                .borrow()
                .iter()
                .find(|(k, _)| k.as_text().as_deref() == Some(key))
                .map(|(_, v)| v.clone()),
            _ => None,
        }
    }

    /// The string keys of a dict.
    pub fn dict_keys(&self) -> Vec<String> {
        match self {
            Value::Dict(d) => d.borrow().iter().filter_map(|(k, _)| k.as_text()).collect(),
            _ => vec![],
        }
    }

    /// Elements of a tuple or list.
    pub fn items(&self) -> Option<Vec<Value>> {
        match self {
            Value::Tuple(t) => Some(t.to_vec()),
            Value::List(l) => Some(l.borrow().clone()),
            _ => None,
        }
    }

    /// An integer (bools count as 0/1).
    pub fn as_int(&self) -> Option<i64> {
        match self {
            Value::Int(i) => Some(*i),
            Value::Bool(b) => Some(*b as i64),
            _ => None,
        }
    }

    /// Short description of the value's kind, for error messages.
    pub fn kind(&self) -> String {
        match self {
            Value::None => "None".into(),
            Value::Bool(_) => "bool".into(),
            Value::Int(_) => "int".into(),
            Value::Float(_) => "float".into(),
            Value::Bytes(_) => "bytes".into(),
            Value::Str(_) => "str".into(),
            Value::Tuple(_) => "tuple".into(),
            Value::List(_) => "list".into(),
            Value::Dict(_) => "dict".into(),
            Value::Global(g) => format!("global {}.{}", g.0, g.1),
            Value::Object(o) => {
                let o = o.borrow();
                format!("{}.{} object", o.callable.0, o.callable.1)
            }
            Value::Mark => "mark".into(),
        }
    }
}

/// Frees nesting of any depth in a loop: a pickle can nest containers millions deep in a few
/// megabytes, and the compiler's recursive drop would overflow the stack on them.
impl Drop for Value {
    fn drop(&mut self) {
        let mut work = Vec::new();
        take_children(self, &mut work);
        while let Some(mut v) = work.pop() {
            take_children(&mut v, &mut work);
        }
    }
}

/// Moves the children of `v` onto `work` when this is the last reference to its container
/// (only then would dropping it free them).
fn take_children(v: &mut Value, work: &mut Vec<Value>) {
    match v {
        Value::Tuple(t) => {
            if let Some(items) = Rc::get_mut(t) {
                work.append(items);
            }
        }
        Value::List(l) => {
            if let Some(items) = Rc::get_mut(l) {
                work.append(items.get_mut());
            }
        }
        Value::Dict(d) => {
            if let Some(pairs) = Rc::get_mut(d) {
                for (k, v) in pairs.get_mut().drain(..) {
                    work.push(k);
                    work.push(v);
                }
            }
        }
        Value::Object(o) => {
            if let Some(o) = Rc::get_mut(o) {
                let o = o.get_mut();
                work.append(&mut o.args);
                work.extend(o.state.take());
            }
        }
        _ => {}
    }
}

fn err(msg: impl Into<String>) -> ManoError {
    ManoError::Pickle(msg.into())
}

struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], ManoError> {
        // `n` comes from the file (up to 2^64 − 1): compared against what is left, never added.
        if n > self.data.len() - self.pos {
            return Err(err(format!(
                "truncated: needed {n} bytes at offset {} of {}",
                self.pos,
                self.data.len()
            )));
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, ManoError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, ManoError> {
        Ok(u16::from_le_bytes(self.take(2)?.try_into().unwrap()))
    }
    fn u32(&mut self) -> Result<u32, ManoError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }
    fn i32(&mut self) -> Result<i32, ManoError> {
        Ok(i32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }
    fn u64(&mut self) -> Result<u64, ManoError> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().unwrap()))
    }
    fn line(&mut self) -> Result<&'a str, ManoError> {
        let rest = &self.data[self.pos..];
        let n = rest
            .iter()
            .position(|&c| c == b'\n')
            .ok_or_else(|| err(format!("truncated: unterminated line at offset {}", self.pos)))?;
        self.pos += n + 1;
        std::str::from_utf8(&rest[..n]).map_err(|_| err("non-UTF-8 text in a text opcode"))
    }
}

/// Little-endian two's-complement bytes to i64 (LONG1/LONG4), refusing what does not fit.
fn long_from_bytes(b: &[u8]) -> Result<i64, ManoError> {
    if b.is_empty() {
        return Ok(0);
    }
    if b.len() > 8 {
        let sign = if b[b.len() - 1] & 0x80 != 0 { 0xff } else { 0 };
        if b[8..].iter().any(|&c| c != sign) {
            return Err(err("integer too large for 64 bits"));
        }
    }
    let mut buf = [if b[b.len() - 1] & 0x80 != 0 { 0xffu8 } else { 0 }; 8];
    let n = b.len().min(8);
    buf[..n].copy_from_slice(&b[..n]);
    Ok(i64::from_le_bytes(buf))
}

/// Parses a Python-2 style quoted string literal (protocol 0 STRING).
fn unquote(s: &str) -> Result<Vec<u8>, ManoError> {
    let inner = s
        .strip_prefix('\'')
        .and_then(|s| s.strip_suffix('\''))
        .or_else(|| s.strip_prefix('"').and_then(|s| s.strip_suffix('"')))
        .ok_or_else(|| err("STRING opcode argument is not quoted"))?;
    let mut out = Vec::new();
    let b = inner.as_bytes();
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'\\' && i + 1 < b.len() {
            i += 1;
            match b[i] {
                b'n' => out.push(b'\n'),
                b't' => out.push(b'\t'),
                b'r' => out.push(b'\r'),
                b'x' if i + 2 < b.len() => {
                    let h = std::str::from_utf8(&b[i + 1..i + 3])
                        .ok()
                        .and_then(|h| u8::from_str_radix(h, 16).ok());
                    out.push(h.ok_or_else(|| err("bad \\x escape"))?);
                    i += 2;
                }
                c => out.push(c),
            }
        } else {
            out.push(b[i]);
        }
        i += 1;
    }
    Ok(out)
}

/// Parses one pickle from `data`, returning the top-level value.
pub fn parse(data: &[u8]) -> Result<Value, ManoError> {
    let mut r = Reader { data, pos: 0 };
    let mut stack: Vec<Value> = Vec::new();
    let mut memo: HashMap<u64, Value> = HashMap::new();
    let pop = |stack: &mut Vec<Value>| stack.pop().ok_or_else(|| err("stack underflow"));
    let pop_mark = |stack: &mut Vec<Value>| -> Result<Vec<Value>, ManoError> {
        let m = stack
            .iter()
            .rposition(|v| matches!(v, Value::Mark))
            .ok_or_else(|| err("MARK expected on the stack"))?;
        let items = stack.split_off(m + 1);
        stack.pop();
        Ok(items)
    };
    let global = |module: String, name: String| Value::Global(Rc::new((module, name)));
    loop {
        let at = r.pos;
        let op = r.u8().map_err(|_| err("truncated: no STOP opcode"))?;
        match op {
            0x80 => {
                // PROTO
                let p = r.u8()?;
                if p > 5 {
                    return Err(err(format!("unsupported pickle protocol {p}")));
                }
            }
            0x95 => {
                // FRAME (protocol 4): the length is advisory.
                r.u64()?;
            }
            b'.' => return pop(&mut stack),
            b'(' => stack.push(Value::Mark),
            b'N' => stack.push(Value::None),
            0x88 => stack.push(Value::Bool(true)),
            0x89 => stack.push(Value::Bool(false)),
            b'J' => stack.push(Value::Int(r.i32()? as i64)),
            b'K' => stack.push(Value::Int(r.u8()? as i64)),
            b'M' => stack.push(Value::Int(r.u16()? as i64)),
            0x8a => {
                let n = r.u8()? as usize;
                stack.push(Value::Int(long_from_bytes(r.take(n)?)?));
            }
            0x8b => {
                let n = r.i32()?;
                if n < 0 {
                    return Err(err("negative LONG4 length"));
                }
                stack.push(Value::Int(long_from_bytes(r.take(n as usize)?)?));
            }
            b'I' => {
                let l = r.line()?;
                stack.push(match l {
                    "01" => Value::Bool(true),
                    "00" => Value::Bool(false),
                    _ => Value::Int(l.parse().map_err(|_| err(format!("bad INT {l:?}")))?),
                });
            }
            b'L' => {
                let l = r.line()?;
                let l = l.strip_suffix('L').unwrap_or(l);
                stack.push(Value::Int(l.parse().map_err(|_| err(format!("bad LONG {l:?}")))?));
            }
            b'G' => stack.push(Value::Float(f64::from_be_bytes(r.take(8)?.try_into().unwrap()))),
            b'F' => {
                let l = r.line()?;
                stack.push(Value::Float(l.parse().map_err(|_| err(format!("bad FLOAT {l:?}")))?));
            }
            b'U' => {
                // SHORT_BINSTRING: what Python 2 writes for a short str.
                let n = r.u8()? as usize;
                stack.push(Value::Bytes(Rc::new(r.take(n)?.to_vec())));
            }
            b'T' => {
                let n = r.i32()?;
                if n < 0 {
                    return Err(err("negative BINSTRING length"));
                }
                stack.push(Value::Bytes(Rc::new(r.take(n as usize)?.to_vec())));
            }
            b'C' => {
                let n = r.u8()? as usize;
                stack.push(Value::Bytes(Rc::new(r.take(n)?.to_vec())));
            }
            b'B' => {
                let n = r.u32()? as usize;
                stack.push(Value::Bytes(Rc::new(r.take(n)?.to_vec())));
            }
            0x8e => {
                let n = r.u64()? as usize;
                stack.push(Value::Bytes(Rc::new(r.take(n)?.to_vec())));
            }
            b'S' => {
                let l = r.line()?;
                stack.push(Value::Bytes(Rc::new(unquote(l)?)));
            }
            b'X' | 0x8c | 0x8d => {
                let n = match op {
                    b'X' => r.u32()? as usize,
                    0x8c => r.u8()? as usize,
                    _ => r.u64()? as usize,
                };
                let s = String::from_utf8(r.take(n)?.to_vec()).map_err(|_| err("BINUNICODE is not UTF-8"))?;
                stack.push(Value::Str(Rc::new(s)));
            }
            b'V' => {
                let l = r.line()?;
                stack.push(Value::Str(Rc::new(l.to_string())));
            }
            b')' => stack.push(Value::Tuple(Rc::new(vec![]))),
            b't' => {
                let items = pop_mark(&mut stack)?;
                stack.push(Value::Tuple(Rc::new(items)));
            }
            0x85..=0x87 => {
                let n = (op - 0x84) as usize;
                if stack.len() < n {
                    return Err(err("stack underflow in TUPLEn"));
                }
                let items = stack.split_off(stack.len() - n);
                if items.iter().any(|v| matches!(v, Value::Mark)) {
                    return Err(err("MARK inside TUPLEn"));
                }
                stack.push(Value::Tuple(Rc::new(items)));
            }
            b']' => stack.push(Value::List(Rc::new(RefCell::new(vec![])))),
            b'l' => {
                let items = pop_mark(&mut stack)?;
                stack.push(Value::List(Rc::new(RefCell::new(items))));
            }
            b'}' => stack.push(Value::Dict(Rc::new(RefCell::new(vec![])))),
            b'd' => {
                let items = pop_mark(&mut stack)?;
                stack.push(Value::Dict(Rc::new(RefCell::new(pairs(items)?))));
            }
            b'a' => {
                let v = pop(&mut stack)?;
                match stack.last() {
                    Some(Value::List(l)) => l.borrow_mut().push(v),
                    _ => return Err(err("APPEND to a non-list")),
                }
            }
            b'e' => {
                let items = pop_mark(&mut stack)?;
                match stack.last() {
                    Some(Value::List(l)) => l.borrow_mut().extend(items),
                    _ => return Err(err("APPENDS to a non-list")),
                }
            }
            b's' => {
                let v = pop(&mut stack)?;
                let k = pop(&mut stack)?;
                match stack.last() {
                    Some(Value::Dict(d)) => set_item(&mut d.borrow_mut(), k, v),
                    _ => return Err(err("SETITEM on a non-dict")),
                }
            }
            b'u' => {
                let items = pop_mark(&mut stack)?;
                match stack.last() {
                    Some(Value::Dict(d)) => {
                        let mut d = d.borrow_mut();
                        for (k, v) in pairs(items)? {
                            set_item(&mut d, k, v);
                        }
                    }
                    _ => return Err(err("SETITEMS on a non-dict")),
                }
            }
            0x8f => stack.push(Value::List(Rc::new(RefCell::new(vec![])))), // EMPTY_SET, as a list
            0x90 => {
                // ADDITEMS
                let items = pop_mark(&mut stack)?;
                match stack.last() {
                    Some(Value::List(l)) => l.borrow_mut().extend(items),
                    _ => return Err(err("ADDITEMS to a non-set")),
                }
            }
            0x91 => {
                let items = pop_mark(&mut stack)?;
                stack.push(Value::Tuple(Rc::new(items)));
            }
            b'c' => {
                let module = r.line()?.to_string();
                let name = r.line()?.to_string();
                stack.push(global(module, name));
            }
            0x93 => {
                // STACK_GLOBAL
                let name = pop(&mut stack)?.as_text().ok_or_else(|| err("STACK_GLOBAL name is not a string"))?;
                let module = pop(&mut stack)?.as_text().ok_or_else(|| err("STACK_GLOBAL module is not a string"))?;
                stack.push(global(module, name));
            }
            b'R' | 0x81 => {
                // REDUCE callable(*args) / NEWOBJ cls.__new__(cls, *args)
                let args = pop(&mut stack)?;
                let callable = pop(&mut stack)?;
                let args = match &args {
                    Value::Tuple(t) => t.to_vec(),
                    other => return Err(err(format!("REDUCE/NEWOBJ arguments are a {}, not a tuple", other.kind()))),
                };
                stack.push(call(callable, args)?);
            }
            0x92 => {
                // NEWOBJ_EX: cls, args, kwargs
                let _kwargs = pop(&mut stack)?;
                let args = pop(&mut stack)?.items().ok_or_else(|| err("NEWOBJ_EX args not a tuple"))?;
                let callable = pop(&mut stack)?;
                stack.push(call(callable, args)?);
            }
            b'i' => {
                let module = r.line()?.to_string();
                let name = r.line()?.to_string();
                let args = pop_mark(&mut stack)?;
                stack.push(call(global(module, name), args)?);
            }
            b'o' => {
                let mut items = pop_mark(&mut stack)?;
                if items.is_empty() {
                    return Err(err("OBJ without a class"));
                }
                let cls = items.remove(0);
                stack.push(call(cls, items)?);
            }
            b'b' => {
                let state = pop(&mut stack)?;
                match stack.last() {
                    Some(Value::Object(o)) => o.borrow_mut().state = Some(state),
                    Some(other) => return Err(err(format!("BUILD on a {}", other.kind()))),
                    None => return Err(err("BUILD on an empty stack")),
                }
            }
            b'q' => {
                let k = r.u8()? as u64;
                memo.insert(k, stack.last().cloned().ok_or_else(|| err("BINPUT on an empty stack"))?);
            }
            b'r' => {
                let k = r.u32()? as u64;
                memo.insert(k, stack.last().cloned().ok_or_else(|| err("LONG_BINPUT on an empty stack"))?);
            }
            b'p' => {
                let k: u64 = r.line()?.parse().map_err(|_| err("bad PUT index"))?;
                memo.insert(k, stack.last().cloned().ok_or_else(|| err("PUT on an empty stack"))?);
            }
            0x94 => {
                let k = memo.len() as u64;
                memo.insert(k, stack.last().cloned().ok_or_else(|| err("MEMOIZE on an empty stack"))?);
            }
            b'h' | b'j' | b'g' => {
                let k = match op {
                    b'h' => r.u8()? as u64,
                    b'j' => r.u32()? as u64,
                    _ => r.line()?.parse().map_err(|_| err("bad GET index"))?,
                };
                stack.push(memo.get(&k).cloned().ok_or_else(|| err(format!("memo key {k} not defined")))?);
            }
            b'0' => {
                pop(&mut stack)?;
            }
            b'1' => {
                pop_mark(&mut stack)?;
            }
            b'2' => {
                let top = stack.last().cloned().ok_or_else(|| err("DUP on an empty stack"))?;
                stack.push(top);
            }
            _ => {
                return Err(err(format!(
                    "unsupported opcode 0x{op:02x} at offset {at} (this reader handles protocols 0-2 and the unframed parts of 3-5)"
                )))
            }
        }
    }
}

fn pairs(items: Vec<Value>) -> Result<Vec<(Value, Value)>, ManoError> {
    if items.len() % 2 != 0 {
        return Err(err("odd number of items for a dict"));
    }
    let mut it = items.into_iter();
    let mut out = Vec::new();
    while let (Some(k), Some(v)) = (it.next(), it.next()) {
        out.push((k, v));
    }
    Ok(out)
}

fn set_item(d: &mut Vec<(Value, Value)>, k: Value, v: Value) {
    if let Some(key) = k.as_text() {
        if let Some(slot) = d
            .iter_mut()
            .find(|(kk, _)| kk.as_text().as_deref() == Some(key.as_str()))
        {
            slot.1 = v;
            return;
        }
    }
    d.push((k, v));
}

/// Represents calling a global. `_codecs.encode(text, 'latin1')` (how Python 3 pickles bytes at
/// protocol 2) is evaluated, since it is data, not code.
fn call(callable: Value, args: Vec<Value>) -> Result<Value, ManoError> {
    let Value::Global(g) = &callable else {
        return Err(err(format!("call of a {}, not a global", callable.kind())));
    };
    if g.0 == "_codecs" && g.1 == "encode" {
        if let Some(Value::Str(s)) = args.first() {
            let enc = args.get(1).and_then(Value::as_text).unwrap_or_else(|| "utf-8".into());
            let bytes = if enc == "latin1" || enc == "latin-1" {
                s.chars()
                    .map(|c| c as u32)
                    .map(|c| u8::try_from(c).map_err(|_| err("non-latin-1 char")))
                    .collect::<Result<Vec<_>, _>>()?
            } else {
                s.as_bytes().to_vec()
            };
            return Ok(Value::Bytes(Rc::new(bytes)));
        }
    }
    Ok(Value::Object(Rc::new(RefCell::new(Object {
        callable: (g.0.clone(), g.1.clone()),
        args,
        state: None,
    }))))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memo_sees_state_built_after_put() {
        // c__main__\nC\n ) \x81 q\x00 } b h\x00 \x86 .  -> (obj, obj) with shared state
        let mut p = b"\x80\x02c__main__\nC\nq\x01)\x81q\x02}q\x03U\x01xK\x07sbh\x02\x86q\x04.".to_vec();
        let v = parse(&p).unwrap();
        let items = v.items().unwrap();
        for it in items {
            let Value::Object(o) = &it else { panic!() };
            let state = o.borrow().state.clone().unwrap();
            assert_eq!(state.dict_get("x").unwrap().as_int(), Some(7));
        }
        p.truncate(10);
        assert!(parse(&p).unwrap_err().to_string().contains("truncated"));
    }

    #[test]
    fn integers_of_every_opcode() {
        let p = b"\x80\x02(K\xffM\xff\xffJ\xfe\xff\xff\xff\x8a\x05\xff\xff\xff\xff\x00I4294967295\nL-3L\ntq\x00.";
        let v = parse(p).unwrap();
        let ints: Vec<i64> = v.items().unwrap().iter().map(|x| x.as_int().unwrap()).collect();
        assert_eq!(ints, vec![255, 65535, -2, 4294967295, 4294967295, -3]);
    }

    #[test]
    fn lengths_near_2_to_the_64_are_errors_not_overflows() {
        for op in [0x8eu8, 0x8d] {
            let mut p = vec![0x80, 0x04, op];
            p.extend_from_slice(&u64::MAX.to_le_bytes());
            p.push(b'.');
            assert!(
                parse(&p).unwrap_err().to_string().contains("truncated"),
                "opcode {op:#x}"
            );
        }
    }

    /// Containers nested a million deep (a few megabytes of pickle) are read and freed, on a
    /// test thread's 2 MiB stack: the compiler's recursive drop overflowed it, aborting the
    /// process. Tuples, lists, dicts and objects, finished or left on the stack by an error.
    #[test]
    fn nesting_a_million_deep_is_freed_without_overflowing_the_stack() {
        let n = 1_000_000;
        let deep = |open: &[u8], close: &[u8], closes: usize| {
            let mut p = b"\x80\x02".to_vec();
            p.extend(open.repeat(n));
            p.extend(close.repeat(closes));
            p.push(b'.');
            p
        };
        // (((…))) as tuples: MARK … TUPLE.
        let v = parse(&deep(b"(", b"t", n)).unwrap();
        assert_eq!(v.kind(), "tuple");
        drop(v);
        // [[[…]]]: EMPTY_LIST, then each APPEND puts the list on top into the one below.
        let v = parse(&deep(b"]", b"a", n - 1)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(v.kind(), "list");
        drop(v);
        // Objects holding objects as their state: c__main__ C ) NEWOBJ, then BUILD.
        let v = parse(&deep(b"c__main__\nC\n)\x81", b"b", n - 1)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(v.kind(), "__main__.C object");
        drop(v);
        // Dicts as values of dicts, left on the stack by a truncated pickle (an error).
        // EMPTY_DICT, then (1, {}) pairs; each SETITEM puts the dict on top under key 1 of the
        // one below.
        let mut p = b"\x80\x02}".to_vec();
        p.extend(b"K\x01}".repeat(n));
        p.extend(b"s".repeat(n - 1));
        assert!(parse(&p).unwrap_err().to_string().contains("truncated"));
    }

    #[test]
    fn not_a_pickle_is_an_error() {
        assert!(parse(b"hello world").is_err());
        assert!(parse(b"").is_err());
    }
}
