/* WPINV, RPINV and ERPINV (see pinv.h), the steps of solvers.pinv. Equation numbers: the thesis.
 *
 * Rank tests: the Python code counts singular values above WB_RANK_RTOL times the largest; here the
 * full-rank tests use the Cholesky factor of the Gram matrix (its pivots bound the singular values), and
 * the pseudoinverse of a rank-deficient or short block is the one-sided Jacobi SVD with the same cut.
 */
#ifdef WB_TIMING
#define _POSIX_C_SOURCE 199309L
#endif
#include "pinv.h"
#include "wb_timing.h"

#define M WB_M
#define K WB_K

#ifdef WB_FLOAT
#define RANK_RTOL WB_RANK_RTOL_FLOAT
#define STATUS_RTOL WB_STATUS_RTOL_FLOAT
#else
#define RANK_RTOL WB_RANK_RTOL
#define STATUS_RTOL WB_STATUS_RTOL
#endif

void pinv_init(pinv_workspace *ws)
{
    ws->max_iter = M + 1;
    ws->iterations = 0;
    ws->error = 0;
    ws->n_priority = K - 1;
    for (int a = 0; a < K; ++a)
        ws->priority[a] = a;
    for (int i = 0; i < M * M; ++i)
        ws->Winv_sqrt[i] = (i % (M + 1) == 0) ? 1 : 0;
    for (int i = 0; i < M; ++i) {
        ws->lb[i] = -WB_INF;
        ws->ub[i] = WB_INF;
        ws->up[i] = 0;
    }
    for (int i = 0; i < K * M; ++i)
        ws->B[i] = 0;
}

unsigned long pinv_workspace_size(void) { return (unsigned long)sizeof(pinv_workspace); }

/* W^-1/2 := What^-1 with W = What'What (Cholesky, 3.6.1); diag(1/sqrt(W_ii)) for a diagonal W. */
void pinv_set_weights(pinv_workspace *ws, const wb_real *W)
{
    int diagonal = 1;
    ws->error = 0;
    for (int i = 0; i < M && diagonal; ++i)
        for (int j = 0; j < M; ++j)
            if (i != j && W[i * M + j] != 0) {
                diagonal = 0;
                break;
            }
    wb_real *S = ws->Winv_sqrt;
    if (diagonal) {
        for (int i = 0; i < M * M; ++i)
            S[i] = 0;
        for (int i = 0; i < M; ++i) {
            if (!(W[i * M + i] > 0))
                ws->error = WB_NOT_POSITIVE_DEFINITE;
            S[i * M + i] = 1 / WB_SQRT(W[i * M + i]);
        }
        return;
    }
    wb_real *L = ws->Lw;
    if (!wb_cholesky(W, L, ws->Lw_inv, M, M)) {
        ws->error = WB_NOT_POSITIVE_DEFINITE;
        return;
    }
    for (int c = 0; c < M; ++c) { /* column c of L'^-1: L' s = e_c */
        for (int i = 0; i < M; ++i)
            ws->wm[i] = (i == c) ? 1 : 0;
        wb_backward(L, ws->Lw_inv, ws->wm, M, M);
        for (int i = 0; i < M; ++i)
            S[i * M + c] = ws->wm[i];
    }
}

void pinv_set_B(pinv_workspace *ws, const wb_real *B)
{
    for (int i = 0; i < K * M; ++i)
        ws->B[i] = B[i];
}

void pinv_set_bounds(pinv_workspace *ws, const wb_real *umin, const wb_real *umax)
{
    for (int i = 0; i < M; ++i) {
        ws->lb[i] = umin[i];
        ws->ub[i] = umax[i];
    }
}

void pinv_set_preferred(pinv_workspace *ws, const wb_real *up)
{
    for (int i = 0; i < M; ++i)
        ws->up[i] = up ? up[i] : 0;
}

int pinv_set_priority(pinv_workspace *ws, int n, const int *priority)
{
    if (n < 1 || n > K)
        return WB_BAD_ARGUMENT;
    for (int a = 0; a < n; ++a) {
        if (priority[a] < 0 || priority[a] >= K)
            return WB_BAD_ARGUMENT;
        ws->priority[a] = priority[a];
    }
    ws->n_priority = n;
    return WB_SOLVED;
}

/* One-sided Jacobi SVD: the c columns of X (r x c, leading dimension c) are made orthogonal,
 * X V = Y; sigma_j = ||y_j||. V (c x c) is accumulated when not NULL. */
