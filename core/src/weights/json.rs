//! A small JSON scanner for safetensors headers: no allocation, no recursion, checked numbers.
//!
//! It reads exactly the JSON a safetensors header may hold (objects, arrays of unsigned
//! integers, strings); anything else is an error with the byte offset where it was found.
//! Strings are returned raw (between the quotes): escapes are checked for syntax but not
//! decoded, so a name or value with an escape simply never equals the plain names it is compared
//! with.

use core::fmt;

/// What was wrong in a header, at a byte offset of the JSON text.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JsonErrorKind {
    /// The text ended inside a value.
    UnexpectedEnd,
    /// Another byte was expected here (the expected one).
    Expected(u8),
    /// A value of a kind the header never holds (e.g. a float, `true`, a nested object).
    UnexpectedValue,
    /// A backslash escape that JSON does not define, or a bad `\u` escape.
    InvalidEscape,
    /// A raw control character (below 0x20) inside a string.
    ControlCharacter,
    /// An integer with a sign, a fraction, an exponent or a leading zero.
    InvalidNumber,
    /// An integer above `u64::MAX`.
    NumberOverflow,
    /// Text other than spaces after the closing brace.
    TrailingData,
    /// A tensor entry field other than `dtype`, `shape`, `data_offsets`.
    UnknownField,
    /// A tensor entry field given twice, `__metadata__` given twice, or a `__metadata__` key
    /// given twice (compared after decoding escapes, as every other JSON reader sees them).
    DuplicateField,
    /// A tensor entry without one of its three fields.
    MissingField,
    /// A shape with more dimensions than [`MAX_RANK`].
    TooManyDims,
    /// `data_offsets` with other than two entries.
    BadOffsets,
    /// More `__metadata__` entries than [`MAX_METADATA`].
    TooManyMetadata,
}

/// A header that is not the JSON a safetensors file holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct JsonError {
    /// Byte offset in the JSON text (0 = first byte after the 8-byte length).
    pub offset: usize,
    /// What was wrong there.
    pub kind: JsonErrorKind,
}

impl fmt::Display for JsonError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let what = match self.kind {
            JsonErrorKind::UnexpectedEnd => "unexpected end of header",
            JsonErrorKind::Expected(b) => {
                return write!(
                    f,
                    "header byte {}: expected '{}'",
                    self.offset,
                    char::from(b).escape_default()
                );
            }
            JsonErrorKind::UnexpectedValue => "a value a safetensors header never holds",
            JsonErrorKind::InvalidEscape => "invalid string escape",
            JsonErrorKind::ControlCharacter => "raw control character in a string",
            JsonErrorKind::InvalidNumber => "not a plain unsigned integer",
            JsonErrorKind::NumberOverflow => "integer above u64::MAX",
            JsonErrorKind::TrailingData => "data after the header object",
            JsonErrorKind::UnknownField => "unknown tensor field",
            JsonErrorKind::DuplicateField => "field given twice",
            JsonErrorKind::MissingField => "tensor entry lacks dtype, shape or data_offsets",
            JsonErrorKind::TooManyDims => "shape has more than 8 dimensions",
            JsonErrorKind::BadOffsets => "data_offsets must hold exactly two integers",
            JsonErrorKind::TooManyMetadata => "more than 64 metadata entries",
        };
        write!(f, "header byte {}: {what}", self.offset)
    }
}

/// The most dimensions a tensor shape may have.
pub const MAX_RANK: usize = 8;
/// The most key/value pairs `__metadata__` may hold.
pub const MAX_METADATA: usize = 64;

/// A cursor over the header text.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Scanner<'a> {
    text: &'a str,
    pos: usize,
}

type Result<T> = core::result::Result<T, JsonError>;

impl<'a> Scanner<'a> {
    pub(crate) fn new(text: &'a str) -> Scanner<'a> {
        Scanner { text, pos: 0 }
    }

    pub(crate) fn pos(&self) -> usize {
        self.pos
    }

    /// The text from `start` to the current position.
    pub(crate) fn since(&self, start: usize) -> Option<&'a str> {
        self.text.get(start..self.pos)
    }

    pub(crate) fn error(&self, kind: JsonErrorKind) -> JsonError {
        JsonError {
            offset: self.pos,
            kind,
        }
    }

