//! NumPy's `.npy` format, as much of it as apcd's files use: headers of versions 1.0–3.0,
//! little- and big-endian float64, float32 and int64 data, C or Fortran order.
//!
//! A file is the magic string `\x93NUMPY`, the version (two bytes), the length of the
//! header (two bytes in version 1, four in versions 2 and 3, little-endian), the header — a
//! Python dictionary literal such as `{'descr': '<f8', 'fortran_order': False, 'shape':
//! (3, 51, 2), }` padded with spaces and ended by a newline — and the data, the entries
//! one after the other in C order (the last index fastest) or, with `fortran_order`, in
//! Fortran order (the first index fastest).
//!
//! [`header`] writes a header as `numpy.save` lays it out (padded so that the data start at
//! a multiple of 64 bytes; the dictionary without NumPy's trailing comma); [`read_f64`] and
//! [`read_i64`] read a file back into its shape and its entries in C order. The reader
//! parses the dictionary itself (keys `descr`, `fortran_order`, `shape` in any order,
//! single or double quotes, any spacing, a trailing comma, at most 64 dimensions as in
//! NumPy) and checks the data's size against the shape before it allocates anything, so a
//! short file claiming a huge shape is refused at once.

use std::fmt;

/// The magic string every `.npy` file starts with.
const MAGIC: &[u8] = b"\x93NUMPY";

/// The data of a file written by [`header`] start at a multiple of this.
const ALIGN: usize = 64;

/// The most dimensions an array may have (NumPy's own limit, `NPY_MAXDIMS`, is 64).
const MAX_DIMS: usize = 64;

/// An element type of the arrays this crate writes: float64 (`'<f8'`) or int64
/// (`'<i8'`), little-endian.
pub trait NpyElement: Copy + private::Sealed {
    /// NumPy's type descriptor, e.g. `'<f8'`.
    const DESCR: &'static str;
    /// Appends the entries' little-endian bytes to `out`.
    fn extend_le_bytes(data: &[Self], out: &mut Vec<u8>);
}

mod private {
    pub trait Sealed {}
    impl Sealed for f64 {}
    impl Sealed for i64 {}
}

macro_rules! npy_element {
    ($t:ty, $descr:literal) => {
        impl NpyElement for $t {
            const DESCR: &'static str = $descr;
            fn extend_le_bytes(data: &[Self], out: &mut Vec<u8>) {
                out.reserve(std::mem::size_of::<$t>() * data.len());
                for x in data {
                    out.extend_from_slice(&x.to_le_bytes());
                }
            }
        }
    };
}

npy_element!(f64, "<f8");
npy_element!(i64, "<i8");

/// The header of an `.npy` file of a C-order array of `shape` with type descriptor
/// `descr` (magic string to newline): `{'descr': '<f8', 'fortran_order': False,
/// 'shape': (2, 3)}`, padded with spaces so that the data start at a multiple of 64
/// bytes. Version 1.0: the header of at most [`MAX_DIMS`] dimensions is far shorter than
/// version 1's limit of 65 535 bytes.
///
/// # Panics
/// If `shape` has more than [`MAX_DIMS`] dimensions or `descr` is longer than 16 bytes.
pub fn header(descr: &str, shape: &[usize]) -> Vec<u8> {
    assert!(
        shape.len() <= MAX_DIMS && descr.len() <= 16,
        "an .npy header of NumPy's limits"
    );
    let dict = format!(
        "{{'descr': '{descr}', 'fortran_order': False, 'shape': {}}}",
        shape_text(shape)
    );
    // Magic (6), version (2), the length (2), the dictionary, 1 to 64 spaces and a newline
    // (a whole 64 spaces when the unpadded header is already aligned, as `numpy.save` pads
    // it).
    let prefix = MAGIC.len() + 2 + 2;
    let unpadded = prefix + dict.len() + 1;
    let total = unpadded + (ALIGN - unpadded % ALIGN);
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(
        &u16::try_from(total - prefix)
            .expect("a short header")
            .to_le_bytes(),
    );
    out.extend_from_slice(dict.as_bytes());
    out.resize(total - 1, b' ');
    out.push(b'\n');
    out
}

