/*
 * nmpc_replay.c - steps the generated NMPC over a recorded sequence, for instruction counting.
 *
 *   nmpc_replay FILE
 * FILE holds K records of 16 quad_real values (x[12], ref[4]). Under valgrind --tool=callgrind
 * every step is dumped separately (zeroed before, dumped after), so each dump is one step.
 */
#include <stdio.h>
#include <valgrind/callgrind.h>

#include "quad_nmpc.h"

int main(int argc, char **argv)
{
    quad_real record[16], u[4];
    quad_nmpc_info info;
    FILE *f;
    if (argc < 2 || (f = fopen(argv[1], "rb")) == NULL) {
        fprintf(stderr, "usage: nmpc_replay FILE\n");
        return 2;
    }
    quad_nmpc_init();
    while (fread(record, sizeof(quad_real), 16, f) == 16) {
        CALLGRIND_ZERO_STATS;
        quad_nmpc_step(record, record + 12, u, &info);
        CALLGRIND_DUMP_STATS;
    }
    fclose(f);
    return 0;
}
