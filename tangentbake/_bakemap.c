/*
 * One sample of bake-map, compiled: tangentbake/bakemap/shade.py's shade (its numpy twin, and the
 * description of every step) calls bakemap_shade() below on ranges of samples, in threads; the
 * GIL is released while it runs and every sample is independent, so the result does not depend
 * on the thread count.
 *
 * Each sample runs the whole path in one pass: LOW's point, normal and tangent at its barycentric
 * weights, the ray, its first hit on HIGH (raycast_one in tangentbake/_raycast.c, the traversal
 * raycast.py's cast runs), HIGH's normal there and that normal in LOW's per-pixel frame. Every
 * expression is shade.py's, operand for operand and in its order, and the module is compiled
 * without floating-point contraction (sqrt and division are correctly rounded), so both versions
 * give the same bits.
 *
 * A sample's LOW triangle outside LOW's triangles, or a hit whose face or vertex lies outside
 * HIGH's arrays, is an IndexError (as in numpy), never a read out of bounds.
 *
 * No tuned number lives here: the frame's singularity threshold arrives from
 * convert/space.py's SINGULAR, the ray's reach and the box padding from shade.py and raycast.py.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>

#include "_native.h"

/* (b0·a0 + b1·a1) + b2·a2: attribute a of the sample's three corners (j values apart) */
static inline double bm_lerp(const double *corner, Py_ssize_t j, int a, double b0, double b1, double b2)
{
    return (b0 * corner[a] + b1 * corner[j + a]) + b2 * corner[2 * j + a];
}

/* v / |v| where |v| > 0, else 0, with |v| = sqrt((x·x + y·y) + z·z); the length returned */
static inline double bm_scale(double *v)
{
    double length = sqrt((v[0] * v[0] + v[1] * v[1]) + v[2] * v[2]);
    for (int a = 0; a < 3; a++) v[a] = length > 0.0 ? v[a] / length : 0.0;
    return length;
}

/* A sample's LOW values: the interpolated normal n, tangent t and unit normal. */
typedef struct {
    double n[3], t[3], unit_n[3];
} BmSample;

/* LOW's point, normal and tangent at the weights b0, b1, b2 of the triangle whose corner values
 * start at `corner`, and the sample's ray (origin, direction). */
static inline void bm_ray(BmSample *s, const double *corner, Py_ssize_t columns, double b0, double b1, double b2, int cage,
                          double distance, double *origin, double *direction)
{
    double p[3];
    for (int a = 0; a < 3; a++) {
        p[a] = bm_lerp(corner, columns, a, b0, b1, b2);
        s->n[a] = bm_lerp(corner, columns, 3 + a, b0, b1, b2);
        s->t[a] = bm_lerp(corner, columns, 6 + a, b0, b1, b2);
        s->unit_n[a] = s->n[a];
    }
    bm_scale(s->unit_n);
    for (int a = 0; a < 3; a++) {
        if (cage) {
            origin[a] = bm_lerp(corner, columns, 9 + a, b0, b1, b2);
            direction[a] = p[a] - origin[a];
        } else {
            origin[a] = p[a] + distance * s->unit_n[a];
            direction[a] = -s->unit_n[a];
        }
    }
}

/* The stored vector of a sample (o0, o1, o2) from HIGH's unit normal `high` where the ray hit:
 * in object space HIGH's normal (LOW's on a miss); in tangent space HIGH's normal in LOW's
 * per-pixel frame, (0, 0, 1) on a miss, a singular frame or a zero vector. Returns whether the
 * frame was singular. */
static inline int bm_store(const BmSample *s, int hit, const double *high, double w, int tangent_space, double singular_ratio,
                           double *o0, double *o1, double *o2)
{
    if (!tangent_space) {
        const double *v = hit ? high : s->unit_n;
        *o0 = v[0];
        *o1 = v[1];
        *o2 = v[2];
        return 0;
    }
    *o0 = 0.0;
    *o1 = 0.0;
    *o2 = 1.0;
    if (!hit) return 0;
    const double *n = s->n, *t = s->t;
    const double c[3] = {n[1] * t[2] - n[2] * t[1], n[2] * t[0] - n[0] * t[2], n[0] * t[1] - n[1] * t[0]};
    const double nn = (n[0] * n[0] + n[1] * n[1]) + n[2] * n[2];
    const double tt = (t[0] * t[0] + t[1] * t[1]) + t[2] * t[2];
    const double nt = (n[0] * t[0] + n[1] * t[1]) + n[2] * t[2];
    const double cc = (c[0] * c[0] + c[1] * c[1]) + c[2] * c[2];
    const double tv = (t[0] * high[0] + t[1] * high[1]) + t[2] * high[2];
    const double nv = (n[0] * high[0] + n[1] * high[1]) + n[2] * high[2];
    const double cv = (c[0] * high[0] + c[1] * high[1]) + c[2] * high[2];
    if (!(cc > singular_ratio * nn * tt)) return 1;
    double v[3] = {nn * tv - nt * nv, w * cv, tt * nv - nt * tv};
    if (!(bm_scale(v) > 0.0)) return 0;
    *o0 = v[0];
    *o1 = v[1];
    *o2 = v[2];
    return 0;
}

