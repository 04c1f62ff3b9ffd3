//! Strict CSV records, each with the line it starts on.
//!
//! RFC 4180 with any line end (LF, CRLF or a lone CR, as [`crate::lines`] counts them): fields
//! separated by commas; a field may be quoted (`"a, b"`), a quote inside it doubled (`""`), and a
//! quoted field may run over several lines. Spaces and tabs around a quoted field are allowed.
//! Everything else that a lenient reader would guess at is an error naming its line: a quote that
//! never closes (it would swallow every row after it), a quote inside an unquoted field, and text
//! between a closing quote and the next comma. Line numbers are counted in the same single pass
//! as the fields, so reading is linear in the text.

use std::borrow::Cow;

use crate::lines::{is_line_end, line_end_len};

/// One record: its fields, untrimmed and unquoted, and the line (1-based) it starts on.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Record<'a> {
    /// The line the record starts on.
    pub line: usize,
    /// The fields, quotes removed and `""` made `"`.
    pub fields: Vec<Cow<'a, str>>,
}

impl Record<'_> {
    /// Whether every field is empty or blank (an empty line, or `,,,`): such records are skipped.
    pub fn is_blank(&self) -> bool {
        self.fields.iter().all(|f| f.trim().is_empty())
    }
}

/// Malformed CSV, at a line.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CsvError {
    /// The line (1-based) where the problem is; for a quote that never closes, where it opened.
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

/// The records of a CSV text, in order; after the first error, nothing more.
pub struct Reader<'a> {
    text: &'a str,
    pos: usize,
    line: usize,
}

impl<'a> Reader<'a> {
    /// Read `text` (any byte-order mark already removed) from its first line.
    pub fn new(text: &'a str) -> Self {
        Reader {
            text,
            pos: 0,
            line: 1,
        }
    }

    fn fail(&mut self, line: usize, message: impl Into<String>) -> CsvError {
        self.pos = self.text.len();
        CsvError {
            line,
            message: message.into(),
        }
    }

    /// Skip spaces and tabs from `p`.
    fn blanks(&self, mut p: usize) -> usize {
        let b = self.text.as_bytes();
        while p < b.len() && (b[p] == b' ' || b[p] == b'\t') {
            p += 1;
        }
        p
    }

    /// The quoted field whose opening quote is at `open`: its value and the position after the
    /// closing quote. Line ends inside it are counted.
    fn quoted(&mut self, open: usize) -> Result<(Cow<'a, str>, usize), CsvError> {
        let (text, b) = (self.text, self.text.as_bytes());
        let opened_on = self.line;
        let mut p = open + 1;
        let mut seg = p;
        let mut owned: Option<String> = None;
        loop {
            while p < b.len() && b[p] != b'"' && !is_line_end(b[p]) {
                p += 1;
            }
            if p >= b.len() {
                return Err(self.fail(
                    opened_on,
                    "a quote opened on this line is never closed (it would take in every line after it)",
                ));
            }
            if b[p] == b'"' {
                if b.get(p + 1) == Some(&b'"') {
                    // `""`: keep one quote.
                    owned
                        .get_or_insert_with(String::new)
                        .push_str(&text[seg..=p]);
                    p += 2;
                    seg = p;
                    continue;
                }
                let value = match owned {
                    Some(mut s) => {
                        s.push_str(&text[seg..p]);
                        Cow::Owned(s)
                    }
                    None => Cow::Borrowed(&text[seg..p]),
                };
                return Ok((value, p + 1));
            }
            // A line end inside the field: part of the value, and one more line.
            p += line_end_len(b, p);
            self.line += 1;
        }
    }

    fn record(&mut self) -> Result<Record<'a>, CsvError> {
        let (text, b) = (self.text, self.text.as_bytes());
        let line = self.line;
        let mut fields = Vec::new();
        let mut p = self.pos;
        loop {
            let start = p;
            let lead = self.blanks(p);
            let (field, after) = if b.get(lead) == Some(&b'"') {
                let (value, after) = self.quoted(lead)?;
                (value, self.blanks(after))
            } else {
                while p < b.len() && b[p] != b',' && !is_line_end(b[p]) {
                    if b[p] == b'"' {
                        let n = fields.len() + 1;
                        return Err(self.fail(
                            self.line,
                            format!(
                                "field {n}: a quote inside an unquoted field (quote the whole field and double the quotes inside it)"
                            ),
                        ));
                    }
                    p += 1;
                }
                (Cow::Borrowed(&text[start..p]), p)
            };
            fields.push(field);
            p = after;
            match b.get(p) {
                None => break,
                Some(b',') => p += 1,
                Some(&c) if is_line_end(c) => {
                    p += line_end_len(b, p);
                    self.line += 1;
                    break;
                }
                Some(_) => {
                    let n = fields.len();
                    return Err(self.fail(
                        self.line,
                        format!("field {n}: text after its closing quote (expected a comma or the line's end)"),
                    ));
                }
            }
        }
        self.pos = p;
        Ok(Record { line, fields })
    }
}

impl<'a> Iterator for Reader<'a> {
    type Item = Result<Record<'a>, CsvError>;

    fn next(&mut self) -> Option<Self::Item> {
        (self.pos < self.text.len()).then(|| self.record())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn records(text: &str) -> Result<Vec<(usize, Vec<String>)>, CsvError> {
        Reader::new(text)
            .map(|r| r.map(|r| (r.line, r.fields.iter().map(|f| f.to_string()).collect())))
            .collect()
    }

    fn rec(line: usize, fields: &[&str]) -> (usize, Vec<String>) {
        (line, fields.iter().map(|f| f.to_string()).collect())
    }

    #[test]
    fn fields_quotes_and_lines_follow_rfc_4180_with_any_line_end() {
        let got = records("a,b\r\n\"x, \"\"y\"\"\" ,\"2\nlines\"\r3,\n\n").unwrap();
        assert_eq!(
            got,
            [
                rec(1, &["a", "b"]),
                rec(2, &["x, \"y\"", "2\nlines"]),
                rec(4, &["3", ""]),
                rec(5, &[""]),
            ]
        );
        assert!(matches!(
            &Reader::new("\"a\"").next().unwrap().unwrap().fields[0],
            Cow::Borrowed("a")
        ));
    }

    #[test]
    fn an_unterminated_quote_is_an_error_where_it_opened() {
        let e = records("a,b\r1,\"2\r3,4\r5,6\r").unwrap_err();
        assert_eq!(e.line, 2);
        assert!(e.message.contains("never closed"), "{}", e.message);
    }

    #[test]
    fn stray_quotes_and_text_after_a_closing_quote_are_errors() {
        let e = records("a,b\n1,2\"3\n").unwrap_err();
        assert_eq!(
            (e.line, e.message.starts_with("field 2: a quote inside")),
            (2, true)
        );
        let e = records("a\n\"1\nx\"y,2\n").unwrap_err();
        assert_eq!(
            (e.line, e.message.starts_with("field 1: text after")),
            (3, true)
        );
        // Nothing after an error.
        let mut r = Reader::new("\"\n1,2\n");
        assert!(r.next().unwrap().is_err());
        assert!(r.next().is_none());
    }
}
