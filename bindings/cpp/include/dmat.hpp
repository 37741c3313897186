// dmat.hpp: header-only C++ RAII wrapper over the C API of libdmat (dmat.h).
//
//   dmat::Runtime rt("onnx/my-game/dmat");              // throws dmat::Error
//   // or rt(dir, dmat::OpenOptions{"", 1, dmat::Backend::native}); see backend_for()
//   std::vector<float> a = rt.act(dmat::Agent::victim, obs_vic);
//   std::vector<float> seen = rt.perturb(obs_att, obs_vic, dmat::attack_options());
//   auto results = rt.check(obs_att, obs_vic, &prev);    // one DmatCheckResult per row
//
// C++17 or later; with C++20, dmat::span is std::span. Arrays are flat,
// row-major [batch x dim]; the batch is the input's size divided by the
// agent's observation size, and every size is checked by libdmat (one that
// is no multiple, or a short output, throws dmat::Error with status
// DMAT_STATUS_LENGTH; an empty input DMAT_STATUS_INVALID_ARGUMENT). Every failure
// throws dmat::Error carrying the status and dmat_last_error()'s message.
// Link with -ldmat.
#ifndef DMAT_HPP
#define DMAT_HPP

#include "dmat.h"

#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#if __cplusplus >= 202002L && defined(__has_include)
#if __has_include(<span>)
#include <span>
#define DMAT_HPP_STD_SPAN 1
#endif
#endif

namespace dmat {

#ifdef DMAT_HPP_STD_SPAN
template <class T>
using span = std::span<T>;
#else
/// A minimal std::span stand-in for C++17: a pointer and a count.
template <class T>
class span {
 public:
  constexpr span() noexcept = default;
  constexpr span(T *data, std::size_t size) noexcept : data_(data), size_(size) {}
  template <std::size_t N>
  constexpr span(T (&array)[N]) noexcept : data_(array), size_(N) {}
  /// Any contiguous container with data() and size() (std::vector, std::array, ...);
  /// a temporary one lives until the end of the full expression, as with std::span.
  template <class C, class = std::enable_if_t<std::is_convertible_v<
                         decltype(std::declval<C &>().data()), T *>>>
  constexpr span(C &&c) noexcept : data_(c.data()), size_(c.size()) {}
  constexpr T *data() const noexcept { return data_; }
  constexpr std::size_t size() const noexcept { return size_; }
  constexpr bool empty() const noexcept { return size_ == 0; }
  constexpr T &operator[](std::size_t i) const noexcept { return data_[i]; }
  constexpr T *begin() const noexcept { return data_; }
  constexpr T *end() const noexcept { return data_ + size_; }

 private:
  T *data_ = nullptr;
  std::size_t size_ = 0;
};
#endif

/// A failed dmat call: the status code and libdmat's message.
class Error : public std::runtime_error {
 public:
  Error(DmatStatus status, const std::string &message)
      : std::runtime_error(message), status_(status) {}
  /// The C status, e.g. DMAT_STATUS_LENGTH.
  DmatStatus status() const noexcept { return status_; }
  /// Its C name, e.g. "DMAT_STATUS_LENGTH".
  const char *status_name() const noexcept { return dmat_status_name(status_); }

