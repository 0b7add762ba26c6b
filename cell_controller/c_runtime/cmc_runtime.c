/* cmc_runtime.c: see cmc_runtime.h. Each function names the Python it mirrors; the order of
 * the floating-point operations is the Python's, so that the results are the same bits. */
#include "cmc_runtime.h"

#include <string.h>

/* ------------------------------------------------------------------ small helpers
 * No libm: the few functions needed are written here on the IEEE-754 representation. */
static int is_finite(double x) { return x == x && x - x == 0.0; }

static double abs_of(double x) { return x < 0.0 ? -x : x; }

static int sign_bit(double x)
{
    uint64_t bits;
    memcpy(&bits, &x, sizeof bits);
    return (int)(bits >> 63);
}

static int64_t key_at(const cmc_tables *t, int32_t i)
{
    switch (t->key_bytes) {
    case 2: return (int64_t)((const uint16_t *)t->keys)[i];
    case 4: return (int64_t)((const uint32_t *)t->keys)[i];
    default: return ((const int64_t *)t->keys)[i];
    }
}

static int32_t bits_set(uint32_t x)
{
    int32_t n = 0;
    for (; x != 0; x &= x - 1)
        ++n;
    return n;
}

/* The anticipated cell of (cell, input u), u applied there by some schedule; an image step
 * of the type's minimum is the sink. */
static int32_t anticipated_cell(const cmc_tables *t, int32_t cell, int32_t u)
{
    int64_t i;
    int32_t step, sink;
    if (t->image_applied == NULL) {
        i = (int64_t)cell * t->n_inputs + u;
    } else {
        const uint32_t applied = t->image_applied[cell];
        int32_t c;
        if (!((applied >> u) & 1u))
            return CMC_SINK;          /* not stored: no schedule applies u here */
        i = t->image_block_offsets[cell >> 3];
        for (c = cell & ~7; c < cell; ++c)
            i += bits_set(t->image_applied[c]);
        i += bits_set(applied & ((1u << u) - 1u));
    }
    switch (t->image_step_bytes) {
    case 1: step = ((const int8_t *)t->image_steps)[i]; sink = INT8_MIN; break;
    case 2: step = ((const int16_t *)t->image_steps)[i]; sink = INT16_MIN; break;
    default: step = ((const int32_t *)t->image_steps)[i]; sink = INT32_MIN; break;
    }
    return step == sink ? CMC_SINK : cell + step;
}

static int policy_bit(const cmc_tables *t, int32_t slot, int32_t plane, int32_t cell)
{
    const uint8_t *row = t->policy_bits
        + ((int64_t)slot * t->n_policy_planes + plane) * t->policy_plane_bytes;
    return (row[cell >> 3] >> (7 - (cell & 7))) & 1;
}

/* ExpectedTimeScheduleTable.best_input[slot][cell]: the input, -1 unreachable (and inside
 * the target set). */
static int32_t best_input(const cmc_tables *t, int32_t slot, int32_t cell)
{
    int32_t u = 0, plane;
    if (!policy_bit(t, slot, 0, cell))
        return -1;
    for (plane = 1; plane < t->n_policy_planes; ++plane)
        u |= policy_bit(t, slot, plane, cell) << (plane - 1);
    return u;
}

/* Is cell in target set slot? (A bisection in the set's ascending cells: the PUMA's sets
 * hold thousands.) */
static int at_target(const cmc_tables *t, int32_t slot, int32_t cell)
{
    const int32_t *row = t->target_members + (int64_t)slot * t->target_set_max;
    int32_t lo = 0, hi = t->target_set_sizes[slot];
    while (lo < hi) {
        const int32_t mid = lo + (hi - lo) / 2;
        if (row[mid] < cell)
            lo = mid + 1;
        else
            hi = mid;
    }
    return cell != CMC_SINK && lo < t->target_set_sizes[slot] && row[lo] == cell;
}

