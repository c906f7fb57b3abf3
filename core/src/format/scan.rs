//! The safetensors header read in place, without allocating: for loading a model on a board or
//! through the C ABI, where there is no heap. [`Header::parse`] checks the whole header once
//! (JSON syntax, every tensor entry: known dtype, shape, data range inside the file, size equal
//! to the shape's, no two entries sharing a name or a byte); [`Header::tensor`] and
//! [`Header::meta`] then find one entry by name. Faults are static descriptions
//! ([`Fault`]), so a bad file costs no memory either.
//!
//! The same grammar as [`super::json`] (RFC 8259; strings compared after unescaping), limited
//! to what headers need: nesting at most [`MAX_DEPTH`] deep, shapes of at most [`MAX_DIMS`]
//! dimensions.

use super::limits::{MAX_HEADER, MAX_TENSORS};
use super::safetensors::Dtype;
use crate::list::List;

/// Deepest nesting accepted.
pub const MAX_DEPTH: usize = 16;
/// Most dimensions of one tensor.
pub const MAX_DIMS: usize = 8;

/// What is wrong with a file, as a fixed sentence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fault(pub &'static str);

type R<T> = core::result::Result<T, Fault>;

/// A cursor over JSON text.
#[derive(Clone, Copy)]
pub(crate) struct Cursor<'a> {
    s: &'a [u8],
    i: usize,
}

impl<'a> Cursor<'a> {
    pub(crate) fn new(s: &'a [u8]) -> Cursor<'a> {
        Cursor { s, i: 0 }
    }

    fn ws(&mut self) {
        while let Some(b' ' | b'\t' | b'\n' | b'\r') = self.s.get(self.i) {
            self.i += 1;
        }
    }

    fn peek(&mut self) -> Option<u8> {
        self.ws();
        self.s.get(self.i).copied()
    }

    fn eat(&mut self, b: u8, what: &'static str) -> R<()> {
        if self.peek() == Some(b) {
            self.i += 1;
            Ok(())
        } else {
            Err(Fault(what))
        }
    }

    /// A string's raw (still escaped) content; the escapes are checked.
    pub(crate) fn string(&mut self) -> R<&'a [u8]> {
        self.eat(b'"', "JSON: expected a string")?;
        let start = self.i;
        loop {
            match self.s.get(self.i) {
                None => return Err(Fault("JSON: unterminated string")),
                Some(b'"') => break,
                Some(b'\\') => match self.s.get(self.i + 1) {
                    Some(b'"' | b'\\' | b'/' | b'b' | b'f' | b'n' | b'r' | b't') => self.i += 2,
                    Some(b'u') => {
                        let hex = self.s.get(self.i + 2..self.i + 6).ok_or(Fault("JSON: short \\u escape"))?;
                        if !hex.iter().all(u8::is_ascii_hexdigit) {
                            return Err(Fault("JSON: bad \\u escape"));
                        }
                        self.i += 6;
                    }
                    _ => return Err(Fault("JSON: bad escape")),
                },
                Some(&c) if c < 0x20 => return Err(Fault("JSON: control character in a string")),
                Some(_) => self.i += 1,
            }
        }
        let raw = &self.s[start..self.i];
        self.i += 1;
        // Decoding checks the \u escapes (surrogates) and UTF-8 once, here.
        Unescaped::new(raw).try_for_each(|c| c.map(|_| ()))?;
        Ok(raw)
    }

