//! NumPy arrays in and out.
//!
//! Inputs are converted once to `float64` in C (row-major) order, whatever their memory
//! layout: a C-contiguous `float64` array is copied as it is; a Fortran-ordered, strided or
//! reversed view of one is read element by element in index order; anything else (integer
//! and other float widths, other byte orders, nested lists, pandas frames) goes through
//! `numpy.asarray(a, float64, order="C")` (not `ascontiguousarray`, which turns a 0-D
//! array into a 1-D one). Every layout of the same values therefore gives the
//! same entries, bit for bit. Complex, boolean, string and object arrays are rejected with a
//! `TypeError` naming the parameter, and so are masked arrays (`numpy.ma`), whose mask would
//! otherwise be dropped without a word — except for demonstrations, where a masked entry is a
//! missing one ([`unmasked_demonstrations`]). Outputs are built from the Rust storage in one
//! pass and handed to NumPy without a further copy.

use apcd::Steps;
use nalgebra::{DMatrix, DVector};
use numpy::ndarray::{Array, IxDyn};
use numpy::{IntoPyArray, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyTypeError;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::{PyAny, PyDict, PyModule, PyType};

use crate::errors::{model_error, Place};

/// A parameter given per step: `apcd.per_step(array)` marks the leading axis of `array` as
/// the step axis (`T` entries for the transition's `F, f, Q`, `T+1` for the others).
#[pyclass(module = "apcd", name = "PerStep", frozen)]
pub struct PerStep {
    /// The wrapped array-like.
    #[pyo3(get)]
    pub array: Py<PyAny>,
}

#[pymethods]
impl PerStep {
    #[new]
    fn new(array: Py<PyAny>) -> Self {
        PerStep { array }
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let shape = self.array.bind(py).getattr("shape").ok();
        Ok(match shape {
            Some(s) => format!("apcd.per_step(<array of shape {}>)", s.str()?),
            None => "apcd.per_step(...)".to_string(),
        })
    }
}

/// Marks a parameter of `LinearGaussianModel` / `DiscreteModel` as per step: its leading
/// axis is the time step (`T` entries for the transition, `T+1` for the prior, the
/// emission). Without it, an array is the same at every step; the shape is never guessed.
#[pyfunction]
pub fn per_step(array: Py<PyAny>) -> PerStep {
    PerStep { array }
}

/// A C-contiguous float64 array with its shape.
pub struct Floats {
    /// The shape.
    pub shape: Vec<usize>,
    /// The entries in C order.
    pub data: Vec<f64>,
}

/// Converts any array-like of real numbers to C-contiguous float64 (copying only when it
/// is not already that), naming `what` in errors.
pub fn floats(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Floats> {
    refuse_masked(obj, what)?;
    if let Some(f) = native_floats(obj) {
        return Ok(f);
    }
    let py = obj.py();
    let np = py.import("numpy")?;
    let arr = np.call_method1("asarray", (obj,)).map_err(|e| {
        PyTypeError::new_err(format!(
            "{what}: cannot be read as an array of numbers ({})",
            e.value(py)
        ))
    })?;
    let kind: String = arr.getattr("dtype")?.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "f" | "i" | "u") {
        let dtype = arr.getattr("dtype")?.str()?.to_string();
        return Err(PyTypeError::new_err(format!(
            "{what}: expected an array of real numbers, found dtype {dtype}"
        )));
    }
    let conv = c_order(&np, &arr, "float64")?;
    let a = conv.cast::<PyArrayDyn<f64>>()?;
    let ro = a.readonly();
    Ok(Floats {
        shape: ro.shape().to_vec(),
        data: ro.as_slice()?.to_vec(),
    })
}

/// The entries of a native-endian `float64` NumPy array in C (index) order, whatever its
/// strides: a C-contiguous array is copied in one piece, any other layout (Fortran order,
/// a transposed, sliced or reversed view) element by element in index order. `None` for
/// anything that is not such an array.
///
/// NumPy calls both C- and Fortran-contiguous arrays "contiguous", and a slice of the
/// buffer of a Fortran array holds the entries in column order: only a C-contiguous array
/// may be copied as a slice.
fn native_floats(obj: &Bound<'_, PyAny>) -> Option<Floats> {
    let a = obj.cast::<PyArrayDyn<f64>>().ok()?;
    let ro = a.readonly();
    let shape = ro.shape().to_vec();
    let data = match ro.as_slice() {
        Ok(s) if ro.is_c_contiguous() => s.to_vec(),
        _ => ro.as_array().iter().copied().collect(),
    };
    Some(Floats { shape, data })
}

/// `numpy.asarray(arr, dtype, order="C")`: a C-contiguous array of `dtype` with the shape
/// of `arr`, 0-D included.
fn c_order<'py>(
    np: &Bound<'py, PyModule>,
    arr: &Bound<'py, PyAny>,
    dtype: &str,
) -> PyResult<Bound<'py, PyAny>> {
    let kwargs = PyDict::new(np.py());
    kwargs.set_item("dtype", dtype)?;
    kwargs.set_item("order", "C")?;
    np.call_method("asarray", (arr,), Some(&kwargs))
}

