/* Exterior Point Algorithm (thesis chapter 6, Algorithm 1) for
 *
 *     min u'W u + c_u'u   s.t.  B u = v,  umin <= u <= umax,  A_in u <= b_in
 *
 * with W positive definite, sizes fixed at generation (WB_M variables, WB_K equalities, up to WB_P
 * general inequality rows). The same steps as the Python core (solvers.epa.core): the nullspace
 * transformation (6.35)-(6.40), the exterior iterations with Newton steps on the penalty function
 * (6.41)-(6.44), the projection (6.15) and the gradient projection (6.33)-(6.54) when v is
 * unattainable, the hot start (6.3.5), the general inequalities (6.65) and the optimality certificate
 * of a solved path (step 5, the core's).
 *
 * Use:  epa_init(&ws);  epa_set_weights(&ws, W, c_u, Wv);  epa_set_B(&ws, B);
 *       epa_set_bounds(&ws, umin, umax);  [epa_set_inequalities(&ws, p, A_in, b_in);]
 *       status = epa_solve(&ws, v, u);   (repeat; change data with the epa_set_* calls)
 * All matrices are row-major. The workspace holds everything; nothing is allocated.
 */
#ifndef WB_EPA_H
#define WB_EPA_H

#include "wb_common.h"

#define EPA_NK (WB_M - WB_K)
#define EPA_ROWS (2 * WB_M + WB_P)
/* Rows of the certificate's active set S (step 5): at most one per box row (both sides of a fixed
 * variable are one equality row) and one per inequality row. */
#define EPA_CERT_ROWS (WB_M + WB_P)
/* Problems without equalities from this many variables on (MPC QPs: n moves, many rows) never form
 * A_in N whole: N = W^-1/2 (6.38), so row q of A_in N is L^-1 a_q, formed when row q is first violated,
 * u = u0 + L'^-1 x, and N itself only when a bound is violated (the Python core's LAZY_FROM). */
#define EPA_LAZY_FROM 20
#define EPA_LAZY (WB_K == 0 && WB_M >= EPA_LAZY_FROM)

/* Infeasibility handling of 6.2.4 (the Python option `infeasible`). */
#define EPA_PROJECTION 0
#define EPA_GRADIENT_PROJECTION 1
#define EPA_AUTO 2

typedef struct {
    int max_iter, newton_steps, gp_max_iter;
    wb_real grad_tol, progress_tol, violation_tol, kappa_max, alpha_init, f_offset;
    wb_real hot_shrink, hot_alpha_factor, hot_alpha_min, feas_tol, gp_tol, gp_shift, rank_tol, equal_sv_tol;
    int infeasible; /* EPA_PROJECTION, EPA_GRADIENT_PROJECTION or EPA_AUTO */
    int hot_start;  /* 1: start from the last solve's x and alpha (6.3.5) */
    int polish;     /* 1: re-solve a solved allocation on its final active set (see epa_solve); float default */
} epa_options;

typedef struct {
    int status, exterior_iterations, gp_iterations, newton_steps;
    wb_real alpha; /* final penalty parameter (hot-start state); 0 when u0 was feasible */
} epa_info;

