/*
 * Leak check: N cycles of open -> act -> perturb -> free on one bundle (and
 * a check on every 10th cycle, from the first), so that a leak per cycle
 * shows up N times under valgrind or LeakSanitizer.
 *
 *   cycles BUNDLE_DIR [N [MAX_GROWTH_KIB]]   (N defaults to 1000)
 *
 * Leaks of memory that stays referenced (a cache that grows with every
 * runtime) are invisible to leak checkers, so the resident set size is
 * also measured after the first tenth of the cycles (allocator and ONNX
 * Runtime warmed up) and at the end; with MAX_GROWTH_KIB, a larger growth
 * fails. Compiled with -DCYCLES_LEAK_ON_PURPOSE the last runtime is not
 * freed: a negative control showing that the leak checker sees a leak.
 *
 * Exits 0 when every call succeeded, 1 otherwise (the message is printed).
 */
#include "dmat.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MAX_DIM 256

/* Resident set size in KiB (Linux /proc/self/statm), or -1. */
static long rss_kib(void) {
  FILE *f = fopen("/proc/self/statm", "r");
  long size = 0, resident = -1;
  if (f != NULL) {
    if (fscanf(f, "%ld %ld", &size, &resident) != 2) {
      resident = -1;
    }
    fclose(f);
  }
  return resident < 0 ? -1 : resident * 4;
}

int main(int argc, char **argv) {
  if (argc < 2 || argc > 4) {
    fprintf(stderr, "usage: %s BUNDLE_DIR [CYCLES [MAX_GROWTH_KIB]]\n", argv[0]);
    return 2;
  }
  long cycles = argc >= 3 ? strtol(argv[2], NULL, 10) : 1000;
  long max_growth = argc == 4 ? strtol(argv[3], NULL, 10) : -1;
  long warm = cycles / 10, rss_warm = -1;
  if (cycles < 1) {
    fprintf(stderr, "cycles: CYCLES must be >= 1\n");
    return 2;
  }
  static float obs_att[MAX_DIM], obs_vic[MAX_DIM], out[MAX_DIM];
  DmatAttackOptions opts;
  dmat_attack_options_default(&opts);
  opts.steps = 1;
  DmatCheckOptions check;
  dmat_check_options_default(&check);
  check.fla.steps = 1;
  check.mad.steps = 1;
  for (long c = 0; c < cycles; c++) {
    DmatRuntime *rt = NULL;
    if (dmat_runtime_open(argv[1], NULL, &rt) != DMAT_STATUS_OK) {
      fprintf(stderr, "cycle %ld: %s\n", c, dmat_last_error());
      return 1;
    }
    DmatInfo info;
    if (dmat_runtime_info(rt, &info) != DMAT_STATUS_OK || info.obs_att > MAX_DIM ||
        info.obs_vic > MAX_DIM || info.act_vic > MAX_DIM) {
      fprintf(stderr, "cycle %ld: bad info: %s\n", c, dmat_last_error());
      dmat_runtime_free(rt);
      return 1;
    }
    for (size_t j = 0; j < info.obs_att; j++) {
      obs_att[j] = (float)((long)j % 7 - 3) * 0.1f;
    }
    for (size_t j = 0; j < info.obs_vic; j++) {
      obs_vic[j] = (float)((long)j % 5 - 2) * 0.1f;
    }
    opts.seed = (uint64_t)c;
    DmatCheckResult res;
    DmatStatus s = dmat_act(rt, DMAT_AGENT_VICTIM, obs_vic, info.obs_vic, 1, out, info.act_vic);
    if (s == DMAT_STATUS_OK) {
      s = dmat_perturb(rt, &opts, obs_att, info.obs_att, obs_vic, info.obs_vic, 1, out,
                       info.obs_vic);
    }
    if (s == DMAT_STATUS_OK && c % 10 == 0) { /* check builds sessions of its own: every 10th */
      s = dmat_check(rt, &check, obs_att, info.obs_att, obs_vic, info.obs_vic, NULL, 0, NULL, 0,
                     NULL, 0, NULL, 0, 1, &res, 1, NULL, 0);
    }
#ifdef CYCLES_LEAK_ON_PURPOSE
    if (c == cycles - 1) {
      memset(&rt, 0, sizeof rt); /* forget the last runtime */
    }
#endif
    dmat_runtime_free(rt);
    if (c + 1 == warm) {
      rss_warm = rss_kib();
    }
    if (s != DMAT_STATUS_OK) {
      fprintf(stderr, "cycle %ld: %s\n", c, dmat_last_error());
      return 1;
    }
  }
  printf("cycles: %ld open/act/perturb/free cycles (check every 10th) ok\n", cycles);
  long rss_end = rss_kib();
  if (max_growth >= 0 && warm > 0 && rss_warm >= 0 && rss_end >= 0) {
    printf("cycles: resident %ld KiB after cycle %ld, %ld KiB after cycle %ld: growth %ld KiB "
           "(%.2f KiB per cycle)\n",
           rss_warm, warm, rss_end, cycles, rss_end - rss_warm,
           (double)(rss_end - rss_warm) / (double)(cycles - warm));
    if (max_growth >= 0 && rss_end - rss_warm > max_growth) {
      fprintf(stderr, "cycles: resident memory grew by %ld KiB, more than %ld KiB\n",
              rss_end - rss_warm, max_growth);
      return 1;
    }
  }
  return 0;
}