 private:
  DmatStatus status_;
};

/// Throws dmat::Error for a failing status, with dmat_last_error().
inline void check_status(DmatStatus status) {
  if (status != DMAT_STATUS_OK) {
    throw Error(status, dmat_last_error());
  }
}

/// Throws if the loaded libdmat implements another ABI than this header.
inline void check_abi() {
  if (dmat_abi_version() != DMAT_ABI_VERSION) {
    throw Error(DMAT_STATUS_LIBRARY, "libdmat implements C ABI version " +
                                         std::to_string(dmat_abi_version()) + ", dmat.h is " +
                                         std::to_string(DMAT_ABI_VERSION));
  }
}

enum class Agent : std::uint32_t { attacker = DMAT_AGENT_ATTACKER, victim = DMAT_AGENT_VICTIM };

enum class Attack : std::uint32_t {
  random = DMAT_ATTACK_RANDOM,
  vdiff = DMAT_ATTACK_VDIFF,
  mad = DMAT_ATTACK_MAD,
  rs = DMAT_ATTACK_RS,
  rs_mad = DMAT_ATTACK_RS_MAD,
  fla = DMAT_ATTACK_FLA,
};

/// Which objective Attack::fla maximises (DmatFlaReading): literal, from
/// the perturbed pair, or consequence, through the victim's perturbed
/// action from the true pair (horizon >= 1).
enum class FlaReading : std::uint32_t {
  literal = DMAT_FLA_READING_LITERAL,
  consequence = DMAT_FLA_READING_CONSEQUENCE,
};

/// Which executor runs a runtime's calls (DmatBackend): automatic (native
/// for small batches, ONNX Runtime for large ones), native or ort.
enum class Backend : std::uint32_t {
  automatic = DMAT_BACKEND_AUTO,
  native = DMAT_BACKEND_NATIVE,
  ort = DMAT_BACKEND_ORT,
};

/// The defaults of dmat_attack_options_default() for an attack (eps 1.5,
/// 5 steps, step eps/steps, horizon 1, auto start, seed 0, mad_weight 1,
/// the literal reading of fla unless `reading` says otherwise).
inline DmatAttackOptions attack_options(Attack kind = Attack::fla,
                                        FlaReading reading = FlaReading::literal) {
  DmatAttackOptions o;
  dmat_attack_options_default(&o);
  o.kind = static_cast<DmatAttack>(kind);
  o.reading = static_cast<DmatFlaReading>(reading);
  return o;
}

/// The defaults of dmat_check_options_default().
inline DmatCheckOptions check_options() {
  DmatCheckOptions o;
  dmat_check_options_default(&o);
  return o;
}

/// How to open a runtime (DmatOpenOptions): empty ort_library means
/// $ORT_DYLIB_PATH, then beside libdmat.
struct OpenOptions {
  std::string ort_library;
  std::uint32_t intra_threads = 1;
  Backend backend = Backend::automatic;
};

/// The previous step, for check()'s dynamics residual.
struct Previous {
  span<const float> obs_att, obs_vic, act_att, act_vic;
};

/// An opened bundle; move-only, freed by its destructor.
class Runtime {
 public:
  explicit Runtime(const std::string &bundle_dir, const OpenOptions &options = {}) {
    DmatOpenOptions o{options.ort_library.empty() ? nullptr : options.ort_library.c_str(),
                      options.intra_threads, static_cast<DmatBackend>(options.backend)};
    check_status(dmat_runtime_open(bundle_dir.c_str(), &o, &rt_));
    check_status(dmat_runtime_info(rt_, &info_));
  }
  Runtime(const Runtime &) = delete;
  Runtime &operator=(const Runtime &) = delete;
  Runtime(Runtime &&other) noexcept : rt_(std::exchange(other.rt_, nullptr)), info_(other.info_) {}
  Runtime &operator=(Runtime &&other) noexcept {
    if (this != &other) {
      dmat_runtime_free(rt_);
      rt_ = std::exchange(other.rt_, nullptr);
      info_ = other.info_;
    }
    return *this;
  }
  ~Runtime() { dmat_runtime_free(rt_); }

  /// The C handle, for calls this wrapper does not cover (still owned here).
  DmatRuntime *get() const noexcept { return rt_; }
  /// Sizes of the bundle.
  const DmatInfo &info() const noexcept { return info_; }

  /// The backend asked for at open.
  Backend backend() const {
    DmatBackend out = DMAT_BACKEND_AUTO;
    check_status(dmat_runtime_backend(rt_, &out));
    return static_cast<Backend>(out);
  }
  /// The executor a call of `batch` rows runs on: Backend::native or Backend::ort.
  Backend backend_for(std::size_t batch) const {
    DmatBackend out = DMAT_BACKEND_AUTO;
    check_status(dmat_runtime_backend_for(rt_, batch, &out));
    return static_cast<Backend>(out);
  }

