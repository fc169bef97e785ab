/* Exterior Point Algorithm, thesis chapter 6 (see epa.h). Equation numbers refer to the thesis.
 *
 * The nullspace problem (6.9) has Q = N'WN = I and c = 0 by construction of N (6.38) and u0 (6.40),
 * so H_P = 2 (A'VA + alpha I), grad P_alpha = 2 A'V(Ax - b) + 2 alpha x and f(x) = x'x + c0, as in the
 * Python core. Rows of (6.9c) are stored as [u - umax (m), umin - u (m), A_in N x - (b_in - A_in u0) (p)].
 */
#ifdef WB_TIMING
#define _POSIX_C_SOURCE 199309L
#endif
#include "epa.h"
#include "wb_timing.h"

#define M WB_M
#define K WB_K
#define NK EPA_NK
/* Rows A_in in use: a constant 0 in a build without inequalities (no dead loops over empty arrays). */
#define P_IN(ws) (WB_P > 0 ? (ws)->p : 0)

void epa_init(epa_workspace *ws)
{
    epa_options *o = &ws->opt;
    o->max_iter = WB_EPA_MAX_ITER;
    o->newton_steps = WB_EPA_NEWTON_STEPS;
    o->gp_max_iter = WB_EPA_GP_MAX_ITER;
    o->grad_tol = WB_EPA_GRAD_TOL;
    o->progress_tol = WB_EPA_PROGRESS_TOL;
    o->violation_tol = WB_EPA_VIOLATION_TOL;
    o->kappa_max = WB_EPA_KAPPA_MAX;
    o->alpha_init = WB_EPA_ALPHA_INIT;
    o->f_offset = WB_EPA_F_OFFSET;
    o->hot_shrink = WB_EPA_HOT_SHRINK;
    o->hot_alpha_factor = WB_EPA_HOT_ALPHA_FACTOR;
    o->hot_alpha_min = WB_EPA_HOT_ALPHA_MIN;
    o->feas_tol = WB_EPA_FEAS_TOL;
    o->gp_tol = WB_EPA_GP_TOL;
    o->gp_shift = WB_EPA_GP_SHIFT;
    o->rank_tol = WB_EPA_RANK_TOL;
    o->equal_sv_tol = WB_EPA_EQUAL_SV_TOL;
    o->infeasible = EPA_AUTO;
    o->hot_start = 1;
#ifdef WB_FLOAT
    o->polish = 1;
#else
    o->polish = 0;
#endif
    for (int i = 0; i < M * M; ++i)
        ws->W[i] = 0;
    for (int i = 0; i < M; ++i) {
        ws->W[i * M + i] = 1;
        ws->cu[i] = 0;
        ws->lb[i] = -WB_INF;
        ws->ub[i] = WB_INF;
    }
    for (int i = 0; i < K * K; ++i)
        ws->Wv[i] = (i % (K + 1) == 0) ? 1 : 0;
    for (int i = 0; i < K * M; ++i)
        ws->B[i] = ws->GB[i] = 0;
    ws->p = 0;
    ws->factored = 0;
    ws->n_valid = 0;
    ws->ain_n_valid = 0;
    ws->error = 0;
    epa_reset(ws);
}

void epa_reset(epa_workspace *ws)
{
    ws->info.alpha = 0;
    ws->info.status = WB_SOLVED;
    ws->info.exterior_iterations = ws->info.gp_iterations = ws->info.newton_steps = 0;
    for (int j = 0; j < NK; ++j)
        ws->x_state[j] = 0;
}

/* G_B = Wv B, the matrix of the cost (6.33), and whether its singular values are equal (6.32). */
static void weighted_B(epa_workspace *ws)
{
    for (int a = 0; a < K; ++a)
        for (int i = 0; i < M; ++i) {
            wb_real s = 0;
            for (int b = 0; b < K; ++b)
                s += ws->Wv[a * K + b] * ws->B[b * M + i];
            ws->GB[a * M + i] = s;
        }
    /* G_B G_B' = s I up to equal_sv_tol * s */
    wb_real s = 0;
    for (int i = 0; i < K * M; ++i)
        s += ws->GB[i] * ws->GB[i];
    s /= (K > 0 ? K : 1);
    ws->equal_sv = 1;
    for (int a = 0; a < K && ws->equal_sv; ++a)
        for (int b = a; b < K; ++b) {
            wb_real dot = 0;
            for (int i = 0; i < M; ++i)
                dot += ws->GB[a * M + i] * ws->GB[b * M + i];
            if (a == b)
                dot -= s;
            if (WB_FABS(dot) > ws->opt.equal_sv_tol * s) {
                ws->equal_sv = 0;
                break;
            }
        }
}

void epa_set_weights(epa_workspace *ws, const wb_real *W, const wb_real *c_u, const wb_real *Wv)
{
    if (W != ws->W) /* W may have been written into ws->W (the MPC step's data function does) */
        for (int i = 0; i < M * M; ++i)
            ws->W[i] = W[i];
    epa_set_linear(ws, c_u);
    for (int i = 0; i < K * K; ++i)
        ws->Wv[i] = Wv ? Wv[i] : ((i % (K + 1) == 0) ? 1 : 0);
    weighted_B(ws);
    ws->factored = 0;
}

void epa_set_linear(epa_workspace *ws, const wb_real *c_u)
{
    for (int i = 0; i < M; ++i)
        ws->cu[i] = c_u ? c_u[i] : 0;
}

void epa_set_B(epa_workspace *ws, const wb_real *B)
{
    for (int i = 0; i < K * M; ++i)
        ws->B[i] = B[i];
    weighted_B(ws);
    ws->factored = 0;
}

void epa_set_bounds(epa_workspace *ws, const wb_real *umin, const wb_real *umax)
{
    for (int i = 0; i < M; ++i) {
        ws->lb[i] = umin[i];
        ws->ub[i] = umax[i];
    }
}

int epa_set_inequalities(epa_workspace *ws, int p, const wb_real *A_in, const wb_real *b_in)
{
    return epa_set_inequality_rows(ws, p, 0, A_in, b_in);
}

int epa_set_inequality_rows(epa_workspace *ws, int p, int first, const wb_real *A_rows, const wb_real *b_in)
{
    if (p < 0 || p > WB_P || first < 0 || first > p)
        return WB_BAD_ARGUMENT;
    ws->p = p;
    if (A_rows != ws->Ain + first * M) /* or written in place */
        for (int i = 0; i < (p - first) * M; ++i)
            ws->Ain[first * M + i] = A_rows[i];
    for (int q = first; q < p; ++q) { /* the span of non-zeros: the products outside it are exact zeros */
        const wb_real *a = ws->Ain + q * M;
        int lo = 0, hi = M;
        while (lo < M && a[lo] == 0)
            ++lo;
        while (hi > lo && a[hi - 1] == 0)
            --hi;
        ws->ain_first[q] = lo;
        ws->ain_end[q] = hi;
    }
    if (b_in != ws->bin)
        for (int q = 0; q < p; ++q)
            ws->bin[q] = b_in[q];
    ws->ain_n_valid = 0;
    return WB_SOLVED;
}

unsigned long epa_workspace_size(void) { return (unsigned long)sizeof(epa_workspace); }

/* --- 6.3.2: factorisations and the initial solution ------------------------------------------------ */

/* Householder QR of B_W' (m x k, in BWT) in LAPACK's convention: R above the diagonal, reflectors
 * v_j = [1; BWT[j+1:, j]] below, factors tau (6.37). 0 if B_W' is rank deficient. */
