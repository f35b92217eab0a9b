//! stride's pure domain: no async runtime, no network, no clock.