/* What every sample of a call reads: HIGH's tree, faces and normals, LOW's samples and corners,
 * and the rules' numbers. */
typedef struct {
    RcTree tree;
    const int64_t *faces, *triangle;
    const double *normals, *weights, *corners, *w;
    Py_ssize_t k, m, f, nv, columns;
    double distance, t_max, singular_ratio;
    int cage, tangent_space;
} BmJob;

/* Where sample i's results go: its vector to out[a·stride + at] (a = 0, 1, 2) with at = i, or
 * texel[i] where texel is given; its hit to hit[at]; its singular flag to singular[at], or
 * counted where singular is NULL; a 1 to samples[at] where samples is given. */
typedef struct {
    double *out;
    Py_ssize_t stride;
    const int64_t *texel;
    char *hit, *singular;
    unsigned char *samples;
    Py_ssize_t singular_count;
} BmDest;

#if defined(__GNUC__)
/* Four samples side by side: the same steps as bm_ray, the hit's normal and bm_store, lane by
 * lane in the lanes of one vector (GCC's vector extension: AVX2 registers where the CPU has them,
 * pairs of SSE2 or NEON registers elsewhere). Each lane does its sample's operations in the scalar
 * code's order, and + − × ÷ and sqrt round the same in a lane as alone, so every sample's bits
 * are the scalar path's. A division whose result a lane does not keep (a zero length) is done
 * anyway and dropped: the pick keeps the scalar code's 0. */
/* (the vectors never cross a call that is not inlined: no ABI to keep) */
#pragma GCC diagnostic ignored "-Wpsabi"
typedef double BmV __attribute__((vector_size(32)));
typedef int64_t BmM __attribute__((vector_size(32)));

#define BM_INLINE static inline __attribute__((always_inline))

BM_INLINE BmV bm_v(double x) { return (BmV){x, x, x, x}; }
/* where m: a, else b */
BM_INLINE BmV bm_pick(BmM m, BmV a, BmV b) { return (BmV)((m & (BmM)a) | (~m & (BmM)b)); }
BM_INLINE BmV bm_sqrt_plain(BmV x) { return (BmV){sqrt(x[0]), sqrt(x[1]), sqrt(x[2]), sqrt(x[3])}; }
BM_INLINE BmV bm_load(const double *p) { BmV v; memcpy(&v, p, sizeof v); return v; }

/* v / |v| where |v| > 0, else 0 (bm_scale); the length returned */
#define BM_SCALE(sqrt_of, x, y, z, length)                                    \
    do {                                                                      \
        length = sqrt_of(((x) * (x) + (y) * (y)) + (z) * (z));                 \
        const BmM on_ = length > bm_v(0.0);                                         \
        (x) = bm_pick(on_, (x) / length, bm_v(0.0));                          \
        (y) = bm_pick(on_, (y) / length, bm_v(0.0));                          \
        (z) = bm_pick(on_, (z) / length, bm_v(0.0));                          \
    } while (0)

