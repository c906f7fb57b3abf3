//! File formats read without std: the safetensors layout ([`safetensors`]) with its own small
//! JSON parser ([`json`]), the checksum and format tags every homnet file carries
//! ([`checksum`]). The model configuration a file's metadata holds is parsed by its owner,
//! `model::config` (this module knows no model).

pub mod checksum;
pub mod json;
pub mod limits;
pub mod safetensors;
pub mod scan;

use crate::error::{Error, Result};
use std::prelude::v1::*;

/// Format tags (metadata `format`, `<family>/<version>`) of the files homnet writes. Version 2
/// of each family is version 1 plus the checksum ([`checksum`]), which a version-2 file must
/// carry, so a flip that breaks the checksum's own key is caught too; version-1 files, written
/// before the checksum existed, are still read, unchecked.
pub const WEIGHTS: &str = "homnet-weights/2";
/// Format tag of training checkpoints (weights, optimiser state, progress).
pub const CHECKPOINT: &str = "homnet-checkpoint/2";
/// Format tag of quantised int8 models.
pub const INT8: &str = "homnet-int8/2";
/// Format tag of fixed pair data sets (`homnet generate`).
pub const PAIRS: &str = "homnet-pairs/2";

fn tag_error(detail: String) -> Error {
    Error::InvalidArgument { op: "format", detail }
}

/// Accepts the metadata `format` tag `found` for a reader of `current` (`<family>/2`): the
/// current version, which must carry a checksum (`checked`: [`checksum::verify`] returned
/// true), or the family's version 1 (read unchecked).
pub fn check_format(found: Option<&str>, current: &str, checked: bool) -> Result<()> {
    let family = current.rsplit_once('/').map(|(f, _)| f).unwrap_or(current);
    match format_status(found, current, checked) {
        FormatStatus::Accepted => Ok(()),
        FormatStatus::NeedsChecksum => Err(tag_error(format!(
            "format '{current}' requires a checksum in the metadata and the file has none (corrupt?)"
        ))),
        FormatStatus::Other => {
            Err(tag_error(format!("metadata 'format' is {found:?}, expected '{current}' (or '{family}/1')")))
        }
    }
}

/// [`check_format`]'s verdict, allocating nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FormatStatus {
    /// The file may be read.
    Accepted,
    /// The current version without a checksum.
    NeedsChecksum,
    /// Another format or version.
    Other,
}

/// The rule of [`check_format`] as a value.
pub fn format_status(found: Option<&str>, current: &str, checked: bool) -> FormatStatus {
    let family = current.rsplit_once('/').map(|(f, _)| f).unwrap_or(current);
    match found {
        Some(f) if f == current => {
            if checked {
                FormatStatus::Accepted
            } else {
                FormatStatus::NeedsChecksum
            }
        }
        Some(f) if f.strip_prefix(family) == Some("/1") => FormatStatus::Accepted,
        _ => FormatStatus::Other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn format_rule() {
        assert!(check_format(Some("homnet-int8/2"), INT8, true).is_ok());
        assert!(check_format(Some("homnet-int8/2"), INT8, false).is_err());
        assert!(check_format(Some("homnet-int8/1"), INT8, false).is_ok());
        assert!(check_format(Some("homnet-pairs/2"), INT8, true).is_err());
        assert!(check_format(None, INT8, true).is_err());
    }
}
