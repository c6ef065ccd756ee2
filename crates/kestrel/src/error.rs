//! Error types, one enum per layer.

/// Errors of the model layer: evaluating generated kernels.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    /// A slice had the wrong length.
    #[error("`{what}` has length {got}, expected {expected}")]
    Dimension {
        /// Which argument.
        what: &'static str,
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// Wrong number of inputs or outputs passed to a raw evaluation.
    #[error("`{function}` takes {} inputs and {} outputs, got {} and {}", expected.0, expected.1, got.0, got.1)]
    Arity {
        /// C symbol.
        function: &'static str,
        /// (inputs, outputs) required.
        expected: (usize, usize),
        /// (inputs, outputs) given.
        got: (usize, usize),
    },
    /// An input holds NaN or an infinity.
    #[error("`{what}[{index}]` is {value}, expected a finite number")]
    NonFinite {
        /// Which argument.
        what: &'static str,
        /// First offending entry.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// A kernel produced NaN or an infinity from finite inputs.
    #[error(
        "`{function}` returned a non-finite value in `{output}`; the inputs are probably outside the model's domain"
    )]
    NonFiniteOutput {
        /// C symbol.
        function: &'static str,
        /// Output port.
        output: &'static str,
    },
    /// A path-constraint row came out non-finite from finite inputs.
    #[error(
        "path constraint `{row}` is not finite (`{output}` of `{function}`); the inputs are probably outside the model's domain"
    )]
    NonFiniteRow {
        /// C symbol.
        function: &'static str,
        /// Output port (`h`, `dhdx` or `dhdu`).
        output: &'static str,
        /// The row's declared name.
        row: &'static str,
    },
    /// The step length of an integrator is not positive.
    #[error("integration step must be positive and finite, got {0}")]
    Step(f64),
    /// CasADi returned a non-zero status.
    #[error("CasADi function `{function}` failed with code {code}")]
    Eval {
        /// C symbol.
        function: &'static str,
        /// CasADi's return code.
        code: i32,
    },
    /// A malformed sparsity pattern.
    #[error("`{function}`: bad sparsity pattern: {detail}")]
    Sparsity {
        /// C symbol.
        function: &'static str,
        /// What is wrong.
        detail: String,
    },
    /// The compiled code does not match its manifest.
    #[error("`{function}` does not match its manifest ({detail}); regenerate with `cargo build --features regen`")]
    Manifest {
        /// C symbol.
        function: &'static str,
        /// What differs.
        detail: String,
    },
}

/// Index of the first NaN or infinity in `values`, the one every finiteness
/// error of the crate names.
pub(crate) fn first_non_finite(values: &[f64]) -> Option<usize> {
    values.iter().position(|v| !v.is_finite())
}

/// Checks that every entry of `values` is finite.
///
/// # Errors
/// [`ModelError::NonFinite`] naming `what` and the first bad index.
pub fn ensure_finite(what: &'static str, values: &[f64]) -> Result<(), ModelError> {
    match first_non_finite(values) {
        None => Ok(()),
        Some(index) => Err(ModelError::NonFinite { what, index, value: values[index] }),
    }
}
