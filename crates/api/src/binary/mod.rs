//! The binary batch encoding (API v1.1): MessagePack (`application/msgpack`; also
//! `application/x-msgpack` and `application/vnd.msgpack`), negotiated by `Content-Type` for
//! the bodies of `POST .../query` and `POST .../samples` and by `Accept` for their answers.
//!
//! A body is a msgpack map with the JSON body's keys. Every float64 array is a tensor
//! (`tensor.rs`): `{"shape": [n, dof], "data": bin}` for configurations and gradients,
//! `{"shape": [n], "data": bin}` for per-configuration values (`distance`, `std`,
//! `lower_bound`, `distances`), `data` the values as little-endian binary64, row-major, so
//! that numpy reads them with `np.frombuffer(data, "<f8").reshape(shape)` without parsing
//! numbers; `source` is an array of strings. Readers also take plain arrays where a tensor is
//! expected. Other answers (the environment state of `POST .../samples`) are the JSON
//! answer's structure in msgpack ([`Binary`] for [`EnvironmentState`]).
//!
//! ```
//! use clearance_api::binary::Binary;
//! use clearance_api::query::{QueryMode, QueryRequest};
//!
//! let request = QueryRequest::new(vec![vec![0.1, 0.2], vec![0.3, 0.4]]).mode(QueryMode::Hybrid);
//! let bytes = request.to_msgpack().unwrap();
//! assert_eq!(QueryRequest::from_msgpack(&bytes).unwrap(), request);
//! ```

mod tensor;
mod walk;

use crate::query::{QueryAnswer, QueryMode, QueryRequest, SamplesRequest};
use crate::state::EnvironmentState;
use clearance_core::hybrid::Source;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::io::Cursor;
use tensor::{Column, Matrix, Rows, Vector};

/// The media type the service answers msgpack with.
pub const MSGPACK: &str = "application/msgpack";

/// Every media type read as msgpack.
pub const MSGPACK_MEDIA_TYPES: [&str; 3] = [
    "application/msgpack",
    "application/x-msgpack",
    "application/vnd.msgpack",
];

/// Whether a `Content-Type` (parameters allowed, any case) names msgpack.
pub fn is_msgpack(content_type: &str) -> bool {
    let essence = content_type.split(';').next().unwrap_or("").trim();
    MSGPACK_MEDIA_TYPES
        .iter()
        .any(|m| m.eq_ignore_ascii_case(essence))
}

/// Why a msgpack body could not be read.
///
/// The service answers [`Malformed`](DecodeError::Malformed) with 400 `malformed_body` and
/// [`Invalid`](DecodeError::Invalid) with 422 `invalid_body`, as it answers malformed JSON
/// and well-formed JSON of the wrong shape.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Not msgpack: truncated, a reserved marker, nested too deep, or bytes after the value.
    #[error("malformed msgpack: {0}")]
    Malformed(String),
    /// Msgpack, but not the documented body: types, unknown or missing fields, a tensor whose
    /// shape does not fit its data.
    #[error("{0}")]
    Invalid(String),
}

/// A value that could not be written as msgpack (practically never: lengths beyond `u32`).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("cannot encode msgpack: {0}")]
pub struct EncodeError(String);

/// A wire type's msgpack form.
pub trait Binary: Sized {
    /// The msgpack body.
    fn to_msgpack(&self) -> Result<Vec<u8>, EncodeError>;
    /// Reads a msgpack body (the top level must be a map).
    fn from_msgpack(bytes: &[u8]) -> Result<Self, DecodeError>;
}

fn encode<T: Serialize + ?Sized>(value: &T) -> Result<Vec<u8>, EncodeError> {
    rmp_serde::to_vec_named(value).map_err(|e| EncodeError(e.to_string()))
}

/// Reads one `T` from the whole of `bytes`, a map at the top level whose keys (and those of
/// every map inside it) are strings.
fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, DecodeError> {
    use rmp_serde::decode::Error as E;
    let end = walk::value(bytes, 0, 0)?;
    if end != bytes.len() {
        return Err(DecodeError::Malformed(format!(
            "{} bytes after the body's first value (a JSON body sent as msgpack?)",
            bytes.len() - end
        )));
    }
    if !matches!(bytes.first(), Some(0x80..=0x8f | 0xde | 0xdf)) {
        return Err(DecodeError::Invalid(
            "the body must be a msgpack map".into(),
        ));
    }
    let mut de = rmp_serde::Deserializer::new(Cursor::new(bytes));
    let value = T::deserialize(&mut de).map_err(|e| match e {
        // serde's own errors (types, fields) and ours (shapes) arrive as `Syntax`
        E::Syntax(m) => DecodeError::Invalid(m),
        E::TypeMismatch(rmp::Marker::Reserved) => DecodeError::Malformed(e.to_string()),
        E::TypeMismatch(_) | E::OutOfRange | E::LengthMismatch(_) => {
            DecodeError::Invalid(e.to_string())
        }
        E::InvalidMarkerRead(_)
        | E::InvalidDataRead(_)
        | E::Uncategorized(_)
        | E::Utf8Error(_)
        | E::DepthLimitExceeded => DecodeError::Malformed(e.to_string()),
    })?;
    let used = de.position();
    if used != bytes.len() as u64 {
        return Err(DecodeError::Malformed(format!(
            "{} bytes after the body's value",
            bytes.len() as u64 - used
        )));
    }
    Ok(value)
}

