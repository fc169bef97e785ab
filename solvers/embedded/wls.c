/* Active-set WLS (see wls.h), the steps of solvers.wls.active_set_lsq. */
#ifdef WB_TIMING
#define _POSIX_C_SOURCE 199309L
#endif
#include "wls.h"
#include "wb_timing.h"

#define M WB_M
#define K WB_K
#define R WLS_ROWS


void wls_init(wls_workspace *ws)
{
    ws->max_iter = WB_WLS_MAX_ITER;
    ws->hot_start = 1;
    ws->gamma = WB_WLS_GAMMA;
    for (int i = 0; i < M * M; ++i)
        ws->Wu[i] = (i % (M + 1) == 0) ? 1 : 0;
    for (int i = 0; i < K * K; ++i)
        ws->Wv[i] = (i % (K + 1) == 0) ? 1 : 0;
    for (int i = 0; i < K * M; ++i)
        ws->B[i] = 0;
    for (int i = 0; i < M; ++i) {
        ws->lb[i] = -1;
        ws->ub[i] = 1;
        ws->up[i] = 0;
    }
    ws->dirty = 1;
    wls_reset(ws);
}

unsigned long wls_workspace_size(void) { return (unsigned long)sizeof(wls_workspace); }

void wls_set_weights(wls_workspace *ws, const wb_real *Wu, const wb_real *Wv, wb_real gamma)
{
    for (int i = 0; i < M * M; ++i)
        ws->Wu[i] = Wu[i];
    for (int i = 0; i < K * K; ++i)
        ws->Wv[i] = Wv ? Wv[i] : ((i % (K + 1) == 0) ? 1 : 0);
    ws->gamma = gamma;
    ws->dirty = 1;
}

void wls_set_B(wls_workspace *ws, const wb_real *B)
{
    for (int i = 0; i < K * M; ++i)
        ws->B[i] = B[i];
    ws->dirty = 1;
}

void wls_set_bounds(wls_workspace *ws, const wb_real *umin, const wb_real *umax)
{
    for (int i = 0; i < M; ++i) {
        ws->lb[i] = umin[i];
        ws->ub[i] = umax[i];
    }
    ws->consistent = 0;
    ws->dirty = 1;
}

void wls_set_preferred(wls_workspace *ws, const wb_real *up)
{
    for (int i = 0; i < M; ++i)
        ws->up[i] = up ? up[i] : 0;
    ws->dirty = 1;
}

void wls_reset(wls_workspace *ws)
{
    for (int i = 0; i < M; ++i) {
        ws->u[i] = (wb_real)0.5 * (ws->lb[i] + ws->ub[i]);
        ws->wset[i] = 0;
    }
    ws->consistent = 0;
}

/* A = [sqrt(gamma) Wv B; Wu], b's lower part Wu up, the box-dependent part of the multiplier tolerance
 * |A|'(|A| max(|lb|, |ub|)), the step tolerance and the bound of the control cost over the box. */
static void rebuild(wls_workspace *ws)
{
    wb_real sg = WB_SQRT(ws->gamma), wnorm = 0, farnorm = 0;
    for (int a = 0; a < K; ++a)
        for (int i = 0; i < M; ++i) {
            wb_real s = 0;
            for (int c = 0; c < K; ++c)
                s += ws->Wv[a * K + c] * ws->B[c * M + i];
            ws->A[a * M + i] = sg * s;
        }
    for (int a = 0; a < M; ++a) {
        wb_real s = 0;
        for (int i = 0; i < M; ++i) {
            ws->A[(K + a) * M + i] = ws->Wu[a * M + i];
            s += ws->Wu[a * M + i] * ws->up[i];
            wnorm += ws->Wu[a * M + i] * ws->Wu[a * M + i];
        }
        ws->b[K + a] = s;
    }
    wb_real span = 1;
    for (int i = 0; i < M; ++i) {
        span = WB_MAX(span, ws->ub[i] - ws->lb[i]);
        wb_real far = WB_MAX(WB_FABS(ws->lb[i] - ws->up[i]), WB_FABS(ws->ub[i] - ws->up[i]));
        farnorm += far * far;
    }
    ws->ptol = (wb_real)1e-13 * span;
    ws->control_bound = wnorm * farnorm;
    for (int a = 0; a < R; ++a) { /* rhs: |A| max(|lb|, |ub|) */
        wb_real s = 0;
        for (int i = 0; i < M; ++i)
            s += WB_FABS(ws->A[a * M + i]) * WB_MAX(WB_FABS(ws->lb[i]), WB_FABS(ws->ub[i]));
        ws->rhs[a] = s;
    }
    for (int i = 0; i < M; ++i) {
        wb_real s = 0;
        for (int a = 0; a < R; ++a)
            s += WB_FABS(ws->A[a * M + i]) * ws->rhs[a];
        ws->absAT_fixed[i] = s;
    }
    ws->dirty = 0;
}

