/* The generated function called n times from a plain C loop: the kernel's own time, no Python.
 * Compiled by bench/call_overhead.py with the flags of amv_codegen.runtime.compiled.CFLAGS. */
#define _POSIX_C_SOURCE 199309L
#include <time.h>

typedef int (*casadi_fn)(const double** arg, double** res, void* iw, double* w, int mem);

/* Seconds for n calls of fn(arg, res, iw, w, 0); the first input's first entry is nudged each call so
 * the calls cannot be hoisted. */
double amv_bench_time_calls(void* fn, const double** arg, double** res, void* iw, double* w, long n)
{
    struct timespec a, b;
    double* x0 = (double*)arg[0];
    const double x = x0[0];
    long i;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (i = 0; i < n; ++i) {
        x0[0] = x + 1e-12 * (double)(i & 1);
        ((casadi_fn)fn)(arg, res, iw, w, 0);
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    x0[0] = x;
    return (double)(b.tv_sec - a.tv_sec) + 1e-9 * (double)(b.tv_nsec - a.tv_nsec);
}
