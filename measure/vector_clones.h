// STATION_VECTOR_CLONES: marks a hot image loop to be compiled twice, for AVX2 and for the
// baseline x86-64, the choice made at run time by the CPU (GCC's target_clones). Elsewhere empty.
// The loops so marked are written for the vectoriser; measure/CMakeLists.txt raises GCC's cost
// model for their files.
#pragma once

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define STATION_VECTOR_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define STATION_VECTOR_CLONES
#endif