/* A feasible start consistent with its working set (solvers._common.start_point). */
static void start_point(wls_workspace *ws)
{
    for (int i = 0; i < M; ++i) {
        ws->u[i] = WB_CLIP(ws->u[i], ws->lb[i], ws->ub[i]);
        if (ws->wset[i] == 0 && ws->lb[i] == ws->ub[i])
            ws->wset[i] = 1;
        if (ws->wset[i] < 0)
            ws->u[i] = ws->lb[i];
        if (ws->wset[i] > 0)
            ws->u[i] = ws->ub[i];
    }
}

static void residual(wls_workspace *ws)
{
    for (int a = 0; a < R; ++a) {
        wb_real s = ws->b[a];
        for (int i = 0; i < M; ++i)
            s -= ws->A[a * M + i] * ws->u[i];
        ws->d[a] = s;
    }
}

/* p[free] = argmin ||A[:, free] p - d|| (Householder QR, full column rank since Wu is regular). The
 * free columns are stored contiguously (column f at QR + f * R) so that the reflections run along
 * contiguous memory. */
static void free_least_squares(wls_workspace *ws, int nf)
{
    wb_real *Q = ws->QR, *y = ws->rhs;
    for (int f = 0; f < nf; ++f)
        for (int a = 0; a < R; ++a)
            Q[f * R + a] = ws->A[a * M + ws->free_idx[f]];
    for (int a = 0; a < R; ++a)
        y[a] = ws->d[a];
    for (int j = 0; j < nf; ++j) {
        wb_real *v = Q + j * R;
        wb_real alpha = v[j], xnorm = 0;
        for (int a = j + 1; a < R; ++a)
            xnorm += v[a] * v[a];
        xnorm = WB_SQRT(xnorm);
        if (xnorm == 0) {
            ws->tau[j] = 0;
            continue;
        }
        wb_real beta = -WB_COPYSIGN(WB_HYPOT(alpha, xnorm), alpha);
        wb_real tau = (beta - alpha) / beta, scal = 1 / (alpha - beta);
        for (int a = j + 1; a < R; ++a)
            v[a] *= scal;
        v[j] = beta;
        ws->tau[j] = tau;
        for (int c = j + 1; c < nf; ++c) { /* H_j on the remaining columns */
            wb_real *col = Q + c * R;
            wb_real w = col[j];
            for (int a = j + 1; a < R; ++a)
                w += v[a] * col[a];
            w *= tau;
            col[j] -= w;
            for (int a = j + 1; a < R; ++a)
                col[a] -= w * v[a];
        }
        wb_real w = y[j]; /* H_j on the right-hand side */
        for (int a = j + 1; a < R; ++a)
            w += v[a] * y[a];
        w *= tau;
        y[j] -= w;
        for (int a = j + 1; a < R; ++a)
            y[a] -= w * v[a];
    }
    for (int j = nf - 1; j >= 0; --j) {
        wb_real s = y[j];
        for (int c = j + 1; c < nf; ++c)
            s -= Q[c * R + j] * y[c];
        y[j] = s / Q[j * R + j];
    }
    for (int i = 0; i < M; ++i)
        ws->p[i] = 0;
    for (int f = 0; f < nf; ++f)
        ws->p[ws->free_idx[f]] = y[f];
}

/* gamma ||Wv (B u - v)||^2 above the largest control cost over the box: v is not attainable. */
static int certified_unattainable(const wls_workspace *ws, const wb_real *v)
{
    wb_real penalty = 0, cost = 0;
    for (int a = 0; a < K; ++a) {
        wb_real r = 0;
        for (int c = 0; c < K; ++c) {
            wb_real s = -v[c];
            for (int i = 0; i < M; ++i)
                s += ws->B[c * M + i] * ws->u[i];
            r += ws->Wv[a * K + c] * s;
        }
        penalty += r * r;
    }
    penalty *= ws->gamma;
    for (int a = 0; a < M; ++a) {
        wb_real e = 0;
        for (int i = 0; i < M; ++i)
            e += ws->Wu[a * M + i] * (ws->u[i] - ws->up[i]);
        cost += e * e;
    }
    if (penalty <= cost)
        return 0;
    return penalty > ws->control_bound * (1 + (wb_real)1e-9) + (wb_real)1e-12;
}

