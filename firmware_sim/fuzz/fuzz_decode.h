/*
 * fuzz_decode.h - the fuzzer's bytes as a sequence of controller calls, shared by the targets.
 *
 * The bytes are read front to back; running out of bytes reads zeros (entries at hover), so every
 * input is a valid sequence. A step's 16 reals (x[12], ref[4]) come from one of these modes, chosen by one byte and
 * biased so that half the steps are plausible flight (otherwise nearly every call is rejected at
 * the input check and the solver is never reached):
 *   plausible       every entry within a flight envelope around hover (FUZZ_SCALE)
 *   one special     plausible, but one entry replaced from SPECIALS (NaN, inf, denormals, huge,
 *                   exactly at or just beyond its plausibility bound, ...)
 *   wrong           every entry anywhere within its plausibility bound: accepted, mostly infeasible
 *   nearby          the previous step's entries plus a small move: a trajectory for the warm starts
 *   specials        every entry chosen between plausible and SPECIALS
 *   raw             every entry an arbitrary bit pattern of quad_real
 * The includer defines quad_real (its controller's header), FUZZ_BOUND[16] (fuzz_limits.h) and
 * FUZZ_MAX_SOLVES (below).
 */
#ifndef FUZZ_DECODE_H
#define FUZZ_DECODE_H

#include <float.h>
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* Calls per pass of an input. What an input costs is the QPs its steps solve (even at the caps the
 * targets are built with, targets.py, a solve costs many times any other call, a rejected input
 * included), so a pass also ends once its steps have solved FUZZ_MAX_SOLVES QPs (the includer
 * defines it). Between the solves there is room for cheap calls: rejected input ages the plans,
 * and the NMPC's runs out after N steps. */
#define FUZZ_MAX_CALLS 32

/* A violated check: say which, then abort (libFuzzer saves the input as a crash). */
#define FUZZ_CHECK(cond, what)                                                               \
    do {                                                                                     \
        if (!(cond)) {                                                                       \
            fprintf(stderr, "fuzz check failed: %s (%s:%d, call %d)\n", what, __FILE__, __LINE__, \
                    fuzz_call);                                                             \
            abort();                                                                         \
        }                                                                                    \
    } while (0)

static int fuzz_call;              /* index of the current call, for the failure message */

/* Flight envelope of the plausible mode: rates, angles, yaw, velocities, positions; references. */
static const double FUZZ_SCALE[16] = { 0.5, 0.5, 0.5, 0.05, 0.05, 3.2, 2.0, 2.0, 2.0, 5.0, 5.0, 5.0,
                                       5.0, 5.0, 5.0, 3.2 };

typedef struct {
    const uint8_t *data;
    size_t size, pos;
} fuzz_reader;

static unsigned fuzz_u8(fuzz_reader *r)
{
    return r->pos < r->size ? r->data[r->pos++] : 0u;
}

static int fuzz_done(const fuzz_reader *r)
{
    return r->pos >= r->size;
}

/* A fraction in [-1, 1] from two bytes (a signed 16-bit number): zeros, as past the end, read 0. */
static double fuzz_unit(fuzz_reader *r)
{
    unsigned hi = fuzz_u8(r), lo = fuzz_u8(r);
    int v = (int)((hi << 8) | lo);
    if (v >= 32768) v -= 65536;
    return v < -32767 ? -1.0 : (double)v / 32767.0;
}

/* Special value k (of FUZZ_SPECIALS) for an entry whose plausibility bound is b. */
#define FUZZ_SPECIALS 20
static quad_real fuzz_special(unsigned k, quad_real b)
{
    const int dbl = sizeof(quad_real) == sizeof(double);
    switch (k % FUZZ_SPECIALS) {
    case 0: return (quad_real)NAN;
    case 1: return (quad_real)-NAN;
    case 2: return (quad_real)INFINITY;
    case 3: return (quad_real)-INFINITY;
    case 4: return (quad_real)0.0;
    case 5: return (quad_real)-0.0;
    case 6: return dbl ? (quad_real)(DBL_MIN * DBL_EPSILON) : (quad_real)(FLT_MIN * FLT_EPSILON);   /* smallest denormal */
    case 7: return dbl ? (quad_real)(-DBL_MIN * DBL_EPSILON) : (quad_real)(-FLT_MIN * FLT_EPSILON);
    case 8: return dbl ? (quad_real)DBL_MIN : (quad_real)FLT_MIN;             /* smallest normal */
    case 9: return dbl ? (quad_real)DBL_MAX : (quad_real)FLT_MAX;
    case 10: return dbl ? (quad_real)-DBL_MAX : (quad_real)-FLT_MAX;
    case 11: return b;                                        /* exactly at the bound: accepted */
    case 12: return -b;
    case 13: return dbl ? (quad_real)nextafter((double)b, INFINITY)            /* just beyond */
                        : (quad_real)nextafterf((float)b, INFINITY);
    case 14: return dbl ? (quad_real)-nextafter((double)b, INFINITY)
                        : (quad_real)-nextafterf((float)b, INFINITY);
    case 15: return (quad_real)1e30;
    case 16: return (quad_real)-1e30;
    case 17: return (quad_real)1e-30;
    case 18: return (quad_real)(0.999 * (double)b);
    default: return (quad_real)(-0.999 * (double)b);
    }
}

