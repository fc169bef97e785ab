/* Active-set weighted least squares (solvers.wls, QCAT wls_alloc semantics) for (6.1):
 *     min ||Wu (u - up)||^2 + gamma ||Wv (B u - v)||^2   s.t.  umin <= u <= umax
 * written as min ||A u - b||, A = [sqrt(gamma) Wv B; Wu], b = [sqrt(gamma) Wv v; Wu up]. Each
 * iteration solves the free variables' least-squares problem (Householder QR), takes the full step and
 * frees the bound with the most negative multiplier, or stops at the first bound met. Sizes fixed at
 * generation; static workspace, row-major matrices.
 *
 * Use: wls_init(&ws); wls_set_weights(&ws, Wu, Wv, gamma); wls_set_B(&ws, B);
 *      wls_set_bounds(&ws, umin, umax); [wls_set_preferred(&ws, up);] status = wls_solve(&ws, v, u);
 * With ws.hot_start (default 1) a solve starts from the previous u and working set.
 * Status: WB_MAX_ITER when max_iter was reached (u still inside the box), WB_INFEASIBLE when the result
 * proves v unattainable (the certificate of solvers.wls), else WB_SOLVED.
 */
#ifndef WB_WLS_H
#define WB_WLS_H

#include "wb_common.h"

#define WLS_ROWS (WB_K + WB_M)

typedef struct {
    int max_iter, hot_start, iterations;
    wb_real gamma;
    wb_real Wu[WB_M * WB_M], Wv[WB_K * WB_K], B[WB_K * WB_M], lb[WB_M], ub[WB_M], up[WB_M];
    wb_real A[WLS_ROWS * WB_M], b[WLS_ROWS], d[WLS_ROWS], u[WB_M], wset[WB_M], p[WB_M], lam[WB_M];
    wb_real QR[WLS_ROWS * WB_M], rhs[WLS_ROWS], tau[WB_M], absAT_fixed[WB_M], control_bound, ptol;
    int free_idx[WB_M], consistent, dirty;
} wls_workspace;

void wls_init(wls_workspace *ws);
void wls_set_weights(wls_workspace *ws, const wb_real *Wu, const wb_real *Wv, wb_real gamma);
void wls_set_B(wls_workspace *ws, const wb_real *B);
void wls_set_bounds(wls_workspace *ws, const wb_real *umin, const wb_real *umax);
void wls_set_preferred(wls_workspace *ws, const wb_real *up);
/* Forget the previous solution: the next solve starts at the box centre with an empty working set. */
void wls_reset(wls_workspace *ws);
int wls_solve(wls_workspace *ws, const wb_real *v, wb_real *u);
unsigned long wls_workspace_size(void);
#ifdef WB_TIMING
/* Median time in ns of a cold solve (box centre, empty working set) with the data in ws. */
double wls_time_solve(wls_workspace *ws, const wb_real *v, wb_real *u, int samples, int batch);
#endif

#endif
