/* Pseudoinverse-family allocators of solvers.pinv for B (k x m), bounds and the weighting W:
 *   WPINV (2.8):   u = sat(up + B#(v - B up)), B# = W^-1/2 (B W^-1/2)^+ (3.49)-(3.51);
 *   RPINV (2.15)-(2.21): fix the violated actuators at their bounds, redistribute to the free ones;
 *   ERPINV (5.2.1): RPINV, with fewer than k free actuators the prioritised components of B u = v exact.
 * Sizes fixed at generation (WB_M, WB_K); static workspace, row-major matrices, no allocation.
 *
 * Use:  pinv_init(&ws); pinv_set_weights(&ws, W); pinv_set_B(&ws, B); pinv_set_bounds(&ws, umin, umax);
 *       [pinv_set_preferred(&ws, up); pinv_set_priority(&ws, n, idx);]
 *       status = rpinv_solve(&ws, v, u);       (or wpinv_solve, erpinv_solve)
 * Status: WB_SOLVED when ||B u - v|| <= WB_STATUS_RTOL max(1, ||v||), else WB_INFEASIBLE; WB_MAX_ITER
 * when max_iter pseudoinverses did not settle; WB_NOT_POSITIVE_DEFINITE / WB_RANK_DEFICIENT for bad data.
 */
#ifndef WB_PINV_H
#define WB_PINV_H

#include "wb_common.h"

typedef struct {
    int max_iter;   /* pseudoinverses of RPINV / ERPINV (default m + 1) */
    int iterations; /* of the last solve */
    int n_priority, priority[WB_K];
    int error;      /* WB_NOT_POSITIVE_DEFINITE when W is not, else 0 */
    wb_real Winv_sqrt[WB_M * WB_M], B[WB_K * WB_M], lb[WB_M], ub[WB_M], up[WB_M];
    wb_real BW[WB_K * WB_M], Mk[WB_K * WB_K], Lk[WB_K * WB_K], Lk_inv[WB_K], target[WB_K], z[WB_K], wm[WB_M];
    wb_real X[WB_M * WB_K], V[WB_K * WB_K], sigma[WB_K], Bj[WB_K * WB_K], Lw[WB_M * WB_M], Lw_inv[WB_M], delta[WB_M];
    int free_mask[WB_M], idx[WB_M];
} pinv_workspace;

void pinv_init(pinv_workspace *ws);
/* W (m x m) symmetric positive definite (prob.W = Wu'Wu of the Python allocators). */
void pinv_set_weights(pinv_workspace *ws, const wb_real *W);
void pinv_set_B(pinv_workspace *ws, const wb_real *B);
void pinv_set_bounds(pinv_workspace *ws, const wb_real *umin, const wb_real *umax);
void pinv_set_preferred(pinv_workspace *ws, const wb_real *up);
/* ERPINV's prioritised virtual-control components (0-based, most important first; default 0..k-2). */
int pinv_set_priority(pinv_workspace *ws, int n, const int *priority);
int wpinv_solve(pinv_workspace *ws, const wb_real *v, wb_real *u);
int rpinv_solve(pinv_workspace *ws, const wb_real *v, wb_real *u);
int erpinv_solve(pinv_workspace *ws, const wb_real *v, wb_real *u);
unsigned long pinv_workspace_size(void);
#ifdef WB_TIMING
/* Median time in ns of one solve (method 0 wpinv, 1 rpinv, 2 erpinv) with the data in ws. */
double pinv_time_solve(pinv_workspace *ws, int method, const wb_real *v, wb_real *u, int samples, int batch);
#endif

#endif
