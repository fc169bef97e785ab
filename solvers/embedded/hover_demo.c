/* Closed loop of the generated hover controller against the generated plant model hover_f at
 * HC_DT (RK4 with the input held over a step): a step of the angle references at 0.5 s; prints the
 * trajectory (t, phi, theta, psi, U1..U4, status) every HC_LOG steps and the median time of a
 * controller step (clock_gettime). Usage: hover_demo [seconds] */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include "hover.h"
#include "hover_controller.h"
#include "hover_controller_config.h"
#include "wb_timing.h"

static const double demo_p[HC_NP] = HC_PARAMS;
static const double demo_xe[6] = HC_XE;
static const double demo_step[3] = HC_STEP;

static void plant(const double *x, const double *u2, double *dx)
{
    const double *arg[3] = {x, u2, demo_p};
    double *res[1] = {dx};
    double w[WB_DIM(hover_f_SZ_W)];
    casadi_int iw[WB_DIM(hover_f_SZ_IW)];
    hover_f(arg, res, iw, w, 0);
}

static void rk4(double *x, const double *u2, double h)
{
    double k1[6], k2[6], k3[6], k4[6], xt[6];
    plant(x, u2, k1);
    for (int i = 0; i < 6; ++i) xt[i] = x[i] + 0.5 * h * k1[i];
    plant(xt, u2, k2);
    for (int i = 0; i < 6; ++i) xt[i] = x[i] + 0.5 * h * k2[i];
    plant(xt, u2, k3);
    for (int i = 0; i < 6; ++i) xt[i] = x[i] + h * k3[i];
    plant(xt, u2, k4);
    for (int i = 0; i < 6; ++i) x[i] += h / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
}

static hover_controller ctrl;
static double timing_x[6], timing_r[3], timing_U[4];
static void timed_step(void *unused) { (void)unused; hover_step(&ctrl, timing_x, timing_r, timing_U); }

int main(int argc, char **argv)
{
    double t_end = argc > 1 ? strtod(argv[1], NULL) : 3.0;
    int steps = (int)(t_end / HC_DT + 0.5);
    double x[6], r[3], U[4], u2[4];
    for (int i = 0; i < 6; ++i) x[i] = demo_xe[i];
    hover_controller_init(&ctrl);
    for (int n = 0; n < steps; ++n) {
        double t = n * HC_DT;
        for (int j = 0; j < 3; ++j) r[j] = demo_xe[j] + (t >= 0.5 ? demo_step[j] : 0.0);
        int status = hover_step(&ctrl, x, r, U);
        if (n % HC_LOG == 0)
            printf("%.6f %.17g %.17g %.17g %.17g %.17g %.17g %.17g %d\n", t, x[0], x[1], x[2], U[0], U[1], U[2], U[3],
                   status);
        for (int i = 0; i < 4; ++i) u2[i] = U[i] * U[i];
        rk4(x, u2, HC_DT);
    }
    for (int i = 0; i < 6; ++i) timing_x[i] = x[i];
    for (int j = 0; j < 3; ++j) timing_r[j] = r[j];
    double ns = wb_median_ns(timed_step, 0, 501, 20);
    fprintf(stderr, "hover controller step (B_u(x), a(x), LQR, EPA): median %.3f us\n", ns * 1e-3);
    return 0;
}
