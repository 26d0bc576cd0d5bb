/* Peak f32 multiply-add throughput of this x86-64 CPU, per core and on all cores: independent
 * AVX-512 (or AVX2) FMA chains that never touch memory.
 *   gcc -O3 -funroll-loops -mavx512f -fopenmp tools/bench/fma_peak.c -o target/fma_peak && target/fma_peak
 *   (-mavx2 -mfma instead of -mavx512f for 256-bit registers)
 */
#include <immintrin.h>
#include <omp.h>
#include <stdio.h>

#define CHAINS 12
#define ITERS 200000000L

#ifdef __AVX512F__
typedef __m512 vec;
#define LANES 16
#define SET1 _mm512_set1_ps
#define FMA _mm512_fmadd_ps
#define SUM(v) _mm512_reduce_add_ps(v)
#else
typedef __m256 vec;
#define LANES 8
#define SET1 _mm256_set1_ps
#define FMA _mm256_fmadd_ps
static float SUM(__m256 v) {
    float t[8];
    _mm256_storeu_ps(t, v);
    return t[0] + t[1] + t[2] + t[3] + t[4] + t[5] + t[6] + t[7];
}
#endif

static float run(long iters) {
    vec acc[CHAINS];
    vec a = SET1(0.999999f), b = SET1(1e-7f);
    for (int i = 0; i < CHAINS; i++) acc[i] = SET1((float)i);
    for (long n = 0; n < iters; n++)
        for (int i = 0; i < CHAINS; i++) acc[i] = FMA(acc[i], a, b);
    float s = 0;
    for (int i = 0; i < CHAINS; i++) s += SUM(acc[i]);
    return s;
}

int main(void) {
    int threads = omp_get_max_threads();
    for (int t = 1; t <= threads; t *= 2) {
        double start = omp_get_wtime();
        float sink = 0;
#pragma omp parallel num_threads(t) reduction(+ : sink)
        sink += run(ITERS / 4);
        double s = omp_get_wtime() - start;
        double flops = 2.0 * LANES * CHAINS * (ITERS / 4) * t;
        printf("%d thread(s), %d-bit FMA: %.1f GFLOP/s (%.1f per core)  [%g]\n", t, LANES * 32, flops / s / 1e9,
               flops / s / 1e9 / t, sink);
    }
    return 0;
}
