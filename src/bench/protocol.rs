//! The paper's accuracy protocol on one environment (being built).
