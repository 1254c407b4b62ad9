/*
 * fuzz_linear.c - libFuzzer target of the generated linear MPC (quad_mpc.h), any QP backend.
 *
 * One input is a sequence of calls (fuzz_decode.h): quad_mpc_init or quad_mpc_init_in_flight,
 * quad_mpc_set_estimator with any int, and quad_mpc_step with 16 decoded reals, sometimes with
 * info = NULL. Every call's output is checked against the documented semantics of quad_mpc.h:
 *   - u is finite and inside [QUAD_MPC_U_MIN, QUAD_MPC_U_MAX];
 *   - each axis status is a documented code; BAD_INPUT exactly when one of the axis' states or
 *     its reference is non-finite or beyond its plausibility bound (fuzz_limits.h, from [limits]);
 *   - iterations within the axis cap: 0 when no solve ran (bad input, unreachable target), at
 *     least 1 when solved, the cap itself when the cap was hit (MAX_ITER);
 *   - the return value is the status of the first axis (x, y, z, yaw) that did not solve;
 *   - d_hat is finite, and unchanged by a call whose z input is rejected;
 * and the whole sequence, run a second time from quad_mpc_init, must give bit-identical outputs
 * (init resets every piece of state a step reads). A violated check aborts.
 */
#include "quad_mpc.h"
/* A pass ends once its steps have solved 5 axis QPs: two steps of all four axes at most, or five of
 * one axis (an estimator's restart takes three: its first sample, then two glitches in a row). */
#define FUZZ_MAX_SOLVES 5
#include "fuzz_decode.h"
#include "fuzz_limits.h"

static const int ITER_CAP[4] = { QUAD_MPC_ITER_CAP_X, QUAD_MPC_ITER_CAP_Y, QUAD_MPC_ITER_CAP_Z,
                                 QUAD_MPC_ITER_CAP_YAW };

/* What one call returned, compared between the two passes (zeroed, then set field by field). */
typedef struct {
    int kind, ret, status[4], iterations[4];
    quad_real u[4], d_hat;
} record;

static quad_real prev[16];         /* the previous step's x and ref */
static quad_real d_prev;           /* the last d_hat reported ... */
static int d_known;                /* ... unless a call passed info = NULL since */

/* Which axes' input the step must reject (bad[a] = 1): an entry non-finite or implausible (x and y
 * together in the heading frame). Returns
 * the number of axes left to solve. */
static int rejected_axes(const quad_real v[16], int bad[4])
{
    int a, i, solves = 0;
    for (a = 0; a < 4; a++) bad[a] = 0;
    for (i = 0; i < 12; i++) {
        if (!fuzz_entry_ok(v[i], FUZZ_BOUND[i])) bad[FUZZ_STATE_AXIS[i]] = 1;
    }
    for (i = 0; i < 4; i++) {
        if (!fuzz_entry_ok(v[12 + i], FUZZ_BOUND[12 + i])) bad[FUZZ_REF_AXIS[i]] = 1;
    }
    if (FUZZ_XY_TOGETHER) {
        bad[QUAD_MPC_X] = bad[QUAD_MPC_Y] = bad[QUAD_MPC_X] || bad[QUAD_MPC_Y];
    }
    for (a = 0; a < 4; a++) solves += !bad[a];
    return solves;
}

/* The checks of one step; bad: its rejected axes. */
static void check_step(const int bad[4], const quad_real u[4], int ret, const quad_mpc_info *info)
{
    int a, first = QUAD_MPC_SOLVED;
    FUZZ_CHECK(fuzz_u_ok(u, QUAD_MPC_U_MIN, QUAD_MPC_U_MAX), "u finite and inside the rotor limits");
    FUZZ_CHECK(ret >= 0 && ret < FUZZ_STATUS_COUNT, "the return value is a documented status");
    if (info == NULL) {
        d_known = 0;
        return;
    }
    for (a = 0; a < 4; a++) {
        int s = info->status[a], it = info->iterations[a];
        FUZZ_CHECK(s >= 0 && s < FUZZ_STATUS_COUNT, "axis status is a documented code");
        FUZZ_CHECK((s == QUAD_MPC_BAD_INPUT) == bad[a],
                   "BAD_INPUT exactly when the axis' state or reference is non-finite or implausible");
        FUZZ_CHECK(it >= 0 && it <= ITER_CAP[a], "iterations within the axis cap");
        if (s == QUAD_MPC_BAD_INPUT || s == QUAD_MPC_TARGET_UNREACHABLE) {
            FUZZ_CHECK(it == 0, "no iterations when no solve ran");
        }
        if (s == QUAD_MPC_SOLVED) FUZZ_CHECK(it >= 1, "a solved axis iterated");
        if (s == QUAD_MPC_MAX_ITER) FUZZ_CHECK(it == ITER_CAP[a], "MAX_ITER at the cap");
        if (first == QUAD_MPC_SOLVED) first = s;
    }
    FUZZ_CHECK(ret == first, "the return value is the status of the first axis that did not solve");
    FUZZ_CHECK(isfinite(info->d_hat), "d_hat finite");
    if (bad[QUAD_MPC_Z] && d_known) {
        FUZZ_CHECK(memcmp(&info->d_hat, &d_prev, sizeof d_prev) == 0, "rejected z input leaves d_hat alone");
    }
    d_prev = info->d_hat;
    d_known = 1;
}

static void begin(void)
{
    memset(prev, 0, sizeof prev);
    d_prev = 0;
    d_known = 1;
    quad_mpc_init();
}

static int call(fuzz_reader *r, unsigned op, void *out)
{
    record *rec = out;
    if (op < 8) {
        rec->kind = 1;
        begin();
        if (op >= 4) {
            quad_mpc_init_in_flight();            /* a handover's restart: the same checks hold */
        }
    } else if (op < 16) {
        rec->kind = 2;
        quad_mpc_set_estimator((int)op - 12);     /* any int: nonzero means on */
    } else {
        quad_mpc_info info, *ip = op >= 248 ? NULL : &info;
        quad_real v[16], u[4];
        int a, bad[4], solves;
        for (a = 0; a < 4; a++) {                 /* a field the step forgot to write fails a check */
            info.status[a] = -1;
            info.iterations[a] = -1;
        }
        info.d_hat = (quad_real)NAN;
        fuzz_vector(r, FUZZ_BOUND, prev, v);
        solves = rejected_axes(v, bad);
        rec->ret = quad_mpc_step(v, v + 12, u, ip);
        check_step(bad, u, rec->ret, ip);
        memcpy(prev, v, sizeof prev);
        memcpy(rec->u, u, sizeof u);
        if (ip != NULL) {
            memcpy(rec->status, info.status, sizeof rec->status);
            memcpy(rec->iterations, info.iterations, sizeof rec->iterations);
            rec->d_hat = info.d_hat;
        }
        return solves;
    }
    return 0;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    fuzz_sequence(data, size, begin, call, sizeof(record));
    return 0;
}
