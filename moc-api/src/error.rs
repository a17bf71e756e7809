//! The one error type of the contracts.

use std::fmt;

/// An error crossing a contract: bad input, a failed plugin, a numeric failure.
///
/// Messages are written for the user: they name the field, file or plugin and the valid
/// choices where there are any.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MocError {
    /// Input that does not fit the contract (out of bounds, wrong size, bad config field).
    Invalid(String),
    /// A name that is not registered; carries the kind, the name and the registered names.
    Unknown {
        /// Plugin kind (`env`, `teacher`, ...).
        kind: String,
        /// The name asked for.
        name: String,
        /// The names that exist for that kind.
        available: Vec<String>,
    },
    /// A native plugin failed to load or to answer (path and cause in the message).
    Plugin(String),
    /// A numeric failure (NaN or Inf) in a named quantity.
    Numeric(String),
    /// An I/O failure, with the path.
    Io(String),
}

impl MocError {
    /// Shorthand for [`MocError::Invalid`].
    pub fn invalid(msg: impl Into<String>) -> Self {
        Self::Invalid(msg.into())
    }

    /// Shorthand for [`MocError::Plugin`].
    pub fn plugin(msg: impl Into<String>) -> Self {
        Self::Plugin(msg.into())
    }

    /// Prefixes the message with a context, e.g. a file or field path.
    pub fn context(self, ctx: impl fmt::Display) -> Self {
        match self {
            Self::Invalid(m) => Self::Invalid(format!("{ctx}: {m}")),
            Self::Plugin(m) => Self::Plugin(format!("{ctx}: {m}")),
            Self::Numeric(m) => Self::Numeric(format!("{ctx}: {m}")),
            Self::Io(m) => Self::Io(format!("{ctx}: {m}")),
            u @ Self::Unknown { .. } => Self::Invalid(format!("{ctx}: {u}")),
        }
    }
}

impl fmt::Display for MocError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Invalid(m) | Self::Plugin(m) | Self::Io(m) => f.write_str(m),
            Self::Numeric(m) => write!(f, "numeric failure: {m}"),
            Self::Unknown {
                kind,
                name,
                available,
            } => {
                let list = if available.is_empty() {
                    "none are registered".to_string()
                } else {
                    format!("registered: {}", available.join(", "))
                };
                write!(f, "unknown {kind} `{name}` ({list})")
            }
        }
    }
}

impl std::error::Error for MocError {}

impl From<std::io::Error> for MocError {
    fn from(e: std::io::Error) -> Self {
        Self::Io(e.to_string())
    }
}

/// Result with [`MocError`].
pub type Result<T, E = MocError> = std::result::Result<T, E>;