/// The `.npy` file of a C-order array of `shape` holding `data`.
///
/// # Panics
/// If `data` does not have `shape`'s number of entries.
pub fn encode<T: NpyElement>(shape: &[usize], data: &[T]) -> Vec<u8> {
    assert_eq!(
        shape.iter().product::<usize>(),
        data.len(),
        "the data fit the shape"
    );
    let mut out = header(T::DESCR, shape);
    T::extend_le_bytes(data, &mut out);
    out
}

/// Writes the entries' little-endian bytes to `w`, a block at a time (no copy of the whole
/// array in memory).
///
/// # Errors
/// The I/O error of `w`.
pub fn write_data<T: NpyElement>(data: &[T], w: &mut dyn std::io::Write) -> std::io::Result<()> {
    let mut buf = Vec::with_capacity(1 << 16);
    for block in data.chunks(1 << 13) {
        buf.clear();
        T::extend_le_bytes(block, &mut buf);
        w.write_all(&buf)?;
    }
    Ok(())
}

/// Why an `.npy` file could not be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NpyError {
    /// Not an `.npy` file, or a header that cannot be parsed: what is wrong.
    Header(String),
    /// The type descriptor (as written in the file, e.g. `'<i8'`) is not one asked for.
    Dtype(String),
    /// The data after the header are not the size the shape and the type ask for.
    Size {
        /// The declared shape.
        shape: Vec<u64>,
        /// Bytes per entry.
        item: u64,
        /// The bytes the shape needs (`None`: more than can be counted).
        needed: Option<u64>,
        /// The bytes the file holds after the header.
        held: u64,
    },
}

impl fmt::Display for NpyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            NpyError::Header(m) => write!(f, "not a valid .npy file: {m}"),
            NpyError::Dtype(d) => write!(f, "unsupported dtype {d}"),
            NpyError::Size {
                shape,
                item,
                needed,
                held,
            } => {
                let needed = match needed {
                    Some(b) => bytes_text(*b),
                    None => "more bytes than can be counted".to_string(),
                };
                write!(
                    f,
                    "the header declares shape {} of {item}-byte numbers ({needed}), but the file holds {held} bytes of data",
                    shape_text(shape)
                )
            }
        }
    }
}

/// A shape as Python writes a tuple: `(2, 3)`, `(4,)`, `()`.
pub fn shape_text<D: ToString>(shape: &[D]) -> String {
    let parts: Vec<String> = shape.iter().map(D::to_string).collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

/// A byte count for a message: `212 bytes`, `3.5 MB`, `48.0 GB`.
fn bytes_text(b: u64) -> String {
    let x = b as f64;
    if x >= 1e9 {
        format!("{:.1} GB", x / 1e9)
    } else if x >= 1e6 {
        format!("{:.1} MB", x / 1e6)
    } else {
        format!("{b} bytes")
    }
}

/// The kind of number of a type descriptor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// `f8`.
    F64,
    /// `f4`.
    F32,
    /// `i8`.
    I64,
}

/// What an `.npy` header declares.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Header {
    /// The type descriptor as written, e.g. `<f8`.
    pub descr: String,
    /// The number type and whether it is big-endian, if the descriptor is one this
    /// reader knows (`<f8 >f8 <f4 >f4 <i8 >i8`).
    pub kind: Option<(Kind, bool)>,
    /// Bytes per entry (parsed from the descriptor, e.g. 8 for `<f8`; 0 if unknown).
    pub item: u64,
    /// Whether the data are in Fortran order.
    pub fortran_order: bool,
    /// The shape.
    pub shape: Vec<u64>,
    /// The format's version, `(major, minor)`.
    pub version: (u8, u8),
    /// The text of the dictionary (without the padding and newline).
    pub dict: String,
    /// Where the data start.
    pub data_start: usize,
}

