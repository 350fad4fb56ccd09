/*
 * amv_env_step: one step of N reach environments (amv_codegen.envs, docs/rl.md) in one call, spread over
 * POSIX threads: each environment's action clipped and mapped to its period commands, frame_skip control
 * periods of the generated `amv_<model>_env_step_packed` (derive/templates/rollout.c.j2) continuing its
 * packed sim row in place, then its observation, reward and termination from the state reached and the
 * end-effector pose that call returns.
 *
 * Hand-written and model-independent: the sizes come in the job (nq, the action's and the observation's
 * widths).  The threads take the next environment from a shared atomic counter (as runtime/csrc/batch.c);
 * an environment's arithmetic depends on its own rows only, so the results are bit for bit the same
 * whatever the thread count or the order the environments are taken in.  Nothing is allocated.
 *
 * The threads are a pool started once per job (amv_env_pool_*): a step wakes them and waits for them,
 * a start and join of a thread per step would cost tens of us.
 */
#include <math.h>
#include <pthread.h>
#include <stddef.h>

/* The generated amv_<model>_env_step_packed (derive/templates/rollout.h.j2): environments 0 .. n_env - 1 of
 * the strided arrays. */
typedef int (*amv_env_step_fn)(const double* params, long n_params, long params_stride, const double* config,
                               const double* target, long target_stride, double* sim, long sim_stride, long n_env,
                               long n_periods, int open_kind, const double* command, long command_stride, double* ee,
                               double* sc, const double* const* scalars, const double* const* arrays,
                               long arrays_stride, int* status);

/* Environments a thread takes at a time: one generated call (shared parameters unpacked once) per chunk. */
#define AMV_ENV_CHUNK 16

/* The fields of envs/reach.py's _EnvJob (ctypes.Structure), in order. */
typedef struct {
    void* step;                   /* amv_<model>_env_step_packed */
    long n;                       /* environments */
    const double* params;         /* params + i params_stride: environment i's (0 = shared) */
    long n_params, params_stride;
    const double* config;         /* the rollout config, shared */
    double* target;               /* target + i target_stride: its set point (x_ed written in the reference mode) */
    long target_stride, x_ed_offset;
    double* sim;                  /* sim + i sim_stride: its packed sim row, updated */
    long sim_stride;
    const double* const* scalars; /* n or NULL: environment i's conditions scalars (NULL = none) */
    const double* const* arrays;  /* arrays_stride n: its conditions arrays */
    long arrays_stride;
    long nq, n_joints, frame_skip;
    long open_kind;               /* 0 reference (the controller flies goal + scale a), 1 wrench, 2 thrusts */
    long action_dim;
    const double* action_in;      /* n x action_dim, as given */
    double* action;               /* n x action_dim: the previous action, replaced by this one (clipped) */
    double* command;              /* n x action_dim: the commands flown (open kinds 1, 2) */
    double* ee;                   /* n x 6: the EE pose of the state reached */
    double* sc;                   /* n x nsc: the sines and cosines of its angles (the generated call's) */
    long nsc;
    const double* offset;         /* action_dim: command = offset + scale a (reference: x_ed = goal + scale a) */
    const double* scale;
    const double* goal;           /* n x 6: [x, y, z, yaw, pitch, roll] */
    unsigned char* restart;       /* n: the autoreset step (not flown: the observation of the new episode) */
    double* obs;                  /* n x obs_dim */
    long obs_dim;
    double* reward;
    unsigned char* terminated;
    unsigned char* truncated;
    long* steps;                  /* steps of the current episode */
    long max_episode_steps;
    int* status;                  /* the STOP_* code of the step's call */
    long stop_paused, stop_done, stop_bad_argument;
    double w_pos, w_att, w_rate, crash_penalty, cos_max_tilt, max_distance;
    long threads;
    void* pool;                   /* amv_env_pool_start's */
} amv_env_job;

static double amv_env_wrap(double x)
{
    /* to [-pi, pi): x + pi modulo 2 pi, minus pi */
    const double two_pi = 6.283185307179586;
    double y = x + 3.141592653589793;
    y -= two_pi * floor(y / two_pi);
    return y - 3.141592653589793;
}

/* Environment i's action, before its periods: clipped to [-1, 1] (NaN stays: a non-finite command ends the
 * episode) into j->action, mapped to its x_ed or commands; returns |a - a_prev|^2. */
static double amv_env_act(const amv_env_job* j, long i)
{
    const long ad = j->action_dim;
    const double* a_in = j->action_in + ad * i;
    double* a = j->action + ad * i;
    double rate = 0.0;
    long k;
    for (k = 0; k < ad; ++k) {
        double x = a_in[k];
        x = x < -1.0 ? -1.0 : (x > 1.0 ? 1.0 : x);
        rate += (x - a[k]) * (x - a[k]);
        a[k] = x;
    }
    if (j->open_kind == 0) {
        double* x_ed = j->target + i * j->target_stride + j->x_ed_offset;
        for (k = 0; k < 6; ++k) x_ed[k] = j->goal[6 * i + k] + j->scale[k] * a[k];
    } else {
        double* cmd = j->command + ad * i;
        for (k = 0; k < ad; ++k) cmd[k] = j->offset[k] + j->scale[k] * a[k];
    }
    return rate;
}

