/* Hover controller step (see hover_controller.h). */
#ifdef WB_TIMING
#define _POSIX_C_SOURCE 199309L
#endif
#include <math.h>
#include "hover.h"
#include "hover_controller.h"
#include "hover_controller_config.h"

static const double hc_K[3 * 6] = HC_K;      /* LQR gain of the virtual accelerations (row-major) */
static const double hc_V[3 * 3] = HC_V;      /* prefilter (2.51) */
static const double hc_xe[6] = HC_XE;        /* equilibrium state */
static const double hc_up[4] = HC_UP;        /* preferred squared voltages */
static const double hc_p[HC_NP] = HC_PARAMS; /* model parameters */

void hover_controller_init(hover_controller *c)
{
    static const double W[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
    double cu[4], lb[4], ub[4];
    for (int i = 0; i < 4; ++i) {
        cu[i] = -2 * hc_up[i]; /* c_u = -2 W u_p: min ||u - u_p||^2 */
        lb[i] = HC_UMIN;
        ub[i] = HC_UMAX;
    }
    epa_init(&c->epa);
    epa_set_weights(&c->epa, W, cu, 0);
    epa_set_bounds(&c->epa, lb, ub);
    c->status = WB_SOLVED;
}

int hover_step(hover_controller *c, const double *x, const double *r, double *U)
{
    double Bfull[6 * 4], a[6];
    const double *arg[2] = {x, hc_p};
    double *res[1] = {Bfull};
    double w[WB_DIM(HC_SZ_W)];
    casadi_int iw[WB_DIM(HC_SZ_IW)];
    hover_input_matrix(arg, res, iw, w, 0);
    res[0] = a;
    hover_drift(arg, res, iw, w, 0);
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 4; ++j)
            c->B[i * 4 + j] = Bfull[(3 + i) + j * 6]; /* CasADi stores column by column */
        double s = -a[3 + i];
        for (int j = 0; j < 6; ++j)
            s -= hc_K[i * 6 + j] * (x[j] - hc_xe[j]);
        for (int j = 0; j < 3; ++j)
            s += hc_V[i * 3 + j] * (r[j] - hc_xe[j]);
        c->v[i] = s;
    }
    epa_set_B(&c->epa, c->B);
    c->status = epa_solve(&c->epa, c->v, c->u);
    for (int i = 0; i < 4; ++i)
        U[i] = sqrt(c->u[i]);
    return c->status;
}
