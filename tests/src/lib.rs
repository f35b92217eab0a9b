//! Whole-system tests for stride; the tests live in `tests/tests/` and drive the real `stride`
//! binary.
