//! NumPy object arrays of `float32` arrays: the `.npy` layout `np.savez_compressed(..., data=np.array(maps))`
//! writes when the maps differ in size (Monodepth2's `gt_depths.npz`).
//!
//! An object array's `.npy` body (`descr` `'|O'`) is a Python pickle of the whole array: numpy 2 writes protocol
//! 4 (`numpy._core.multiarray._reconstruct`, `STACK_GLOBAL`, `MEMOIZE`, `FRAME`), numpy 1 protocol 3
//! (`numpy.core.multiarray._reconstruct`, `GLOBAL`, `BINPUT`), and Python 2 protocol 2 (bytes as `BINSTRING`).
//! The pickle is
//! `_reconstruct(ndarray, (0,), b'b')` followed by `BUILD (1, shape, dtype('O8'), is_fortran, [element, ...])`,
//! every element itself `_reconstruct(...)` with `BUILD (1, shape, dtype('f4') + BUILD (3, '<', ...), False,
//! raw bytes)`.
//!
//! This reader is a small, strict interpreter for exactly that: it knows the three globals numpy uses
//! (`_reconstruct`, `ndarray`, `dtype`) and the opcodes above, builds values without running anything, and
//! refuses every other global, opcode or structure with an error that names it. Byte strings are kept as ranges
//! of the input, so reading a large file copies each map once, into its `f32` vector.

use std::cell::RefCell;
use std::collections::HashMap;
use std::ops::Range;
use std::rc::Rc;

use super::{NpyArray, NpyData, NpyError};

/// The element arrays of an object array, with the object array's own shape.
#[derive(Clone, Debug, PartialEq)]
pub struct ObjectArray {
    pub shape: Vec<usize>,
    /// The elements in C order; every one a `float32` array.
    pub items: Vec<NpyArray>,
}

/// The only callables the pickle may name.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Global {
    Reconstruct,
    NdArray,
    Dtype,
}

#[derive(Clone, Debug)]
struct Dtype {
    /// numpy's type string: `f4`, `f8`, `O8`, ...
    kind: String,
    /// `<`, `>`, `|` or `=` once the dtype's state is set.
    byteorder: Option<String>,
}

#[derive(Clone, Debug)]
enum ArrayBody {
    Raw(Range<usize>),
    Objects(Vec<Value>),
}

#[derive(Clone, Debug)]
struct Array {
    shape: Vec<usize>,
    dtype: Dtype,
    fortran: bool,
    body: ArrayBody,
}

#[derive(Clone, Debug)]
enum Value {
    Mark,
    None,
    Bool(bool),
    Int(i64),
    Str(String),
    Bytes(Range<usize>),
    Tuple(Rc<Vec<Value>>),
    /// Shared like a Python list: a memoized list sees later APPENDS.
    List(Rc<RefCell<Vec<Value>>>),
    Global(Global),
    /// Shared like a Python object: numpy memoizes a dtype before its BUILD sets the byte order.
    Dtype(Rc<RefCell<Dtype>>),
    /// `_reconstruct(ndarray, (0,), b'b')`, waiting for its state.
    EmptyArray,
    Array(Rc<Array>),
}

impl Value {
    fn describe(&self) -> &'static str {
        match self {
            Value::Mark => "a mark",
            Value::None => "None",
            Value::Bool(_) => "a bool",
            Value::Int(_) => "an int",
            Value::Str(_) => "a str",
            Value::Bytes(_) => "bytes",
            Value::Tuple(_) => "a tuple",
            Value::List(_) => "a list",
            Value::Global(_) => "a numpy global",
            Value::Dtype(_) => "a numpy dtype",
            Value::EmptyArray => "an array without state",
            Value::Array(_) => "a numpy array",
        }
    }
}

struct Machine<'a> {
    input: &'a [u8],
    pos: usize,
    stack: Vec<Value>,
    memo: HashMap<u32, Value>,
    what: &'a str,
}

