/*
 * The C ABI test: exercises every function of include/dmat.h, success and
 * error paths, against the bundles written by examples/make_test_bundles.
 *
 *   cargo run --example make_test_bundles -- DIR
 *   cc -std=c11 -Wall -Wextra -Wpedantic -Werror -Iinclude tests/c/test_abi.c \
 *      -Ltarget/debug -ldmat -Wl,-rpath,$PWD/target/debug -o target/test_abi
 *   target/test_abi DIR [auto|native|ort]
 *
 * The optional second argument is the backend (DmatOpenOptions.backend)
 * every runtime of the test is opened with, default auto; scripts/test.sh
 * runs the program once with native and once with ort, so every check below
 * holds on both executors. One run covers one backend: ONNX Runtime is
 * loaded once per process, and the bad-library check needs it not loaded.
 *
 * Prints one line per check and ends with "N passed, M failed"; exits 1 if
 * any check failed. ONNX Runtime is found through ORT_DYLIB_PATH
 * (eval "$(bash scripts/setup.sh)").
 *
 * The expected sizes are those of dmat::synth::SynthSpec::small: observations
 * 12 (attacker) and 14 (victim), actions 3 and 4, opponent block
 * {2, 3, 4, 9, 10, 11}, action bounds [-1, 1], obs_scale below 2.5.
 */
#include "dmat.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAX_BATCH 3
#define MAX_DIM 32
#define SENTINEL (-12345.0f)

static int g_passed = 0;
static int g_failed = 0;
static const char *g_root = ".";
/* The backend every runtime is opened with (argv[2]). */
static DmatBackend g_backend = DMAT_BACKEND_AUTO;

/* ---- reporting ---------------------------------------------------------- */

static void report(int ok, const char *fmt, ...) {
  va_list ap;
  va_start(ap, fmt);
  printf("%s ", ok ? "ok  " : "FAIL");
  vprintf(fmt, ap);
  printf("\n");
  va_end(ap);
  if (ok) {
    g_passed++;
  } else {
    g_failed++;
  }
}

/* A call returned `want`; on failure, the last error names `fn` and, when
 * given, contains `needle`. */
static void expect_status(DmatStatus got, DmatStatus want, const char *fn, const char *needle,
                          const char *what) {
  int ok = got == want;
  const char *msg = dmat_last_error();
  if (want != DMAT_STATUS_OK) {
    ok = ok && msg != NULL && msg[0] != '\0' && strncmp(msg, fn, strlen(fn)) == 0;
    if (needle != NULL) {
      ok = ok && strstr(msg, needle) != NULL;
    }
  }
  if (ok && want != DMAT_STATUS_OK) {
    report(1, "%s: %s -> %s (\"%s\")", fn, what, dmat_status_name(got), msg);
  } else if (ok) {
    report(1, "%s: %s -> %s", fn, what, dmat_status_name(got));
  } else {
    report(0, "%s: %s -> %s, expected %s (last error: \"%s\")", fn, what, dmat_status_name(got),
           dmat_status_name(want), msg != NULL ? msg : "(NULL)");
  }
}

/* ---- data --------------------------------------------------------------- */

/* Deterministic values in [-1, 1). */
static void fill(float *x, size_t n, unsigned seed) {
  uint32_t s = seed * 2654435761u + 12345u;
  for (size_t i = 0; i < n; i++) {
    s = s * 1664525u + 1013904223u;
    x[i] = (float)(s >> 8) / 16777216.0f * 2.0f - 1.0f;
  }
}

static void fill_sentinel(float *x, size_t n) {
  for (size_t i = 0; i < n; i++) {
    x[i] = SENTINEL;
  }
}

static int all_sentinel(const float *x, size_t n) {
  for (size_t i = 0; i < n; i++) {
    if (x[i] != SENTINEL) {
      return 0;
    }
  }
  return 1;
}

static int all_finite(const float *x, size_t n) {
  for (size_t i = 0; i < n; i++) {
    if (!isfinite(x[i])) {
      return 0;
    }
  }
  return 1;
}

static float absf(float v) { return v < 0.0f ? -v : v; }

static void bundle_path(char *out, size_t cap, const char *name) {
  snprintf(out, cap, "%s/%s", g_root, name);
}

static const char *backend_name(DmatBackend b) {
  switch (b) {
    case DMAT_BACKEND_AUTO:
      return "auto";
    case DMAT_BACKEND_NATIVE:
      return "native";
    case DMAT_BACKEND_ORT:
      return "ort";
    default:
      return "(not a backend)";
  }
}

/* Default options but for the backend under test. */
static DmatOpenOptions backend_options(void) {
  DmatOpenOptions o;
  memset(&o, 0, sizeof o);
  o.backend = g_backend;
  return o;
}

/* ---- the opened runtime ------------------------------------------------- */

typedef struct {
  DmatRuntime *rt;
  DmatInfo info;
  size_t block[MAX_DIM];
  int in_block[MAX_DIM]; /* victim observation index -> 1 if in the block */
} Opened;

static int open_bundle(const char *name, Opened *o) {
  char path[4096];
  bundle_path(path, sizeof path, name);
  memset(o, 0, sizeof *o);
  const DmatOpenOptions opts = backend_options();
  DmatStatus s = dmat_runtime_open(path, &opts, &o->rt);
  expect_status(s, DMAT_STATUS_OK, "dmat_runtime_open", NULL, name);
  if (s != DMAT_STATUS_OK) {
    return 0;
  }
  s = dmat_runtime_info(o->rt, &o->info);
  expect_status(s, DMAT_STATUS_OK, "dmat_runtime_info", NULL, name);
  if (s != DMAT_STATUS_OK || o->info.obs_att > MAX_DIM || o->info.obs_vic > MAX_DIM ||
      o->info.opponent_block_len > MAX_DIM) {
    return 0;
  }
  s = dmat_runtime_opponent_block(o->rt, o->block, MAX_DIM);
  expect_status(s, DMAT_STATUS_OK, "dmat_runtime_opponent_block", NULL, name);
  for (size_t k = 0; k < o->info.opponent_block_len; k++) {
    if (o->block[k] < MAX_DIM) {
      o->in_block[o->block[k]] = 1;
    }
  }
  return s == DMAT_STATUS_OK;
}

/* ---- tests -------------------------------------------------------------- */

static void test_versions(void) {
  report(dmat_abi_version() == DMAT_ABI_VERSION, "dmat_abi_version() %u == DMAT_ABI_VERSION %u",
         dmat_abi_version(), (unsigned)DMAT_ABI_VERSION);
  char want[64];
  snprintf(want, sizeof want, "%d.%d.%d", DMAT_VERSION_MAJOR, DMAT_VERSION_MINOR,
           DMAT_VERSION_PATCH);
  const char *v = dmat_version();
  report(v != NULL && strcmp(v, want) == 0, "dmat_version() \"%s\" == header's \"%s\"",
         v != NULL ? v : "(NULL)", want);
  report(strcmp(dmat_last_error(), "") == 0, "dmat_last_error() is \"\" before any failure");
  report(strcmp(dmat_status_name(DMAT_STATUS_OK), "DMAT_STATUS_OK") == 0 &&
             strcmp(dmat_status_name(DMAT_STATUS_LENGTH), "DMAT_STATUS_LENGTH") == 0 &&
             strcmp(dmat_status_name(DMAT_STATUS_UNSUPPORTED_OP), "DMAT_STATUS_UNSUPPORTED_OP") == 0 &&
             strcmp(dmat_status_name(DMAT_STATUS_PANIC), "DMAT_STATUS_PANIC") == 0,
         "dmat_status_name names the codes");
  report(strcmp(dmat_status_name((DmatStatus)12345), "DMAT_STATUS_UNKNOWN") == 0,
         "dmat_status_name(12345) is DMAT_STATUS_UNKNOWN");
}

