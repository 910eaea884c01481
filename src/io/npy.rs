//! NPY and NPZ arrays through ndarray-npy, with dtype and shape checks that name the file.
//!
//! Reading accepts float32, float64, int16, int32 and int64 in either byte order and in C or Fortran
//! order (Fortran input is converted to C order). Conversions between dtypes are explicit:
//! [`AnyArray::into_f32`] accepts any float or integer array, [`AnyArray::into_i64`] only
//! integer arrays. Writing produces little-endian C-order arrays that `numpy.load` opens as is;
//! NPZ archives are stored uncompressed like `np.savez` unless compression is asked for.

use super::{AtomicFile, IoError, Result};
use ndarray::{ArrayD, IxDyn};
use ndarray_npy::{NpzReader, NpzWriter, ReadNpyError, ReadNpyExt, ReadNpzError, WriteNpyExt};
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// An array of one of the dtypes the file contracts use.
#[derive(Debug, Clone, PartialEq)]
pub enum AnyArray {
    F32(ArrayD<f32>),
    F64(ArrayD<f64>),
    I16(ArrayD<i16>),
    I32(ArrayD<i32>),
    I64(ArrayD<i64>),
}

impl AnyArray {
    pub fn dtype(&self) -> &'static str {
        match self {
            AnyArray::F32(_) => "float32",
            AnyArray::F64(_) => "float64",
            AnyArray::I16(_) => "int16",
            AnyArray::I32(_) => "int32",
            AnyArray::I64(_) => "int64",
        }
    }

    pub fn shape(&self) -> &[usize] {
        match self {
            AnyArray::F32(a) => a.shape(),
            AnyArray::F64(a) => a.shape(),
            AnyArray::I16(a) => a.shape(),
            AnyArray::I32(a) => a.shape(),
            AnyArray::I64(a) => a.shape(),
        }
    }

    /// As float32; float64 and integer arrays are converted.
    pub fn into_f32(self) -> ArrayD<f32> {
        match self {
            AnyArray::F32(a) => a,
            AnyArray::F64(a) => a.mapv(|v| v as f32),
            AnyArray::I16(a) => a.mapv(f32::from),
            AnyArray::I32(a) => a.mapv(|v| v as f32),
            AnyArray::I64(a) => a.mapv(|v| v as f32),
        }
    }

    /// As float64; any numeric array is converted.
    pub fn into_f64(self) -> ArrayD<f64> {
        match self {
            AnyArray::F32(a) => a.mapv(f64::from),
            AnyArray::F64(a) => a,
            AnyArray::I16(a) => a.mapv(f64::from),
            AnyArray::I32(a) => a.mapv(f64::from),
            AnyArray::I64(a) => a.mapv(|v| v as f64),
        }
    }

    /// As int64; `None` for float arrays (a float is never silently truncated to an index).
    pub fn into_i64(self) -> Option<ArrayD<i64>> {
        match self {
            AnyArray::I16(a) => Some(a.mapv(i64::from)),
            AnyArray::I32(a) => Some(a.mapv(i64::from)),
            AnyArray::I64(a) => Some(a),
            _ => None,
        }
    }

    /// As int32; `None` for float arrays and for int64 values out of range.
    pub fn into_i32(self) -> Option<ArrayD<i32>> {
        match self {
            AnyArray::I16(a) => Some(a.mapv(i32::from)),
            AnyArray::I32(a) => Some(a),
            AnyArray::I64(a) => {
                if a.iter().all(|&v| i32::try_from(v).is_ok()) {
                    Some(a.mapv(|v| v as i32))
                } else {
                    None
                }
            }
            _ => None,
        }
    }

    /// The first NaN or infinity (flat index and value), for float arrays.
    pub fn first_non_finite(&self) -> Option<(usize, f64)> {
        fn find<T: Copy + Into<f64>>(a: &ArrayD<T>) -> Option<(usize, f64)> {
            // contiguous arrays (all arrays read here) scan as a slice; IxDyn iteration is slow
            let bad = |(i, v): (usize, &T)| {
                let v: f64 = (*v).into();
                (!v.is_finite()).then_some((i, v))
            };
            match a.as_slice() {
                Some(s) => s.iter().enumerate().find_map(bad),
                None => a.iter().enumerate().find_map(bad),
            }
        }
        match self {
            AnyArray::F32(a) => find(a),
            AnyArray::F64(a) => find(a),
            _ => None,
        }
    }
}

