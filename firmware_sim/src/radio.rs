//! Radio-range emulator (in progress).
