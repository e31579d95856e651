//! The library's own tests, which need no env server: pinned numerics, planners, kinematics,
//! the golden vectors, learning on small problems, pretraining and the reports.
//!
//! One test target in several files: each integration-test binary links the whole zenoh and
//! candle stack again, so one binary instead of ten saves most of their build time in `make test`.
//! `cargo test --release --test library numerics::` runs one file's tests.

mod absorbing;
mod common;
mod fast_plan;
mod golden;
mod kinematics;
mod layer_norm;
mod learning;
mod numerics;
mod pretrain;
mod psi_unroll;
mod report;
