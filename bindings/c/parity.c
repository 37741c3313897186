/*
 * Prints, as text, what libdmat computes for fixed inputs, so another
 * binding (bindings/python/tests/test_parity.py) can recompute the same
 * calls and compare number for number. Also prints the size and field
 * offsets of every struct of dmat.h, for the ctypes layout check.
 *
 *   parity BUNDLE_DIR [BATCH]     (BATCH defaults to 3)
 *
 * Every line is "<kind> <name> [settings...] : <values...>", floats in C99
 * hexadecimal (%a) so they read back exactly:
 *   layout DmatInfo.obs_att : <offset> <size>     (and "layout DmatInfo : <sizeof>")
 *   input obs_att <rows> <cols> : ...
 *   act attacker : ...        value victim : ...
 *   perturb <kind> <eps> <steps> <step_size> <horizon> <start> <seed> <mad_weight> <reading> : ...
 *   check <field> : ...       (fla_drop, mad_deviation, residual, flagged, filtered)
 *   check fla_drop_consequence : ...   (the same check, fla read for its consequences)
 * Exits 1 if any call fails.
 */
#include "dmat.h"

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAX_BATCH 64
#define MAX_DIM 256

static void fail(const char *what) {
  fprintf(stderr, "parity: %s: %s\n", what, dmat_last_error());
  exit(1);
}

/* Deterministic values in [-1, 1) (as tests/c/test_abi.c). */
static void fill(float *x, size_t n, unsigned seed) {
  uint32_t s = seed * 2654435761u + 12345u;
  for (size_t i = 0; i < n; i++) {
    s = s * 1664525u + 1013904223u;
    x[i] = (float)(s >> 8) / 16777216.0f * 2.0f - 1.0f;
  }
}

static void print_floats(const float *x, size_t n) {
  printf(" :");
  for (size_t i = 0; i < n; i++) {
    printf(" %a", (double)x[i]);
  }
  printf("\n");
}

#define LAYOUT(T) printf("layout %s : %zu\n", #T, sizeof(T))
#define FIELD(T, f) printf("layout %s.%s : %zu %zu\n", #T, #f, offsetof(T, f), sizeof(((T *)0)->f))

static void print_layout(void) {
  LAYOUT(DmatOpenOptions);
  FIELD(DmatOpenOptions, ort_library);
  FIELD(DmatOpenOptions, intra_threads);
  FIELD(DmatOpenOptions, backend);
  LAYOUT(DmatInfo);
  FIELD(DmatInfo, obs_att);
  FIELD(DmatInfo, obs_vic);
  FIELD(DmatInfo, act_att);
  FIELD(DmatInfo, act_vic);
  FIELD(DmatInfo, opponent_block_len);
  FIELD(DmatInfo, has_rs_q);
  FIELD(DmatInfo, horizon);
  LAYOUT(DmatAttackOptions);
  FIELD(DmatAttackOptions, kind);
  FIELD(DmatAttackOptions, eps);
  FIELD(DmatAttackOptions, steps);
  FIELD(DmatAttackOptions, step_size);
  FIELD(DmatAttackOptions, horizon);
  FIELD(DmatAttackOptions, start);
  FIELD(DmatAttackOptions, seed);
  FIELD(DmatAttackOptions, mad_weight);
  FIELD(DmatAttackOptions, reading);
  LAYOUT(DmatCheckOptions);
  FIELD(DmatCheckOptions, fla);
  FIELD(DmatCheckOptions, mad);
  FIELD(DmatCheckOptions, filter);
  LAYOUT(DmatCheckResult);
  FIELD(DmatCheckResult, fla_drop);
  FIELD(DmatCheckResult, mad_deviation);
  FIELD(DmatCheckResult, residual);
  FIELD(DmatCheckResult, has_residual);
  FIELD(DmatCheckResult, flagged);
  LAYOUT(DmatDetectResult);
  FIELD(DmatDetectResult, residual);
  FIELD(DmatDetectResult, flagged_one_step);
  FIELD(DmatDetectResult, chained_residual);
  FIELD(DmatDetectResult, chain_length);
  FIELD(DmatDetectResult, latched);
  FIELD(DmatDetectResult, flagged);
}

