//! stride's pure domain: no async runtime, no network, no clock.
//!
//! Layout:
//! - [`render`]: draws a scene snapshot (plain world-space data) into a 600 × 400 RGB frame.

pub mod render;
