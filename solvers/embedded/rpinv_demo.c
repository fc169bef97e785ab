/* Demo and timing harness of the generated RPINV: a random problem of the generated size (B in
 * [-1, 1], bounds [-1, 1], W = I), a demand inside and one outside the attainable set, each solved
 * and timed (median of many calls, clock_gettime). */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include "pinv.h"

#define METHOD_SOLVE rpinv_solve
#define METHOD_CODE 1

static unsigned long demo_state = 12345UL;

static wb_real uniform(void) /* in [-1, 1): a small linear congruential generator */
{
    demo_state = (demo_state * 1103515245UL + 12345UL) & 0x7fffffffUL;
    return (wb_real)(2.0 * (double)demo_state / 2147483648.0 - 1.0);
}

static pinv_workspace ws;

int main(void)
{
    static wb_real W[WB_M * WB_M], B[WB_K * WB_M], lb[WB_M], ub[WB_M], u[WB_M], us[WB_M], v[WB_K];
    for (int i = 0; i < WB_M * WB_M; ++i)
        W[i] = (i % (WB_M + 1) == 0) ? 1 : 0;
    for (int i = 0; i < WB_K * WB_M; ++i)
        B[i] = uniform();
    for (int i = 0; i < WB_M; ++i) {
        lb[i] = -1;
        ub[i] = 1;
        us[i] = (wb_real)0.5 * uniform();
    }
    pinv_init(&ws);
    pinv_set_weights(&ws, W);
    pinv_set_B(&ws, B);
    pinv_set_bounds(&ws, lb, ub);
    const char *names[2] = {"attainable v", "unattainable v"};
    for (int c = 0; c < 2; ++c) {
        for (int a = 0; a < WB_K; ++a) {
            wb_real s = 0;
            for (int i = 0; i < WB_M; ++i)
                s += B[a * WB_M + i] * (c == 0 ? us[i] : (us[i] > 0 ? 4 : -4));
            v[a] = s;
        }
        int status = METHOD_SOLVE(&ws, v, u);
        double ns = pinv_time_solve(&ws, METHOD_CODE, v, u, 501, 20);
        printf("RPINV m=%d k=%d %s: status %d, %d pseudoinverses, median %.3f us per solve\n", WB_M, WB_K,
               names[c], status, ws.iterations, ns * 1e-3);
    }
    return 0;
}
