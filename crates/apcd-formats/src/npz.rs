//! `.npz` archives (uncompressed zip files of `.npy` arrays, as `numpy.savez` writes
//! them): a minimal zip writer and reader, and the arrays the policy files store.
//!
//! The zip records are written and read here, the `.npy` members by [`crate::npy`]; no
//! compression (as `numpy.savez`), and each archive must be under 4 GiB (no zip64).

use std::io::{self, Seek, SeekFrom, Write};
use std::path::Path;

use crate::error::{FormatError, Location, Result};
use crate::npy;

// ---------------------------------------------------------------------------------------
// A minimal zip writer and reader (stored entries, no zip64), enough for .npz files.
// ---------------------------------------------------------------------------------------

/// CRC-32 (IEEE 802.3, reflected polynomial `0xEDB88320`), as zip uses it.
fn crc32(data: &[u8]) -> u32 {
    crc32fast::hash(data)
}

const LOCAL_HEADER: u32 = 0x0403_4b50;
const CENTRAL_HEADER: u32 = 0x0201_4b50;
const END_OF_CENTRAL: u32 = 0x0605_4b50;
/// 1980-01-01 00:00 in MS-DOS format, the earliest zip date: fixed, so the bytes depend
/// only on the contents.
const DOS_DATE: u16 = (1 << 5) | 1;
const DOS_TIME: u16 = 0;

/// The size of a local file header for an entry named `name` (30 bytes and the name).
pub(crate) fn local_header_len(name: &str) -> usize {
    30 + name.len()
}

/// The local file header of a stored entry: signature, version 2.0, no flags, method 0
/// (stored), the fixed date, CRC-32, sizes, name.
pub(crate) fn local_header(name: &str, crc: u32, size: u32) -> Vec<u8> {
    let mut out = Vec::with_capacity(local_header_len(name));
    out.extend_from_slice(&LOCAL_HEADER.to_le_bytes());
    for v in [20u16, 0, 0, DOS_TIME, DOS_DATE] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    for v in [crc, size, size] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&(name.len() as u16).to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out.extend_from_slice(name.as_bytes());
    out
}

/// The offset of the CRC-32 in a local file header.
pub(crate) const LOCAL_HEADER_CRC_OFFSET: usize = 14;

/// Appends the central directory entry of a stored entry whose local header is at
/// `offset`.
fn central_entry(central: &mut Vec<u8>, name: &str, crc: u32, size: u32, offset: u32) {
    central.extend_from_slice(&CENTRAL_HEADER.to_le_bytes());
    for v in [20u16, 20, 0, 0, DOS_TIME, DOS_DATE] {
        central.extend_from_slice(&v.to_le_bytes());
    }
    for v in [crc, size, size] {
        central.extend_from_slice(&v.to_le_bytes());
    }
    for v in [name.len() as u16, 0, 0, 0, 0] {
        central.extend_from_slice(&v.to_le_bytes());
    }
    central.extend_from_slice(&0u32.to_le_bytes());
    central.extend_from_slice(&offset.to_le_bytes());
    central.extend_from_slice(name.as_bytes());
}

/// The end of a zip archive whose entries `(name, crc, size, local header offset)` start
/// at byte 0 and end at `cd_offset`: the central directory and its end record.
pub(crate) fn zip_trailer(entries: &[(&str, u32, u32, u32)], cd_offset: u32) -> Vec<u8> {
    let mut out = Vec::new();
    for &(name, crc, size, offset) in entries {
        central_entry(&mut out, name, crc, size, offset);
    }
    let cd_size = out.len() as u32;
    out.extend_from_slice(&END_OF_CENTRAL.to_le_bytes());
    let count = entries.len() as u16;
    for v in [0u16, 0, count, count] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&cd_size.to_le_bytes());
    out.extend_from_slice(&cd_offset.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out
}

/// Whether entries of these sizes (names and data) fit a zip archive without zip64.
pub(crate) fn fits_zip(entries: impl IntoIterator<Item = (usize, usize)>) -> bool {
    let mut total = 22usize;
    let mut count = 0usize;
    for (name, data) in entries {
        total = total.saturating_add(76 + 2 * name).saturating_add(data);
        count += 1;
    }
    total <= u32::MAX as usize && count <= u16::MAX as usize
}

