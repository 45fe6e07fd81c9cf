//! Why the demo could not run.
use std::path::PathBuf;

/// An error of [`crate::demo`]: the output folder, a texture, a view, or
/// COLMAP's mapper.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// The output folder exists and holds files (the demo never overwrites).
    #[error("output folder {0} is not empty: choose a new folder or remove it")]
    OutputNotEmpty(PathBuf),
    /// An option value that cannot work (`option`: the [`crate::demo::ViewOptions`] field).
    #[error("invalid option {option}: {reason}")]
    InvalidOption { option: &'static str, reason: String },
    /// An embedded texture photo did not decode (a broken build).
    #[error("embedded texture {name}: {reason}")]
    Texture { name: &'static str, reason: String },
    /// A file or folder of the output could not be written or read.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A rendered view could not be saved.
    #[error("{path}: cannot write the image: {reason}")]
    ImageWrite { path: PathBuf, reason: String },
    /// `colmap mapper` could not be started or exited with an error.
    #[error("colmap mapper ({command}) failed: {reason}")]
    Mapper { command: String, reason: String },
    /// A model's `images.bin` is too short to hold its image count.
    #[error("{0}: not a COLMAP images.bin (shorter than its 8-byte image count)")]
    ModelFile(PathBuf),
}

/// The demo's result type.
pub type Result<T> = std::result::Result<T, DemoError>;

impl DemoError {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        DemoError::Io { path: path.into(), source }
    }
}