    /// A number's text.
    fn number(&mut self) -> R<&'a str> {
        self.ws();
        let start = self.i;
        while let Some(b'0'..=b'9' | b'-' | b'+' | b'.' | b'e' | b'E') = self.s.get(self.i) {
            self.i += 1;
        }
        let text = core::str::from_utf8(&self.s[start..self.i]).map_err(|_| Fault("JSON: bad number"))?;
        if text.is_empty() || text.parse::<f64>().is_err() || text.starts_with('+') {
            return Err(Fault("JSON: bad number"));
        }
        Ok(text)
    }

    pub(crate) fn uint(&mut self) -> R<usize> {
        self.number()?.parse::<usize>().map_err(|_| Fault("JSON: expected a non-negative integer"))
    }

    pub(crate) fn float(&mut self) -> R<f64> {
        self.number()?.parse::<f64>().map_err(|_| Fault("JSON: bad number"))
    }

    fn literal(&mut self, word: &[u8]) -> R<()> {
        self.ws();
        if self.s[self.i..].starts_with(word) {
            self.i += word.len();
            Ok(())
        } else {
            Err(Fault("JSON: unexpected character"))
        }
    }

    /// Skips one value of any kind.
    fn skip(&mut self, depth: usize) -> R<()> {
        if depth > MAX_DEPTH {
            return Err(Fault("JSON: nested too deeply"));
        }
        match self.peek() {
            Some(b'"') => self.string().map(|_| ()),
            Some(b'{') => self.members(depth, |c, _| c.skip(depth + 1)),
            Some(b'[') => self.items(|c| c.skip(depth + 1)),
            Some(b't') => self.literal(b"true"),
            Some(b'f') => self.literal(b"false"),
            Some(b'n') => self.literal(b"null"),
            Some(_) => self.number().map(|_| ()),
            None => Err(Fault("JSON: unexpected end")),
        }
    }

    /// An object: `f(cursor at the value, raw key)` for each member, which must consume the value.
    pub(crate) fn members(&mut self, depth: usize, mut f: impl FnMut(&mut Self, &'a [u8]) -> R<()>) -> R<()> {
        if depth > MAX_DEPTH {
            return Err(Fault("JSON: nested too deeply"));
        }
        self.eat(b'{', "JSON: expected an object")?;
        if self.peek() == Some(b'}') {
            self.i += 1;
            return Ok(());
        }
        loop {
            let key = self.string()?;
            self.eat(b':', "JSON: expected ':'")?;
            f(self, key)?;
            match self.peek() {
                Some(b',') => self.i += 1,
                Some(b'}') => {
                    self.i += 1;
                    return Ok(());
                }
                _ => return Err(Fault("JSON: expected ',' or '}'")),
            }
        }
    }

    /// An array: `f` for each item, which must consume it.
    pub(crate) fn items(&mut self, mut f: impl FnMut(&mut Self) -> R<()>) -> R<()> {
        self.eat(b'[', "JSON: expected an array")?;
        if self.peek() == Some(b']') {
            self.i += 1;
            return Ok(());
        }
        loop {
            f(self)?;
            match self.peek() {
                Some(b',') => self.i += 1,
                Some(b']') => {
                    self.i += 1;
                    return Ok(());
                }
                _ => return Err(Fault("JSON: expected ',' or ']'")),
            }
        }
    }

    /// A string value, unescaped into `buf`.
    pub(crate) fn string_into<'b>(&mut self, buf: &'b mut [u8]) -> R<&'b str> {
        let raw = self.string()?;
        unescape(raw, buf)
    }

    /// Nothing but white space left.
    pub(crate) fn end(&mut self) -> R<()> {
        if self.peek().is_some() {
            return Err(Fault("JSON: text after the value"));
        }
        Ok(())
    }
}

/// The characters of a raw JSON string, escapes decoded.
struct Unescaped<'a> {
    raw: &'a [u8],
    i: usize,
}

impl<'a> Unescaped<'a> {
    fn new(raw: &'a [u8]) -> Self {
        Unescaped { raw, i: 0 }
    }
    fn hex4(&self, at: usize) -> R<u32> {
        let h = self.raw.get(at..at + 4).ok_or(Fault("JSON: short \\u escape"))?;
        let s = core::str::from_utf8(h).map_err(|_| Fault("JSON: bad \\u escape"))?;
        u32::from_str_radix(s, 16).map_err(|_| Fault("JSON: bad \\u escape"))
    }
}

