//! Path planning over a distance model (placeholder until planning lands).

pub mod cli;
