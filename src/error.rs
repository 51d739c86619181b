//! Typed errors of the library. Every error that a person's input can cause names the
//! file, line, key or value, and is one line long; `main` maps them to exit status 2.

use std::path::PathBuf;

/// Where in a text input something went wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct Span {
    pub file: PathBuf,
    pub line: usize,
    pub col: usize,
}

impl std::fmt::Display for Span {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}:{}", self.file.display(), self.line, self.col)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A malformed text input (map, `.POMDP`, config) at a known position.
    #[error("{span}: {}", clip_quoted(msg))]
    Parse { span: Span, msg: String },
    /// A well-formed input whose content is invalid (a value out of range, a key unknown...).
    #[error("{}: {}", clip_quoted(origin), clip_quoted(msg))]
    Invalid { origin: String, msg: String },
    /// Reading or writing a file failed. The OS error is part of the message, not a separate
    /// source, so an error chain prints it once.
    #[error("{}: {cause}", path.display())]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    /// Learning produced a non-finite Q-value: theta or a belief left the numbers. Not bad
    /// input in itself, so it has its own exit status (3).
    #[error(
        "learning diverged after {transitions} transitions: {what} (lower learn.alpha0 or check the model)"
    )]
    Diverged { transitions: u64, what: String },
    /// The GPU failed: no device, a lost device, a readback that did not complete. Not bad
    /// input, so it has its own exit status (4).
    #[error("GPU device fault: {0}")]
    Device(String),
    /// A model or table that would not fit the memory limit, estimated before allocating.
    #[error(
        "{what} needs {need} bytes, more than the limit of {limit} bytes (set memory_limit_bytes to raise it)"
    )]
    TooLarge {
        what: String,
        need: u128,
        limit: u128,
    },
}

impl Error {
    pub fn invalid(origin: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Invalid {
            origin: origin.into(),
            msg: msg.into(),
        }
    }
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            cause: source,
        }
    }
}

pub type Result<T> = std::result::Result<T, Error>;

/// The longest quoted token a message echoes whole.
const ECHO: usize = 40;

/// `msg` with every quoted token ('...') longer than `ECHO` characters cut, so that a
/// 5 MB number in a file still gives a short line.
pub fn clip_quoted(msg: &str) -> std::borrow::Cow<'_, str> {
    if msg.len() <= 2 * ECHO + 80 && !msg.contains('\n') {
        return msg.into();
    }
    let mut out = String::new();
    let mut parts = msg.split('\'');
    if let Some(first) = parts.next() {
        out.push_str(&clip_plain(first));
    }
    for (i, part) in parts.enumerate() {
        out.push('\'');
        let quoted = i % 2 == 0;
        let n = part.chars().count();
        if quoted && n > ECHO {
            out.extend(part.chars().take(ECHO - 8));
            out.push_str(&format!("... ({n} characters)"));
        } else {
            out.push_str(&clip_plain(part));
        }
    }
    out.into()
}

/// Unquoted text: one line, at most a few hundred characters.
fn clip_plain(s: &str) -> String {
    let one: String = s.chars().map(|c| if c == '\n' { ' ' } else { c }).collect();
    if one.chars().count() > 400 {
        one.chars().take(400).chain("...".chars()).collect()
    } else {
        one
    }
}

/// Reads a whole text file of at most `max` bytes, naming it on failure. The size is checked
/// before the text is held (and, for a pipe or a device such as /dev/zero, while it is read),
/// so a wrong path costs an error rather than the machine's memory.
pub fn read_text(path: &std::path::Path, what: &str, max: u64) -> Result<String> {
    use std::io::Read;
    let name = || path.display().to_string();
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let meta = file.metadata().map_err(|e| Error::io(path, e))?;
    let too_big = || {
        Error::invalid(
            name(),
            format!("is larger than a {what} may be ({})", size(max)),
        )
    };
    if meta.is_dir() {
        return Err(Error::invalid(name(), format!("is a folder, not a {what}")));
    }
    if meta.is_file() && meta.len() > max {
        return Err(too_big());
    }
    let mut bytes = Vec::new();
    file.take(max + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    if bytes.len() as u64 > max {
        return Err(too_big());
    }
    String::from_utf8(bytes).map_err(|e| {
        Error::invalid(
            name(),
            format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to()),
        )
    })
}

/// A size limit as people write it.
fn size(bytes: u64) -> String {
    const MIB: u64 = 1 << 20;
    if bytes >= 1024 * MIB && bytes.is_multiple_of(1024 * MIB) {
        format!("{} GiB", bytes / (1024 * MIB))
    } else if bytes >= MIB && bytes.is_multiple_of(MIB) {
        format!("{} MiB", bytes / MIB)
    } else {
        format!("{bytes} bytes")
    }
}