impl Iterator for Unescaped<'_> {
    type Item = R<char>;
    fn next(&mut self) -> Option<R<char>> {
        let b = *self.raw.get(self.i)?;
        if b != b'\\' {
            // One UTF-8 character.
            let len = match b {
                0x00..=0x7F => 1,
                0xC0..=0xDF => 2,
                0xE0..=0xEF => 3,
                0xF0..=0xF7 => 4,
                _ => return Some(Err(Fault("string is not UTF-8"))),
            };
            let Some(bytes) = self.raw.get(self.i..self.i + len) else {
                return Some(Err(Fault("string is not UTF-8")));
            };
            self.i += len;
            return Some(
                core::str::from_utf8(bytes)
                    .map_err(|_| Fault("string is not UTF-8"))
                    .map(|s| s.chars().next().expect("one character")),
            );
        }
        let e = *self.raw.get(self.i + 1)?;
        self.i += 2;
        let c = match e {
            b'"' => '"',
            b'\\' => '\\',
            b'/' => '/',
            b'b' => '\u{8}',
            b'f' => '\u{c}',
            b'n' => '\n',
            b'r' => '\r',
            b't' => '\t',
            b'u' => {
                let hi = match self.hex4(self.i) {
                    Ok(v) => v,
                    Err(f) => return Some(Err(f)),
                };
                self.i += 4;
                let code = if (0xD800..0xDC00).contains(&hi) {
                    if self.raw.get(self.i..self.i + 2) != Some(b"\\u") {
                        return Some(Err(Fault("JSON: lone surrogate")));
                    }
                    let lo = match self.hex4(self.i + 2) {
                        Ok(v) if (0xDC00..0xE000).contains(&v) => v,
                        _ => return Some(Err(Fault("JSON: lone surrogate"))),
                    };
                    self.i += 6;
                    0x10000 + ((hi - 0xD800) << 10) + (lo - 0xDC00)
                } else {
                    hi
                };
                match char::from_u32(code) {
                    Some(c) => c,
                    None => return Some(Err(Fault("JSON: lone surrogate"))),
                }
            }
            _ => return Some(Err(Fault("JSON: bad escape"))),
        };
        Some(Ok(c))
    }
}

/// True if the raw JSON string equals `s` once unescaped.
fn raw_eq(raw: &[u8], s: &str) -> bool {
    if !raw.contains(&b'\\') {
        return raw == s.as_bytes();
    }
    let mut want = s.chars();
    for c in Unescaped::new(raw) {
        match (c, want.next()) {
            (Ok(a), Some(b)) if a == b => {}
            _ => return false,
        }
    }
    want.next().is_none()
}

/// The raw JSON string unescaped into `buf`.
fn unescape<'b>(raw: &[u8], buf: &'b mut [u8]) -> R<&'b str> {
    let mut n = 0;
    for c in Unescaped::new(raw) {
        let c = c?;
        let len = c.len_utf8();
        let slot = buf.get_mut(n..n + len).ok_or(Fault("a metadata value is longer than the buffer given"))?;
        c.encode_utf8(slot);
        n += len;
    }
    core::str::from_utf8(&buf[..n]).map_err(|_| Fault("string is not UTF-8"))
}

/// One tensor entry, its data borrowed from the file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawTensor<'a> {
    /// Its element type.
    pub dtype: Dtype,
    /// Its shape.
    pub shape: List<usize, MAX_DIMS>,
    /// Its data, borrowed from the file.
    pub bytes: &'a [u8],
}

/// A checked safetensors header over the file's bytes.
#[derive(Debug, Clone, Copy)]
pub struct Header<'a> {
    json: &'a [u8],
    data: &'a [u8],
}

fn dtype_of(raw: &[u8]) -> R<Dtype> {
    Ok(match raw {
        b"F32" => Dtype::F32,
        b"I32" => Dtype::I32,
        b"I8" => Dtype::I8,
        b"U8" => Dtype::U8,
        _ => return Err(Fault("a tensor has a dtype other than F32, I32, I8, U8")),
    })
}