int wls_solve(wls_workspace *ws, const wb_real *v, wb_real *u_out)
{
    if (ws->dirty)
        rebuild(ws);
    if (!ws->hot_start)
        wls_reset(ws);
    start_point(ws);
    wb_real sg = WB_SQRT(ws->gamma);
    for (int a = 0; a < K; ++a) {
        wb_real s = 0;
        for (int c = 0; c < K; ++c)
            s += ws->Wv[a * K + c] * v[c];
        ws->b[a] = sg * s;
    }
    wb_real tol = 0; /* 8 eps max_i (|A|'|b| + fixed)_i */
    for (int i = 0; i < M; ++i) {
        wb_real s = ws->absAT_fixed[i];
        for (int a = 0; a < R; ++a)
            s += WB_FABS(ws->A[a * M + i]) * WB_FABS(ws->b[a]);
        tol = WB_MAX(tol, s);
    }
    tol *= 8 * WB_EPS;
    residual(ws);
    int zero_steps = 0, converged = 0, it;
    for (it = 1; it <= ws->max_iter; ++it) {
        int nf = 0, outside = 0;
        for (int i = 0; i < M; ++i)
            if (ws->wset[i] == 0)
                ws->free_idx[nf++] = i;
        if (nf)
            free_least_squares(ws, nf);
        else
            for (int i = 0; i < M; ++i)
                ws->p[i] = 0;
        for (int i = 0; i < M; ++i) {
            wb_real ui = ws->u[i] + ws->p[i];
            outside |= ui < ws->lb[i] || ui > ws->ub[i];
        }
        if (outside) { /* ratio test over the free variables */
            wb_real alpha = 1, side = 0;
            int j = -1;
            for (int f = 0; f < nf; ++f) {
                int i = ws->free_idx[f];
                wb_real pi = ws->p[i], step, s;
                if (pi < -ws->ptol) {
                    step = (ws->lb[i] - ws->u[i]) / pi;
                    s = -1;
                } else if (pi > ws->ptol) {
                    step = (ws->ub[i] - ws->u[i]) / pi;
                    s = 1;
                } else {
                    continue;
                }
                if (step < alpha) {
                    alpha = step;
                    j = i;
                    side = s;
                }
            }
            alpha = WB_MAX(alpha, (wb_real)0);
            if (j >= 0) { /* to the first bound met, which joins the working set */
                zero_steps += alpha == 0;
                for (int i = 0; i < M; ++i)
                    ws->u[i] = WB_CLIP(ws->u[i] + alpha * ws->p[i], ws->lb[i], ws->ub[i]);
                ws->wset[j] = side;
                ws->u[j] = side > 0 ? ws->ub[j] : ws->lb[j];
                residual(ws);
                continue;
            }
        }
        for (int i = 0; i < M; ++i) /* the full step (violations beyond ptol were rounding noise) */
            ws->u[i] = outside ? WB_CLIP(ws->u[i] + ws->p[i], ws->lb[i], ws->ub[i]) : ws->u[i] + ws->p[i];
        residual(ws);
        int leave = -1;
        wb_real most = -tol;
        for (int i = 0; i < M; ++i) { /* multipliers ws * A'd; stuck actuators never leave */
            wb_real s = 0;
            for (int a = 0; a < R; ++a)
                s += ws->A[a * M + i] * ws->d[a];
            wb_real lam = (ws->lb[i] == ws->ub[i]) ? 0 : ws->wset[i] * s;
            if (zero_steps >= 2) { /* Bland's rule against cycling: the lowest index */
                if (lam < -tol && leave < 0)
                    leave = i;
            } else if (lam < most) {
                most = lam;
                leave = i;
            }
        }
        if (leave < 0) {
            converged = 1;
            break;
        }
        ws->wset[leave] = 0;
    }
    ws->iterations = converged ? it : ws->max_iter;
    ws->consistent = 1;
    for (int i = 0; i < M; ++i)
        u_out[i] = ws->u[i];
    if (!converged)
        return WB_MAX_ITER;
    return certified_unattainable(ws, v) ? WB_INFEASIBLE : WB_SOLVED;
}

#ifdef WB_TIMING
typedef struct {
    wls_workspace *ws;
    const wb_real *v;
    wb_real *u;
} wls_timed;

static void wls_cold_call(void *ctx)
{
    wls_timed *c = (wls_timed *)ctx;
    wls_reset(c->ws);
    wls_solve(c->ws, c->v, c->u);
}

double wls_time_solve(wls_workspace *ws, const wb_real *v, wb_real *u, int samples, int batch)
{
    wls_timed c = {ws, v, u};
    return wb_median_ns(wls_cold_call, &c, samples, batch);
}
#endif