/// A zip archive of the entries, stored (method 0); `None` beyond the 4 GiB limits.
pub(crate) fn zip_stored(entries: &[(String, Vec<u8>)]) -> Option<Vec<u8>> {
    if !fits_zip(entries.iter().map(|(n, d)| (n.len(), d.len()))) {
        return None;
    }
    let total: usize = entries
        .iter()
        .map(|(n, d)| 76 + 2 * n.len() + d.len())
        .sum();
    let mut out = Vec::with_capacity(total + 22);
    let mut index = Vec::with_capacity(entries.len());
    for (name, data) in entries {
        let (crc, size, offset) = (crc32(data), data.len() as u32, out.len() as u32);
        out.extend_from_slice(&local_header(name, crc, size));
        out.extend_from_slice(data);
        index.push((name.as_str(), crc, size, offset));
    }
    let cd_offset = out.len() as u32;
    out.extend_from_slice(&zip_trailer(&index, cd_offset));
    Some(out)
}

/// A member of an `.npz` archive written by [`write_npz_atomic`].
pub(crate) enum NpzMember<'a> {
    /// A ready `.npy` file (e.g. [`npy_strings`]).
    Bytes(Vec<u8>),
    /// A float64 array of `shape` (row-major `data`), written straight from `data`.
    F64(Vec<usize>, &'a [f64]),
}

impl NpzMember<'_> {
    /// The `.npy` header (empty for [`NpzMember::Bytes`]) and the size of the member.
    fn header(&self) -> (Vec<u8>, usize) {
        match self {
            NpzMember::Bytes(b) => (Vec::new(), b.len()),
            NpzMember::F64(shape, data) => {
                let header = npy::header(<f64 as npy::NpyElement>::DESCR, shape);
                assert_eq!(
                    shape.iter().product::<usize>(),
                    data.len(),
                    "the data fit the shape"
                );
                let len = header.len() + 8 * data.len();
                (header, len)
            }
        }
    }
}

/// A writer that passes everything on and keeps the CRC-32 of what passed.
struct CrcWriter<'w, W: Write> {
    inner: &'w mut W,
    crc: crc32fast::Hasher,
}

impl<W: Write> Write for CrcWriter<'_, W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.crc.update(&buf[..n]);
        Ok(n)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

/// Writes an `.npz` archive of the named members to `path` atomically, streaming each
/// member into the temporary file (no copy of the archive in memory) and filling in the
/// CRC-32s of the local headers at the end: the bytes of [`zip_stored`] on the same
/// members. `too_large` is the message for an archive beyond the zip limits.
///
/// # Errors
/// [`FormatError::Invalid`] beyond the 4 GiB limit (nothing written);
/// [`FormatError::Write`].
pub(crate) fn write_npz_atomic(
    path: &Path,
    members: &[(String, NpzMember<'_>)],
    too_large: &str,
) -> Result<()> {
    let write_err = |source| FormatError::Write {
        path: path.to_path_buf(),
        source,
    };
    let mut headers = Vec::with_capacity(members.len());
    for (_, m) in members {
        headers.push(m.header());
    }
    if !fits_zip(
        members
            .iter()
            .zip(&headers)
            .map(|((n, _), (_, len))| (n.len(), *len)),
    ) {
        return Err(FormatError::invalid(path, Location::File, too_large));
    }
    let mut out = crate::atomic::AtomicFile::create(path).map_err(write_err)?;
    let index = write_members(&mut out, members, &headers).map_err(write_err)?;
    out.commit().map_err(write_err)?;
    debug_assert_eq!(index.len(), members.len());
    Ok(())
}

/// The members, the central directory and the CRC-32s (see [`write_npz_atomic`]).
fn write_members<F: Write + Seek>(
    file: &mut F,
    members: &[(String, NpzMember<'_>)],
    headers: &[(Vec<u8>, usize)],
) -> io::Result<Vec<(u32, u32)>> {
    let mut w = io::BufWriter::with_capacity(1 << 16, file);
    let mut offset = 0u64;
    let mut index = Vec::with_capacity(members.len());
    for ((name, m), (header, len)) in members.iter().zip(headers) {
        w.write_all(&local_header(name, 0, *len as u32))?;
        let mut c = CrcWriter {
            inner: &mut w,
            crc: crc32fast::Hasher::new(),
        };
        match m {
            NpzMember::Bytes(b) => c.write_all(b)?,
            NpzMember::F64(_, data) => {
                c.write_all(header)?;
                npy::write_data(data, &mut c)?;
            }
        }
        index.push((c.crc.finalize(), offset as u32));
        offset += (local_header_len(name) + len) as u64;
    }
    let entries: Vec<(&str, u32, u32, u32)> = members
        .iter()
        .zip(headers)
        .zip(&index)
        .map(|(((name, _), (_, len)), (crc, off))| (name.as_str(), *crc, *len as u32, *off))
        .collect();
    w.write_all(&zip_trailer(&entries, offset as u32))?;
    let file = w.into_inner().map_err(io::IntoInnerError::into_error)?;
    for (crc, off) in &index {
        file.seek(SeekFrom::Start(
            *off as u64 + LOCAL_HEADER_CRC_OFFSET as u64,
        ))?;
        file.write_all(&crc.to_le_bytes())?;
    }
    Ok(index)
}

/// The longest entry name a message shows whole.
const SHOWN_NAME: usize = 40;

/// An entry name for a message: at most [`SHOWN_NAME`] characters, then `…` (a corrupt
/// central directory can give a name of 64 KiB of binary).
pub(crate) fn shown(name: &str) -> String {
    let mut s: String = name.chars().take(SHOWN_NAME).collect();
    if s.len() < name.len() {
        s.push('…');
    }
    s
}

fn u16_at(b: &[u8], o: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(o..o + 2)?.try_into().ok()?))
}

fn u32_at(b: &[u8], o: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(o..o + 4)?.try_into().ok()?))
}

