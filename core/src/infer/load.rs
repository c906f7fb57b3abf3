//! Reading an engine model's tensors, from the full reader (`SafeTensors`) or in place (the
//! allocation-free `format::scan::Header`), and the fixed-size errors the in-place loaders give.

use crate::format::checksum::Check;
use crate::format::safetensors::{Dtype, SafeTensors};
use crate::format::scan::Header;
use crate::format::FormatStatus;
use crate::model::NetConfig;

/// Why a file is not a loadable engine model, without allocating (`Int8Model::from_bytes`,
/// `F32Layers::from_bytes_into`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoadError {
    /// The class of the problem.
    pub kind: LoadErrorKind,
    /// What is wrong, as a fixed sentence.
    pub detail: &'static str,
    /// The tensor or metadata key concerned ("" when none), e.g. `conv3.weight_q`.
    pub name: Name,
}

/// The classes of [`LoadError`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoadErrorKind {
    /// Not a safetensors file, or its header is malformed.
    Layout,
    /// The checksum does not match, or a version-2 file carries none.
    Checksum,
    /// Not the expected kind of homnet file (`homnet-int8` or `homnet-weights`).
    Format,
    /// The network configuration is missing, malformed or out of range.
    Config,
    /// A tensor is missing, of the wrong dtype or shape, or holds values out of range.
    Tensor,
    /// The caller's memory for the model is too small (`F32Layers::from_bytes_into`).
    Storage,
}

/// A short tensor or key name held inline (at most 31 bytes; longer names are cut).
#[derive(Clone, Copy, PartialEq, Eq, Default)]
pub struct Name {
    len: u8,
    bytes: [u8; 31],
}

impl Name {
    /// A name from formatted parts (cut at 31 bytes).
    pub(crate) fn of(parts: core::fmt::Arguments<'_>) -> Name {
        struct W<'n>(&'n mut Name);
        impl core::fmt::Write for W<'_> {
            fn write_str(&mut self, s: &str) -> core::fmt::Result {
                for &b in s.as_bytes() {
                    if (self.0.len as usize) < self.0.bytes.len() {
                        self.0.bytes[self.0.len as usize] = b;
                        self.0.len += 1;
                    }
                }
                Ok(())
            }
        }
        let mut n = Name::default();
        let _ = core::fmt::write(&mut W(&mut n), parts);
        n
    }
    /// The name as text.
    pub fn as_str(&self) -> &str {
        // Names are built from ASCII parts only.
        core::str::from_utf8(&self.bytes[..self.len as usize]).unwrap_or("")
    }
}

impl core::fmt::Debug for Name {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl core::fmt::Display for LoadError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if self.name.as_str().is_empty() {
            write!(f, "{:?}: {}", self.kind, self.detail)
        } else {
            write!(f, "{:?}: {}: {}", self.kind, self.name.as_str(), self.detail)
        }
    }
}

pub(crate) fn load_error(kind: LoadErrorKind, detail: &'static str) -> LoadError {
    LoadError { kind, detail, name: Name::default() }
}

/// Where a layer's tensors come from: the full reader or the allocation-free one.
pub(crate) trait Source<'a> {
    /// The tensor `name`, which must have this dtype and shape.
    fn get(&self, name: Name, dtype: Dtype, shape: &[usize]) -> core::result::Result<&'a [u8], LoadError>;
    /// Whether the file has a tensor of this name.
    fn has(&self, name: Name) -> bool;
}

impl<'a> Source<'a> for SafeTensors<'a> {
    fn get(&self, name: Name, dtype: Dtype, shape: &[usize]) -> core::result::Result<&'a [u8], LoadError> {
        match self.tensor(name.as_str()) {
            Err(_) => Err(LoadError { kind: LoadErrorKind::Tensor, detail: "missing", name }),
            Ok(t) if t.dtype != dtype || t.shape != shape => {
                Err(LoadError { kind: LoadErrorKind::Tensor, detail: "wrong dtype or shape for this network", name })
            }
            Ok(t) => Ok(t.bytes),
        }
    }
    fn has(&self, name: Name) -> bool {
        self.tensor(name.as_str()).is_ok()
    }
}

