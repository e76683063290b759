//! The one error type of the crate.

/// Why a geometry routine refused its input.
///
/// Every variant names the argument at fault and, where there is one, the fix.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeomError {
    /// An input cloud has no points.
    #[error("`{what}` is empty; pass at least one point")]
    Empty {
        /// The argument that was empty.
        what: &'static str,
    },
    /// A coordinate, flow vector or weight is NaN or infinite.
    #[error(
        "`{what}[{index}]` is not finite; remove or repair NaN/inf entries before calling (e.g. drop \
         invalid depth pixels)"
    )]
    NonFinite {
        /// The argument holding the bad value.
        what: &'static str,
        /// Its index in that argument.
        index: usize,
    },
    /// More items were asked for than the input holds.
    #[error(
        "asked for {requested} {what} but the cloud has only {available} points; ask for at most {available}"
    )]
    TooFew {
        /// What was asked for (e.g. "neighbours per query").
        what: &'static str,
        /// How many were asked for.
        requested: usize,
        /// How many the input can give.
        available: usize,
    },
    /// Two arguments that must be parallel arrays have different lengths.
    #[error("`{what}` has {got} entries but {expected} are needed (one per point of `{other}`)")]
    LengthMismatch {
        /// The argument with the wrong length.
        what: &'static str,
        /// The argument whose length it must match.
        other: &'static str,
        /// Its length.
        got: usize,
        /// The length it must have.
        expected: usize,
    },
    /// A scalar parameter is out of its valid range.
    #[error("parameter `{name}` = {value} is invalid: {requirement}")]
    InvalidParameter {
        /// The parameter's name.
        name: &'static str,
        /// The value given.
        value: f64,
        /// What it must satisfy.
        requirement: &'static str,
    },
    /// The points do not determine the requested transform (too few, coincident or collinear).
    #[error("degenerate input: {reason}")]
    Degenerate {
        /// What is degenerate and how to avoid it.
        reason: &'static str,
    },
    /// RANSAC found no model supported by enough points.
    #[error(
        "RANSAC found no rigid transform with at least {needed} inliers in {iterations} samples; \
         raise the inlier threshold or the iteration count, or check the flow"
    )]
    NoConsensus {
        /// How many samples were tried.
        iterations: usize,
        /// The fewest inliers that would have been accepted (the sample size).
        needed: usize,
    },
}

/// Checks that a cloud is non-empty and every coordinate finite.
pub(crate) fn check_points(
    points: &[nalgebra::Point3<f32>],
    what: &'static str,
) -> Result<(), GeomError> {
    if points.is_empty() {
        return Err(GeomError::Empty { what });
    }
    check_finite_points(points, what)
}

/// Checks that every coordinate is finite (an empty slice passes).
pub(crate) fn check_finite_points(
    points: &[nalgebra::Point3<f32>],
    what: &'static str,
) -> Result<(), GeomError> {
    match points.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
        Some(index) => Err(GeomError::NonFinite { what, index }),
        None => Ok(()),
    }
}

/// Checks that two parallel arrays have the same length.
pub(crate) fn check_len(
    what: &'static str,
    got: usize,
    other: &'static str,
    expected: usize,
) -> Result<(), GeomError> {
    if got == expected {
        Ok(())
    } else {
        Err(GeomError::LengthMismatch { what, other, got, expected })
    }
}