/// The entries `(name, data)` of a zip archive whose entries are stored uncompressed.
pub(crate) fn unzip_stored(b: &[u8]) -> std::result::Result<Vec<(String, &[u8])>, String> {
    let bad = || "not a valid .npz (zip) file".to_string();
    // The end-of-central-directory record: the last signature, before a comment.
    let eocd = (0..=b.len().saturating_sub(22))
        .rev()
        .take(22 + u16::MAX as usize)
        .find(|&o| u32_at(b, o) == Some(END_OF_CENTRAL))
        .ok_or_else(bad)?;
    let count = u16_at(b, eocd + 10).ok_or_else(bad)? as usize;
    let mut o = u32_at(b, eocd + 16).ok_or_else(bad)? as usize;
    if o == u32::MAX as usize {
        return Err("zip64 archives are not supported".into());
    }
    let mut entries = Vec::with_capacity(count);
    for _ in 0..count {
        if u32_at(b, o) != Some(CENTRAL_HEADER) {
            return Err(bad());
        }
        let method = u16_at(b, o + 10).ok_or_else(bad)?;
        let crc = u32_at(b, o + 16).ok_or_else(bad)?;
        let csize = u32_at(b, o + 20).ok_or_else(bad)? as usize;
        let usize_ = u32_at(b, o + 24).ok_or_else(bad)? as usize;
        let name_len = u16_at(b, o + 28).ok_or_else(bad)? as usize;
        let extra_len = u16_at(b, o + 30).ok_or_else(bad)? as usize;
        let comment_len = u16_at(b, o + 32).ok_or_else(bad)? as usize;
        let local = u32_at(b, o + 42).ok_or_else(bad)? as usize;
        let name = b.get(o + 46..o + 46 + name_len).ok_or_else(bad)?;
        let name = String::from_utf8_lossy(name).into_owned();
        if method != 0 || csize != usize_ {
            return Err(format!(
                "entry '{}' is compressed; only uncompressed .npz files (numpy.savez) are supported",
                shown(&name)
            ));
        }
        if csize == u32::MAX as usize || local == u32::MAX as usize {
            return Err("zip64 archives are not supported".into());
        }
        if u32_at(b, local) != Some(LOCAL_HEADER) {
            return Err(bad());
        }
        let start = local
            + 30
            + u16_at(b, local + 26).ok_or_else(bad)? as usize
            + u16_at(b, local + 28).ok_or_else(bad)? as usize;
        let data = b.get(start..start + csize).ok_or_else(bad)?;
        if crc32(data) != crc {
            return Err(format!(
                "entry '{}' is corrupt (CRC mismatch)",
                shown(&name)
            ));
        }
        entries.push((name, data));
        o += 46 + name_len + extra_len + comment_len;
    }
    Ok(entries)
}

