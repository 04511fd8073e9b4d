//! numpy `.npy` arrays of f64 (format version 1.0; see numpy's `numpy.lib.format`): the magic
//! string `\x93NUMPY`, the version bytes 1 0, a little-endian u16 header length, then an ASCII
//! Python dict `{'descr': '<f8', 'fortran_order': False, 'shape': (…), }` padded with spaces
//! and ended by '\n' so that magic + version + length + header is a multiple of 64 bytes, then
//! the data in C order, little-endian. `numpy.load` reads these files as they are.

use std::path::Path;

use crate::{Error, Result};

/// The magic string that starts every `.npy` file.
const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// Alignment of the data block, as numpy writes it.
const ALIGN: usize = 64;

/// The number of elements of an array of this shape, `None` on overflow (a 0-d array has 1).
fn element_count(shape: &[usize]) -> Option<usize> {
    shape.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d))
}

/// The Python tuple literal of a shape: `()`, `(5,)`, `(2, 3)`.
fn shape_literal(shape: &[usize]) -> String {
    match shape {
        [] => "()".to_string(),
        [d] => format!("({d},)"),
        _ => format!("({})", shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    }
}

/// The complete bytes of a version 1.0 `.npy` file holding `data` (C order) with `shape`.
fn npy_bytes(shape: &[usize], data: &[f64]) -> Result<Vec<u8>> {
    let payload: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    typed_npy_bytes("<f8", 8, shape, &payload)
}

/// The bytes of a version 1.0 `.npy` file of dtype `descr` (items of `item_size` bytes) holding
/// `payload`, the little-endian items in C order.
fn typed_npy_bytes(descr: &str, item_size: usize, shape: &[usize], payload: &[u8]) -> Result<Vec<u8>> {
    match element_count(shape) {
        Some(count) if count.checked_mul(item_size) == Some(payload.len()) => {}
        _ => {
            return Err(Error::InvalidArgument(format!(
                "npy: shape {shape:?} does not hold the {} values given",
                payload.len() / item_size.max(1)
            )))
        }
    }
    let dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {}, }}", shape_literal(shape));
    // magic (6) + version (2) + header length (2) + dict + padding + '\n' ≡ 0 (mod 64).
    let unpadded = MAGIC.len() + 2 + 2 + dict.len() + 1;
    let padding = (ALIGN - unpadded % ALIGN) % ALIGN;
    let header_len = dict.len() + padding + 1;
    let Ok(header_len_u16) = u16::try_from(header_len) else {
        return Err(Error::InvalidArgument(format!("npy: shape {shape:?} makes a header too long for format 1.0")));
    };
    let mut out = Vec::with_capacity(unpadded + padding + payload.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&header_len_u16.to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out.extend(std::iter::repeat_n(b' ', padding));
    out.push(b'\n');
    out.extend_from_slice(payload);
    Ok(out)
}

/// Integer indices as the `.npy` payload scipy would write: int32 where every value fits
/// (scipy's own choice for matrices below 2³¹ entries), int64 otherwise.
fn index_payload(values: &[usize]) -> (&'static str, usize, Vec<u8>) {
    if values.iter().all(|&v| i32::try_from(v).is_ok()) {
        ("<i4", 4, values.iter().flat_map(|&v| (v as i32).to_le_bytes()).collect())
    } else {
        ("<i8", 8, values.iter().flat_map(|&v| (v as i64).to_le_bytes()).collect())
    }
}

/// A sparse matrix in compressed sparse rows: row r holds `columns[row_start[r]..row_start[r + 1]]`
/// with `values` alike.
pub(crate) struct Csr<'a> {
    /// Rows × columns.
    pub shape: [usize; 2],
    /// Row starts, `shape[0] + 1` of them, from 0 to the number of stored entries.
    pub row_start: &'a [usize],
    /// Column of each stored entry.
    pub columns: &'a [usize],
    /// Value of each stored entry.
    pub values: &'a [f64],
}