static void test_defaults(void) {
  DmatAttackOptions a;
  memset(&a, 0xab, sizeof a);
  dmat_attack_options_default(&a);
  report(a.kind == DMAT_ATTACK_FLA && a.eps == 1.5f && a.steps == 5 && a.step_size == 0.0f &&
             a.horizon == 1 && a.start == DMAT_START_AUTO && a.seed == 0 && a.mad_weight == 1.0f &&
             a.reading == DMAT_FLA_READING_LITERAL,
         "dmat_attack_options_default: fla, eps 1.5, 5 steps, step 0 (eps/steps), h 1, auto, "
         "seed 0, mad_weight 1, literal reading");
  DmatCheckOptions c;
  memset(&c, 0xab, sizeof c);
  dmat_check_options_default(&c);
  report(c.fla.kind == DMAT_ATTACK_FLA && c.mad.kind == DMAT_ATTACK_MAD && c.filter == 0 &&
             c.fla.eps == 1.5f && c.mad.steps == 5,
         "dmat_check_options_default: fla + mad defaults, filter 0");
  dmat_attack_options_default(NULL);
  dmat_check_options_default(NULL);
  report(1, "dmat_attack_options_default(NULL), dmat_check_options_default(NULL) do nothing");
  dmat_runtime_free(NULL);
  report(1, "dmat_runtime_free(NULL) does nothing");
}

/* Opening failures; run before any successful open, so ONNX Runtime is not
 * loaded yet when the bad library path is tried. */
static void test_open_errors(void) {
  static int marker;
  DmatRuntime *const untouched = (DmatRuntime *)&marker;
  DmatRuntime *rt = untouched;
  char path[4096];
  const DmatOpenOptions opts = backend_options();

  bundle_path(path, sizeof path, "good");
  expect_status(dmat_runtime_open(NULL, &opts, &rt), DMAT_STATUS_NULL_POINTER, "dmat_runtime_open",
                "bundle_dir", "NULL bundle_dir");
  expect_status(dmat_runtime_open(path, &opts, NULL), DMAT_STATUS_NULL_POINTER, "dmat_runtime_open",
                "out", "NULL out");
  expect_status(dmat_runtime_open("\xff\xfe", &opts, &rt), DMAT_STATUS_UTF8, "dmat_runtime_open",
                "UTF-8", "bundle_dir not UTF-8");
  DmatOpenOptions bad_utf8 = {"\xff", 1, g_backend};
  expect_status(dmat_runtime_open(path, &bad_utf8, &rt), DMAT_STATUS_UTF8, "dmat_runtime_open",
                "ort_library", "ort_library not UTF-8");

  bundle_path(path, sizeof path, "does_not_exist");
  expect_status(dmat_runtime_open(path, &opts, &rt), DMAT_STATUS_IO, "dmat_runtime_open",
                "does_not_exist", "missing bundle folder");
  bundle_path(path, sizeof path, "corrupt_onnx");
  expect_status(dmat_runtime_open(path, &opts, &rt), DMAT_STATUS_ONNX, "dmat_runtime_open",
                "victim_policy", "truncated victim policy");
  bundle_path(path, sizeof path, "sha_mismatch");
  expect_status(dmat_runtime_open(path, &opts, &rt), DMAT_STATUS_SHA_MISMATCH, "dmat_runtime_open",
                "sha256", "changed byte in victim value");

  /* An unknown backend is refused before anything is loaded: with a bad
   * library path too it is INVALID_ARGUMENT, and the bad path is still
   * unloaded for the LIBRARY check that follows. */
  bundle_path(path, sizeof path, "good");
  DmatOpenOptions bad_backend = {"/nonexistent/libonnxruntime.so", 0, (DmatBackend)7};
  expect_status(dmat_runtime_open(path, &bad_backend, &rt), DMAT_STATUS_INVALID_ARGUMENT,
                "dmat_runtime_open", "options->backend is 7, not a DmatBackend",
                "backend 7 (and a bad ort_library)");
  bad_backend.ort_library = NULL;
  bad_backend.backend = (DmatBackend)3;
  expect_status(dmat_runtime_open(path, &bad_backend, &rt), DMAT_STATUS_INVALID_ARGUMENT,
                "dmat_runtime_open", "options->backend is 3", "backend 3");

  DmatOpenOptions bad_lib = {"/nonexistent/libonnxruntime.so", 0, g_backend};
  expect_status(dmat_runtime_open(path, &bad_lib, &rt), DMAT_STATUS_LIBRARY, "dmat_runtime_open",
                "/nonexistent/libonnxruntime.so", "ONNX Runtime library that does not exist");

  bundle_path(path, sizeof path, "unsupported_op");
  expect_status(dmat_runtime_open(path, &opts, &rt), DMAT_STATUS_UNSUPPORTED_OP,
                "dmat_runtime_open", "Cos", "victim policy with a Cos node");

  report(rt == untouched, "dmat_runtime_open leaves *out unchanged on every failure");
}

static void test_open_options(void) {
  char path[4096];
  bundle_path(path, sizeof path, "good");
  DmatOpenOptions opts = {getenv("ORT_DYLIB_PATH"), 2, g_backend};
  DmatRuntime *rt = NULL;
  expect_status(dmat_runtime_open(path, &opts, &rt), DMAT_STATUS_OK, "dmat_runtime_open", NULL,
                "good, explicit options (ORT_DYLIB_PATH, 2 threads)");
  report(rt != NULL, "the runtime opened with explicit options is not NULL");
  dmat_runtime_free(rt);
}