/// The width of the byte strings of a `meta` array.
const META_WIDTH: usize = 16;

/// The `.npy` file of a one-dimensional array of byte strings (`numpy` dtype `|S16`, e.g.
/// `array([b'natural', b'linear_gaussian'])`).
///
/// # Panics
/// If a string is longer than 16 bytes.
pub(crate) fn npy_strings(items: &[&str]) -> Vec<u8> {
    let mut out = npy::header(&format!("|S{META_WIDTH}"), &[items.len()]);
    out.reserve(META_WIDTH * items.len());
    for s in items {
        assert!(s.len() <= META_WIDTH, "a meta string has at most 16 bytes");
        out.extend_from_slice(s.as_bytes());
        out.resize(out.len() + META_WIDTH - s.len(), 0);
    }
    out
}

/// The strings of a `.npy` array of byte strings (`|S<k>`, one dimension), `None` if the
/// bytes are not such an array.
pub(crate) fn parse_npy_strings(b: &[u8]) -> Option<Vec<String>> {
    let h = npy::parse_header(b).ok()?;
    let width = h
        .descr
        .strip_prefix("|S")
        .or_else(|| h.descr.strip_prefix('S'))?
        .parse::<usize>()
        .ok()?;
    let &[count] = h.shape.as_slice() else {
        return None;
    };
    let data = &b[h.data_start..];
    if width == 0 || Some(data.len() as u64) != (width as u64).checked_mul(count) {
        return None;
    }
    data.chunks(width)
        .map(|c| {
            let end = c.iter().position(|&x| x == 0).unwrap_or(c.len());
            std::str::from_utf8(&c[..end]).ok().map(str::to_owned)
        })
        .collect()
}

/// The arrays of a `.npz` file, read by name, with one-line errors naming the file and
/// the array.
pub(crate) struct NpzReader<'a> {
    path: &'a Path,
    entries: Vec<(String, &'a [u8])>,
}

impl<'a> NpzReader<'a> {
    /// The archive in `bytes` (read from `path`).
    ///
    /// # Errors
    /// [`FormatError::Invalid`] if the bytes are not an uncompressed zip archive.
    pub fn new(bytes: &'a [u8], path: &'a Path) -> Result<Self> {
        let entries =
            unzip_stored(bytes).map_err(|m| FormatError::invalid(path, Location::File, m))?;
        Ok(Self { path, entries })
    }

    /// Rejects an archive holding anything but the arrays `allowed` (`name.npy` entries):
    /// an unknown member is an error naming it, as an unknown field of a JSON file is.
    pub fn only(&self, allowed: &[&str]) -> Result<()> {
        for (entry, _) in &self.entries {
            let known = entry
                .strip_suffix(".npy")
                .is_some_and(|n| allowed.contains(&n));
            if !known {
                let expected: Vec<String> = allowed.iter().map(|a| format!("'{a}'")).collect();
                return Err(FormatError::invalid(
                    self.path,
                    Location::File,
                    format!(
                        "unknown array '{}' (expected {})",
                        shown(entry.strip_suffix(".npy").unwrap_or(entry)),
                        expected.join(", ")
                    ),
                ));
            }
        }
        Ok(())
    }

    /// An error about array `name`.
    pub fn err(&self, name: &str, message: impl Into<String>) -> FormatError {
        FormatError::invalid(self.path, Location::field(name), message)
    }

    /// Whether the archive has the member `name.npy`.
    pub fn has(&self, name: &str) -> bool {
        let file = format!("{name}.npy");
        self.entries.iter().any(|(n, _)| *n == file)
    }

