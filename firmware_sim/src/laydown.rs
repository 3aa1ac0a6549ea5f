//! Laydowns: initial-state distributions as data files (in progress).
