//! [`Text`]: a short string in a fixed buffer, for values quoted in `Copy` errors.

use core::fmt;

/// The most bytes a [`Text`] keeps.
pub const TEXT_CAP: usize = 64;

/// Up to [`TEXT_CAP`] bytes of text; longer text is cut at a character boundary. Built with
/// [`Text::new`] or with `write!` (it implements [`fmt::Write`], never failing).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Text {
    buf: [u8; TEXT_CAP],
    len: usize,
}

impl Text {
    /// Empty text.
    pub const EMPTY: Text = Text {
        buf: [0; TEXT_CAP],
        len: 0,
    };

    /// `s`, cut to [`TEXT_CAP`] bytes.
    pub fn new(s: &str) -> Text {
        let mut t = Text::EMPTY;
        t.push(s);
        t
    }

    fn push(&mut self, s: &str) {
        let room = TEXT_CAP - self.len;
        let mut n = s.len().min(room);
        while !s.is_char_boundary(n) {
            n -= 1;
        }
        self.buf[self.len..self.len + n].copy_from_slice(&s.as_bytes()[..n]);
        self.len += n;
    }

    /// The text.
    pub fn as_str(&self) -> &str {
        // Only whole characters are ever copied in.
        core::str::from_utf8(&self.buf[..self.len]).unwrap_or("")
    }
}

impl fmt::Write for Text {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        self.push(s);
        Ok(())
    }
}

impl fmt::Display for Text {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl fmt::Debug for Text {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::fmt::Write;

    #[test]
    fn long_text_is_cut_at_a_character_boundary() {
        let mut t = Text::new("é");
        for _ in 0..40 {
            write!(t, "é").unwrap();
        }
        assert_eq!(t.as_str().len(), 64);
        assert!(t.as_str().chars().all(|c| c == 'é'));
    }
}