static void jacobi_svd(wb_real *X, int r, int c, wb_real *V, wb_real *sigma)
{
    if (V)
        for (int i = 0; i < c * c; ++i)
            V[i] = (i % (c + 1) == 0) ? 1 : 0;
    wb_real frob = 0; /* columns below eps ||X||_F are rounding noise: never rotated (no endless sweeps) */
    for (int i = 0; i < r * c; ++i)
        frob += X[i] * X[i];
    wb_real noise = WB_EPS * WB_EPS * frob;
    for (int sweep = 0; sweep < 60; ++sweep) {
        int rotated = 0;
        for (int p = 0; p < c - 1; ++p)
            for (int q = p + 1; q < c; ++q) {
                wb_real alpha = 0, beta = 0, gamma = 0;
                for (int i = 0; i < r; ++i) {
                    alpha += X[i * c + p] * X[i * c + p];
                    beta += X[i * c + q] * X[i * c + q];
                    gamma += X[i * c + p] * X[i * c + q];
                }
                if (!(WB_FABS(gamma) > WB_EPS * WB_SQRT(alpha * beta)) || alpha <= noise || beta <= noise)
                    continue;
                rotated = 1;
                wb_real zeta = (beta - alpha) / (2 * gamma);
                wb_real t = WB_COPYSIGN(1, zeta) / (WB_FABS(zeta) + WB_SQRT(1 + zeta * zeta));
                wb_real cs = 1 / WB_SQRT(1 + t * t), sn = cs * t;
                for (int i = 0; i < r; ++i) {
                    wb_real xp = X[i * c + p], xq = X[i * c + q];
                    X[i * c + p] = cs * xp - sn * xq;
                    X[i * c + q] = sn * xp + cs * xq;
                }
                if (V)
                    for (int i = 0; i < c; ++i) {
                        wb_real vp = V[i * c + p], vq = V[i * c + q];
                        V[i * c + p] = cs * vp - sn * vq;
                        V[i * c + q] = sn * vp + cs * vq;
                    }
            }
        if (!rotated)
            break;
    }
    for (int j = 0; j < c; ++j) {
        wb_real s = 0;
        for (int i = 0; i < r; ++i)
            s += X[i * c + j] * X[i * c + j];
        sigma[j] = WB_SQRT(s);
    }
}

/* out (n) = A^+ b for A (k x n) given as its transpose in ws->X (n x k), through the Jacobi SVD:
 * A' V = Y, A^+ = Y Sigma^-2 V' with singular values below RANK_RTOL * largest dropped. */
static void pseudo_solve(pinv_workspace *ws, int n, const wb_real *b, wb_real *out)
{
    jacobi_svd(ws->X, n, K, ws->V, ws->sigma);
    wb_real smax = 0;
    for (int j = 0; j < K; ++j)
        smax = WB_MAX(smax, ws->sigma[j]);
    for (int j = 0; j < K; ++j) { /* z = Sigma^-2 V' b */
        wb_real s = 0;
        for (int a = 0; a < K; ++a)
            s += ws->V[a * K + j] * b[a];
        ws->z[j] = (smax > 0 && ws->sigma[j] > RANK_RTOL * smax) ? s / (ws->sigma[j] * ws->sigma[j]) : 0;
    }
    for (int i = 0; i < n; ++i) {
        wb_real s = 0;
        for (int j = 0; j < K; ++j)
            s += ws->X[i * K + j] * ws->z[j];
        out[i] = s;
    }
}

/* Gram matrix A A' (k x k) of A (k x n, leading dimension n) into Mk and its Cholesky factor Lk;
 * 0 when it fails or min L_ii <= RANK_RTOL max L_ii (numerically rank deficient). */
static int gram_factor(pinv_workspace *ws, const wb_real *A, int n, int ld)
{
    for (int a = 0; a < K; ++a)
        for (int b = 0; b <= a; ++b) {
            wb_real s = 0;
            for (int i = 0; i < n; ++i)
                s += A[a * ld + i] * A[b * ld + i];
            ws->Mk[a * K + b] = ws->Mk[b * K + a] = s;
        }
    if (!wb_cholesky(ws->Mk, ws->Lk, ws->Lk_inv, K, K))
        return 0;
    wb_real dmax = 0, dmin = WB_INF;
    for (int a = 0; a < K; ++a) {
        dmax = WB_MAX(dmax, ws->Lk[a * K + a]);
        dmin = WB_MIN(dmin, ws->Lk[a * K + a]);
    }
    return dmin > RANK_RTOL * dmax;
}

/* delta (on the free actuators idx[0..nf-1]) = rows (B_W)^+ target with rows = W^-1/2[free, :],
 * B_W = B[:, free] rows (3.49)-(3.51): B_W'(B_W B_W')^-1 when B_W has full row rank, else the SVD. */
