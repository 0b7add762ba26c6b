/* cmc_batch.c: host-side helpers for bindings, tests and benchmarks (not needed on a
 * microcontroller): many decisions in one call, and the struct sizes a binding checks. */
#include "cmc_runtime.h"

#include <stddef.h>

size_t cmc_sizeof_controller(void) { return sizeof(cmc_controller); }
size_t cmc_sizeof_decision(void) { return sizeof(cmc_decision); }
size_t cmc_sizeof_tables(void) { return sizeof(cmc_tables); }

/* Number of int32 fields cmc_run_batch writes per decision. */
#define CMC_BATCH_FIELDS 8

/* For i in 0 ... n-1: first the target action actions[i] (0 none, 1 cmc_set_target with
 * targets[i], its status to target_status[i], 2 cmc_clear_target), then cmc_decide with
 * states[i]; each decision's phase, event, input_index, current_cell, anticipated_cell,
 * target_cell, steps_to_go and replans to fields[i * 8 ...], its effort (zero without an
 * input) to efforts[i * n_joints ...]. states and targets: (n, n_dims) doubles. */
void cmc_run_batch(cmc_controller *ctrl, int64_t n, const double *states,
                   const double *targets, const uint8_t *actions, int32_t *target_status,
                   int32_t *fields, double *efforts)
{
    const int32_t n_dims = ctrl->tables->n_dims, n_joints = ctrl->tables->n_joints;
    cmc_decision d;
    int64_t i;
    int32_t j;
    for (i = 0; i < n; ++i) {
        int32_t *f = fields + i * CMC_BATCH_FIELDS;
        target_status[i] = -1;
        if (actions[i] == 1)
            target_status[i] = (int32_t)cmc_set_target(ctrl, targets + i * n_dims);
        else if (actions[i] == 2)
            cmc_clear_target(ctrl);
        cmc_decide(ctrl, states + i * n_dims, &d);
        f[0] = (int32_t)d.phase;
        f[1] = (int32_t)d.event;
        f[2] = d.input_index;
        f[3] = d.current_cell;
        f[4] = d.anticipated_cell;
        f[5] = d.target_cell;
        f[6] = d.steps_to_go;
        f[7] = d.replans;
        for (j = 0; j < n_joints; ++j)
            efforts[i * n_joints + j] = d.effort[j];
    }
}

/* n decisions of states (n, n_dims) with no output, for timing: the controller as it is
 * (a target set or not); returns the sum of the input indices (so no call is elided). */
int64_t cmc_time_batch(cmc_controller *ctrl, int64_t n, const double *states)
{
    const int32_t n_dims = ctrl->tables->n_dims;
    cmc_decision d;
    int64_t i, sum = 0;
    for (i = 0; i < n; ++i) {
        cmc_decide(ctrl, states + i * n_dims, &d);
        sum += d.input_index;
    }
    return sum;
}