/// A `uint64` array with an entry above `i64::MAX` refused, naming the entry as the
/// unsigned number it is (the conversion to `int64` would wrap it to a negative one).
fn refuse_beyond_int64(arr: &Bound<'_, PyAny>, what: &str) -> PyResult<()> {
    let dtype = arr.getattr("dtype")?;
    let unsigned_64 = dtype.getattr("kind")?.extract::<String>()? == "u"
        && dtype.getattr("itemsize")?.extract::<usize>()? == 8;
    if !unsigned_64 || arr.getattr("size")?.extract::<usize>()? == 0 {
        return Ok(());
    }
    let largest: u64 = arr.call_method0("max")?.extract()?;
    if largest > i64::MAX as u64 {
        return Err(model_error(
            &format!(
                "{what}: {largest} is larger than any symbol or index (at most {})",
                i64::MAX
            ),
            Place::field(what),
        ));
    }
    Ok(())
}

/// `numpy.ma.MaskedArray`, looked up once.
fn masked_array_type<'py>(py: Python<'py>) -> PyResult<&'py Bound<'py, PyType>> {
    static TYPE: PyOnceLock<Py<PyType>> = PyOnceLock::new();
    TYPE.import(py, "numpy.ma", "MaskedArray")
}

/// Whether `obj` is a masked array (`numpy.ma.MaskedArray` or a subclass).
fn is_masked(obj: &Bound<'_, PyAny>) -> PyResult<bool> {
    obj.is_instance(masked_array_type(obj.py())?)
}

/// A `TypeError` for a masked array where a mask has no meaning: reading its data would
/// drop the mask silently.
fn refuse_masked(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<()> {
    if is_masked(obj)? {
        return Err(PyTypeError::new_err(format!(
            "{what}: a masked array (numpy.ma) is not accepted here; pass an ordinary array \
             (for example a.filled(value)) so that no mask is dropped silently"
        )));
    }
    Ok(())
}

/// Demonstrations with their mask honoured: a masked array becomes an ordinary one whose
/// masked entries are `missing` (NaN for features, -1 for symbols), in `dtype`; anything
/// else is returned as it is.
pub fn unmasked_demonstrations<'py>(
    obj: &Bound<'py, PyAny>,
    dtype: &str,
    missing: impl IntoPyObject<'py>,
) -> PyResult<Bound<'py, PyAny>> {
    if !is_masked(obj)? {
        return Ok(obj.clone());
    }
    let converted = obj.call_method1("astype", (dtype,)).map_err(|e| {
        PyTypeError::new_err(format!(
            "demonstrations: a masked array that cannot be read as {dtype} ({})",
            e.value(obj.py())
        ))
    })?;
    converted.call_method1("filled", (missing,))
}

