//! Bounds on what decoding a request body may allocate.
//!
//! A body's bytes are bounded by the server's body limit, but what parsing makes of them can
//! be many times larger: `[[0],[0],...]` is four bytes of JSON per configuration and about 56
//! bytes of `Vec<Vec<f64>>`, a msgpack tensor of shape `[n, 1]` holds 8 bytes per row and
//! allocates a row each. The batch bodies' readers (JSON through serde, msgpack through
//! [`crate::binary`]) therefore stop as soon as a body holds more rows than
//! [`DecodeLimits::max_rows`] or a row more values than [`DecodeLimits::max_row_len`], before
//! allocating them: a server sets the limits around its decoding with [`within`]; without
//! them (clients, tests) nothing is bounded.
//!
//! ```
//! use clearance_api::limits::{within, DecodeLimits};
//! use clearance_api::query::QueryRequest;
//!
//! let body = r#"{"configurations": [[0.0], [0.0], [0.0]]}"#;
//! let limits = DecodeLimits { max_rows: 2, max_row_len: 8 };
//! let e = within(limits, || serde_json::from_str::<QueryRequest>(body)).unwrap_err();
//! assert!(e.to_string().contains("more than 2 configurations"), "{e}");
//! assert!(serde_json::from_str::<QueryRequest>(body).is_ok());
//! ```

use serde::de::{self, Deserializer, SeqAccess, Visitor};
use std::cell::Cell;
use std::fmt;

/// The most values of one configuration a server reads by default: more joints than any
/// robot the service models.
pub const MAX_DOF: usize = 256;

/// Bounds on the rows of one body.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecodeLimits {
    /// Most configurations (rows, and values of a column such as `distances`).
    pub max_rows: usize,
    /// Most values in one configuration.
    pub max_row_len: usize,
}

impl DecodeLimits {
    /// No bounds.
    pub const NONE: DecodeLimits = DecodeLimits {
        max_rows: usize::MAX,
        max_row_len: usize::MAX,
    };

    /// At most `max_rows` configurations of at most [`MAX_DOF`] values.
    pub fn rows(max_rows: usize) -> Self {
        DecodeLimits {
            max_rows,
            max_row_len: MAX_DOF,
        }
    }
}

/// Which limit stopped a decoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exceeded {
    /// More rows than [`DecodeLimits::max_rows`].
    Rows(usize),
    /// A row of more values than [`DecodeLimits::max_row_len`].
    RowLength(usize),
}

thread_local! {
    static LIMITS: Cell<DecodeLimits> = const { Cell::new(DecodeLimits::NONE) };
    static EXCEEDED: Cell<Option<Exceeded>> = const { Cell::new(None) };
}

/// Restores the limits that held before [`within`], also when decoding panics.
struct Restore(DecodeLimits);

impl Drop for Restore {
    fn drop(&mut self) {
        LIMITS.with(|l| l.set(self.0));
    }
}

/// Runs `decode` (synchronous: the limits hold on this thread) under `limits`.
pub fn within<T>(limits: DecodeLimits, decode: impl FnOnce() -> T) -> T {
    within_checked(limits, decode).0
}

/// [`within`], saying which limit, if any, stopped the decoding.
pub fn within_checked<T>(
    limits: DecodeLimits,
    decode: impl FnOnce() -> T,
) -> (T, Option<Exceeded>) {
    let _restore = Restore(LIMITS.with(|l| l.replace(limits)));
    EXCEEDED.with(|e| e.set(None));
    let decoded = decode();
    (decoded, EXCEEDED.with(Cell::take))
}

/// The limits in force on this thread.
pub(crate) fn current() -> DecodeLimits {
    LIMITS.with(Cell::get)
}

/// The error for more than `max` rows.
pub(crate) fn too_many_rows<E: de::Error>(max: usize) -> E {
    EXCEEDED.with(|e| e.set(Some(Exceeded::Rows(max))));
    E::custom(format!(
        "more than {max} configurations in one request (the server's batch limit)"
    ))
}

/// The error for a row of more than `max` values.
pub(crate) fn row_too_long<E: de::Error>(max: usize) -> E {
    EXCEEDED.with(|e| e.set(Some(Exceeded::RowLength(max))));
    E::custom(format!(
        "a configuration of more than {max} values (no robot has that many joints)"
    ))
}

/// Reads an array of numbers of at most `max` values.
pub(crate) fn numbers<'de, A: SeqAccess<'de>>(
    mut seq: A,
    max: usize,
    too_long: fn(usize) -> A::Error,
) -> Result<Vec<f64>, A::Error> {
    // the capacity reserved is bounded: a declared length is not trusted before its values
    let mut values = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(max).min(1 << 16));
    while let Some(v) = seq.next_element::<f64>()? {
        if values.len() == max {
            return Err(too_long(max));
        }
        values.push(v);
    }
    Ok(values)
}

struct RowVisitor;

impl<'de> Visitor<'de> for RowVisitor {
    type Value = Vec<f64>;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an array of numbers")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, seq: A) -> Result<Vec<f64>, A::Error> {
        numbers(seq, current().max_row_len, row_too_long::<A::Error>)
    }
}

/// One configuration, of at most [`DecodeLimits::max_row_len`] values.
struct Row(Vec<f64>);

impl<'de> de::Deserialize<'de> for Row {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_seq(RowVisitor).map(Row)
    }
}

/// `deserialize_with` of configurations: at most [`DecodeLimits::max_rows`] rows of at most
/// [`DecodeLimits::max_row_len`] values.
pub fn rows<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<Vec<f64>>, D::Error> {
    struct RowsVisitor;
    impl<'de> Visitor<'de> for RowsVisitor {
        type Value = Vec<Vec<f64>>;
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("an array of configurations (arrays of numbers)")
        }
        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
            let max = current().max_rows;
            let mut rows = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(max).min(1 << 16));
            while let Some(Row(row)) = seq.next_element::<Row>()? {
                if rows.len() == max {
                    return Err(too_many_rows(max));
                }
                rows.push(row);
            }
            Ok(rows)
        }
    }
    d.deserialize_seq(RowsVisitor)
}

/// `deserialize_with` of a column (one value per configuration): at most
/// [`DecodeLimits::max_rows`] values.
pub fn column<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    struct ColumnVisitor;
    impl<'de> Visitor<'de> for ColumnVisitor {
        type Value = Vec<f64>;
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("an array of numbers")
        }
        fn visit_seq<A: SeqAccess<'de>>(self, seq: A) -> Result<Self::Value, A::Error> {
            numbers(seq, current().max_rows, too_many_rows::<A::Error>)
        }
    }
    d.deserialize_seq(ColumnVisitor)
}