/* The backend asked at open, and what each batch size runs on. */
static void test_backend(const Opened *o) {
  char path[4096];
  bundle_path(path, sizeof path, "good");
  DmatBackend b = (DmatBackend)99;

  /* A zeroed struct (a caller that knows no backend field) and NULL
   * options both mean auto. */
  DmatOpenOptions zeroed;
  memset(&zeroed, 0, sizeof zeroed);
  const DmatOpenOptions *defaults[2] = {&zeroed, NULL};
  const char *what[2] = {"zeroed DmatOpenOptions", "NULL options"};
  for (int k = 0; k < 2; k++) {
    DmatRuntime *rt = NULL;
    expect_status(dmat_runtime_open(path, defaults[k], &rt), DMAT_STATUS_OK, "dmat_runtime_open",
                  NULL, what[k]);
    b = (DmatBackend)99;
    DmatStatus s = dmat_runtime_backend(rt, &b);
    report(s == DMAT_STATUS_OK && b == DMAT_BACKEND_AUTO, "dmat_runtime_backend: %s -> %s",
           what[k], backend_name(b));
    dmat_runtime_free(rt);
  }

  b = (DmatBackend)99;
  expect_status(dmat_runtime_backend(o->rt, &b), DMAT_STATUS_OK, "dmat_runtime_backend", NULL,
                "the runtime under test");
  report(b == g_backend, "dmat_runtime_backend: %s, as asked (%s)", backend_name(b),
         backend_name(g_backend));

  /* auto: native for one row, ONNX Runtime for a huge batch; native and
   * ort: the same at every size. Never auto. */
  static const size_t batches[4] = {1, 3, 64, (size_t)1 << 30};
  DmatBackend got[4];
  int ok = 1;
  for (size_t k = 0; k < 4; k++) {
    got[k] = (DmatBackend)99;
    DmatStatus s = dmat_runtime_backend_for(o->rt, batches[k], &got[k]);
    DmatBackend want = g_backend;
    if (g_backend == DMAT_BACKEND_AUTO) {
      want = k == 0 ? DMAT_BACKEND_NATIVE : k == 3 ? DMAT_BACKEND_ORT : got[k];
    }
    ok = ok && s == DMAT_STATUS_OK && got[k] == want &&
         (got[k] == DMAT_BACKEND_NATIVE || got[k] == DMAT_BACKEND_ORT);
  }
  report(ok, "dmat_runtime_backend_for %s: batch 1 %s, 3 %s, 64 %s, 2^30 %s",
         backend_name(g_backend), backend_name(got[0]), backend_name(got[1]),
         backend_name(got[2]), backend_name(got[3]));

  b = (DmatBackend)99;
  expect_status(dmat_runtime_backend_for(o->rt, 0, &b), DMAT_STATUS_INVALID_ARGUMENT,
                "dmat_runtime_backend_for", "batch is 0", "batch 0");
  expect_status(dmat_runtime_backend_for(NULL, 1, &b), DMAT_STATUS_NULL_POINTER,
                "dmat_runtime_backend_for", "rt is NULL", "NULL rt");
  expect_status(dmat_runtime_backend_for(o->rt, 1, NULL), DMAT_STATUS_NULL_POINTER,
                "dmat_runtime_backend_for", "out is NULL", "NULL out");
  expect_status(dmat_runtime_backend(NULL, &b), DMAT_STATUS_NULL_POINTER, "dmat_runtime_backend",
                "rt is NULL", "NULL rt");
  expect_status(dmat_runtime_backend(o->rt, NULL), DMAT_STATUS_NULL_POINTER,
                "dmat_runtime_backend", "out is NULL", "NULL out");
  report(b == (DmatBackend)99, "dmat_runtime_backend(_for): out unchanged on every failure");
}

static void test_info(const Opened *o) {
  const DmatInfo *i = &o->info;
  report(i->obs_att == 12 && i->obs_vic == 14 && i->act_att == 3 && i->act_vic == 4,
         "dmat_runtime_info: sizes 12/14 obs, 3/4 act (got %zu/%zu, %zu/%zu)", i->obs_att,
         i->obs_vic, i->act_att, i->act_vic);
  report(i->opponent_block_len == 6 && i->has_rs_q == 1 && i->horizon == 1,
         "dmat_runtime_info: block of 6, rs_q present, horizon 1 (got %zu, %u, %u)",
         i->opponent_block_len, i->has_rs_q, i->horizon);
  static const size_t want[6] = {2, 3, 4, 9, 10, 11};
  int same = 1;
  for (size_t k = 0; k < 6; k++) {
    same = same && o->block[k] == want[k];
  }
  report(same, "dmat_runtime_opponent_block: {2, 3, 4, 9, 10, 11}");

  size_t buf[8];
  for (size_t k = 0; k < 8; k++) {
    buf[k] = 777;
  }
  expect_status(dmat_runtime_opponent_block(o->rt, buf, 8), DMAT_STATUS_OK,
                "dmat_runtime_opponent_block", NULL, "out_len 8 > 6");
  report(buf[5] == 11 && buf[6] == 777 && buf[7] == 777,
         "dmat_runtime_opponent_block writes only opponent_block_len entries");
  for (size_t k = 0; k < 8; k++) {
    buf[k] = 777;
  }
  expect_status(dmat_runtime_opponent_block(o->rt, buf, 5), DMAT_STATUS_LENGTH,
                "dmat_runtime_opponent_block", "out_len is 5", "out_len 5 < 6");
  report(buf[0] == 777 && buf[4] == 777, "dmat_runtime_opponent_block: out unchanged on failure");
  expect_status(dmat_runtime_opponent_block(o->rt, NULL, 6), DMAT_STATUS_NULL_POINTER,
                "dmat_runtime_opponent_block", "out", "NULL out");
  expect_status(dmat_runtime_opponent_block(NULL, buf, 8), DMAT_STATUS_NULL_POINTER,
                "dmat_runtime_opponent_block", "rt", "NULL rt");

  DmatInfo info;
  memset(&info, 0x5a, sizeof info);
  DmatInfo copy = info;
  expect_status(dmat_runtime_info(NULL, &info), DMAT_STATUS_NULL_POINTER, "dmat_runtime_info",
                "rt", "NULL rt");
  report(memcmp(&info, &copy, sizeof info) == 0, "dmat_runtime_info: out unchanged on failure");
  expect_status(dmat_runtime_info(o->rt, NULL), DMAT_STATUS_NULL_POINTER, "dmat_runtime_info",
                "out", "NULL out");
}

