/*
 * firmware.c - processor-in-the-loop main of a generated controller on a Cortex-M4F: the linear
 * MPC (quad_mpc.h), with -DPIL_NMPC the NMPC (quad_nmpc.h), or with -DPIL_FLIGHT the flight
 * controller (quad_flight.h: the NMPC handing over to the linear MPCs).
 *
 * The host (firmware_sim/pil.py) runs this image on qemu-system-arm and talks to it through two
 * named pipes in QEMU's working directory, opened with ARM semihosting: PIPE_IN carries requests,
 * PIPE_OUT replies. Every message is a sequence of little-endian 32-bit words, the first one the
 * command:
 *
 *   CMD_INIT f     ->  CMD_INIT                        quad_mpc_init() (f = 0) or quad_mpc_init_in_flight()
 *                                                     / quad_nmpc_init() / quad_flight_init()
 *   CMD_ESTIMATOR e -> CMD_ESTIMATOR                   quad_mpc_set_estimator(e) (NMPC: none, ignored)
 *   CMD_STEP x[12] ref[4] (float)
 *                  ->  CMD_STEP u[4] (float) codes[4] counts[4] (int) value (float) glitches (int)
 *                      v[4] (float) systick (SysTick ticks at the CPU clock spent in the step)
 *                      linear: codes = status per axis, counts = iterations per axis, value = d_hat,
 *                      glitches = glitches_rejected, v = the axis inputs before the merge;
 *                      NMPC: codes = {status, fallback, 0, 0}, counts = {iterations, 0, 0, 0},
 *                      value = kkt, glitches and v 0; flight: as the NMPC, codes[2] = linear_in_control
 *   CMD_STACK      ->  CMD_STACK used size (bytes: stack high-water mark since reset, budget)
 *   CMD_QUIT       ->  (none; the emulator exits with status 0)
 *
 * Semihosting lives here only; the controller's objects make no system call. pil_mark() is the
 * marker the instruction-counting QEMU plugin watches: it is called right before and after every
 * controller step, and (linear, built with -DQUAD_MPC_PROFILING) before and after every axis.
 */
#include <stdint.h>

union word { float f; int32_t i; uint32_t u; };

enum { INFO_WORDS = 14 };       /* codes[4] counts[4] value glitches v[4] */

/* The controller: init, estimator switch, one step, and its info as the reply's words 5..18
 * (encode_info sets the words its controller reports; step() zeroes them all first). */
#if defined(PIL_FLIGHT)
#include "quad_flight.h"

typedef quad_flight_info pil_info;

static void controller_init(uint32_t in_flight)
{
    (void)in_flight;            /* the linear MPCs restart in flight at every handover */
    quad_flight_init();
}

static void controller_set_estimator(uint32_t enabled)
{
    quad_flight_set_estimator(enabled != 0);
}

static void controller_step(const quad_real x[12], const quad_real ref[4], quad_real u[4], pil_info *info)
{
    quad_flight_step(x, ref, u, info);
}

static void encode_info(const pil_info *info, union word w[INFO_WORDS])
{
    w[0].i = info->nmpc.status;
    w[1].i = info->nmpc.fallback;
    w[2].i = info->linear_in_control;
    w[4].i = info->nmpc.iterations;
    w[8].f = info->nmpc.kkt;
}
#elif defined(PIL_NMPC)
#include "quad_nmpc.h"

typedef quad_nmpc_info pil_info;

static void controller_init(uint32_t in_flight)
{
    (void)in_flight;            /* the NMPC has no estimator */
    quad_nmpc_init();
}

static void controller_set_estimator(uint32_t enabled)
{
    (void)enabled;              /* the NMPC has no disturbance estimator */
}

static void controller_step(const quad_real x[12], const quad_real ref[4], quad_real u[4], pil_info *info)
{
    quad_nmpc_step(x, ref, u, info);
}

static void encode_info(const pil_info *info, union word w[INFO_WORDS])
{
    w[0].i = info->status;
    w[1].i = info->fallback;
    w[4].i = info->iterations;
    w[8].f = info->kkt;
}
#else
#include "quad_mpc.h"

typedef quad_mpc_info pil_info;

static void controller_init(uint32_t in_flight)
{
    if (in_flight) {
        quad_mpc_init_in_flight();
    } else {
        quad_mpc_init();
    }
}

static void controller_set_estimator(uint32_t enabled)
{
    quad_mpc_set_estimator(enabled != 0);
}

static void controller_step(const quad_real x[12], const quad_real ref[4], quad_real u[4], pil_info *info)
{
    quad_mpc_step(x, ref, u, info);
}

static void encode_info(const pil_info *info, union word w[INFO_WORDS])
{
    int i;
    for (i = 0; i < 4; i++) {
        w[i].i = info->status[i];
        w[4 + i].i = info->iterations[i];
    }
    w[8].f = info->d_hat;
    w[9].i = info->glitches_rejected;
    for (i = 0; i < 4; i++) {
        w[10 + i].f = info->v[i];
    }
}
#endif

enum { CMD_INIT = 1, CMD_ESTIMATOR = 2, CMD_STEP = 3, CMD_STACK = 4, CMD_QUIT = 5 };

#define PIPE_IN "pil.in"
#define PIPE_OUT "pil.out"

/* ARM semihosting operations and exit reasons */
enum { SYS_OPEN = 0x01, SYS_WRITE = 0x05, SYS_READ = 0x06, SYS_EXIT = 0x18 };
enum { OPEN_READ_BINARY = 1, OPEN_WRITE_BINARY = 5 };
#define ADP_APPLICATION_EXIT 0x20026u
#define ADP_RUNTIME_ERROR 0x20023u