/* Environment i's observation, reward and flags after its periods (rate: amv_env_act's); -1 if its call
 * reported a bad argument (a bug), else 0. */
static int amv_env_observe(const amv_env_job* j, long i, double rate)
{
    const long nq = j->nq, n = j->n_joints, ad = j->action_dim;
    const double* sim = j->sim + i * j->sim_stride;
    const double* goal = j->goal + 6 * i;
    const double* ee = j->ee + 6 * i;
    const double* a = j->action + ad * i;
    double* o = j->obs + j->obs_dim * i;
    double ep2 = 0.0, eo2 = 0.0, r, tilt_cos;
    const int rc = j->status[i];
    int bad = 0, term;
    long k;
    if (rc == j->stop_bad_argument) return -1;
    for (k = 0; k < 3; ++k) {
        o[k] = goal[k] - ee[k];
        o[3 + k] = amv_env_wrap(goal[3 + k] - ee[3 + k]);
        o[6 + k] = sim[nq + k];          /* base velocity */
        o[9 + k] = sim[3 + k];           /* yaw, pitch, roll */
        o[12 + k] = sim[nq + 3 + k];     /* their rates */
        ep2 += o[k] * o[k];
        eo2 += o[3 + k] * o[3 + k];
    }
    for (k = 0; k < n; ++k) {
        o[15 + k] = sim[6 + k];
        o[15 + n + k] = sim[nq + 6 + k];
    }
    for (k = 0; k < ad; ++k) o[15 + 2 * n + k] = a[k];
    for (k = 0; k < j->obs_dim; ++k) {
        if (!isfinite(o[k])) { /* a diverged state ends its episode; its observation stays in the space */
            o[k] = 0.0;
            bad = 1;
        }
    }
    if (j->restart[i]) {
        j->reward[i] = 0.0;
        j->terminated[i] = 0;
        j->truncated[i] = 0;
        return 0;
    }
    r = -j->w_pos * sqrt(ep2) - j->w_att * sqrt(eo2) - j->w_rate * rate;
    tilt_cos = j->sc[j->nsc * i + 3] * j->sc[j->nsc * i + 5]; /* cos(theta) cos(phi), the generated call's */
    term = (rc != j->stop_paused && rc != j->stop_done) || bad || !isfinite(r) || !(tilt_cos >= j->cos_max_tilt) ||
           !(sqrt(ep2) <= j->max_distance);
    if (term) r = (isfinite(r) ? r : 0.0) - j->crash_penalty;
    j->reward[i] = r;
    j->terminated[i] = (unsigned char)term;
    j->truncated[i] = (unsigned char)(!term && j->steps[i] >= j->max_episode_steps);
    return 0;
}

/* The environments i0 .. i1 - 1: one generated call per run of environments that are all flown or all
 * restarted (an autoreset: its new episode's first observation, nothing flown).  -1 on a bad argument. */
static int amv_env_chunk(const amv_env_job* j, long i0, long i1)
{
    const amv_env_step_fn fn = (amv_env_step_fn)j->step;
    const long ad = j->action_dim;
    double rate[AMV_ENV_CHUNK];
    long i, a, b;
    int failed = 0;
    for (i = i0; i < i1; ++i) {
        if (j->restart[i]) { /* observed only: its previous action and step count are the caller's (a new
                              * episode's are zeroed by it; a partial reset's other environments keep theirs) */
            rate[i - i0] = 0.0;
        } else {
            rate[i - i0] = amv_env_act(j, i);
            j->steps[i] += 1;
        }
    }
    for (a = i0; a < i1; a = b) {
        const int restart = j->restart[a] != 0;
        for (b = a + 1; b < i1 && (j->restart[b] != 0) == restart; ++b) {
        }
        if (fn(j->params + a * j->params_stride, j->n_params, j->params_stride, j->config,
               j->target + a * j->target_stride, j->target_stride, j->sim + a * j->sim_stride, j->sim_stride, b - a,
               restart ? 0 : j->frame_skip, (int)j->open_kind, j->open_kind ? j->command + ad * a : NULL, ad,
               j->ee + 6 * a, j->sc + j->nsc * a, j->scalars ? j->scalars + a : NULL,
               j->scalars ? j->arrays + j->arrays_stride * a : NULL, j->arrays_stride, j->status + a)) {
            return -1;
        }
    }
    for (i = i0; i < i1; ++i) failed |= amv_env_observe(j, i, rate[i - i0]);
    return failed;
}

/* ------------------------------------------------------------------ the pool */
typedef struct {
    pthread_mutex_t lock;
    pthread_cond_t go, done;
    pthread_t tid[64];
    int started, quit, busy;
    unsigned long generation;
    amv_env_job* job;
    long next;
    int failed;
} amv_env_pool;

