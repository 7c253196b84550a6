// Seed derivation with std::seed_seq.
#include "sim/seed.h"

#include <array>
#include <random>
#include <vector>

namespace station::sim {

std::uint64_t derive_seed(std::uint64_t seed, std::string_view purpose) {
  std::vector<std::uint32_t> words = {static_cast<std::uint32_t>(seed),
                                      static_cast<std::uint32_t>(seed >> 32)};
  for (const char c : purpose) words.push_back(static_cast<unsigned char>(c));
  std::seed_seq seq(words.begin(), words.end());
  std::array<std::uint32_t, 2> out{};
  seq.generate(out.begin(), out.end());
  return (static_cast<std::uint64_t>(out[0]) << 32) | out[1];
}

}  // namespace station::sim
