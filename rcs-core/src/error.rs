//! The crate's error type.

use std::fmt;
use std::sync::Arc;

/// A position in a hierarchy file: 1-based line and column (columns count characters).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize)]
pub struct Loc {
    /// Line, from 1.
    pub line: u32,
    /// Column, from 1.
    pub col: u32,
}

impl fmt::Display for Loc {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.line, self.col)
    }
}

/// One problem found in a hierarchy: where, and what was expected.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct ConfigError {
    /// The file, when the hierarchy came from one.
    pub file: Option<Arc<str>>,
    /// Where in the file (None for hierarchies built in code).
    pub loc: Option<Loc>,
    /// A short stable code naming the kind of mistake (`unknown-kind`, `two-writers`...).
    pub code: &'static str,
    /// What is wrong and what was expected.
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let file = self.file.as_deref().unwrap_or("<hierarchy>");
        match self.loc {
            Some(l) => write!(
                f,
                "{file}:{}:{}: error[{}]: {}",
                l.line, l.col, self.code, self.message
            ),
            None => write!(f, "{file}: error[{}]: {}", self.code, self.message),
        }
    }
}

/// Every problem found in a hierarchy, in file order.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct ConfigErrors(pub Vec<ConfigError>);

impl fmt::Display for ConfigErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

impl std::error::Error for ConfigErrors {}

/// Errors of rcs-core.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A period that is zero, negative, not finite or out of range.
    #[error("bad period {what}: expected a positive, finite period of at least 1 ns")]
    BadPeriod {
        /// The offending value with its unit.
        what: String,
    },
    /// A duration text that does not parse.
    #[error(
        "bad duration `{text}`: expected a number and a unit (ns, us, ms, s, min, h), like 500ms, 10s, 26min, 2h"
    )]
    BadDuration {
        /// The text.
        text: String,
    },
    /// No blackboard entry of that name.
    #[error("no blackboard entry `{name}`")]
    UnknownEntry {
        /// The name asked for.
        name: String,
    },
    /// The entry exists with another type.
    #[error("blackboard entry `{name}` holds {expected}, not {requested}")]
    EntryType {
        /// The entry.
        name: String,
        /// Its type.
        expected: &'static str,
        /// The type asked for.
        requested: &'static str,
    },
    /// No node of that name.
    #[error("no node `{name}`")]
    UnknownNode {
        /// The name asked for.
        name: String,
    },
    /// The node takes no commands from outside (it has none, or it has a superior), or
    /// takes another type.
    #[error("node `{name}` takes no external commands of type {requested}")]
    NotCommandable {
        /// The node.
        name: String,
        /// The type asked for.
        requested: &'static str,
    },
    /// An entry is not declared `external`, so it cannot be written from outside.
    #[error(
        "blackboard entry `{name}` is not external (declare it with `external: true`) or has another type"
    )]
    NotExternal {
        /// The entry.
        name: String,
    },
    /// An observer was set already.
    #[error("an observer is already installed on this hierarchy")]
    ObserverAlreadySet,
    /// The hierarchy is invalid.
    #[error("invalid hierarchy:\n{0}")]
    Config(ConfigErrors),
    /// A kind name registered twice.
    #[error("node kind `{name}` is already registered")]
    DuplicateKind {
        /// The kind.
        name: String,
    },
    /// Reading a hierarchy file failed.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A level thread could not be spawned.
    #[error("cannot start the thread of level {level}: {source}")]
    Thread {
        /// The level.
        level: crate::Level,
        /// The cause.
        source: std::io::Error,
    },
    /// A second writer of a blackboard entry was asked for while its first is alive
    /// (each entry has exactly one writer).
    #[error("blackboard entry `{name}` already has a live writer (one writer per entry)")]
    SecondWriter {
        /// The entry.
        name: String,
    },
}

impl From<ConfigErrors> for Error {
    fn from(e: ConfigErrors) -> Self {
        Error::Config(e)
    }
}