/// Parses the header at the start of `bytes`.
///
/// # Errors
/// [`NpyError::Header`] for anything but an `.npy` header of version 1.0, 2.0 or 3.0 with
/// the three keys.
pub fn parse_header(bytes: &[u8]) -> Result<Header, NpyError> {
    let bad = |m: &str| NpyError::Header(m.to_string());
    let rest = bytes
        .strip_prefix(MAGIC)
        .ok_or_else(|| bad("start does not match the magic string"))?;
    let (major, minor) = match rest {
        [major, minor, ..] => (*major, *minor),
        _ => return Err(bad("the file ends inside the header")),
    };
    // The header's length: two bytes in version 1, four in versions 2 and 3 (little-endian).
    let width = match (major, minor) {
        (1, 0) => 2,
        (2 | 3, 0) => 4,
        _ => {
            return Err(NpyError::Header(format!(
                "unknown version number: {major}.{minor}"
            )))
        }
    };
    let len = rest
        .get(2..2 + width)
        .ok_or_else(|| bad("the file ends inside the header"))?
        .iter()
        .rev()
        .fold(0usize, |acc, &b| acc << 8 | b as usize);
    let start = MAGIC.len() + 2 + width;
    let end = start
        .checked_add(len)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| bad("the file ends inside the header"))?;
    let text =
        std::str::from_utf8(&bytes[start..end]).map_err(|_| bad("the header is not UTF-8 text"))?;
    if major < 3 && !text.is_ascii() {
        return Err(bad("non-ASCII text in the header of a version 1 or 2 file"));
    }
    let dict = text.trim_end_matches([' ', '\t', '\n', '\r', '\x0c']);
    let fields = parse_dict(dict).map_err(NpyError::Header)?;
    let item = descr_item(&fields.descr);
    let kind = match fields.descr.as_str() {
        "<f8" => Some((Kind::F64, false)),
        ">f8" => Some((Kind::F64, true)),
        "<f4" => Some((Kind::F32, false)),
        ">f4" => Some((Kind::F32, true)),
        "<i8" => Some((Kind::I64, false)),
        ">i8" => Some((Kind::I64, true)),
        _ => None,
    };
    Ok(Header {
        descr: fields.descr,
        kind,
        item,
        fortran_order: fields.fortran_order,
        shape: fields.shape,
        version: (major, minor),
        dict: dict.to_string(),
        data_start: end,
    })
}

/// Bytes per entry of a descriptor such as `<f8` or `|S16` (0 if it is not of that form).
fn descr_item(descr: &str) -> u64 {
    descr
        .trim_start_matches(['<', '>', '|', '='])
        .get(1..)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0)
}

/// The three fields of a header dictionary.
struct Fields {
    descr: String,
    fortran_order: bool,
    shape: Vec<u64>,
}

/// Parses `{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }`.
fn parse_dict(text: &str) -> Result<Fields, String> {
    let mut p = Parser {
        s: text.as_bytes(),
        i: 0,
    };
    p.skip_space();
    p.expect(b'{')?;
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    loop {
        p.skip_space();
        if p.eat(b'}') {
            break;
        }
        let key = p.string()?;
        p.skip_space();
        p.expect(b':')?;
        p.skip_space();
        match key.as_str() {
            "descr" if descr.is_none() => descr = Some(p.descr()?),
            "fortran_order" if fortran.is_none() => fortran = Some(p.boolean()?),
            "shape" if shape.is_none() => shape = Some(p.tuple()?),
            "descr" | "fortran_order" | "shape" => return Err(format!("key '{key}' twice")),
            _ => return Err(format!("unknown key '{key}'")),
        }
        p.skip_space();
        if p.eat(b',') {
            continue;
        }
        p.skip_space();
        p.expect(b'}')?;
        break;
    }
    p.skip_space();
    if p.i != p.s.len() {
        return Err("text after the header dictionary".into());
    }
    Ok(Fields {
        descr: descr.ok_or("missing key 'descr'")?,
        fortran_order: fortran.ok_or("missing key 'fortran_order'")?,
        shape: shape.ok_or("missing key 'shape'")?,
    })
}

/// A cursor over the header dictionary's bytes.
struct Parser<'a> {
    s: &'a [u8],
    i: usize,
}

