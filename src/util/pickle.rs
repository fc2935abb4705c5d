//! Python pickles as the EE3D layout uses them: an encoder for lists, dicts, ints, strings and
//! float64 numpy arrays (protocol 3), and a decoder of protocols 2 to 5 that rebuilds numpy
//! arrays from the forms numpy and hmdkit write (`_reconstruct` + state, `_frombuffer`,
//! `ndarray(shape, dtype, buffer)`). No Python objects are ever executed.

use anyhow::{Context, Result, anyhow, bail, ensure};

/// A Python value for the pickle encoder.
pub enum Py {
    /// A Python `int`.
    Int(i64),
    /// A Python `str`.
    Str(String),
    /// A Python `list`.
    List(Vec<Py>),
    /// A Python `dict` with string keys.
    Dict(Vec<(String, Py)>),
    /// A float64 numpy array in C order.
    Array(Vec<usize>, Vec<f64>),
}

/// Encode `v` as a protocol-3 pickle.
pub fn pickle(v: &Py) -> Vec<u8> {
    let mut out = vec![0x80, 3];
    encode(v, &mut out);
    out.push(b'.');
    out
}

fn str_op(s: &str, out: &mut Vec<u8>) {
    out.push(b'X');
    out.extend((s.len() as u32).to_le_bytes());
    out.extend(s.as_bytes());
}

fn int_op(i: i64, out: &mut Vec<u8>) {
    if let Ok(i) = i32::try_from(i) {
        out.push(b'J');
        out.extend(i.to_le_bytes());
    } else {
        // LONG1: little-endian two's complement.
        out.push(0x8a);
        out.push(8);
        out.extend(i.to_le_bytes());
    }
}

fn encode(v: &Py, out: &mut Vec<u8>) {
    match v {
        Py::Int(i) => int_op(*i, out),
        Py::Str(s) => str_op(s, out),
        Py::List(items) => {
            out.push(b']');
            if !items.is_empty() {
                out.push(b'(');
                for x in items {
                    encode(x, out);
                }
                out.push(b'e');
            }
        }
        Py::Dict(items) => {
            out.push(b'}');
            if !items.is_empty() {
                out.push(b'(');
                for (k, x) in items {
                    str_op(k, out);
                    encode(x, out);
                }
                out.push(b'u');
            }
        }
        Py::Array(shape, data) => {
            out.extend(b"cnumpy\narray\n");
            out.extend(b"cnumpy\nndarray\n");
            out.push(b'(');
            out.push(b'(');
            for s in shape {
                int_op(*s as i64, out);
            }
            out.push(b't');
            str_op("<f8", out);
            out.push(b'B'); // BINBYTES
            out.extend(((data.len() * 8) as u32).to_le_bytes());
            for x in data {
                out.extend(x.to_le_bytes());
            }
            out.push(b't');
            out.push(b'R'); // numpy.ndarray(shape, '<f8', buffer)
            out.push(0x85); // TUPLE1
            out.push(b'R'); // numpy.array(...): a writable copy
        }
    }
}

/// A value decoded from a pickle: the Python types the EE3D files use, numpy arrays as
/// `f64` in C order.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// `None`.
    None,
    /// A `bool`.
    Bool(bool),
    /// An `int`.
    Int(i64),
    /// A `float`.
    Float(f64),
    /// A `str`.
    Str(String),
    /// A `bytes`.
    Bytes(Vec<u8>),
    /// A `list`.
    List(Vec<Value>),
    /// A `tuple`.
    Tuple(Vec<Value>),
    /// A `dict`.
    Dict(Vec<(Value, Value)>),
    /// A numpy array: shape and values.
    Array(Vec<usize>, Vec<f64>),
    /// A numpy dtype: kind and size (`f8`, `i4`, ...) and byte order (`<`, `>`, `|`, `=`).
    Dtype(String, char),
    /// A global (module, name) not called yet.
    Global(String, String),
    /// `numpy.core.multiarray._reconstruct(...)`, waiting for its BUILD.
    PendingArray,
}

