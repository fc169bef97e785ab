/* Hover attitude controller in one step function: the generated model functions B_u(x) and a(x)
 * (`workbench codegen hover`, input-affine form x' = a(x) + B(x) u with the squared voltages u),
 * an LQR on the virtual accelerations v (the double integrators the allocation leaves, (2.44)-(2.51))
 * and the generated C EPA allocating B_u(x) u = v - a_acc(x) in 0 <= u <= 16 V^2 (8.30), nearest
 * to the preferred u_p (the equilibrium's squared voltages), hot-started from the previous step.
 * Sizes and gains: hover_controller_config.h (generated). */
#ifndef WB_HOVER_CONTROLLER_H
#define WB_HOVER_CONTROLLER_H

#include "epa.h"

typedef struct {
    epa_workspace epa;
    double B[3 * 4], v[3], u[4];
    int status; /* of the last allocation (WB_SOLVED, WB_INFEASIBLE, ...) */
} hover_controller;

/* Prepares the allocator (weights, bounds, preferred u). */
void hover_controller_init(hover_controller *c);
/* One control step: state x (6), angle references r (3, rad) -> motor voltages U (4, V).
 * Returns the allocation status. */
int hover_step(hover_controller *c, const double *x, const double *r, double *U);

#endif
