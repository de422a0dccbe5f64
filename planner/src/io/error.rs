//! Typed errors of the cloud file codecs (issue 2 §2: malformed files give a typed error with the
//! line or byte offset and never panic).

/// Why reading or writing a cloud file failed. Text positions are 1-based line numbers of the
/// whole file; binary positions are byte offsets from the start of the file.
#[derive(Debug, thiserror::Error)]
pub enum CloudIoError {
    #[error("i/o error: {0}")]
    Io(#[from] std::io::Error),
    #[error("{format} header, line {line}: {msg}")]
    Header {
        format: &'static str,
        line: usize,
        msg: String,
    },
    #[error("{format} data, line {line}: {msg}")]
    Text {
        format: &'static str,
        line: usize,
        msg: String,
    },
    #[error("{format} data, byte {offset}: {msg}")]
    Binary {
        format: &'static str,
        offset: usize,
        msg: String,
    },
    #[error("cannot tell the cloud format of {0}")]
    UnknownFormat(String),
    #[error("cannot write: {0}")]
    Unwritable(String),
}

pub(crate) fn header(format: &'static str, line: usize, msg: impl Into<String>) -> CloudIoError {
    CloudIoError::Header {
        format,
        line,
        msg: msg.into(),
    }
}

pub(crate) fn text(format: &'static str, line: usize, msg: impl Into<String>) -> CloudIoError {
    CloudIoError::Text {
        format,
        line,
        msg: msg.into(),
    }
}

pub(crate) fn binary(format: &'static str, offset: usize, msg: impl Into<String>) -> CloudIoError {
    CloudIoError::Binary {
        format,
        offset,
        msg: msg.into(),
    }
}
