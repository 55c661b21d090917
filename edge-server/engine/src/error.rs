//! The engine's error type. Errors are for broken inputs and environments; a photo that
//! simply cannot be localized is not an error but a [`crate::NoFixReason`].

use std::path::PathBuf;

/// Everything that can go wrong while loading models, maps and images.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// ONNX Runtime could not be loaded or failed while running a model.
    #[error("ONNX Runtime: {0}")]
    Runtime(String),
    /// A model file is missing, corrupt or does not match its checksum.
    #[error("model {path}: {reason}")]
    Model {
        /// The model file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// The map description or one of its tiles is unusable.
    #[error("map: {0}")]
    Map(String),
    /// A map feature cache is stale, corrupt or of another version.
    #[error("map cache {path}: {reason}")]
    Cache {
        /// The cache file.
        path: PathBuf,
        /// Why it was rejected.
        reason: String,
    },
    /// An image could not be read or decoded.
    #[error("image {path}: {reason}")]
    Image {
        /// Where the image came from.
        path: PathBuf,
        /// Decoder message.
        reason: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A dataset file (photo metadata, results) could not be read or written.
    #[error(transparent)]
    Dataset(#[from] wildfix_dataset::DatasetError),
    /// An argument or metadata value is out of range.
    #[error("invalid input: {0}")]
    Invalid(String),
}

impl EngineError {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}

impl From<ort::Error> for EngineError {
    fn from(e: ort::Error) -> Self {
        Self::Runtime(e.to_string())
    }
}
