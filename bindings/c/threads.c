/*
 * Thread test: THREADS threads, each with its own runtime, perturb the same
 * inputs at once (every attack, several rounds); then THREADS threads share
 * one runtime (calls on it are serialised by dmat). Every result must equal,
 * bit for bit, the one computed beforehand on a single thread.
 *
 *   threads BUNDLE_DIR [THREADS]     (THREADS defaults to 4)
 */
#include "dmat.h"

#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define BATCH 8
#define MAX_DIM 256
#define JOBS 6
#define ROUNDS 3
#define MAX_THREADS 16

static const char *g_bundle;
static size_t g_na, g_nv;
static float g_oa[BATCH * MAX_DIM], g_ov[BATCH * MAX_DIM];
static float g_want[JOBS][BATCH * MAX_DIM];

static void fill(float *x, size_t n, unsigned seed) {
  uint32_t s = seed * 2654435761u + 12345u;
  for (size_t i = 0; i < n; i++) {
    s = s * 1664525u + 1013904223u;
    x[i] = (float)(s >> 8) / 16777216.0f * 2.0f - 1.0f;
  }
}

static DmatAttackOptions job(int j) {
  DmatAttackOptions o;
  dmat_attack_options_default(&o);
  o.kind = (DmatAttack)j; /* DMAT_ATTACK_RANDOM .. DMAT_ATTACK_FLA */
  o.steps = 3;
  o.horizon = j == DMAT_ATTACK_FLA ? 2 : 1;
  o.seed = 40u + (uint64_t)j;
  return o;
}

/* Runs every job ROUNDS times on rt; returns the number of mismatches or
 * failures (printed). */
static int run_jobs(DmatRuntime *rt, const char *who) {
  int bad = 0;
  float out[BATCH * MAX_DIM];
  for (int r = 0; r < ROUNDS; r++) {
    for (int j = 0; j < JOBS; j++) {
      DmatAttackOptions o = job(j);
      DmatStatus s = dmat_perturb(rt, &o, g_oa, BATCH * g_na, g_ov, BATCH * g_nv, BATCH, out,
                                  BATCH * g_nv);
      if (s != DMAT_STATUS_OK) {
        fprintf(stderr, "threads: %s job %d: %s\n", who, j, dmat_last_error());
        bad++;
      } else if (memcmp(out, g_want[j], BATCH * g_nv * sizeof(float)) != 0) {
        fprintf(stderr, "threads: %s job %d round %d differs from the single-threaded result\n",
                who, j, r);
        bad++;
      }
    }
  }
  return bad;
}

typedef struct {
  int id;
  DmatRuntime *shared; /* NULL: open an own runtime */
  int bad;
} Worker;

static void *work(void *arg) {
  Worker *w = arg;
  char who[64];
  snprintf(who, sizeof who, "thread %d (%s runtime)", w->id, w->shared ? "shared" : "own");
  DmatRuntime *rt = w->shared;
  if (rt == NULL && dmat_runtime_open(g_bundle, NULL, &rt) != DMAT_STATUS_OK) {
    fprintf(stderr, "threads: %s: %s\n", who, dmat_last_error());
    w->bad = 1;
    return NULL;
  }
  w->bad = run_jobs(rt, who);
  if (w->shared == NULL) {
    dmat_runtime_free(rt);
  }
  return NULL;
}

static int run_threads(int n, DmatRuntime *shared) {
  pthread_t tid[MAX_THREADS];
  Worker w[MAX_THREADS];
  int bad = 0;
  for (int t = 0; t < n; t++) {
    w[t] = (Worker){t, shared, 0};
    if (pthread_create(&tid[t], NULL, work, &w[t]) != 0) {
      fprintf(stderr, "threads: pthread_create failed\n");
      return 1;
    }
  }
  for (int t = 0; t < n; t++) {
    pthread_join(tid[t], NULL);
    bad += w[t].bad;
  }
  return bad;
}

int main(int argc, char **argv) {
  if (argc < 2 || argc > 3) {
    fprintf(stderr, "usage: %s BUNDLE_DIR [THREADS]\n", argv[0]);
    return 2;
  }
  g_bundle = argv[1];
  int n = argc == 3 ? atoi(argv[2]) : 4;
  if (n < 1 || n > MAX_THREADS) {
    fprintf(stderr, "threads: THREADS must be in 1..%d\n", MAX_THREADS);
    return 2;
  }
  DmatRuntime *rt = NULL;
  if (dmat_runtime_open(g_bundle, NULL, &rt) != DMAT_STATUS_OK) {
    fprintf(stderr, "threads: %s\n", dmat_last_error());
    return 1;
  }
  DmatInfo info;
  dmat_runtime_info(rt, &info);
  if (info.obs_att > MAX_DIM || info.obs_vic > MAX_DIM) {
    fprintf(stderr, "threads: observations larger than %d\n", MAX_DIM);
    dmat_runtime_free(rt);
    return 1;
  }
  g_na = info.obs_att;
  g_nv = info.obs_vic;
  fill(g_oa, BATCH * g_na, 1u);
  fill(g_ov, BATCH * g_nv, 2u);
  for (int j = 0; j < JOBS; j++) {
    DmatAttackOptions o = job(j);
    if (dmat_perturb(rt, &o, g_oa, BATCH * g_na, g_ov, BATCH * g_nv, BATCH, g_want[j],
                     BATCH * g_nv) != DMAT_STATUS_OK) {
      fprintf(stderr, "threads: single-threaded job %d: %s\n", j, dmat_last_error());
      dmat_runtime_free(rt);
      return 1;
    }
  }
  int bad_own = run_threads(n, NULL);
  int bad_shared = run_threads(n, rt);
  dmat_runtime_free(rt);
  printf("threads: %d threads x %d rounds x %d attacks, own runtimes: %s; one shared runtime: %s\n",
         n, ROUNDS, JOBS, bad_own ? "MISMATCH" : "equal to single-threaded",
         bad_shared ? "MISMATCH" : "equal to single-threaded");
  return bad_own || bad_shared ? 1 : 0;
}
