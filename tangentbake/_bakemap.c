/*
 * One sample of bake-map, compiled: tangentbake/bakemap/shade.py's shade (its numpy twin, and the
 * description of every step) calls bakemap_shade() below on ranges of samples, in threads; the
 * GIL is released while it runs and every sample is independent, so the result does not depend
 * on the thread count.
 *
 * Each sample runs the whole path in one pass: LOW's point, normal and tangent at its barycentric
 * weights, the ray, its first hit on HIGH (raycast_four in tangentbake/_raycast.c, the traversal
 * raycast.py's cast runs), HIGH's normal there and that normal in LOW's per-pixel frame. Every
 * expression is shade.py's, operand for operand and in its order, and the module is compiled
 * without floating-point contraction (sqrt and division are correctly rounded), so both versions
 * give the same bits.
 *
 * Four samples go side by side, one in each lane of a vector (GCC's and clang's vector extension,
 * which the build's flags already require: AVX2 registers where the CPU has them, pairs of SSE2
 * or NEON registers elsewhere). A lane does its sample's operations alone, and + − × ÷ and sqrt
 * round the same in a lane as in a scalar register, so no sample's bits depend on its
 * neighbours. A division whose result a lane does not keep (a zero length) is done anyway and
 * dropped by the pick, which keeps shade.py's 0 there. The last samples of a range, fewer than
 * four, fill the spare lanes with a copy of the last one, whose results are not stored.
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

/* Samples i .. i + count - 1 (count 1 to 4): 0, or bm_range's error code. */
BM_INLINE int bm_four_body(const BmJob *job, BmDest *d, Py_ssize_t i, int count, BmV (*sqrt_of)(BmV))
{
    const Py_ssize_t k = job->k, columns = job->columns;
    const double *corner[4];
    int64_t low[4];
    Py_ssize_t lane[4];
    for (int j = 0; j < 4; j++) {
        lane[j] = i + (j < count ? j : count - 1);
        low[j] = job->triangle[lane[j]];
        if (low[j] < 0 || low[j] >= job->m) return 1;
        corner[j] = job->corners + 3 * columns * low[j];
    }
    const double *weights = job->weights;
    BmV b0, b1, b2;
    if (count == 4) {
        b0 = bm_load(weights + i);
        b1 = bm_load(weights + k + i);
        b2 = bm_load(weights + 2 * k + i);
    } else {
        b0 = (BmV){weights[lane[0]], weights[lane[1]], weights[lane[2]], weights[lane[3]]};
        b1 = (BmV){weights[k + lane[0]], weights[k + lane[1]], weights[k + lane[2]], weights[k + lane[3]]};
        b2 = (BmV){weights[2 * k + lane[0]], weights[2 * k + lane[1]], weights[2 * k + lane[2]], weights[2 * k + lane[3]]};
    }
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
    for (int j = 0; j < count; j++) {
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

static int bm_four_plain(const BmJob *job, BmDest *d, Py_ssize_t i, int count)
{
    return bm_four_body(job, d, i, count, bm_sqrt_plain);
}

#if defined(__x86_64__) && !defined(TANGENTBAKE_NO_AVX2)
#include <immintrin.h>
__attribute__((target("avx2"))) BM_INLINE BmV bm_sqrt_wide(BmV x) { return (BmV)_mm256_sqrt_pd((__m256d)x); }
__attribute__((target("avx2"))) static int bm_four_wide(const BmJob *job, BmDest *d, Py_ssize_t i, int count)
{
    return bm_four_body(job, d, i, count, bm_sqrt_wide);
}
#define BM_FOUR(job, d, i, count) ((job)->tree.wide ? bm_four_wide(job, d, i, count) : bm_four_plain(job, d, i, count))
#else
#define BM_FOUR(job, d, i, count) bm_four_plain(job, d, i, count)
#endif

/* Samples [start, stop): 0, or 1 for a LOW triangle out of range, 2 for a HIGH face or vertex. */
static int bm_range(const BmJob *job, BmDest *d, Py_ssize_t start, Py_ssize_t stop)
{
    /* four samples at a time (neighbouring texels: their rays walk the tree together where they
     * can, raycast_four) */
    for (Py_ssize_t i = start; i < stop; i += 4) {
        const int bad = BM_FOUR(job, d, i, stop - i < 4 ? (int)(stop - i) : 4);
        if (bad) return bad;
    }
    return 0;
}

/* The arguments both kernels begin with, parsed into `view` (NODES to W) and *job; 0 with an
 * exception set where they do not fit. */
enum { NODES, PAIRS, QUADS, TRIANGLES, INDEX, HIGH_FACES, HIGH_NORMALS, TRIANGLE, WEIGHTS, CORNERS, W, JOB_VIEWS };

/* The format and the targets of those arguments, for PyArg_ParseTuple in a kernel whose locals
 * are `view`, `leaves`, `pad` and `job`. */
#define BM_JOB_FORMAT "y*y*y*y*y*ndy*y*y*y*y*ny*ddppd"
#define BM_JOB_ARGS                                                                                                                \
    &view[NODES], &view[PAIRS], &view[QUADS], &view[TRIANGLES], &view[INDEX], &leaves, &pad, &view[HIGH_FACES], &view[HIGH_NORMALS], \
        &view[TRIANGLE], &view[WEIGHTS], &view[CORNERS], &job.columns, &view[W], &job.distance, &job.t_max, &job.cage,               \
        &job.tangent_space, &job.singular_ratio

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
    if (!PyArg_ParseTuple(args, BM_JOB_FORMAT "w*w*w*nn|p", BM_JOB_ARGS, &view[OUT], &view[HIT], &view[NO_FRAME], &start, &stop, &wide))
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
    if (!PyArg_ParseTuple(args, BM_JOB_FORMAT "y*w*w*w*nn|p", BM_JOB_ARGS, &view[TEXEL], &view[SUMS], &view[HITS], &view[SAMPLES],
                          &start, &stop, &wide))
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