/* SysTick: a 24-bit down counter, here at the processor clock */
#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define SYST_MASK 0x00FFFFFFu

#define STACK_PAINT 0x5AC3A5C3u     /* as startup.s paints it */
extern uint32_t _stack_limit[], _stack_top[];

static int32_t semihost(uint32_t op, uintptr_t arg)
{
    register uint32_t r0 __asm__("r0") = op;
    register uintptr_t r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return (int32_t)r0;
}

static void stop(uint32_t reason)
{
    semihost(SYS_EXIT, reason);
    for (;;) {
    }
}

static int32_t open_file(const char *name, uint32_t len, uint32_t mode)
{
    uintptr_t block[3] = { (uintptr_t)name, mode, len };
    return semihost(SYS_OPEN, (uintptr_t)block);
}

/* Read exactly len bytes: a pipe may deliver a message in parts. Stops the emulator at end of
 * file (the host closed its end) or on an error. */
static void read_exact(int32_t fd, void *buf, uint32_t len)
{
    uint8_t *p = buf;
    while (len > 0) {
        uintptr_t block[3] = { (uintptr_t)fd, (uintptr_t)p, len };
        int32_t left = semihost(SYS_READ, (uintptr_t)block);
        if (left < 0 || (uint32_t)left >= len) {
            stop(ADP_APPLICATION_EXIT);
        }
        p += len - (uint32_t)left;
        len = (uint32_t)left;
    }
}

static void write_all(int32_t fd, const void *buf, uint32_t len)
{
    uintptr_t block[3] = { (uintptr_t)fd, (uintptr_t)buf, len };
    if (semihost(SYS_WRITE, (uintptr_t)block) != 0) {
        stop(ADP_RUNTIME_ERROR);
    }
}

/* The marker: its first instruction is what the plugin watches. noipa keeps every call (and keeps
 * the compiler from folding it with another empty function). */
__attribute__((noinline, noipa)) void pil_mark(void)
{
    __asm__ volatile("" ::: "memory");
}

#ifdef QUAD_MPC_PROFILING
/* The step calls this with event 0 before and 1 after each axis, in the order it solves them (yaw,
 * x, y, z); the host knows that order (qemu.STEP_ORDER), so the marker needs no arguments. */
void quad_mpc_profile(int event, int axis)
{
    (void)event;
    (void)axis;
    pil_mark();
}
#endif

/* Bytes of the painted stack that were written since reset (the stack grows down). */
static uint32_t stack_used(void)
{
    const uint32_t *p = _stack_limit;
    while (p < _stack_top && *p == STACK_PAINT) {
        p++;
    }
    return (uint32_t)((uintptr_t)_stack_top - (uintptr_t)p);
}

/* One control step: 16 words in (x, ref), 6 + INFO_WORDS words out. */
static void step(int32_t in, int32_t out)
{
    union word request[16], reply[6 + INFO_WORDS];
    quad_real x[12], ref[4], u[4];
    pil_info info;
    uint32_t t0, t1;
    int i;

    read_exact(in, request, sizeof request);
    for (i = 0; i < 12; i++) {
        x[i] = request[i].f;
    }
    for (i = 0; i < 4; i++) {
        ref[i] = request[12 + i].f;
    }
    t0 = SYST_CVR;
    pil_mark();
    controller_step(x, ref, u, &info);
    pil_mark();
    t1 = SYST_CVR;

    reply[0].u = CMD_STEP;
    for (i = 0; i < 4; i++) {
        reply[1 + i].f = u[i];
    }
    for (i = 0; i < INFO_WORDS; i++) {
        reply[5 + i].i = 0;
    }
    encode_info(&info, &reply[5]);
    reply[5 + INFO_WORDS].u = (t0 - t1) & SYST_MASK;
    write_all(out, reply, sizeof reply);
}

int main(void)
{
    int32_t in, out;
    uint32_t command, word, reply[3];

    SYST_RVR = SYST_MASK;
    SYST_CVR = 0;
    SYST_CSR = 5u;              /* enabled, processor clock, no interrupt */

    /* The host opens its ends in the same order, so the two opens meet. */
    in = open_file(PIPE_IN, sizeof PIPE_IN - 1, OPEN_READ_BINARY);
    out = open_file(PIPE_OUT, sizeof PIPE_OUT - 1, OPEN_WRITE_BINARY);
    if (in < 0 || out < 0) {
        stop(ADP_RUNTIME_ERROR);
    }
    for (;;) {
        read_exact(in, &command, sizeof command);
        reply[0] = command;
        switch (command) {
        case CMD_INIT:
            read_exact(in, &word, sizeof word);
            controller_init(word);
            write_all(out, reply, sizeof reply[0]);
            break;
        case CMD_ESTIMATOR:
            read_exact(in, &word, sizeof word);
            controller_set_estimator(word);
            write_all(out, reply, sizeof reply[0]);
            break;
        case CMD_STEP:
            step(in, out);
            break;
        case CMD_STACK:
            reply[1] = stack_used();
            reply[2] = (uint32_t)((uintptr_t)_stack_top - (uintptr_t)_stack_limit);
            write_all(out, reply, sizeof reply);
            break;
        case CMD_QUIT:
            stop(ADP_APPLICATION_EXIT);
            break;
        default:
            stop(ADP_RUNTIME_ERROR);
        }
    }
}