impl Parser<'_> {
    fn skip_space(&mut self) {
        while self.s.get(self.i).is_some_and(u8::is_ascii_whitespace) {
            self.i += 1;
        }
    }

    fn eat(&mut self, c: u8) -> bool {
        let hit = self.s.get(self.i) == Some(&c);
        if hit {
            self.i += 1;
        }
        hit
    }

    fn expect(&mut self, c: u8) -> Result<(), String> {
        if self.eat(c) {
            Ok(())
        } else {
            Err(format!(
                "expected '{}' at byte {} of the header dictionary",
                c as char, self.i
            ))
        }
    }

    /// A quoted string without escapes, `'…'` or `"…"`.
    fn string(&mut self) -> Result<String, String> {
        let q = match self.s.get(self.i) {
            Some(&q @ (b'\'' | b'"')) => q,
            _ => {
                return Err(format!(
                    "expected a quoted key at byte {} of the header dictionary",
                    self.i
                ))
            }
        };
        let start = self.i + 1;
        let len = self.s[start..]
            .iter()
            .position(|&c| c == q)
            .ok_or("an unterminated string in the header dictionary")?;
        let body = &self.s[start..start + len];
        if body.contains(&b'\\') {
            return Err("escapes in a header string are not supported".into());
        }
        self.i = start + len + 1;
        String::from_utf8(body.to_vec()).map_err(|_| "a header string is not UTF-8".into())
    }

    /// The value of `descr`: a string (a structured dtype, a list, is refused).
    fn descr(&mut self) -> Result<String, String> {
        if self.s.get(self.i) == Some(&b'[') {
            return Err("structured dtypes are not supported".into());
        }
        self.string()
    }

    fn boolean(&mut self) -> Result<bool, String> {
        for (word, value) in [(&b"True"[..], true), (&b"False"[..], false)] {
            if self.s[self.i..].starts_with(word) {
                self.i += word.len();
                return Ok(value);
            }
        }
        Err("'fortran_order' is not True or False".into())
    }

    /// A tuple of at most [`MAX_DIMS`] non-negative integers: `()`, `(3,)`, `(2, 3)`,
    /// `(2, 3,)` (Python's `(3)` is a number, not a tuple).
    fn tuple(&mut self) -> Result<Vec<u64>, String> {
        self.expect(b'(')?;
        let mut dims = Vec::new();
        let mut comma = false;
        loop {
            self.skip_space();
            if self.eat(b')') {
                break;
            }
            if dims.len() == MAX_DIMS {
                return Err(format!("'shape' has more than {MAX_DIMS} dimensions"));
            }
            let start = self.i;
            while self.s.get(self.i).is_some_and(u8::is_ascii_digit) {
                self.i += 1;
            }
            let digits = std::str::from_utf8(&self.s[start..self.i]).expect("ASCII digits");
            let d: u64 = digits
                .parse()
                .map_err(|_| "'shape' is not a tuple of non-negative integers".to_string())?;
            dims.push(d);
            // Python 2 wrote long integers with an L.
            let _ = self.eat(b'L');
            self.skip_space();
            comma = self.eat(b',');
            if comma {
                continue;
            }
            self.skip_space();
            self.expect(b')')?;
            break;
        }
        if dims.len() == 1 && !comma {
            return Err("'shape' is not a tuple (a single dimension needs a comma: (3,))".into());
        }
        Ok(dims)
    }
}

/// An array read from an `.npy` file: its shape and its entries in C order.
pub type Array<T> = (Vec<usize>, Vec<T>);

/// Where the header of an `.npy` file ends (where its data start), from the file's first
/// bytes (at least 12, or the whole file): the length of `prefix` if they are not the
/// start of a header of a known version ([`parse_header`] then says what is wrong).
pub(crate) fn header_end(prefix: &[u8]) -> u64 {
    let fallback = prefix.len() as u64;
    let Some(rest) = prefix.strip_prefix(MAGIC) else {
        return fallback;
    };
    let width = match rest {
        [1, 0, ..] => 2,
        [2 | 3, 0, ..] => 4,
        _ => return fallback,
    };
    match rest.get(2..2 + width) {
        Some(len) => {
            let len = len.iter().rev().fold(0u64, |acc, &b| acc << 8 | b as u64);
            (MAGIC.len() + 2 + width) as u64 + len
        }
        None => fallback,
    }
}

/// The shape, after checking that the data after the header have the size it needs and
/// that every dimension fits a `usize`.
fn checked_shape(h: &Header, bytes: &[u8]) -> Result<Vec<usize>, NpyError> {
    checked_shape_held(h, (bytes.len() - h.data_start) as u64)
}

/// [`checked_shape`] for `held` bytes of data after the header (the file need not be in
/// memory).
pub(crate) fn checked_shape_held(h: &Header, held: u64) -> Result<Vec<usize>, NpyError> {
    let count = h.shape.iter().try_fold(1u64, |a, &k| a.checked_mul(k));
    let needed = count.and_then(|c| c.checked_mul(h.item));
    let shape: Option<Vec<usize>> = h.shape.iter().map(|&k| usize::try_from(k).ok()).collect();
    match (count.map(usize::try_from), needed, shape) {
        (Some(Ok(_)), Some(n), Some(shape)) if n == held => Ok(shape),
        _ => Err(size_error(h, needed, held)),
    }
}

