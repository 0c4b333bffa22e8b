//! The errors of the evaluation code: every one names what was wrong and what to do.

/// What can go wrong when evaluating depth or uncertainty.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    /// A map's value count does not match the width × height it was given with.
    #[error(
        "{what}: {width}x{height} needs {expected} values but {actual} were given; \
         pass the map with its own width and height"
    )]
    Shape {
        what: &'static str,
        width: usize,
        height: usize,
        expected: usize,
        actual: usize,
    },
    /// A map or target size with no pixels.
    #[error("{what} has size {width}x{height}; both sides must be at least 1")]
    ZeroSize {
        what: &'static str,
        width: usize,
        height: usize,
    },
    /// Two per-pixel arrays that must pair up have different lengths.
    #[error("{what}: {left_name} has {left} values but {right_name} has {right}; they must pair up pixel by pixel")]
    LengthMismatch {
        what: &'static str,
        left_name: &'static str,
        left: usize,
        right_name: &'static str,
        right: usize,
    },
    /// Two maps that must have the same size do not.
    #[error("{what}: {left_name} is {left_w}x{left_h} but {right_name} is {right_w}x{right_h}; they must have the same size")]
    SizeMismatch {
        what: &'static str,
        left_name: &'static str,
        left_w: usize,
        left_h: usize,
        right_name: &'static str,
        right_w: usize,
        right_h: usize,
    },
    /// Nothing to compute a statistic over.
    #[error("{what}: no values to compute it over")]
    Empty { what: &'static str },
    /// A value outside the domain of the computation (NaN, infinite, or not positive).
    #[error("{what}: value {value} at index {index} is not allowed ({rule})")]
    InvalidValue {
        what: &'static str,
        index: usize,
        value: f64,
        rule: &'static str,
    },
    /// The evaluation mask kept no pixel of an image.
    #[error(
        "no pixel of the ground truth passes the evaluation mask ({rule}); \
         check that the ground truth is in metres and that the split matches the data"
    )]
    NoValidPixels { rule: &'static str },
    /// A percentile outside [0, 100].
    #[error("percentile {q} is outside [0, 100]")]
    Percentile { q: f64 },
    /// An option of the protocol that makes no sense.
    #[error("evaluation option {name} = {value} is invalid: {rule}")]
    Option {
        name: &'static str,
        value: f64,
        rule: &'static str,
    },
    /// A split name that is not one of the protocol's.
    #[error("unknown evaluation split {name:?}: use eigen, eigen_benchmark or other")]
    UnknownSplit { name: String },
    /// An error inside the evaluation of one image of a batch.
    #[error("image {index}: {source}")]
    Image {
        index: usize,
        #[source]
        source: Box<MetricsError>,
    },
}

impl MetricsError {
    /// Wraps this error as the error of image `index` of a batch.
    pub fn in_image(self, index: usize) -> Self {
        MetricsError::Image {
            index,
            source: Box::new(self),
        }
    }
}