/// The values of an array in C order, without copying when it is already contiguous.
pub fn into_flat<T: Clone>(a: ArrayD<T>) -> Vec<T> {
    if a.is_standard_layout() {
        let (v, off) = a.into_raw_vec_and_offset();
        debug_assert!(off.unwrap_or(0) == 0);
        v
    } else {
        a.iter().cloned().collect()
    }
}

/// numpy's name for a descriptor string such as `<f4`.
fn dtype_name(descr: &str) -> String {
    let code = descr.trim_start_matches(['<', '>', '|', '=']);
    let name = match code {
        "f2" => "float16",
        "f4" => "float32",
        "f8" => "float64",
        "i1" => "int8",
        "i2" => "int16",
        "i4" => "int32",
        "i8" => "int64",
        "u1" => "uint8",
        "u2" => "uint16",
        "u4" => "uint32",
        "u8" => "uint64",
        "b1" => "bool",
        "c8" => "complex64",
        "c16" => "complex128",
        _ => return format!("'{descr}'"),
    };
    name.to_string()
}

/// Reads one array of any supported dtype with `read(dtype attempt)`; a wrong-descriptor error
/// moves on to the next dtype, anything else is final.
fn read_any<F>(path: &Path, name: &str, mut read: F) -> Result<AnyArray>
where
    F: FnMut(Attempt) -> std::result::Result<AnyArray, ReadNpyError>,
{
    let mut descr = String::new();
    for attempt in [
        Attempt::F32,
        Attempt::F64,
        Attempt::I16,
        Attempt::I32,
        Attempt::I64,
    ] {
        match read(attempt) {
            Ok(a) => return Ok(a),
            Err(ReadNpyError::WrongDescriptor(d)) => descr = d.to_string(),
            Err(e) => return Err(npy_error(path, name, e)),
        }
    }
    let descr = descr.trim_matches(['\'', '"']).to_string();
    Err(IoError::Dtype {
        path: path.to_path_buf(),
        name: name.to_string(),
        found: dtype_name(&descr),
        expected: "float32, float64, int16, int32 or int64".into(),
    })
}

/// Reads until `buf` is full or the stream ends; the bytes read.
fn read_up_to(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(n)
}

#[derive(Clone, Copy)]
enum Attempt {
    F32,
    F64,
    I16,
    I32,
    I64,
}

fn read_attempt<R: Read>(r: R, attempt: Attempt) -> std::result::Result<AnyArray, ReadNpyError> {
    // Fortran-order files arrive in F layout; every reader downstream wants C order.
    fn std<T: Clone>(a: ArrayD<T>) -> ArrayD<T> {
        if a.is_standard_layout() {
            a
        } else {
            a.as_standard_layout().into_owned()
        }
    }
    Ok(match attempt {
        Attempt::F32 => AnyArray::F32(std(ArrayD::<f32>::read_npy(r)?)),
        Attempt::F64 => AnyArray::F64(std(ArrayD::<f64>::read_npy(r)?)),
        Attempt::I16 => AnyArray::I16(std(ArrayD::<i16>::read_npy(r)?)),
        Attempt::I32 => AnyArray::I32(std(ArrayD::<i32>::read_npy(r)?)),
        Attempt::I64 => AnyArray::I64(std(ArrayD::<i64>::read_npy(r)?)),
    })
}

fn npy_error(path: &Path, name: &str, e: ReadNpyError) -> IoError {
    let what = if name.is_empty() {
        String::new()
    } else {
        format!("array '{name}': ")
    };
    let msg = match e {
        ReadNpyError::Io(ref io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            format!("{what}file is truncated (the NPY header or data ends early)")
        }
        ReadNpyError::MissingData => {
            format!("{what}file is truncated (fewer values than the header's shape)")
        }
        ReadNpyError::ExtraBytes(n) => format!("{what}{n} unexpected bytes after the array data"),
        ReadNpyError::ParseHeader(h) => format!("{what}not a valid NPY file ({h})"),
        other => format!("{what}{other}"),
    };
    IoError::format(path, msg)
}

