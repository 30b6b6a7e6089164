//! Reading and writing `.npy` arrays for the offline tools. npyz does the
//! format; this module turns any numeric dtype the tools accept into f64 or
//! u16 values with their shape, and names the file in every error.

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use anyhow::{Context, Result, bail};
use npyz::{DType, NpyFile, Order, WriterBuilder};

/// A C-order array read from a `.npy` file.
#[derive(Debug, Clone)]
pub struct Array<T> {
    pub shape: Vec<usize>,
    pub values: Vec<T>,
}

fn open(path: &Path) -> Result<(NpyFile<std::io::BufReader<File>>, String)> {
    let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let npy = NpyFile::new(std::io::BufReader::new(file))
        .with_context(|| format!("{} is not a .npy file", path.display()))?;
    if npy.order() == Order::Fortran {
        bail!(
            "{}: Fortran-order arrays are not supported; save with np.ascontiguousarray",
            path.display()
        );
    }
    let type_str = match npy.dtype() {
        DType::Plain(type_str) => type_str.to_string(),
        other => bail!("{}: unsupported dtype {other:?}", path.display()),
    };
    Ok((npy, type_str))
}

/// Reads any float or integer array as f64.
pub fn read_f64(path: &Path) -> Result<Array<f64>> {
    let (npy, type_str) = open(path)?;
    let shape: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    let context = || format!("cannot read the data of {}", path.display());
    let values: Vec<f64> = match type_str.trim_start_matches(['<', '|', '=']) {
        "f8" => npy.into_vec::<f64>().with_context(context)?,
        "f4" => npy
            .into_vec::<f32>()
            .with_context(context)?
            .into_iter()
            .map(f64::from)
            .collect(),
        "i8" => npy
            .into_vec::<i64>()
            .with_context(context)?
            .into_iter()
            .map(|v| v as f64)
            .collect(),
        "i4" => npy
            .into_vec::<i32>()
            .with_context(context)?
            .into_iter()
            .map(f64::from)
            .collect(),
        "u2" => npy
            .into_vec::<u16>()
            .with_context(context)?
            .into_iter()
            .map(f64::from)
            .collect(),
        other => bail!(
            "{}: dtype {other} is not supported (use float32, float64, int32, int64 or uint16)",
            path.display()
        ),
    };
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        bail!("{}: value {i} is not finite", path.display());
    }
    Ok(Array { shape, values })
}

/// Whether the file holds uint16 values (raw depth).
pub fn is_uint16(path: &Path) -> Result<bool> {
    let (_, type_str) = open(path)?;
    Ok(type_str.trim_start_matches(['<', '|', '=']) == "u2")
}

/// Writes float32 values with `shape`.
pub fn write_f32(path: &Path, shape: &[usize], values: &[f32]) -> Result<()> {
    let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let shape: Vec<u64> = shape.iter().map(|&d| d as u64).collect();
    let mut writer = npyz::WriteOptions::new()
        .default_dtype()
        .shape(&shape)
        .writer(BufWriter::new(file))
        .begin_nd()
        .with_context(|| format!("cannot write {}", path.display()))?;
    writer
        .extend(values.iter().copied())
        .with_context(|| format!("cannot write {}", path.display()))?;
    writer
        .finish()
        .with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn float32_round_trips_and_reads_as_f64() {
        let dir = std::env::temp_dir().join(format!("cordvip-npy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.npy");
        write_f32(&path, &[2, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.5]).unwrap();
        let array = read_f64(&path).unwrap();
        assert_eq!(array.shape, [2, 3]);
        assert_eq!(array.values, [1.0, 2.0, 3.0, 4.0, 5.0, 6.5]);
        assert!(!is_uint16(&path).unwrap());
        let err = read_f64(&dir.join("missing.npy")).unwrap_err();
        assert!(err.to_string().contains("missing.npy"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
