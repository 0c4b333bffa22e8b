//! A writer of the pickle opcodes a state dict needs, at protocol 2 (what `torch.save` uses): globals,
//! strings, integers, booleans, tuples, persistent ids, calls and dict items. It writes no memo (`BINPUT`): a
//! state dict refers to nothing twice, and unpicklers do not need one.

/// Pickle protocol 2's opcodes used here (names as in CPython's `pickletools`).
mod op {
    pub const PROTO: u8 = 0x80;
    pub const GLOBAL: u8 = b'c';
    pub const MARK: u8 = b'(';
    pub const STOP: u8 = b'.';
    pub const BINUNICODE: u8 = b'X';
    pub const BININT: u8 = b'J';
    pub const BININT1: u8 = b'K';
    pub const BININT2: u8 = b'M';
    pub const LONG1: u8 = 0x8a;
    pub const NEWTRUE: u8 = 0x88;
    pub const NEWFALSE: u8 = 0x89;
    pub const EMPTY_TUPLE: u8 = b')';
    pub const TUPLE: u8 = b't';
    pub const TUPLE1: u8 = 0x85;
    pub const TUPLE2: u8 = 0x86;
    pub const TUPLE3: u8 = 0x87;
    pub const BINPERSID: u8 = b'Q';
    pub const REDUCE: u8 = b'R';
    pub const SETITEMS: u8 = b'u';
}

/// Items per `SETITEMS`, as CPython batches them.
pub const BATCH: usize = 1000;

/// A pickle being written.
#[derive(Debug, Default)]
pub struct PickleWriter {
    buf: Vec<u8>,
}

impl PickleWriter {
    /// A pickle that starts with `PROTO 2`.
    pub fn new() -> Self {
        PickleWriter {
            buf: vec![op::PROTO, 2],
        }
    }

    /// Ends the pickle with `STOP` and returns its bytes.
    pub fn finish(mut self) -> Vec<u8> {
        self.buf.push(op::STOP);
        self.buf
    }

    /// `GLOBAL module name`: pushes a class or function.
    pub fn global(&mut self, module: &str, name: &str) {
        debug_assert!(!module.contains('\n') && !name.contains('\n'));
        self.buf.push(op::GLOBAL);
        for part in [module, name] {
            self.buf.extend_from_slice(part.as_bytes());
            self.buf.push(b'\n');
        }
    }

    pub fn mark(&mut self) {
        self.buf.push(op::MARK);
    }

    /// A `str` (`BINUNICODE`: 4-byte little-endian length and UTF-8).
    pub fn string(&mut self, s: &str) {
        let len = u32::try_from(s.len()).expect("strings of a state dict are short");
        self.buf.push(op::BINUNICODE);
        self.buf.extend_from_slice(&len.to_le_bytes());
        self.buf.extend_from_slice(s.as_bytes());
    }

    /// An `int`, in the shortest form CPython picks: `BININT1`, `BININT2`, `BININT`, else `LONG1`.
    pub fn int(&mut self, v: i64) {
        if (0..256).contains(&v) {
            self.buf.extend_from_slice(&[op::BININT1, v as u8]);
        } else if (0..65536).contains(&v) {
            self.buf.push(op::BININT2);
            self.buf.extend_from_slice(&(v as u16).to_le_bytes());
        } else if let Ok(v) = i32::try_from(v) {
            self.buf.push(op::BININT);
            self.buf.extend_from_slice(&v.to_le_bytes());
        } else {
            // LONG1: the two's complement little-endian bytes, as few as keep the sign.
            let bytes = v.to_le_bytes();
            let mut n = 8;
            while n > 1 {
                let top = bytes[n - 1];
                let below_sign = bytes[n - 2] & 0x80;
                if (top == 0 && below_sign == 0) || (top == 0xff && below_sign != 0) {
                    n -= 1;
                } else {
                    break;
                }
            }
            self.buf.extend_from_slice(&[op::LONG1, n as u8]);
            self.buf.extend_from_slice(&bytes[..n]);
        }
    }

    pub fn bool(&mut self, v: bool) {
        self.buf.push(if v { op::NEWTRUE } else { op::NEWFALSE });
    }

    /// Turns the top `n` values into a tuple (`n` ≤ 3 without a mark; otherwise they must follow a
    /// [`mark`](Self::mark)).
    pub fn tuple(&mut self, n: usize) {
        match n {
            0 => self.buf.push(op::EMPTY_TUPLE),
            1 => self.buf.push(op::TUPLE1),
            2 => self.buf.push(op::TUPLE2),
            3 => self.buf.push(op::TUPLE3),
            _ => self.buf.push(op::TUPLE),
        }
    }

    /// A tuple of integers (a tensor's size or stride).
    pub fn int_tuple(&mut self, values: &[usize]) {
        if values.len() > 3 {
            self.mark();
        }
        for &v in values {
            self.int(v as i64);
        }
        self.tuple(values.len());
    }

    /// `BINPERSID`: the top value becomes a persistent id.
    pub fn persistent_id(&mut self) {
        self.buf.push(op::BINPERSID);
    }

    /// `REDUCE`: calls the callable below the top with the top tuple as arguments.
    pub fn reduce(&mut self) {
        self.buf.push(op::REDUCE);
    }

    /// `SETITEMS`: the key/value pairs since the last mark go into the dict below it.
    pub fn set_items(&mut self) {
        self.buf.push(op::SETITEMS);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn body(f: impl FnOnce(&mut PickleWriter)) -> Vec<u8> {
        let mut w = PickleWriter::new();
        f(&mut w);
        let b = w.finish();
        b[2..b.len() - 1].to_vec()
    }

    #[test]
    fn integers_take_cpythons_shortest_forms() {
        // pickle.dumps(v, 2) in CPython: K, M, J, then LONG1 with a minimal two's complement.
        assert_eq!(body(|w| w.int(7)), b"K\x07");
        assert_eq!(body(|w| w.int(1000)), b"M\xe8\x03");
        assert_eq!(body(|w| w.int(-1)), b"J\xff\xff\xff\xff");
        assert_eq!(body(|w| w.int(70000)), b"Jp\x11\x01\x00");
        assert_eq!(body(|w| w.int(1 << 31)), b"\x8a\x05\x00\x00\x00\x80\x00");
        assert_eq!(
            body(|w| w.int(-(1 << 31) - 1)),
            b"\x8a\x05\xff\xff\xff\x7f\xff"
        );
        assert_eq!(
            body(|w| w.int(i64::MAX)),
            b"\x8a\x08\xff\xff\xff\xff\xff\xff\xff\x7f"
        );
    }

    #[test]
    fn strings_tuples_and_globals() {
        assert_eq!(body(|w| w.string("é")), b"X\x02\x00\x00\x00\xc3\xa9");
        assert_eq!(body(|w| w.int_tuple(&[])), b")");
        assert_eq!(body(|w| w.int_tuple(&[2, 3])), b"K\x02K\x03\x86");
        assert_eq!(
            body(|w| w.int_tuple(&[1, 2, 3, 4])),
            b"(K\x01K\x02K\x03K\x04t"
        );
        assert_eq!(
            body(|w| w.global("collections", "OrderedDict")),
            b"ccollections\nOrderedDict\n"
        );
        assert_eq!(PickleWriter::new().finish(), b"\x80\x02.");
    }
}
