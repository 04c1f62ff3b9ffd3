//! Lines as an editor counts them: LF, CRLF and a lone CR each end one line, so that a file
//! saved on any system gives the same line numbers. Every count here is one pass over the text.

/// Whether `b` ends a line (alone, or as the CR of a CRLF).
pub fn is_line_end(b: u8) -> bool {
    b == b'\n' || b == b'\r'
}

/// The length of the line end at `bytes[at]` (2 for CRLF, 1 for LF or a lone CR), 0 if none.
pub fn line_end_len(bytes: &[u8], at: usize) -> usize {
    match (bytes.get(at), bytes.get(at + 1)) {
        (Some(b'\r'), Some(b'\n')) => 2,
        (Some(b'\r' | b'\n'), _) => 1,
        _ => 0,
    }
}

/// How many lines `bytes` ends (CRLF once): the line of the byte after them is that plus 1.
pub fn count_line_ends(bytes: &[u8]) -> usize {
    let mut n = 0;
    let mut i = 0;
    while i < bytes.len() {
        match line_end_len(bytes, i) {
            0 => i += 1,
            len => {
                n += 1;
                i += len;
            }
        }
    }
    n
}

/// The lines of `text`, each with its number (1-based) and without its line end. A text ending
/// with a line end has no empty line after it.
pub fn numbered(text: &str) -> impl Iterator<Item = (usize, &str)> {
    let bytes = text.as_bytes();
    let mut pos = 0;
    let mut line = 0;
    std::iter::from_fn(move || {
        if pos >= bytes.len() {
            return None;
        }
        let start = pos;
        while pos < bytes.len() && !is_line_end(bytes[pos]) {
            pos += 1;
        }
        let end = pos;
        pos += line_end_len(bytes, pos);
        line += 1;
        // Line ends are ASCII, so both ends are char boundaries.
        Some((line, &text[start..end]))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lf_crlf_and_lone_cr_each_end_one_line() {
        let got: Vec<_> = numbered("a\nb\r\nc\rd\r\r\ne").collect();
        assert_eq!(
            got,
            [(1, "a"), (2, "b"), (3, "c"), (4, "d"), (5, ""), (6, "e")]
        );
        assert_eq!(count_line_ends(b"a\nb\r\nc\rd\r\r\ne"), 5);
        assert_eq!(numbered("x\n").count(), 1);
        assert_eq!(numbered("").count(), 0);
        assert_eq!(line_end_len(b"\r\n", 0), 2);
        assert_eq!(line_end_len(b"\r\n", 1), 1);
        assert_eq!(line_end_len(b"x", 0), 0);
    }
}