/// The bytes of the `.npz` archive that `scipy.sparse.save_npz` writes for a CSR matrix, so that
/// `scipy.sparse.load_npz` reads it: a zip (stored members, ZIP64 where large) of `indices.npy`,
/// `indptr.npy` (int32, or int64 where an index needs it), `format.npy` (the 0-d bytes scalar
/// `b'csr'`, dtype `|S3`), `shape.npy` (int64, (2,)) and `data.npy` (float64).
pub(crate) fn npz_csr_bytes(m: &Csr) -> Result<Vec<u8>> {
    use std::io::Write;
    let nnz = m.values.len();
    if m.row_start.len() != m.shape[0] + 1
        || m.row_start.first() != Some(&0)
        || m.row_start.last() != Some(&nnz)
        || m.columns.len() != nnz
        || m.columns.iter().any(|&c| c >= m.shape[1])
    {
        return Err(Error::InvalidArgument(format!("npz: not a CSR matrix of shape {:?}", m.shape)));
    }
    let (descr, size, indices) = index_payload(m.columns);
    let (pdescr, psize, indptr) = index_payload(m.row_start);
    let shape: Vec<u8> = m.shape.iter().flat_map(|&d| (d as i64).to_le_bytes()).collect();
    let data: Vec<u8> = m.values.iter().flat_map(|v| v.to_le_bytes()).collect();
    let members = [
        ("indices.npy", typed_npy_bytes(descr, size, &[nnz], &indices)?),
        ("indptr.npy", typed_npy_bytes(pdescr, psize, &[m.shape[0] + 1], &indptr)?),
        ("format.npy", typed_npy_bytes("|S3", 3, &[], b"csr")?),
        ("shape.npy", typed_npy_bytes("<i8", 8, &[2], &shape)?),
        ("data.npy", typed_npy_bytes("<f8", 8, &[nnz], &data)?),
    ];
    let zip_error = |e: zip::result::ZipError| Error::InvalidArgument(format!("npz: {e}"));
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    for (name, bytes) in &members {
        let options = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored)
            .large_file(bytes.len() as u64 >= u32::MAX as u64);
        zip.start_file(*name, options).map_err(zip_error)?;
        zip.write_all(bytes).map_err(|e| Error::InvalidArgument(format!("npz: {e}")))?;
    }
    Ok(zip.finish().map_err(zip_error)?.into_inner())
}

/// Write a CSR matrix as a `scipy.sparse.load_npz`-compatible `.npz` file ([`npz_csr_bytes`]),
/// atomically like [`write_npy_f64`].
pub(crate) fn write_npz_csr(path: &Path, m: &Csr) -> Result<()> {
    let bytes = npz_csr_bytes(m)?;
    super::write_atomically(path, &bytes)
}

/// Write `data` (C order, `shape`) as a numpy `.npy` file: format 1.0, dtype `'<f8'`,
/// `fortran_order` False, header padded so that the data start at a multiple of 64 bytes.
/// The file is written to a temporary name in the same directory and renamed into place.
///
/// Errors: [`Error::InvalidArgument`] if the shape does not hold `data.len()` values;
/// [`Error::Io`] if the file cannot be written.
pub fn write_npy_f64(path: &Path, shape: &[usize], data: &[f64]) -> Result<()> {
    let bytes = npy_bytes(shape, data)?;
    super::write_atomically(path, &bytes)
}

/// Read a `.npy` file of little-endian f64 in C order (dtype `'<f8'`, `fortran_order` False;
/// format versions 1.0, 2.0 and 3.0): returns the shape and the data.
///
/// Any other dtype, Fortran order, a malformed header or a data block of the wrong size gives
/// an [`Error::Input`] that says so.
pub fn read_npy_f64(path: &Path) -> Result<(Vec<usize>, Vec<f64>)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_npy_f64(&bytes).map_err(|m| Error::in_file(path, m))
}

