/* cop.h: C API of the COP runtime, implemented by the `cop-capi` static library
 * (firmware/capi; `cargo build --manifest-path firmware/Cargo.toml -p cop-capi --release
 * [--target thumbv7em-none-eabihf]`). Written by `cop-codegen c` next to the model header.
 *
 * No heap: the caller owns the storage of every object (cop_model, cop_agent) and keeps it,
 * and the model's bytes or tensors, alive and in place while it is used; an agent borrows its
 * model, so the model must not move or change while any of its agents exists. Everything is
 * single-threaded. Little-endian targets only (the tensors are little-endian).
 *
 * Return values: COP_OK (0) or a negative COP_ERR_* code. Functions that can reject a model
 * also write its reason as a NUL-terminated message into `err` (when `err_cap > 0`). */
#ifndef COP_H
#define COP_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/** Most tensors of a model (canonical order of docs/FORMAT.md; the scheme fixes a model's count:
 *  45 for Int8V1, 43 for Int8V2, COP_MODEL_TENSOR_COUNT in a generated header). */
#define COP_TENSOR_COUNT 45
/** Longest message payload in bytes. */
#define COP_MAX_MSG_BYTES 32
/** Most actions of a model. */
#define COP_MAX_ACTIONS 32
/** Storage of a model view; at least size_of::<Model>() on every supported target. */
#define COP_MODEL_STORAGE_BYTES 4096
/** Storage of one agent; at least size_of::<Agent>() on every supported target. */
#define COP_AGENT_STORAGE_BYTES 8192

#if defined(__cplusplus)
#define COP_ALIGN16 alignas(16)
#else
#define COP_ALIGN16 _Alignas(16)
#endif

#define COP_OK 0
/** A null pointer, a wrong count or length, or storage that was never initialized. */
#define COP_ERR_ARG (-1)
/** The model was rejected (see `err`). */
#define COP_ERR_MODEL (-2)
/** The agent rejected the call (wrong index or length, no available action). */
#define COP_ERR_AGENT (-3)

/** A model view (opaque storage). */
typedef struct cop_model {
  COP_ALIGN16 unsigned char storage[COP_MODEL_STORAGE_BYTES];
} cop_model;

/** One agent: its whole state (opaque storage). */
typedef struct cop_agent {
  COP_ALIGN16 unsigned char storage[COP_AGENT_STORAGE_BYTES];
} cop_agent;

/** One tensor: its little-endian payload (int8_t, int32_t or float elements). */
typedef struct cop_tensor {
  const void *data;
  uint32_t len; /* bytes */
} cop_tensor;

/** One received message. */
typedef struct cop_message {
  uint8_t sender;         /* sender's agent index */
  uint8_t age;            /* steps since it was sent (informational) */
  uint8_t len;            /* payload bytes (the model's msg_bytes, else it is dropped) */
  const uint8_t *payload;
} cop_message;

/** Validates a whole model file (header, CRC, spec, table, values) into `model`. */
int32_t cop_model_from_file(cop_model *model, const uint8_t *file, size_t len, char *err,
                            size_t err_cap);

/** Builds `model` from a spec section (postcard bytes) and its tensors (COP_MODEL_TENSOR_COUNT), as the
 *  generated model header provides them (`cop_model_spec`, `cop_model_tensors`). Checks the
 *  spec, every tensor's length and the value rules; there is no file, header or CRC. */
int32_t cop_model_from_parts(cop_model *model, const uint8_t *spec, size_t spec_len,
                             const cop_tensor *tensors, size_t count, char *err,
                             size_t err_cap);

/** A fresh agent `index` of `model` at episode start, from its egocentric initial state. */
int32_t cop_agent_new(cop_agent *agent, const cop_model *model, uint32_t index,
                      const float *ego_s0, size_t ego_len);

/** One step: observation, available actions (0 or 1 each), inbox. Writes the greedy action
 *  and the outgoing payload (msg_bytes bytes; `payload_cap` must be at least that). */
int32_t cop_agent_step(cop_agent *agent, const float *obs, size_t obs_len,
                       const uint8_t *avail, size_t n_actions, const cop_message *inbox,
                       size_t n_inbox, uint8_t *action, uint8_t *payload, size_t payload_cap);

/** Copies the last step's Q-values (n_actions floats, at most `cap`); returns how many. */
size_t cop_agent_q_values(const cop_agent *agent, float *out, size_t cap);

/** Bytes of the Rust model view and agent on this target (<= the storage sizes above). */
size_t cop_model_size(void);
size_t cop_agent_size(void);

#ifdef __cplusplus
}
#endif

#endif /* COP_H */
