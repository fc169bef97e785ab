/* Per-call timing with clock_gettime (POSIX), compiled only with -DWB_TIMING (host builds, demos):
 * the median of many timed calls of one function. A source using it defines _POSIX_C_SOURCE before
 * its first include. */
#ifndef WB_TIMING_H
#define WB_TIMING_H
#ifdef WB_TIMING

#include <time.h>

#define WB_TIMING_MAX_SAMPLES 4001

static inline double wb_now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

/* Median of `samples` measurements (at most WB_TIMING_MAX_SAMPLES), each the mean time of `batch`
 * calls of call(ctx), in nanoseconds per call. */
/* Median of t[0..n-1] (sorts t in place; insertion sort: small arrays, no qsort callback needed). */
static inline double wb_median_of(double *t, int n) {
    for (int i = 1; i < n; ++i) {
        double key = t[i];
        int j = i - 1;
        while (j >= 0 && t[j] > key) {
            t[j + 1] = t[j];
            --j;
        }
        t[j + 1] = key;
    }
    return n % 2 ? t[n / 2] : 0.5 * (t[n / 2 - 1] + t[n / 2]);
}

static inline double wb_median_ns(void (*call)(void *), void *ctx, int samples, int batch)
{
    static double t[WB_TIMING_MAX_SAMPLES];
    if (samples > WB_TIMING_MAX_SAMPLES)
        samples = WB_TIMING_MAX_SAMPLES;
    if (samples < 1)
        samples = 1;
    if (batch < 1)
        batch = 1;
    for (int s = 0; s < samples; ++s) {
        double t0 = wb_now_ns();
        for (int b = 0; b < batch; ++b)
            call(ctx);
        t[s] = (wb_now_ns() - t0) / batch;
    }
    return wb_median_of(t, samples);
}

#endif
#endif