static int householder_qr(epa_workspace *ws)
{
    wb_real *A = ws->BWT, *w = ws->tmp;
    wb_real rmax = 0, rmin = WB_INF;
    for (int j = 0; j < K; ++j) {
        wb_real alpha = A[j * K + j], xnorm = 0, beta;
        for (int i = j + 1; i < M; ++i)
            xnorm += A[i * K + j] * A[i * K + j];
        xnorm = WB_SQRT(xnorm);
        if (xnorm == 0) {
            ws->tau[j] = 0;
            beta = alpha;
        } else {
            beta = -WB_COPYSIGN(WB_HYPOT(alpha, xnorm), alpha);
            ws->tau[j] = (beta - alpha) / beta;
            wb_real scal = 1 / (alpha - beta);
            for (int i = j + 1; i < M; ++i)
                A[i * K + j] *= scal;
        }
        A[j * K + j] = beta;
        if (ws->tau[j] != 0 && j + 1 < K) { /* apply H_j to the remaining columns */
            for (int c = j + 1; c < K; ++c)
                w[c] = A[j * K + c];
            for (int i = j + 1; i < M; ++i)
                for (int c = j + 1; c < K; ++c)
                    w[c] += A[i * K + j] * A[i * K + c];
            for (int c = j + 1; c < K; ++c)
                A[j * K + c] -= ws->tau[j] * w[c];
            for (int i = j + 1; i < M; ++i) {
                wb_real f = ws->tau[j] * A[i * K + j];
                for (int c = j + 1; c < K; ++c)
                    A[i * K + c] -= f * w[c];
            }
        }
        rmax = WB_MAX(rmax, WB_FABS(beta));
        rmin = WB_MIN(rmin, WB_FABS(beta));
    }
    return !(K > 0 && rmin <= ws->opt.rank_tol * WB_MAX(rmax, WB_TINY));
}

/* z = L^-1 z and z = L'^-1 z; O(m) for a diagonal W (the same numbers: the skipped products are zeros). */
static void lower_solve(const epa_workspace *ws, wb_real *z)
{
    if (ws->diagonal)
        for (int i = 0; i < M; ++i)
            z[i] *= ws->L_inv[i];
    else
        wb_forward(ws->L, ws->L_inv, z, M, M);
}

static void upper_solve(const epa_workspace *ws, wb_real *z)
{
    if (ws->diagonal)
        for (int i = 0; i < M; ++i)
            z[i] *= ws->L_inv[i];
    else
        wb_backward(ws->L, ws->L_inv, z, M, M);
}

static int is_diagonal(const wb_real *W)
{
    for (int i = 0; i < M; ++i)
        for (int j = 0; j < M; ++j)
            if (i != j && W[i * M + j] != 0)
                return 0;
    return 1;
}

/* Cholesky of W = What'What and the QR of B_W' = What^-T B' (6.35), (6.37). */
static int factorize(epa_workspace *ws)
{
    ws->diagonal = is_diagonal(ws->W);
    if (ws->diagonal) { /* L = W^1/2, what the Cholesky factorisation gives, at O(m) */
        for (int i = 0; i < M; ++i) {
            if (!(ws->W[i * M + i] > 0))
                return WB_NOT_POSITIVE_DEFINITE;
            ws->L[i * M + i] = WB_SQRT(ws->W[i * M + i]);
            ws->L_inv[i] = 1 / ws->L[i * M + i];
        }
    } else if (!wb_cholesky(ws->W, ws->L, ws->L_inv, M, M)) {
        return WB_NOT_POSITIVE_DEFINITE;
    }
    wb_real dmax = 0, dmin = WB_INF;
    for (int i = 0; i < M; ++i) {
        dmax = WB_MAX(dmax, ws->L[i * M + i]);
        dmin = WB_MIN(dmin, ws->L[i * M + i]);
    }
    if ((dmin / dmax) * (dmin / dmax) <= ws->opt.rank_tol)
        return WB_NOT_POSITIVE_DEFINITE;
    for (int c = 0; c < K; ++c) { /* B_W' = L^-1 B', column by column */
        for (int i = 0; i < M; ++i)
            ws->tmp[i] = ws->B[c * M + i];
        lower_solve(ws, ws->tmp);
        for (int i = 0; i < M; ++i)
            ws->BWT[i * K + c] = ws->tmp[i];
    }
    if (!householder_qr(ws))
        return WB_RANK_DEFICIENT;
    ws->n_valid = 0;
    ws->ain_n_valid = 0;
    return WB_SOLVED;
}

/* z[j:] = H_j z[j:] with reflector j of the QR. */
static void reflect(const epa_workspace *ws, int j, wb_real *z)
{
    wb_real acc = z[j];
    for (int i = j + 1; i < M; ++i)
        acc += ws->BWT[i * K + j] * z[i];
    acc *= ws->tau[j];
    z[j] -= acc;
    for (int i = j + 1; i < M; ++i)
        z[i] -= acc * ws->BWT[i * K + j];
}

/* u0 (6.39)-(6.40) and c0 = f_u(u0) = ||What u0||^2 + c_u'u0. */
static wb_real initial_solution(epa_workspace *ws, const wb_real *v)
{
    wb_real *z = ws->z, *winvc = ws->winvc, *tmp = ws->tmp;
    for (int i = 0; i < M; ++i)
        z[i] = ws->cu[i];
    lower_solve(ws, z); /* z = L^-1 c_u */
    for (int i = 0; i < M; ++i)
        winvc[i] = z[i];
    upper_solve(ws, winvc); /* W^-1 c_u */
    for (int c = 0; c < K; ++c) {    /* (6.39): Rhat' y = v + 1/2 B W^-1 c_u */
        wb_real s = v[c];
        for (int i = 0; i < M; ++i)
            s += (wb_real)0.5 * ws->B[c * M + i] * winvc[i];
        for (int q = 0; q < c; ++q)
            s -= ws->BWT[q * K + c] * ws->y[q];
        ws->y[c] = s / ws->BWT[c * K + c];
    }
    for (int i = 0; i < M; ++i) /* Qhat y = H_0 ... H_{k-1} [y; 0] */
        tmp[i] = i < K ? ws->y[i] : 0;
    for (int j = K - 1; j >= 0; --j)
        reflect(ws, j, tmp);
    wb_real c0 = 0;
    for (int i = 0; i < M; ++i) {
        wb_real s = tmp[i] - (wb_real)0.5 * z[i];
        c0 += s * s;
    }
    upper_solve(ws, tmp); /* What^-1 Qhat y */
    for (int i = 0; i < M; ++i) {
        ws->u0[i] = tmp[i] - (wb_real)0.5 * winvc[i];
        c0 += ws->cu[i] * ws->u0[i];
    }
    return c0;
}

/* N = What^-1 Qbar (6.38), Qbar = H_0 ... H_{k-1} [0; I]. */
static void nullspace_matrix(epa_workspace *ws)
{
    wb_real *Qf = ws->Qf, *w = ws->tmp;
    for (int i = 0; i < M; ++i)
        for (int c = K; c < M; ++c)
            Qf[i * M + c] = (i == c) ? 1 : 0;
    for (int j = K - 1; j >= 0; --j) {
        if (ws->tau[j] == 0)
            continue;
        for (int c = K; c < M; ++c)
            w[c] = Qf[j * M + c];
        for (int i = j + 1; i < M; ++i)
            for (int c = K; c < M; ++c)
                w[c] += ws->BWT[i * K + j] * Qf[i * M + c];
        for (int c = K; c < M; ++c)
            Qf[j * M + c] -= ws->tau[j] * w[c];
        for (int i = j + 1; i < M; ++i) {
            wb_real f = ws->tau[j] * ws->BWT[i * K + j];
            for (int c = K; c < M; ++c)
                Qf[i * M + c] -= f * w[c];
        }
    }
    for (int c = 0; c < NK; ++c) { /* L' N = Qbar, column by column */
        for (int i = 0; i < M; ++i)
            w[i] = Qf[i * M + K + c];
        upper_solve(ws, w);
        for (int i = 0; i < M; ++i)
            ws->N[i * NK + c] = w[i];
    }
    ws->n_valid = 1;
}

