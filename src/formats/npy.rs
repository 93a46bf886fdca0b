//! NumPy `.npy` arrays (format versions 1–3): what the reference implementation's `light.npy`
//! and an exported decoder parameter tensor are stored as. Little- or big-endian `f2`, `f4`, `f8`
//! in C order are read as f32; Fortran order and other types are refused.

use crate::error::{bad, ParseError};

/// An array's shape and its values in C order.
#[derive(Clone, Debug, PartialEq)]
pub struct Array {
    pub shape: Vec<usize>,
    pub values: Vec<f32>,
}

/// Parses `.npy` bytes.
pub fn parse(bytes: &[u8]) -> Result<Array, ParseError> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return bad("not a NumPy .npy file (no \\x93NUMPY magic)");
    }
    let (len, start): (usize, usize) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12),
        v => return bad(format!(".npy format version {v} is not supported")),
    };
    let header =
        bytes.get(start..start.saturating_add(len)).ok_or_else(|| ParseError(".npy header runs past the end of the file".into()))?;
    let header = std::str::from_utf8(header).map_err(|_| ParseError(".npy header is not text".into()))?;
    let field = |key: &str| -> Option<&str> {
        let k = header.find(&format!("'{key}'"))?;
        Some(header[k + key.len() + 2..].trim_start().strip_prefix(':')?.trim_start())
    };
    let descr = field("descr")
        .and_then(|v| v.strip_prefix('\''))
        .and_then(|v| v.split('\'').next())
        .ok_or_else(|| ParseError(".npy header has no 'descr'".into()))?;
    if field("fortran_order").is_some_and(|v| v.starts_with("True")) {
        return bad(".npy array is in Fortran order; save it in C order");
    }
    let shape_text = field("shape")
        .and_then(|v| v.strip_prefix('('))
        .and_then(|v| v.split(')').next())
        .ok_or_else(|| ParseError(".npy header has no 'shape'".into()))?;
    let shape: Vec<usize> = shape_text
        .split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(|t| t.parse::<usize>().map_err(|_| ParseError(format!(".npy shape '{shape_text}' is not a list of sizes"))))
        .collect::<Result<_, _>>()?;
    let count = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d)).ok_or_else(|| ParseError(".npy shape overflows".into()))?;
    let (little, kind) = match descr.as_bytes().first() {
        Some(b'<') | Some(b'|') | Some(b'=') => (true, &descr[1..]),
        Some(b'>') => (false, &descr[1..]),
        _ => (true, descr),
    };
    let size = match kind {
        "f2" => 2,
        "f4" => 4,
        "f8" => 8,
        other => return bad(format!(".npy dtype '{other}' is not a float type (f2, f4 or f8)")),
    };
    let body = &bytes[start + len..];
    if (body.len() as u64) < count as u64 * size as u64 {
        return bad(format!(".npy data holds {} bytes, the shape {shape:?} needs {}", body.len(), count as u64 * size as u64));
    }
    let values = body
        .chunks_exact(size)
        .take(count)
        .map(|c| match (size, little) {
            (2, true) => half::f16::from_le_bytes([c[0], c[1]]).to_f32(),
            (2, false) => half::f16::from_be_bytes([c[0], c[1]]).to_f32(),
            (4, true) => f32::from_le_bytes([c[0], c[1], c[2], c[3]]),
            (4, false) => f32::from_be_bytes([c[0], c[1], c[2], c[3]]),
            (_, true) => f64::from_le_bytes(std::array::from_fn(|k| c[k])) as f32,
            (_, false) => f64::from_be_bytes(std::array::from_fn(|k| c[k])) as f32,
        })
        .collect();
    Ok(Array { shape, values })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(descr: &str, shape: &str, data: &[u8]) -> Vec<u8> {
        let mut h = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
        while (10 + h.len() + 1) % 64 != 0 {
            h.push(' ');
        }
        h.push('\n');
        let mut v = b"\x93NUMPY\x01\x00".to_vec();
        v.extend((h.len() as u16).to_le_bytes());
        v.extend(h.as_bytes());
        v.extend(data);
        v
    }

    #[test]
    fn reads_floats_and_refuses_the_rest() {
        let data: Vec<u8> = [1.5f32, -2.0, 3.25].iter().flat_map(|v| v.to_le_bytes()).collect();
        let a = parse(&npy("<f4", "(1, 3)", &data)).unwrap();
        assert_eq!((a.shape, a.values), (vec![1, 3], vec![1.5, -2.0, 3.25]));
        let h: Vec<u8> = [0.5f32, 2.0].iter().flat_map(|v| half::f16::from_f32(*v).to_le_bytes()).collect();
        assert_eq!(parse(&npy("<f2", "(2,)", &h)).unwrap().values, vec![0.5, 2.0]);
        assert!(parse(&npy("<i4", "(1,)", &[0; 4])).is_err());
        assert!(parse(&npy("<f4", "(4,)", &data)).is_err());
        assert!(parse(b"not npy").is_err());
    }
}