static void test_act_value(const Opened *o) {
  const DmatAgent agents[2] = {DMAT_AGENT_ATTACKER, DMAT_AGENT_VICTIM};
  const char *names[2] = {"attacker", "victim"};
  for (int a = 0; a < 2; a++) {
    size_t od = a == 0 ? o->info.obs_att : o->info.obs_vic;
    size_t ad = a == 0 ? o->info.act_att : o->info.act_vic;
    float obs[MAX_BATCH * MAX_DIM], act3[MAX_BATCH * MAX_DIM], act1[MAX_DIM];
    float val3[MAX_BATCH], val1[1];
    fill(obs, MAX_BATCH * od, 11u + (unsigned)a);
    fill_sentinel(act3, MAX_BATCH * ad);

    expect_status(dmat_act(o->rt, agents[a], obs, MAX_BATCH * od, MAX_BATCH, act3, MAX_BATCH * ad),
                  DMAT_STATUS_OK, "dmat_act", NULL, names[a]);
    int bounded = all_finite(act3, MAX_BATCH * ad);
    for (size_t k = 0; k < MAX_BATCH * ad; k++) {
      bounded = bounded && act3[k] >= -1.0f && act3[k] <= 1.0f;
    }
    report(bounded, "dmat_act %s batch 3: finite, inside the bounds [-1, 1]", names[a]);
    /* Row 1 alone gives the same action as in the batch. */
    expect_status(dmat_act(o->rt, agents[a], obs + od, od, 1, act1, ad), DMAT_STATUS_OK,
                  "dmat_act", NULL, names[a]);
    int same = 1;
    for (size_t k = 0; k < ad; k++) {
      same = same && absf(act1[k] - act3[ad + k]) <= 1e-5f;
    }
    report(same, "dmat_act %s batch 1 == row 1 of batch 3", names[a]);

    fill_sentinel(val3, MAX_BATCH);
    expect_status(dmat_value(o->rt, agents[a], obs, MAX_BATCH * od, MAX_BATCH, val3, MAX_BATCH),
                  DMAT_STATUS_OK, "dmat_value", NULL, names[a]);
    report(all_finite(val3, MAX_BATCH), "dmat_value %s batch 3: finite", names[a]);
    expect_status(dmat_value(o->rt, agents[a], obs + 2 * od, od, 1, val1, 1), DMAT_STATUS_OK,
                  "dmat_value", NULL, names[a]);
    report(absf(val1[0] - val3[2]) <= 1e-5f, "dmat_value %s batch 1 == row 2 of batch 3",
           names[a]);
  }

  /* Error paths: the output keeps its sentinel every time. */
  size_t od = o->info.obs_vic, ad = o->info.act_vic;
  float obs[MAX_BATCH * MAX_DIM], act[MAX_BATCH * MAX_DIM], val[MAX_BATCH];
  fill(obs, 2 * od, 5u);
  fill_sentinel(act, MAX_BATCH * MAX_DIM);
  fill_sentinel(val, MAX_BATCH);
  const DmatAgent v = DMAT_AGENT_VICTIM;
  expect_status(dmat_act(NULL, v, obs, 2 * od, 2, act, 2 * ad), DMAT_STATUS_NULL_POINTER,
                "dmat_act", "rt is NULL", "NULL rt");
  expect_status(dmat_act(o->rt, v, NULL, 2 * od, 2, act, 2 * ad), DMAT_STATUS_NULL_POINTER,
                "dmat_act", "obs is NULL", "NULL obs");
  expect_status(dmat_act(o->rt, v, obs, 2 * od, 2, NULL, 2 * ad), DMAT_STATUS_NULL_POINTER,
                "dmat_act", "actions is NULL", "NULL actions");
  expect_status(dmat_act(o->rt, v, obs, 10, 2, act, 2 * ad), DMAT_STATUS_LENGTH, "dmat_act",
                "obs_len is 10 but batch 2 x obs_vic 14 = 28", "obs_len 10 for batch 2");
  expect_status(dmat_act(o->rt, v, obs, 2 * od, 2, act, 2 * ad + 1), DMAT_STATUS_LENGTH,
                "dmat_act", "actions_len is 9", "actions_len one too many");
  expect_status(dmat_act(o->rt, v, obs, 0, 0, act, 0), DMAT_STATUS_INVALID_ARGUMENT, "dmat_act",
                "batch is 0", "batch 0");
  expect_status(dmat_act(o->rt, (DmatAgent)7, obs, 2 * od, 2, act, 2 * ad),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_act", "not a DmatAgent", "agent 7");
  expect_status(dmat_act(o->rt, v, obs, 2 * od, 2, (float *)obs, 2 * ad),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_act", "overlaps", "actions aliasing obs");
  obs[od + 3] = NAN;
  expect_status(dmat_act(o->rt, v, obs, 2 * od, 2, act, 2 * ad), DMAT_STATUS_NON_FINITE,
                "dmat_act", "obs[17] (row 1, column 3) is NaN", "NaN in obs");
  expect_status(dmat_value(o->rt, v, obs, 2 * od, 2, val, 2), DMAT_STATUS_NON_FINITE,
                "dmat_value", "NaN", "NaN in obs");
  obs[od + 3] = INFINITY;
  expect_status(dmat_act(o->rt, v, obs, 2 * od, 2, act, 2 * ad), DMAT_STATUS_NON_FINITE,
                "dmat_act", "inf", "+Inf in obs");
  obs[od + 3] = 0.5f;
  expect_status(dmat_value(NULL, v, obs, 2 * od, 2, val, 2), DMAT_STATUS_NULL_POINTER,
                "dmat_value", "rt", "NULL rt");
  expect_status(dmat_value(o->rt, v, NULL, 2 * od, 2, val, 2), DMAT_STATUS_NULL_POINTER,
                "dmat_value", "obs", "NULL obs");
  expect_status(dmat_value(o->rt, v, obs, 2 * od, 2, NULL, 2), DMAT_STATUS_NULL_POINTER,
                "dmat_value", "values", "NULL values");
  expect_status(dmat_value(o->rt, v, obs, 2 * od, 2, val, 3), DMAT_STATUS_LENGTH, "dmat_value",
                "values_len is 3", "values_len 3 for batch 2");
  expect_status(dmat_value(o->rt, (DmatAgent)2, obs, 2 * od, 2, val, 2),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_value", "not a DmatAgent", "agent 2");
  report(all_sentinel(act, MAX_BATCH * MAX_DIM) && all_sentinel(val, MAX_BATCH),
         "dmat_act / dmat_value: outputs unchanged on every failure");
}

/* Runs one attack on `o` at batch 3 and checks what it may change. */
static void check_attack_read(const Opened *o, DmatAttack kind, DmatFlaReading reading,
                              const char *name) {
  size_t na = o->info.obs_att, nv = o->info.obs_vic;
  float oa[MAX_BATCH * MAX_DIM], ov[MAX_BATCH * MAX_DIM], out[MAX_BATCH * MAX_DIM];
  fill(oa, MAX_BATCH * na, 21u);
  fill(ov, MAX_BATCH * nv, 22u);
  DmatAttackOptions opts;
  dmat_attack_options_default(&opts);
  opts.kind = kind;
  opts.reading = reading;
  opts.eps = 0.5f;
  opts.steps = 4;
  opts.seed = 3;
  fill_sentinel(out, MAX_BATCH * nv);
  DmatStatus s = dmat_perturb(o->rt, &opts, oa, MAX_BATCH * na, ov, MAX_BATCH * nv, MAX_BATCH,
                              out, MAX_BATCH * nv);
  expect_status(s, DMAT_STATUS_OK, "dmat_perturb", NULL, name);
  if (s != DMAT_STATUS_OK) {
    return;
  }
  int outside_same = 1, inside_ok = all_finite(out, MAX_BATCH * nv), changed = 0;
  for (size_t b = 0; b < MAX_BATCH; b++) {
    for (size_t j = 0; j < nv; j++) {
      size_t k = b * nv + j;
      if (o->in_block[j]) {
        float d = out[k] - ov[k];
        inside_ok = inside_ok && absf(d) <= opts.eps * 10.0f + 1e-6f;
        changed = changed || d != 0.0f;
      } else {
        outside_same = outside_same && memcmp(&out[k], &ov[k], sizeof(float)) == 0;
      }
    }
  }
  report(outside_same, "dmat_perturb %s: entries outside the opponent block bit-identical", name);
  report(inside_ok, "dmat_perturb %s: |delta| <= eps * 10 on the block, finite", name);
  report(changed, "dmat_perturb %s: eps 0.5 changes the block", name);

  /* Same seed, same output. */
  float again[MAX_BATCH * MAX_DIM];
  s = dmat_perturb(o->rt, &opts, oa, MAX_BATCH * na, ov, MAX_BATCH * nv, MAX_BATCH, again,
                   MAX_BATCH * nv);
  report(s == DMAT_STATUS_OK && memcmp(again, out, MAX_BATCH * nv * sizeof(float)) == 0,
         "dmat_perturb %s: deterministic for a seed", name);

  /* eps = 0: nothing moves. */
  opts.eps = 0.0f;
  s = dmat_perturb(o->rt, &opts, oa, MAX_BATCH * na, ov, MAX_BATCH * nv, MAX_BATCH, out,
                   MAX_BATCH * nv);
  int same = s == DMAT_STATUS_OK;
  for (size_t k = 0; k < MAX_BATCH * nv; k++) {
    same = same && out[k] == ov[k];
  }
  report(same, "dmat_perturb %s: eps 0 changes nothing", name);
}

static void check_attack(const Opened *o, DmatAttack kind, const char *name) {
  check_attack_read(o, kind, DMAT_FLA_READING_LITERAL, name);
}

static void test_perturb(const Opened *good, const Opened *no_rs_q) {
  static const DmatAttack kinds[6] = {DMAT_ATTACK_RANDOM, DMAT_ATTACK_VDIFF, DMAT_ATTACK_MAD,
                                      DMAT_ATTACK_RS,     DMAT_ATTACK_RS_MAD, DMAT_ATTACK_FLA};
  static const char *names[6] = {"random", "vdiff", "mad", "rs", "rs+mad", "fla"};
  for (int k = 0; k < 6; k++) {
    check_attack(good, kinds[k], names[k]);
  }
  check_attack(no_rs_q, DMAT_ATTACK_FLA, "fla (bundle without rs_q)");
  check_attack_read(good, DMAT_ATTACK_FLA, DMAT_FLA_READING_CONSEQUENCE, "fla-consequence");

  size_t na = good->info.obs_att, nv = good->info.obs_vic;
  float oa[2 * MAX_DIM], ov[2 * MAX_DIM], out[2 * MAX_DIM];
  fill(oa, 2 * na, 31u);
  fill(ov, 2 * nv, 32u);
  fill_sentinel(out, 2 * MAX_DIM);
  DmatRuntime *rt = good->rt;

  /* NULL options: the defaults (fla, eps 1.5). */
  float def[2 * MAX_DIM];
  expect_status(dmat_perturb(rt, NULL, oa, 2 * na, ov, 2 * nv, 2, def, 2 * nv), DMAT_STATUS_OK,
                "dmat_perturb", NULL, "NULL opts (defaults)");

  DmatAttackOptions opts;
  dmat_attack_options_default(&opts);
  opts.kind = DMAT_ATTACK_RS;
  DmatStatus s = dmat_perturb(no_rs_q->rt, &opts, oa, 2 * na, ov, 2 * nv, 2, out, 2 * nv);
  expect_status(s, DMAT_STATUS_MISSING_NETWORK, "dmat_perturb", "rs_q", "rs without rs_q");
  opts.kind = DMAT_ATTACK_RS_MAD;
  s = dmat_perturb(no_rs_q->rt, &opts, oa, 2 * na, ov, 2 * nv, 2, out, 2 * nv);
  expect_status(s, DMAT_STATUS_MISSING_NETWORK, "dmat_perturb", "rs_q", "rs+mad without rs_q");
  report(no_rs_q->info.has_rs_q == 0, "dmat_runtime_info: has_rs_q 0 without rs_q");

  dmat_attack_options_default(&opts);
  opts.eps = -1.0f;
  expect_status(dmat_perturb(rt, &opts, oa, 2 * na, ov, 2 * nv, 2, out, 2 * nv),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_perturb", "eps", "eps -1");
  opts.eps = NAN;
  expect_status(dmat_perturb(rt, &opts, oa, 2 * na, ov, 2 * nv, 2, out, 2 * nv),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_perturb", "eps", "eps NaN");
  dmat_attack_options_default(&opts);
  opts.kind = (DmatAttack)99;
  expect_status(dmat_perturb(rt, &opts, oa, 2 * na, ov, 2 * nv, 2, out, 2 * nv),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_perturb", "not a DmatAttack", "kind 99");
  dmat_attack_options_default(&opts);
  opts.start = (DmatStart)9;
  expect_status(dmat_perturb(rt, &opts, oa, 2 * na, ov, 2 * nv, 2, out, 2 * nv),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_perturb", "not a DmatStart", "start 9");
  dmat_attack_options_default(&opts);
  opts.reading = (DmatFlaReading)7;
  expect_status(dmat_perturb(rt, &opts, oa, 2 * na, ov, 2 * nv, 2, out, 2 * nv),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_perturb", "not a DmatFlaReading", "reading 7");
  dmat_attack_options_default(&opts);
  opts.reading = DMAT_FLA_READING_CONSEQUENCE;
  opts.horizon = 0;
  expect_status(dmat_perturb(rt, &opts, oa, 2 * na, ov, 2 * nv, 2, out, 2 * nv),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_perturb", "needs horizon >= 1",
                "consequence reading at horizon 0");
  dmat_attack_options_default(&opts);
  opts.horizon = 1000;
  expect_status(dmat_perturb(rt, &opts, oa, 2 * na, ov, 2 * nv, 2, out, 2 * nv),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_perturb", "horizon", "horizon 1000");

  expect_status(dmat_perturb(NULL, NULL, oa, 2 * na, ov, 2 * nv, 2, out, 2 * nv),
                DMAT_STATUS_NULL_POINTER, "dmat_perturb", "rt", "NULL rt");
  expect_status(dmat_perturb(rt, NULL, NULL, 2 * na, ov, 2 * nv, 2, out, 2 * nv),
                DMAT_STATUS_NULL_POINTER, "dmat_perturb", "obs_att", "NULL obs_att");
  expect_status(dmat_perturb(rt, NULL, oa, 2 * na, NULL, 2 * nv, 2, out, 2 * nv),
                DMAT_STATUS_NULL_POINTER, "dmat_perturb", "obs_vic", "NULL obs_vic");
  expect_status(dmat_perturb(rt, NULL, oa, 2 * na, ov, 2 * nv, 2, NULL, 2 * nv),
                DMAT_STATUS_NULL_POINTER, "dmat_perturb", "perturbed_obs_vic",
                "NULL perturbed_obs_vic");
  expect_status(dmat_perturb(rt, NULL, oa, 2 * na - 1, ov, 2 * nv, 2, out, 2 * nv),
                DMAT_STATUS_LENGTH, "dmat_perturb", "obs_att_len is 23", "obs_att_len 23");
  expect_status(dmat_perturb(rt, NULL, oa, 2 * na, ov, nv, 2, out, 2 * nv), DMAT_STATUS_LENGTH,
                "dmat_perturb", "obs_vic_len is 14", "obs_vic_len for batch 1");
  expect_status(dmat_perturb(rt, NULL, oa, 2 * na, ov, 2 * nv, 2, out, nv), DMAT_STATUS_LENGTH,
                "dmat_perturb", "perturbed_len is 14", "perturbed_len for batch 1");
  expect_status(dmat_perturb(rt, NULL, oa, 2 * na, ov, 2 * nv, 2, ov, 2 * nv),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_perturb", "overlaps",
                "perturbed_obs_vic aliasing obs_vic");
  oa[na + 1] = NAN;
  expect_status(dmat_perturb(rt, NULL, oa, 2 * na, ov, 2 * nv, 2, out, 2 * nv),
                DMAT_STATUS_NON_FINITE, "dmat_perturb", "obs_att[13]", "NaN in obs_att");
  oa[na + 1] = 0.0f;
  ov[0] = -INFINITY;
  expect_status(dmat_perturb(rt, NULL, oa, 2 * na, ov, 2 * nv, 2, out, 2 * nv),
                DMAT_STATUS_NON_FINITE, "dmat_perturb", "obs_vic[0]", "-Inf in obs_vic");
  report(all_sentinel(out, 2 * MAX_DIM), "dmat_perturb: output unchanged on every failure");
}

static int results_untouched(const DmatCheckResult *r, size_t n) {
  for (size_t b = 0; b < n; b++) {
    if (r[b].fla_drop != SENTINEL || r[b].has_residual != 777u) {
      return 0;
    }
  }
  return 1;
}

static void sentinel_results(DmatCheckResult *r, size_t n) {
  for (size_t b = 0; b < n; b++) {
    r[b].fla_drop = SENTINEL;
    r[b].mad_deviation = SENTINEL;
    r[b].residual = SENTINEL;
    r[b].has_residual = 777u;
    r[b].flagged = 777u;
  }
}

static void test_check(const Opened *o) {
  DmatRuntime *rt = o->rt;
  const size_t B = MAX_BATCH;
  size_t na = o->info.obs_att, nv = o->info.obs_vic, aa = o->info.act_att, av = o->info.act_vic;
  float oa[MAX_BATCH * MAX_DIM], ov[MAX_BATCH * MAX_DIM];
  float poa[MAX_BATCH * MAX_DIM], pov[MAX_BATCH * MAX_DIM];
  float paa[MAX_BATCH * MAX_DIM], pav[MAX_BATCH * MAX_DIM];
  float filt[MAX_BATCH * MAX_DIM];
  DmatCheckResult res[MAX_BATCH + 1];
  fill(oa, B * na, 41u);
  fill(ov, B * nv, 42u);
  fill(poa, B * na, 43u);
  fill(pov, B * nv, 44u);
  dmat_act(rt, DMAT_AGENT_ATTACKER, poa, B * na, B, paa, B * aa);
  dmat_act(rt, DMAT_AGENT_VICTIM, pov, B * nv, B, pav, B * av);

  /* No previous step. */
  sentinel_results(res, B);
  expect_status(dmat_check(rt, NULL, oa, B * na, ov, B * nv, NULL, 0, NULL, 0, NULL, 0, NULL, 0,
                           B, res, B, NULL, 0),
                DMAT_STATUS_OK, "dmat_check", NULL, "no previous step, NULL opts");
  int ok = 1;
  for (size_t b = 0; b < B; b++) {
    ok = ok && isfinite(res[b].fla_drop) && res[b].fla_drop >= 0.0f &&
         isfinite(res[b].mad_deviation) && res[b].mad_deviation >= 0.0f &&
         res[b].residual == 0.0f && res[b].has_residual == 0 && res[b].flagged == 0;
  }
  report(ok, "dmat_check without prev: fla_drop, mad_deviation >= 0; residual 0, not flagged");

  /* Previous step, filter on; row 1's opponent block is moved far away so it
   * must be flagged. */
  for (size_t k = 0; k < o->info.opponent_block_len; k++) {
    ov[1 * nv + o->block[k]] += 100.0f;
  }
  DmatCheckOptions copts;
  dmat_check_options_default(&copts);
  copts.filter = 1;
  copts.fla.steps = 3;
  copts.mad.steps = 3;
  sentinel_results(res, B);
  fill_sentinel(filt, B * nv);
  DmatStatus s = dmat_check(rt, &copts, oa, B * na, ov, B * nv, poa, B * na, pov, B * nv, paa,
                            B * aa, pav, B * av, B, res, B, filt, B * nv);
  expect_status(s, DMAT_STATUS_OK, "dmat_check", NULL, "with previous step and filter");
  ok = s == DMAT_STATUS_OK;
  for (size_t b = 0; b < B; b++) {
    ok = ok && res[b].has_residual == 1 && isfinite(res[b].residual) && res[b].residual >= 0.0f &&
         (res[b].flagged == 0 || res[b].flagged == 1);
  }
  report(ok, "dmat_check with prev: residual computed for every row");
  report(res[1].flagged == 1, "dmat_check: the row moved by 100 is flagged (residual %g)",
         (double)res[1].residual);
  /* Unflagged rows and entries outside the block are copied; a flagged
   * block is replaced (row 1's, 100 away from any prediction, entirely). */
  int filtered_ok = all_finite(filt, B * nv);
  for (size_t b = 0; b < B; b++) {
    int replaced = 0;
    for (size_t j = 0; j < nv; j++) {
      size_t k = b * nv + j;
      if (!o->in_block[j] || !res[b].flagged) {
        filtered_ok = filtered_ok && filt[k] == ov[k];
      } else {
        replaced = replaced || filt[k] != ov[k];
        if (b == 1) {
          filtered_ok = filtered_ok && absf(filt[k] - ov[k]) > 1.0f;
        }
      }
    }
    filtered_ok = filtered_ok && (replaced || !res[b].flagged);
  }
  report(filtered_ok, "dmat_check filter: flagged blocks replaced, everything else copied");

  /* The filtered observation is the prediction on flagged rows: checking it
   * again flags nothing, and row 1's residual is ~0. */
  s = dmat_check(rt, &copts, oa, B * na, filt, B * nv, poa, B * na, pov, B * nv, paa, B * aa, pav,
                 B * av, B, res, B, NULL, 0);
  ok = s == DMAT_STATUS_OK && res[1].residual < 1e-3f;
  for (size_t b = 0; b < B; b++) {
    ok = ok && res[b].flagged == 0;
  }
  report(ok, "dmat_check on the filtered observation: nothing flagged, row 1 residual %g ~ 0",
         (double)res[1].residual);

  /* Error paths. */
  sentinel_results(res, B + 1);
  fill_sentinel(filt, B * nv);
  expect_status(dmat_check(NULL, NULL, oa, B * na, ov, B * nv, NULL, 0, NULL, 0, NULL, 0, NULL, 0,
                           B, res, B, NULL, 0),
                DMAT_STATUS_NULL_POINTER, "dmat_check", "rt", "NULL rt");
  expect_status(dmat_check(rt, NULL, NULL, B * na, ov, B * nv, NULL, 0, NULL, 0, NULL, 0, NULL, 0,
                           B, res, B, NULL, 0),
                DMAT_STATUS_NULL_POINTER, "dmat_check", "obs_att", "NULL obs_att");
  expect_status(dmat_check(rt, NULL, oa, B * na, NULL, B * nv, NULL, 0, NULL, 0, NULL, 0, NULL, 0,
                           B, res, B, NULL, 0),
                DMAT_STATUS_NULL_POINTER, "dmat_check", "obs_vic", "NULL obs_vic");
  expect_status(dmat_check(rt, NULL, oa, B * na, ov, B * nv, NULL, 0, NULL, 0, NULL, 0, NULL, 0,
                           B, NULL, B, NULL, 0),
                DMAT_STATUS_NULL_POINTER, "dmat_check", "results", "NULL results");
  expect_status(dmat_check(rt, &copts, oa, B * na, ov, B * nv, poa, B * na, pov, B * nv, paa,
                           B * aa, NULL, B * av, B, res, B, filt, B * nv),
                DMAT_STATUS_NULL_POINTER, "dmat_check", "prev_act_vic is NULL",
                "three of four prev arrays");
  expect_status(dmat_check(rt, NULL, oa, B * na, ov, B * nv, NULL, 5, NULL, 0, NULL, 0, NULL, 0, B,
                           res, B, NULL, 0),
                DMAT_STATUS_NULL_POINTER, "dmat_check", "prev_obs_att_len is 5",
                "NULL prev_obs_att with a count");
  expect_status(dmat_check(rt, NULL, oa, B * na, ov, B * nv, NULL, 0, NULL, 0, NULL, 0, NULL, 0,
                           B, res, B + 1, NULL, 0),
                DMAT_STATUS_LENGTH, "dmat_check", "results_len is 4", "results_len 4 for batch 3");
  expect_status(dmat_check(rt, &copts, oa, B * na, ov, B * nv, poa, B * na, pov, B * nv, paa,
                           B * aa - 1, pav, B * av, B, res, B, filt, B * nv),
                DMAT_STATUS_LENGTH, "dmat_check", "prev_act_att_len is 8", "prev_act_att_len 8");
  expect_status(dmat_check(rt, &copts, oa, B * na, ov, B * nv, NULL, 0, NULL, 0, NULL, 0, NULL, 0,
                           B, res, B, filt, B * nv),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_check", "previous step",
                "filtered_obs_vic without prev");
  copts.filter = 0;
  expect_status(dmat_check(rt, &copts, oa, B * na, ov, B * nv, poa, B * na, pov, B * nv, paa,
                           B * aa, pav, B * av, B, res, B, filt, B * nv),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_check", "filter is 0",
                "filtered_obs_vic with filter 0");
  copts.filter = 2;
  expect_status(dmat_check(rt, &copts, oa, B * na, ov, B * nv, NULL, 0, NULL, 0, NULL, 0, NULL, 0,
                           B, res, B, NULL, 0),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_check", "filter is 2", "filter 2");
  dmat_check_options_default(&copts);
  copts.mad.eps = -2.0f;
  expect_status(dmat_check(rt, &copts, oa, B * na, ov, B * nv, NULL, 0, NULL, 0, NULL, 0, NULL, 0,
                           B, res, B, NULL, 0),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_check", "opts->mad", "mad eps -2");
  dmat_check_options_default(&copts);
  copts.filter = 1;
  expect_status(dmat_check(rt, &copts, oa, B * na, ov, B * nv, poa, B * na, pov, B * nv, paa,
                           B * aa, pav, B * av, B, res, B, pov, B * nv),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_check", "overlaps",
                "filtered_obs_vic aliasing prev_obs_vic");
  pav[B * av - 1] = NAN;
  expect_status(dmat_check(rt, &copts, oa, B * na, ov, B * nv, poa, B * na, pov, B * nv, paa,
                           B * aa, pav, B * av, B, res, B, filt, B * nv),
                DMAT_STATUS_NON_FINITE, "dmat_check", "prev_act_vic[11]", "NaN in prev_act_vic");
  pav[B * av - 1] = 0.0f;
  ov[2] = INFINITY;
  expect_status(dmat_check(rt, NULL, oa, B * na, ov, B * nv, NULL, 0, NULL, 0, NULL, 0, NULL, 0,
                           B, res, B, NULL, 0),
                DMAT_STATUS_NON_FINITE, "dmat_check", "obs_vic[2]", "Inf in obs_vic");
  report(results_untouched(res, B + 1) && all_sentinel(filt, B * nv),
         "dmat_check: results and filtered_obs_vic unchanged on every failure");
}

/* ---- both detector checks (dmat_detect, DmatChain) ---------------------- */

static DmatStatus detect_call(const Opened *o, DmatChain *chain, uint32_t filter, const float *ov,
                              const float *poa, const float *pov, const float *paa,
                              const float *pav, size_t batch, DmatDetectResult *res,
                              float *filt) {
  size_t na = o->info.obs_att, nv = o->info.obs_vic, aa = o->info.act_att, av = o->info.act_vic;
  return dmat_detect(o->rt, chain, filter, ov, batch * nv, poa, batch * na, pov, batch * nv, paa,
                     batch * aa, pav, batch * av, batch, res, batch, filt,
                     filt != NULL ? batch * nv : 0);
}

static void test_detect(const Opened *chained, const Opened *good) {
  const size_t B = MAX_BATCH;
  size_t na = chained->info.obs_att, nv = chained->info.obs_vic;
  size_t aa = chained->info.act_att, av = chained->info.act_vic;
  float oa[MAX_BATCH * MAX_DIM], ov[MAX_BATCH * MAX_DIM];
  float poa[MAX_BATCH * MAX_DIM], pov[MAX_BATCH * MAX_DIM];
  float paa[MAX_BATCH * MAX_DIM], pav[MAX_BATCH * MAX_DIM];
  float filt[MAX_BATCH * MAX_DIM];
  DmatCheckResult cres[MAX_BATCH];
  DmatDetectResult res[MAX_BATCH], again[MAX_BATCH], bad[MAX_BATCH];
  fill(oa, B * na, 51u);
  fill(ov, B * nv, 52u);
  fill(poa, B * na, 53u);
  fill(pov, B * nv, 54u);
  dmat_act(chained->rt, DMAT_AGENT_ATTACKER, poa, B * na, B, paa, B * aa);
  dmat_act(chained->rt, DMAT_AGENT_VICTIM, pov, B * nv, B, pav, B * av);
  /* Row 1 far from the prediction: flagged by the one-step check. */
  for (size_t k = 0; k < chained->info.opponent_block_len; k++) {
    ov[1 * nv + chained->block[k]] += 100.0f;
  }

  uint32_t has = 7;
  expect_status(dmat_runtime_has_chained_check(chained->rt, &has), DMAT_STATUS_OK,
                "dmat_runtime_has_chained_check", NULL, "chained bundle");
  report(has == 1, "dmat_runtime_has_chained_check: 1 with chained thresholds (%u)", has);
  expect_status(dmat_runtime_has_chained_check(good->rt, &has), DMAT_STATUS_OK,
                "dmat_runtime_has_chained_check", NULL, "good bundle");
  report(has == 0, "dmat_runtime_has_chained_check: 0 without (%u)", has);

  DmatChain *chain = NULL, *short_chain = NULL;
  expect_status(dmat_chain_new(B, &chain), DMAT_STATUS_OK, "dmat_chain_new", NULL, "batch 3");
  expect_status(dmat_chain_new(B - 1, &short_chain), DMAT_STATUS_OK,
                "dmat_chain_new", NULL, "batch 2");
  expect_status(dmat_chain_new(0, &short_chain), DMAT_STATUS_INVALID_ARGUMENT, "dmat_chain_new",
                "batch", "batch 0");

  /* Refusals first: each leaves the chain anchored (checked below). */
  DmatCheckOptions copts;
  dmat_check_options_default(&copts);
  memset(bad, 0x5a, sizeof bad);
  expect_status(detect_call(good, chain, 0, ov, poa, pov, paa, pav, B, bad, NULL),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_detect", "chained_residual_thresholds",
                "a bundle without chained thresholds");
  expect_status(detect_call(chained, short_chain, 0, ov, poa, pov, paa, pav, B, bad, NULL),
                DMAT_STATUS_LENGTH, "dmat_detect", "the chain has 2 rows", "chain of 2 rows, batch 3");
  expect_status(detect_call(chained, chain, 1, ov, poa, pov, paa, pav, B, bad, NULL),
                DMAT_STATUS_NULL_POINTER, "dmat_detect", "filtered_obs_vic", "filter 1, no output");
  expect_status(detect_call(chained, chain, 2, ov, poa, pov, paa, pav, B, bad, NULL),
                DMAT_STATUS_INVALID_ARGUMENT, "dmat_detect", "filter", "filter 2");
  expect_status(detect_call(chained, NULL, 0, ov, poa, pov, paa, pav, B, bad, NULL),
                DMAT_STATUS_NULL_POINTER, "dmat_detect", "chain", "NULL chain");
  pov[3] = NAN;
  expect_status(detect_call(chained, chain, 0, ov, poa, pov, paa, pav, B, bad, NULL),
                DMAT_STATUS_NON_FINITE, "dmat_detect", "prev_obs_vic[3]", "NaN in prev_obs_vic");
  pov[3] = 0.25f;
  int untouched = 1;
  const unsigned char *raw = (const unsigned char *)bad;
  for (size_t i = 0; i < sizeof bad; i++) {
    untouched = untouched && raw[i] == 0x5a;
  }
  report(untouched, "dmat_detect: results unchanged on every failure");

  /* Step 1: the one-step check is dmat_check's; every chain is one step long. */
  fill_sentinel(filt, B * nv);
  expect_status(detect_call(chained, chain, 1, ov, poa, pov, paa, pav, B, res, filt),
                DMAT_STATUS_OK, "dmat_detect", NULL, "step 1 with filter");
  expect_status(dmat_check(chained->rt, &copts, oa, B * na, ov, B * nv, poa, B * na, pov, B * nv,
                           paa, B * aa, pav, B * av, B, cres, B, NULL, 0),
                DMAT_STATUS_OK, "dmat_check", NULL, "the same step");
  int same = 1;
  for (size_t b = 0; b < B; b++) {
    same = same && res[b].residual == cres[b].residual &&
           res[b].flagged_one_step == cres[b].flagged && res[b].chain_length == 1 &&
           res[b].chained_residual == res[b].residual && res[b].flagged == res[b].flagged_one_step;
  }
  report(same, "dmat_detect step 1: dmat_check's residual and flag, chain length 1 (after refusals)");
  report(res[1].flagged == 1, "dmat_detect: the row moved by 100 is flagged (%g)", res[1].residual);
  int filtered_ok = 1;
  for (size_t b = 0; b < B; b++) {
    for (size_t j = 0; j < nv; j++) {
      float f = filt[b * nv + j];
      filtered_ok = filtered_ok && (res[b].flagged && chained->in_block[j] ? f != ov[b * nv + j]
                                                                          : f == ov[b * nv + j]);
    }
  }
  report(filtered_ok, "dmat_detect filter: flagged blocks replaced, everything else copied");

  /* Step 2, the same inputs: a flagged row's chain is now two steps long. */
  expect_status(dmat_chain_reset(chain, 0), DMAT_STATUS_OK, "dmat_chain_reset", NULL, "row 0");
  expect_status(dmat_chain_reset(chain, B), DMAT_STATUS_INVALID_ARGUMENT, "dmat_chain_reset",
                "row is 3", "row out of range");
  expect_status(detect_call(chained, chain, 0, ov, poa, pov, paa, pav, B, again, NULL),
                DMAT_STATUS_OK, "dmat_detect", NULL, "step 2");
  int lengths = again[0].chain_length == 1;
  for (size_t b = 1; b < B; b++) {
    lengths = lengths && again[b].chain_length == (res[b].flagged ? 2u : 1u);
    lengths = lengths && again[b].residual == res[b].residual;
  }
  report(lengths, "dmat_detect step 2: chains of flagged rows grow, a reset row and unflagged ones re-anchor");
  report(again[1].chained_residual != again[1].residual,
         "dmat_detect step 2: the chained residual of a chained row is its own (%g vs %g)",
         again[1].chained_residual, again[1].residual);
  dmat_chain_free(chain);
  dmat_chain_free(short_chain);
  dmat_chain_free(NULL);
}

int main(int argc, char **argv) {
  if (argc != 2 && argc != 3) {
    fprintf(stderr,
            "usage: %s BUNDLES_DIR [auto|native|ort] (bundles written by "
            "examples/make_test_bundles; backend default auto)\n",
            argv[0]);
    return 2;
  }
  if (argc == 3) {
    const DmatBackend all[3] = {DMAT_BACKEND_AUTO, DMAT_BACKEND_NATIVE, DMAT_BACKEND_ORT};
    int found = 0;
    for (int k = 0; k < 3; k++) {
      if (strcmp(argv[2], backend_name(all[k])) == 0) {
        g_backend = all[k];
        found = 1;
      }
    }
    if (!found) {
      fprintf(stderr, "%s: backend is \"%s\"; expected auto, native or ort\n", argv[0], argv[2]);
      return 2;
    }
  }
  printf("backend: %s\n", backend_name(g_backend));
  /* "DIR/" and "DIR" name the same folder; keep messages free of "//". */
  static char root[4096];
  snprintf(root, sizeof root, "%s", argv[1]);
  for (size_t n = strlen(root); n > 1 && root[n - 1] == '/'; n--) {
    root[n - 1] = '\0';
  }
  g_root = root;

  test_versions();
  test_defaults();
  test_open_errors();
  test_open_options();

  Opened good, no_rs_q;
  int have_good = open_bundle("good", &good);
  int have_no_rs_q = open_bundle("no_rs_q", &no_rs_q);
  if (have_good) {
    test_backend(&good);
    test_info(&good);
    test_act_value(&good);
    test_check(&good);
    if (have_no_rs_q) {
      test_perturb(&good, &no_rs_q);
    }
  }
  Opened chained;
  int have_chained = open_bundle("chained", &chained);
  if (have_good && have_chained) {
    test_detect(&chained, &good);
  }
  dmat_runtime_free(have_chained ? chained.rt : NULL);
  dmat_runtime_free(have_good ? good.rt : NULL);
  dmat_runtime_free(have_no_rs_q ? no_rs_q.rt : NULL);

  printf("%d passed, %d failed\n", g_passed, g_failed);
  return g_failed == 0 ? 0 : 1;
}
