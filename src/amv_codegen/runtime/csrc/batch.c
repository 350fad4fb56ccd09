/*
 * amv_batch_rollout: many closed-loop runs in one call, spread over POSIX threads.
 *
 * Hand-written and model-independent: it receives the address of a generated
 * `amv_<model>_rollout_packed` (derive/templates/rollout.c.j2, the one packed entry point of every plant)
 * and calls it once per scenario, scenario i on
 *
 *     params + i * params_stride,  config + i * config_stride,  target + i * target_stride,
 *     refs[i], ref_rows[i] (its reference, a trajectory; NULL = its set point target),
 *     scalars[i], arrays + arrays_stride * i (its real conditions; NULL = none),
 *     sim + i * sim_stride (updated in place),  logs + i * log_count (log_count pointers, NULL = not logged)
 *
 * (a stride of 0 shares one array among all scenarios; only sim, the logs and a conditions' delay ring are
 * written; refs, ref_rows and scalars NULL = no scenario has one).  The plant is each config's
 * (rollout_config.plant): its own state follows the packed sim in sim, its log pointers follow the
 * LOG_COUNT.  Threads take the next scenario from a shared atomic counter; status[i] receives the STOP_*
 * code of scenario i.
 *
 * Thread safety.  CasADi's generated functions can keep per-call memory that is checked out of static
 * arrays (`<f>_checkout()` / `<f>_release()`, with a static counter): that is not thread-safe, and two
 * threads must not share a checked-out slot.  The generated model used here calls every kernel with
 * mem = 0 and with arg/res/iw/w arrays on its own stack (controller.c.j2 `model_*` wrappers), the
 * controller, integrator and log state live in the caller's `sim` row and the rollout's stack frame, and
 * the generated sources define no writable static data (tests/test_batch.py checks the symbol table).
 * So concurrent calls on different scenarios share nothing but read-only code and constants, and every
 * scenario computes exactly the same floating-point operations as a serial run: the results are bit for
 * bit those of N serial calls, whatever the thread count or the order the threads pick scenarios in.
 */
#include <pthread.h>
#include <stddef.h>

/* The generated amv_<model>_rollout_packed. */
typedef int (*amv_rollout_packed_fn)(const double* params, long n_params, const double* config, const double* target,
                                     const double* ref, long ref_rows, double* sim, long max_rows, void* const* log,
                                     long log_capacity, const double* scalars, const double* const* arrays);

typedef struct {
    amv_rollout_packed_fn fn;
    const double* const* refs;      /* n or NULL: scenario i's reference (NULL = its set point target) */
    const long* ref_rows;           /* n or NULL */
    const double* const* scalars;   /* n or NULL: scenario i's conditions scalars (NULL = no conditions) */
    const double* const* arrays;    /* arrays_stride n: scenario i's conditions arrays at arrays + arrays_stride i */
    long arrays_stride;
    long n;
    const double* params;
    long n_params, params_stride;
    const double* config;
    long config_stride;
    const double* target;
    long target_stride;
    double* sim;
    long sim_stride;
    long max_rows;
    void* const* logs;
    long log_count, log_capacity;
    int* status;
    long next; /* next scenario to take (atomic) */
} amv_batch_job;

static void* amv_batch_worker(void* arg)
{
    amv_batch_job* j = (amv_batch_job*)arg;
    for (;;) {
        const long i = __atomic_fetch_add(&j->next, 1, __ATOMIC_RELAXED);
        if (i >= j->n) break;
        const double* ref = j->refs ? j->refs[i] : NULL;
        const double* sc = j->scalars ? j->scalars[i] : NULL;
        j->status[i] = j->fn(j->params + i * j->params_stride, j->n_params, j->config + i * j->config_stride,
                             j->target + i * j->target_stride, ref, ref ? j->ref_rows[i] : 0,
                             j->sim + i * j->sim_stride, j->max_rows, j->logs + i * j->log_count, j->log_capacity,
                             sc, sc ? j->arrays + j->arrays_stride * i : NULL);
    }
    return NULL;
}

static int amv_batch_run(amv_batch_job* job, int threads);

/* The batch: rollout_packed is the address of a generated amv_<model>_rollout_packed; refs, ref_rows and
 * scalars hold n entries or are NULL, arrays arrays_stride n (the conditions arrays of scenario i at
 * arrays + arrays_stride i, read only when scalars[i] is non-NULL; arrays_stride = the count of
 * contract/layouts.CONDITIONS_ARRAYS).  Each scenario's arrays are its own (the delay ring is written).
 * Returns the number of threads used (>= 1), or -1 on a bad argument. */
int amv_batch_rollout(void* rollout_packed, long n, int threads, const double* params, long n_params,
                              long params_stride, const double* config, long config_stride, const double* target,
                              long target_stride, const double* const* refs, const long* ref_rows,
                              const double* const* scalars, const double* const* arrays, long arrays_stride,
                              double* sim, long sim_stride, long max_rows, void* const* logs, long log_count, long log_capacity, int* status)
{
    amv_batch_job job;
    if (!rollout_packed || n < 0 || threads < 1 || !params || !config || !target || (refs && !ref_rows) ||
        (scalars && !arrays) || !sim || !logs || !status || params_stride < 0 || config_stride < 0 ||
        target_stride < 0 || sim_stride < 0 || log_count < 0 || arrays_stride < 0) {
        return -1;
    }
    job.fn = (amv_rollout_packed_fn)rollout_packed;
    job.refs = refs;
    job.ref_rows = ref_rows;
    job.scalars = scalars;
    job.arrays = arrays;
    job.arrays_stride = arrays_stride;
    job.n = n;
    job.params = params;
    job.n_params = n_params;
    job.params_stride = params_stride;
    job.config = config;
    job.config_stride = config_stride;
    job.target = target;
    job.target_stride = target_stride;
    job.sim = sim;
    job.sim_stride = sim_stride;
    job.max_rows = max_rows;
    job.logs = logs;
    job.log_count = log_count;
    job.log_capacity = log_capacity;
    job.status = status;
    return amv_batch_run(&job, threads);
}

static int amv_batch_run(amv_batch_job* job, int threads)
{
    enum { MAX_THREADS = 256 };
    pthread_t tid[MAX_THREADS];
    int t, started = 0;
    const long n = job->n;
    if (threads > MAX_THREADS) threads = MAX_THREADS;
    if (n < threads) threads = n > 0 ? (int)n : 1;
    job->next = 0;
    for (t = 1; t < threads; ++t) {
        if (pthread_create(&tid[started], NULL, amv_batch_worker, job) != 0) break;
        ++started;
    }
    amv_batch_worker(job); /* the calling thread works too */
    for (t = 0; t < started; ++t) pthread_join(tid[t], NULL);
    return started + 1;
}