impl Value {
    /// The item for `key` of a dict with string keys.
    pub fn get(&self, key: &str) -> Option<&Value> {
        match self {
            Value::Dict(items) => items
                .iter()
                .find(|(k, _)| matches!(k, Value::Str(s) if s == key))
                .map(|(_, v)| v),
            _ => None,
        }
    }
}

fn array_from_bytes(shape: Vec<usize>, dtype: &Value, fortran: bool, raw: &[u8]) -> Result<Value> {
    let Value::Dtype(kind, order) = dtype else {
        bail!("a numpy array without a dtype");
    };
    let size: usize = kind
        .get(1..)
        .and_then(|k| k.parse().ok())
        .filter(|s| [1, 2, 4, 8].contains(s))
        .ok_or_else(|| anyhow!("numpy dtype {kind:?}"))?;
    let n = shape
        .iter()
        .try_fold(1usize, |a, d| a.checked_mul(*d))
        .context("a numpy shape too large")?;
    ensure!(
        n.checked_mul(size) == Some(raw.len()),
        "a numpy array of {n} x {kind} holds {} bytes",
        raw.len()
    );
    let big = *order == '>';
    let mut data = Vec::with_capacity(n);
    for c in raw.chunks_exact(size) {
        let mut le = c.to_vec();
        if big {
            le.reverse();
        }
        let v = match (kind.get(..1).unwrap_or(""), size) {
            ("f", 8) => f64::from_le_bytes(le.try_into().expect("8")),
            ("f", 4) => f32::from_le_bytes(le.try_into().expect("4")) as f64,
            ("i", 8) => i64::from_le_bytes(le.try_into().expect("8")) as f64,
            ("i", 4) => i32::from_le_bytes(le.try_into().expect("4")) as f64,
            ("i", 2) => i16::from_le_bytes(le.try_into().expect("2")) as f64,
            ("i", 1) => le[0] as i8 as f64,
            ("u", 8) => u64::from_le_bytes(le.try_into().expect("8")) as f64,
            ("u", 4) => u32::from_le_bytes(le.try_into().expect("4")) as f64,
            ("u", 2) => u16::from_le_bytes(le.try_into().expect("2")) as f64,
            ("u", 1) | ("b", 1) => le[0] as f64,
            _ => bail!("numpy dtype {kind:?} is not supported"),
        };
        data.push(v);
    }
    if fortran && shape.len() > 1 {
        let mut c = vec![0.0; n];
        let mut idx = vec![0usize; shape.len()];
        for v in data {
            // idx runs in Fortran order (first axis fastest).
            let mut at = 0;
            for (d, i) in idx.iter().enumerate() {
                at = at * shape[d] + i;
            }
            c[at] = v;
            for d in 0..shape.len() {
                idx[d] += 1;
                if idx[d] < shape[d] {
                    break;
                }
                idx[d] = 0;
            }
        }
        data = c;
    }
    Ok(Value::Array(shape, data))
}

fn dims(v: &Value) -> Result<Vec<usize>> {
    match v {
        Value::Tuple(d) | Value::List(d) => d
            .iter()
            .map(|x| match x {
                Value::Int(i) if *i >= 0 => Ok(*i as usize),
                _ => bail!("a numpy shape holds {x:?}"),
            })
            .collect(),
        Value::Int(i) if *i >= 0 => Ok(vec![*i as usize]),
        _ => bail!("a numpy shape {v:?}"),
    }
}

fn dtype_of(v: &Value) -> Result<Value> {
    match v {
        Value::Dtype(..) => Ok(v.clone()),
        Value::Str(s) => {
            let (order, kind) = match s.chars().next() {
                Some(c @ ('<' | '>' | '|' | '=')) => (c, &s[1..]),
                _ => ('<', &s[..]),
            };
            Ok(Value::Dtype(kind.to_string(), order))
        }
        _ => bail!("a numpy dtype {v:?}"),
    }
}

