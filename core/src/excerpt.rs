//! Short excerpts of user input for messages: an error about a 10 MB field quotes a few dozen
//! characters of it and says how long it was, never the whole field.

use alloc::borrow::Cow;
use alloc::format;
use alloc::string::String;

/// The most characters of user input a message quotes.
pub const EXCERPT_CHARS: usize = 60;

/// `text` when it is at most [`EXCERPT_CHARS`] characters; else its first ones, `...`, and its
/// length in bytes. Control characters (a newline in a field) are escaped, so an excerpt
/// always stays on one line.
pub fn excerpt(text: &str) -> Cow<'_, str> {
    let long = text.chars().nth(EXCERPT_CHARS).is_some();
    if !long && !text.chars().any(char::is_control) {
        return Cow::Borrowed(text);
    }
    let mut out = String::new();
    for c in text.chars().take(EXCERPT_CHARS) {
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    if long {
        out.push_str(&format!("... ({} bytes)", text.len()));
    }
    Cow::Owned(out)
}

/// A parser's (possibly multi-line) message on one line, each line cut to an excerpt: what the
/// `toml` and `csv` crates print quotes the offending input line in full.
pub fn one_line(message: &str) -> String {
    let mut out = String::new();
    for line in message.lines().map(str::trim).filter(|l| !l.is_empty()) {
        if !out.is_empty() {
            out.push_str(" | ");
        }
        out.push_str(&excerpt(line));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_text_is_quoted_whole_and_long_text_is_cut() {
        assert_eq!(excerpt("abc"), "abc");
        let long = "x".repeat(10_000_000);
        let e = excerpt(&long);
        assert!(e.len() < 100 && e.ends_with("... (10000000 bytes)"), "{e}");
        assert_eq!(excerpt("a\nb"), "a\\nb");
        // Cut at a character boundary.
        let accents = "é".repeat(100);
        let e = excerpt(&accents);
        assert!(e.starts_with(&"é".repeat(EXCERPT_CHARS)), "{e}");
    }

    #[test]
    fn multi_line_messages_become_one_short_line() {
        let m = std::format!(
            "TOML parse error at line 1\n  |\n1 | {}\n  |  ^\nbad",
            "y".repeat(500)
        );
        let l = one_line(&m);
        assert!(
            !l.contains('\n') && l.len() < 200 && l.ends_with("| bad"),
            "{l}"
        );
    }
}