/// The entries of `data`, `N` bytes each, converted by `from`.
fn decode<const N: usize, T>(data: &[u8], from: impl Fn([u8; N]) -> T) -> Vec<T> {
    data.chunks_exact(N)
        .map(|b| from(b.try_into().expect("chunks of N bytes")))
        .collect()
}

fn size_error(h: &Header, needed: Option<u64>, held: u64) -> NpyError {
    NpyError::Size {
        shape: h.shape.clone(),
        item: h.item,
        needed,
        held,
    }
}

/// The entries `raw` (in the file's order) in C order: a Fortran-order array's entries
/// reordered, a C-order array's returned as they are.
pub(crate) fn c_order<T: Copy>(shape: &[usize], raw: Vec<T>, fortran: bool) -> Vec<T> {
    if !fortran || shape.len() < 2 || raw.is_empty() {
        return raw;
    }
    // The entry with multi-index (i_0, …, i_{d-1}) lies at Σ_k i_k · s_k in Fortran order,
    // s_k = Π_{j<k} shape_j (no overflow: the product of all dimensions, the entry count,
    // fits, and none is 0 here). Visiting the indices in C order (the last fastest), the
    // offset moves by s_k when i_k steps up and back by (shape_k − 1) · s_k when it wraps.
    let d = shape.len();
    let mut stride = vec![1usize; d];
    for k in 1..d {
        stride[k] = stride[k - 1] * shape[k - 1];
    }
    let mut out = Vec::with_capacity(raw.len());
    let mut idx = vec![0usize; d];
    let mut off = 0usize;
    for _ in 0..raw.len() {
        out.push(raw[off]);
        for k in (0..d).rev() {
            idx[k] += 1;
            if idx[k] < shape[k] {
                off += stride[k];
                break;
            }
            idx[k] = 0;
            off -= (shape[k] - 1) * stride[k];
        }
    }
    out
}

/// The float64 array of an `.npy` file (`<f8` or `>f8`; also `<f4`/`>f4`, converted
/// exactly, if `float32` is set), in C order whatever the file's order.
///
/// # Errors
/// [`NpyError::Header`], [`NpyError::Dtype`] for any other type, [`NpyError::Size`] if
/// the data are not exactly what the shape needs.
pub fn read_f64(bytes: &[u8], float32: bool) -> Result<Array<f64>, NpyError> {
    let h = parse_header(bytes)?;
    let big = match h.kind {
        Some((Kind::F64, big)) => big,
        Some((Kind::F32, big)) if float32 => big,
        _ => return Err(NpyError::Dtype(format!("'{}'", h.descr))),
    };
    let shape = checked_shape(&h, bytes)?;
    let data = &bytes[h.data_start..];
    let raw: Vec<f64> = match (h.item, big) {
        (8, false) => decode(data, f64::from_le_bytes),
        (8, true) => decode(data, f64::from_be_bytes),
        (_, false) => decode(data, |b| f64::from(f32::from_le_bytes(b))),
        (_, true) => decode(data, |b| f64::from(f32::from_be_bytes(b))),
    };
    let values = c_order(&shape, raw, h.fortran_order);
    Ok((shape, values))
}

/// The int64 array of an `.npy` file (`<i8` or `>i8`), in C order (the discrete
/// rollouts' arrays, read back by the tests; nothing in the crate reads them).
///
/// # Errors
/// As [`read_f64`].
#[cfg(test)]
pub fn read_i64(bytes: &[u8]) -> Result<Array<i64>, NpyError> {
    let h = parse_header(bytes)?;
    let big = match h.kind {
        Some((Kind::I64, big)) => big,
        _ => return Err(NpyError::Dtype(format!("'{}'", h.descr))),
    };
    let shape = checked_shape(&h, bytes)?;
    let data = &bytes[h.data_start..];
    let raw = decode(
        data,
        if big {
            i64::from_be_bytes
        } else {
            i64::from_le_bytes
        },
    );
    let values = c_order(&shape, raw, h.fortran_order);
    Ok((shape, values))
}

