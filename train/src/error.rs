//! The error type of homnet-train: every message names the file, the field and the bad value.

use std::path::PathBuf;

/// Everything that can go wrong on the std side; every message names the file, field or value.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: {source}")]
    /// Reading or writing a file failed.
    Io {
        /// The file.
        path: PathBuf,
        /// What the system said.
        source: std::io::Error,
    },
    #[error("{path}: cannot decode image: {detail}")]
    /// An image file could not be decoded.
    Decode {
        /// The file.
        path: PathBuf,
        /// The decoder's reason.
        detail: String,
    },
    #[error("{path}: image is {width}x{height}, above the limit ({limit})")]
    /// An image beyond the size limit (a hostile file cannot ask for unbounded memory).
    ImageTooLarge {
        /// The file.
        path: PathBuf,
        /// Its width.
        width: u64,
        /// Its height.
        height: u64,
        /// The limit, described.
        limit: String,
    },
    #[error("{path}: no readable images (jpg, jpeg, png, ppm, pgm, pnm) found{detail}")]
    /// A directory without one readable image.
    NoImages {
        /// The directory.
        path: PathBuf,
        /// What was skipped and why.
        detail: String,
    },
    /// A configuration or usage problem, described in full.
    #[error("{0}")]
    Config(String),
    /// A command-line value that is unknown or out of range; the message names the flag.
    #[error("{0}")]
    Usage(String),
    #[error("cannot start {threads} threads: {detail}")]
    /// The thread pool could not be started.
    Threads {
        /// Threads asked for.
        threads: usize,
        /// The reason.
        detail: String,
    },
    #[error("{path}: {detail}")]
    /// A file homnet reads (data set, model, checkpoint, metrics, ground truth) that is not what
    /// it should be; the message is the file and what is wrong with it.
    Dataset {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// An error from homnet-core.
    #[error(transparent)]
    Core(#[from] homnet_core::Error),
}

/// homnet-train's result type.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Error {
        Error::Io { path: path.into(), source }
    }
}
