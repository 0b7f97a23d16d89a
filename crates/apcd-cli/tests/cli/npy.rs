//! `.npy` files for the tests, written and read here as NumPy writes them, independently
//! of the `apcd_formats` code the binary uses: a header dictionary with NumPy's trailing
//! `, }`, padded with spaces to a multiple of 64 bytes, then the little-endian data in
//! C order.

use std::fs;
use std::path::Path;

/// A C-order array of `f64` or `i64` read from or written to an `.npy` file.
#[derive(Debug, Clone, PartialEq)]
pub struct Npy<T> {
    pub shape: Vec<usize>,
    pub data: Vec<T>,
}

impl<T: Copy> Npy<T> {
    pub fn filled(shape: &[usize], value: T) -> Self {
        Self {
            shape: shape.to_vec(),
            data: vec![value; shape.iter().product()],
        }
    }

    fn offset(&self, idx: &[usize]) -> usize {
        assert_eq!(idx.len(), self.shape.len(), "an index per dimension");
        idx.iter().zip(&self.shape).fold(0, |o, (&i, &d)| {
            assert!(i < d, "index {idx:?} in shape {:?}", self.shape);
            o * d + i
        })
    }

    pub fn at(&self, idx: &[usize]) -> T {
        self.data[self.offset(idx)]
    }

    pub fn set(&mut self, idx: &[usize], value: T) {
        let o = self.offset(idx);
        self.data[o] = value;
    }
}

/// The `.npy` file of a C-order array of type `descr` (e.g. `<f8`) and `shape` whose data
/// are the bytes `data` (which need not fit the shape: for tests of malformed files).
pub fn bytes_of(descr: &str, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let tuple = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {tuple}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

/// Writes a float64 array.
pub fn write_f64(path: &Path, a: &Npy<f64>) {
    let data: Vec<u8> = a.data.iter().flat_map(|x| x.to_le_bytes()).collect();
    fs::write(path, bytes_of("<f8", &a.shape, &data)).unwrap();
}

/// The header's type descriptor and shape, and the data bytes.
fn parts(path: &Path) -> (String, Vec<usize>, Vec<u8>) {
    let b = fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(
        &b[..8],
        b"\x93NUMPY\x01\x00",
        "{}: version 1.0",
        path.display()
    );
    let len = u16::from_le_bytes([b[8], b[9]]) as usize;
    let header = std::str::from_utf8(&b[10..10 + len]).unwrap();
    assert!(header.ends_with('\n') && (10 + len) % 64 == 0, "{header:?}");
    let field = |key: &str| {
        let start = header.find(&format!("'{key}': ")).expect(key) + key.len() + 4;
        &header[start..]
    };
    let descr = field("descr").split('\'').nth(1).unwrap().to_string();
    assert!(field("fortran_order").starts_with("False"), "{header}");
    let tuple = field("shape");
    let shape = tuple[1..tuple.find(')').unwrap()]
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().unwrap())
        .collect();
    (descr, shape, b[10 + len..].to_vec())
}

/// Reads an array of 8-byte entries of type `descr` (C order), converted by `from`.
fn read<T>(path: &Path, descr: &str, from: fn([u8; 8]) -> T) -> Npy<T> {
    let (found, shape, data) = parts(path);
    assert_eq!(found, descr, "{}", path.display());
    let data = data
        .chunks_exact(8)
        .map(|c| from(c.try_into().unwrap()))
        .collect::<Vec<T>>();
    assert_eq!(data.len(), shape.iter().product::<usize>());
    Npy { shape, data }
}

/// Reads a float64 array (`<f8`, C order).
pub fn read_f64(path: &Path) -> Npy<f64> {
    read(path, "<f8", f64::from_le_bytes)
}

/// Reads an int64 array (`<i8`, C order).
pub fn read_i64(path: &Path) -> Npy<i64> {
    read(path, "<i8", i64::from_le_bytes)
}
