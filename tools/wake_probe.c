/* The machine's own floor for a 100 Hz loop: one process, nothing else, sleeping on absolute
 * CLOCK_MONOTONIC deadlines (clock_nanosleep TIMER_ABSTIME) as fsvd's loops do, reporting how
 * late it wakes. A wake-up more than 1 ms late is one the estimator's 2 ms budget (after its
 * 1 ms grace) cannot absorb.
 *
 *   gcc -O2 -o /tmp/wake_probe tools/wake_probe.c && /tmp/wake_probe 10000
 *   chrt -f 50 /tmp/wake_probe 10000          # the same under SCHED_FIFO
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static uint64_t now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (uint64_t)t.tv_sec * 1000000000ull + (uint64_t)t.tv_nsec;
}

static int by_value(const void *a, const void *b) {
    uint64_t x = *(const uint64_t *)a, y = *(const uint64_t *)b;
    return x < y ? -1 : x > y;
}

int main(int argc, char **argv) {
    int n = argc > 1 ? atoi(argv[1]) : 10000;
    if (n <= 0) {
        fprintf(stderr, "usage: wake_probe TICKS\n");
        return 2;
    }
    uint64_t *late = malloc(sizeof(uint64_t) * (size_t)n);
    if (!late) return 1;
    uint64_t start = now_ns() + 10000000ull, worst = 0;
    int over_1ms = 0, over_2ms = 0;
    for (int k = 0; k < n; k++) {
        uint64_t deadline = start + (uint64_t)k * 10000000ull;
        struct timespec ts = {(time_t)(deadline / 1000000000ull), (long)(deadline % 1000000000ull)};
        clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL);
        uint64_t l = now_ns() - deadline;
        late[k] = l;
        over_1ms += l > 1000000ull;
        over_2ms += l > 2000000ull;
        if (l > worst) worst = l;
    }
    qsort(late, (size_t)n, sizeof(uint64_t), by_value);
    printf("%d wake-ups: late by median %llu us, p99 %llu us, max %llu us; > 1 ms: %d, > 2 ms: %d\n", n,
           (unsigned long long)(late[n / 2] / 1000), (unsigned long long)(late[n * 99 / 100] / 1000),
           (unsigned long long)(worst / 1000), over_1ms, over_2ms);
    free(late);
    return 0;
}