/// An `.npy` (version 1.0) file of the header dictionary `dict`, padded as NumPy pads it,
/// followed by the bytes `data`: for tests of headers the writer would not produce.
#[cfg(test)]
pub(crate) fn with_dict(dict: &str, data: &[u8]) -> Vec<u8> {
    let mut header = dict.to_string();
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend_from_slice(data);
    bytes
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The 176 bytes `numpy.save` (NumPy 2.4.6) writes for `numpy.arange(6.0).reshape(2, 3)`,
    /// compared with NumPy's output when this test was written: the independent reference
    /// for the header layout. NumPy writes a trailing `, ` before `}`.
    fn numpy_2x3() -> Vec<u8> {
        let dict = "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }";
        let mut b = b"\x93NUMPY\x01\x00\x76\x00".to_vec();
        b.extend_from_slice(dict.as_bytes());
        b.resize(127, b' ');
        b.push(b'\n');
        for k in 0..6 {
            b.extend_from_slice(&f64::from(k).to_le_bytes());
        }
        b
    }

    #[test]
    fn numpy_files_are_read() {
        let b = numpy_2x3();
        assert_eq!(b.len(), 128 + 48);
        assert_eq!(
            read_f64(&b, false).unwrap(),
            (vec![2, 3], vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0])
        );
        let h = parse_header(&b).unwrap();
        assert_eq!(h.data_start, 128);
        assert_eq!(h.version, (1, 0));
    }

    #[test]
    fn headers_are_aligned_and_read_back() {
        for shape in [
            vec![],
            vec![0],
            vec![4],
            vec![2, 3],
            vec![3, 51, 2],
            vec![2; 9],
        ] {
            let n: usize = shape.iter().product();
            let data: Vec<f64> = (0..n).map(|k| k as f64 * 0.5 - 1.0).collect();
            let b = encode(&shape, &data);
            let h = parse_header(&b).unwrap();
            assert_eq!(h.data_start % 64, 0, "{shape:?}");
            assert_eq!(b[h.data_start - 1], b'\n');
            assert_eq!(read_f64(&b, false).unwrap(), (shape.clone(), data));
            let ints: Vec<i64> = (0..n as i64).map(|k| k * 7 - 3).collect();
            assert_eq!(read_i64(&encode(&shape, &ints)).unwrap(), (shape, ints));
        }
        // The most dimensions NumPy allows, each as large as can be written.
        let widest = header("<f8", &[usize::MAX; MAX_DIMS]);
        let h = parse_header(&widest).unwrap();
        assert_eq!((h.version, h.data_start), ((1, 0), widest.len()));
        assert_eq!(h.shape, vec![usize::MAX as u64; MAX_DIMS]);
        let text = |h: Vec<u8>| String::from_utf8(h[10..].to_vec()).unwrap();
        assert!(text(header("<f8", &[4]))
            .starts_with("{'descr': '<f8', 'fortran_order': False, 'shape': (4,)}   "));
        assert!(text(header("<i8", &[]))
            .starts_with("{'descr': '<i8', 'fortran_order': False, 'shape': ()}   "));
    }

    #[test]
    fn other_layouts_and_byte_orders_are_read_in_c_order() {
        // [[1, 2, 3], [4, 5, 6]] stored in Fortran order: 1 4 2 5 3 6.
        let f: Vec<u8> = [1.0f64, 4.0, 2.0, 5.0, 3.0, 6.0]
            .iter()
            .flat_map(|x| x.to_be_bytes())
            .collect();
        let b = with_dict(
            r#"{"shape": (2, 3), "fortran_order": True, "descr": ">f8"}"#,
            &f,
        );
        assert_eq!(
            read_f64(&b, false).unwrap(),
            (vec![2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
        );
        // A (2, 2, 2) array in Fortran order: entry [i, j, k] at i + 2j + 4k.
        let vals: Vec<f64> = (0..8).map(f64::from).collect();
        let le: Vec<u8> = vals.iter().flat_map(|x| x.to_le_bytes()).collect();
        let b = with_dict(
            "{'descr': '<f8', 'fortran_order': True, 'shape': (2, 2, 2), }",
            &le,
        );
        let (_, c) = read_f64(&b, false).unwrap();
        for i in 0..2 {
            for j in 0..2 {
                for k in 0..2 {
                    assert_eq!(c[(i * 2 + j) * 2 + k], (i + 2 * j + 4 * k) as f64);
                }
            }
        }
        let f32s: Vec<u8> = [1.5f32, -0.25]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let b = with_dict(
            "{'descr': '<f4', 'fortran_order': False, 'shape': (2,), }",
            &f32s,
        );
        assert_eq!(read_f64(&b, true).unwrap(), (vec![2], vec![1.5, -0.25]));
        assert_eq!(
            read_f64(&b, false).unwrap_err(),
            NpyError::Dtype("'<f4'".into())
        );
        assert_eq!(
            read_i64(&numpy_2x3()).unwrap_err().to_string(),
            "unsupported dtype '<f8'"
        );
    }

    #[test]
    fn malformed_files_are_refused_with_a_reason() {
        let err = |b: &[u8]| read_f64(b, true).unwrap_err().to_string();
        assert_eq!(
            err(b"junk"),
            "not a valid .npy file: start does not match the magic string"
        );
        assert_eq!(
            err(b"\x93NUMPY\x04\x00\x10\x00"),
            "not a valid .npy file: unknown version number: 4.0"
        );
        assert!(err(&numpy_2x3()[..100]).contains("ends inside the header"));
        let d = [0u8; 8];
        for (dict, why) in [
            (
                "{'descr': '<f8', 'shape': (1,)}",
                "missing key 'fortran_order'",
            ),
            (
                "{'descr': '<f8', 'fortran_order': False, 'shape': (1,), 'x': 1}",
                "unknown key 'x'",
            ),
            (
                "{'descr': '<f8', 'fortran_order': 0, 'shape': (1,)}",
                "not True or False",
            ),
            (
                "{'descr': '<f8', 'fortran_order': False, 'shape': (-1,)}",
                "non-negative integers",
            ),
            (
                "{'descr': '<f8', 'fortran_order': False, 'shape': (1,)} x",
                "text after",
            ),
            (
                "{'descr': [('a', '<f8')], 'fortran_order': False, 'shape': (1,)}",
                "structured",
            ),
            (
                "{'descr': '<f8', 'descr': '<f8', 'fortran_order': False, 'shape': (1,)}",
                "twice",
            ),
            ("{'descr: '<f8'", "expected ':'"),
            (
                "{'descr': '<f8', 'fortran_order': False, 'shape': (1)}",
                "needs a comma",
            ),
        ] {
            let e = err(&with_dict(dict, &d));
            assert!(
                e.starts_with("not a valid .npy file: ") && e.contains(why),
                "{dict}: {e}"
            );
        }
        let e = err(&with_dict(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (2,)}",
            &d,
        ));
        assert_eq!(
            e,
            "the header declares shape (2,) of 8-byte numbers (16 bytes), but the file holds 8 bytes of data"
        );
        let e = err(&with_dict(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (18446744073709551615, 3)}",
            &d,
        ));
        assert!(e.contains("more bytes than can be counted"), "{e}");
        let many = format!(
            "{{'descr': '<f8', 'fortran_order': True, 'shape': ({}1,)}}",
            "1, ".repeat(MAX_DIMS)
        );
        assert!(err(&with_dict(&many, &d)).contains("more than 64 dimensions"));
        // NumPy's padding is spaces: a NUL in it is refused.
        let mut nul = with_dict(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (1,)}",
            &d,
        );
        nul[100] = 0;
        assert!(err(&nul).contains("not a valid .npy file"));
        // Leading spaces, which Python's parser skips, are accepted.
        let lead = with_dict(
            " {'descr': '<f8', 'fortran_order': False, 'shape': (1,)}",
            &d,
        );
        assert_eq!(read_f64(&lead, false).unwrap(), (vec![1], vec![0.0]));
        // A version 2.0 header (a four-byte length) reads as version 1.0 does.
        let v1 = numpy_2x3();
        let mut v2 = b"\x93NUMPY\x02\x00".to_vec();
        v2.extend_from_slice(&(0x74u32).to_le_bytes());
        v2.extend_from_slice(&v1[10..]);
        v2.drain(100..102); // two spaces less of padding: the data start at 128 again
        let h = parse_header(&v2).unwrap();
        assert_eq!((h.version, h.data_start), ((2, 0), 128));
        assert_eq!(read_f64(&v2, false).unwrap(), read_f64(&v1, false).unwrap());
        // Too much data is refused as well.
        let mut long = numpy_2x3();
        long.extend_from_slice(&[0; 8]);
        assert!(err(&long).contains("but the file holds 56 bytes"));
    }
}
