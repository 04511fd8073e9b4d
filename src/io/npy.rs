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
    match element_count(shape) {
        Some(count) if count == data.len() => {}
        _ => {
            return Err(Error::InvalidArgument(format!(
                "npy: shape {shape:?} does not hold the {} values given",
                data.len()
            )))
        }
    }
    let dict = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {}, }}", shape_literal(shape));
    // magic (6) + version (2) + header length (2) + dict + padding + '\n' ≡ 0 (mod 64).
    let unpadded = MAGIC.len() + 2 + 2 + dict.len() + 1;
    let padding = (ALIGN - unpadded % ALIGN) % ALIGN;
    let header_len = dict.len() + padding + 1;
    let Ok(header_len_u16) = u16::try_from(header_len) else {
        return Err(Error::InvalidArgument(format!("npy: shape {shape:?} makes a header too long for format 1.0")));
    };
    let mut out = Vec::with_capacity(unpadded + padding + 8 * data.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&header_len_u16.to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out.extend(std::iter::repeat_n(b' ', padding));
    out.push(b'\n');
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    Ok(out)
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
}
