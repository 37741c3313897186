/*
 * An example simulator loop in C: a batch of toy two-agent environments,
 * each step acting for both agents, attacking the victim's observation
 * with the forward-looking attack, acting on what the victim sees, and
 * checking the step against the previous one; then freeing everything.
 *
 *   simulator BUNDLE_DIR [STEPS]     (STEPS defaults to 20)
 *
 * The "physics" is a stand-in (each observation drifts towards the agents'
 * actions); a real simulator supplies its own observations. Exits 1 with
 * dmat's message if a call fails.
 */
#include "dmat.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define ENVS 4

/* Prints the failing call's message and returns 0 when status is not OK. */
static int ok(DmatStatus status, const char *call) {
  if (status == DMAT_STATUS_OK) {
    return 1;
  }
  fprintf(stderr, "simulator: %s failed: %s (%s)\n", call, dmat_last_error(),
          dmat_status_name(status));
  return 0;
}

/* Stand-in dynamics: each entry drifts towards an action entry. */
static void step_env(float *obs, size_t n_obs, const float *a, const float *b, size_t n_a,
                     size_t n_b) {
  for (size_t j = 0; j < n_obs; j++) {
    float push = (j % 2 == 0) ? a[j % n_a] : b[j % n_b];
    obs[j] = 0.9f * obs[j] + 0.1f * push;
  }
}

int main(int argc, char **argv) {
  if (argc < 2 || argc > 3) {
    fprintf(stderr, "usage: %s BUNDLE_DIR [STEPS]\n", argv[0]);
    return 2;
  }
  int steps = argc == 3 ? atoi(argv[2]) : 20;
  if (dmat_abi_version() != DMAT_ABI_VERSION) {
    fprintf(stderr, "simulator: libdmat has ABI %u, dmat.h %u\n", dmat_abi_version(),
            (unsigned)DMAT_ABI_VERSION);
    return 1;
  }

  DmatRuntime *rt = NULL;
  if (!ok(dmat_runtime_open(argv[1], NULL, &rt), "dmat_runtime_open")) {
    return 1;
  }
  DmatInfo info;
  dmat_runtime_info(rt, &info);
  const size_t n = ENVS, na = info.obs_att, nv = info.obs_vic, aa = info.act_att,
               av = info.act_vic;
  printf("dmat %s: bundle %s, obs %zu/%zu, act %zu/%zu, %zu perturbable victim entries\n",
         dmat_version(), argv[1], na, nv, aa, av, info.opponent_block_len);

  /* One allocation per array, reused every step. */
  float *obs_att = calloc(n * na, sizeof(float)), *obs_vic = calloc(n * nv, sizeof(float));
  float *prev_att = calloc(n * na, sizeof(float)), *prev_vic = calloc(n * nv, sizeof(float));
  float *act_att = calloc(n * aa, sizeof(float)), *act_vic = calloc(n * av, sizeof(float));
  float *seen_vic = calloc(n * nv, sizeof(float));
  DmatCheckResult *res = calloc(n, sizeof(DmatCheckResult));
  int status = 0;
  if (!obs_att || !obs_vic || !prev_att || !prev_vic || !act_att || !act_vic || !seen_vic ||
      !res) {
    fprintf(stderr, "simulator: out of memory\n");
    status = 1;
    goto done;
  }
  for (size_t k = 0; k < n * na; k++) obs_att[k] = 0.01f * (float)(k % 17) - 0.08f;
  for (size_t k = 0; k < n * nv; k++) obs_vic[k] = 0.01f * (float)(k % 13) - 0.06f;

  DmatAttackOptions attack;
  dmat_attack_options_default(&attack); /* fla, eps 1.5, 5 steps, h 1 */
  DmatCheckOptions check;
  dmat_check_options_default(&check);
  check.fla.steps = 3;
  check.mad.steps = 3;

  int flagged = 0;
  for (int t = 0; t < steps; t++) {
    /* The attacker acts on its clean observation; the victim sees an
     * adversarially perturbed one and acts on that. */
    attack.seed = (uint64_t)t;
    if (!ok(dmat_act(rt, DMAT_AGENT_ATTACKER, obs_att, n * na, n, act_att, n * aa), "dmat_act") ||
        !ok(dmat_perturb(rt, &attack, obs_att, n * na, obs_vic, n * nv, n, seen_vic, n * nv),
            "dmat_perturb") ||
        !ok(dmat_act(rt, DMAT_AGENT_VICTIM, seen_vic, n * nv, n, act_vic, n * av), "dmat_act")) {
      status = 1;
      goto done;
    }
    /* From the second step on, check what the victim sees against the
     * previous step under the dynamics model. */
    if (t > 0) {
      if (!ok(dmat_check(rt, &check, obs_att, n * na, seen_vic, n * nv, prev_att, n * na,
                         prev_vic, n * nv, act_att, n * aa, act_vic, n * av, n, res, n, NULL, 0),
              "dmat_check")) {
        status = 1;
        goto done;
      }
      for (size_t e = 0; e < n; e++) flagged += res[e].flagged != 0;
      if (t % 5 == 0 || t == steps - 1) {
        printf("step %3d: env 0 fla_drop %.4f mad_deviation %.4f residual %.4f flagged %u\n", t,
               (double)res[0].fla_drop, (double)res[0].mad_deviation, (double)res[0].residual,
               res[0].flagged);
      }
    }
    memcpy(prev_att, obs_att, n * na * sizeof(float));
    memcpy(prev_vic, seen_vic, n * nv * sizeof(float));
    for (size_t e = 0; e < n; e++) {
      step_env(obs_att + e * na, na, act_att + e * aa, act_vic + e * av, aa, av);
      step_env(obs_vic + e * nv, nv, act_vic + e * av, act_att + e * aa, av, aa);
    }
  }
  printf("simulator: %d steps x %zu environments, %d flagged checks\n", steps, n, flagged);

done:
  free(obs_att);
  free(obs_vic);
  free(prev_att);
  free(prev_vic);
  free(act_att);
  free(act_vic);
  free(seen_vic);
  free(res);
  dmat_runtime_free(rt);
  return status;
}
