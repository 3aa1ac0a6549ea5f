//! Episode wrapper: world + laydown + seeded resets (in progress).