    fn bytes(&self) -> &'a [u8] {
        self.text.as_bytes()
    }

    pub(crate) fn skip_ws(&mut self) {
        while let Some(b' ' | b'\t' | b'\n' | b'\r') = self.bytes().get(self.pos) {
            self.pos += 1;
        }
    }

    /// The next non-space byte, not consumed.
    pub(crate) fn peek(&mut self) -> Result<u8> {
        self.skip_ws();
        self.bytes()
            .get(self.pos)
            .copied()
            .ok_or(self.error(JsonErrorKind::UnexpectedEnd))
    }

    /// Consume `b` (after spaces) or fail.
    pub(crate) fn expect(&mut self, b: u8) -> Result<()> {
        if self.peek()? == b {
            self.pos += 1;
            Ok(())
        } else {
            Err(self.error(JsonErrorKind::Expected(b)))
        }
    }

    /// Consume `b` if it comes next.
    pub(crate) fn eat(&mut self, b: u8) -> Result<bool> {
        if self.peek()? == b {
            self.pos += 1;
            Ok(true)
        } else {
            Ok(false)
        }
    }

    /// After an element of an object or array: `,` (true, more follow) or `close` (false).
    pub(crate) fn comma_or(&mut self, close: u8) -> Result<bool> {
        match self.peek()? {
            b',' => {
                self.pos += 1;
                Ok(true)
            }
            b if b == close => {
                self.pos += 1;
                Ok(false)
            }
            _ => Err(self.error(JsonErrorKind::Expected(close))),
        }
    }

    /// A string, returned raw (without the quotes, escapes undecoded but checked).
    pub(crate) fn string(&mut self) -> Result<&'a str> {
        self.expect(b'"')?;
        let start = self.pos;
        loop {
            let b = *self
                .bytes()
                .get(self.pos)
                .ok_or(self.error(JsonErrorKind::UnexpectedEnd))?;
            match b {
                b'"' => break,
                b'\\' => {
                    self.pos += 1;
                    let e = *self
                        .bytes()
                        .get(self.pos)
                        .ok_or(self.error(JsonErrorKind::UnexpectedEnd))?;
                    match e {
                        b'"' | b'\\' | b'/' | b'b' | b'f' | b'n' | b'r' | b't' => {}
                        b'u' => {
                            for _ in 0..4 {
                                self.pos += 1;
                                match self.bytes().get(self.pos) {
                                    Some(h) if h.is_ascii_hexdigit() => {}
                                    Some(_) => return Err(self.error(JsonErrorKind::InvalidEscape)),
                                    None => return Err(self.error(JsonErrorKind::UnexpectedEnd)),
                                }
                            }
                        }
                        _ => return Err(self.error(JsonErrorKind::InvalidEscape)),
                    }
                }
                0..0x20 => return Err(self.error(JsonErrorKind::ControlCharacter)),
                _ => {}
            }
            self.pos += 1;
        }
        // Both ends sit next to ASCII quotes, so they are character boundaries.
        let s = self
            .text
            .get(start..self.pos)
            .ok_or(self.error(JsonErrorKind::UnexpectedEnd))?;
        self.pos += 1;
        Ok(s)
    }

    /// A plain unsigned integer (no sign, fraction, exponent or leading zero), checked.
    pub(crate) fn uint(&mut self) -> Result<u64> {
        self.skip_ws();
        let start = self.pos;
        let mut value: u64 = 0;
        while let Some(&b) = self.bytes().get(self.pos) {
            if !b.is_ascii_digit() {
                break;
            }
            value = value
                .checked_mul(10)
                .and_then(|v| v.checked_add(u64::from(b - b'0')))
                .ok_or(self.error(JsonErrorKind::NumberOverflow))?;
            self.pos += 1;
        }
        let digits = self.pos - start;
        let leading_zero = digits > 1 && self.bytes().get(start) == Some(&b'0');
        let more = matches!(
            self.bytes().get(self.pos),
            Some(b'.' | b'e' | b'E' | b'-' | b'+')
        );
        if digits == 0 || leading_zero || more {
            self.pos = start;
            return Err(self.error(if self.pos == self.text.len() {
                JsonErrorKind::UnexpectedEnd
            } else if digits == 0 && !more {
                JsonErrorKind::UnexpectedValue
            } else {
                JsonErrorKind::InvalidNumber
            }));
        }
        Ok(value)
    }

    /// An array of unsigned integers into `out`; returns how many.
    pub(crate) fn uint_array(&mut self, out: &mut [u64], too_many: JsonErrorKind) -> Result<usize> {
        self.expect(b'[')?;
        let mut n = 0;
        if self.eat(b']')? {
            return Ok(0);
        }
        loop {
            let v = self.uint()?;
            let slot = out.get_mut(n).ok_or(self.error(too_many))?;
            *slot = v;
            n += 1;
            if !self.comma_or(b']')? {
                return Ok(n);
            }
        }
    }

    /// Only spaces remain.
    pub(crate) fn end(&mut self) -> Result<()> {
        self.skip_ws();
        if self.pos == self.text.len() {
            Ok(())
        } else {
            Err(self.error(JsonErrorKind::TrailingData))
        }
    }
}

