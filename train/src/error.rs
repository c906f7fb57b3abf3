//! The error type of homnet-train: every message names the file, the field and the bad value.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: cannot decode image: {detail}")]
    Decode { path: PathBuf, detail: String },
    #[error("{path}: image is {width}x{height}, above the limit ({limit})")]
    ImageTooLarge { path: PathBuf, width: u64, height: u64, limit: String },
    #[error("{path}: no readable images (jpg, jpeg, png, ppm, pgm, pnm) found{detail}")]
    NoImages { path: PathBuf, detail: String },
    #[error("{0}")]
    Config(String),
    /// A command-line value that is unknown or out of range; the message names the flag.
    #[error("{0}")]
    Usage(String),
    #[error("cannot start {threads} threads: {detail}")]
    Threads { threads: usize, detail: String },
    #[error("{path}: not a valid homnet data set: {detail}")]
    Dataset { path: PathBuf, detail: String },
    #[error(transparent)]
    Core(#[from] homnet_core::Error),
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Error {
        Error::Io { path: path.into(), source }
    }
}