/* The first cell index (0-based) whose key is >= key: the number of keys < key, counted
 * without a branch on the data (as the edges in cmc_grid_cell_of). */
static int32_t lower_bound_key(const cmc_tables *t, int64_t key)
{
    int32_t base = 0, len = t->n_cells;
    if (len == 0)
        return 0;
    while (len > 1) {
        const int32_t half = len / 2;
        base += (key_at(t, base + half) < key) ? half : 0;
        len -= half;
    }
    return base + (key_at(t, base) < key);
}

/* ------------------------------------------------------------------ state -> cell
 * SparseCellGrid.cell_of: per axis bisect_right in the edges (NaN compares false with every
 * edge, so it lands past the last: the sink), then a bisection in the sorted keys. */
int32_t cmc_grid_cell_of(const cmc_tables *t, const double *state)
{
    int64_t key = 0;
    int32_t axis, lo;
    for (axis = 0; axis < t->n_dims; ++axis) {
        const double *edges = t->edges + t->edge_offsets[axis], *base = edges;
        const double x = state[axis];
        int32_t k, len = t->counts[axis] + 1;
        /* The number of edges <= x (bisect_right), without a branch on the data: the
         * comparisons of a random state mispredict. A NaN compares false: 0, the sink, as
         * bisect_right's len is (both leave the box). */
        while (len > 1) {
            const int32_t half = len / 2;
            base += (base[half] <= x) ? half : 0;
            len -= half;
        }
        k = (int32_t)(base - edges) + (*base <= x) - 1;
        if (k < 0 || k >= t->counts[axis])
            return CMC_SINK;
        key += (int64_t)k * t->strides[axis];
    }
    lo = lower_bound_key(t, key);
    return (lo < t->n_cells && key_at(t, lo) == key) ? lo + 1 : CMC_SINK;
}

/* Scaled centre of cell index k on an axis, as SparseCellGrid.centres() / scale. */
static double scaled_centre(const cmc_tables *t, int32_t axis, int64_t k)
{
    const double *edges = t->edges + t->edge_offsets[axis];
    return (0.5 * (edges[k] + edges[k + 1])) / t->halo_scale[axis];
}

/* The first index in lo .. hi of the sorted keys whose key is >= key (hi if none). */
static int32_t lower_bound_in(const cmc_tables *t, int32_t lo, int32_t hi, int64_t key)
{
    while (lo < hi) {
        const int32_t mid = lo + (hi - lo) / 2;
        if (key_at(t, mid) < key)
            lo = mid + 1;
        else
            hi = mid;
    }
    return lo;
}

/* SparseCellGrid.nearest_cells(state, halo_cells), as its _nearest_lowest_id: the cell whose
 * centre is nearest in the scaled max norm, if nearer than halo_cells (strictly); among
 * equally near ones the lowest id. Depth first over the axes in key order, so a level is a
 * run of the sorted keys; on each axis the box indices nearest first (two cursors walking
 * out from the state), an axis left as soon as one is farther than the best. A cell as
 * near as the best replaces it only with a lower id. Stack only: O(n_dims) state. */