/* Samples i .. i + 3: 0, or bm_range's error code. */
BM_INLINE int bm_four_body(const BmJob *job, BmDest *d, Py_ssize_t i, BmV (*sqrt_of)(BmV))
{
    const Py_ssize_t k = job->k, columns = job->columns;
    const double *corner[4];
    int64_t low[4];
    for (int j = 0; j < 4; j++) {
        low[j] = job->triangle[i + j];
        if (low[j] < 0 || low[j] >= job->m) return 1;
        corner[j] = job->corners + 3 * columns * low[j];
    }
    const BmV b0 = bm_load(job->weights + i), b1 = bm_load(job->weights + k + i), b2 = bm_load(job->weights + 2 * k + i);
    const int same = low[0] == low[1] && low[0] == low[2] && low[0] == low[3];
    BmV value[12];
    const int attributes = job->cage ? 12 : 9;
    for (int a = 0; a < attributes; a++) {
        BmV c0, c1, c2;
        if (same) {
            c0 = bm_v(corner[0][a]);
            c1 = bm_v(corner[0][columns + a]);
            c2 = bm_v(corner[0][2 * columns + a]);
        } else {
            c0 = (BmV){corner[0][a], corner[1][a], corner[2][a], corner[3][a]};
            c1 = (BmV){corner[0][columns + a], corner[1][columns + a], corner[2][columns + a], corner[3][columns + a]};
            c2 = (BmV){corner[0][2 * columns + a], corner[1][2 * columns + a], corner[2][2 * columns + a],
                       corner[3][2 * columns + a]};
        }
        value[a] = (b0 * c0 + b1 * c1) + b2 * c2;
    }
    const BmV *p = value, *n = value + 3, *t = value + 6;
    BmV ux = n[0], uy = n[1], uz = n[2], length;
    BM_SCALE(sqrt_of, ux, uy, uz, length);
    BmV o[3], dir[3];
    if (job->cage) {
        for (int a = 0; a < 3; a++) {
            o[a] = value[9 + a];
            dir[a] = p[a] - o[a];
        }
    } else {
        const BmV unit[3] = {ux, uy, uz}, e = bm_v(job->distance);
        for (int a = 0; a < 3; a++) {
            o[a] = p[a] + e * unit[a];
            dir[a] = -unit[a];
        }
    }
    double origin[12], direction[12], hit_t[4], h1[4], h2[4];
    const double t_max = job->t_max, reach[4] = {t_max, t_max, t_max, t_max};
    int64_t best[4];
    for (int a = 0; a < 3; a++) {
        memcpy(origin + 4 * a, &o[a], sizeof o[a]);
        memcpy(direction + 4 * a, &dir[a], sizeof dir[a]);
    }
    raycast_four(&job->tree, origin, direction, reach, best, hit_t, h1, h2);

    /* HIGH's normal at the hits (a miss lane reads zeros and keeps nothing of it) */
    static const double none[3] = {0.0, 0.0, 0.0};
    const double *n0[4], *n1[4], *n2[4];
    for (int j = 0; j < 4; j++) {
        if (best[j] < 0) {
            n0[j] = n1[j] = n2[j] = none;
            continue;
        }
        if (best[j] >= job->f) return 2;
        const int64_t *face = job->faces + 3 * best[j];
        const Py_ssize_t nv = job->nv;
        if (face[0] < 0 || face[0] >= nv || face[1] < 0 || face[1] >= nv || face[2] < 0 || face[2] >= nv) return 2;
        n0[j] = job->normals + 3 * face[0];
        n1[j] = job->normals + 3 * face[1];
        n2[j] = job->normals + 3 * face[2];
    }
    const BmV g1 = bm_load(h1), g2 = bm_load(h2), g0 = (bm_v(1.0) - g1) - g2;
    BmV high[3];
    for (int a = 0; a < 3; a++) {
        const BmV m0 = {n0[0][a], n0[1][a], n0[2][a], n0[3][a]}, m1 = {n1[0][a], n1[1][a], n1[2][a], n1[3][a]},
                  m2 = {n2[0][a], n2[1][a], n2[2][a], n2[3][a]};
        high[a] = (g0 * m0 + g1 * m1) + g2 * m2;
    }
    BM_SCALE(sqrt_of, high[0], high[1], high[2], length);
    const int64_t best_v[4] = {best[0], best[1], best[2], best[3]};
    BmM hit;
    memcpy(&hit, best_v, sizeof hit);
    hit = hit >= (BmM){0, 0, 0, 0};

    BmV out[3];
    BmM singular = {0, 0, 0, 0};
    if (!job->tangent_space) {
        const BmV unit[3] = {ux, uy, uz};
        for (int a = 0; a < 3; a++) out[a] = bm_pick(hit, high[a], unit[a]);
    } else {
        const BmV c[3] = {n[1] * t[2] - n[2] * t[1], n[2] * t[0] - n[0] * t[2], n[0] * t[1] - n[1] * t[0]};
        const BmV nn = (n[0] * n[0] + n[1] * n[1]) + n[2] * n[2];
        const BmV tt = (t[0] * t[0] + t[1] * t[1]) + t[2] * t[2];
        const BmV nt = (n[0] * t[0] + n[1] * t[1]) + n[2] * t[2];
        const BmV cc = (c[0] * c[0] + c[1] * c[1]) + c[2] * c[2];
        const BmV tv = (t[0] * high[0] + t[1] * high[1]) + t[2] * high[2];
        const BmV nv = (n[0] * high[0] + n[1] * high[1]) + n[2] * high[2];
        const BmV cv = (c[0] * high[0] + c[1] * high[1]) + c[2] * high[2];
        const BmV w = {job->w[low[0]], job->w[low[1]], job->w[low[2]], job->w[low[3]]};
        const BmM framed = cc > bm_v(job->singular_ratio) * nn * tt;
        singular = hit & ~framed;
        BmV vx = nn * tv - nt * nv, vy = w * cv, vz = tt * nv - nt * tv;
        BM_SCALE(sqrt_of, vx, vy, vz, length);
        const BmM keep = hit & framed & (length > bm_v(0.0));
        out[0] = bm_pick(keep, vx, bm_v(0.0));
        out[1] = bm_pick(keep, vy, bm_v(0.0));
        out[2] = bm_pick(keep, vz, bm_v(1.0));
    }
    for (int j = 0; j < 4; j++) {
        const Py_ssize_t at = d->texel ? d->texel[i + j] : i + j;
        d->hit[at] = (char)(best[j] >= 0);
        d->out[at] = out[0][j];
        d->out[d->stride + at] = out[1][j];
        d->out[2 * d->stride + at] = out[2][j];
        if (d->singular)
            d->singular[at] = (char)(singular[j] != 0);
        else
            d->singular_count += singular[j] != 0;
        if (d->samples) d->samples[at] = 1;
    }
    return 0;
}