typedef struct {
    epa_options opt;
    epa_info info;
    /* problem data */
    wb_real W[WB_M * WB_M], cu[WB_M], B[WB_DIM(WB_K * WB_M)], Wv[WB_DIM(WB_K * WB_K)];
    wb_real GB[WB_DIM(WB_K * WB_M)], lb[WB_M], ub[WB_M];
    wb_real Ain[WB_DIM(WB_P * WB_M)], bin[WB_DIM(WB_P)];
    int p, factored, ain_n_valid, n_valid, equal_sv, error, diagonal;
    /* factorisations (6.35)-(6.38) */
    wb_real L[WB_M * WB_M], L_inv[WB_M], BWT[WB_DIM(WB_M * WB_K)], tau[WB_DIM(WB_K)], Qf[WB_M * WB_M];
    wb_real N[WB_DIM(WB_M * EPA_NK)], AinN[WB_DIM(WB_P * EPA_NK)];
    /* per solve */
    wb_real winvc[WB_M], z[WB_M], u0[WB_M], u[WB_M], tmp[WB_M], y[WB_DIM(WB_K)], bnull[WB_DIM(WB_P)];
    wb_real r[EPA_ROWS], Gv[WB_DIM(WB_K)];
    wb_real x[WB_DIM(EPA_NK)], x_state[WB_DIM(EPA_NK)], xn[WB_DIM(EPA_NK)], grad[WB_DIM(EPA_NK)];
    wb_real step[WB_DIM(EPA_NK)], Hp[WB_DIM(EPA_NK * EPA_NK)], Lh[WB_DIM(EPA_NK * EPA_NK)], Lh_inv[WB_DIM(EPA_NK)];
    wb_real hist[WB_DIM((WB_EPA_WINDOW + 1) * EPA_NK)], Av[WB_DIM(EPA_NK * EPA_NK)], c[WB_DIM(EPA_NK)];
    /* gradient projection (6.33)-(6.54) */
    wb_real G[WB_M * WB_M], cG[WB_M], uc[WB_M], uH[WB_M], g[WB_M], d[WB_M], t[WB_M], gc[WB_M], Gd[WB_M];
    wb_real Gs[WB_M * WB_M], Ls[WB_M * WB_M], Ls_inv[WB_M], cs[WB_M], ps[WB_M];
    int free_idx[WB_M];
    /* active-set polish: Y = W_FF^-1 B_F', S = B_F Y and the reduced problem's vectors */
    wb_real pY[WB_DIM(WB_M * WB_K)], pS[WB_DIM(WB_K * WB_K)], pLS[WB_DIM(WB_K * WB_K)], pLS_inv[WB_DIM(WB_K)];
    wb_real pw[WB_DIM(WB_K)], plam[WB_DIM(WB_K)], pu[WB_M], pg[WB_M];
    int pact[WB_M]; /* -1 / +1: at the lower / upper bound, 0: free */
    /* optimality certificate (step 5): marks of the rows of (6.9c) in S (0: out, 1: in, 2: in as a fixed
     * box row), S's rows (index, row of N or A_in N, sign), b_S, the multipliers w, the refinement's residual and the
     * Cholesky factor of A_S A_S' (formed in place) */
    unsigned char cstate[EPA_ROWS];
    int cidx[EPA_CERT_ROWS];
    const wb_real *crow[EPA_CERT_ROWS];
    wb_real csign[EPA_CERT_ROWS], cb[EPA_CERT_ROWS], cw[EPA_CERT_ROWS], cres[EPA_CERT_ROWS];
    wb_real cK[EPA_CERT_ROWS * EPA_CERT_ROWS], cK_inv[EPA_CERT_ROWS];
    unsigned char ain_row[WB_DIM(WB_P)]; /* EPA_LAZY: row q of A_in N formed */
    int ain_first[WB_DIM(WB_P)], ain_end[WB_DIM(WB_P)]; /* row q of A_in is zero outside [first, end) */
} epa_workspace;

/* Default options (those of solvers.epa.options.EPAOptions, written into wb_config.h), no data. */
void epa_init(epa_workspace *ws);
/* W (m x m, positive definite), c_u (m; NULL: 0) and the weight Wv (k x k; NULL: identity) of the
 * unattainable-v cost ||Wv (B u - v)||^2 (6.33). Refactorises at the next solve. W may be ws->W itself,
 * written in place (as A_rows and b_in of epa_set_inequality_rows may be ws->Ain + first m, ws->bin). */
void epa_set_weights(epa_workspace *ws, const wb_real *W, const wb_real *c_u, const wb_real *Wv);
/* Only the linear term c_u (no refactorisation). */
void epa_set_linear(epa_workspace *ws, const wb_real *c_u);
/* B (k x m, full row rank). Refactorises at the next solve. */
void epa_set_B(epa_workspace *ws, const wb_real *B);
/* Bounds (m each; +-HUGE_VAL for none). */
void epa_set_bounds(epa_workspace *ws, const wb_real *umin, const wb_real *umax);
/* p <= WB_P rows A_in (p x m) u <= b_in (+HUGE_VAL: no constraint). WB_BAD_ARGUMENT if p is too large. */
int epa_set_inequalities(epa_workspace *ws, int p, const wb_real *A_in, const wb_real *b_in);
/* The same for rows first..p-1 of A_in (A_rows: (p - first) x m) and all p entries of b_in; rows
 * 0..first-1 keep the values of an earlier call (constant rows, such as the input rows of an MPC QP). */
int epa_set_inequality_rows(epa_workspace *ws, int p, int first, const wb_real *A_rows, const wb_real *b_in);
/* Forget the hot-start state. */
void epa_reset(epa_workspace *ws);
/* Solve for v (k); u (m) receives the result, always inside [umin, umax]. Returns the status
 * (WB_SOLVED, WB_INFEASIBLE, WB_MAX_ITER, WB_NUMERICAL_ERROR, or WB_NOT_POSITIVE_DEFINITE /
 * WB_RANK_DEFICIENT for bad data); ws->info holds the iteration counts. WB_SOLVED after iterations means
 * the optimality certificate of step 5 held (KKT signs and feasibility of the least-norm point on the
 * active rows, as in the Python core) and u is that point; when it fails the status is
 * WB_NUMERICAL_ERROR and u the projected end of the exterior path. */
int epa_solve(epa_workspace *ws, const wb_real *v, wb_real *u);
/* sizeof(epa_workspace), for callers that allocate it elsewhere (e.g. Python's ctypes). */
unsigned long epa_workspace_size(void);
#ifdef WB_TIMING
/* Median time in ns of a solve of a new problem (refactorisation and cold start included) with the
 * data in ws: `samples` measurements of `batch` calls each. */
double epa_time_solve(epa_workspace *ws, const wb_real *v, wb_real *u, int samples, int batch);
#endif

#endif
