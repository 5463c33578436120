//! NumPy in and out. Arguments: an array of the exact dtype is borrowed when it is C-contiguous and copied once
//! into C order otherwise; another ndarray dtype is refused (the message names the argument and the dtype to
//! convert to), except where [`cast_f64`] converts small numeric inputs (K, poses, calibration triples); lists
//! and other array-likes go through `numpy.asarray`. Results are new arrays that own their data.

use crate::errors::{bad_arg, IntoPy};
use nalgebra::{Matrix3, Vector3};
use numpy::{Element, PyArray, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray, PyUntypedArrayMethods};
use posemble::{Intrinsics, Pose};
use pyo3::prelude::*;

enum Data<'py, T: Element> {
    View(PyReadonlyArrayDyn<'py, T>),
    Owned(Vec<T>),
}

/// An array argument: its name (for errors), shape and C-order data.
pub struct Arr<'py, T: Element> {
    /// The argument's name, as errors print it.
    pub name: String,
    /// The array's shape.
    pub shape: Vec<usize>,
    data: Data<'py, T>,
}

impl<T: Element + Copy> Arr<'_, T> {
    /// The elements in C order.
    pub fn slice(&self) -> &[T] {
        match &self.data {
            Data::View(v) => v.as_slice().expect("contiguity was checked when the argument was read"),
            Data::Owned(v) => v,
        }
    }

    /// Checks the shape against `dims` (None: any length), `pattern` spelling it for the message, e.g. "(H, W, 3)".
    pub fn expect_shape(&self, dims: &[Option<usize>], pattern: &str) -> PyResult<()> {
        let ok = self.shape.len() == dims.len() && self.shape.iter().zip(dims).all(|(&s, d)| d.is_none_or(|d| d == s));
        if ok {
            Ok(())
        } else {
            Err(bad_arg(&self.name, format!("expected shape {pattern}, got {}", shape_str(&self.shape))))
        }
    }

    /// The C-order elements as rows of three (for an (n, 3) array whose shape was checked).
    pub fn rows3(&self) -> Vec<[T; 3]> {
        self.slice().chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
    }
}

/// A shape as Python prints it: (2, 3) or (4,).
pub fn shape_str(shape: &[usize]) -> String {
    match shape {
        [one] => format!("({one},)"),
        _ => format!("({})", shape.iter().map(|s| s.to_string()).collect::<Vec<_>>().join(", ")),
    }
}

fn read<'py, T: Element + Copy>(arr: Bound<'py, PyArrayDyn<T>>, name: &str) -> PyResult<Arr<'py, T>> {
    let shape = arr.shape().to_vec();
    let ro = arr.try_readonly().map_err(|e| bad_arg(name, e))?;
    // `as_slice` also takes Fortran-ordered memory (in memory order): only C order is borrowed.
    let data = if arr.is_c_contiguous() && ro.as_slice().is_ok() {
        Data::View(ro)
    } else {
        Data::Owned(ro.as_array().iter().copied().collect())
    };
    Ok(Arr { name: name.to_string(), shape, data })
}

/// Argument `name` as an array of exactly dtype `T` (see the module docs).
pub fn array<'py, T: Element + Copy>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Arr<'py, T>> {
    let py = obj.py();
    let dtype = numpy::dtype::<T>(py);
    if let Ok(a) = obj.cast::<PyArrayDyn<T>>() {
        return read(a.clone(), name);
    }
    if let Ok(u) = obj.cast::<PyUntypedArray>() {
        return Err(bad_arg(
            name,
            format!("expected dtype {dtype}, got {} (convert with .astype(numpy.{dtype}))", u.dtype()),
        ));
    }
    let converted = py
        .import("numpy")?
        .call_method1("asarray", (obj, &dtype))
        .map_err(|e| bad_arg(name, format!("not convertible to a {dtype} array: {e}")))?;
    read(converted.cast_into::<PyArrayDyn<T>>()?, name)
}

/// Argument `name` converted to float64 by `numpy.asarray` (any real dtype, lists included).
pub fn cast_f64<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Arr<'py, f64>> {
    let py = obj.py();
    let converted = py
        .import("numpy")?
        .call_method1("asarray", (obj, numpy::dtype::<f64>(py)))
        .map_err(|e| bad_arg(name, format!("not convertible to a float64 array: {e}")))?;
    read(converted.cast_into::<PyArrayDyn<f64>>()?, name)
}

/// A 3×3 camera matrix argument, checked by the library (finite, fx, fy > 0, last row 0 0 1).
pub fn intrinsics(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Intrinsics> {
    let k = cast_f64(obj, name)?;
    k.expect_shape(&[Some(3), Some(3)], "(3, 3)")?;
    Intrinsics::from_row_major(k.slice()).map_err(|e| e.context(name)).py_err()
}

/// Poses from R (3, 3) or (n, 3, 3) and t (3,) or (n, 3), mm; true when the input was a single pose.
pub fn poses(r: &Bound<'_, PyAny>, t: &Bound<'_, PyAny>, r_name: &str, t_name: &str) -> PyResult<(Vec<Pose>, bool)> {
    let ra = cast_f64(r, r_name)?;
    let ta = cast_f64(t, t_name)?;
    let single = ra.shape.len() == 2;
    if single {
        ra.expect_shape(&[Some(3), Some(3)], "(3, 3) or (n, 3, 3)")?;
        ta.expect_shape(&[Some(3)], "(3,) with R of shape (3, 3)")?;
    } else {
        ra.expect_shape(&[None, Some(3), Some(3)], "(3, 3) or (n, 3, 3)")?;
        ta.expect_shape(&[Some(ra.shape[0]), Some(3)], &format!("({}, 3), one row per rotation", ra.shape[0]))?;
    }
    let poses = ra
        .slice()
        .chunks_exact(9)
        .zip(ta.slice().chunks_exact(3))
        .enumerate()
        .map(|(i, (r9, t3))| {
            let what = if single { r_name.to_string() } else { format!("{r_name}[{i}]") };
            Pose::from_bop(r9, t3).map_err(|e| e.context(what)).py_err()
        })
        .collect::<PyResult<Vec<_>>>()?;
    Ok((poses, single))
}

/// A new array of `shape` owning `v` (whose length is the product of `shape`).
pub fn new_array<'py, T: Element>(py: Python<'py>, v: Vec<T>, shape: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    Ok(PyArray::from_vec(py, v).reshape(shape)?.into_any())
}

/// A rotation as a (3, 3) float64 array.
pub fn mat3<'py>(py: Python<'py>, m: &Matrix3<f64>) -> PyResult<Bound<'py, PyAny>> {
    let rows: Vec<f64> = (0..3).flat_map(|i| (0..3).map(move |j| m[(i, j)])).collect();
    new_array(py, rows, &[3, 3])
}

/// A vector as a (3,) float64 array.
pub fn vec3<'py>(py: Python<'py>, v: &Vector3<f64>) -> PyResult<Bound<'py, PyAny>> {
    new_array(py, vec![v.x, v.y, v.z], &[3])
}

/// Poses as (n, 3, 3) rotations and (n, 3) translations, mm.
pub fn stacked<'py>(py: Python<'py>, poses: &[Pose]) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let r: Vec<f64> = poses.iter().flat_map(|p| p.r_row_major()).collect();
    let t: Vec<f64> = poses.iter().flat_map(|p| [p.t_mm.x, p.t_mm.y, p.t_mm.z]).collect();
    Ok((new_array(py, r, &[poses.len(), 3, 3])?, new_array(py, t, &[poses.len(), 3])?))
}
