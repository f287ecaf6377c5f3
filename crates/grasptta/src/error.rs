//! One error type for the pipeline: the stages' own errors passed through, bad settings and
//! inputs said in words, and the object or file an error happened on.

use std::path::PathBuf;

use grasptta_geometry::GeometryError;
use grasptta_mano::ManoError;
use grasptta_pointnet::CheckpointError;

/// What can go wrong in the pipeline. Its [`std::error::Error::source`] chain reads outermost
/// first: `format!("{e}")` is the outermost message, and joining the chain with `": "`
/// ([`Error::chain`]) the whole story, e.g. "object 'mug.obj': …".
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor operation failed.
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// A mesh could not be read, checked, queried or written.
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    /// The hand model or its parameters.
    #[error(transparent)]
    Mano(#[from] ManoError),
    /// A network's weights.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// A JSON file or value.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// Settings or inputs that do not fit: the message says what is wrong and what to do.
    #[error("{0}")]
    Invalid(String),
    /// A folder or file the pipeline reads or writes.
    #[error("cannot {action} '{}'", path.display())]
    Io {
        /// What was tried: "create", "read".
        action: &'static str,
        /// The path.
        path: PathBuf,
        /// Why it failed.
        source: std::io::Error,
    },
    /// `source` happened while working on `context` (an object, a file of weights).
    #[error("{context}")]
    Context {
        /// What was being worked on.
        context: String,
        /// The error.
        source: Box<Error>,
    },
}

/// The pipeline's results.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// The whole chain of messages, outermost first, joined with ": ".
    pub fn chain(&self) -> String {
        let mut text = self.to_string();
        let mut next = std::error::Error::source(self);
        while let Some(e) = next {
            text.push_str(": ");
            text.push_str(&e.to_string());
            next = e.source();
        }
        text
    }
}

/// Says what an error happened on, as it travels up.
pub(crate) trait Context<T> {
    /// The error, if any, as having happened on `context()`.
    fn context_with(self, context: impl FnOnce() -> String) -> Result<T>;
}

impl<T, E: Into<Error>> Context<T> for std::result::Result<T, E> {
    fn context_with(self, context: impl FnOnce() -> String) -> Result<T> {
        self.map_err(|e| Error::Context {
            context: context(),
            source: Box::new(e.into()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_chain_reads_outermost_first() {
        let inner: Result<()> = Err(Error::Invalid("no triangles".into()));
        let e = inner
            .context_with(|| "object 'a.obj'".into())
            .context_with(|| "run".into())
            .unwrap_err();
        assert_eq!(e.to_string(), "run");
        assert_eq!(e.chain(), "run: object 'a.obj': no triangles");
    }
}
