//! A small JSON parser for safetensors headers and the model config, without serde (no_std):
//! objects, arrays, strings (with escapes), numbers, true/false/null. Depth and size are
//! bounded by the caller's header limit; nesting deeper than [`MAX_DEPTH`] is refused.

use crate::error::{Error, Result};
use std::prelude::v1::*;

/// Deepest nesting the parser accepts.
pub const MAX_DEPTH: usize = 16;

/// A parsed JSON value (the header reader's tree; objects keep their order).
#[derive(Debug, Clone, PartialEq)]
pub enum Json {
    /// `null`.
    Null,
    /// `true` or `false`.
    Bool(bool),
    /// Any number, as f64.
    Number(f64),
    /// A string, unescaped.
    String(String),
    /// An array.
    Array(Vec<Json>),
    /// Keys in file order (duplicates refused).
    Object(Vec<(String, Json)>),
}

impl Json {
    /// The value of `key`, if this is an object that has it.
    pub fn get(&self, key: &str) -> Option<&Json> {
        match self {
            Json::Object(kv) => kv.iter().find(|(k, _)| k == key).map(|(_, v)| v),
            _ => None,
        }
    }
    /// The string, if this is one.
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Json::String(s) => Some(s),
            _ => None,
        }
    }
    /// A non-negative integer that f64 holds exactly.
    pub fn as_usize(&self) -> Option<usize> {
        match self {
            Json::Number(n) if *n >= 0.0 && *n <= 9.007_199_254_740_992e15 && libm::floor(*n) == *n => {
                Some(*n as usize)
            }
            _ => None,
        }
    }
    /// The number, if this is one.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Json::Number(n) => Some(*n),
            _ => None,
        }
    }
    /// The items, if this is an array.
    pub fn as_array(&self) -> Option<&[Json]> {
        match self {
            Json::Array(a) => Some(a),
            _ => None,
        }
    }
}

fn err(detail: String) -> Error {
    Error::InvalidArgument { op: "json", detail }
}

struct Parser<'a> {
    s: &'a [u8],
    i: usize,
}

