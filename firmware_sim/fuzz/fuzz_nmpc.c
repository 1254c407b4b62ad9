/*
 * fuzz_nmpc.c - libFuzzer target of the generated NMPC (quad_nmpc.h).
 *
 * One input is a sequence of calls (fuzz_decode.h): quad_nmpc_init and quad_nmpc_step with 16
 * decoded reals, sometimes with info = NULL. Every call's output is checked against the documented
 * semantics of quad_nmpc.h:
 *   - u is finite and inside [QUAD_NMPC_U_MIN, QUAD_NMPC_U_MAX];
 *   - the status is a documented code and the return value; BAD_INPUT exactly when an entry of x
 *     or ref is non-finite or beyond its plausibility bound (fuzz_limits.h, from [limits]);
 *   - iterations within QUAD_NMPC_ITER_CAP: 0 on bad input, at least 1 when solved, the cap on
 *     MAX_ITER; a solved step has a finite, non-negative KKT residual;
 *   - the fallback: APPLIED exactly when solved; otherwise PLAN while a converged plan made fewer
 *     than N steps ago exists, else HOVER, and then u is exactly hover;
 * and the whole sequence, run a second time from quad_nmpc_init, must give bit-identical outputs.
 * A violated check aborts.
 */
#include "quad_nmpc.h"
/* A pass ends once its steps have solved 2 QPs: a solve warm-started by the last one, or a cold
 * start after N rejected steps. */
#define FUZZ_MAX_SOLVES 2
#include "fuzz_decode.h"
#include "fuzz_limits.h"

/* What one call returned, compared between the two passes (zeroed, then set field by field). */
typedef struct {
    int kind, ret, status, fallback, iterations;
    quad_real u[4], kkt;
} record;

static quad_real prev[16];         /* the previous step's x and ref */
static int since;                  /* steps since the last converged plan */

/* 1 if the step must reject its input: an entry of x or ref non-finite or implausible. */
static int rejected(const quad_real v[16])
{
    int i;
    for (i = 0; i < 16; i++) {
        if (!fuzz_entry_ok(v[i], FUZZ_BOUND[i])) return 1;
    }
    return 0;
}

/* The checks of one step (bad: it must reject its input); `since` counts as the header defines the
 * plan's life (N: no plan). */
static void check_step(int bad, const quad_real u[4], int ret, const quad_nmpc_info *info)
{
    int i;
    FUZZ_CHECK(fuzz_u_ok(u, QUAD_NMPC_U_MIN, QUAD_NMPC_U_MAX), "u finite and inside the rotor limits");
    FUZZ_CHECK(ret >= 0 && ret < FUZZ_STATUS_COUNT, "the return value is a documented status");
    FUZZ_CHECK((ret == QUAD_NMPC_BAD_INPUT) == bad,
               "BAD_INPUT exactly when an entry of x or ref is non-finite or implausible");
    if (since < QUAD_NMPC_N) ++since;
    if (info != NULL) {
        FUZZ_CHECK(info->status == ret, "info->status is the return value");
        FUZZ_CHECK(info->iterations >= 0 && info->iterations <= QUAD_NMPC_ITER_CAP, "iterations within the cap");
        if (ret == QUAD_NMPC_BAD_INPUT) FUZZ_CHECK(info->iterations == 0, "no iterations on bad input");
        if (ret == QUAD_NMPC_SOLVED) {
            FUZZ_CHECK(info->iterations >= 1, "a solved step iterated");
            FUZZ_CHECK(isfinite(info->kkt) && info->kkt >= 0, "a solved step has a finite KKT residual");
            FUZZ_CHECK(info->fallback == QUAD_NMPC_APPLIED, "a solved step applies its plan");
        } else {
            FUZZ_CHECK(info->fallback == (since < QUAD_NMPC_N ? QUAD_NMPC_PLAN : QUAD_NMPC_HOVER),
                       "the fallback is the last plan while it lasts, then hover");
        }
        if (ret == QUAD_NMPC_MAX_ITER) FUZZ_CHECK(info->iterations == QUAD_NMPC_ITER_CAP, "MAX_ITER at the cap");
    }
    if (ret != QUAD_NMPC_SOLVED && since >= QUAD_NMPC_N) {
        for (i = 0; i < 4; i++) FUZZ_CHECK(u[i] == (quad_real)QUAD_NMPC_U_HOVER, "hover when no plan is left");
    }
    if (ret == QUAD_NMPC_SOLVED) since = 0;
}

static void begin(void)
{
    memset(prev, 0, sizeof prev);
    since = QUAD_NMPC_N;
    quad_nmpc_init();
}

static int call(fuzz_reader *r, unsigned op, void *out)
{
    record *rec = out;
    if (op < 8) {
        rec->kind = 1;
        begin();
    } else {
        quad_nmpc_info info, *ip = op >= 248 ? NULL : &info;
        quad_real v[16], u[4];
        int bad;
        info.status = info.fallback = info.iterations = -1;   /* unwritten fields fail a check */
        info.kkt = (quad_real)NAN;
        fuzz_vector(r, FUZZ_BOUND, prev, v);
        bad = rejected(v);
        rec->ret = quad_nmpc_step(v, v + 12, u, ip);
        check_step(bad, u, rec->ret, ip);
        memcpy(prev, v, sizeof prev);
        memcpy(rec->u, u, sizeof u);
        if (ip != NULL) {
            rec->status = info.status;
            rec->fallback = info.fallback;
            rec->iterations = info.iterations;
            rec->kkt = info.kkt;
        }
        return !bad;
    }
    return 0;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    fuzz_sequence(data, size, begin, call, sizeof(record));
    return 0;
}
