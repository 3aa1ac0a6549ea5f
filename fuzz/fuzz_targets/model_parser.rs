//! Arbitrary bytes into the model parser: it may reject them, never panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(model) = runtime::model::Model::new_checked(data) {
        // A model that validates must be usable without panics.
        let _ = model.tensors().count();
        let s0 = [0.0f32; runtime::spec::MAX_EGO];
        let _ = runtime::agent::Agent::new(&model, 0, &s0[..model.spec().ego_dim as usize]);
    }
});