/// Parse the bytes of a `.npy` file; the error is a message about the file.
fn parse_npy_f64(bytes: &[u8]) -> std::result::Result<(Vec<usize>, Vec<f64>), String> {
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err("not a numpy .npy file: it does not start with the magic string \\x93NUMPY".into());
    }
    let (major, minor) = (bytes[6], bytes[7]);
    let (header_start, header_len) = match major {
        1 => (10usize, u16::from_le_bytes([bytes[8], bytes[9]]) as usize),
        2 | 3 if bytes.len() >= 12 => (12, u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize),
        _ => return Err(format!("npy format version {major}.{minor} is not supported: expected 1.0, 2.0 or 3.0")),
    };
    let Some(header_bytes) = header_start.checked_add(header_len).and_then(|end| bytes.get(header_start..end)) else {
        return Err(format!("npy header is truncated: it declares {header_len} bytes"));
    };
    let Ok(header) = std::str::from_utf8(header_bytes) else {
        return Err("npy header is not ASCII text".into());
    };
    let descr = dict_string(header, "descr")?;
    if descr != "<f8" {
        return Err(format!("npy dtype is '{descr}': expected '<f8' (little-endian float64)"));
    }
    let fortran = dict_value(header, "fortran_order")?;
    if fortran.starts_with("True") {
        return Err("npy array is in Fortran order: expected C order (fortran_order False)".into());
    }
    if !fortran.starts_with("False") {
        return Err("npy header: 'fortran_order' is neither True nor False".into());
    }
    let shape = dict_shape(header)?;
    let data_bytes = &bytes[header_start + header_len..];
    let count = element_count(&shape).ok_or_else(|| format!("npy shape {shape:?} overflows"))?;
    if count.checked_mul(8) != Some(data_bytes.len()) {
        return Err(format!(
            "npy data block has {} bytes but shape {shape:?} needs {count} float64 values ({} bytes)",
            data_bytes.len(),
            count.saturating_mul(8)
        ));
    }
    let data = data_bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
        .collect();
    Ok((shape, data))
}

/// The text after `'key':` in the header dict, leading spaces removed.
fn dict_value<'a>(header: &'a str, key: &str) -> std::result::Result<&'a str, String> {
    for quote in ['\'', '"'] {
        let pattern = format!("{quote}{key}{quote}");
        if let Some(at) = header.find(&pattern) {
            let rest = header[at + pattern.len()..].trim_start();
            if let Some(rest) = rest.strip_prefix(':') {
                return Ok(rest.trim_start());
            }
        }
    }
    Err(format!("npy header lacks the key '{key}'"))
}

/// A quoted string value of the header dict.
fn dict_string<'a>(header: &'a str, key: &str) -> std::result::Result<&'a str, String> {
    let rest = dict_value(header, key)?;
    let mut chars = rest.chars();
    let quote = chars.next().filter(|c| *c == '\'' || *c == '"');
    let Some(quote) = quote else {
        return Err(format!("npy header: '{key}' is not a quoted string"));
    };
    let inner = &rest[1..];
    inner.find(quote).map(|end| &inner[..end]).ok_or_else(|| format!("npy header: '{key}' is not a quoted string"))
}