static int32_t halo_cell_of(const cmc_tables *t, const double *state)
{
    double x[CMC_MAX_DIMS], reach[CMC_MAX_DIMS], best = t->halo_cells;
    int64_t prefix[CMC_MAX_DIMS];
    int32_t first_right[CMC_MAX_DIMS], left[CMC_MAX_DIMS], right[CMC_MAX_DIMS];
    int32_t run_lo[CMC_MAX_DIMS], run_hi[CMC_MAX_DIMS];
    int32_t axis, found = CMC_SINK;
    for (axis = 0; axis < t->n_dims; ++axis) {
        int32_t lo = 0, hi = t->counts[axis];
        if (!is_finite(state[axis]))
            return CMC_SINK;
        x[axis] = state[axis] / t->halo_scale[axis];
        while (lo < hi) {       /* the first index whose centre is >= x (np.searchsorted) */
            const int32_t mid = lo + (hi - lo) / 2;
            if (scaled_centre(t, axis, mid) < x[axis])
                lo = mid + 1;
            else
                hi = mid;
        }
        first_right[axis] = lo;
    }
    axis = 0;
    prefix[0] = 0;
    run_lo[0] = 0;
    run_hi[0] = t->n_cells;
    reach[0] = 0.0;
    left[0] = first_right[0] - 1;
    right[0] = first_right[0];
    while (axis >= 0) {
        const int has_left = left[axis] >= 0, has_right = right[axis] < t->counts[axis];
        double gap = 0.0, distance, to_left = 0.0, to_right = 0.0;
        int32_t k, lo, hi;
        int64_t base;
        if (!has_left && !has_right) {
            --axis;
            continue;
        }
        if (has_left)
            to_left = abs_of(x[axis] - scaled_centre(t, axis, left[axis]));
        if (has_right)
            to_right = abs_of(x[axis] - scaled_centre(t, axis, right[axis]));
        if (has_left && (!has_right || to_left <= to_right)) {
            k = left[axis]--;
            gap = to_left;
        } else {
            k = right[axis]++;
            gap = to_right;
        }
        /* The nearest index left is beyond the halo, or farther than the best: the rest
         * of this axis is farther still. */
        distance = reach[axis] > gap ? reach[axis] : gap;
        if (!(gap < t->halo_cells) || distance > best
                || (found == CMC_SINK && distance >= best)) {
            --axis;
            continue;
        }
        base = prefix[axis] + (int64_t)k * t->strides[axis];
        lo = lower_bound_in(t, run_lo[axis], run_hi[axis], base);
        if (distance == best && lo + 1 > found)
            continue;           /* as near as the best, and no lower id in it */
        hi = lower_bound_in(t, lo, run_hi[axis], base + t->strides[axis]);
        if (lo == hi)
            continue;           /* no cell of the swath in this run */
        if (axis == t->n_dims - 1) {
            best = distance;
            found = lo + 1;
            continue;
        }
        ++axis;
        prefix[axis] = base;
        run_lo[axis] = lo;
        run_hi[axis] = hi;
        reach[axis] = distance;
        left[axis] = first_right[axis] - 1;
        right[axis] = first_right[axis];
    }
    return found;
}

int32_t cmc_cell_of(const cmc_tables *t, const double *state)
{
    const int32_t cell = cmc_grid_cell_of(t, state);
    if (cell != CMC_SINK || !(t->halo_cells > 0.0))
        return cell;
    return halo_cell_of(t, state);
}

/* ------------------------------------------------------------------ target selection */

/* sum((a - b) ** 2 for a, b in zip(x, y)) as CPython 3.12's sum() adds floats: the first
 * term exactly (0 + x), then Neumaier's compensated summation, the compensation added at
 * the end if it is non-zero and finite. */
static double squared_distance(const double *x, const double *y, int32_t n)
{
    double sum, compensation = 0.0;
    int32_t i;
    sum = (x[0] - y[0]) * (x[0] - y[0]);
    for (i = 1; i < n; ++i) {
        const double term = (x[i] - y[i]) * (x[i] - y[i]);
        const double total = sum + term;
        if (abs_of(sum) >= abs_of(term))
            compensation += (sum - total) + term;
        else
            compensation += (term - total) + sum;
        sum = total;
    }
    if (compensation != 0.0 && is_finite(compensation))
        sum += compensation;
    return sum;
}

