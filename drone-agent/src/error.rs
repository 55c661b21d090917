//! The agent's error type: broken inputs and environments. A frame that gets no fix is not an
//! error; it becomes a row with its reason.

use std::path::PathBuf;

/// Everything that can stop the agent.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// A file or folder could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Reading the dataset or writing the results failed.
    #[error(transparent)]
    Dataset(#[from] wildfix_dataset::DatasetError),
    /// A photo could not be turned into a frame.
    #[error("{file}: {reason}")]
    Frame {
        /// The photo.
        file: String,
        /// Why.
        reason: String,
    },
    /// A live camera cannot be opened or read.
    #[error("camera {0}")]
    Camera(String),
    /// An option is out of range.
    #[error("invalid option: {0}")]
    Invalid(String),
}
