/* Shared definitions of the generated allocators: the real type, the status codes and the few dense
 * linear-algebra kernels they need (row-major storage, no allocation, libm only).
 *
 * Build with -DWB_FLOAT for single precision; the default is double. The sizes come from
 * wb_config.h, written by the generator for one (m, k).
 */
#ifndef WB_COMMON_H
#define WB_COMMON_H

#include <float.h>
#include <math.h>
#include "wb_config.h"

#ifdef WB_FLOAT
typedef float wb_real;
#define WB_SQRT sqrtf
#define WB_FABS fabsf
#define WB_HYPOT hypotf
#define WB_COPYSIGN copysignf
#define WB_EPS FLT_EPSILON
#define WB_TINY FLT_MIN
#define WB_INF HUGE_VALF
#else
typedef double wb_real;
#define WB_SQRT sqrt
#define WB_FABS fabs
#define WB_HYPOT hypot
#define WB_COPYSIGN copysign
#define WB_EPS DBL_EPSILON
#define WB_TINY DBL_MIN
#define WB_INF HUGE_VAL
#endif

/* Status codes, the same numbers as the Python solvers' (workbench.qp.Status). */
#define WB_SOLVED 0
#define WB_INFEASIBLE 1
#define WB_MAX_ITER 2
#define WB_NUMERICAL_ERROR 3
/* Input errors: the problem data violate a method's assumption. */
#define WB_NOT_POSITIVE_DEFINITE 10
#define WB_RANK_DEFICIENT 11
#define WB_BAD_ARGUMENT 12

#define WB_MIN(a, b) ((a) < (b) ? (a) : (b))
#define WB_MAX(a, b) ((a) > (b) ? (a) : (b))
#define WB_CLIP(x, lo, hi) WB_MIN(WB_MAX((x), (lo)), (hi))
/* Arrays of a dimension that may be zero (C99 forbids zero-length arrays). */
#define WB_DIM(n) ((n) > 0 ? (n) : 1)

/* L L' = A[:n, :n] (lower triangle of L written, upper set to 0; lda = ldl = ld) and dinv[j] = 1 / L_jj,
 * which the triangular solves multiply by: their divisions would otherwise be a chain of n dependent
 * long-latency operations. 0 if a pivot is not positive. */
static inline int wb_cholesky(const wb_real *A, wb_real *L, wb_real *dinv, int n, int ld)
{
    for (int j = 0; j < n; ++j) {
        wb_real s = A[j * ld + j];
        for (int q = 0; q < j; ++q)
            s -= L[j * ld + q] * L[j * ld + q];
        if (!(s > 0))
            return 0;
        wb_real d = WB_SQRT(s), r = 1 / d;
        L[j * ld + j] = d;
        dinv[j] = r;
        const wb_real *lj = L + j * ld;
        int i = j + 1;
        for (; i + 3 < n; i += 4) { /* four rows at once: independent sums that share the loads of row j */
            const wb_real *l0 = L + i * ld, *l1 = l0 + ld, *l2 = l1 + ld, *l3 = l2 + ld;
            wb_real t0 = A[i * ld + j], t1 = A[(i + 1) * ld + j], t2 = A[(i + 2) * ld + j], t3 = A[(i + 3) * ld + j];
            for (int q = 0; q < j; ++q) {
                t0 -= l0[q] * lj[q];
                t1 -= l1[q] * lj[q];
                t2 -= l2[q] * lj[q];
                t3 -= l3[q] * lj[q];
            }
            L[i * ld + j] = t0 * r;
            L[(i + 1) * ld + j] = t1 * r;
            L[(i + 2) * ld + j] = t2 * r;
            L[(i + 3) * ld + j] = t3 * r;
        }
        for (; i < n; ++i) {
            wb_real t = A[i * ld + j];
            for (int q = 0; q < j; ++q)
                t -= L[i * ld + q] * lj[q];
            L[i * ld + j] = t * r;
        }
        for (int i = 0; i < j; ++i)
            L[i * ld + j] = 0;
    }
    return 1;
}

/* z = L^-1 z (forward substitution; dinv from wb_cholesky). */
static inline void wb_forward(const wb_real *L, const wb_real *dinv, wb_real *z, int n, int ld)
{
    for (int i = 0; i < n; ++i) {
        wb_real s = z[i];
        for (int q = 0; q < i; ++q)
            s -= L[i * ld + q] * z[q];
        z[i] = s * dinv[i];
    }
}

/* z = L'^-1 z (back substitution by rows of L). */
static inline void wb_backward(const wb_real *L, const wb_real *dinv, wb_real *z, int n, int ld)
{
    for (int i = n - 1; i >= 0; --i) {
        z[i] *= dinv[i];
        wb_real zi = z[i];
        for (int q = 0; q < i; ++q)
            z[q] -= L[i * ld + q] * zi;
    }
}

/* out = (L L')^-1 b (out may alias b). */
static inline void wb_chol_solve(const wb_real *L, const wb_real *dinv, const wb_real *b, wb_real *out, int n, int ld)
{
    if (out != b)
        for (int i = 0; i < n; ++i)
            out[i] = b[i];
    wb_forward(L, dinv, out, n, ld);
    wb_backward(L, dinv, out, n, ld);
}

#endif