static void free_inverse(pinv_workspace *ws, int nf, const wb_real *target, wb_real *delta)
{
    const wb_real *S = ws->Winv_sqrt;
    for (int a = 0; a < K; ++a) /* B_W (k x m) */
        for (int j = 0; j < M; ++j) {
            wb_real s = 0;
            for (int f = 0; f < nf; ++f)
                s += ws->B[a * M + ws->idx[f]] * S[ws->idx[f] * M + j];
            ws->BW[a * M + j] = s;
        }
    int full = nf >= K && gram_factor(ws, ws->BW, M, M);
    if (full) {
        wb_chol_solve(ws->Lk, ws->Lk_inv, target, ws->z, K, K);
        for (int j = 0; j < M; ++j) {
            wb_real s = 0;
            for (int a = 0; a < K; ++a)
                s += ws->BW[a * M + j] * ws->z[a];
            ws->wm[j] = s;
        }
    } else {
        for (int j = 0; j < M; ++j)
            for (int a = 0; a < K; ++a)
                ws->X[j * K + a] = ws->BW[a * M + j];
        pseudo_solve(ws, M, target, ws->wm);
    }
    for (int f = 0; f < nf; ++f) {
        wb_real s = 0;
        for (int j = 0; j < M; ++j)
            s += S[ws->idx[f] * M + j] * ws->wm[j];
        delta[f] = s;
    }
}

/* ERPINV steps 1-5 for nf < k free actuators: the prioritised components priority[0..nf-1] of
 * B u = v made exact. The step (5.20) in the transformed coordinates (5.16) reduces to
 * delta = B~_j^-1 target_j (j = nf equations in nf unknowns; checked against solvers.pinv). Returns 0
 * when step 2 falls back to RPINV (nf beyond the priority list, or B~_j singular). */
static int priority_step(pinv_workspace *ws, int nf, wb_real *delta)
{
    if (nf > ws->n_priority)
        return 0;
    for (int a = 0; a < nf; ++a)
        for (int f = 0; f < nf; ++f)
            ws->X[a * nf + f] = ws->Bj[a * nf + f] = ws->B[ws->priority[a] * M + ws->idx[f]];
    jacobi_svd(ws->X, nf, nf, 0, ws->sigma);
    wb_real smax = 0, smin = WB_INF;
    for (int f = 0; f < nf; ++f) {
        smax = WB_MAX(smax, ws->sigma[f]);
        smin = WB_MIN(smin, ws->sigma[f]);
    }
    if (!(smin * (1 / RANK_RTOL) >= smax)) /* cond(B~_j) > 1 / RANK_RTOL (step 2) */
        return 0;
    /* Gaussian elimination with partial pivoting on [B~_j | target_j] */
    wb_real *A = ws->Bj;
    for (int a = 0; a < nf; ++a)
        delta[a] = ws->target[ws->priority[a]];
    for (int col = 0; col < nf; ++col) {
        int piv = col;
        for (int a = col + 1; a < nf; ++a)
            if (WB_FABS(A[a * nf + col]) > WB_FABS(A[piv * nf + col]))
                piv = a;
        if (piv != col) {
            for (int f = 0; f < nf; ++f) {
                wb_real t = A[col * nf + f];
                A[col * nf + f] = A[piv * nf + f];
                A[piv * nf + f] = t;
            }
            wb_real t = delta[col];
            delta[col] = delta[piv];
            delta[piv] = t;
        }
        for (int a = col + 1; a < nf; ++a) {
            wb_real f = A[a * nf + col] / A[col * nf + col];
            for (int q = col; q < nf; ++q)
                A[a * nf + q] -= f * A[col * nf + q];
            delta[a] -= f * delta[col];
        }
    }
    for (int a = nf - 1; a >= 0; --a) {
        wb_real s = delta[a];
        for (int q = a + 1; q < nf; ++q)
            s -= A[a * nf + q] * delta[q];
        delta[a] = s / A[a * nf + a];
    }
    return 1;
}

static int allocation_status(const pinv_workspace *ws, const wb_real *v, const wb_real *u)
{
    wb_real err = 0, vv = 0;
    for (int a = 0; a < K; ++a) {
        wb_real s = -v[a];
        for (int i = 0; i < M; ++i)
            s += ws->B[a * M + i] * u[i];
        err += s * s;
        vv += v[a] * v[a];
    }
    return WB_SQRT(err) <= STATUS_RTOL * WB_MAX((wb_real)1, WB_SQRT(vv)) ? WB_SOLVED : WB_INFEASIBLE;
}

