//! Errors of the feature network: every bad input names what was wrong.

/// What went wrong; the message names the offending input.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// A caller-supplied argument is invalid (shape, NaN, empty cloud, unknown option...).
    #[error("{0}")]
    InvalidInput(String),
    /// A checkpoint could not be read or does not fit this network.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint { path: String, reason: String },
    /// An operating-system error while reading or writing a file.
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

pub type Result<T> = std::result::Result<T, NetError>;

pub(crate) fn invalid(msg: impl Into<String>) -> NetError {
    NetError::InvalidInput(msg.into())
}
