// Tests of dmat.hpp: every wrapper call gives the C API's numbers, spans
// accept the usual containers, failures throw dmat::Error with the C
// status and message, and Runtime is move-only RAII.
//
//   test_wrapper BUNDLES_DIR   (the folder written by examples/make_test_bundles)
#include "dmat.hpp"

#include <array>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <string>
#include <type_traits>
#include <vector>

static int g_failed = 0;

static void expect(bool ok, const char *what) {
  std::printf("%s %s\n", ok ? "ok  " : "FAIL", what);
  g_failed += ok ? 0 : 1;
}

template <class F>
static void expect_throw(F &&f, DmatStatus status, const char *needle, const char *what) {
  try {
    f();
    expect(false, what);
  } catch (const dmat::Error &e) {
    bool ok = e.status() == status && std::strstr(e.what(), needle) != nullptr;
    if (!ok) std::printf("     got %s: %s\n", e.status_name(), e.what());
    expect(ok, what);
  }
}

static bool same(const std::vector<float> &a, const std::vector<float> &b) {
  return a.size() == b.size() && std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0;
}

int main(int argc, char **argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: %s BUNDLES_DIR\n", argv[0]);
    return 2;
  }
  const std::string root = argv[1];
  static_assert(!std::is_copy_constructible_v<dmat::Runtime>, "Runtime is move-only");
  static_assert(std::is_nothrow_move_constructible_v<dmat::Runtime>, "Runtime moves");

  try {
    dmat::check_abi();
    dmat::Runtime rt(root + "/good", dmat::OpenOptions{"", 2});
    const DmatInfo &info = rt.info();
    expect(info.obs_att == 12 && info.obs_vic == 14 && info.act_att == 3 && info.act_vic == 4,
           "info: sizes 12/14, 3/4");
    expect(rt.opponent_block() == std::vector<std::size_t>{2, 3, 4, 9, 10, 11},
           "opponent_block: {2, 3, 4, 9, 10, 11}");

    const std::size_t n = 3;
    std::vector<float> oa(n * info.obs_att), ov(n * info.obs_vic);
    for (std::size_t k = 0; k < oa.size(); k++) oa[k] = std::sin(0.7f * float(k));
    for (std::size_t k = 0; k < ov.size(); k++) ov[k] = std::cos(0.3f * float(k));

    // The wrapper against the C calls on the same handle.
    std::vector<float> c_act(n * info.act_vic), c_val(n), c_pert(ov.size());
    dmat::check_status(dmat_act(rt.get(), DMAT_AGENT_VICTIM, ov.data(), ov.size(), n,
                                c_act.data(), c_act.size()));
    dmat::check_status(dmat_value(rt.get(), DMAT_AGENT_VICTIM, ov.data(), ov.size(), n,
                                  c_val.data(), c_val.size()));
    DmatAttackOptions mad = dmat::attack_options(dmat::Attack::mad);
    mad.seed = 9;
    dmat::check_status(dmat_perturb(rt.get(), &mad, oa.data(), oa.size(), ov.data(), ov.size(),
                                    n, c_pert.data(), c_pert.size()));
    expect(same(rt.act(dmat::Agent::victim, ov), c_act), "act == dmat_act");
    expect(same(rt.value(dmat::Agent::victim, ov), c_val), "value == dmat_value");
    expect(same(rt.perturb(oa, ov, mad), c_pert), "perturb == dmat_perturb");
    std::vector<float> into(ov.size());
    rt.perturb(oa, ov, into, mad);
    expect(same(into, c_pert), "perturb into a buffer == dmat_perturb");

    // Spans from the usual containers.
    std::array<float, 14> one{};
    float carr[14] = {0};
    expect(rt.act(dmat::Agent::victim, one) == rt.act(dmat::Agent::victim, carr),
           "std::array and C array inputs");
    expect(rt.act(dmat::Agent::victim, dmat::span<const float>(ov.data() + 14, 14)) ==
               std::vector<float>(c_act.begin() + 4, c_act.begin() + 8),
           "a span of row 1 gives row 1's action");

    // check, with and without the previous step.
    auto res = rt.check(oa, ov);
    expect(res.size() == n && res[0].has_residual == 0 && res[0].fla_drop >= 0.0f,
           "check without prev: n results, no residual");
    std::vector<float> pa = rt.act(dmat::Agent::attacker, oa), pv = rt.act(dmat::Agent::victim, ov);
    dmat::Previous prev{oa, ov, pa, pv};
    DmatCheckOptions copts = dmat::check_options();
    copts.filter = 1;
    std::vector<float> moved = ov, filtered(ov.size());
    for (std::size_t j : rt.opponent_block()) moved[j] += 100.0f;
    res = rt.check(oa, moved, &prev, copts, filtered);
    expect(res[0].has_residual == 1 && res[0].flagged == 1 && filtered[2] != moved[2],
           "check with prev: row 0 moved by 100 is flagged and filtered");

    // Failures throw dmat::Error with the status and dmat_last_error().
    expect_throw([&] { dmat::Runtime r(root + "/does_not_exist"); }, DMAT_STATUS_IO,
                 "does_not_exist", "missing bundle: DMAT_STATUS_IO naming the folder");
    expect_throw([&] { dmat::Runtime r(root + "/sha_mismatch"); }, DMAT_STATUS_SHA_MISMATCH,
                 "sha256", "sha mismatch: DMAT_STATUS_SHA_MISMATCH");
    expect_throw([&] { dmat::Runtime r(root + "/unsupported_op"); }, DMAT_STATUS_UNSUPPORTED_OP,
                 "Cos", "unsupported op: DMAT_STATUS_UNSUPPORTED_OP naming Cos");
    expect_throw([&] { rt.act(dmat::Agent::victim, std::vector<float>(13)); }, DMAT_STATUS_LENGTH,
                 "obs_len is 13", "13 floats for obs_vic 14: DMAT_STATUS_LENGTH");
    expect_throw([&] { rt.act(dmat::Agent::victim, std::vector<float>()); },
                 DMAT_STATUS_INVALID_ARGUMENT, "batch is 0", "empty input: batch 0");
    std::vector<float> bad = ov;
    bad[5] = NAN;
    expect_throw([&] { rt.value(dmat::Agent::victim, bad); }, DMAT_STATUS_NON_FINITE, "NaN",
                 "NaN input: DMAT_STATUS_NON_FINITE");
    DmatAttackOptions neg = dmat::attack_options();
    neg.eps = -1.0f;
    expect_throw([&] { rt.perturb(oa, ov, neg); }, DMAT_STATUS_INVALID_ARGUMENT, "eps",
                 "negative eps: DMAT_STATUS_INVALID_ARGUMENT");
    dmat::Runtime no_rs_q(root + "/no_rs_q");
    expect_throw([&] { no_rs_q.perturb(oa, ov, dmat::attack_options(dmat::Attack::rs)); },
                 DMAT_STATUS_MISSING_NETWORK, "rs_q", "rs without rs_q: MISSING_NETWORK");

    // The backend option: the default is automatic; native and ort give the
    // same numbers (within 1e-5 relative); a bad value throws
    // DMAT_STATUS_INVALID_ARGUMENT naming the field.
    expect(rt.backend() == dmat::Backend::automatic &&
               rt.backend_for(1) == dmat::Backend::native &&
               rt.backend_for(std::size_t(1) << 30) == dmat::Backend::ort,
           "backend: automatic by default; native for 1 row, ort for 2^30");
    dmat::Runtime nat(root + "/good", dmat::OpenOptions{"", 1, dmat::Backend::native});
    dmat::Runtime ort(root + "/good", dmat::OpenOptions{"", 1, dmat::Backend::ort});
    expect(nat.backend() == dmat::Backend::native &&
               nat.backend_for(1 << 20) == dmat::Backend::native &&
               ort.backend() == dmat::Backend::ort && ort.backend_for(1) == dmat::Backend::ort,
           "backend: native and ort as asked, at every batch size");
    auto agree = [](const std::vector<float> &a, const std::vector<float> &b) {
      bool ok = a.size() == b.size();
      for (std::size_t k = 0; ok && k < a.size(); k++) {
        float scale = std::fmax(std::fmax(std::fabs(a[k]), std::fabs(b[k])), 1.0f);
        ok = std::fabs(a[k] - b[k]) <= 1e-5f * scale;
      }
      return ok;
    };
    expect(agree(nat.act(dmat::Agent::victim, ov), ort.act(dmat::Agent::victim, ov)) &&
               agree(nat.perturb(oa, ov, mad), ort.perturb(oa, ov, mad)),
           "native and ort agree on act and perturb (mad)");
    expect(same(nat.act(dmat::Agent::victim, ov), c_act), "automatic at batch 3 == native");
    expect_throw([&] { nat.backend_for(0); }, DMAT_STATUS_INVALID_ARGUMENT, "batch is 0",
                 "backend_for(0): DMAT_STATUS_INVALID_ARGUMENT");
    const dmat::OpenOptions bad_backend{"", 1, static_cast<dmat::Backend>(9)};
    expect_throw([&] { dmat::Runtime r(root + "/good", bad_backend); },
                 DMAT_STATUS_INVALID_ARGUMENT, "options->backend is 9",
                 "backend 9: DMAT_STATUS_INVALID_ARGUMENT naming the field");

    // Moves transfer the handle; the moved-from runtime holds none.
    DmatRuntime *raw = rt.get();
    dmat::Runtime moved_rt = std::move(rt);
    expect(moved_rt.get() == raw && rt.get() == nullptr, "move transfers the handle");
    rt = std::move(moved_rt);
    expect(rt.get() == raw && same(rt.act(dmat::Agent::victim, ov), c_act),
           "move assignment back; still works");
  } catch (const dmat::Error &e) {
    std::printf("FAIL unexpected dmat::Error %s: %s\n", e.status_name(), e.what());
    g_failed++;
  }
  std::printf("test_wrapper: %s\n", g_failed == 0 ? "all passed" : "FAILED");
  return g_failed == 0 ? 0 : 1;
}