/// Converts an array-like of integers (a NumPy integer array, or floats that are whole
/// numbers) to `i64` in C order, naming `what` in errors.
pub fn integers(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<(Vec<usize>, Vec<i64>)> {
    refuse_masked(obj, what)?;
    let py = obj.py();
    let np = py.import("numpy")?;
    let arr = np.call_method1("asarray", (obj,)).map_err(|e| {
        PyTypeError::new_err(format!(
            "{what}: cannot be read as an array of integers ({})",
            e.value(py)
        ))
    })?;
    let kind: String = arr.getattr("dtype")?.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "i" | "u") {
        let dtype = arr.getattr("dtype")?.str()?.to_string();
        return Err(PyTypeError::new_err(format!(
            "{what}: expected an integer array (symbols, -1 for missing), found dtype {dtype}"
        )));
    }
    refuse_beyond_int64(&arr, what)?;
    let conv = c_order(&np, &arr, "int64")?;
    let a = conv.cast::<PyArrayDyn<i64>>()?;
    let ro = a.readonly();
    Ok((ro.shape().to_vec(), ro.as_slice()?.to_vec()))
}

/// The bytes of a file without a leading UTF-8 byte-order mark, which the formats' readers
/// skip too (the kind of a file is read from them before its reader is chosen).
pub fn without_bom(bytes: &[u8]) -> &[u8] {
    bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes)
}

/// A shape error naming the field (and step).
pub fn shape_error(what: &str, step: Option<usize>, message: String) -> PyErr {
    let at = step.map(|t| format!(" at step {t}")).unwrap_or_default();
    model_error(
        &format!("{what}{at}: {message}"),
        Place {
            field: Some(what.to_string()),
            step,
            sequence: None,
        },
    )
}

fn describe(shape: &[usize]) -> String {
    format!(
        "({})",
        shape
            .iter()
            .map(|d| d.to_string())
            .collect::<Vec<_>>()
            .join(", ")
    )
}

/// A matrix from a 2-D array.
fn matrix(f: &Floats, what: &str) -> PyResult<DMatrix<f64>> {
    if f.shape.len() != 2 {
        return Err(shape_error(
            what,
            None,
            format!(
                "expected a matrix (2-D array), found shape {}",
                describe(&f.shape)
            ),
        ));
    }
    Ok(DMatrix::from_row_slice(f.shape[0], f.shape[1], &f.data))
}

/// The (optional) `PerStep` wrapper unwrapped: `(array, per_step)`.
fn unwrap_per_step<'py>(obj: &Bound<'py, PyAny>) -> (Bound<'py, PyAny>, bool) {
    match obj.cast::<PerStep>() {
        Ok(p) => (p.get().array.bind(obj.py()).clone(), true),
        Err(_) => (obj.clone(), false),
    }
}