int32_t cmc_slot_for_target(const cmc_tables *t, const double *target,
                            const double *approach_from, double tolerance_rad)
{
    const int32_t cell = cmc_grid_cell_of(t, target);
    const int32_t n = t->n_dims / 2;
    double direction[CMC_MAX_JOINTS];
    int32_t slot, j, k, best_slot = -1, best_short = 0;
    double best_distance = 0.0;
    if (cell == CMC_SINK)
        return -1;
    if (approach_from != NULL) {
        for (j = 0; j < n; ++j) {
            /* math.copysign(1.0, t - a) if t != a else 0.0; a NaN difference keeps its
             * sign bit, as Python's does. */
            const double difference = target[j] - approach_from[j];
            direction[j] = target[j] != approach_from[j]
                ? (sign_bit(difference) ? -1.0 : 1.0) : 0.0;
        }
    }
    /* The sets holding the cell, in slot order; min() keeps the first of equal keys. */
    for (slot = 0; slot < t->n_targets; ++slot) {
        const double *compiled = t->target_states + (int64_t)slot * t->n_dims;
        int is_short = 0;
        double distance;
        if (!at_target(t, slot, cell))
            continue;
        distance = squared_distance(compiled, target, t->n_dims);
        if (approach_from != NULL) {
            for (k = 0; k < n; ++k)
                if ((compiled[k] - target[k]) * direction[k] < -tolerance_rad - 1e-9)
                    is_short = 1;
        }
        if (best_slot < 0 || is_short < best_short
            || (is_short == best_short && distance < best_distance)) {
            best_slot = slot;
            best_short = is_short;
            best_distance = distance;
        }
    }
    return best_slot;
}

/* ------------------------------------------------------------------ targets */
int cmc_init(cmc_controller *ctrl, const cmc_tables *t, cmc_move_deviation deviation)
{
    if (t == NULL || t->n_joints < 1 || t->n_joints > CMC_MAX_JOINTS
        || t->n_dims != 2 * t->n_joints || t->n_policy_planes < 1 || t->n_cells < 0
        || (t->key_bytes != 2 && t->key_bytes != 4 && t->key_bytes != 8)
        || (t->image_step_bytes != 1 && t->image_step_bytes != 2 && t->image_step_bytes != 4))
        return -1;
    memset(ctrl, 0, sizeof *ctrl);
    ctrl->tables = t;
    ctrl->move_deviation = deviation;
    cmc_clear_target(ctrl);
    return 0;
}

/* CellController._reset_plan */
static void reset_plan(cmc_controller *ctrl)
{
    ctrl->move = -1;
    ctrl->move_step = 0;
    ctrl->anticipated = -1;
}

void cmc_clear_target(cmc_controller *ctrl)
{
    int32_t i;
    ctrl->slot = -1;
    ctrl->approach_chosen = 0;
    for (i = 0; i < CMC_MAX_DIMS; ++i)
        ctrl->target_state[i] = 0.0;
    ctrl->target_cell = CMC_SINK;
    reset_plan(ctrl);
    ctrl->planned = 0;
    ctrl->replans = 0;
    ctrl->phase = CMC_PHASE_IDLE;
    ctrl->lost_move_step = -1;
}

/* CellController._target_slot */
static cmc_target_status target_slot(const cmc_tables *t, const double *target,
                                     int32_t *slot, int32_t *cell)
{
    int32_t i;
    *slot = -1;
    *cell = CMC_SINK;
    for (i = 0; i < t->n_dims; ++i)
        if (!is_finite(target[i]))
            return CMC_TARGET_INVALID;
    *cell = cmc_grid_cell_of(t, target);
    if (*cell == CMC_SINK)
        return CMC_TARGET_OUTSIDE_SWATH;
    *slot = cmc_slot_for_target(t, target, NULL, 0.0);
    return *slot < 0 ? CMC_TARGET_NO_SCHEDULE : CMC_TARGET_ACCEPTED;
}

cmc_target_status cmc_check_target(const cmc_controller *ctrl, const double *target)
{
    int32_t slot, cell;
    return target_slot(ctrl->tables, target, &slot, &cell);
}