fn call(f: Value, args: Vec<Value>) -> Result<Value> {
    let Value::Global(m, n) = &f else {
        bail!("calling {f:?}");
    };
    let numpy = m == "numpy" || m.starts_with("numpy.") || m.starts_with("numpy");
    if m == "_codecs" && n == "encode" {
        // Protocol 2 stores bytes as a latin-1 string.
        return match args.first() {
            Some(Value::Str(t)) => Ok(Value::Bytes(t.chars().map(|c| c as u32 as u8).collect())),
            _ => bail!("_codecs.encode({args:?})"),
        };
    }
    match (numpy, n.as_str()) {
        (true, "_reconstruct") => Ok(Value::PendingArray),
        (true, "dtype") => match args.first() {
            Some(Value::Str(s)) => dtype_of(&Value::Str(s.clone())),
            _ => bail!("numpy.dtype({args:?})"),
        },
        (true, "ndarray") if args.len() >= 3 => {
            let shape = dims(&args[0])?;
            let dt = dtype_of(&args[1])?;
            let Value::Bytes(raw) = &args[2] else {
                bail!("numpy.ndarray without a buffer");
            };
            array_from_bytes(shape, &dt, false, raw)
        }
        (true, "array") => args.into_iter().next().context("numpy.array()"),
        (true, "_frombuffer") if args.len() >= 4 => {
            let Value::Bytes(raw) = &args[0] else {
                bail!("_frombuffer without a buffer");
            };
            let fortran = matches!(&args[3], Value::Str(s) if s == "F");
            array_from_bytes(dims(&args[2])?, &dtype_of(&args[1])?, fortran, raw)
        }
        (true, "scalar") if args.len() >= 2 => {
            let Value::Bytes(raw) = &args[1] else {
                bail!("numpy scalar without bytes");
            };
            match array_from_bytes(vec![1], &dtype_of(&args[0])?, false, raw)? {
                Value::Array(_, d) => Ok(Value::Float(d[0])),
                _ => unreachable!(),
            }
        }
        _ => bail!("the pickle calls {m}.{n}, which hmdkit does not read"),
    }
}

fn build(obj: Value, state: Value) -> Result<Value> {
    match (obj, state) {
        (Value::PendingArray, Value::Tuple(s)) if s.len() >= 5 => {
            let raw = match &s[4] {
                Value::Bytes(b) => b.clone(),
                Value::Str(t) => t.chars().map(|c| c as u32 as u8).collect(), // protocol 2 latin-1
                other => bail!("numpy array data {other:?}"),
            };
            let fortran = matches!(s[3], Value::Bool(true) | Value::Int(1));
            array_from_bytes(dims(&s[1])?, &dtype_of(&s[2])?, fortran, &raw)
        }
        (Value::Dtype(kind, _), Value::Tuple(s)) if s.len() >= 2 => {
            let order = match &s[1] {
                Value::Str(o) => o.chars().next().unwrap_or('<'),
                _ => '<',
            };
            Ok(Value::Dtype(kind, order))
        }
        (obj, _) => Ok(obj),
    }
}

