//! The processing stages (DESIGN.md "The pipeline"): each a pure function of its inputs,
//! so the same code runs in `process`, in tests and in benchmarks.

pub mod pair;
