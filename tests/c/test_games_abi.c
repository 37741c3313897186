/* The games' C ABI from C: include/dmat_games.h compiled as C11 with every
 * warning an error, linked against libdmat_games.so, and played. Each game
 * of a batch of 4 Sumo Ants episodes is played to its end and reset by
 * mask; every output is checked against the rules (one winner per decided
 * episode, +-1000 to the two sides on its deciding step, the shaping's
 * parts summing to it), and bad arguments are refused with their status
 * and a message. Exits 0 and prints a summary line when all holds. */

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "dmat_games.h"

#define N 4

static int failures = 0;

#define CHECK(cond, ...)                                  \
  do {                                                    \
    if (!(cond)) {                                        \
      fprintf(stderr, "%s:%d: ", __FILE__, __LINE__);     \
      fprintf(stderr, __VA_ARGS__);                       \
      fprintf(stderr, "\n");                              \
      failures++;                                         \
    }                                                     \
  } while (0)

int main(void) {
  CHECK(dmat_games_abi_version() == DMAT_GAMES_ABI_VERSION, "ABI version");
  DmatGames *g = NULL;
  DmatGamesStatus s = dmat_games_open("sumo-pandas", N, NULL, &g);
  CHECK(s == DMAT_GAMES_STATUS_INVALID_ARGUMENT && g == NULL, "unknown game: %u", (unsigned)s);
  CHECK(strstr(dmat_games_last_error(), "sumo-pandas") != NULL, "message: %s", dmat_games_last_error());

  DmatGamesOptions o = dmat_games_default_options();
  o.threads = 2;
  s = dmat_games_open("sumo-ants", N, &o, &g);
  CHECK(s == DMAT_GAMES_STATUS_OK, "open: %s", dmat_games_last_error());
  if (s != DMAT_GAMES_STATUS_OK) return 1;
  DmatGamesInfo info;
  CHECK(dmat_games_info(g, &info) == DMAT_GAMES_STATUS_OK, "info");
  CHECK(info.games == N && info.obs_dim[0] == 110 && info.act_dim[1] == 8, "shape");
  size_t d0 = info.obs_dim[0], d1 = info.obs_dim[1], a0 = info.act_dim[0], a1 = info.act_dim[1];
  float *obs0 = calloc(N * d0, sizeof(float)), *obs1 = calloc(N * d1, sizeof(float));
  float *act0 = calloc(N * a0, sizeof(float)), *act1 = calloc(N * a1, sizeof(float));
  double outcome[2 * N], shaping[2 * N], parts[2 * N * DMAT_GAMES_SHAPING_PARTS];
  uint8_t term[N], trunc[N], mask[N];
  int32_t winner[N];
  uint64_t seeds[N] = {1, 2, 3, 4};
  CHECK(dmat_games_reset(g, seeds, N, NULL, 0, obs0, N * d0, obs1, N * d1) == DMAT_GAMES_STATUS_OK,
        "reset: %s", dmat_games_last_error());
  DmatGamesStep out = {obs0, N * d0, obs1, N * d1, outcome, 2 * N, shaping, 2 * N,
                       parts, 2 * N * DMAT_GAMES_SHAPING_PARTS, term, N, trunc, N, winner, N};

  /* A NaN action is refused, and the short obs buffer too. */
  act1[3] = NAN;
  s = dmat_games_step(g, act0, N * a0, act1, N * a1, &out);
  CHECK(s == DMAT_GAMES_STATUS_NON_FINITE, "NaN: %u", (unsigned)s);
  act1[3] = 0.0f;
  out.obs0_len = N * d0 - 1;
  s = dmat_games_step(g, act0, N * a0, act1, N * a1, &out);
  CHECK(s == DMAT_GAMES_STATUS_LENGTH && strstr(dmat_games_last_error(), "out.obs0") != NULL,
        "short obs0: %s", dmat_games_last_error());
  out.obs0_len = N * d0;

  int episodes = 0, decided = 0;
  uint64_t next = 100;
  for (int t = 0; t < 1500; t++) {
    for (size_t k = 0; k < N * a0; k++) act0[k] = (float)sin(0.1 * t + (double)k);
    for (size_t k = 0; k < N * a1; k++) act1[k] = (float)cos(0.13 * t + (double)k);
    s = dmat_games_step(g, act0, N * a0, act1, N * a1, &out);
    CHECK(s == DMAT_GAMES_STATUS_OK, "step %d: %s", t, dmat_games_last_error());
    if (s != DMAT_GAMES_STATUS_OK) break;
    int any = 0;
    for (int i = 0; i < N; i++) {
      for (int a = 0; a < 2; a++) {
        double sum = 0.0;
        for (int p = 0; p < DMAT_GAMES_SHAPING_PARTS; p++) sum += parts[(2 * i + a) * 3 + p];
        CHECK(fabs(sum - shaping[2 * i + a]) < 1e-9, "parts of game %d agent %d", i, a);
      }
      if (winner[i] >= 0) {
        decided++;
        CHECK(term[i], "a winner ends the episode");
        CHECK(outcome[2 * i + winner[i]] == 1000.0 && outcome[2 * i + 1 - winner[i]] == -1000.0,
              "outcome of game %d", i);
      } else {
        CHECK(outcome[2 * i] == 0.0 && outcome[2 * i + 1] == 0.0, "no winner, no outcome");
      }
      mask[i] = term[i] || trunc[i];
      if (mask[i]) {
        episodes++;
        seeds[i] = next++;
        any = 1;
      }
    }
    if (any) {
      s = dmat_games_reset(g, seeds, N, mask, N, obs0, N * d0, obs1, N * d1);
      CHECK(s == DMAT_GAMES_STATUS_OK, "reset by mask: %s", dmat_games_last_error());
    }
  }
  CHECK(episodes >= N, "only %d episodes ended", episodes);
  dmat_games_free(g);
  dmat_games_free(NULL);
  free(obs0), free(obs1), free(act0), free(act1);
  if (failures) {
    fprintf(stderr, "test_games_abi: %d failures\n", failures);
    return 1;
  }
  printf("test_games_abi: %d episodes ended (%d decided), every output by the rules\n", episodes, decided);
  return 0;
}