static quad_real fuzz_plausible(fuzz_reader *r, int i)
{
    return (quad_real)(FUZZ_SCALE[i] * fuzz_unit(r));
}

/* The next step's x (v[0..11]) and ref (v[12..15]); prev holds the previous step's (zeros first). */
static void fuzz_vector(fuzz_reader *r, const quad_real bound[16], const quad_real prev[16], quad_real v[16])
{
    unsigned mode = fuzz_u8(r), k;
    int i;
    if (mode < 128) {
        for (i = 0; i < 16; i++) v[i] = fuzz_plausible(r, i);
    } else if (mode < 176) {
        for (i = 0; i < 16; i++) v[i] = fuzz_plausible(r, i);
        i = (int)(fuzz_u8(r) % 16);
        k = fuzz_u8(r);
        v[i] = fuzz_special(k, bound[i]);
    } else if (mode < 208) {
        for (i = 0; i < 16; i++) v[i] = (quad_real)((double)bound[i] * fuzz_unit(r));
    } else if (mode < 232) {
        for (i = 0; i < 16; i++) v[i] = (quad_real)((double)prev[i] + 0.05 * FUZZ_SCALE[i] * fuzz_unit(r));
    } else if (mode < 248) {
        for (i = 0; i < 16; i++) {
            k = fuzz_u8(r);
            v[i] = k < 128 ? fuzz_plausible(r, i) : fuzz_special(k, bound[i]);
        }
    } else {
        for (i = 0; i < 16; i++) {
            unsigned char bytes[sizeof(quad_real)];
            size_t b;
            for (b = 0; b < sizeof bytes; b++) bytes[b] = (unsigned char)fuzz_u8(r);
            memcpy(&v[i], bytes, sizeof bytes);
        }
    }
}

/* 1 if the entry passes the controllers' documented input check: finite and abs() <= its bound. */
static int fuzz_entry_ok(quad_real v, quad_real bound)
{
    return isfinite(v) && !(fabs((double)v) > (double)bound);
}

/* One input, run twice: begin() (the controller's init and the target's expectations), then one
 * call(r, op, rec) per op byte, which performs and checks the call, writes what it returned into
 * rec (rec_size bytes, zeroed first; at most FUZZ_MAX_RECORD) and returns the number of QPs it had
 * to solve; the pass ends once they reach FUZZ_MAX_SOLVES. The second pass must write the same
 * bytes: init resets every piece of state a step reads. */
#define FUZZ_MAX_RECORD 128
static void fuzz_sequence(const uint8_t *data, size_t size, void (*begin)(void),
                          int (*call)(fuzz_reader *r, unsigned op, void *rec), size_t rec_size)
{
    static unsigned char first[FUZZ_MAX_CALLS][FUZZ_MAX_RECORD];
    unsigned char rec[FUZZ_MAX_RECORD];
    int pass, solves;
    FUZZ_CHECK(rec_size <= FUZZ_MAX_RECORD, "the record fits");
    for (pass = 0; pass < 2; pass++) {
        fuzz_reader r = { data, size, 0 };
        begin();
        solves = 0;
        for (fuzz_call = 0; fuzz_call < FUZZ_MAX_CALLS && solves < FUZZ_MAX_SOLVES && !fuzz_done(&r);
             fuzz_call++) {
            unsigned op = fuzz_u8(&r);
            memset(rec, 0, rec_size);
            solves += call(&r, op, rec);
            if (pass == 0) {
                memcpy(first[fuzz_call], rec, rec_size);
            } else {
                FUZZ_CHECK(memcmp(first[fuzz_call], rec, rec_size) == 0,
                           "the same calls after init give the same outputs");
            }
        }
    }
}

/* 1 if every rotor command is finite and inside [lo, hi]. */
static int fuzz_u_ok(const quad_real u[4], double lo, double hi)
{
    int i;
    for (i = 0; i < 4; i++) {
        if (!isfinite(u[i]) || (double)u[i] < lo || (double)u[i] > hi) return 0;
    }
    return 1;
}

#endif /* FUZZ_DECODE_H */
