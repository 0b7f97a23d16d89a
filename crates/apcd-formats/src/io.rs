//! The small steps every reader and writer of this crate shares.

use std::path::Path;

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::error::{FormatError, Location, Result};

/// The bytes of `path`.
///
/// # Errors
/// [`FormatError::Read`] naming `path`.
pub(crate) fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| FormatError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// A value as compact JSON on one line, ending with a newline (numbers as the shortest
/// decimals that read back exactly).
pub(crate) fn json_line<T: Serialize>(value: &T) -> String {
    let mut s = serde_json::to_string(value).expect("a policy serializes");
    s.push('\n');
    s
}

/// The UTF-8 byte-order mark some editors (Windows Notepad, Excel's "CSV UTF-8") put at
/// the start of a text file.
const UTF8_BOM: &[u8] = b"\xEF\xBB\xBF";

/// The bytes of a text file without a leading UTF-8 byte-order mark: JSON files are read
/// with one as CSV files are (the `csv` reader skips it; JSON itself does not allow it).
pub(crate) fn without_bom(bytes: &[u8]) -> &[u8] {
    bytes.strip_prefix(UTF8_BOM).unwrap_or(bytes)
}

/// A value deserialized from JSON by serde (structure and types only; a leading
/// byte-order mark is skipped).
///
/// # Errors
/// [`FormatError::Json`] with the parser's line and column.
pub(crate) fn from_json<T: DeserializeOwned>(bytes: &[u8], path: &Path) -> Result<T> {
    serde_json::from_slice(without_bom(bytes)).map_err(|e| FormatError::Json {
        path: path.to_path_buf(),
        location: Location::File,
        message: e.to_string(),
    })
}