fn opcode_name(op: u8) -> String {
    if op.is_ascii_graphic() {
        format!("{:?} (0x{op:02x})", op as char)
    } else {
        format!("0x{op:02x}")
    }
}

impl<'a> Machine<'a> {
    fn err(&self, reason: impl Into<String>) -> NpyError {
        NpyError::ObjectArray {
            what: self.what.to_string(),
            reason: format!("{} (pickle offset {})", reason.into(), self.pos),
        }
    }

    fn take(&mut self, n: usize) -> Result<Range<usize>, NpyError> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.input.len())
            .ok_or_else(|| self.err("the pickle is truncated"))?;
        let r = self.pos..end;
        self.pos = end;
        Ok(r)
    }

    fn u8(&mut self) -> Result<u8, NpyError> {
        let r = self.take(1)?;
        Ok(self.input[r.start])
    }

    fn le(&mut self, n: usize) -> Result<u64, NpyError> {
        let r = self.take(n)?;
        Ok(self.input[r]
            .iter()
            .rev()
            .fold(0u64, |acc, &b| (acc << 8) | u64::from(b)))
    }

    fn len(&mut self, n: usize) -> Result<usize, NpyError> {
        let v = self.le(n)?;
        usize::try_from(v).map_err(|_| self.err("a length does not fit in memory"))
    }

    fn text(&mut self, n: usize) -> Result<String, NpyError> {
        let r = self.take(n)?;
        std::str::from_utf8(&self.input[r])
            .map(str::to_string)
            .map_err(|_| self.err("a string is not UTF-8"))
    }

    fn line(&mut self) -> Result<String, NpyError> {
        let rest = &self.input[self.pos..];
        let n = rest
            .iter()
            .position(|&b| b == b'\n')
            .ok_or_else(|| self.err("a GLOBAL name is not terminated"))?;
        let s = self.text(n)?;
        self.pos += 1;
        Ok(s)
    }

    fn pop(&mut self) -> Result<Value, NpyError> {
        self.stack
            .pop()
            .ok_or_else(|| self.err("the pickle pops from an empty stack"))
    }

    fn pop_mark(&mut self) -> Result<Vec<Value>, NpyError> {
        let at = self
            .stack
            .iter()
            .rposition(|v| matches!(v, Value::Mark))
            .ok_or_else(|| self.err("the pickle has no mark to pop to"))?;
        let items = self.stack.split_off(at + 1);
        self.stack.pop();
        Ok(items)
    }

    fn top(&self) -> Result<Value, NpyError> {
        self.stack
            .last()
            .cloned()
            .ok_or_else(|| self.err("the pickle memoizes from an empty stack"))
    }

    fn memo_get(&self, key: u32) -> Result<Value, NpyError> {
        self.memo
            .get(&key)
            .cloned()
            .ok_or_else(|| self.err(format!("memo entry {key} is used before it is set")))
    }

    fn global(&self, module: &str, name: &str) -> Result<Global, NpyError> {
        match (module, name) {
            ("numpy.core.multiarray" | "numpy._core.multiarray", "_reconstruct") => {
                Ok(Global::Reconstruct)
            }
            ("numpy", "ndarray") => Ok(Global::NdArray),
            ("numpy", "dtype") => Ok(Global::Dtype),
            _ => Err(self.err(format!(
                "the pickle names {}.{}, which is not part of a numpy array of float arrays",
                crate::data::excerpt::excerpt(module, 40),
                crate::data::excerpt::excerpt(name, 40)
            ))),
        }
    }

    fn reduce(&mut self) -> Result<(), NpyError> {
        let args = self.pop()?;
        let callable = self.pop()?;
        let args = match args {
            Value::Tuple(t) => t,
            other => {
                return Err(self.err(format!(
                    "REDUCE arguments are {}, not a tuple",
                    other.describe()
                )))
            }
        };
        let value = match callable {
            Value::Global(Global::Reconstruct) => match args.as_slice() {
                [Value::Global(Global::NdArray), Value::Tuple(shape), Value::Bytes(_) | Value::Str(_)]
                    if matches!(shape.as_slice(), [Value::Int(0)]) =>
                {
                    Value::EmptyArray
                }
                _ => {
                    return Err(
                        self.err("_reconstruct is called with arguments numpy does not write")
                    )
                }
            },
            Value::Global(Global::Dtype) => match args.as_slice() {
                [Value::Str(kind), align, copy]
                    if as_bool(align).is_some() && as_bool(copy).is_some() =>
                {
                    Value::Dtype(Rc::new(RefCell::new(Dtype {
                        kind: kind.clone(),
                        byteorder: None,
                    })))
                }
                _ => return Err(self.err("dtype() is called with arguments numpy does not write")),
            },
            other => {
                return Err(self.err(format!(
                    "REDUCE calls {}, not a numpy global",
                    other.describe()
                )))
            }
        };
        self.stack.push(value);
        Ok(())
    }

    fn build(&mut self) -> Result<(), NpyError> {
        let state = self.pop()?;
        let obj = self.pop()?;
        let state = match state {
            Value::Tuple(t) => t,
            other => {
                return Err(self.err(format!("BUILD state is {}, not a tuple", other.describe())))
            }
        };
        let built = match obj {
            Value::Dtype(d) => match state.first().zip(state.get(1)) {
                Some((Value::Int(3 | 4), Value::Str(order))) => {
                    d.borrow_mut().byteorder = Some(order.clone());
                    Value::Dtype(d)
                }
                _ => {
                    return Err(
                        self.err("a dtype's state is not the (3, byteorder, ...) numpy writes")
                    )
                }
            },
            Value::EmptyArray => {
                let [Value::Int(1), Value::Tuple(shape), Value::Dtype(dtype), fortran, body] =
                    state.as_slice()
                else {
                    return Err(self.err(
                        "an array's state is not the (1, shape, dtype, is_fortran, data) numpy writes",
                    ));
                };
                let shape = shape
                    .iter()
                    .map(|v| match v {
                        Value::Int(n) => usize::try_from(*n).ok(),
                        _ => None,
                    })
                    .collect::<Option<Vec<usize>>>()
                    .ok_or_else(|| {
                        self.err("an array's shape is not a tuple of non-negative ints")
                    })?;
                let fortran = as_bool(fortran)
                    .ok_or_else(|| self.err("an array's is_fortran flag is not a bool"))?;
                let body = match body {
                    Value::Bytes(r) => ArrayBody::Raw(r.clone()),
                    Value::List(items) => ArrayBody::Objects(items.borrow().clone()),
                    other => {
                        return Err(self.err(format!(
                            "an array's data is {}, not raw bytes or a list of objects",
                            other.describe()
                        )))
                    }
                };
                Value::Array(Rc::new(Array {
                    shape,
                    dtype: dtype.borrow().clone(),
                    fortran,
                    body,
                }))
            }
            other => {
                return Err(self.err(format!(
                    "BUILD applies to {}, not an array or dtype",
                    other.describe()
                )))
            }
        };
        self.stack.push(built);
        Ok(())
    }

    /// Runs to STOP and returns the value left on the stack.
    fn run(mut self) -> Result<Value, NpyError> {
        loop {
            let op = self.u8()?;
            match op {
                0x80 => {
                    let proto = self.u8()?;
                    if proto > 4 {
                        return Err(self.err(format!(
                            "pickle protocol {proto} is newer than what numpy writes for .npy files (2 to 4)"
                        )));
                    }
                }
                0x95 => {
                    self.le(8)?; // FRAME: framing is transparent to the reader.
                }
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    let g = self.global(&module, &name)?;
                    self.stack.push(Value::Global(g));
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    let (Value::Str(module), Value::Str(name)) = (module, name) else {
                        return Err(self.err("STACK_GLOBAL needs two strings"));
                    };
                    let g = self.global(&module, &name)?;
                    self.stack.push(Value::Global(g));
                }
                0x8c | b'X' | 0x8d => {
                    let n = match op {
                        0x8c => self.len(1)?,
                        b'X' => self.len(4)?,
                        _ => self.len(8)?,
                    };
                    let s = self.text(n)?;
                    self.stack.push(Value::Str(s));
                }
                b'C' | b'B' | 0x8e | b'U' | b'T' => {
                    let n = match op {
                        b'C' | b'U' => self.len(1)?,
                        b'B' | b'T' => self.len(4)?,
                        _ => self.len(8)?,
                    };
                    let r = self.take(n)?;
                    self.stack.push(Value::Bytes(r));
                }
                0x94 => {
                    let v = self.top()?;
                    let key = self.memo.len() as u32;
                    self.memo.insert(key, v);
                }
                b'q' | b'r' => {
                    let key = if op == b'q' { self.le(1)? } else { self.le(4)? } as u32;
                    let v = self.top()?;
                    self.memo.insert(key, v);
                }
                b'h' | b'j' => {
                    let key = if op == b'h' { self.le(1)? } else { self.le(4)? } as u32;
                    let v = self.memo_get(key)?;
                    self.stack.push(v);
                }
                b'K' => {
                    let v = self.le(1)? as i64;
                    self.stack.push(Value::Int(v));
                }
                b'M' => {
                    let v = self.le(2)? as i64;
                    self.stack.push(Value::Int(v));
                }
                b'J' => {
                    let v = self.le(4)? as u32 as i32;
                    self.stack.push(Value::Int(i64::from(v)));
                }
                0x8a => {
                    let n = self.len(1)?;
                    if n > 8 {
                        return Err(self.err("an integer is larger than 64 bits"));
                    }
                    let raw = self.le(n)?;
                    // Two's complement of n bytes, sign-extended.
                    let v = if n == 0 {
                        0
                    } else {
                        let shift = 64 - 8 * n as u32;
                        ((raw << shift) as i64) >> shift
                    };
                    self.stack.push(Value::Int(v));
                }
                b'N' => self.stack.push(Value::None),
                0x88 => self.stack.push(Value::Bool(true)),
                0x89 => self.stack.push(Value::Bool(false)),
                b'(' => self.stack.push(Value::Mark),
                b')' => self.stack.push(Value::Tuple(Rc::new(Vec::new()))),
                0x85..=0x87 => {
                    let n = usize::from(op - 0x84);
                    if self.stack.len() < n {
                        return Err(self.err("a TUPLE opcode pops from an empty stack"));
                    }
                    let items = self.stack.split_off(self.stack.len() - n);
                    if items.iter().any(|v| matches!(v, Value::Mark)) {
                        return Err(self.err("a TUPLE opcode would take a mark"));
                    }
                    self.stack.push(Value::Tuple(Rc::new(items)));
                }
                b't' => {
                    let items = self.pop_mark()?;
                    self.stack.push(Value::Tuple(Rc::new(items)));
                }
                b']' => self
                    .stack
                    .push(Value::List(Rc::new(RefCell::new(Vec::new())))),
                b'l' => {
                    let items = self.pop_mark()?;
                    self.stack.push(Value::List(Rc::new(RefCell::new(items))));
                }
                b'a' | b'e' => {
                    let items = if op == b'a' {
                        vec![self.pop()?]
                    } else {
                        self.pop_mark()?
                    };
                    match self.stack.last_mut() {
                        Some(Value::List(list)) => list.borrow_mut().extend(items),
                        _ => return Err(self.err("APPEND(S) needs a list below its items")),
                    }
                }
                b'R' => self.reduce()?,
                b'b' => self.build()?,
                b'.' => {
                    let v = self.pop()?;
                    if !self.stack.is_empty() {
                        return Err(self.err("values are left on the stack at STOP"));
                    }
                    return Ok(v);
                }
                other => {
                    return Err(self.err(format!(
                        "opcode {} is not part of the pickle numpy writes for an object array",
                        opcode_name(other)
                    )))
                }
            }
        }
    }
}

