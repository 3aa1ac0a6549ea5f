//! C API over the COP runtime: the functions declared in `codegen/c/cop.h` (written next to a
//! model header by `cop-codegen c`), built as a `staticlib` for the host and for embedded
//! targets (`cargo build --manifest-path firmware/Cargo.toml -p cop-capi --release
//! [--target thumbv7em-none-eabihf]`).
//!
//! No heap: the C caller owns the storage of the model view and of each agent
//! (`cop_model`, `cop_agent`, 16-aligned byte arrays of `COP_MODEL_STORAGE_BYTES` and
//! `COP_AGENT_STORAGE_BYTES`); this library writes the Rust `Model` and `Agent` into them
//! behind a tag word that tells an initialized object from garbage. The lifetimes the Rust
//! types carry (agent borrows model, model borrows the bytes) become the caller's duty,
//! stated in `cop.h`.
#![no_std]
#![deny(missing_docs)]

#[cfg(not(target_os = "none"))]
extern crate std;

use core::ffi::c_char;
use core::mem::{align_of, size_of};

use runtime::agent::{Agent, Inbox, Payload, Received};
use runtime::model::{Model, MAX_TENSOR_COUNT};
use runtime::model_static;
use runtime::spec::MAX_ACTIONS;

/// `COP_MODEL_STORAGE_BYTES` of `cop.h`.
pub const MODEL_STORAGE_BYTES: usize = 4096;
/// `COP_AGENT_STORAGE_BYTES` of `cop.h`.
pub const AGENT_STORAGE_BYTES: usize = 8192;
/// `COP_OK`.
pub const COP_OK: i32 = 0;
/// `COP_ERR_ARG`.
pub const COP_ERR_ARG: i32 = -1;
/// `COP_ERR_MODEL`.
pub const COP_ERR_MODEL: i32 = -2;
/// `COP_ERR_AGENT`.
pub const COP_ERR_AGENT: i32 = -3;

const MODEL_TAG: u32 = 0x434F_504D; // "COPM"
const AGENT_TAG: u32 = 0x434F_5041; // "COPA"

#[repr(C)]
struct ModelSlot {
    tag: u32,
    model: Model<'static>,
}

#[repr(C)]
struct AgentSlot {
    tag: u32,
    agent: Agent<'static, 'static>,
}

const _: () = assert!(size_of::<ModelSlot>() <= MODEL_STORAGE_BYTES);
const _: () = assert!(size_of::<AgentSlot>() <= AGENT_STORAGE_BYTES);
const _: () = assert!(align_of::<ModelSlot>() <= 16 && align_of::<AgentSlot>() <= 16);

/// The C `cop_tensor`.
#[repr(C)]
pub struct CopTensor {
    /// Payload.
    pub data: *const u8,
    /// Payload bytes.
    pub len: u32,
}

/// The C `cop_message`.
#[repr(C)]
pub struct CopMessage {
    /// Sender's agent index.
    pub sender: u8,
    /// Age in steps.
    pub age: u8,
    /// Payload bytes.
    pub len: u8,
    /// Payload.
    pub payload: *const u8,
}

/// Writes `msg` NUL-terminated into `err[..cap]` (truncated to fit).
fn write_err(err: *mut c_char, cap: usize, msg: impl core::fmt::Display) {
    struct Buf<'b>(&'b mut [u8], usize);
    impl core::fmt::Write for Buf<'_> {
        fn write_str(&mut self, s: &str) -> core::fmt::Result {
            for &b in s.as_bytes() {
                if self.1 + 1 < self.0.len() {
                    self.0[self.1] = b;
                    self.1 += 1;
                }
            }
            Ok(())
        }
    }
    if err.is_null() || cap == 0 {
        return;
    }
    // SAFETY: the caller passes `cap` writable bytes at `err` (cop.h).
    let buf = unsafe { core::slice::from_raw_parts_mut(err as *mut u8, cap) };
    let mut w = Buf(buf, 0);
    let _ = core::fmt::write(&mut w, format_args!("{msg}"));
    let end = w.1;
    w.0[end] = 0;
}

/// # Safety
/// `ptr` is null or valid for `len` reads for the chosen lifetime.
unsafe fn slice<'x, T>(ptr: *const T, len: usize) -> Option<&'x [T]> {
    if len == 0 {
        return Some(&[]);
    }
    if ptr.is_null() || !(ptr as usize).is_multiple_of(align_of::<T>()) {
        return None;
    }
    // SAFETY: non-null and aligned; the caller guarantees `len` valid elements.
    Some(unsafe { core::slice::from_raw_parts(ptr, len) })
}

