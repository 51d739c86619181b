//! The `.POMDP` text as tokens: words and colons, each with its line and column.

#[derive(Debug, Clone, PartialEq)]
pub(super) enum Tok<'a> {
    Colon,
    Word(&'a str),
}

pub(super) struct Token<'a> {
    pub(super) tok: Tok<'a>,
    pub(super) line: usize,
    pub(super) col: usize,
}

pub(super) fn tokenize(text: &str) -> Vec<Token<'_>> {
    let mut out = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line = match line.find('#') {
            Some(i) => &line[..i],
            None => line,
        };
        let bytes = line.as_bytes();
        let mut i = 0;
        while i < bytes.len() {
            let c = bytes[i];
            if c.is_ascii_whitespace() {
                i += 1;
            } else if c == b':' {
                out.push(Token {
                    tok: Tok::Colon,
                    line: ln + 1,
                    col: i + 1,
                });
                i += 1;
            } else {
                let start = i;
                while i < bytes.len() && !bytes[i].is_ascii_whitespace() && bytes[i] != b':' {
                    i += 1;
                }
                out.push(Token {
                    tok: Tok::Word(&line[start..i]),
                    line: ln + 1,
                    col: start + 1,
                });
            }
        }
    }
    out
}

pub(super) fn as_number(w: &str) -> Option<f64> {
    let first = w.as_bytes()[0];
    if !(first.is_ascii_digit() || first == b'-' || first == b'+' || first == b'.') {
        return None;
    }
    w.parse::<f64>().ok().filter(|v| v.is_finite())
}

pub(super) const KEYWORDS: [&str; 9] = [
    "discount",
    "values",
    "states",
    "actions",
    "observations",
    "start",
    "T",
    "O",
    "R",
];