  /// Indices of the victim observation entries an attack may change.
  std::vector<std::size_t> opponent_block() const {
    std::vector<std::size_t> out(info_.opponent_block_len);
    check_status(dmat_runtime_opponent_block(rt_, out.data(), out.size()));
    return out;
  }

  std::size_t obs_dim(Agent agent) const noexcept {
    return agent == Agent::attacker ? info_.obs_att : info_.obs_vic;
  }
  std::size_t act_dim(Agent agent) const noexcept {
    return agent == Agent::attacker ? info_.act_att : info_.act_vic;
  }

  /// Deterministic actions into `actions` (batch x act_dim).
  void act(Agent agent, span<const float> obs, span<float> actions) {
    check_status(dmat_act(rt_, static_cast<DmatAgent>(agent), obs.data(), obs.size(),
                          batch_of(obs, obs_dim(agent)), actions.data(), actions.size()));
  }
  /// Deterministic actions (batch x act_dim).
  std::vector<float> act(Agent agent, span<const float> obs) {
    std::vector<float> out(batch_of(obs, obs_dim(agent)) * act_dim(agent));
    act(agent, obs, span<float>(out.data(), out.size()));
    return out;
  }

  /// Values into `values` (batch).
  void value(Agent agent, span<const float> obs, span<float> values) {
    check_status(dmat_value(rt_, static_cast<DmatAgent>(agent), obs.data(), obs.size(),
                            batch_of(obs, obs_dim(agent)), values.data(), values.size()));
  }
  /// Values (batch).
  std::vector<float> value(Agent agent, span<const float> obs) {
    std::vector<float> out(batch_of(obs, obs_dim(agent)));
    value(agent, obs, span<float>(out.data(), out.size()));
    return out;
  }

  /// The victim observation perturbed on the opponent block, into `out`
  /// (batch x obs_vic; must not overlap the inputs).
  void perturb(span<const float> obs_att, span<const float> obs_vic, span<float> out,
               const DmatAttackOptions &options = attack_options()) {
    check_status(dmat_perturb(rt_, &options, obs_att.data(), obs_att.size(), obs_vic.data(),
                              obs_vic.size(), batch_of(obs_vic, info_.obs_vic), out.data(),
                              out.size()));
  }
  /// The victim observation perturbed on the opponent block (batch x obs_vic).
  std::vector<float> perturb(span<const float> obs_att, span<const float> obs_vic,
                             const DmatAttackOptions &options = attack_options()) {
    std::vector<float> out(obs_vic.size());
    perturb(obs_att, obs_vic, span<float>(out.data(), out.size()), options);
    return out;
  }

  /// Online check, one result per row; `prev` (nullable) gives the
  /// residual, `filtered` (batch x obs_vic, with options.filter = 1 and
  /// prev) receives the filtered victim observation.
  std::vector<DmatCheckResult> check(span<const float> obs_att, span<const float> obs_vic,
                                     const Previous *prev = nullptr,
                                     const DmatCheckOptions &options = check_options(),
                                     span<float> filtered = {}) {
    const std::size_t batch = batch_of(obs_vic, info_.obs_vic);
    std::vector<DmatCheckResult> out(batch);
    const Previous none{};
    const Previous &p = prev ? *prev : none;
    check_status(dmat_check(rt_, &options, obs_att.data(), obs_att.size(), obs_vic.data(),
                            obs_vic.size(), p.obs_att.data(), p.obs_att.size(), p.obs_vic.data(),
                            p.obs_vic.size(), p.act_att.data(), p.act_att.size(),
                            p.act_vic.data(), p.act_vic.size(), batch, out.data(), out.size(),
                            filtered.empty() ? nullptr : filtered.data(), filtered.size()));
    return out;
  }

 private:
  // The batch an input holds; a size that is no multiple of dim is rounded
  // up, so libdmat refuses it with DMAT_STATUS_LENGTH naming the count.
  static std::size_t batch_of(span<const float> x, std::size_t dim) noexcept {
    return dim == 0 ? 0 : (x.size() + dim - 1) / dim;
  }

  DmatRuntime *rt_ = nullptr;
  DmatInfo info_{};
};

}  // namespace dmat

#endif  // DMAT_HPP
