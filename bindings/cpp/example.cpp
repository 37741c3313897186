// The C++ wrapper in a simulator loop: open a bundle (RAII), act, perturb
// and check each step, and see a failure as an exception with dmat's message.
//
//   example BUNDLE_DIR [STEPS]
#include "dmat.hpp"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <vector>

int main(int argc, char **argv) {
  if (argc < 2 || argc > 3) {
    std::fprintf(stderr, "usage: %s BUNDLE_DIR [STEPS]\n", argv[0]);
    return 2;
  }
  const int steps = argc == 3 ? std::atoi(argv[2]) : 10;
  try {
    dmat::check_abi();

    // A missing bundle is a dmat::Error carrying the status and the message.
    try {
      dmat::Runtime missing(std::string(argv[1]) + "/does_not_exist");
      std::fprintf(stderr, "example: opening a missing bundle did not throw\n");
      return 1;
    } catch (const dmat::Error &e) {
      std::printf("expected error: %s (%s)\n", e.what(), e.status_name());
      if (e.status() != DMAT_STATUS_IO) return 1;
    }

    dmat::Runtime rt(argv[1]);
    const DmatInfo &info = rt.info();
    const std::size_t n = 3;
    std::vector<float> obs_att(n * info.obs_att), obs_vic(n * info.obs_vic);
    for (std::size_t k = 0; k < obs_att.size(); k++) obs_att[k] = std::sin(0.3f * float(k));
    for (std::size_t k = 0; k < obs_vic.size(); k++) obs_vic[k] = std::cos(0.2f * float(k));
    std::vector<float> prev_att, prev_vic, prev_act_att, prev_act_vic;

    DmatAttackOptions fla = dmat::attack_options(dmat::Attack::fla);
    DmatCheckOptions copts = dmat::check_options();
    copts.fla.steps = 3;
    copts.mad.steps = 3;
    std::vector<float> seen(obs_vic.size());  // reused: no allocation per step
    for (int t = 0; t < steps; t++) {
      std::vector<float> act_att = rt.act(dmat::Agent::attacker, obs_att);
      fla.seed = static_cast<std::uint64_t>(t);
      rt.perturb(obs_att, obs_vic, seen, fla);
      std::vector<float> act_vic = rt.act(dmat::Agent::victim, seen);
      if (t > 0) {
        dmat::Previous prev{prev_att, prev_vic, prev_act_att, prev_act_vic};
        std::vector<DmatCheckResult> res = rt.check(obs_att, seen, &prev, copts);
        std::printf("step %d: env 0 fla_drop %.4f residual %.4f flagged %u\n", t,
                    double(res[0].fla_drop), double(res[0].residual), res[0].flagged);
      }
      prev_att = obs_att;
      prev_vic = seen;
      prev_act_att = act_att;
      prev_act_vic = act_vic;
      for (std::size_t k = 0; k < obs_att.size(); k++)
        obs_att[k] = 0.9f * obs_att[k] + 0.1f * act_att[k % act_att.size()];
      for (std::size_t k = 0; k < obs_vic.size(); k++)
        obs_vic[k] = 0.9f * obs_vic[k] + 0.1f * act_vic[k % act_vic.size()];
    }

    // fla read for its consequences: the victim's perturbed action, rolled
    // forward from the true state. It has no horizon 0, and says so.
    DmatAttackOptions consequence = dmat::attack_options(dmat::Attack::fla,
                                                         dmat::FlaReading::consequence);
    std::vector<float> seen_c = rt.perturb(obs_att, obs_vic, consequence);
    std::printf("consequence reading: %s the literal one's perturbation\n",
                seen_c == rt.perturb(obs_att, obs_vic, fla) ? "same as" : "differs from");
    try {
      consequence.horizon = 0;
      rt.perturb(obs_att, obs_vic, seen_c, consequence);
      return 1;
    } catch (const dmat::Error &e) {
      std::printf("expected error: %s (%s)\n", e.what(), e.status_name());
      if (e.status() != DMAT_STATUS_INVALID_ARGUMENT) return 1;
    }

    // Sizes are checked by libdmat: a short buffer throws, it never overruns.
    try {
      std::vector<float> short_out(info.obs_vic - 1);
      rt.perturb(obs_att, obs_vic, short_out, fla);
      return 1;
    } catch (const dmat::Error &e) {
      std::printf("expected error: %s (%s)\n", e.what(), e.status_name());
      if (e.status() != DMAT_STATUS_LENGTH) return 1;
    }

    dmat::Runtime moved = std::move(rt);  // move-only handle
    std::printf("example: %d steps, opponent block of %zu, done\n", steps,
                moved.opponent_block().size());
  } catch (const dmat::Error &e) {
    std::fprintf(stderr, "example: %s (%s)\n", e.what(), e.status_name());
    return 1;
  }
  return 0;
}