static int bm_four_plain(const BmJob *job, BmDest *d, Py_ssize_t i) { return bm_four_body(job, d, i, bm_sqrt_plain); }

#if defined(__x86_64__) && !defined(TANGENTBAKE_NO_AVX2)
#include <immintrin.h>
__attribute__((target("avx2"))) BM_INLINE BmV bm_sqrt_wide(BmV x) { return (BmV)_mm256_sqrt_pd((__m256d)x); }
__attribute__((target("avx2"))) static int bm_four_wide(const BmJob *job, BmDest *d, Py_ssize_t i)
{
    return bm_four_body(job, d, i, bm_sqrt_wide);
}
#define BM_FOUR(job, d, i) ((job)->tree.wide ? bm_four_wide(job, d, i) : bm_four_plain(job, d, i))
#else
#define BM_FOUR(job, d, i) bm_four_plain(job, d, i)
#endif
#endif

/* Samples [start, stop): 0, or 1 for a LOW triangle out of range, 2 for a HIGH face or vertex. */
static int bm_range(const BmJob *job, BmDest *d, Py_ssize_t start, Py_ssize_t stop)
{
    const Py_ssize_t k = job->k, columns = job->columns;
    /* four samples at a time (neighbouring texels: their rays walk the tree together where they
     * can, raycast_four), the rest one by one; every sample's bits are its own either way */
    for (Py_ssize_t i = start; i < stop; i += 4) {
        const int count = stop - i < 4 ? (int)(stop - i) : 4;
#ifdef BM_FOUR
        if (count == 4) {
            const int bad = BM_FOUR(job, d, i);
            if (bad) return bad;
            continue;
        }
#endif
        BmSample sample[4];
        const double t_max = job->t_max;
        double origin[12], direction[12], reach[4] = {t_max, t_max, t_max, t_max}, hit_t[4], h1[4], h2[4];
        int64_t best[4];
        for (int j = 0; j < count; j++) {
            const int64_t low = job->triangle[i + j];
            if (low < 0 || low >= job->m) return 1;
            bm_ray(&sample[j], job->corners + 3 * columns * low, columns, job->weights[i + j], job->weights[k + i + j],
                   job->weights[2 * k + i + j], job->cage, job->distance, origin + 3 * j, direction + 3 * j);
        }
        if (count == 4) {
            double o[12], dir[12]; /* lane j of axis a at [4a + j] */
            for (int j = 0; j < 4; j++)
                for (int a = 0; a < 3; a++) {
                    o[4 * a + j] = origin[3 * j + a];
                    dir[4 * a + j] = direction[3 * j + a];
                }
            raycast_four(&job->tree, o, dir, reach, best, hit_t, h1, h2);
        } else
            for (int j = 0; j < count; j++)
                best[j] = raycast_one(&job->tree, origin + 3 * j, direction + 3 * j, t_max, &hit_t[j], &h1[j], &h2[j]);
        for (int j = 0; j < count; j++) {
            const Py_ssize_t at = d->texel ? d->texel[i + j] : i + j;
            const int hit = best[j] >= 0;
            double high[3] = {0.0, 0.0, 0.0};
            if (hit) {
                if (best[j] >= job->f) return 2;
                const int64_t *face = job->faces + 3 * best[j];
                const Py_ssize_t nv = job->nv;
                if (face[0] < 0 || face[0] >= nv || face[1] < 0 || face[1] >= nv || face[2] < 0 || face[2] >= nv) return 2;
                const double *n0 = job->normals + 3 * face[0], *n1 = job->normals + 3 * face[1], *n2 = job->normals + 3 * face[2];
                const double b0 = (1.0 - h1[j]) - h2[j];
                for (int a = 0; a < 3; a++) high[a] = (b0 * n0[a] + h1[j] * n1[a]) + h2[j] * n2[a];
                bm_scale(high);
            }
            d->hit[at] = (char)hit;
            const int singular = bm_store(&sample[j], hit, high, job->w[job->triangle[i + j]], job->tangent_space,
                                          job->singular_ratio, d->out + at, d->out + d->stride + at, d->out + 2 * d->stride + at);
            if (d->singular)
                d->singular[at] = (char)singular;
            else
                d->singular_count += singular;
            if (d->samples) d->samples[at] = 1;
        }
    }
    return 0;
}