static void inequalities_in_nullspace(epa_workspace *ws)
{
    for (int q = 0; q < P_IN(ws); ++q)
        for (int j = 0; j < NK; ++j) {
            wb_real s = 0;
            for (int i = 0; i < M; ++i)
                s += ws->Ain[q * M + i] * ws->N[i * NK + j];
            ws->AinN[q * NK + j] = s;
        }
    ws->ain_n_valid = 1;
}

/* --- 6.2.3: penalty function (6.10)-(6.12) ------------------------------------------------------------ */

/* u = u0 + N x, the residuals r of (6.9c) and v(x) (6.10). */
static wb_real residuals(epa_workspace *ws, const wb_real *x)
{
    wb_real pen = 0;
    wb_real *r = ws->r;
    if (EPA_LAZY) { /* N x = L'^-1 x without N */
        for (int i = 0; i < M; ++i)
            ws->tmp[i] = x[i];
        upper_solve(ws, ws->tmp);
    }
    for (int i = 0; i < M; ++i) {
        wb_real s = ws->u0[i];
        if (EPA_LAZY)
            s += ws->tmp[i];
        else
            for (int j = 0; j < NK; ++j)
                s += ws->N[i * NK + j] * x[j];
        ws->u[i] = s;
        wb_real ri = s - ws->ub[i];
        r[i] = ri;
        if (ri > 0)
            pen += ri * ri;
        ri = ws->lb[i] - s;
        r[M + i] = ri;
        if (ri > 0)
            pen += ri * ri;
    }
    for (int q = 0; q < P_IN(ws); ++q) {
        wb_real s;
        if (EPA_LAZY) { /* A_in N x - (b_in - A_in u0) = A_in u - b_in */
            s = -ws->bin[q];
            for (int i = ws->ain_first[q]; i < ws->ain_end[q]; ++i) /* its non-zero span */
                s += ws->Ain[q * M + i] * ws->u[i];
        } else {
            s = -ws->bnull[q];
            for (int j = 0; j < NK; ++j)
                s += ws->AinN[q * NK + j] * x[j];
        }
        r[2 * M + q] = s;
        if (s > 0)
            pen += s * s;
    }
    return pen;
}

/* The same at x = 0 without N. */
static wb_real residuals_at_u0(epa_workspace *ws)
{
    wb_real pen = 0;
    wb_real *r = ws->r;
    for (int i = 0; i < M; ++i) {
        ws->u[i] = ws->u0[i];
        wb_real ri = ws->u0[i] - ws->ub[i];
        r[i] = ri;
        if (ri > 0)
            pen += ri * ri;
        ri = ws->lb[i] - ws->u0[i];
        r[M + i] = ri;
        if (ri > 0)
            pen += ri * ri;
    }
    for (int q = 0; q < P_IN(ws); ++q) {
        wb_real s = -ws->bnull[q];
        r[2 * M + q] = s;
        if (s > 0)
            pen += s * s;
    }
    return pen;
}

/* Rows q of batch[0..nb-1] of AinN (holding a_q) become (A_in N)_q' = N' a_q = L^-1 a_q, solved together:
 * per row of L, nb independent dot products (each in the order of wb_forward) share its loads. */
#define EPA_LAZY_BATCH 4
static void lower_solve_rows(epa_workspace *ws, const int *batch, int nb)
{
    wb_real *z[EPA_LAZY_BATCH];
    for (int b = 0; b < nb; ++b)
        z[b] = ws->AinN + batch[b] * NK;
    if (ws->diagonal || nb == 1) {
        for (int b = 0; b < nb; ++b)
            lower_solve(ws, z[b]);
        return;
    }
    for (int i = 0; i < M; ++i) {
        const wb_real *li = ws->L + i * M;
        if (nb == EPA_LAZY_BATCH) { /* the full batch with named sums: the loop over q vectorises */
            wb_real *z0 = z[0], *z1 = z[1], *z2 = z[2], *z3 = z[3];
            wb_real s0 = z0[i], s1 = z1[i], s2 = z2[i], s3 = z3[i];
            for (int q = 0; q < i; ++q) {
                s0 -= li[q] * z0[q];
                s1 -= li[q] * z1[q];
                s2 -= li[q] * z2[q];
                s3 -= li[q] * z3[q];
            }
            z0[i] = s0 * ws->L_inv[i];
            z1[i] = s1 * ws->L_inv[i];
            z2[i] = s2 * ws->L_inv[i];
            z3[i] = s3 * ws->L_inv[i];
            continue;
        }
        wb_real s[EPA_LAZY_BATCH];
        for (int b = 0; b < nb; ++b)
            s[b] = z[b][i];
        for (int q = 0; q < i; ++q)
            for (int b = 0; b < nb; ++b)
                s[b] -= li[q] * z[b][q];
        for (int b = 0; b < nb; ++b)
            z[b][i] = s[b] * ws->L_inv[i];
    }
}

/* EPA_LAZY: the rows the violated set needs (see epa.h); N when a bound is violated. */
static void lazy_rows(epa_workspace *ws)
{
    if (!EPA_LAZY)
        return;
    const wb_real *r = ws->r;
    if (!ws->n_valid)
        for (int i = 0; i < 2 * M; ++i)
            if (r[i] > 0) {
                nullspace_matrix(ws);
                break;
            }
    int batch[EPA_LAZY_BATCH], nb = 0;
    for (int q = 0; q < P_IN(ws); ++q)
        if (r[2 * M + q] > 0 && !ws->ain_row[q]) {
            wb_real *row = ws->AinN + q * NK;
            for (int i = 0; i < M; ++i)
                row[i] = ws->Ain[q * M + i];
            ws->ain_row[q] = 1;
            batch[nb++] = q;
            if (nb == EPA_LAZY_BATCH) {
                lower_solve_rows(ws, batch, nb);
                nb = 0;
            }
        }
    lower_solve_rows(ws, batch, nb);
}

/* grad P_alpha = 2 A'V(Ax - b) + 2 alpha x (6.58); returns its 2-norm. */
static wb_real gradient(epa_workspace *ws, const wb_real *x, wb_real alpha)
{
    lazy_rows(ws);
    wb_real *grad = ws->grad;
    const wb_real *r = ws->r;
    for (int j = 0; j < NK; ++j)
        grad[j] = 2 * alpha * x[j];
    for (int i = 0; i < M; ++i) {
        if (r[i] > 0)
            for (int j = 0; j < NK; ++j)
                grad[j] += 2 * r[i] * ws->N[i * NK + j];
        if (r[M + i] > 0)
            for (int j = 0; j < NK; ++j)
                grad[j] -= 2 * r[M + i] * ws->N[i * NK + j];
    }
    for (int q = 0; q < P_IN(ws); ++q)
        if (r[2 * M + q] > 0)
            for (int j = 0; j < NK; ++j)
                grad[j] += 2 * r[2 * M + q] * ws->AinN[q * NK + j];
    wb_real s = 0;
    for (int j = 0; j < NK; ++j)
        s += grad[j] * grad[j];
    return WB_SQRT(s);
}

