//! Validation of numbers read from user files: one error type that names the file and the
//! field, and the checks every schema shares (finite, positive, in a range, a least count).

use std::path::{Path, PathBuf};

/// A validation error: file, field, message. Printed on one line.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {field}: {message}")]
pub struct ConfigError {
    /// File.
    pub file: PathBuf,
    /// Field (dotted path), or the parser's location.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

impl ConfigError {
    /// An error at `field` of `file`; line breaks in the message become `; ` so that the
    /// error stays one line.
    pub fn new(file: &Path, field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            file: file.to_path_buf(),
            field: crate::util::one_line_message(&field.into()),
            message: crate::util::one_line_message(&message.into()),
        }
    }
}

/// A field that failed a check, before the file is known.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {message}")]
pub struct FieldError {
    /// Field (dotted path).
    pub field: String,
    /// What is wrong.
    pub message: String,
}

impl FieldError {
    /// An error at `field`.
    pub fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            message: message.into(),
        }
    }

    /// The error in `file`, its field under `prefix`.
    pub fn in_file(self, file: &Path, prefix: &str) -> ConfigError {
        ConfigError::new(file, format!("{prefix}{}", self.field), self.message)
    }
}

/// `v` must be a finite number.
pub fn finite(field: &str, v: f64) -> Result<(), FieldError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(FieldError::new(
            field,
            format!("must be a finite number, got {v}"),
        ))
    }
}

/// `v` must be finite and above zero.
pub fn positive(field: &str, v: f64) -> Result<(), FieldError> {
    if v > 0.0 && v.is_finite() {
        Ok(())
    } else {
        Err(FieldError::new(field, format!("must be positive, got {v}")))
    }
}

/// `v` must lie in `[lo, hi]` (NaN never does).
pub fn within(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), FieldError> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(FieldError::new(
            field,
            format!("must be in [{lo}, {hi}], got {v}"),
        ))
    }
}

/// A count `n` must be at least `min`.
pub fn at_least(field: &str, n: u64, min: u64) -> Result<(), FieldError> {
    if n >= min {
        Ok(())
    } else {
        Err(FieldError::new(
            field,
            format!("must be at least {min}, got {n}"),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checks_refuse_nan_infinity_and_out_of_range_values() {
        assert!(positive("a", 1e-300).is_ok());
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(positive("a", bad).is_err(), "{bad}");
        }
        assert!(within("a", 0.5, 0.0, 1.0).is_ok());
        assert!(within("a", f64::NAN, 0.0, 1.0).is_err());
        assert!(within("a", 1.0 + 1e-12, 0.0, 1.0).is_err());
        assert!(finite("a", f64::NEG_INFINITY).is_err());
        assert_eq!(
            at_least("n", 0, 1).unwrap_err().to_string(),
            "n: must be at least 1, got 0"
        );
    }

    #[test]
    fn errors_stay_on_one_line_and_name_file_and_field() {
        let e = FieldError::new("b", "two\nlines").in_file(Path::new("f.toml"), "a.");
        assert_eq!(e.to_string(), "f.toml: a.b: two; lines");
    }
}