/* The arguments both kernels begin with, parsed into `view` (NODES to W) and *job; 0 with an
 * exception set where they do not fit. */
enum { NODES, PAIRS, QUADS, TRIANGLES, INDEX, HIGH_FACES, HIGH_NORMALS, TRIANGLE, WEIGHTS, CORNERS, W, JOB_VIEWS };

static int bm_job(BmJob *job, const char *caller, Py_buffer *view, Py_ssize_t leaves, double pad, int wide)
{
    Py_ssize_t k = view[TRIANGLE].len / (Py_ssize_t)sizeof(int64_t);
    Py_ssize_t m = view[W].len / (Py_ssize_t)sizeof(double);
    Py_ssize_t f = view[HIGH_FACES].len / (3 * (Py_ssize_t)sizeof(int64_t));
    Py_ssize_t nv = view[HIGH_NORMALS].len / (3 * (Py_ssize_t)sizeof(double));
    if (job->columns < (job->cage ? 12 : 9)) {
        PyErr_Format(PyExc_ValueError, "%s: %zd corner attributes, expected at least %d", caller, job->columns, job->cage ? 12 : 9);
        return 0;
    }
    if (!raycast_tree(&job->tree, caller, &view[NODES], &view[PAIRS], &view[QUADS], &view[TRIANGLES], &view[INDEX], leaves, pad,
                      wide) ||
        !check_length_of(caller, &view[HIGH_FACES], 3 * f, sizeof(int64_t), "high_faces") ||
        !check_length_of(caller, &view[HIGH_NORMALS], 3 * nv, sizeof(double), "high_normals") ||
        !check_length_of(caller, &view[TRIANGLE], k, sizeof(int64_t), "triangle") ||
        !check_length_of(caller, &view[WEIGHTS], 3 * k, sizeof(double), "weights") ||
        !check_length_of(caller, &view[CORNERS], 3 * job->columns * m, sizeof(double), "corners") ||
        !check_length_of(caller, &view[W], m, sizeof(double), "w"))
        return 0;
    job->faces = view[HIGH_FACES].buf;
    job->triangle = view[TRIANGLE].buf;
    job->normals = view[HIGH_NORMALS].buf;
    job->weights = view[WEIGHTS].buf;
    job->corners = view[CORNERS].buf;
    job->w = view[W].buf;
    job->k = k;
    job->m = m;
    job->f = f;
    job->nv = nv;
    return 1;
}