/* H_P = 2 (A'VA + alpha I) (6.60) of the violated rows. */
static void hessian(epa_workspace *ws, wb_real alpha)
{
    wb_real *H = ws->Hp;
    const wb_real *r = ws->r;
    for (int a = 0; a < NK; ++a) {
        for (int b = 0; b < NK; ++b)
            H[a * NK + b] = 0;
        H[a * NK + a] = 2 * alpha;
    }
    for (int i = 0; i < M + P_IN(ws); ++i) {
        const wb_real *row;
        if (i < M) {
            if (!(r[i] > 0 || r[M + i] > 0))
                continue;
            row = ws->N + i * NK;
        } else {
            if (!(r[M + i] > 0))
                continue;
            row = ws->AinN + (i - M) * NK;
        }
        for (int a = 0; a < NK; ++a) {
            wb_real ra = 2 * row[a];
            for (int b = a; b < NK; ++b)
                H[a * NK + b] += ra * row[b];
        }
    }
    for (int a = 0; a < NK; ++a)
        for (int b = 0; b < a; ++b)
            H[a * NK + b] = H[b * NK + a];
}

/* Cholesky factor of H or, when (max L_ii / min L_ii)^2 reaches kappa_max or it fails, of
 * H + gamma_H I, gamma_H = max_i H_ii / kappa_max (6.42). 0 if both fail. */
static int modified_cholesky(wb_real *H, wb_real *L, wb_real *L_inv, int n, wb_real kappa_max)
{
    if (wb_cholesky(H, L, L_inv, n, n)) {
        wb_real dmax = 0, dmin = WB_INF;
        for (int i = 0; i < n; ++i) {
            dmax = WB_MAX(dmax, WB_FABS(L[i * n + i]));
            dmin = WB_MIN(dmin, WB_FABS(L[i * n + i]));
        }
        if ((dmax / dmin) * (dmax / dmin) < kappa_max)
            return 1;
    }
    wb_real hmax = -WB_INF;
    for (int i = 0; i < n; ++i)
        hmax = WB_MAX(hmax, H[i * n + i]);
    wb_real gamma = hmax / kappa_max;
    for (int i = 0; i < n; ++i)
        H[i * n + i] += gamma;
    int ok = wb_cholesky(H, L, L_inv, n, n);
    for (int i = 0; i < n; ++i)
        H[i * n + i] -= gamma;
    return ok;
}

static int shifted_cholesky(wb_real *Kmat, wb_real *L, wb_real *L_inv, int n, wb_real shift)
{
    for (int a = 0; a < n; ++a)
        Kmat[a * n + a] += shift;
    int ok = wb_cholesky(Kmat, L, L_inv, n, n);
    for (int a = 0; a < n; ++a)
        Kmat[a * n + a] -= shift;
    return ok;
}

/* Newton point x + p of (6.41)-(6.42) from the nv violated rows Av (few of them): the minimiser of
 * alpha ||x||^2 + ||Av x - bv||^2, x = Av' (alpha I + Av Av')^-1 bv (see the Python reference,
 * low_rank_newton_point). Overwrites x; 0 if both factorisations fail. */
static int low_rank_point(epa_workspace *ws, wb_real *x, wb_real alpha)
{
    wb_real *Av = ws->Av, *c = ws->c, *Kmat = ws->Hp, *LK = ws->Lh;
    const wb_real *r = ws->r;
    wb_real kappa_max = ws->opt.kappa_max;
    int n = 0;
    for (int i = 0; i < M; ++i) { /* the violated rows of (6.9c), signed, and their b */
        if (r[i] > 0) {
            for (int j = 0; j < NK; ++j)
                Av[n * NK + j] = ws->N[i * NK + j];
            c[n++] = ws->ub[i] - ws->u0[i];
        }
        if (r[M + i] > 0) {
            for (int j = 0; j < NK; ++j)
                Av[n * NK + j] = -ws->N[i * NK + j];
            c[n++] = ws->u0[i] - ws->lb[i];
        }
    }
    for (int q = 0; q < P_IN(ws); ++q)
        if (r[2 * M + q] > 0) {
            for (int j = 0; j < NK; ++j)
                Av[n * NK + j] = ws->AinN[q * NK + j];
            c[n++] = ws->bnull[q];
        }
    wb_real kmax = 0;
    for (int a = 0; a < n; ++a) { /* K = Av Av' (lower triangle) */
        for (int b = 0; b <= a; ++b) {
            wb_real acc = 0;
            for (int j = 0; j < NK; ++j)
                acc += Av[a * NK + j] * Av[b * NK + j];
            Kmat[a * n + b] = acc;
        }
        kmax = WB_MAX(kmax, Kmat[a * n + a]);
    }
    wb_real shift = alpha, s = 0;
    int ok = 0;
    if (alpha + kmax < kappa_max * alpha)
        ok = shifted_cholesky(Kmat, LK, ws->Lh_inv, n, shift);
    if (!ok) { /* (6.42): gamma_H = max_j H_jj / kappa_max, H_jj = 2 (alpha + sum_a Av_aj^2) */
        wb_real hmax = 0;
        for (int j = 0; j < NK; ++j) {
            wb_real acc = 0;
            for (int a = 0; a < n; ++a)
                acc += Av[a * NK + j] * Av[a * NK + j];
            hmax = WB_MAX(hmax, acc);
        }
        wb_real gamma = 2 * (alpha + hmax) / kappa_max;
        shift = alpha + (wb_real)0.5 * gamma;
        s = (wb_real)0.5 * gamma / shift;
        if (!shifted_cholesky(Kmat, LK, ws->Lh_inv, n, shift))
            return 0;
        for (int a = 0; a < n; ++a) {
            wb_real acc = 0;
            for (int j = 0; j < NK; ++j)
                acc += Av[a * NK + j] * x[j];
            c[a] -= s * acc;
        }
    }
    wb_chol_solve(LK, ws->Lh_inv, c, c, n, n);
    for (int j = 0; j < NK; ++j)
        x[j] *= s;
    for (int a = 0; a < n; ++a)
        for (int j = 0; j < NK; ++j)
            x[j] += c[a] * Av[a * NK + j];
    return 1;
}

/* One Newton step from xn for alpha (6.41); 0 on failure of the factorisations. have_gradient: ws->grad
 * already holds grad P_alpha(xn) (the previous step's stopping test computed it). */
static int newton_step(epa_workspace *ws, wb_real alpha, int have_gradient)
{
    lazy_rows(ws);
    int nv = 0;
    for (int i = 0; i < 2 * M + P_IN(ws); ++i)
        nv += ws->r[i] > 0;
    if (2 * nv <= NK)
        return low_rank_point(ws, ws->xn, alpha);
    if (!have_gradient)
        gradient(ws, ws->xn, alpha);
    hessian(ws, alpha);
    if (!modified_cholesky(ws->Hp, ws->Lh, ws->Lh_inv, NK, ws->opt.kappa_max))
        return 0;
    wb_chol_solve(ws->Lh, ws->Lh_inv, ws->grad, ws->step, NK, NK);
    for (int j = 0; j < NK; ++j)
        ws->xn[j] -= ws->step[j];
    return 1;
}

/* --- 6.3.6: gradient projection for min_{u in Omega} 1/2 u'Gu + cG'u (6.33) ------------------------- */

static void gp_gradient(const epa_workspace *ws, const wb_real *u, wb_real *g)
{
    for (int i = 0; i < M; ++i) {
        wb_real s = ws->cG[i];
        for (int j = 0; j < M; ++j)
            s += ws->G[i * M + j] * u[j];
        g[i] = s;
    }
}