impl<'a> Source<'a> for Header<'a> {
    fn get(&self, name: Name, dtype: Dtype, shape: &[usize]) -> core::result::Result<&'a [u8], LoadError> {
        match self.tensor(name.as_str()) {
            Err(f) => Err(LoadError { kind: LoadErrorKind::Layout, detail: f.0, name }),
            Ok(None) => Err(LoadError { kind: LoadErrorKind::Tensor, detail: "missing", name }),
            Ok(Some(t)) if t.dtype != dtype || *t.shape != *shape => {
                Err(LoadError { kind: LoadErrorKind::Tensor, detail: "wrong dtype or shape for this network", name })
            }
            Ok(Some(t)) => Ok(t.bytes),
        }
    }
    fn has(&self, name: Name) -> bool {
        matches!(self.tensor(name.as_str()), Ok(Some(_)))
    }
}

/// The network configuration in a homnet file's header (metadata `config`), read in place
/// without allocating and without the loaders' checksum and tensor checks: which reader the
/// file needs (`Arch::Plain`: `infer::int8`, `Arch::Mobile`: `infer::mobile_int8`) and what
/// its plan is, before it is loaded.
pub fn header_config(bytes: &[u8]) -> core::result::Result<NetConfig, LoadError> {
    config_of(&Header::parse(bytes).map_err(|f| load_error(LoadErrorKind::Layout, f.0))?)
}

/// The configuration in a parsed header.
fn config_of(h: &Header<'_>) -> core::result::Result<NetConfig, LoadError> {
    let mut buf = [0u8; 512];
    let name = Name::of(format_args!("config"));
    let text = h
        .meta("config", &mut buf)
        .map_err(|f| LoadError { kind: LoadErrorKind::Config, detail: f.0, name })?
        .ok_or(LoadError { kind: LoadErrorKind::Config, detail: "missing", name })?;
    crate::model::config::parse_net_config_bytes(text.as_bytes()).map_err(|f| LoadError {
        kind: LoadErrorKind::Config,
        detail: f.0,
        name,
    })
}

/// The in-place loaders' common first steps: the header's layout, the checksum, the format tag
/// (`tag`; `not_tag` is the error's sentence otherwise) and the network configuration.
pub(crate) fn open_in_place<'a>(
    bytes: &'a [u8],
    tag: &str,
    not_tag: &'static str,
) -> core::result::Result<(Header<'a>, NetConfig), LoadError> {
    let h = Header::parse(bytes).map_err(|f| load_error(LoadErrorKind::Layout, f.0))?;
    let checked = match crate::format::checksum::check(bytes) {
        Check::Matched => true,
        Check::Absent => false,
        Check::Mismatch { .. } => {
            return Err(load_error(LoadErrorKind::Checksum, "the checksum does not match: the file is corrupt"))
        }
        Check::Malformed(detail) => return Err(load_error(LoadErrorKind::Checksum, detail)),
    };
    let mut buf = [0u8; 512];
    let key = |k: &str| Name::of(format_args!("{k}"));
    let format = h.meta("format", &mut buf).map_err(|f| LoadError {
        kind: LoadErrorKind::Layout,
        detail: f.0,
        name: key("format"),
    })?;
    match crate::format::format_status(format, tag, checked) {
        FormatStatus::Accepted => {}
        FormatStatus::NeedsChecksum => {
            return Err(load_error(LoadErrorKind::Checksum, "a version-2 file must carry a checksum"))
        }
        FormatStatus::Other => return Err(load_error(LoadErrorKind::Format, not_tag)),
    }
    let config = config_of(&h)?;
    // The in-place f32 loader reads the plain network only; an int8 file's readers check the
    // architecture themselves (infer::int8 the plain one, infer::mobile_int8 the mobile one).
    if config.arch != crate::model::config::Arch::Plain && tag == crate::format::WEIGHTS {
        return Err(LoadError {
            kind: LoadErrorKind::Config,
            detail: "the mobile architecture has no in-place f32 loader (its f32 engine is infer::mobile)",
            name: key("config"),
        });
    }
    Ok((h, config))
}