/// The characters of a raw string (as [`Scanner::string`] returns it) with its escapes decoded,
/// as any JSON reader sees them; a lone surrogate decodes to U+FFFD.
fn unescaped(raw: &str) -> impl Iterator<Item = char> + '_ {
    let mut rest = raw.chars();
    let hex4 = |rest: &mut core::str::Chars<'_>| -> Option<u32> {
        (0..4).try_fold(0u32, |v, _| Some(v * 16 + rest.next()?.to_digit(16)?))
    };
    core::iter::from_fn(move || {
        let c = rest.next()?;
        if c != '\\' {
            return Some(c);
        }
        Some(match rest.next()? {
            'b' => '\u{8}',
            'f' => '\u{c}',
            'n' => '\n',
            'r' => '\r',
            't' => '\t',
            'u' => {
                let hi = hex4(&mut rest).unwrap_or(0xFFFD);
                if (0xD800..0xDC00).contains(&hi) {
                    // A high surrogate pairs with a following `\uDC00..\uDFFF`.
                    let mut ahead = rest.clone();
                    let lo = (ahead.next() == Some('\\') && ahead.next() == Some('u'))
                        .then(|| hex4(&mut ahead))
                        .flatten()
                        .filter(|lo| (0xDC00..0xE000).contains(lo));
                    match lo {
                        Some(lo) => {
                            rest = ahead;
                            char::from_u32(0x10000 + ((hi - 0xD800) << 10) + (lo - 0xDC00))
                                .unwrap_or('\u{FFFD}')
                        }
                        None => '\u{FFFD}',
                    }
                } else {
                    char::from_u32(hi).unwrap_or('\u{FFFD}')
                }
            }
            other => other,
        })
    })
}

/// Whether two raw strings are the same text once their escapes are decoded (`"a"` and
/// `"\u0061"` are one key to Python's `json` and to serde_json, so they are one key here).
pub(crate) fn same_string(a: &str, b: &str) -> bool {
    if !a.contains('\\') && !b.contains('\\') {
        return a == b;
    }
    unescaped(a).eq(unescaped(b))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escaped_and_plain_spellings_are_the_same_string() {
        assert!(same_string("format_version", r"\u0066ormat_version"));
        assert!(same_string(r"a\nb", "a\nb"));
        assert!(same_string(r"\ud83d\ude00", "\u{1F600}"));
        assert!(same_string(r"\/", "/"));
        assert!(!same_string("precision", "precisioN"));
        assert!(!same_string(r"\u0070", "pp"));
        assert!(!same_string("ab", "a"));
    }

    #[test]
    fn strings_keep_escapes_raw_and_reject_bad_ones() {
        assert_eq!(
            Scanner::new(r#" "a\"b\u00e9" "#).string(),
            Ok(r#"a\"b\u00e9"#)
        );
        let bad = Scanner::new(r#""a\x""#).string().unwrap_err();
        assert_eq!(bad.kind, JsonErrorKind::InvalidEscape);
        let bad = Scanner::new("\"a\nb\"").string().unwrap_err();
        assert_eq!(bad.kind, JsonErrorKind::ControlCharacter);
        let bad = Scanner::new(r#""abc\u12"#).string().unwrap_err();
        assert_eq!(bad.kind, JsonErrorKind::UnexpectedEnd);
    }

    #[test]
    fn integers_are_plain_and_checked() {
        assert_eq!(Scanner::new("18446744073709551615").uint(), Ok(u64::MAX));
        let over = Scanner::new("18446744073709551616").uint().unwrap_err();
        assert_eq!(over.kind, JsonErrorKind::NumberOverflow);
        for bad in ["-1", "01", "1.5", "1e3"] {
            let e = Scanner::new(bad).uint().unwrap_err();
            assert_eq!(e.kind, JsonErrorKind::InvalidNumber, "{bad}");
        }
        assert_eq!(
            Scanner::new("true").uint().unwrap_err().kind,
            JsonErrorKind::UnexpectedValue
        );
    }
}