/* (6.45)-(6.46): the first local minimiser along proj[u - l g(u)], into uc. */
static void cauchy_point(epa_workspace *ws, const wb_real *u)
{
    wb_real *g = ws->g, *t = ws->t, *d = ws->d, *uc = ws->uc, *gc = ws->gc, *Gd = ws->Gd;
    const wb_real *lb = ws->lb, *ub = ws->ub, *G = ws->G;
    gp_gradient(ws, u, g);
    for (int i = 0; i < M; ++i) {
        uc[i] = u[i];
        gc[i] = g[i];
        if (g[i] > 0)
            t[i] = (u[i] - lb[i]) / g[i];
        else if (g[i] < 0)
            t[i] = (u[i] - ub[i]) / g[i];
        else
            t[i] = WB_INF;
        if (t[i] != t[i])
            t[i] = WB_INF;
        d[i] = t[i] > 0 ? -g[i] : 0;
    }
    for (int i = 0; i < M; ++i) {
        wb_real s = 0;
        for (int j = 0; j < M; ++j)
            s += G[i * M + j] * d[j];
        Gd[i] = s;
    }
    wb_real t_prev = 0;
    for (;;) {
        wb_real t_next = WB_INF;
        for (int i = 0; i < M; ++i)
            if (t[i] > t_prev && t[i] < t_next)
                t_next = t[i];
        wb_real slope = 0, curvature = 0;
        for (int i = 0; i < M; ++i) {
            slope += gc[i] * d[i];
            curvature += d[i] * Gd[i];
        }
        if (slope >= 0)
            return;
        wb_real step = t_next - t_prev;
        if (curvature > 0 && -slope / curvature < step) {
            wb_real lam = -slope / curvature;
            for (int i = 0; i < M; ++i)
                uc[i] += lam * d[i];
            return;
        }
        if (!(step < WB_INF))
            return;
        for (int i = 0; i < M; ++i) {
            uc[i] += step * d[i];
            gc[i] += step * Gd[i];
        }
        for (int i = 0; i < M; ++i)
            if (t[i] == t_next) {
                wb_real bound = g[i] > 0 ? lb[i] : ub[i];
                wb_real delta = bound - uc[i], di = d[i];
                uc[i] = bound;
                d[i] = 0;
                for (int j = 0; j < M; ++j) { /* G symmetric: row i is column i */
                    gc[j] += G[i * M + j] * delta;
                    Gd[j] -= G[i * M + j] * di;
                }
            }
        t_prev = t_next;
    }
}

/* (6.47)-(6.53): a (modified) Newton step on the free variables of uc, shortened to stay in the box
 * (the largest feasible length <= 1); result in uH. */
static void subspace_step(epa_workspace *ws, wb_real shift)
{
    const wb_real *uc = ws->uc, *lb = ws->lb, *ub = ws->ub;
    wb_real *uH = ws->uH, *Gs = ws->Gs, *Ls = ws->Ls, *cs = ws->cs, *ps = ws->ps;
    int *idx = ws->free_idx;
    int nf = 0;
    for (int i = 0; i < M; ++i) {
        uH[i] = uc[i];
        if (uc[i] > lb[i] && uc[i] < ub[i])
            idx[nf++] = i;
    }
    if (nf == 0)
        return;
    gp_gradient(ws, uc, ws->gc);
    for (int a = 0; a < nf; ++a)
        cs[a] = ws->gc[idx[a]];
    for (int a = 0; a < nf; ++a)
        for (int b = 0; b < nf; ++b)
            Gs[a * nf + b] = ws->G[idx[a] * M + idx[b]];
    if (nf > K)
        for (int a = 0; a < nf; ++a)
            Gs[a * nf + a] += shift; /* (6.52) */
    if (!wb_cholesky(Gs, Ls, ws->Ls_inv, nf, nf)) {
        for (int a = 0; a < nf; ++a)
            Gs[a * nf + a] += shift;
        if (!wb_cholesky(Gs, Ls, ws->Ls_inv, nf, nf))
            return;
    }
    wb_chol_solve(Ls, ws->Ls_inv, cs, ps, nf, nf); /* (6.51) */
    wb_real lH = 1;
    for (int a = 0; a < nf; ++a) {
        wb_real pa = -ps[a];
        int i = idx[a];
        ps[a] = pa;
        if (pa > 0)
            lH = WB_MIN(lH, (ub[i] - uc[i]) / pa);
        else if (pa < 0)
            lH = WB_MIN(lH, (lb[i] - uc[i]) / pa);
    }
    for (int a = 0; a < nf; ++a) { /* (6.53) */
        int i = idx[a];
        uH[i] = WB_CLIP(uc[i] + lH * ps[a], lb[i], ub[i]);
    }
}

/* min over the box of 1/2 ||G_B u - G_v||^2 (6.33) from u (in/out); returns 1 when (6.54) was met. */
static int gradient_projection(epa_workspace *ws, wb_real *u)
{
    for (int i = 0; i < M; ++i) {
        wb_real s = 0;
        for (int q = 0; q < K; ++q)
            s -= ws->GB[q * M + i] * ws->Gv[q];
        ws->cG[i] = s;
    }
    wb_real gmax = 0;
    for (int i = 0; i < M; ++i)
        for (int j = i; j < M; ++j) {
            wb_real s = 0;
            for (int q = 0; q < K; ++q)
                s += ws->GB[q * M + i] * ws->GB[q * M + j];
            ws->G[i * M + j] = ws->G[j * M + i] = s;
            if (i == j)
                gmax = WB_MAX(gmax, s);
        }
    wb_real shift = ws->opt.gp_shift * WB_MAX(gmax, WB_TINY);
    for (int it = 1; it <= ws->opt.gp_max_iter; ++it) {
        cauchy_point(ws, u);
        subspace_step(ws, shift);
        wb_real dmax = 0, umax_abs = 0;
        for (int i = 0; i < M; ++i) {
            dmax = WB_MAX(dmax, WB_FABS(ws->uH[i] - u[i]));
            umax_abs = WB_MAX(umax_abs, WB_FABS(ws->uH[i]));
            u[i] = ws->uH[i];
        }
        if (dmax < ws->opt.gp_tol * (1 + umax_abs)) {
            ws->info.gp_iterations = it;
            return 1;
        }
    }
    ws->info.gp_iterations = ws->opt.gp_max_iter;
    return 0;
}

/* --- active-set polish --------------------------------------------------------------------------------- */

/* In single precision the Newton systems of the last exterior iterations have condition numbers up to
 * kappa_max: EPA ends about 1e-4 from the solution, with some bounds that are active at the solution
 * still slightly inside, although the problem itself is well conditioned. The polish is a primal
 * active-set iteration started from where EPA ended (bounds within POLISH_NEAR of their range counted
 * active): it solves the equality-constrained problem on the current set,
 *     min u_F'W_FF u_F + g_F'u_F  s.t.  B_F u_F = w,   g_F = c_F + 2 W_FA u_A,  w = v - B_A u_A,
 * through its KKT conditions (lambda = -S^-1 (2 w + B_F W_FF^-1 g_F), S = B_F W_FF^-1 B_F',
 * u_F = -W_FF^-1 (g_F + B_F' lambda) / 2, one step of iterative refinement on B_F u_F = w), fixes the
 * free variables beyond a bound at it, else frees the active bound whose multiplier has the wrong sign
 * (2 W u + c + B'lambda > 0 at an upper bound, < 0 at a lower one, beyond tol), until a KKT point of
 * the whole problem is found (u replaced, 1) or the set fails (rank, iteration limit: u kept, 0). */
#define POLISH_NEAR ((wb_real)1e-3)