static int bm_run(const BmJob *job, BmDest *d, const char *caller, Py_ssize_t start, Py_ssize_t stop)
{
    int bad;
    Py_BEGIN_ALLOW_THREADS
    bad = bm_range(job, d, start, stop);
    Py_END_ALLOW_THREADS
    if (bad) {
        PyErr_Format(PyExc_IndexError, bad == 1 ? "%s: a sample's triangle lies outside LOW's triangles"
                                                : "%s: a hit's face or vertex lies outside HIGH's arrays",
                     caller);
        return 0;
    }
    return 1;
}

PyObject *bakemap_shade(PyObject *self, PyObject *args)
{
    /* NO_FRAME: the samples' singular flags (the Python threshold's name stays out of the code) */
    enum { OUT = JOB_VIEWS, HIT, NO_FRAME, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t leaves, start, stop;
    double pad;
    int wide = 1;
    BmJob job;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*ndy*y*y*y*y*ny*ddppdw*w*w*nn|p", &view[NODES], &view[PAIRS], &view[QUADS],
                          &view[TRIANGLES], &view[INDEX], &leaves, &pad, &view[HIGH_FACES], &view[HIGH_NORMALS], &view[TRIANGLE],
                          &view[WEIGHTS], &view[CORNERS], &job.columns, &view[W], &job.distance, &job.t_max, &job.cage,
                          &job.tangent_space, &job.singular_ratio, &view[OUT], &view[HIT], &view[NO_FRAME], &start, &stop, &wide))
        return NULL;
    PyObject *result = NULL;
    const char *caller = "_native.bakemap_shade";
    if (!bm_job(&job, caller, view, leaves, pad, wide)) goto done;
    const Py_ssize_t k = job.k;
    if (!check_length_of(caller, &view[OUT], 3 * k, sizeof(double), "out") || !check_length_of(caller, &view[HIT], k, 1, "hit") ||
        !check_length_of(caller, &view[NO_FRAME], k, 1, "singular"))
        goto done;
    if (!check_range(caller, "sample", start, stop, k)) goto done;
    BmDest d = {view[OUT].buf, k, NULL, view[HIT].buf, view[NO_FRAME].buf, NULL, 0};
    if (!bm_run(&job, &d, caller, start, stop)) goto done;
    result = Py_None;
    Py_INCREF(result);
done:
    release_views(view, VIEWS);
    return result;
}

PyObject *bakemap_shade_into(PyObject *self, PyObject *args)
{
    /* each sample's texel, the (3, texels) sums, the hit and sample counts per texel */
    enum { TEXEL = JOB_VIEWS, SUMS, HITS, SAMPLES, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t leaves, start, stop;
    double pad;
    int wide = 1;
    BmJob job;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*ndy*y*y*y*y*ny*ddppdy*w*w*w*nn|p", &view[NODES], &view[PAIRS], &view[QUADS],
                          &view[TRIANGLES], &view[INDEX], &leaves, &pad, &view[HIGH_FACES], &view[HIGH_NORMALS], &view[TRIANGLE],
                          &view[WEIGHTS], &view[CORNERS], &job.columns, &view[W], &job.distance, &job.t_max, &job.cage,
                          &job.tangent_space, &job.singular_ratio, &view[TEXEL], &view[SUMS], &view[HITS], &view[SAMPLES], &start,
                          &stop, &wide))
        return NULL;
    PyObject *result = NULL;
    const char *caller = "_native.bakemap_shade_into";
    if (!bm_job(&job, caller, view, leaves, pad, wide)) goto done;
    const Py_ssize_t k = job.k, texels = view[HITS].len;
    if (!check_length_of(caller, &view[TEXEL], k, sizeof(int64_t), "texel") ||
        !check_length_of(caller, &view[SUMS], 3 * texels, sizeof(double), "sums") ||
        !check_length_of(caller, &view[SAMPLES], texels, 1, "samples"))
        goto done;
    if (!check_range(caller, "sample", start, stop, k)) goto done;
    const int64_t *texel = view[TEXEL].buf;
    for (Py_ssize_t i = start; i < stop; i++)
        if (texel[i] < 0 || texel[i] >= texels) {
            PyErr_Format(PyExc_IndexError, "%s: a sample's texel lies outside the map", caller);
            goto done;
        }
    BmDest d = {view[SUMS].buf, texels, texel, view[HITS].buf, NULL, view[SAMPLES].buf, 0};
    if (!bm_run(&job, &d, caller, start, stop)) goto done;
    result = PyLong_FromSsize_t(d.singular_count);
done:
    release_views(view, VIEWS);
    return result;
}