/// The data bytes an NPY header announces and the header's length, from the first bytes of
/// the array (None when this simple reading fails: the full reader then reports the problem).
fn declared_bytes(prefix: &[u8]) -> Option<(u128, usize)> {
    if prefix.len() < 10 || &prefix[..6] != b"\x93NUMPY" {
        return None;
    }
    let (hlen, start) = match prefix[6] {
        1 => (u16::from_le_bytes([prefix[8], prefix[9]]) as usize, 10),
        _ => (
            u32::from_le_bytes(prefix.get(8..12)?.try_into().ok()?) as usize,
            12,
        ),
    };
    let header = std::str::from_utf8(prefix.get(start..start + hlen)?).ok()?;
    let descr = header.split("'descr':").nth(1)?.split('\'').nth(1)?;
    let item: u128 = descr
        .trim_start_matches(['<', '>', '|', '='])
        .get(1..)?
        .parse()
        .ok()?;
    let shape = header.split("'shape':").nth(1)?;
    let shape = &shape[shape.find('(')? + 1..];
    let shape = &shape[..shape.find(')')?];
    let mut n: u128 = 1;
    for d in shape.split(',').map(str::trim).filter(|d| !d.is_empty()) {
        n = n.checked_mul(d.parse::<u128>().ok()?)?;
    }
    Some((n.checked_mul(item)?, start + hlen))
}

/// An array whose header announces more data than `available` bytes can hold is an error
/// before any of it is allocated (a 192-byte file claiming 10^12 rows).
fn check_declared(path: &Path, name: &str, prefix: &[u8], available: u128) -> Result<()> {
    if let Some((bytes, _)) = declared_bytes(prefix) {
        if bytes > available {
            let what = if name.is_empty() {
                String::new()
            } else {
                format!("array '{name}': ")
            };
            return Err(IoError::format(
                path,
                format!(
                    "{what}the header's shape needs {bytes} bytes of data, the file holds at most {available}"
                ),
            ));
        }
    }
    Ok(())
}

/// Reads a single-array `.npy` file.
pub fn read_npy(path: &Path) -> Result<AnyArray> {
    if super::is_stdio(path) {
        let bytes = super::stdin_bytes()?;
        check_declared(path, "", bytes, bytes.len() as u128)?;
        let mut r = std::io::Cursor::new(bytes);
        return read_any(path, "", |attempt| {
            r.seek(SeekFrom::Start(0)).map_err(ReadNpyError::Io)?;
            read_attempt(&mut r, attempt)
        });
    }
    let file = super::open_file(path)?;
    if file.metadata().map(|m| m.len()).unwrap_or(0) == 0 {
        return Err(IoError::format(path, "file is empty"));
    }
    let len = file.metadata().map(|m| m.len()).unwrap_or(0) as u128;
    let mut r = BufReader::new(file);
    let mut prefix = vec![0u8; 4096];
    let got = read_up_to(&mut r, &mut prefix).map_err(|e| IoError::os(path, e))?;
    check_declared(path, "", &prefix[..got], len)?;
    read_any(path, "", |attempt| {
        r.seek(SeekFrom::Start(0)).map_err(ReadNpyError::Io)?;
        read_attempt(&mut r, attempt)
    })
}

/// Writes a single-array `.npy` file atomically.
pub fn write_npy(path: &Path, array: &AnyArray) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    let r = match array {
        AnyArray::F32(a) => a.write_npy(&mut f),
        AnyArray::F64(a) => a.write_npy(&mut f),
        AnyArray::I16(a) => a.write_npy(&mut f),
        AnyArray::I32(a) => a.write_npy(&mut f),
        AnyArray::I64(a) => a.write_npy(&mut f),
    };
    r.map_err(|e| IoError::format(path, format!("cannot write NPY: {e}")))?;
    f.commit()
}

/// An open NPZ archive. The file is memory-mapped and each array is decoded straight from the
/// mapping; [`NpzIn::read_many`] decodes several arrays in parallel.
pub struct NpzIn {
    path: PathBuf,
    map: Bytes,
    names: Vec<String>,
}