/* The KKT solution on the set ws->pact into ws->pu (free entries, by F) and ws->plam; 0 if singular. */
static int polish_kkt(epa_workspace *ws, const wb_real *v, const wb_real *u, int nf)
{
    const int *F = ws->free_idx, *act = ws->pact;
    wb_real *Y = ws->pY, *S = ws->pS, *g = ws->pg, *w = ws->pw, *lam = ws->plam, *uf = ws->pu;
    const wb_real *W = ws->W, *B = ws->B;
    for (int a = 0; a < nf; ++a) /* W_FF (Gs) and g_F */
        for (int b = 0; b < nf; ++b)
            ws->Gs[a * nf + b] = W[F[a] * M + F[b]];
    for (int a = 0; a < nf; ++a) {
        wb_real s = ws->cu[F[a]];
        for (int i = 0; i < M; ++i)
            if (act[i])
                s += 2 * W[F[a] * M + i] * u[i];
        g[a] = s;
    }
    for (int c = 0; c < K; ++c) { /* w = v - B_A u_A */
        wb_real s = v[c];
        for (int i = 0; i < M; ++i)
            if (act[i])
                s -= B[c * M + i] * u[i];
        w[c] = s;
    }
    if (!wb_cholesky(ws->Gs, ws->Ls, ws->Ls_inv, nf, nf))
        return 0;
    for (int c = 0; c < K; ++c) { /* Y = W_FF^-1 B_F' (nf x K, by rows) */
        for (int a = 0; a < nf; ++a)
            ws->ps[a] = B[c * M + F[a]];
        wb_chol_solve(ws->Ls, ws->Ls_inv, ws->ps, ws->ps, nf, nf);
        for (int a = 0; a < nf; ++a)
            Y[a * K + c] = ws->ps[a];
    }
    for (int c = 0; c < K; ++c)
        for (int d = 0; d < K; ++d) {
            wb_real s = 0;
            for (int a = 0; a < nf; ++a)
                s += B[c * M + F[a]] * Y[a * K + d];
            S[c * K + d] = s;
        }
    if (!wb_cholesky(S, ws->pLS, ws->pLS_inv, K, K))
        return 0;
    wb_real dmax = 0, dmin = WB_INF; /* B_F numerically rank deficient: no unique multipliers */
    for (int c = 0; c < K; ++c) {
        dmax = WB_MAX(dmax, ws->pLS[c * K + c]);
        dmin = WB_MIN(dmin, ws->pLS[c * K + c]);
    }
    if (dmin <= ws->opt.rank_tol * dmax)
        return 0;
    wb_chol_solve(ws->Ls, ws->Ls_inv, g, ws->cs, nf, nf); /* W_FF^-1 g_F */
    for (int c = 0; c < K; ++c) {
        wb_real s = 2 * w[c];
        for (int a = 0; a < nf; ++a)
            s += B[c * M + F[a]] * ws->cs[a];
        lam[c] = -s;
    }
    wb_chol_solve(ws->pLS, ws->pLS_inv, lam, lam, K, K);
    for (int a = 0; a < nf; ++a) {
        wb_real s = ws->cs[a];
        for (int c = 0; c < K; ++c)
            s += Y[a * K + c] * lam[c];
        uf[a] = -(wb_real)0.5 * s;
    }
    /* refinement: d = Y S^-1 (w - B_F u_F) restores B_F u_F = w; lambda changes by -2 S^-1 (w - B_F u_F) */
    for (int c = 0; c < K; ++c) {
        wb_real s = w[c];
        for (int a = 0; a < nf; ++a)
            s -= B[c * M + F[a]] * uf[a];
        ws->Gv[c] = s;
    }
    wb_chol_solve(ws->pLS, ws->pLS_inv, ws->Gv, ws->Gv, K, K);
    for (int a = 0; a < nf; ++a)
        for (int c = 0; c < K; ++c)
            uf[a] += Y[a * K + c] * ws->Gv[c];
    for (int c = 0; c < K; ++c)
        lam[c] -= 2 * ws->Gv[c];
    return 1;
}

static int polish(epa_workspace *ws, const wb_real *v, wb_real *u)
{
    int *F = ws->free_idx, *act = ws->pact;
    wb_real *x = ws->tmp;
    wb_real scale = 1;
    for (int i = 0; i < M; ++i) {
        wb_real near = POLISH_NEAR * (ws->ub[i] - ws->lb[i]);
        act[i] = u[i] <= ws->lb[i] + near ? -1 : (u[i] >= ws->ub[i] - near ? 1 : 0);
        x[i] = act[i] < 0 ? ws->lb[i] : (act[i] > 0 ? ws->ub[i] : u[i]);
        scale = WB_MAX(scale, WB_FABS(u[i]));
    }
    wb_real tol = ws->opt.feas_tol * scale;
    for (int it = 0; it < 2 * M; ++it) {
        int nf = 0;
        for (int i = 0; i < M; ++i)
            if (!act[i])
                F[nf++] = i;
        if (nf < K || !polish_kkt(ws, v, x, nf))
            return 0;
        int fixed = 0;
        for (int a = 0; a < nf; ++a) { /* free variables beyond a bound: fixed there */
            int i = F[a];
            if (ws->pu[a] < ws->lb[i] - tol || ws->pu[a] > ws->ub[i] + tol) {
                act[i] = ws->pu[a] < ws->lb[i] ? -1 : 1;
                x[i] = act[i] < 0 ? ws->lb[i] : ws->ub[i];
                fixed = 1;
            }
        }
        if (fixed)
            continue;
        for (int a = 0; a < nf; ++a)
            x[F[a]] = WB_CLIP(ws->pu[a], ws->lb[F[a]], ws->ub[F[a]]);
        wb_real gmax = 0;
        for (int i = 0; i < M; ++i) { /* 2 W u + c + B'lambda */
            wb_real s = ws->cu[i];
            for (int j = 0; j < M; ++j)
                s += 2 * ws->W[i * M + j] * x[j];
            for (int c = 0; c < K; ++c)
                s += ws->B[c * M + i] * ws->plam[c];
            ws->gc[i] = s;
            gmax = WB_MAX(gmax, WB_FABS(s));
        }
        int worst = -1;
        wb_real worst_s = ws->opt.grad_tol * (1 + gmax);
        for (int i = 0; i < M; ++i) {
            wb_real wrong = act[i] > 0 ? ws->gc[i] : (act[i] < 0 ? -ws->gc[i] : 0);
            if (wrong > worst_s) {
                worst_s = wrong;
                worst = i;
            }
        }
        if (worst < 0) {
            for (int i = 0; i < M; ++i)
                u[i] = x[i];
            return 1;
        }
        act[worst] = 0; /* its multiplier has the wrong sign: free it */
    }
    return 0;
}

/* --- Algorithm 1 -------------------------------------------------------------------------------------- */

static wb_real largest_residual(const epa_workspace *ws)
{
    wb_real worst = 0;
    for (int i = 0; i < 2 * M + P_IN(ws); ++i)
        if (ws->r[i] > worst)
            worst = ws->r[i];
    return worst;
}

/* 1 when the last window + 1 successful iterates moved by at most progress_tol * scale (6.3.1). */
static int little_progress(const epa_workspace *ws, int n_hist, wb_real scale)
{
    if (n_hist <= WB_EPA_WINDOW)
        return 0;
    int old = ((n_hist - 1 - WB_EPA_WINDOW) % (WB_EPA_WINDOW + 1)) * NK;
    wb_real dmax = 0;
    for (int j = 0; j < NK; ++j)
        dmax = WB_MAX(dmax, WB_FABS(ws->x[j] - ws->hist[old + j]));
    return dmax <= ws->opt.progress_tol * scale;
}

/* --- step 5: optimality certificate of a solved exterior path ----------------------------------------- */

/* The Python reference's certified_optimum (and the core's _certified), our addition to step 5: x_alpha
 * only tends to x*_Q as alpha -> 0 and the stop tests can end the path at a point of Psi away from it.
 * The alpha -> 0 limit of the Newton point (6.41) on the rows S of (6.9c) violated or active at x,
 * x_S = A_S' w with (A_S A_S') w = b_S, minimises f = x'x + c0 on A_S x = b_S with multipliers -2 w; it is
 * x*_Q when w <= WB_EPA_CERT_SIGN_TOL max |w| (multipliers >= 0) and A x_S <= b + threshold. */

