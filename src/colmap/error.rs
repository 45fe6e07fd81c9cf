//! Errors of the COLMAP layer: database, cameras and EXIF.
use std::path::PathBuf;

/// Everything that can go wrong while reading or writing a COLMAP database
/// or deriving a camera from an image.
#[derive(Debug, thiserror::Error)]
pub enum ColmapError {
    /// SQLite refused an operation on the database at `path`.
    #[error("COLMAP database {path}: {context}: {source}")]
    Sqlite {
        path: PathBuf,
        context: String,
        #[source]
        source: rusqlite::Error,
    },
    /// Another process held the database lock for longer than the busy timeout.
    #[error("COLMAP database {path} is locked by another process (waited {waited_s} s); close the other program (COLMAP GUI, another rdd-colmap run) and retry")]
    Locked { path: PathBuf, waited_s: u64 },
    /// The file exists but is not an SQLite database.
    #[error("{path} is not an SQLite database (is it the right file?)")]
    NotSqlite { path: PathBuf },
    /// The file is an SQLite database but lacks COLMAP's tables.
    #[error("{path} is an SQLite database but not a COLMAP database: {reason}")]
    NotColmap { path: PathBuf, reason: String },
    /// A row holds data that COLMAP would not have written.
    #[error("COLMAP database {path}: {what}: {reason}")]
    BadRow { path: PathBuf, what: String, reason: String },
    /// The caller passed a value COLMAP cannot store.
    #[error("invalid {what}: {reason}")]
    Invalid { what: String, reason: String },
    /// An unknown camera model name or id.
    #[error("unknown COLMAP camera model `{0}` (known: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, OPENCV_FISHEYE, FULL_OPENCV, FOV, SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE, THIN_PRISM_FISHEYE, RAD_TAN_THIN_PRISM_FISHEYE, SIMPLE_DIVISION, DIVISION, SIMPLE_FISHEYE, FISHEYE, EUCM, EQUIRECTANGULAR)")]
    UnknownCameraModel(String),
    /// Camera parameters that do not fit the model's layout.
    #[error("camera model {model} takes {expected} parameters ({info}), got {got}")]
    CameraParams { model: &'static str, expected: usize, info: &'static str, got: usize },
    /// An I/O failure on a file we were asked to read.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// Result with [`ColmapError`].
pub type Result<T> = std::result::Result<T, ColmapError>;