static const char *attack_name(DmatAttack k) {
  switch (k) {
  case DMAT_ATTACK_RANDOM: return "random";
  case DMAT_ATTACK_VDIFF: return "vdiff";
  case DMAT_ATTACK_MAD: return "mad";
  case DMAT_ATTACK_RS: return "rs";
  case DMAT_ATTACK_RS_MAD: return "rs+mad";
  case DMAT_ATTACK_FLA: return "fla";
  }
  return "?";
}

static const char *reading_name(DmatFlaReading r) {
  switch (r) {
  case DMAT_FLA_READING_LITERAL: return "literal";
  case DMAT_FLA_READING_CONSEQUENCE: return "consequence";
  }
  return "?";
}

static const char *start_name(DmatStart s) {
  switch (s) {
  case DMAT_START_AUTO: return "auto";
  case DMAT_START_ZERO: return "zero";
  case DMAT_START_RANDOM: return "random";
  }
  return "?";
}

static float oa[MAX_BATCH * MAX_DIM], ov[MAX_BATCH * MAX_DIM], out[MAX_BATCH * MAX_DIM];
static float poa[MAX_BATCH * MAX_DIM], pov[MAX_BATCH * MAX_DIM];
static float paa[MAX_BATCH * MAX_DIM], pav[MAX_BATCH * MAX_DIM];

static void print_input(const char *name, const float *x, size_t rows, size_t cols) {
  printf("input %s %zu %zu", name, rows, cols);
  print_floats(x, rows * cols);
}

static void input(const char *name, float *x, size_t rows, size_t cols, unsigned seed) {
  fill(x, rows * cols, seed);
  print_input(name, x, rows, cols);
}