cmc_target_status cmc_set_target(cmc_controller *ctrl, const double *target)
{
    int32_t slot, cell, i;
    const cmc_target_status status = target_slot(ctrl->tables, target, &slot, &cell);
    if (status != CMC_TARGET_ACCEPTED)
        return status;
    cmc_clear_target(ctrl);
    ctrl->slot = slot;
    ctrl->target_cell = cell;
    for (i = 0; i < ctrl->tables->n_dims; ++i)
        ctrl->target_state[i] = target[i];
    ctrl->phase = CMC_PHASE_MOVING;
    return CMC_TARGET_ACCEPTED;
}

/* ------------------------------------------------------------------ the decision */
static void decision(const cmc_controller *ctrl, cmc_event event, int32_t input,
                     int32_t cell, int32_t anticipated, int32_t steps, cmc_decision *out)
{
    out->phase = ctrl->phase;
    out->event = event;
    out->input_index = input;
    out->current_cell = cell;
    out->anticipated_cell = anticipated;
    out->target_cell = ctrl->target_cell;
    out->steps_to_go = steps;
    out->replans = ctrl->replans;
}

static void lost(cmc_controller *ctrl, int32_t cell, cmc_decision *out)
{
    decision(ctrl, CMC_EVENT_LOST, CMC_INPUT_NONE, cell, CMC_SINK, CMC_STEPS_NOT_STORED, out);
}

/* CellController._arrive */
static void arrive(cmc_controller *ctrl, int32_t cell, cmc_decision *out)
{
    ctrl->phase = CMC_PHASE_ARRIVED;
    reset_plan(ctrl);
    ctrl->slot = -1;
    decision(ctrl, CMC_EVENT_ARRIVED, CMC_INPUT_NONE, cell, CMC_SINK, 0, out);
}

/* CellController._move_decision: step move_step of the move, whose anticipated cell the
 * measured one is. */
static void move_decision(cmc_controller *ctrl, int32_t cell, cmc_event event,
                          cmc_decision *out)
{
    const cmc_tables *t = ctrl->tables;
    const int32_t m = ctrl->move, k = ctrl->move_step, n_steps = t->move_n_steps[m];
    const int16_t *ticks;
    int32_t j;
    if (k == n_steps) {              /* its last step done, in the target's cell */
        arrive(ctrl, cell, out);
        return;
    }
    ctrl->move_step = k + 1;
    ctrl->phase = CMC_PHASE_MOVING;
    decision(ctrl, event, CMC_INPUT_MOVE_STEP, cell,
             t->move_anticipated_cells[t->move_step_offsets[m] + m + k + 1], n_steps - k, out);
    ticks = t->move_effort_ticks + (int64_t)(t->move_step_offsets[m] + k) * t->n_joints;
    for (j = 0; j < t->n_joints; ++j)
        out->effort[j] = (double)ticks[j] * t->tick_nm[j];
}

/* CompiledMoves.find: the first move from start_cell to slot. */
static int32_t find_move(const cmc_tables *t, int32_t start_cell, int32_t slot)
{
    int32_t m;
    for (m = 0; m < t->n_moves; ++m)
        if (t->move_start_cells[m] == start_cell && t->move_target_slots[m] == slot)
            return m;
    return -1;
}

/* CompiledMoves.near: the move to slot whose start is nearest (max error over the axes,
 * the first of equal ones), if within the tolerance on every axis. */
static int32_t near_move(const cmc_tables *t, const double *state, int32_t slot)
{
    int32_t m, axis, best = -1;
    double best_error = 0.0;
    for (m = 0; m < t->n_moves; ++m) {
        const double *start = t->move_start_states + (int64_t)m * t->n_dims;
        double worst = 0.0;
        int inside = 1;
        if (t->move_target_slots[m] != slot)
            continue;
        for (axis = 0; axis < t->n_dims; ++axis) {
            const double error = abs_of(start[axis] - state[axis]);
            if (!(error <= t->move_start_tolerance[axis]))
                inside = 0;
            if (error > worst)
                worst = error;
        }
        if (inside && (best < 0 || worst < best_error)) {
            best = m;
            best_error = worst;
        }
    }
    return best;
}