#[derive(Serialize)]
struct QueryRequestOut<'a> {
    configurations: Matrix<'a>,
    mode: QueryMode,
    confidence: f64,
    threshold: f64,
    oracle_samples: usize,
    gradient: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    model_version: Option<u64>,
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    self_distance: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct QueryRequestIn {
    configurations: Rows,
    #[serde(default, deserialize_with = "mode_by_name")]
    mode: QueryMode,
    confidence: Option<f64>,
    #[serde(default)]
    threshold: f64,
    oracle_samples: Option<usize>,
    #[serde(default)]
    gradient: bool,
    #[serde(default)]
    model_version: Option<u64>,
    #[serde(default)]
    self_distance: bool,
}

/// A query mode by its name only (msgpack would also take a variant's index: `1` is not a
/// mode).
fn mode_by_name<'de, D: serde::Deserializer<'de>>(d: D) -> Result<QueryMode, D::Error> {
    let name = String::deserialize(d)?;
    name.parse().map_err(serde::de::Error::custom)
}

impl Binary for QueryRequest {
    fn to_msgpack(&self) -> Result<Vec<u8>, EncodeError> {
        encode(&QueryRequestOut {
            configurations: Matrix(&self.configurations),
            mode: self.mode,
            confidence: self.confidence,
            threshold: self.threshold,
            oracle_samples: self.oracle_samples,
            gradient: self.gradient,
            model_version: self.model_version,
            self_distance: self.self_distance,
        })
    }

    fn from_msgpack(bytes: &[u8]) -> Result<Self, DecodeError> {
        let wire: QueryRequestIn = decode(bytes)?;
        let defaults = QueryRequest::new(vec![]);
        Ok(QueryRequest {
            configurations: wire.configurations.0,
            mode: wire.mode,
            confidence: wire.confidence.unwrap_or(defaults.confidence),
            threshold: wire.threshold,
            oracle_samples: wire.oracle_samples.unwrap_or(defaults.oracle_samples),
            gradient: wire.gradient,
            model_version: wire.model_version,
            self_distance: wire.self_distance,
        })
    }
}

#[derive(Serialize)]
struct QueryAnswerOut<'a> {
    model_version: u64,
    distance: Vector<'a>,
    std: Vector<'a>,
    lower_bound: Vector<'a>,
    source: &'a [Source],
    #[serde(skip_serializing_if = "Option::is_none")]
    gradient: Option<Matrix<'a>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    lower_bound_gradient: Option<Matrix<'a>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    self_distance: Option<Vector<'a>>,
}

/// Unknown keys are ignored (a later service may answer more).
#[derive(Deserialize)]
struct QueryAnswerIn {
    model_version: u64,
    distance: Column,
    std: Column,
    lower_bound: Column,
    source: Vec<Source>,
    #[serde(default)]
    gradient: Option<Rows>,
    #[serde(default)]
    lower_bound_gradient: Option<Rows>,
    #[serde(default)]
    self_distance: Option<Column>,
}

impl Binary for QueryAnswer {
    fn to_msgpack(&self) -> Result<Vec<u8>, EncodeError> {
        encode(&QueryAnswerOut {
            model_version: self.model_version,
            distance: Vector(&self.distance),
            std: Vector(&self.std),
            lower_bound: Vector(&self.lower_bound),
            source: &self.source,
            gradient: self.gradient.as_deref().map(Matrix),
            lower_bound_gradient: self.lower_bound_gradient.as_deref().map(Matrix),
            self_distance: self.self_distance.as_deref().map(Vector),
        })
    }

    fn from_msgpack(bytes: &[u8]) -> Result<Self, DecodeError> {
        let wire: QueryAnswerIn = decode(bytes)?;
        Ok(QueryAnswer {
            model_version: wire.model_version,
            distance: wire.distance.0,
            std: wire.std.0,
            lower_bound: wire.lower_bound.0,
            source: wire.source,
            gradient: wire.gradient.map(|r| r.0),
            lower_bound_gradient: wire.lower_bound_gradient.map(|r| r.0),
            self_distance: wire.self_distance.map(|c| c.0),
        })
    }
}

#[derive(Serialize)]
struct SamplesRequestOut<'a> {
    configurations: Matrix<'a>,
    distances: Vector<'a>,
    refit: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SamplesRequestIn {
    configurations: Rows,
    distances: Column,
    #[serde(default)]
    refit: bool,
}

impl Binary for SamplesRequest {
    fn to_msgpack(&self) -> Result<Vec<u8>, EncodeError> {
        encode(&SamplesRequestOut {
            configurations: Matrix(&self.configurations),
            distances: Vector(&self.distances),
            refit: self.refit,
        })
    }

    fn from_msgpack(bytes: &[u8]) -> Result<Self, DecodeError> {
        let wire: SamplesRequestIn = decode(bytes)?;
        Ok(SamplesRequest {
            configurations: wire.configurations.0,
            distances: wire.distances.0,
            refit: wire.refit,
        })
    }
}

/// The JSON answer's structure, in msgpack (no tensors: the state holds no batch).
impl Binary for EnvironmentState {
    fn to_msgpack(&self) -> Result<Vec<u8>, EncodeError> {
        encode(self)
    }

    fn from_msgpack(bytes: &[u8]) -> Result<Self, DecodeError> {
        decode(bytes)
    }
}

#[cfg(test)]
mod tests;
