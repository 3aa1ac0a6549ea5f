//! Workspace integration tests live in `tests/tests/` (`shipped_model_swarm.rs`: the shipped
//! model through runtime, radio and world together).