/// A tensor entry's value: `{"dtype", "shape", "data_offsets"}` (other fields are refused).
fn tensor_entry<'a>(c: &mut Cursor<'_>, data: &'a [u8]) -> R<RawTensor<'a>> {
    let (mut dtype, mut shape, mut range) = (None, None, None);
    c.members(1, |c, key| {
        match key {
            b"dtype" => dtype = Some(dtype_of(c.string()?)?),
            b"shape" => {
                let mut s = List::new();
                c.items(
                    |c| if s.push(c.uint()?) { Ok(()) } else { Err(Fault("a tensor has more than 8 dimensions")) },
                )?;
                shape = Some(s);
            }
            b"data_offsets" => {
                let mut o: List<usize, 2> = List::new();
                c.items(|c| if o.push(c.uint()?) { Ok(()) } else { Err(Fault("data_offsets is not [begin, end]")) })?;
                if o.len() != 2 {
                    return Err(Fault("data_offsets is not [begin, end]"));
                }
                range = Some((o[0], o[1]));
            }
            _ => return Err(Fault("a tensor entry has a field other than dtype, shape, data_offsets")),
        }
        Ok(())
    })?;
    let (Some(dtype), Some(shape), Some((b, e))) = (dtype, shape, range) else {
        return Err(Fault("a tensor entry lacks dtype, shape or data_offsets"));
    };
    if b > e || e > data.len() {
        return Err(Fault("a tensor's data_offsets lie outside the data"));
    }
    let elems = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
    if elems.and_then(|n| n.checked_mul(dtype.size())) != Some(e - b) {
        return Err(Fault("a tensor's shape does not match its byte range"));
    }
    Ok(RawTensor { dtype, shape, bytes: &data[b..e] })
}

impl<'a> Header<'a> {
    /// Checks the layout and every entry of `file`'s header (see the module docs).
    pub fn parse(file: &'a [u8]) -> R<Header<'a>> {
        if file.len() < 8 {
            return Err(Fault("too short for the 8-byte header length"));
        }
        let n = u64::from_le_bytes(file[..8].try_into().expect("8 bytes"));
        if n > MAX_HEADER as u64 || n as usize > file.len() - 8 {
            return Err(Fault("the header length exceeds the file or the limit"));
        }
        let json = &file[8..8 + n as usize];
        let h = Header { json, data: &file[8 + n as usize..] };
        let mut c = Cursor::new(json);
        let mut count = 0usize;
        c.members(0, |c, key| {
            if raw_eq(key, "__metadata__") {
                return c.members(1, |c, _| c.string().map(|_| ()));
            }
            count += 1;
            if count > MAX_TENSORS {
                return Err(Fault("more tensors than the limit"));
            }
            tensor_entry(c, h.data).map(|_| ())
        })?;
        c.end()?;
        // No two entries share a name or a byte (quadratic, allocation-free: headers are short).
        let mut outer = Cursor::new(json);
        let mut index = 0usize;
        outer.members(0, |c, key| {
            index += 1;
            if raw_eq(key, "__metadata__") {
                return c.skip(1);
            }
            let me = tensor_entry(c, h.data)?;
            let mut inner = Cursor::new(json);
            let mut j = 0usize;
            inner.members(0, |c2, key2| {
                j += 1;
                if j <= index || raw_eq(key2, "__metadata__") {
                    return c2.skip(1);
                }
                let other = tensor_entry(c2, h.data)?;
                if Unescaped::new(key).map(|c| c.ok()).eq(Unescaped::new(key2).map(|c| c.ok())) {
                    return Err(Fault("two tensors have the same name"));
                }
                let (a0, b0) = (me.bytes.as_ptr() as usize, other.bytes.as_ptr() as usize);
                if !me.bytes.is_empty()
                    && !other.bytes.is_empty()
                    && a0 < b0 + other.bytes.len()
                    && b0 < a0 + me.bytes.len()
                {
                    return Err(Fault("two tensors share bytes"));
                }
                Ok(())
            })
        })?;
        Ok(h)
    }

    /// The tensor named `name`, if the file has one.
    pub fn tensor(&self, name: &str) -> R<Option<RawTensor<'a>>> {
        let mut found = None;
        Cursor::new(self.json).members(0, |c, key| {
            if found.is_none() && !raw_eq(key, "__metadata__") && raw_eq(key, name) {
                found = Some(tensor_entry(c, self.data)?);
                Ok(())
            } else {
                c.skip(1)
            }
        })?;
        Ok(found)
    }

