//! The processing pipeline (ARCHITECTURE.md "The pipeline", issue 7): the stages as pure
//! functions of their inputs ([`stages`]; the pose of a pair is [`crate::refine::pair`]),
//! the messages between them ([`messages`]) in their wire format ([`wire`]),
//! the channels that carry them ([`transport`]: iceoryx2 or in-process) and the runner
//! that joins them ([`graph`]). The same code runs in `process`, `live`, `stage`, the
//! tests and the benchmarks.

pub mod graph;
pub mod messages;
pub mod monitor;
pub mod stages;
pub mod transport;
pub mod wire;