/* Largest violation of (6.9c) accepted: WB_EPA_CERT_TOL (1 + max |lb|, |ub|, |b_in| over the finite
 * entries: the data's own units) + WB_EPA_CERT_ROUNDING eps scale (the rounding of u = u0 + N x when u0
 * lies far outside the box). */
static wb_real certificate_threshold(const epa_workspace *ws, wb_real scale)
{
    wb_real data = 0;
    for (int i = 0; i < M; ++i) {
        if (WB_FABS(ws->lb[i]) < WB_INF)
            data = WB_MAX(data, WB_FABS(ws->lb[i]));
        if (WB_FABS(ws->ub[i]) < WB_INF)
            data = WB_MAX(data, WB_FABS(ws->ub[i]));
    }
    for (int q = 0; q < P_IN(ws); ++q)
        if (WB_FABS(ws->bin[q]) < WB_INF)
            data = WB_MAX(data, WB_FABS(ws->bin[q]));
    return WB_EPA_CERT_TOL * (1 + data) + WB_EPA_CERT_ROUNDING * WB_EPS * scale;
}

/* Row i of (6.9c) without its sign (N_i for both sides of box row i, (A_in N)_q), its sign and its b;
 * EPA_LAZY forms N or the row of A_in N first when the path never needed it. */
static const wb_real *certificate_row(epa_workspace *ws, int i, wb_real *sign, wb_real *b)
{
    if (i >= 2 * M) {
        int q = i - 2 * M;
        if (EPA_LAZY && !ws->ain_row[q]) {
            for (int j = 0; j < M; ++j)
                ws->AinN[q * NK + j] = ws->Ain[q * M + j];
            ws->ain_row[q] = 1;
            lower_solve_rows(ws, &q, 1);
        }
        *sign = 1;
        *b = ws->bnull[q];
        return ws->AinN + q * NK;
    }
    if (EPA_LAZY && !ws->n_valid)
        nullspace_matrix(ws);
    int row = i < M ? i : i - M;
    *sign = i < M ? 1 : -1;
    *b = i < M ? ws->ub[row] - ws->u0[row] : ws->u0[row] - ws->lb[row];
    return ws->N + row * NK;
}

/* xs = A_S' w. */
static void certificate_point(epa_workspace *ws, int nv, wb_real *xs)
{
    for (int j = 0; j < NK; ++j)
        xs[j] = 0;
    for (int a = 0; a < nv; ++a) {
        const wb_real *row = ws->crow[a];
        wb_real wa = ws->csign[a] * ws->cw[a];
        for (int j = 0; j < NK; ++j)
            xs[j] += wa * row[j];
    }
}

/* K = A_S A_S' (lower triangle, leading dimension nv) and its largest diagonal entry. */
static wb_real active_gram(epa_workspace *ws, int nv)
{
    wb_real kmax = 0;
    for (int a = 0; a < nv; ++a) {
        const wb_real *ra = ws->crow[a];
        for (int c = 0; c <= a; ++c) {
            const wb_real *rc = ws->crow[c];
            wb_real acc = 0;
            for (int j = 0; j < NK; ++j)
                acc += ra[j] * rc[j];
            ws->cK[a * nv + c] = ws->csign[a] * ws->csign[c] * acc;
        }
        kmax = WB_MAX(kmax, ws->cK[a * nv + a]);
    }
    return kmax;
}

/* w = (A_S A_S')^-1 b_S, factorised in place, + WB_EPA_CERT_SHIFT max_a K_aa I when the rows are dependent
 * (the plain factorisation fails); 0 if both fail. */
static int least_norm_multipliers(epa_workspace *ws, int nv)
{
    wb_real kmax = active_gram(ws, nv);
    if (!wb_cholesky(ws->cK, ws->cK, ws->cK_inv, nv, nv)) {
        active_gram(ws, nv); /* the failed factorisation overwrote K */
        wb_real shift = WB_EPA_CERT_SHIFT * WB_MAX(kmax, WB_TINY);
        for (int a = 0; a < nv; ++a)
            ws->cK[a * nv + a] += shift;
        if (!wb_cholesky(ws->cK, ws->cK, ws->cK_inv, nv, nv))
            return 0;
    }
    wb_chol_solve(ws->cK, ws->cK_inv, ws->cb, ws->cw, nv, nv);
    return 1;
}

/* One step of iterative refinement of w and xs: w += (A_S A_S')^-1 (b_S - A_S xs). */
static void refine_least_norm(epa_workspace *ws, int nv, wb_real *xs)
{
    for (int a = 0; a < nv; ++a) {
        const wb_real *row = ws->crow[a];
        wb_real acc = 0;
        for (int j = 0; j < NK; ++j)
            acc += row[j] * xs[j];
        ws->cres[a] = ws->cb[a] - ws->csign[a] * acc;
    }
    wb_chol_solve(ws->cK, ws->cK_inv, ws->cres, ws->cres, nv, nv);
    for (int a = 0; a < nv; ++a)
        ws->cw[a] += ws->cres[a];
    certificate_point(ws, nv, xs);
}

/* EPA_LAZY: 0 for a row of (6.9c) the path never violated (its N or A_in N row not formed): its
 * multiplier at the end of the path is 0, so S starts without it (as in the core); it joins S, formed
 * then, if x_S violates it. */
static int formed_row(const epa_workspace *ws, int i)
{
    if (!EPA_LAZY)
        return 1;
    return i < 2 * M ? ws->n_valid : ws->ain_row[i - 2 * M];
}

/* 1 when x*_Q is certified from the end x of the path (ws->r: x's residuals), with xs = x_S and ws->u,
 * ws->r its u and residuals; else 0 (ws->u, ws->r overwritten). S starts as the (formed) rows with
 * r > -threshold; each of up to WB_EPA_CERT_PASSES passes solves for x_S (one step of iterative
 * refinement when x_S misses the threshold); rows whose multiplier has the wrong sign leave S and rows
 * violated at x_S join it. A box row with both sides in S (lb = ub) is one equality row, its multiplier
 * of either sign. */
static int certified_optimum(epa_workspace *ws, wb_real threshold, wb_real *xs)
{
    unsigned char *state = ws->cstate;
    const int rows = 2 * M + P_IN(ws);
    for (int i = 0; i < rows; ++i)
        state[i] = ws->r[i] > -threshold && formed_row(ws, i);
    for (int pass = 0; pass < WB_EPA_CERT_PASSES; ++pass) {
        for (int i = 0; i < M; ++i)
            if (state[i] && state[M + i]) {
                state[M + i] = 0;
                state[i] = 2;
            }
        int nv = 0;
        for (int i = 0; i < rows; ++i)
            if (state[i]) {
                ws->cidx[nv] = i;
                ws->crow[nv] = certificate_row(ws, i, &ws->csign[nv], &ws->cb[nv]);
                ++nv;
            }
        if (!least_norm_multipliers(ws, nv))
            return 0;
        certificate_point(ws, nv, xs);
        residuals(ws, xs);
        wb_real worst = largest_residual(ws);
        if (worst > threshold) { /* rounding in A_S A_S' */
            refine_least_norm(ws, nv, xs);
            residuals(ws, xs);
            worst = largest_residual(ws);
        }
        wb_real wmax = 0;
        for (int a = 0; a < nv; ++a)
            wmax = WB_MAX(wmax, WB_FABS(ws->cw[a]));
        int certified = worst <= threshold;
        for (int a = 0; a < nv; ++a)
            if (ws->cw[a] > WB_EPA_CERT_SIGN_TOL * wmax && state[ws->cidx[a]] == 1) {
                state[ws->cidx[a]] = 0;
                certified = 0;
            }
        if (certified)
            return 1;
        for (int i = 0; i < rows; ++i)
            if (ws->r[i] > threshold && !state[i])
                state[i] = 1;
    }
    return 0;
}