fn as_bool(v: &Value) -> Option<bool> {
    match v {
        Value::Bool(b) => Some(*b),
        Value::Int(0) => Some(false),
        Value::Int(1) => Some(true),
        _ => None,
    }
}

fn object_err(what: &str, reason: impl Into<String>) -> NpyError {
    NpyError::ObjectArray {
        what: what.to_string(),
        reason: reason.into(),
    }
}

/// Turns element `index` of the object array into a `float32` array.
fn float_item(input: &[u8], value: &Value, index: usize, what: &str) -> Result<NpyArray, NpyError> {
    let Value::Array(a) = value else {
        return Err(object_err(
            what,
            format!("element {index} is {}, not a numpy array", value.describe()),
        ));
    };
    let ArrayBody::Raw(range) = &a.body else {
        return Err(object_err(
            what,
            format!(
                "element {index} is itself an object array; only float32 arrays can be elements"
            ),
        ));
    };
    let order = a.dtype.byteorder.as_deref().unwrap_or("?");
    if a.dtype.kind != "f4" || !matches!(order, "<" | "=") {
        return Err(object_err(
            what,
            format!(
                "element {index} has dtype {order}{}; only little-endian float32 maps are read \
                 (re-save them with .astype(np.float32))",
                a.dtype.kind
            ),
        ));
    }
    if a.fortran && a.shape.len() > 1 {
        return Err(object_err(
            what,
            format!("element {index} is Fortran-ordered; re-save it with np.ascontiguousarray"),
        ));
    }
    let count = a
        .shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| {
            object_err(
                what,
                format!("element {index}: shape {:?} is too large", a.shape),
            )
        })?;
    let bytes = &input[range.clone()];
    if bytes.len() != count * 4 {
        return Err(object_err(
            what,
            format!(
                "element {index}: shape {:?} needs {} bytes but its data has {}",
                a.shape,
                count * 4,
                bytes.len()
            ),
        ));
    }
    let data = bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    NpyArray::new(what, a.shape.clone(), NpyData::F32(data))
}