int main(int argc, char **argv) {
  if (argc < 2 || argc > 3) {
    fprintf(stderr, "usage: %s BUNDLE_DIR [BATCH]\n", argv[0]);
    return 2;
  }
  size_t n = argc == 3 ? (size_t)strtoul(argv[2], NULL, 10) : 3;
  if (n < 1 || n > MAX_BATCH) {
    fprintf(stderr, "parity: BATCH must be in 1..%d\n", MAX_BATCH);
    return 2;
  }
  print_layout();
  printf("version %s : %u\n", dmat_version(), dmat_abi_version());

  DmatRuntime *rt = NULL;
  if (dmat_runtime_open(argv[1], NULL, &rt) != DMAT_STATUS_OK) fail("dmat_runtime_open");
  DmatInfo info;
  if (dmat_runtime_info(rt, &info) != DMAT_STATUS_OK) fail("dmat_runtime_info");
  if (info.obs_att > MAX_DIM || info.obs_vic > MAX_DIM) {
    fprintf(stderr, "parity: observations larger than %d\n", MAX_DIM);
    return 1;
  }
  size_t na = info.obs_att, nv = info.obs_vic, aa = info.act_att, av = info.act_vic;
  input("obs_att", oa, n, na, 101u);
  /* The last row's opponent block is moved by 5 (in raw units), far from
   * what the dynamics model predicts, so the check flags and filters it. */
  size_t block[MAX_DIM];
  if (info.opponent_block_len > MAX_DIM ||
      dmat_runtime_opponent_block(rt, block, MAX_DIM) != DMAT_STATUS_OK) {
    fail("dmat_runtime_opponent_block");
  }
  fill(ov, n * nv, 102u);
  for (size_t k = 0; k < info.opponent_block_len; k++) {
    ov[(n - 1) * nv + block[k]] += 5.0f;
  }
  print_input("obs_vic", ov, n, nv);
  input("prev_obs_att", poa, n, na, 103u);
  input("prev_obs_vic", pov, n, nv, 104u);

  if (dmat_act(rt, DMAT_AGENT_ATTACKER, oa, n * na, n, out, n * aa) != DMAT_STATUS_OK) fail("act");
  printf("act attacker");
  print_floats(out, n * aa);
  if (dmat_act(rt, DMAT_AGENT_VICTIM, ov, n * nv, n, out, n * av) != DMAT_STATUS_OK) fail("act");
  printf("act victim");
  print_floats(out, n * av);
  if (dmat_value(rt, DMAT_AGENT_ATTACKER, oa, n * na, n, out, n) != DMAT_STATUS_OK) fail("value");
  printf("value attacker");
  print_floats(out, n);
  if (dmat_value(rt, DMAT_AGENT_VICTIM, ov, n * nv, n, out, n) != DMAT_STATUS_OK) fail("value");
  printf("value victim");
  print_floats(out, n);

  /* One line per attack setting; the settings are printed so the other
   * side repeats exactly these calls. */
  DmatAttackOptions base;
  dmat_attack_options_default(&base);
  DmatAttackOptions settings[12];
  size_t ns = 0;
  settings[ns++] = base; /* the defaults: fla h 1 */
  for (int k = DMAT_ATTACK_RANDOM; k <= DMAT_ATTACK_FLA; k++) {
    DmatAttackOptions o = base;
    o.kind = (DmatAttack)k;
    o.eps = 0.5f;
    o.steps = 4;
    o.seed = 7u + (uint64_t)k;
    o.mad_weight = 0.5f;
    settings[ns++] = o;
  }
  DmatAttackOptions o = base;
  o.horizon = 3;
  o.start = DMAT_START_RANDOM;
  o.step_size = 0.2f;
  o.seed = 11;
  settings[ns++] = o;
  o = base;
  o.kind = DMAT_ATTACK_MAD;
  o.start = DMAT_START_ZERO;
  o.steps = 2;
  settings[ns++] = o;
  /* fla read for its consequences, at h 1 and (from a random start) h 3. */
  o = base;
  o.reading = DMAT_FLA_READING_CONSEQUENCE;
  settings[ns++] = o;
  o.horizon = 3;
  o.start = DMAT_START_RANDOM;
  o.seed = 13;
  settings[ns++] = o;
  for (size_t i = 0; i < ns; i++) {
    const DmatAttackOptions *s = &settings[i];
    if (dmat_perturb(rt, s, oa, n * na, ov, n * nv, n, out, n * nv) != DMAT_STATUS_OK) {
      fail("dmat_perturb");
    }
    printf("perturb %s %a %u %a %u %s %llu %a %s", attack_name(s->kind), (double)s->eps,
           s->steps, (double)s->step_size, s->horizon, start_name(s->start),
           (unsigned long long)s->seed, (double)s->mad_weight, reading_name(s->reading));
    print_floats(out, n * nv);
  }

  /* The check, with the previous step's actions as the policies give them. */
  if (dmat_act(rt, DMAT_AGENT_ATTACKER, poa, n * na, n, paa, n * aa) != DMAT_STATUS_OK) fail("act");
  if (dmat_act(rt, DMAT_AGENT_VICTIM, pov, n * nv, n, pav, n * av) != DMAT_STATUS_OK) fail("act");
  DmatCheckOptions c;
  dmat_check_options_default(&c);
  c.fla.steps = 3;
  c.fla.horizon = 2;
  c.mad.steps = 3;
  c.mad.seed = 5;
  c.filter = 1;
  DmatCheckResult res[MAX_BATCH];
  if (dmat_check(rt, &c, oa, n * na, ov, n * nv, poa, n * na, pov, n * nv, paa, n * aa, pav,
                 n * av, n, res, n, out, n * nv) != DMAT_STATUS_OK) {
    fail("dmat_check");
  }
  float col[MAX_BATCH];
#define COLUMN(field)                                                                              \
  do {                                                                                             \
    for (size_t b = 0; b < n; b++) col[b] = (float)res[b].field;                                   \
    printf("check " #field);                                                                       \
    print_floats(col, n);                                                                          \
  } while (0)
  COLUMN(fla_drop);
  COLUMN(mad_deviation);
  COLUMN(residual);
  COLUMN(has_residual);
  COLUMN(flagged);
  printf("check filtered");
  print_floats(out, n * nv);
  /* The same check with fla read for its consequences: its drop only. */
  c.fla.reading = DMAT_FLA_READING_CONSEQUENCE;
  c.filter = 0;
  if (dmat_check(rt, &c, oa, n * na, ov, n * nv, NULL, 0, NULL, 0, NULL, 0, NULL, 0, n, res, n,
                 NULL, 0) != DMAT_STATUS_OK) {
    fail("dmat_check (consequence)");
  }
  for (size_t b = 0; b < n; b++) col[b] = res[b].fla_drop;
  printf("check fla_drop_consequence");
  print_floats(col, n);
  dmat_runtime_free(rt);
  return 0;
}