/// # Safety
/// `storage` is null or points to `COP_MODEL_STORAGE_BYTES` writable, 16-aligned bytes.
unsafe fn put_model(storage: *mut u8, model: Model<'static>) -> i32 {
    if storage.is_null() || !(storage as usize).is_multiple_of(16) {
        return COP_ERR_ARG;
    }
    // SAFETY: checked non-null and aligned; the storage is large enough (const assert above).
    unsafe {
        (storage as *mut ModelSlot).write(ModelSlot {
            tag: MODEL_TAG,
            model,
        })
    };
    COP_OK
}

/// # Safety
/// `storage` is null or points to a `cop_model`.
unsafe fn get_model(storage: *const u8) -> Option<&'static Model<'static>> {
    if storage.is_null() || !(storage as usize).is_multiple_of(16) {
        return None;
    }
    let slot = storage as *const ModelSlot;
    // SAFETY: aligned and inside the caller's storage; the tag word is plain data.
    if unsafe { (*slot).tag } != MODEL_TAG {
        return None;
    }
    // SAFETY: the tag says `cop_model_from_*` wrote a model here; cop.h requires it to stay.
    Some(unsafe { &(*slot).model })
}

/// # Safety
/// `storage` is null or points to a `cop_agent`.
unsafe fn get_agent<'x>(storage: *mut u8) -> Option<&'x mut Agent<'static, 'static>> {
    if storage.is_null() || !(storage as usize).is_multiple_of(16) {
        return None;
    }
    let slot = storage as *mut AgentSlot;
    // SAFETY: aligned and inside the caller's storage; the tag word is plain data.
    if unsafe { (*slot).tag } != AGENT_TAG {
        return None;
    }
    // SAFETY: the tag says `cop_agent_new` wrote an agent here.
    Some(unsafe { &mut (*slot).agent })
}

/// `cop_model_from_file`.
///
/// # Safety
/// As documented in `cop.h`: valid pointers and lengths, the file outlives the model.
#[no_mangle]
pub unsafe extern "C" fn cop_model_from_file(
    model: *mut u8,
    file: *const u8,
    len: usize,
    err: *mut c_char,
    err_cap: usize,
) -> i32 {
    // SAFETY: caller contract.
    let Some(bytes) = (unsafe { slice(file, len) }) else {
        return COP_ERR_ARG;
    };
    match Model::new_checked(bytes) {
        // SAFETY: caller contract on `model`.
        Ok(m) => unsafe { put_model(model, m) },
        Err(e) => {
            write_err(err, err_cap, e);
            COP_ERR_MODEL
        }
    }
}