void cmc_decide(cmc_controller *ctrl, const double *state, cmc_decision *out)
{
    const cmc_tables *t = ctrl->tables;
    int32_t cell, u, offset, anticipated;
    cmc_event event;
    memset(out->effort, 0, sizeof out->effort);
    cell = cmc_grid_cell_of(t, state);
    if (cell == CMC_SINK && t->halo_cells > 0.0) {
        cell = halo_cell_of(t, state);
        if (cell != CMC_SINK && ctrl->slot >= 0)
            ++ctrl->halo_decisions;
    }
    if (ctrl->slot < 0) {
        decision(ctrl, CMC_EVENT_NONE, CMC_INPUT_NONE, cell, CMC_SINK, 0, out);
        return;
    }
    if (!ctrl->approach_chosen) {
        /* The set serving the target, now that the state it is approached from is known. */
        ctrl->approach_chosen = 1;
        ctrl->slot = cmc_slot_for_target(t, ctrl->target_state, state,
                                         t->approach_tolerance_rad);
    }
    ctrl->lost_move_step = -1;
    if (cell == CMC_SINK) {
        ctrl->phase = CMC_PHASE_OUTSIDE_SWATH;
        ctrl->lost_move_step = ctrl->move >= 0 ? ctrl->move_step : -1;
        reset_plan(ctrl);
        lost(ctrl, cell, out);
        return;
    }
    if (!ctrl->planned && t->n_moves > 0) {
        int32_t move = find_move(t, cell, ctrl->slot);
        if (move < 0)
            move = near_move(t, state, ctrl->slot);
        if (move >= 0) {
            ctrl->planned = 1;
            ctrl->move = move;
            ++ctrl->moves_started;
            move_decision(ctrl, cell, CMC_EVENT_PLANNED, out);
            return;
        }
    }
    if (ctrl->move >= 0) {
        /* The expected step, then up to move_resync_steps either side, nearest first: a
         * plant a little slower or faster than the model goes on from there. */
        const int32_t n_cells = t->move_n_steps[ctrl->move] + 1, k = ctrl->move_step;
        const int32_t *cells = t->move_anticipated_cells + t->move_step_offsets[ctrl->move]
            + ctrl->move;
        for (offset = 0; offset <= t->move_resync_steps; ++offset) {
            int32_t side;
            for (side = 0; side < (offset ? 2 : 1); ++side) {
                const int32_t step = side ? k + offset : k - offset;
                if (step >= 0 && step < n_cells && cells[step] == cell) {
                    ctrl->move_step = step;
                    move_decision(ctrl, cell, CMC_EVENT_ON_PLAN, out);
                    return;
                }
            }
        }
        ++ctrl->move_deviations;
        ctrl->lost_move_step = ctrl->move_step;
        reset_plan(ctrl);
        if (ctrl->move_deviation == CMC_DEVIATION_FINE_MOTION) {
            ctrl->phase = CMC_PHASE_DEVIATED;
            ctrl->slot = -1;
            lost(ctrl, cell, out);
            return;
        }
    }
    if (cell == ctrl->anticipated)
        event = CMC_EVENT_ON_PLAN;
    else       /* first plan, or off the anticipated cell: afresh from the cell it is in */
        event = ctrl->planned ? CMC_EVENT_REPLANNED : CMC_EVENT_PLANNED;
    /* ExpectedTimeScheduleTable.lookup */
    if (at_target(t, ctrl->slot, cell)) {
        arrive(ctrl, cell, out);
        return;
    }
    u = best_input(t, ctrl->slot, cell);
    if (u < 0) {
        ctrl->phase = CMC_PHASE_UNREACHABLE;
        reset_plan(ctrl);
        lost(ctrl, cell, out);
        return;
    }
    anticipated = anticipated_cell(t, cell, u);
    if (event == CMC_EVENT_PLANNED)
        ctrl->planned = 1;
    else if (event == CMC_EVENT_REPLANNED)
        ++ctrl->replans;
    ctrl->phase = CMC_PHASE_MOVING;
    ctrl->anticipated = anticipated;
    decision(ctrl, event, u, cell, anticipated, CMC_STEPS_NOT_STORED, out);
    memcpy(out->effort, t->inputs_nm + (int64_t)u * t->n_joints,
           (size_t)t->n_joints * sizeof(double));
}