    /// The metadata value of `key`, unescaped into `buf`, if the file has it.
    pub fn meta<'b>(&self, key: &str, buf: &'b mut [u8]) -> R<Option<&'b str>> {
        let mut at: Option<Cursor<'a>> = None;
        Cursor::new(self.json).members(0, |c, k| {
            if raw_eq(k, "__metadata__") {
                c.members(1, |c, mk| {
                    if at.is_none() && raw_eq(mk, key) {
                        at = Some(*c);
                    }
                    c.string().map(|_| ())
                })
            } else {
                c.skip(1)
            }
        })?;
        match at {
            None => Ok(None),
            Some(mut c) => c.string_into(buf).map(Some),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::format::safetensors::{serialize, SafeTensors};
    use std::prelude::v1::*;

    fn sample() -> Vec<u8> {
        serialize(
            &[
                ("w".into(), Dtype::F32, vec![2, 3], (0..24).collect()),
                ("b\u{e9}".into(), Dtype::I8, vec![4], vec![1, 2, 3, 4]),
            ],
            &[("config".into(), "{\"a\":[1,2],\"s\":\"x\\\"y\"}".into()), ("checksum".into(), "crc32:00000000".into())],
        )
    }

    #[test]
    fn finds_what_the_full_reader_finds() {
        let file = sample();
        let full = SafeTensors::parse(&file).unwrap();
        let h = Header::parse(&file).unwrap();
        for t in &full.tensors {
            let raw = h.tensor(&t.name).unwrap().unwrap();
            assert_eq!((raw.dtype, &*raw.shape, raw.bytes), (t.dtype, &t.shape[..], t.bytes));
        }
        assert_eq!(h.tensor("missing").unwrap(), None);
        let mut buf = [0u8; 64];
        assert_eq!(h.meta("config", &mut buf).unwrap(), full.meta("config"));
        assert_eq!(h.meta("nope", &mut buf).unwrap(), None);
        let mut small = [0u8; 4];
        assert!(h.meta("config", &mut small).is_err(), "a value longer than the buffer is a fault");
    }

    #[test]
    fn refuses_what_the_full_reader_refuses() {
        let file = sample();
        let n = u64::from_le_bytes(file[..8].try_into().unwrap()) as usize;
        let edit = |from: &str, to: &str| {
            let header = std::str::from_utf8(&file[8..8 + n]).unwrap().replacen(from, to, 1);
            let mut out = (header.len() as u64).to_le_bytes().to_vec();
            out.extend_from_slice(header.as_bytes());
            out.extend_from_slice(&file[8 + n..]);
            out
        };
        for (from, to) in [
            ("\"F32\"", "\"F64\""),
            ("[2,3]", "[2,4]"),
            ("\"data_offsets\":[0,24]", "\"data_offsets\":[0,25]"),
            ("\"data_offsets\":[24,28]", "\"data_offsets\":[20,24]"),
            ("\"b\u{e9}\"", "\"w\""),
            ("\"b\u{e9}\"", "\"\\u0077\""),
            ("{", "["),
            ("\"dtype\"", "\"kind\""),
        ] {
            let bad = edit(from, to);
            assert_ne!(bad, file, "{from} -> {to} changed nothing");
            assert!(Header::parse(&bad).is_err(), "{from} -> {to} accepted");
            assert!(SafeTensors::parse(&bad).is_err(), "{from} -> {to}: the full reader accepts it");
        }
        assert!(Header::parse(&file[..7]).is_err());
        let mut long = file.clone();
        long[..8].copy_from_slice(&(u64::MAX).to_le_bytes());
        assert!(Header::parse(&long).is_err());
    }
}
