/* The MPC step (see mpc_step.h): generated QP data + EPA, one static workspace. */
#ifdef WB_TIMING
#define _POSIX_C_SOURCE 199309L
#endif
#include <math.h>
#include "epa.h"
#include "wb_timing.h"
#include "mpc_step.h"
#include "mpc_config.h" /* sizes, the data function's name and header, parameters, input bounds */

#define MPC_CAT(a, b) a##b
#define MPC_XCAT(a, b) MPC_CAT(a, b)
#define MPC_SZ_IW MPC_XCAT(MPC_DATA, _SZ_IW)
#define MPC_SZ_W MPC_XCAT(MPC_DATA, _SZ_W)
#define MPC_SZ_ARG MPC_XCAT(MPC_DATA, _SZ_ARG)
#define MPC_SZ_RES MPC_XCAT(MPC_DATA, _SZ_RES)

static const double mpc_default_p[WB_DIM(MPC_NPAR)] = MPC_PARAMETERS;
static const double mpc_umin[MPC_NU] = MPC_UMIN;
static const double mpc_umax[MPC_NU] = MPC_UMAX;
static const double mpc_a_const[WB_DIM(MPC_NCONST * MPC_N)] = MPC_A_CONST;
#define MPC_NVARY (MPC_NIN - MPC_NCONST) /* rows of A_iq the data function gives */

static struct {
    epa_workspace epa;
    /* c_u = 2 c of the QP data in EPA's form; W, the varying rows of A_iq (row-major) and b_iq are
     * written by the data function straight into the EPA workspace */
    double cu[MPC_N], du[MPC_N];
    double p[WB_DIM(MPC_NPAR)];
    casadi_int iw[WB_DIM(MPC_SZ_IW)];
    double w[WB_DIM(MPC_SZ_W)];
} mpc;

int mpc_init(void)
{
    epa_init(&mpc.epa);
    mpc.epa.opt.hot_start = MPC_HOT_START; /* the tolerances and limits are those of wb_config.h */
    for (int q = 0; q < MPC_NIN; ++q)
        mpc.epa.bin[q] = HUGE_VAL;
    epa_set_inequality_rows(&mpc.epa, MPC_NCONST, 0, mpc_a_const, mpc.epa.bin); /* the constant rows, once */
    mpc_set_parameters(mpc_default_p);
    return WB_SOLVED;
}

void mpc_reset(void) { epa_reset(&mpc.epa); }

void mpc_set_parameters(const double *p)
{
    for (int i = 0; i < MPC_NPAR; ++i)
        mpc.p[i] = p[i];
}

int mpc_iterations(void) { return mpc.epa.info.exterior_iterations + mpc.epa.info.gp_iterations; }

void mpc_dimensions(int *dims)
{
    const int d[7] = {MPC_NX, MPC_NU, MPC_NP, MPC_NY, MPC_N, MPC_NIN, MPC_NPAR};
    for (int i = 0; i < 7; ++i)
        dims[i] = d[i];
}

/* 1 when a[0..n-1] are finite: x - x is 0 for finite x and NaN for inf and NaN (a branch-free sum the
 * compiler vectorises; the build keeps IEEE inf and NaN, no -ffinite-math-only). */
static int all_finite(const double *a, int n)
{
    double acc = 0;
    for (int i = 0; i < n; ++i)
        acc += a[i] - a[i];
    return acc == 0;
}

/* The finiteness test of workbench.mpc (W, c, A finite; b without NaN or -inf: +inf is no row); the
 * constant rows of A are finite by construction. */
static int finite_data(void)
{
    const double *b = mpc.epa.bin;
    if (!all_finite(mpc.epa.W, MPC_N * MPC_N) || !all_finite(mpc.cu, MPC_N)
        || !all_finite(mpc.epa.Ain + MPC_NCONST * MPC_N, MPC_NVARY * MPC_N))
        return 0;
    for (int i = 0; i < MPC_NIN; ++i)
        if (isnan(b[i]) || b[i] == -HUGE_VAL)
            return 0;
    return 1;
}

static int hold(const double *u_prev, double *u_out)
{
    for (int i = 0; i < MPC_NU; ++i)
        u_out[i] = u_prev[i];
    return WB_NUMERICAL_ERROR;
}

int mpc_step(const double *x, const double *u_prev, const double *r_preview, double *u_out)
{
    const double *arg[WB_DIM(MPC_SZ_ARG)] = {x, u_prev, r_preview, mpc.p};
    double *res[WB_DIM(MPC_SZ_RES)] = {mpc.epa.W, mpc.cu, mpc.epa.Ain + MPC_NCONST * MPC_N, mpc.epa.bin};
    if (MPC_DATA(arg, res, mpc.iw, mpc.w, 0) != 0 || !finite_data())
        return hold(u_prev, u_out);
    epa_set_weights(&mpc.epa, mpc.epa.W, mpc.cu, 0); /* in place: marks the data new */
    epa_set_inequality_rows(&mpc.epa, MPC_NIN, MPC_NCONST, mpc.epa.Ain + MPC_NCONST * MPC_N, mpc.epa.bin);
    const double no_equalities[1] = {0};
    int status = epa_solve(&mpc.epa, no_equalities, mpc.du);
    if (status >= WB_NOT_POSITIVE_DEFINITE) /* W_delta indefinite in floating point (8.5.4.1) */
        return hold(u_prev, u_out);
    for (int i = 0; i < MPC_NU; ++i)
        if (!isfinite(mpc.du[i])) { /* no computed input to send: hold, the solver's status kept */
            hold(u_prev, u_out);
            return status;
        }
    for (int i = 0; i < MPC_NU; ++i) {
        double u = u_prev[i] + mpc.du[i]; /* (8.86): the first planned input */
        u_out[i] = status == WB_SOLVED ? u : WB_CLIP(u, mpc_umin[i], mpc_umax[i]);
    }
    return status;
}

#ifdef WB_TIMING
double mpc_time_steps(int steps, const double *X, const double *U, const double *R, double *U_out, int repeats)
{
    static double t[WB_TIMING_MAX_SAMPLES];
    if (repeats > WB_TIMING_MAX_SAMPLES)
        repeats = WB_TIMING_MAX_SAMPLES;
    if (repeats < 1 || steps < 1)
        return 0;
    for (int s = 0; s < repeats; ++s) {
        mpc_reset();
        double t0 = wb_now_ns();
        for (int k = 0; k < steps; ++k)
            mpc_step(X + k * MPC_NX, U + k * MPC_NU, R + k * MPC_NP * MPC_NY, U_out + k * MPC_NU);
        t[s] = (wb_now_ns() - t0) / steps;
    }
    return wb_median_of(t, repeats);
}
#endif
