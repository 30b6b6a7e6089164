//! The manifest's affine normalizers: `y = x * scale + offset` maps raw
//! values to [-1, 1]; `x = (y - offset) / scale` maps back. Arithmetic is
//! float32, as in training, so served inputs match trained inputs bit for
//! bit where the operations agree.

use serde::{Deserialize, Serialize};

/// One normalizer: per axis for clouds (3), per dimension otherwise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Affine {
    pub scale: Vec<f32>,
    pub offset: Vec<f32>,
}

impl Affine {
    /// Width of one row: 3 for clouds, 22 for joints, 7 for object poses.
    pub fn width(&self) -> usize {
        self.scale.len()
    }

    /// Checks lengths and values; the error is `(field, reason)`.
    pub(crate) fn check(&self, width: usize) -> Result<(), (String, String)> {
        for (field, values) in [("scale", &self.scale), ("offset", &self.offset)] {
            if values.len() != width {
                return Err((
                    field.to_owned(),
                    format!("must hold {width} values, got {}", values.len()),
                ));
            }
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err((format!("{field}[{i}]"), "is not finite".to_owned()));
            }
        }
        // The writer maps a degenerate range to scale 1, so 0 never occurs
        // in a good bundle; inverting would divide by it.
        if let Some(i) = self.scale.iter().position(|&s| s == 0.0) {
            return Err((format!("scale[{i}]"), "is 0".to_owned()));
        }
        Ok(())
    }

    /// Normalizes rows of `width()` values in place. `values.len()` must be
    /// a multiple of the width; callers check shapes before.
    pub fn normalize(&self, values: &mut [f32]) {
        for row in values.chunks_exact_mut(self.width()) {
            for ((v, s), o) in row.iter_mut().zip(&self.scale).zip(&self.offset) {
                *v = *v * s + o;
            }
        }
    }

    /// Inverts [`Affine::normalize`] in place.
    pub fn unnormalize(&self, values: &mut [f32]) {
        for row in values.chunks_exact_mut(self.width()) {
            for ((v, s), o) in row.iter_mut().zip(&self.scale).zip(&self.offset) {
                *v = (*v - o) / s;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalize_and_unnormalize_are_inverse_per_column() {
        let affine = Affine {
            scale: vec![2.0, 0.5, 1.0],
            offset: vec![-1.0, 0.25, 0.0],
        };
        let raw = [0.5, 1.0, -3.0, 1.0, -0.5, 2.0];
        let mut v = raw;
        affine.normalize(&mut v);
        assert_eq!(v, [0.0, 0.75, -3.0, 1.0, 0.0, 2.0]);
        affine.unnormalize(&mut v);
        assert_eq!(v, raw);
    }

    #[test]
    fn check_names_the_bad_field() {
        let affine = Affine {
            scale: vec![1.0, 0.0],
            offset: vec![0.0, 0.0],
        };
        assert_eq!(affine.check(3).unwrap_err().0, "scale");
        assert_eq!(affine.check(2).unwrap_err().0, "scale[1]");
    }
}