    fn entry(&self, name: &str) -> Result<&'a [u8]> {
        let file = format!("{name}.npy");
        self.entries
            .iter()
            .find(|(n, _)| *n == file)
            .map(|(_, d)| *d)
            .ok_or_else(|| {
                FormatError::invalid(self.path, Location::File, format!("no array '{name}'"))
            })
    }

    /// The float64 array `name`, which must have `shape` (`None` entries: any length,
    /// given back in the result).
    pub fn f64(&self, name: &str, shape: &[Option<usize>]) -> Result<(Vec<usize>, Vec<f64>)> {
        let (found, data) = npy::read_f64(self.entry(name)?, false)
            .map_err(|e| self.err(name, format!("not a float64 array: {e}")))?;
        let fits = found.len() == shape.len()
            && found
                .iter()
                .zip(shape)
                .all(|(f, s)| s.is_none_or(|s| s == *f));
        if !fits {
            let want: Vec<String> = shape
                .iter()
                .map(|s| s.map_or("_".into(), |s| s.to_string()))
                .collect();
            return Err(self.err(
                name,
                format!("expected shape ({}), found {found:?}", want.join(", ")),
            ));
        }
        Ok((found, data))
    }

    /// The byte-string array `name` (e.g. `meta`).
    pub fn strings(&self, name: &str) -> Result<Vec<String>> {
        parse_npy_strings(self.entry(name)?)
            .ok_or_else(|| self.err(name, "not a one-dimensional array of byte strings"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32_matches_the_standard_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
    }

    #[test]
    fn long_entry_names_are_shortened_in_messages() {
        let long = "x".repeat(1000);
        let zip = zip_stored(&[(long.clone(), b"data".to_vec())]).unwrap();
        let path = Path::new("p.npz");
        let e = NpzReader::new(&zip, path)
            .unwrap()
            .only(&["gain"])
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            format!(
                "p.npz: unknown array '{}…' (expected 'gain')",
                "x".repeat(40)
            )
        );
        // A compressed entry, and one whose CRC does not match.
        let mut b = zip.clone();
        let method = b.len() - 22 - (46 + long.len()) + 10;
        b[method] = 8;
        let e = unzip_stored(&b).unwrap_err();
        assert!(
            e.starts_with(&format!("entry '{}…' is compressed", "x".repeat(40))),
            "{e}"
        );
        let mut b = zip;
        b[30 + long.len()] ^= 1;
        let e = unzip_stored(&b).unwrap_err();
        assert_eq!(
            e,
            format!("entry '{}…' is corrupt (CRC mismatch)", "x".repeat(40))
        );
    }

    #[test]
    fn string_arrays_round_trip() {
        let b = npy_strings(&["natural", "linear_gaussian"]);
        assert_eq!(b.len() % 16, 0);
        assert_eq!(&b[..6], b"\x93NUMPY");
        let header_end = 10 + u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!(header_end % 64, 0);
        assert_eq!(b[header_end - 1], b'\n');
        assert_eq!(
            parse_npy_strings(&b).unwrap(),
            vec!["natural".to_string(), "linear_gaussian".to_string()]
        );
        assert!(parse_npy_strings(&npy::encode(&[2], &[1.0, 2.0])).is_none());
        assert!(parse_npy_strings(b"junk").is_none());
    }

    #[test]
    fn arrays_are_read_by_name_and_shape() {
        let zip = zip_stored(&[
            (
                "a.npy".into(),
                npy::encode(&[2, 3], &[1., 2., 3., 4., 5., 6.]),
            ),
            ("meta.npy".into(), npy_strings(&["x"])),
        ])
        .unwrap();
        let path = Path::new("p.npz");
        let r = NpzReader::new(&zip, path).unwrap();
        assert_eq!(
            r.f64("a", &[None, Some(3)]).unwrap(),
            (vec![2, 3], vec![1., 2., 3., 4., 5., 6.])
        );
        assert_eq!(
            r.f64("a", &[Some(3), None]).unwrap_err().to_string(),
            "p.npz: a: expected shape (3, _), found [2, 3]"
        );
        assert_eq!(
            r.f64("b", &[]).unwrap_err().to_string(),
            "p.npz: no array 'b'"
        );
        assert!(r
            .f64("meta", &[None])
            .unwrap_err()
            .to_string()
            .starts_with("p.npz: meta: not a float64 array"));
        assert_eq!(r.strings("meta").unwrap(), vec!["x".to_string()]);
        r.only(&["a", "meta"]).unwrap();
        assert_eq!(
            r.only(&["meta", "b"]).unwrap_err().to_string(),
            "p.npz: unknown array 'a' (expected 'meta', 'b')"
        );
        assert_eq!(
            r.strings("a").unwrap_err().to_string(),
            "p.npz: a: not a one-dimensional array of byte strings"
        );
    }
}
