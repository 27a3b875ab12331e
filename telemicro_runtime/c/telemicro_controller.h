/* Small stable C API around the CasADi-generated controller step (and the plant step of the
 * simulated rig).  The generated functions are called with work vectors sized once by their
 * *_work functions in tm_*_init; a step allocates nothing.
 *
 *   tm_controller c;
 *   if (tm_controller_init(&c) != 0) ...;          // once, at start-up (allocates)
 *   tm_controller_step(&c, meas, state, par, cmd, state_next, diag);   // every cycle
 *   tm_controller_free(&c);
 *
 * Sizes: TM_N_MEAS = 4 (theta [rad], q2 [m], F1 [N], F2 [N]), TM_N_CMD = 4 (T1, T2,
 * master V, slave V), TM_N_STATE, TM_N_DIAG, TM_N_PAR from tm_design.h.
 */
#ifndef TELEMICRO_CONTROLLER_H
#define TELEMICRO_CONTROLLER_H

typedef struct {
    const double **arg;
    double **res;
    long long *iw;
    double *w;
} tm_casadi_work;

typedef tm_casadi_work tm_controller;

int tm_controller_init(tm_controller *c);
/* Returns the generated function's status (0 = success). */
int tm_controller_step(tm_controller *c, const double *meas, const double *state, const double *par,
                       double *cmd, double *state_next, double *diag);
void tm_controller_free(tm_controller *c);

/* The controller's stored energy at a state (only when TM_HAVE_STORAGE):
 * controller_storage(state, par) -> storage[TM_N_STORAGE] [J] (telemicro_design.controller's
 * controller_storage_function: flywheels, shape spring, locked spring).  Online tuning refuses a
 * change that would raise their sum at the loop's current state. */
typedef tm_casadi_work tm_storage;
int tm_storage_init(tm_storage *s);
int tm_storage_eval(tm_storage *s, const double *state, const double *par, double *storage);
void tm_storage_free(tm_storage *s);

/* The simulated rig's plant (only when TM_HAVE_PLANT):
 * plant_output(x, t) -> meas;  plant_step(x, volt, t) -> (x_next, meas). */
typedef struct {
    tm_casadi_work step;
    tm_casadi_work output;
} tm_plant;

int tm_plant_init(tm_plant *p);
int tm_plant_output(tm_plant *p, const double *x, double t, double *meas);
int tm_plant_step(tm_plant *p, const double *x, const double *volt, double t, double *x_next);
void tm_plant_free(tm_plant *p);

#endif