static void record_done(epa_workspace *ws, int status, int it, int newton)
{
    ws->info.status = status;
    ws->info.exterior_iterations = it;
    ws->info.newton_steps = newton;
}

int epa_solve(epa_workspace *ws, const wb_real *v, wb_real *u_out)
{
    const epa_options *o = &ws->opt;
    ws->info.gp_iterations = 0;
    if (!ws->factored) {
        int code = factorize(ws);
        if (code != WB_SOLVED) {
            record_done(ws, code, 0, 0);
            return code;
        }
        ws->factored = 1;
    }
    /* steps 1)-2): u0 (6.40); N (6.38) and A_in N only when the iterations need them */
    wb_real c0 = initial_solution(ws, v);
    for (int q = 0; q < P_IN(ws); ++q) {
        wb_real s = ws->bin[q];
        for (int i = ws->ain_first[q]; i < ws->ain_end[q]; ++i)
            s -= ws->Ain[q * M + i] * ws->u0[i];
        ws->bnull[q] = s;
    }
    wb_real pen = residuals_at_u0(ws);
    if (pen == 0) { /* u0 feasible (6.2.1) */
        for (int i = 0; i < M; ++i)
            u_out[i] = WB_CLIP(ws->u0[i], ws->lb[i], ws->ub[i]);
        epa_reset(ws);
        return WB_SOLVED;
    }
    if (EPA_LAZY) { /* rows formed on demand (lazy_rows) */
        if (!ws->ain_n_valid)
            for (int q = 0; q < P_IN(ws); ++q)
                ws->ain_row[q] = 0;
        ws->ain_n_valid = 1;
    } else {
        if (!ws->n_valid)
            nullspace_matrix(ws);
        if (!ws->ain_n_valid)
            inequalities_in_nullspace(ws);
    }
    wb_real scale = 0;
    for (int i = 0; i < M; ++i) {
        if (WB_FABS(ws->ub[i]) < WB_INF)
            scale = WB_MAX(scale, WB_FABS(ws->ub[i] - ws->u0[i]));
        if (WB_FABS(ws->lb[i]) < WB_INF)
            scale = WB_MAX(scale, WB_FABS(ws->u0[i] - ws->lb[i]));
    }
    for (int q = 0; q < P_IN(ws); ++q)
        if (WB_FABS(ws->bnull[q]) < WB_INF)
            scale = WB_MAX(scale, WB_FABS(ws->bnull[q]));
    scale += 1;
    wb_real f_offset = WB_MAX((wb_real)0, -c0) + o->f_offset;

    /* step 3): initial values (6.3.5) */
    wb_real alpha, alpha_ok;
    wb_real alpha_start = o->hot_start ? ws->info.alpha : 0;
    if (alpha_start > 0) {
        for (int j = 0; j < NK; ++j)
            ws->x[j] = o->hot_shrink * ws->x_state[j];
        alpha = WB_MAX(o->hot_alpha_factor * alpha_start, o->hot_alpha_min);
        alpha_ok = WB_MAX(o->alpha_init, 2 * alpha);
        pen = residuals(ws, ws->x);
    } else {
        for (int j = 0; j < NK; ++j)
            ws->x[j] = 0;
        alpha_ok = o->alpha_init;
        alpha = WB_MIN((wb_real)0.5 * alpha_ok, pen / (c0 + f_offset));
    }
    for (int j = 0; j < NK; ++j)
        ws->hist[j] = ws->x[j];
    int n_hist = 1, newton_total = 0, converged = 0, it = 0, r_is_x = 1;

    /* step 4): exterior iterations */
    for (it = 1; it <= o->max_iter; ++it) {
        for (int j = 0; j < NK; ++j)
            ws->xn[j] = ws->x[j];
        int success = 0;
        if (!r_is_x)
            pen = residuals(ws, ws->xn);
        for (int s = 0; s < o->newton_steps; ++s) { /* 4.1) Newton steps for this alpha */
            ++newton_total;
            if (!newton_step(ws, alpha, s > 0))
                break;
            pen = residuals(ws, ws->xn);
            if (gradient(ws, ws->xn, alpha) < o->grad_tol * scale) {
                success = 1;
                break;
            }
        }
        r_is_x = success;
        if (success) { /* 4.2) reduce alpha (6.43) */
            wb_real xx = 0;
            for (int j = 0; j < NK; ++j) {
                ws->x[j] = ws->xn[j];
                xx += ws->x[j] * ws->x[j];
            }
            alpha_ok = alpha;
            alpha = WB_MAX(WB_MIN((wb_real)0.5 * alpha, pen / (xx + c0 + f_offset)), WB_TINY);
        } else { /* 4.2) back towards the last successful alpha (6.44) */
            alpha = (wb_real)0.5 * (alpha_ok + alpha);
        }
        if (success) { /* 4.3) stopping criteria after a successful iteration */
            int slot = (n_hist % (WB_EPA_WINDOW + 1)) * NK;
            for (int j = 0; j < NK; ++j)
                ws->hist[slot + j] = ws->x[j];
            ++n_hist;
            if (largest_residual(ws) <= o->violation_tol * scale || little_progress(ws, n_hist, scale)) {
                converged = 1;
                break;
            }
        }
    }
    if (it > o->max_iter)
        it = o->max_iter;

    /* step 5): result and infeasibility handling (6.15), (6.33) */
    if (!r_is_x)
        residuals(ws, ws->x);
    wb_real worst = largest_residual(ws);
    for (int i = 0; i < M; ++i)
        u_out[i] = WB_CLIP(ws->u[i], ws->lb[i], ws->ub[i]);
    for (int j = 0; j < NK; ++j)
        ws->x_state[j] = ws->x[j];
    int status;
    if (worst <= o->feas_tol * scale) {
        status = converged ? WB_SOLVED : WB_MAX_ITER;
        if (status == WB_SOLVED) { /* solved only at a certified optimum; u is then x_S's */
            if (certified_optimum(ws, certificate_threshold(ws, scale), ws->xn))
                for (int i = 0; i < M; ++i)
                    u_out[i] = WB_CLIP(ws->u[i], ws->lb[i], ws->ub[i]);
            else
                status = WB_NUMERICAL_ERROR;
        }
        if (status == WB_SOLVED && o->polish && K > 0 && P_IN(ws) == 0)
            polish(ws, v, u_out);
    } else {
        status = converged ? WB_INFEASIBLE : WB_MAX_ITER;
        if (K > 0 && (o->infeasible == EPA_GRADIENT_PROJECTION || (o->infeasible == EPA_AUTO && !ws->equal_sv))) {
            for (int a = 0; a < K; ++a) {
                wb_real s = 0;
                for (int b = 0; b < K; ++b)
                    s += ws->Wv[a * K + b] * v[b];
                ws->Gv[a] = s;
            }
            if (!gradient_projection(ws, u_out))
                status = WB_MAX_ITER;
        }
    }
    ws->info.alpha = alpha_ok;
    record_done(ws, status, it, newton_total);
    return status;
}

#ifdef WB_TIMING
typedef struct {
    epa_workspace *ws;
    const wb_real *v;
    wb_real *u;
} epa_timed;

static void epa_cold_call(void *ctx)
{
    epa_timed *c = (epa_timed *)ctx;
    c->ws->factored = 0; /* a new problem: factorisations (6.35)-(6.38) and a cold start */
    epa_reset(c->ws);
    epa_solve(c->ws, c->v, c->u);
}

double epa_time_solve(epa_workspace *ws, const wb_real *v, wb_real *u, int samples, int batch)
{
    epa_timed c = {ws, v, u};
    return wb_median_ns(epa_cold_call, &c, samples, batch);
}
#endif