impl Parser<'_> {
    fn ws(&mut self) {
        while self.i < self.s.len() && matches!(self.s[self.i], b' ' | b'\t' | b'\n' | b'\r') {
            self.i += 1;
        }
    }
    fn expect(&mut self, c: u8) -> Result<()> {
        self.ws();
        if self.s.get(self.i) == Some(&c) {
            self.i += 1;
            Ok(())
        } else {
            Err(err(format!("expected '{}' at byte {}", c as char, self.i)))
        }
    }
    fn value(&mut self, depth: usize) -> Result<Json> {
        if depth > MAX_DEPTH {
            return Err(err(format!("nesting deeper than {MAX_DEPTH} at byte {}", self.i)));
        }
        self.ws();
        match self.s.get(self.i) {
            Some(b'{') => {
                self.i += 1;
                let mut kv: Vec<(String, Json)> = Vec::new();
                self.ws();
                if self.s.get(self.i) == Some(&b'}') {
                    self.i += 1;
                    return Ok(Json::Object(kv));
                }
                loop {
                    self.ws();
                    let k = self.string()?;
                    if kv.iter().any(|(e, _)| *e == k) {
                        return Err(err(format!("duplicate key '{k}'")));
                    }
                    self.expect(b':')?;
                    let v = self.value(depth + 1)?;
                    kv.push((k, v));
                    self.ws();
                    match self.s.get(self.i) {
                        Some(b',') => self.i += 1,
                        Some(b'}') => {
                            self.i += 1;
                            return Ok(Json::Object(kv));
                        }
                        _ => return Err(err(format!("expected ',' or '}}' at byte {}", self.i))),
                    }
                }
            }
            Some(b'[') => {
                self.i += 1;
                let mut a = Vec::new();
                self.ws();
                if self.s.get(self.i) == Some(&b']') {
                    self.i += 1;
                    return Ok(Json::Array(a));
                }
                loop {
                    a.push(self.value(depth + 1)?);
                    self.ws();
                    match self.s.get(self.i) {
                        Some(b',') => self.i += 1,
                        Some(b']') => {
                            self.i += 1;
                            return Ok(Json::Array(a));
                        }
                        _ => return Err(err(format!("expected ',' or ']' at byte {}", self.i))),
                    }
                }
            }
            Some(b'"') => Ok(Json::String(self.string()?)),
            Some(b't') => self.word("true", Json::Bool(true)),
            Some(b'f') => self.word("false", Json::Bool(false)),
            Some(b'n') => self.word("null", Json::Null),
            Some(c) if *c == b'-' || c.is_ascii_digit() => self.number(),
            _ => Err(err(format!("unexpected byte at {}", self.i))),
        }
    }
    fn word(&mut self, w: &str, v: Json) -> Result<Json> {
        if self.s[self.i..].starts_with(w.as_bytes()) {
            self.i += w.len();
            Ok(v)
        } else {
            Err(err(format!("bad literal at byte {}", self.i)))
        }
    }
    fn number(&mut self) -> Result<Json> {
        let start = self.i;
        while self.i < self.s.len() && matches!(self.s[self.i], b'-' | b'+' | b'.' | b'e' | b'E' | b'0'..=b'9') {
            self.i += 1;
        }
        let text = core::str::from_utf8(&self.s[start..self.i]).map_err(|_| err("bad number".into()))?;
        text.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .map(Json::Number)
            .ok_or_else(|| err(format!("bad number '{text}' at byte {start}")))
    }
    fn string(&mut self) -> Result<String> {
        if self.s.get(self.i) != Some(&b'"') {
            return Err(err(format!("expected a string at byte {}", self.i)));
        }
        self.i += 1;
        let mut out = Vec::new();
        loop {
            let c = *self.s.get(self.i).ok_or_else(|| err("unterminated string".into()))?;
            self.i += 1;
            match c {
                b'"' => break,
                b'\\' => {
                    let e = *self.s.get(self.i).ok_or_else(|| err("unterminated escape".into()))?;
                    self.i += 1;
                    match e {
                        b'"' | b'\\' | b'/' => out.push(e),
                        b'n' => out.push(b'\n'),
                        b't' => out.push(b'\t'),
                        b'r' => out.push(b'\r'),
                        b'b' => out.push(8),
                        b'f' => out.push(12),
                        b'u' => {
                            let hex = self.s.get(self.i..self.i + 4).ok_or_else(|| err("short \\u escape".into()))?;
                            let hex = core::str::from_utf8(hex).map_err(|_| err("bad \\u escape".into()))?;
                            let cp = u32::from_str_radix(hex, 16).map_err(|_| err("bad \\u escape".into()))?;
                            self.i += 4;
                            let ch = char::from_u32(cp).unwrap_or('\u{FFFD}');
                            let mut buf = [0u8; 4];
                            out.extend_from_slice(ch.encode_utf8(&mut buf).as_bytes());
                        }
                        _ => return Err(err(format!("bad escape at byte {}", self.i))),
                    }
                }
                c if c < 0x20 => return Err(err(format!("control character in string at byte {}", self.i))),
                c => out.push(c),
            }
        }
        String::from_utf8(out).map_err(|_| err("string is not UTF-8".into()))
    }
}

/// Parses one JSON value filling the whole input (trailing spaces allowed).
pub fn parse(text: &[u8]) -> Result<Json> {
    let mut p = Parser { s: text, i: 0 };
    let v = p.value(0)?;
    p.ws();
    if p.i != text.len() {
        return Err(err(format!("trailing bytes after the value at byte {}", p.i)));
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_a_safetensors_header() {
        let h = br#"{"__metadata__":{"a":"x\"y\u00e9"},"w":{"dtype":"I8","shape":[2,3],"data_offsets":[0,6]}}"#;
        let v = parse(h).unwrap();
        assert_eq!(v.get("__metadata__").unwrap().get("a").unwrap().as_str(), Some("x\"y\u{e9}"));
        let w = v.get("w").unwrap();
        assert_eq!(w.get("shape").unwrap().as_array().unwrap()[1].as_usize(), Some(3));
        assert_eq!(parse(b" [1.5, -2e3, true, null] ").unwrap().as_array().unwrap()[1].as_f64(), Some(-2000.0));
    }

    #[test]
    fn malformed_input_is_an_error() {
        for bad in [&b"{"[..], b"{\"a\":1,\"a\":2}", b"[1,]", b"\"abc", b"{\"a\" 1}", b"1 2", b"nul", b"1e999", b""] {
            assert!(parse(bad).is_err(), "{:?}", core::str::from_utf8(bad));
        }
        let deep = "[".repeat(40) + &"]".repeat(40);
        assert!(parse(deep.as_bytes()).is_err());
    }
}