/// Reads the pickle body of an object `.npy` (the bytes after its header) holding `float32` arrays.
/// `header_shape` is the shape in the `.npy` header, which the pickled array must have; `what` names the
/// source in errors.
pub fn parse_object_array(
    pickle: &[u8],
    header_shape: &[usize],
    what: &str,
) -> Result<ObjectArray, NpyError> {
    let machine = Machine {
        input: pickle,
        pos: 0,
        stack: Vec::new(),
        memo: HashMap::new(),
        what,
    };
    let top = machine.run()?;
    let Value::Array(array) = top else {
        return Err(object_err(
            what,
            format!("the pickle holds {}, not a numpy array", top.describe()),
        ));
    };
    if !array.dtype.kind.starts_with('O') {
        return Err(object_err(
            what,
            format!(
                "the pickled array has dtype {}, not object",
                array.dtype.kind
            ),
        ));
    }
    if array.shape != header_shape {
        return Err(object_err(
            what,
            format!(
                "the pickled array has shape {:?} but the .npy header says {header_shape:?}",
                array.shape
            ),
        ));
    }
    let ArrayBody::Objects(items) = &array.body else {
        return Err(object_err(
            what,
            "the object array's data is raw bytes, not a list",
        ));
    };
    let expected: usize = array.shape.iter().product();
    if items.len() != expected {
        return Err(object_err(
            what,
            format!(
                "the object array has shape {:?} but holds {} elements",
                array.shape,
                items.len()
            ),
        ));
    }
    let items = items
        .iter()
        .enumerate()
        .map(|(i, v)| float_item(pickle, v, i, what))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(ObjectArray {
        shape: array.shape.clone(),
        items,
    })
}