static void amv_env_work(amv_env_pool* pl, amv_env_job* j)
{
    for (;;) {
        const long i = __atomic_fetch_add(&pl->next, AMV_ENV_CHUNK, __ATOMIC_RELAXED);
        if (i >= j->n) break;
        if (amv_env_chunk(j, i, i + AMV_ENV_CHUNK < j->n ? i + AMV_ENV_CHUNK : j->n)) {
            __atomic_store_n(&pl->failed, 1, __ATOMIC_RELAXED);
        }
    }
}

static void* amv_env_thread(void* arg)
{
    amv_env_pool* pl = (amv_env_pool*)arg;
    unsigned long seen = 0;
    for (;;) {
        amv_env_job* j;
        pthread_mutex_lock(&pl->lock);
        while (!pl->quit && pl->generation == seen) pthread_cond_wait(&pl->go, &pl->lock);
        if (pl->quit) {
            pthread_mutex_unlock(&pl->lock);
            return NULL;
        }
        seen = pl->generation;
        j = pl->job;
        pthread_mutex_unlock(&pl->lock);
        amv_env_work(pl, j);
        pthread_mutex_lock(&pl->lock);
        if (--pl->busy == 0) pthread_cond_signal(&pl->done);
        pthread_mutex_unlock(&pl->lock);
    }
}

/* The pool of threads - 1 helpers (the caller works too), in the caller's buffer of amv_env_pool_size()
 * bytes; returns the threads started + 1, or -1. */
long amv_env_pool_size(void) { return (long)sizeof(amv_env_pool); }

int amv_env_pool_start(void* buf, int threads)
{
    amv_env_pool* pl = (amv_env_pool*)buf;
    int t;
    if (!pl || threads < 1) return -1;
    if (threads > 65) threads = 65;
    if (pthread_mutex_init(&pl->lock, NULL) || pthread_cond_init(&pl->go, NULL) || pthread_cond_init(&pl->done, NULL)) {
        return -1;
    }
    pl->started = pl->quit = pl->busy = pl->failed = 0;
    pl->generation = 0;
    pl->job = NULL;
    pl->next = 0;
    for (t = 1; t < threads; ++t) {
        if (pthread_create(&pl->tid[pl->started], NULL, amv_env_thread, pl) != 0) break;
        ++pl->started;
    }
    return pl->started + 1;
}

void amv_env_pool_stop(void* buf)
{
    amv_env_pool* pl = (amv_env_pool*)buf;
    int t;
    if (!pl) return;
    pthread_mutex_lock(&pl->lock);
    pl->quit = 1;
    pthread_cond_broadcast(&pl->go);
    pthread_mutex_unlock(&pl->lock);
    for (t = 0; t < pl->started; ++t) pthread_join(pl->tid[t], NULL);
    pl->started = 0;
    pthread_cond_destroy(&pl->go);
    pthread_cond_destroy(&pl->done);
    pthread_mutex_destroy(&pl->lock);
}

/* One step of every environment of job (its pool: job->pool, or NULL for this thread alone).
 * Returns 0, or -1 on a bad argument (of the job or of an environment's call). */
int amv_env_step(amv_env_job* j)
{
    amv_env_pool* pl = (amv_env_pool*)j->pool;
    if (!j->step || j->n < 0 || !j->params || !j->config || !j->target || !j->sim || (j->scalars && !j->arrays) ||
        !j->action_in || !j->action || !j->command || !j->ee || !j->sc || j->nsc < 0 || !j->scale || !j->offset || !j->goal || !j->restart || !j->obs ||
        !j->reward || !j->terminated || !j->truncated || !j->steps || !j->status || j->nq < 6 || j->n_joints < 0 ||
        j->frame_skip < 1 || j->open_kind < 0 || j->open_kind > 2 || j->action_dim < (j->open_kind ? 1 : 6) ||
        j->obs_dim != 15 + 2 * j->n_joints + j->action_dim) {
        return -1;
    }
    if (!pl || pl->started == 0 || j->n <= AMV_ENV_CHUNK) {
        long i;
        int failed = 0;
        for (i = 0; i < j->n; i += AMV_ENV_CHUNK) failed |= amv_env_chunk(j, i, i + AMV_ENV_CHUNK < j->n ? i + AMV_ENV_CHUNK : j->n);
        return failed ? -1 : 0;
    }
    pthread_mutex_lock(&pl->lock);
    pl->job = j;
    pl->next = 0;
    pl->failed = 0;
    pl->busy = pl->started;
    pl->generation += 1;
    pthread_cond_broadcast(&pl->go);
    pthread_mutex_unlock(&pl->lock);
    amv_env_work(pl, j);
    pthread_mutex_lock(&pl->lock);
    while (pl->busy > 0) pthread_cond_wait(&pl->done, &pl->lock);
    pthread_mutex_unlock(&pl->lock);
    return pl->failed ? -1 : 0;
}