/// Decode a pickle (protocols 2 to 5) holding lists, dicts, tuples, numbers, strings and
/// numpy arrays. Anything else is an error naming what was found.
pub fn unpickle(b: &[u8]) -> Result<Value> {
    let mut stack: Vec<Value> = Vec::new();
    let mut marks: Vec<usize> = Vec::new();
    let mut memo: std::collections::HashMap<u32, Value> = Default::default();
    let mut at = 0usize;
    let take = |at: &mut usize, n: usize| -> Result<&[u8]> {
        let end = at
            .checked_add(n)
            .filter(|e| *e <= b.len())
            .context("the pickle is truncated")?;
        let s = &b[*at..end];
        *at = end;
        Ok(s)
    };
    let u32_at =
        |at: &mut usize| -> Result<u32> { Ok(u32::from_le_bytes(take(at, 4)?.try_into()?)) };
    let pop = |stack: &mut Vec<Value>| stack.pop().context("a corrupt pickle (empty stack)");
    let pop_mark = |stack: &mut Vec<Value>, marks: &mut Vec<usize>| -> Result<Vec<Value>> {
        let m = marks.pop().context("a corrupt pickle (no mark)")?;
        ensure!(m <= stack.len(), "a corrupt pickle (mark)");
        Ok(stack.split_off(m))
    };
    let line = |at: &mut usize| -> Result<String> {
        let rest = &b[*at..];
        let n = rest
            .iter()
            .position(|c| *c == b'\n')
            .context("the pickle is truncated")?;
        *at += n + 1;
        Ok(String::from_utf8_lossy(&rest[..n]).into_owned())
    };
    loop {
        let op = *take(&mut at, 1)?.first().expect("1");
        match op {
            0x80 => {
                take(&mut at, 1)?;
            }
            0x95 => {
                take(&mut at, 8)?;
            } // FRAME
            b'.' => return pop(&mut stack),
            b'(' => marks.push(stack.len()),
            b'N' => stack.push(Value::None),
            0x88 => stack.push(Value::Bool(true)),
            0x89 => stack.push(Value::Bool(false)),
            b'J' => stack.push(Value::Int(
                i32::from_le_bytes(take(&mut at, 4)?.try_into()?) as i64,
            )),
            b'K' => stack.push(Value::Int(take(&mut at, 1)?[0] as i64)),
            b'M' => stack.push(Value::Int(
                u16::from_le_bytes(take(&mut at, 2)?.try_into()?) as i64,
            )),
            0x8a => {
                let n = take(&mut at, 1)?[0] as usize;
                let d = take(&mut at, n)?;
                ensure!(n <= 8, "an integer of {n} bytes");
                let mut v = [if d.last().is_some_and(|x| x & 0x80 != 0) {
                    0xff
                } else {
                    0
                }; 8];
                v[..n].copy_from_slice(d);
                stack.push(Value::Int(i64::from_le_bytes(v)));
            }
            b'G' => stack.push(Value::Float(f64::from_be_bytes(
                take(&mut at, 8)?.try_into()?,
            ))),
            b'X' => {
                let n = u32_at(&mut at)? as usize;
                stack.push(Value::Str(
                    String::from_utf8_lossy(take(&mut at, n)?).into_owned(),
                ));
            }
            0x8c => {
                let n = take(&mut at, 1)?[0] as usize;
                stack.push(Value::Str(
                    String::from_utf8_lossy(take(&mut at, n)?).into_owned(),
                ));
            }
            0x8d => {
                let n = u64::from_le_bytes(take(&mut at, 8)?.try_into()?) as usize;
                stack.push(Value::Str(
                    String::from_utf8_lossy(take(&mut at, n)?).into_owned(),
                ));
            }
            b'B' => {
                let n = u32_at(&mut at)? as usize;
                stack.push(Value::Bytes(take(&mut at, n)?.to_vec()));
            }
            b'C' => {
                let n = take(&mut at, 1)?[0] as usize;
                stack.push(Value::Bytes(take(&mut at, n)?.to_vec()));
            }
            0x8e | 0x96 => {
                let n = u64::from_le_bytes(take(&mut at, 8)?.try_into()?) as usize;
                stack.push(Value::Bytes(take(&mut at, n)?.to_vec()));
            }
            b']' => stack.push(Value::List(Vec::new())),
            b')' => stack.push(Value::Tuple(Vec::new())),
            b'}' => stack.push(Value::Dict(Vec::new())),
            b't' => {
                let items = pop_mark(&mut stack, &mut marks)?;
                stack.push(Value::Tuple(items));
            }
            b'l' => {
                let items = pop_mark(&mut stack, &mut marks)?;
                stack.push(Value::List(items));
            }
            b'd' => {
                let items = pop_mark(&mut stack, &mut marks)?;
                ensure!(items.len() % 2 == 0, "a corrupt pickle (DICT)");
                let mut it = items.into_iter();
                let mut d = Vec::new();
                while let (Some(k), Some(v)) = (it.next(), it.next()) {
                    d.push((k, v));
                }
                stack.push(Value::Dict(d));
            }
            0x85..=0x87 => {
                let n = (op - 0x84) as usize;
                ensure!(stack.len() >= n, "a corrupt pickle (TUPLE{n})");
                let items = stack.split_off(stack.len() - n);
                stack.push(Value::Tuple(items));
            }
            b'a' | b'e' => {
                let items = if op == b'a' {
                    vec![pop(&mut stack)?]
                } else {
                    pop_mark(&mut stack, &mut marks)?
                };
                match stack.last_mut() {
                    Some(Value::List(l)) => l.extend(items),
                    _ => bail!("a corrupt pickle (APPEND to a non-list)"),
                }
            }
            b's' | b'u' => {
                let items = if op == b's' {
                    let v = pop(&mut stack)?;
                    let k = pop(&mut stack)?;
                    vec![k, v]
                } else {
                    pop_mark(&mut stack, &mut marks)?
                };
                ensure!(items.len() % 2 == 0, "a corrupt pickle (SETITEMS)");
                match stack.last_mut() {
                    Some(Value::Dict(d)) => {
                        let mut it = items.into_iter();
                        while let (Some(k), Some(v)) = (it.next(), it.next()) {
                            d.push((k, v));
                        }
                    }
                    _ => bail!("a corrupt pickle (SETITEM on a non-dict)"),
                }
            }
            b'c' => {
                let m = line(&mut at)?;
                let n = line(&mut at)?;
                stack.push(Value::Global(m, n));
            }
            0x93 => {
                let n = pop(&mut stack)?;
                let m = pop(&mut stack)?;
                match (m, n) {
                    (Value::Str(m), Value::Str(n)) => stack.push(Value::Global(m, n)),
                    _ => bail!("a corrupt pickle (STACK_GLOBAL)"),
                }
            }
            b'R' => {
                let args = pop(&mut stack)?;
                let f = pop(&mut stack)?;
                let Value::Tuple(args) = args else {
                    bail!("a corrupt pickle (REDUCE without a tuple)");
                };
                stack.push(call(f, args)?);
            }
            b'b' => {
                let state = pop(&mut stack)?;
                let obj = pop(&mut stack)?;
                stack.push(build(obj, state)?);
            }
            0x94 => {
                let top = stack.last().context("a corrupt pickle (MEMOIZE)")?.clone();
                memo.insert(memo.len() as u32, top);
            }
            b'q' | b'r' => {
                let k = if op == b'q' {
                    take(&mut at, 1)?[0] as u32
                } else {
                    u32_at(&mut at)?
                };
                let top = stack.last().context("a corrupt pickle (PUT)")?.clone();
                memo.insert(k, top);
            }
            b'h' | b'j' => {
                let k = if op == b'h' {
                    take(&mut at, 1)?[0] as u32
                } else {
                    u32_at(&mut at)?
                };
                stack.push(memo.get(&k).context("a corrupt pickle (GET)")?.clone());
            }
            0x97 => {} // NEXT_BUFFER is out-of-band: not in files
            0x98 => {} // READONLY_BUFFER
            b'0' => {
                pop(&mut stack)?;
            }
            b'2' => {
                let top = stack.last().context("a corrupt pickle (DUP)")?.clone();
                stack.push(top);
            }
            other => bail!("pickle opcode 0x{other:02x} is not supported"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn own_pickles_read_back() {
        let v = Py::List(vec![Py::Dict(vec![
            (
                "a".into(),
                Py::Array(vec![2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, f64::NAN]),
            ),
            ("n".into(), Py::Int(-70_000_000_000)),
            ("s".into(), Py::Str("x".into())),
        ])]);
        let back = unpickle(&pickle(&v)).unwrap();
        let Value::List(items) = &back else {
            panic!("{back:?}")
        };
        let Some(Value::Array(shape, d)) = items[0].get("a") else {
            panic!()
        };
        assert_eq!(shape, &vec![2, 3]);
        assert_eq!(&d[..5], &[1.0, 2.0, 3.0, 4.0, 5.0]);
        assert!(d[5].is_nan());
        assert_eq!(items[0].get("n"), Some(&Value::Int(-70_000_000_000)));
        assert_eq!(items[0].get("s"), Some(&Value::Str("x".into())));
    }

    #[test]
    fn corrupt_pickles_are_errors_not_panics() {
        let good = pickle(&Py::Array(vec![16, 3], vec![0.5; 48]));
        for cut in 0..good.len() {
            let _ = unpickle(&good[..cut]);
        }
        let mut s = 1u32;
        for _ in 0..2000 {
            let mut b = good.clone();
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            let i = s as usize % b.len();
            b[i] ^= (s >> 8) as u8 | 1;
            let _ = unpickle(&b);
        }
        assert!(unpickle(b"\x80\x03cos\nsystem\n(X\x02\x00\x00\x00lstR.").is_err());
    }
}
