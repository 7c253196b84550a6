// Independent, repeatable random streams derived from one user seed.
#pragma once

#include <cstdint>
#include <string_view>

namespace station::sim {

// A seed for the stream named `purpose` ("noise/left", "speckle/right", ...) of the run seeded
// with `seed`. Built with std::seed_seq, whose mixing the C++ standard specifies exactly, so the
// same (seed, purpose) gives the same stream on every platform, and different purposes give
// unrelated streams.
std::uint64_t derive_seed(std::uint64_t seed, std::string_view purpose);

}  // namespace station::sim