/// The shape tuple of the header dict.
fn dict_shape(header: &str) -> std::result::Result<Vec<usize>, String> {
    let rest = dict_value(header, "shape")?;
    let bad = || format!("npy header: 'shape' is not a tuple of non-negative integers: {header}");
    let inner = rest.strip_prefix('(').and_then(|r| r.find(')').map(|end| &r[..end])).ok_or_else(bad)?;
    inner.split(',').map(str::trim).filter(|t| !t.is_empty()).map(|t| t.parse::<usize>().map_err(|_| bad())).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn temp_path(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("chargran_npy_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    fn sample(n: usize) -> Vec<f64> {
        (0..n).map(|i| (i as f64 * 0.37).sin() * 10f64.powi(i as i32 % 9 - 4) - 0.1).collect()
    }

    #[test]
    fn round_trip_is_exact() {
        let shapes: [&[usize]; 6] = [&[], &[1], &[7], &[3, 4], &[2, 3, 5], &[0, 3]];
        for (k, shape) in shapes.iter().enumerate() {
            let n = element_count(shape).unwrap();
            let mut data = sample(n);
            if n > 2 {
                data[0] = -0.0;
                data[1] = f64::MIN_POSITIVE / 4.0;
            }
            let path = temp_path(&format!("rt{k}.npy"));
            write_npy_f64(&path, shape, &data).unwrap();
            let (s, d) = read_npy_f64(&path).unwrap();
            assert_eq!(s, shape.to_vec());
            assert_eq!(
                d.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                data.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
            std::fs::remove_file(&path).unwrap();
        }
    }

    #[test]
    fn header_length_is_a_multiple_of_64_and_ends_in_newline() {
        for shape in [vec![], vec![5], vec![123456789, 0], vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11]] {
            let n = element_count(&shape).unwrap();
            let bytes = npy_bytes(&shape, &vec![1.5; n]).unwrap();
            let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
            let total = 10 + header_len;
            assert_eq!(total % 64, 0, "shape {shape:?}");
            assert_eq!(bytes[total - 1], b'\n');
            assert_eq!(bytes.len(), total + 8 * n);
            let header = std::str::from_utf8(&bytes[10..total]).unwrap();
            assert!(header.starts_with("{'descr': '<f8', 'fortran_order': False, 'shape': ("), "{header}");
        }
        assert_eq!(shape_literal(&[4]), "(4,)");
        assert_eq!(shape_literal(&[2, 3]), "(2, 3)");
        assert_eq!(shape_literal(&[]), "()");
    }

    #[test]
    fn bad_shapes_and_files_are_refused() {
        assert!(matches!(npy_bytes(&[2, 3], &[1.0; 5]), Err(Error::InvalidArgument(_))));
        assert!(parse_npy_f64(b"hello world").unwrap_err().contains("magic"));
        let good = npy_bytes(&[2], &[1.0, 2.0]).unwrap();
        assert!(parse_npy_f64(&good[..good.len() - 1]).unwrap_err().contains("data block"));
        assert!(parse_npy_f64(&good[..20]).unwrap_err().contains("truncated"));
        // Byte-level edits that keep the header length.
        let mut fortran = good.clone();
        let pos = fortran.windows(5).position(|w| w == b"False").unwrap();
        fortran[pos..pos + 5].copy_from_slice(b"True ");
        assert!(parse_npy_f64(&fortran).unwrap_err().contains("Fortran"));
        let mut big = good.clone();
        let pos = big.windows(3).position(|w| w == b"<f8").unwrap();
        big[pos] = b'>';
        assert!(parse_npy_f64(&big).unwrap_err().contains(">f8"));
        let missing = temp_path("missing.npy");
        assert!(read_npy_f64(&missing).unwrap_err().to_string().contains("no such file"));
    }

    /// numpy itself loads the file (reported as skipped where python3 or numpy is absent; required
    /// under CI).
    #[test]
    fn numpy_loads_the_file() {
        // The first Python with numpy: the one on PATH, else the system's (Debian's python3-numpy
        // installs there, and a PATH python from pyenv or a venv may lack it).
        let python = ["python3", "/usr/bin/python3"].into_iter().find(|p| {
            std::process::Command::new(p).args(["-c", "import numpy"]).output().is_ok_and(|o| o.status.success())
        });
        let Some(python) = python else {
            crate::testhook::report_skipped("numpy_loads_the_file", "no python3 with numpy is available", true);
            return;
        };
        let data = sample(12);
        let path = temp_path("numpy_check.npy");
        write_npy_f64(&path, &[3, 4], &data).unwrap();
        let script = "import sys, numpy as np\n\
                      a = np.load(sys.argv[1])\n\
                      assert a.dtype == np.float64 and a.shape == (3, 4), (a.dtype, a.shape)\n\
                      print(' '.join(repr(float(v)) for v in a.ravel(order='C')))\n";
        let out = std::process::Command::new(python).args(["-c", script]).arg(&path).output().unwrap();
        assert!(out.status.success(), "numpy failed: {}", String::from_utf8_lossy(&out.stderr));
        let values: Vec<f64> =
            String::from_utf8_lossy(&out.stdout).split_whitespace().map(|t| t.parse().unwrap()).collect();
        assert_eq!(
            values.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            data.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        std::fs::remove_file(&path).unwrap();
    }

    /// A member of an archive by name.
    fn member(bytes: &[u8], name: &str) -> Vec<u8> {
        use std::io::Read;
        let mut archive = zip::ZipArchive::new(std::io::Cursor::new(bytes)).unwrap();
        let mut file = archive.by_name(name).unwrap();
        assert_eq!(file.compression(), zip::CompressionMethod::Stored);
        let mut out = Vec::new();
        file.read_to_end(&mut out).unwrap();
        out
    }

    /// The dict and payload of a member written by `typed_npy_bytes`.
    fn header_and_payload(npy: &[u8]) -> (String, Vec<u8>) {
        assert_eq!(&npy[..8], b"\x93NUMPY\x01\x00");
        let len = u16::from_le_bytes([npy[8], npy[9]]) as usize;
        assert_eq!((10 + len) % ALIGN, 0);
        (String::from_utf8(npy[10..10 + len].to_vec()).unwrap(), npy[10 + len..].to_vec())
    }

    #[test]
    fn npz_holds_the_members_scipy_save_npz_writes() {
        // [[1, 0, 2], [0, 0, 3]]
        let (row_start, columns, values) = (vec![0, 2, 2, 3], vec![0, 2, 1], vec![1.0, 2.0, -3.5]);
        let m = Csr { shape: [3, 3], row_start: &row_start, columns: &columns, values: &values };
        let bytes = npz_csr_bytes(&m).unwrap();
        let mut names: Vec<String> =
            zip::ZipArchive::new(std::io::Cursor::new(&bytes[..])).unwrap().file_names().map(String::from).collect();
        names.sort();
        assert_eq!(names, ["data.npy", "format.npy", "indices.npy", "indptr.npy", "shape.npy"]);
        assert_eq!(parse_npy_f64(&member(&bytes, "data.npy")).unwrap(), (vec![3], values.clone()));
        let (dict, payload) = header_and_payload(&member(&bytes, "format.npy"));
        assert!(dict.starts_with("{'descr': '|S3', 'fortran_order': False, 'shape': (), }"), "{dict}");
        assert_eq!(payload, b"csr");
        let (dict, payload) = header_and_payload(&member(&bytes, "indptr.npy"));
        assert!(dict.contains("'<i4'") && dict.contains("(4,)"), "{dict}");
        let ints: Vec<i32> = payload.chunks_exact(4).map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        assert_eq!(ints, [0, 2, 2, 3]);
        let (dict, payload) = header_and_payload(&member(&bytes, "indices.npy"));
        assert!(dict.contains("'<i4'") && dict.contains("(3,)"), "{dict}");
        assert_eq!(payload.len(), 12);
        let (dict, payload) = header_and_payload(&member(&bytes, "shape.npy"));
        assert!(dict.contains("'<i8'") && dict.contains("(2,)"), "{dict}");
        assert_eq!(payload, [3i64.to_le_bytes(), 3i64.to_le_bytes()].concat());
        // Indices past i32 are written as int64, as scipy does.
        assert_eq!(index_payload(&[0, 1 << 31]).0, "<i8");
        // Not a CSR matrix: refused.
        let bad = Csr { shape: [2, 3], row_start: &row_start, columns: &columns, values: &values };
        assert!(npz_csr_bytes(&bad).is_err());
        let bad = Csr { shape: [3, 2], row_start: &row_start, columns: &columns, values: &values };
        assert!(npz_csr_bytes(&bad).is_err());
    }
}