/* The redistribution (2.15)-(2.19), with the ERPINV steps when `enhanced`. */
static int redistribute(pinv_workspace *ws, const wb_real *v, wb_real *u, int enhanced)
{
    if (ws->error)
        return ws->error;
    if (!gram_factor(ws, ws->B, M, M))
        return WB_RANK_DEFICIENT;
    wb_real *delta = ws->delta;
    int status = WB_SOLVED;
    ws->iterations = 0;
    for (int i = 0; i < M; ++i) {
        u[i] = ws->up[i];
        ws->free_mask[i] = 1;
    }
    for (;;) {
        if (ws->iterations == ws->max_iter) {
            status = WB_MAX_ITER;
            break;
        }
        ++ws->iterations;
        int nf = 0;
        for (int i = 0; i < M; ++i)
            if (ws->free_mask[i])
                ws->idx[nf++] = i;
        for (int a = 0; a < K; ++a) { /* c of (2.15): -bound on saturated actuators, -up on free ones */
            wb_real s = v[a];
            for (int i = 0; i < M; ++i)
                s -= ws->B[a * M + i] * (ws->free_mask[i] ? ws->up[i] : u[i]);
            ws->target[a] = s;
        }
        if (!(enhanced && nf > 0 && nf < K && priority_step(ws, nf, delta)))
            free_inverse(ws, nf, ws->target, delta);
        for (int f = 0; f < nf; ++f)
            u[ws->idx[f]] = ws->up[ws->idx[f]] + delta[f];
        int violated = 0, still_free = 0;
        for (int i = 0; i < M; ++i) {
            if (!ws->free_mask[i])
                continue;
            wb_real tol = (wb_real)1e-12 * WB_MAX((wb_real)1, WB_MAX(WB_FABS(ws->lb[i]), WB_FABS(ws->ub[i])));
            if (u[i] > ws->ub[i] + tol) {
                u[i] = ws->ub[i];
                ws->free_mask[i] = 0;
                violated = 1;
            } else if (u[i] < ws->lb[i] - tol) {
                u[i] = ws->lb[i];
                ws->free_mask[i] = 0;
                violated = 1;
            } else {
                still_free = 1;
            }
        }
        if (!violated || !still_free)
            break;
    }
    for (int i = 0; i < M; ++i)
        u[i] = WB_CLIP(u[i], ws->lb[i], ws->ub[i]);
    int achieved = allocation_status(ws, v, u);
    return status == WB_MAX_ITER ? WB_MAX_ITER : achieved;
}

int wpinv_solve(pinv_workspace *ws, const wb_real *v, wb_real *u)
{
    if (ws->error)
        return ws->error;
    ws->iterations = 0;
    for (int i = 0; i < M; ++i)
        ws->idx[i] = i;
    for (int a = 0; a < K; ++a) {
        wb_real s = v[a];
        for (int i = 0; i < M; ++i)
            s -= ws->B[a * M + i] * ws->up[i];
        ws->target[a] = s;
    }
    wb_real *delta = ws->delta;
    const wb_real *S = ws->Winv_sqrt;
    for (int a = 0; a < K; ++a) /* B_W = B W^-1/2 */
        for (int j = 0; j < M; ++j) {
            wb_real s = 0;
            for (int i = 0; i < M; ++i)
                s += ws->B[a * M + i] * S[i * M + j];
            ws->BW[a * M + j] = s;
        }
    if (!gram_factor(ws, ws->BW, M, M))
        return WB_RANK_DEFICIENT;
    free_inverse(ws, M, ws->target, delta);
    for (int i = 0; i < M; ++i)
        u[i] = WB_CLIP(ws->up[i] + delta[i], ws->lb[i], ws->ub[i]);
    return allocation_status(ws, v, u);
}

int rpinv_solve(pinv_workspace *ws, const wb_real *v, wb_real *u) { return redistribute(ws, v, u, 0); }

int erpinv_solve(pinv_workspace *ws, const wb_real *v, wb_real *u) { return redistribute(ws, v, u, 1); }

#ifdef WB_TIMING
typedef struct {
    pinv_workspace *ws;
    int method;
    const wb_real *v;
    wb_real *u;
} pinv_timed;

static void pinv_call(void *ctx)
{
    pinv_timed *c = (pinv_timed *)ctx;
    if (c->method == 0)
        wpinv_solve(c->ws, c->v, c->u);
    else
        redistribute(c->ws, c->v, c->u, c->method == 2);
}

double pinv_time_solve(pinv_workspace *ws, int method, const wb_real *v, wb_real *u, int samples, int batch)
{
    pinv_timed c = {ws, method, v, u};
    return wb_median_ns(pinv_call, &c, samples, batch);
}
#endif