void cmc_decide_fixed(cmc_controller *ctrl, const int32_t *state_fixed, cmc_decision *out)
{
    double state[CMC_MAX_DIMS];
    const double unit = 1.0 / (double)((int32_t)1 << CMC_FIXED_FRACTION_BITS);
    int32_t i;
    for (i = 0; i < ctrl->tables->n_dims; ++i)
        state[i] = (double)state_fixed[i] * unit;
    cmc_decide(ctrl, state, out);
}

/* ------------------------------------------------------------------ safety */
void cmc_guard_init(cmc_guard *guard, int64_t max_age_ns)
{
    guard->max_age_ns = max_age_ns;
    guard->last_stamp_ns = 0;
    guard->has_last = 0;
    guard->effort_clamped = 0;
}

/* StateLimits.implausible without its reasons: 1 if the state is not a real measurement. */
static cmc_step_outcome refuse(const cmc_tables *t, const double *state)
{
    int32_t j;
    const int32_t n = t->n_joints;
    for (j = 0; j < t->n_dims; ++j)
        if (!is_finite(state[j]))
            return CMC_STEP_NON_FINITE;
    for (j = 0; j < n; ++j) {
        if (!(t->plausible_lo[j] <= state[j] && state[j] <= t->plausible_hi[j]))
            return CMC_STEP_IMPLAUSIBLE;
        if (abs_of(state[n + j]) > t->plausible_velocity_abs[j])
            return CMC_STEP_IMPLAUSIBLE;
    }
    return CMC_STEP_DECIDED;
}

cmc_step_outcome cmc_step(cmc_controller *ctrl, cmc_guard *guard, int64_t stamp_ns,
                          int64_t now_ns, const double *state, double *effort_out,
                          cmc_decision *decision_out)
{
    const cmc_tables *t = ctrl->tables;
    cmc_decision local;
    cmc_decision *d = decision_out != NULL ? decision_out : &local;
    cmc_step_outcome outcome;
    int32_t j;
    for (j = 0; j < t->n_joints; ++j)
        effort_out[j] = 0.0;
    guard->effort_clamped = 0;
    outcome = refuse(t, state);
    if (outcome != CMC_STEP_DECIDED)
        return outcome;
    if (guard->has_last && stamp_ns <= guard->last_stamp_ns)
        return CMC_STEP_OUT_OF_ORDER;
    if (guard->max_age_ns > 0 && now_ns - stamp_ns > guard->max_age_ns)
        return CMC_STEP_STALE;
    guard->has_last = 1;
    guard->last_stamp_ns = stamp_ns;
    cmc_decide(ctrl, state, d);
    if (d->input_index == CMC_INPUT_NONE)
        return CMC_STEP_DECIDED;
    for (j = 0; j < t->n_joints; ++j) {
        const double limit = t->effort_limits_nm[j];
        double e = d->effort[j];
        if (!is_finite(e)) {
            e = 0.0;
            guard->effort_clamped = 1;
        } else if (e > limit) {
            e = limit;
            guard->effort_clamped = 1;
        } else if (e < -limit) {
            e = -limit;
            guard->effort_clamped = 1;
        }
        effort_out[j] = e;
    }
    return CMC_STEP_DECIDED;
}
