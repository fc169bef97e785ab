/* One step of a condensed MPC (thesis 8.5) in C: the generated QP data (8.104) of the current state,
 * solved by the generated EPA (chapter 6, general inequalities (6.65), no equalities), in the rate
 * form: the QP's variables are the input moves, u = u_prev + first move (8.86).
 *
 * Use:  mpc_init();                      (defaults; forgets the hot-start state)
 *       status = mpc_step(x, u_prev, r_preview, u_out);   (every sample)
 * x: MPC_NX states; u_prev, u_out: MPC_NU inputs; r_preview: the references r_{k+1} .. r_{k+np},
 * MPC_NP rows of MPC_NY tracked outputs (row-major). The status is that of workbench.qp.Status:
 * WB_SOLVED (u = u_prev + first move), WB_INFEASIBLE / WB_MAX_ITER (the computed first input clipped to
 * the input bounds: the "send" policy, 8.5.4), WB_NUMERICAL_ERROR (QP data not finite or W_delta not
 * positive definite in floating point: u = u_prev, "hold"). Everything lives in one static workspace;
 * a step allocates nothing.
 */
#ifndef WB_MPC_STEP_H
#define WB_MPC_STEP_H

/* Defaults and a cold start; returns WB_SOLVED. */
int mpc_init(void);
/* Forget the hot-start state (the next step starts cold, 6.3.5). */
void mpc_reset(void);
/* The model parameters used by the QP data (MPC_NPAR values; the defaults are set by mpc_init). */
void mpc_set_parameters(const double *p);
int mpc_step(const double *x, const double *u_prev, const double *r_preview, double *u_out);
/* Exterior plus gradient-projection iterations of the last step's QP solve. */
int mpc_iterations(void);
/* nx, nu, np, ny, number of QP variables, inequality rows, parameters (7 ints). */
void mpc_dimensions(int *dims);
#ifdef WB_TIMING
/* Median time in ns per step of `steps` consecutive steps (state k at X + k nx, previous input at
 * U + k nu, preview at R + k np ny; inputs to U_out), each repetition from a cold start. */
double mpc_time_steps(int steps, const double *X, const double *U, const double *R, double *U_out, int repeats);
#endif

#endif