/// `cop_model_from_parts`.
///
/// # Safety
/// As documented in `cop.h`: valid pointers and lengths, the tensors outlive the model.
#[no_mangle]
pub unsafe extern "C" fn cop_model_from_parts(
    model: *mut u8,
    spec: *const u8,
    spec_len: usize,
    tensors: *const CopTensor,
    count: usize,
    err: *mut c_char,
    err_cap: usize,
) -> i32 {
    if count > MAX_TENSOR_COUNT {
        write_err(err, err_cap, "wrong tensor count");
        return COP_ERR_ARG;
    }
    // SAFETY: caller contract.
    let (Some(spec_bytes), Some(table)) = (unsafe { slice(spec, spec_len) }, unsafe {
        slice(tensors, count)
    }) else {
        return COP_ERR_ARG;
    };
    // The spec's scheme fixes the count; `from_parts` refuses any other.
    let mut parts: [&'static [u8]; MAX_TENSOR_COUNT] = [&[]; MAX_TENSOR_COUNT];
    for (p, t) in parts.iter_mut().zip(table) {
        // SAFETY: caller contract: `len` bytes at `data`.
        match unsafe { slice(t.data, t.len as usize) } {
            Some(s) => *p = s,
            None => return COP_ERR_ARG,
        }
    }
    let built = model_static::decode_spec(spec_bytes)
        .and_then(|spec| model_static::from_parts(spec, &parts[..count]));
    match built {
        // SAFETY: caller contract on `model`.
        Ok(m) => unsafe { put_model(model, m) },
        Err(e) => {
            write_err(err, err_cap, e);
            COP_ERR_MODEL
        }
    }
}

/// `cop_agent_new`.
///
/// # Safety
/// As documented in `cop.h`.
#[no_mangle]
pub unsafe extern "C" fn cop_agent_new(
    agent: *mut u8,
    model: *const u8,
    index: u32,
    ego_s0: *const f32,
    ego_len: usize,
) -> i32 {
    // SAFETY: caller contract.
    let (Some(m), Some(s0)) = (unsafe { get_model(model) }, unsafe {
        slice(ego_s0, ego_len)
    }) else {
        return COP_ERR_ARG;
    };
    if agent.is_null() || !(agent as usize).is_multiple_of(16) {
        return COP_ERR_ARG;
    }
    match Agent::new(m, index as usize, s0) {
        Ok(a) => {
            // SAFETY: checked non-null and aligned; large enough (const assert above).
            unsafe {
                (agent as *mut AgentSlot).write(AgentSlot {
                    tag: AGENT_TAG,
                    agent: a,
                })
            };
            COP_OK
        }
        Err(_) => COP_ERR_AGENT,
    }
}

/// `cop_agent_step`.
///
/// # Safety
/// As documented in `cop.h`.
#[no_mangle]
pub unsafe extern "C" fn cop_agent_step(
    agent: *mut u8,
    obs: *const f32,
    obs_len: usize,
    avail: *const u8,
    n_actions: usize,
    inbox: *const CopMessage,
    n_inbox: usize,
    action: *mut u8,
    payload: *mut u8,
    payload_cap: usize,
) -> i32 {
    // SAFETY: caller contract.
    let (Some(a), Some(obs), Some(avail_b), Some(msgs)) = (
        unsafe { get_agent(agent) },
        unsafe { slice(obs, obs_len) },
        unsafe { slice(avail, n_actions) },
        unsafe { slice(inbox, n_inbox) },
    ) else {
        return COP_ERR_ARG;
    };
    if action.is_null() || payload.is_null() || n_actions > MAX_ACTIONS {
        return COP_ERR_ARG;
    }
    let mut mask = [false; MAX_ACTIONS];
    for (m, &b) in mask.iter_mut().zip(avail_b) {
        *m = b != 0;
    }
    let mut ib = Inbox::new();
    for msg in msgs {
        // SAFETY: caller contract: `len` bytes at `payload`.
        let Some(p) = (unsafe { slice(msg.payload, msg.len as usize) }) else {
            return COP_ERR_ARG;
        };
        // Over-long payloads and a full inbox are the agent's "malformed message" case:
        // dropped, never an error.
        let Ok(p) = Payload::from_slice(p) else {
            continue;
        };
        let _ = ib.push(Received {
            sender: msg.sender,
            age: msg.age,
            payload: p,
        });
    }
    match a.step(obs, &mask[..n_actions], &ib) {
        Ok(st) => {
            if st.payload.len() > payload_cap {
                return COP_ERR_ARG;
            }
            // SAFETY: non-null, `payload_cap` writable bytes (caller contract), one byte at
            // `action`.
            unsafe {
                core::ptr::copy_nonoverlapping(st.payload.as_ptr(), payload, st.payload.len());
                *action = st.action;
            }
            COP_OK
        }
        Err(_) => COP_ERR_AGENT,
    }
}

/// `cop_agent_q_values`.
///
/// # Safety
/// As documented in `cop.h`.
#[no_mangle]
pub unsafe extern "C" fn cop_agent_q_values(agent: *const u8, out: *mut f32, cap: usize) -> usize {
    if agent.is_null() || !(agent as usize).is_multiple_of(16) {
        return 0;
    }
    let slot = agent as *const AgentSlot;
    // SAFETY: aligned and inside the caller's `cop_agent`; the tag word is plain data.
    if unsafe { (*slot).tag } != AGENT_TAG {
        return 0;
    }
    // SAFETY: the tag says `cop_agent_new` wrote an agent here.
    let a = unsafe { &(*slot).agent };
    if out.is_null() {
        return 0;
    }
    let q = a.q_values();
    let n = q.len().min(cap);
    // SAFETY: `cap` writable floats at `out` (caller contract), n <= cap.
    unsafe { core::ptr::copy_nonoverlapping(q.as_ptr(), out, n) };
    n
}

/// `cop_model_size`.
#[no_mangle]
pub extern "C" fn cop_model_size() -> usize {
    size_of::<ModelSlot>()
}

/// `cop_agent_size`.
#[no_mangle]
pub extern "C" fn cop_agent_size() -> usize {
    size_of::<AgentSlot>()
}

#[cfg(target_os = "none")]
#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    loop {
        core::hint::spin_loop();
    }
}