/// A matrix parameter: one 2-D array (constant), or `per_step` of a 3-D array.
pub fn matrix_steps(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Steps<DMatrix<f64>>> {
    let (arr, per) = unwrap_per_step(obj);
    let f = floats(&arr, what)?;
    if !per {
        return Ok(Steps::Constant(matrix(&f, what)?));
    }
    if f.shape.len() != 3 {
        return Err(shape_error(
            what,
            None,
            format!(
                "per_step: expected a 3-D array (step, rows, columns), found shape {}",
                describe(&f.shape)
            ),
        ));
    }
    let (r, c) = (f.shape[1], f.shape[2]);
    let size = r * c;
    Ok(Steps::PerStep(
        (0..f.shape[0])
            .map(|t| DMatrix::from_row_slice(r, c, &f.data[t * size..(t + 1) * size]))
            .collect(),
    ))
}

/// A vector parameter: one 1-D array (constant), or `per_step` of a 2-D array.
pub fn vector_steps(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<Steps<DVector<f64>>> {
    let (arr, per) = unwrap_per_step(obj);
    let f = floats(&arr, what)?;
    if !per {
        if f.shape.len() != 1 {
            return Err(shape_error(
                what,
                None,
                format!(
                    "expected a vector (1-D array), found shape {}",
                    describe(&f.shape)
                ),
            ));
        }
        return Ok(Steps::Constant(DVector::from_vec(f.data)));
    }
    if f.shape.len() != 2 {
        return Err(shape_error(
            what,
            None,
            format!(
                "per_step: expected a 2-D array (step, entries), found shape {}",
                describe(&f.shape)
            ),
        ));
    }
    let k = f.shape[1];
    Ok(Steps::PerStep(
        (0..f.shape[0])
            .map(|t| DVector::from_row_slice(&f.data[t * k..(t + 1) * k]))
            .collect(),
    ))
}

/// A table parameter of a discrete model with the given trailing shape: one array of that
/// shape (constant), or `per_step` of an array with one more leading axis. Returned
/// flattened in C order per step.
pub fn table_steps(
    obj: &Bound<'_, PyAny>,
    what: &str,
    trailing: &[usize],
) -> PyResult<Steps<Vec<f64>>> {
    let (arr, per) = unwrap_per_step(obj);
    let f = floats(&arr, what)?;
    let lead = usize::from(per);
    if f.shape.len() != trailing.len() + lead || f.shape[lead..] != *trailing {
        let want = if per {
            format!("(steps, {})", describe(trailing).trim_matches(['(', ')']))
        } else {
            describe(trailing)
        };
        return Err(shape_error(
            what,
            None,
            format!("expected shape {want}, found {}", describe(&f.shape)),
        ));
    }
    if !per {
        return Ok(Steps::Constant(f.data));
    }
    let size: usize = trailing.iter().product();
    Ok(Steps::PerStep(
        f.data.chunks(size.max(1)).map(<[f64]>::to_vec).collect(),
    ))
}

/// A 2-D matrix from an array-like, for function arguments (not model fields).
pub fn matrix_arg(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<DMatrix<f64>> {
    matrix(&floats(obj, what)?, what)
}

/// A vector from a 1-D array-like, for function arguments and constant vector fields.
pub fn vector_arg(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<DVector<f64>> {
    let f = floats(obj, what)?;
    if f.shape.len() != 1 {
        return Err(shape_error(
            what,
            None,
            format!("expected a vector (1-D array), found {}-D", f.shape.len()),
        ));
    }
    Ok(DVector::from_vec(f.data))
}

/// A NumPy array of the given shape that takes ownership of `data` (C order).
pub fn to_numpy<'py>(py: Python<'py>, shape: &[usize], data: Vec<f64>) -> Bound<'py, PyAny> {
    let a = Array::from_shape_vec(IxDyn(shape), data).expect("shape matches the data");
    a.into_pyarray(py).into_any()
}

/// A NumPy integer array of the given shape (C order).
pub fn to_numpy_i64<'py>(py: Python<'py>, shape: &[usize], data: Vec<i64>) -> Bound<'py, PyAny> {
    let a = Array::from_shape_vec(IxDyn(shape), data).expect("shape matches the data");
    a.into_pyarray(py).into_any()
}

/// Appends the column-major `rows × cols` block `src` in row-major (C) order.
pub fn push_rows(out: &mut Vec<f64>, src: &[f64], rows: usize, cols: usize) {
    for i in 0..rows {
        for j in 0..cols {
            out.push(src[j * rows + i]);
        }
    }
}

/// Appends a matrix view in row-major (C) order.
pub fn push_view(out: &mut Vec<f64>, a: nalgebra::DMatrixView<'_, f64>) {
    for i in 0..a.nrows() {
        for j in 0..a.ncols() {
            out.push(a[(i, j)]);
        }
    }
}
