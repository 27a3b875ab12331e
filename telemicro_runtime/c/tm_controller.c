/* tm_controller / tm_plant: the stable API of telemicro_controller.h over CasADi's generated
 * functions.  Work vectors are sized by the generated *_work functions and allocated here,
 * once; the step functions only set pointers and call the generated code. */
#include <stdlib.h>

#include "telemicro_controller.h"
#include "tm_design.h"
#include "controller_step.h"
#if TM_HAVE_PLANT
#include "plant_step.h"
#endif

typedef int (*tm_work_fn)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);

static int work_init(tm_casadi_work *k, tm_work_fn work)
{
    casadi_int n_arg = 0, n_res = 0, n_iw = 0, n_w = 0;
    if (work(&n_arg, &n_res, &n_iw, &n_w) != 0)
        return -1;
    k->arg = calloc((size_t)(n_arg > 0 ? n_arg : 1), sizeof *k->arg);
    k->res = calloc((size_t)(n_res > 0 ? n_res : 1), sizeof *k->res);
    k->iw = calloc((size_t)(n_iw > 0 ? n_iw : 1), sizeof *k->iw);
    k->w = calloc((size_t)(n_w > 0 ? n_w : 1), sizeof *k->w);
    return (k->arg && k->res && k->iw && k->w) ? 0 : -1;
}

static void work_free(tm_casadi_work *k)
{
    free((void *)k->arg);
    free(k->res);
    free(k->iw);
    free(k->w);
    k->arg = NULL;
    k->res = NULL;
    k->iw = NULL;
    k->w = NULL;
}

int tm_controller_init(tm_controller *c)
{
    return work_init(c, controller_step_work);
}

int tm_controller_step(tm_controller *c, const double *meas, const double *state, const double *par,
                       double *cmd, double *state_next, double *diag)
{
    c->arg[0] = meas;
    c->arg[1] = state;
    c->arg[2] = par;
    c->res[0] = cmd;
    c->res[1] = state_next;
    c->res[2] = diag;
    return controller_step(c->arg, c->res, c->iw, c->w, 0);
}

void tm_controller_free(tm_controller *c)
{
    work_free(c);
}

#if TM_HAVE_STORAGE
int tm_storage_init(tm_storage *s)
{
    return work_init(s, controller_storage_work);
}

int tm_storage_eval(tm_storage *s, const double *state, const double *par, double *storage)
{
    s->arg[0] = state;
    s->arg[1] = par;
    s->res[0] = storage;
    return controller_storage(s->arg, s->res, s->iw, s->w, 0);
}

void tm_storage_free(tm_storage *s)
{
    work_free(s);
}
#endif

#if TM_HAVE_PLANT
int tm_plant_init(tm_plant *p)
{
    if (work_init(&p->step, plant_step_work) != 0)
        return -1;
    return work_init(&p->output, plant_output_work);
}

int tm_plant_output(tm_plant *p, const double *x, double t, double *meas)
{
    p->output.arg[0] = x;
    p->output.arg[1] = &t;
    p->output.res[0] = meas;
    return plant_output(p->output.arg, p->output.res, p->output.iw, p->output.w, 0);
}

int tm_plant_step(tm_plant *p, const double *x, const double *volt, double t, double *x_next)
{
    p->step.arg[0] = x;
    p->step.arg[1] = volt;
    p->step.arg[2] = &t;
    p->step.res[0] = x_next;
    return plant_step(p->step.arg, p->step.res, p->step.iw, p->step.w, 0);
}

void tm_plant_free(tm_plant *p)
{
    work_free(&p->step);
    work_free(&p->output);
}
#endif