/// An NPZ archive's bytes: a file's mapping or standard input.
enum Bytes {
    Map(memmap2::Mmap),
    Stdin(&'static [u8]),
}

impl std::ops::Deref for Bytes {
    type Target = [u8];
    fn deref(&self) -> &[u8] {
        match self {
            Bytes::Map(m) => m,
            Bytes::Stdin(s) => s,
        }
    }
}

impl NpzIn {
    pub fn open(path: &Path) -> Result<Self> {
        let map = if super::is_stdio(path) {
            Bytes::Stdin(super::stdin_bytes()?)
        } else {
            let file = super::open_file(path)?;
            if file.metadata().map(|m| m.len()).unwrap_or(0) == 0 {
                return Err(IoError::format(path, "file is empty"));
            }
            // SAFETY: the mapping is read-only; a file truncated by another process while we
            // read it is outside what this tool supports (as for every mmap-based reader).
            Bytes::Map(unsafe { memmap2::Mmap::map(&file) }.map_err(|e| IoError::os(path, e))?)
        };
        let mut zip = NpzReader::new(std::io::Cursor::new(&map[..])).map_err(|e| {
            IoError::format(
                path,
                format!("not a valid NPZ archive ({})", zip_message(&e)),
            )
        })?;
        let names = zip
            .names()
            .map_err(|e| IoError::format(path, format!("cannot list NPZ archive ({e})")))?;
        Ok(NpzIn {
            path: path.to_path_buf(),
            map,
            names,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Array names, without the `.npy` suffix.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    pub fn has(&self, name: &str) -> bool {
        self.names.iter().any(|n| n == name)
    }

    /// Reads array `name` of any supported dtype.
    pub fn read(&self, name: &str) -> Result<AnyArray> {
        if !self.has(name) {
            return Err(IoError::MissingArray {
                path: self.path.clone(),
                name: name.to_string(),
                found: self.names.clone(),
            });
        }
        // the header's shape against what the entry can hold: its stated size, and at most
        // deflate's largest ratio (1032:1) times its compressed bytes
        if let Ok(mut zip) = zip::ZipArchive::new(std::io::Cursor::new(&self.map[..])) {
            if let Ok(mut entry) = zip.by_name(&format!("{name}.npy")) {
                let stated = entry.size() as u128;
                let bound = stated.min(1032 * entry.compressed_size() as u128 + 1024);
                let mut prefix = vec![0u8; 4096];
                if let Ok(got) = read_up_to(&mut entry, &mut prefix) {
                    check_declared(&self.path, name, &prefix[..got], bound)?;
                }
            }
        }
        let mut zip = NpzReader::new(std::io::Cursor::new(&self.map[..])).map_err(|e| {
            IoError::format(
                &self.path,
                format!("not a valid NPZ archive ({})", zip_message(&e)),
            )
        })?;
        read_any(&self.path, name, |attempt| {
            let r = match attempt {
                Attempt::F32 => zip
                    .by_name::<ndarray::OwnedRepr<f32>, IxDyn>(name)
                    .map(AnyArray::F32),
                Attempt::F64 => zip
                    .by_name::<ndarray::OwnedRepr<f64>, IxDyn>(name)
                    .map(AnyArray::F64),
                Attempt::I16 => zip
                    .by_name::<ndarray::OwnedRepr<i16>, IxDyn>(name)
                    .map(AnyArray::I16),
                Attempt::I32 => zip
                    .by_name::<ndarray::OwnedRepr<i32>, IxDyn>(name)
                    .map(AnyArray::I32),
                Attempt::I64 => zip
                    .by_name::<ndarray::OwnedRepr<i64>, IxDyn>(name)
                    .map(AnyArray::I64),
            };
            match r {
                Ok(a) => Ok(standard(a)),
                Err(ReadNpzError::Npy(e)) => Err(e),
                Err(e) => Err(ReadNpyError::Io(std::io::Error::other(zip_message(&e)))),
            }
        })
    }

    /// Reads the named arrays that are present, in parallel; absent ones are `None`.
    pub fn read_many(&self, names: &[&str]) -> Result<Vec<Option<AnyArray>>> {
        use rayon::prelude::*;
        names
            .par_iter()
            .map(|n| {
                if self.has(n) {
                    self.read(n).map(Some)
                } else {
                    Ok(None)
                }
            })
            .collect()
    }

    /// Reads array `name` if present.
    pub fn read_opt(&self, name: &str) -> Result<Option<AnyArray>> {
        if self.has(name) {
            self.read(name).map(Some)
        } else {
            Ok(None)
        }
    }

    /// Reads a float array as float32 and rejects NaN/infinity.
    pub fn read_f32_finite(&self, name: &str) -> Result<ArrayD<f32>> {
        let a = self.read(name)?;
        check_finite(&self.path, name, &a)?;
        Ok(a.into_f32())
    }

    /// Reads a float array as float64 and rejects NaN/infinity.
    pub fn read_f64_finite(&self, name: &str) -> Result<ArrayD<f64>> {
        let a = self.read(name)?;
        check_finite(&self.path, name, &a)?;
        Ok(a.into_f64())
    }

    /// Reads an integer array as int64; float arrays are rejected.
    pub fn read_i64(&self, name: &str) -> Result<ArrayD<i64>> {
        integer_i64(&self.path, name, self.read(name)?)
    }

    /// Reads an integer array as int32; float arrays and out-of-range int64 are rejected.
    pub fn read_i32(&self, name: &str) -> Result<ArrayD<i32>> {
        let a = self.read(name)?;
        let found = a.dtype();
        a.into_i32().ok_or_else(|| IoError::Dtype {
            path: self.path.clone(),
            name: name.to_string(),
            found: found.to_string(),
            expected: "int32 (or int64 within int32 range)".into(),
        })
    }
}

/// An integer array as int64; float arrays are rejected with a dtype error.
pub fn integer_i64(path: &Path, name: &str, a: AnyArray) -> Result<ArrayD<i64>> {
    let found = a.dtype();
    a.into_i64().ok_or_else(|| IoError::Dtype {
        path: path.to_path_buf(),
        name: name.to_string(),
        found: found.to_string(),
        expected: "int32 or int64".into(),
    })
}

fn standard(a: AnyArray) -> AnyArray {
    fn s<T: Clone>(a: ArrayD<T>) -> ArrayD<T> {
        if a.is_standard_layout() {
            a
        } else {
            a.as_standard_layout().into_owned()
        }
    }
    match a {
        AnyArray::F32(a) => AnyArray::F32(s(a)),
        AnyArray::F64(a) => AnyArray::F64(s(a)),
        AnyArray::I16(a) => AnyArray::I16(s(a)),
        AnyArray::I32(a) => AnyArray::I32(s(a)),
        AnyArray::I64(a) => AnyArray::I64(s(a)),
    }
}

fn zip_message(e: &ReadNpzError) -> String {
    match e {
        ReadNpzError::Zip(z) => z.to_string(),
        other => other.to_string(),
    }
}

/// Rejects NaN and infinity in a float array.
pub fn check_finite(path: &Path, name: &str, a: &AnyArray) -> Result<()> {
    match a.first_non_finite() {
        Some((index, value)) => Err(IoError::NonFinite {
            path: path.to_path_buf(),
            name: name.to_string(),
            index,
            value,
        }),
        None => Ok(()),
    }
}

/// Why array `name` could not be written into `path`: the operating system's words when an I/O
/// error is at the bottom of the library's error (a full disk: "no space left on device"), else
/// the library's message.
fn write_error(path: &Path, name: &str, e: &(dyn std::error::Error + 'static)) -> IoError {
    let mut cause: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(c) = cause {
        if let Some(io) = c.downcast_ref::<std::io::Error>() {
            return IoError::format(
                path,
                format!(
                    "cannot write array '{name}': {}",
                    super::describe_os_error(io)
                ),
            );
        }
        cause = c.source();
    }
    IoError::format(path, format!("cannot write array '{name}': {e}"))
}

/// An NPZ archive being written; [`NpzOut::finish`] makes it appear under its final name.
pub struct NpzOut {
    path: PathBuf,
    zip: NpzWriter<AtomicFile>,
}

impl NpzOut {
    /// Uncompressed (like `np.savez`); `compress` gives deflate (like `np.savez_compressed`).
    pub fn create(path: &Path, compress: bool) -> Result<Self> {
        let f = AtomicFile::create(path)?;
        let zip = if compress {
            NpzWriter::new_compressed(f)
        } else {
            NpzWriter::new(f)
        };
        Ok(NpzOut {
            path: path.to_path_buf(),
            zip,
        })
    }

    pub fn add(&mut self, name: &str, array: &AnyArray) -> Result<()> {
        let r = match array {
            AnyArray::F32(a) => self.zip.add_array(name, a),
            AnyArray::F64(a) => self.zip.add_array(name, a),
            AnyArray::I16(a) => self.zip.add_array(name, a),
            AnyArray::I32(a) => self.zip.add_array(name, a),
            AnyArray::I64(a) => self.zip.add_array(name, a),
        };
        r.map_err(|e| write_error(&self.path, name, &e))
    }

    pub fn add_f32<D: ndarray::Dimension>(
        &mut self,
        name: &str,
        a: &ndarray::Array<f32, D>,
    ) -> Result<()> {
        self.zip
            .add_array(name, a)
            .map_err(|e| write_error(&self.path, name, &e))
    }

    pub fn add_f64<D: ndarray::Dimension>(
        &mut self,
        name: &str,
        a: &ndarray::Array<f64, D>,
    ) -> Result<()> {
        self.zip
            .add_array(name, a)
            .map_err(|e| write_error(&self.path, name, &e))
    }

    pub fn add_i32<D: ndarray::Dimension>(
        &mut self,
        name: &str,
        a: &ndarray::Array<i32, D>,
    ) -> Result<()> {
        self.zip
            .add_array(name, a)
            .map_err(|e| write_error(&self.path, name, &e))
    }

    pub fn add_i64<D: ndarray::Dimension>(
        &mut self,
        name: &str,
        a: &ndarray::Array<i64, D>,
    ) -> Result<()> {
        self.zip
            .add_array(name, a)
            .map_err(|e| write_error(&self.path, name, &e))
    }

    pub fn finish(self) -> Result<()> {
        let f = self
            .zip
            .finish()
            .map_err(|e| write_error(&self.path, "(the archive's index)", &e))?;
        f.commit()
    }
}

/// Checks that an array has `ndim` axes and, where `expected[i]` is `Some(n)`, that axis `i`
/// has length `n`; `describe` is how the expectation reads in the error ("[N, 2] or [N, 3]").
pub fn check_shape(
    path: &Path,
    name: &str,
    shape: &[usize],
    expected: &[Option<usize>],
    describe: &str,
) -> Result<()> {
    let ok = shape.len() == expected.len()
        && shape
            .iter()
            .zip(expected)
            .all(|(s, e)| e.is_none_or(|e| e == *s));
    if ok {
        Ok(())
    } else {
        Err(IoError::Shape {
            path: path.to_path_buf(),
            name: name.to_string(),
            found: shape.to_vec(),
            expected: describe.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array2, Array3};

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("liquid-npy-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d.join(name)
    }

    #[test]
    fn npz_round_trip_every_dtype() {
        let p = tmp("all.npz");
        let f32a =
            Array3::from_shape_fn((2, 3, 4), |(i, j, k)| (i * 100 + j * 10 + k) as f32 * 0.5)
                .into_dyn();
        let f64a = Array2::from_shape_fn((3, 2), |(i, j)| (i as f64 - j as f64) * 1e-9).into_dyn();
        let i32a = ndarray::arr1(&[-7i32, 0, 2147483647]).into_dyn();
        let i64a = ndarray::arr1(&[i64::MIN, 5, i64::MAX]).into_dyn();
        let i16a = ndarray::arr1(&[i16::MIN, -1, i16::MAX]).into_dyn();
        let mut w = NpzOut::create(&p, false).unwrap();
        w.add("e", &AnyArray::I16(i16a.clone())).unwrap();
        w.add("a", &AnyArray::F32(f32a.clone())).unwrap();
        w.add("b", &AnyArray::F64(f64a.clone())).unwrap();
        w.add("c", &AnyArray::I32(i32a.clone())).unwrap();
        w.add("d", &AnyArray::I64(i64a.clone())).unwrap();
        w.finish().unwrap();
        let r = NpzIn::open(&p).unwrap();
        assert_eq!(r.names(), &["e", "a", "b", "c", "d"]);
        assert_eq!(r.read("e").unwrap(), AnyArray::I16(i16a));
        assert_eq!(r.read("a").unwrap(), AnyArray::F32(f32a));
        assert_eq!(r.read("b").unwrap(), AnyArray::F64(f64a));
        assert_eq!(r.read("c").unwrap(), AnyArray::I32(i32a));
        assert_eq!(r.read("d").unwrap(), AnyArray::I64(i64a));
    }

    #[test]
    fn compressed_npz_round_trip() {
        let p = tmp("c.npz");
        let a = Array2::from_shape_fn((100, 3), |(i, j)| (i * 3 + j) as f32).into_dyn();
        let mut w = NpzOut::create(&p, true).unwrap();
        w.add("pos", &AnyArray::F32(a.clone())).unwrap();
        w.finish().unwrap();
        assert_eq!(
            NpzIn::open(&p).unwrap().read("pos").unwrap(),
            AnyArray::F32(a)
        );
    }

    #[test]
    fn npy_round_trip_and_truncation() {
        let p = tmp("x.npy");
        let a = Array2::from_shape_fn((50, 2), |(i, j)| i as f64 + 0.25 * j as f64).into_dyn();
        write_npy(&p, &AnyArray::F64(a.clone())).unwrap();
        assert_eq!(read_npy(&p).unwrap(), AnyArray::F64(a));
        let bytes = std::fs::read(&p).unwrap();
        let t = tmp("trunc.npy");
        std::fs::write(&t, &bytes[..bytes.len() - 10]).unwrap();
        let msg = read_npy(&t).unwrap_err().to_string();
        assert!(
            msg.contains("trunc.npy: ") && msg.contains("truncated"),
            "{msg}"
        );
        std::fs::write(&t, &bytes[..30]).unwrap();
        let msg = read_npy(&t).unwrap_err().to_string();
        assert!(
            msg.contains("truncated") || msg.contains("not a valid NPY"),
            "{msg}"
        );
        std::fs::write(&t, b"").unwrap();
        assert!(read_npy(&t)
            .unwrap_err()
            .to_string()
            .ends_with("file is empty"));
    }

    #[test]
    fn unsupported_dtype_is_named() {
        // A hand-made uint8 NPY: magic, version 1.0, header length, header, data.
        let header = "{'descr': '|u1', 'fortran_order': False, 'shape': (3,), }";
        let mut h = header.to_string();
        while !(10 + h.len() + 1).is_multiple_of(64) {
            h.push(' ');
        }
        h.push('\n');
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend_from_slice(&(h.len() as u16).to_le_bytes());
        bytes.extend_from_slice(h.as_bytes());
        bytes.extend_from_slice(&[1, 2, 3]);
        let p = tmp("u8.npy");
        std::fs::write(&p, bytes).unwrap();
        let msg = read_npy(&p).unwrap_err().to_string();
        assert!(
            msg.ends_with("has dtype uint8, expected float32, float64, int16, int32 or int64"),
            "{msg}"
        );
    }

    #[test]
    fn missing_array_and_nan_are_reported() {
        let p = tmp("nan.npz");
        let mut a = Array2::<f32>::zeros((4, 3));
        a[[2, 1]] = f32::NAN;
        let mut w = NpzOut::create(&p, false).unwrap();
        w.add_f32("pos", &a).unwrap();
        w.finish().unwrap();
        let r = NpzIn::open(&p).unwrap();
        let msg = r.read("vel").unwrap_err().to_string();
        assert!(msg.ends_with("no array 'vel' (the file has: pos)"), "{msg}");
        let msg = r.read_f32_finite("pos").unwrap_err().to_string();
        assert!(
            msg.contains("array 'pos' has a non-finite value (NaN) at flat index 7"),
            "{msg}"
        );
        let msg = r.read_i64("pos").unwrap_err().to_string();
        assert!(
            msg.ends_with("has dtype float32, expected int32 or int64"),
            "{msg}"
        );
    }

    #[test]
    fn not_a_zip_is_reported() {
        let p = tmp("bad.npz");
        std::fs::write(&p, b"this is not a zip archive at all").unwrap();
        let msg = NpzIn::open(&p).err().unwrap().to_string();
        assert!(msg.contains("bad.npz: not a valid NPZ archive"), "{msg}");
    }
}
