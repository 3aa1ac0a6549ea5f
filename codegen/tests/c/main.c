/* C check of the COP C API: runs every agent of the model in cop_model.h for STEPS steps on
 * inputs from a 64-bit LCG (the Rust test draws the same ones), once over the header's
 * static tensors (cop_model_from_parts) and once over the model file given as argv[1]
 * (cop_model_from_file), printing one line per agent step: model, step, agent, action,
 * payload hex, Q-value bits. Then checks that a corrupted file is rejected with a message. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cop_model.h"

static uint64_t lcg;

static uint32_t next_u32(void) {
  lcg = lcg * 6364136223846793005ULL + 1442695040888963407ULL;
  return (uint32_t)(lcg >> 32);
}

static float next_f32(void) {
  return (float)(next_u32() >> 8) * (1.0f / 16777216.0f) * 2.0f - 1.0f;
}

static cop_model models[2];
static cop_agent agents[COP_N_AGENTS];

static int run(int which, uint64_t seed, int steps) {
  const cop_model *m = &models[which];
  uint8_t last[COP_N_AGENTS][COP_MSG_BYTES];
  uint8_t next[COP_N_AGENTS][COP_MSG_BYTES];
  lcg = seed;
  for (uint32_t i = 0; i < COP_N_AGENTS; i++) {
    float s0[COP_EGO_DIM];
    for (int k = 0; k < (int)COP_EGO_DIM; k++) s0[k] = next_f32();
    if (cop_agent_new(&agents[i], m, i, s0, COP_EGO_DIM) != COP_OK) return 1;
  }
  for (int t = 0; t < steps; t++) {
    for (uint32_t i = 0; i < COP_N_AGENTS; i++) {
      float obs[COP_OBS_DIM];
      uint8_t avail[COP_N_ACTIONS];
      cop_message inbox[COP_N_AGENTS];
      size_t n = 0;
      for (int k = 0; k < (int)COP_OBS_DIM; k++) obs[k] = (next_u32() % 4 == 0) ? 0.0f : next_f32();
      for (int k = 0; k < (int)COP_N_ACTIONS; k++) avail[k] = (k == 0) || (next_u32() % 3 != 0);
      for (uint32_t j = 0; j < COP_N_AGENTS; j++) {
        if (j == i || t == 0 || next_u32() % 5 == 0) continue;
        inbox[n].sender = (uint8_t)j;
        inbox[n].age = 1;
        inbox[n].len = COP_MSG_BYTES;
        inbox[n].payload = last[j];
        n++;
      }
      uint8_t action = 0xFF;
      if (cop_agent_step(&agents[i], obs, COP_OBS_DIM, avail, COP_N_ACTIONS, inbox, n, &action,
                         next[i], sizeof next[i]) != COP_OK)
        return 1;
      float q[COP_N_ACTIONS];
      if (cop_agent_q_values(&agents[i], q, COP_N_ACTIONS) != COP_N_ACTIONS) return 1;
      printf("%d %d %u %u ", which, t, (unsigned)i, (unsigned)action);
      for (int k = 0; k < (int)COP_MSG_BYTES; k++) printf("%02x", next[i][k]);
      for (int k = 0; k < (int)COP_N_ACTIONS; k++) {
        uint32_t bits;
        memcpy(&bits, &q[k], 4);
        printf(" %08x", (unsigned)bits);
      }
      printf("\n");
    }
    memcpy(last, next, sizeof last);
  }
  return 0;
}

int main(int argc, char **argv) {
  char err[160];
  if (argc < 4) return 2;
  if (cop_model_size() > sizeof(cop_model) || cop_agent_size() > sizeof(cop_agent)) return 3;
  if (cop_model_from_parts(&models[0], cop_model_spec, sizeof cop_model_spec, cop_model_tensors,
                           COP_MODEL_TENSOR_COUNT, err, sizeof err) != COP_OK) {
    fprintf(stderr, "from_parts: %s\n", err);
    return 4;
  }
  FILE *f = fopen(argv[1], "rb");
  if (!f) return 5;
  static uint8_t file[COP_MODEL_FILE_BYTES];
  if (fread(file, 1, sizeof file, f) != sizeof file) return 6;
  fclose(f);
  if (cop_model_from_file(&models[1], file, sizeof file, err, sizeof err) != COP_OK) {
    fprintf(stderr, "from_file: %s\n", err);
    return 7;
  }
  uint64_t seed = strtoull(argv[2], NULL, 10);
  int steps = atoi(argv[3]);
  if (run(0, seed, steps) || run(1, seed, steps)) return 8;
  /* A corrupted copy is rejected with the parser's message. */
  static cop_model bad;
  file[100] ^= 1;
  int rc = cop_model_from_file(&bad, file, sizeof file, err, sizeof err);
  printf("corrupt %d %s\n", rc, err);
  /* Using storage that was never initialized is an argument error, not a crash. */
  static cop_agent never;
  float q[COP_N_ACTIONS];
  printf("uninit %u\n", (unsigned)cop_agent_q_values(&never, q, COP_N_ACTIONS));
  return 0;
}
