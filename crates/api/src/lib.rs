//! # clearance-api
//!
//! The HTTP/JSON contract of the `clearance` service as Rust types, shared by the server and
//! its clients so that both sides speak exactly one language:
//!
//! - [`names`]: the environment-name rule;
//! - [`spec`]: the environment spec of `PUT /v1/environments/{name}` and its validation into
//!   the core's robot among its obstacles; [`spatial`]: its v1.2 parts, a robot from URDF and
//!   obstacles in 3D;
//! - [`query`]: query requests and their columnar answers, uploaded samples;
//! - [`state`]: an environment's state as every read and write answers it;
//! - [`error`]: the JSON error body `{"error": {"code", "message"}}` and every code with its
//!   HTTP status ([`ErrorCode`](error::ErrorCode));
//! - [`binary`]: the msgpack form of query and samples bodies (float64 arrays as `bin`);
//! - [`limits`]: bounds on what decoding a body may allocate.
//!
//! With the default `client` feature, [`client`] is a blocking HTTP client of the service and
//! [`HttpDistanceModel`](client::HttpDistanceModel) a running service as a planning
//! [`DistanceModel`](clearance_core::planning::DistanceModel). Without the feature the crate
//! is the wire types alone (no HTTP stack).
//!
//! ```
//! use clearance_api::query::{QueryMode, QueryRequest};
//!
//! let request = QueryRequest::new(vec![vec![0.1, 0.2]]).mode(QueryMode::Hybrid).threshold(0.2);
//! let json = serde_json::to_value(&request).unwrap();
//! assert_eq!(json["mode"], "hybrid");
//! assert_eq!(json["confidence"], 0.95);
//! ```
#![warn(missing_docs)]

pub mod binary;
#[cfg(feature = "client")]
pub mod client;
pub mod error;
pub mod limits;
pub mod names;
pub mod query;
pub mod spatial;
pub mod spec;
pub mod state;
