/*
 * The ray caster of bake-map, compiled: tangentbake/bakemap/raycast.py's cast (its numpy twin,
 * and the description of the tree, the watertight triangle test and why the pruning is
 * conservative) calls raycast() below on ranges of rays, in threads; the GIL is released while it
 * runs and every ray is independent, so the result does not depend on the thread count.
 *
 * One ray's traversal is raycast_one(), which tangentbake/_bakemap.c (bake-map's compiled
 * sample, shade.py's twin) calls too, on a tree raycast_tree() has checked.
 *
 * Each ray is traversed depth first, the nearer child first, and pruned by the best hit so far:
 * a node is skipped only when its padded box's entry distance is strictly greater than the best
 * t (or t_max), and a triangle replaces the best only with a smaller t, or an equal t and a lower
 * triangle index. The answer is therefore the smallest (t, index) over every triangle the test
 * accepts, whatever the order of the visit, which is what the numpy version computes breadth
 * first. The triangle test is written with the same operations in the same order as
 * raycast._test_pairs, and the module is compiled without floating-point contraction, so t and
 * the barycentrics are the same bits in both.
 *
 * raycast_partition() is the one part of the build done here (raycast.partition's compiled twin):
 * the order of the triangles in the leaves, by median splits: one node's split, or a whole
 * subtree's, so that disjoint subtrees can be split in threads.
 *
 * No tuned number lives here: the box padding arrives from raycast.PAD (the boxes themselves are
 * padded in Python).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "_native.h"

#if defined(__SSE2__)
#include <emmintrin.h>
#endif


#define STACK 128 /* more than any tree of 2^31 leaves needs: at most 3 more entries every two levels */

typedef struct {
    int kx, ky, kz;
    double ox, oy, oz; /* the origin in (kx, ky, kz) order */
    double sx, sy, sz;
    double inv[3];
    int near[3], far[3];        /* offsets of the near and far planes in a node's 6 bounds */
    double onear[3], ofar[3];   /* the origin padded toward the near and the far planes */
#if defined(__SSE2__)
    __m128d vinv[3], vnear[3], vfar[3]; /* the same, in both lanes */
#endif
} Ray;

/* Entry distance of the padded box b (lo xyz, hi xyz, float32 rounded outward) into *entry and
 * whether the ray enters it within [0, limit]; a NaN plane distance (0 * inf: parallel to a plane
 * and exactly on it) is no constraint. */
static inline int rc_box(const float *b, const Ray *r, double limit, double *entry)
{
    double tn = 0.0, tf = limit;
    for (int a = 0; a < 3; a++) {
        double t0 = ((double)b[r->near[a]] - r->onear[a]) * r->inv[a];
        double t1 = ((double)b[r->far[a]] - r->ofar[a]) * r->inv[a];
        if (t0 > tn) tn = t0;
        if (t1 < tf) tf = t1;
    }
    *entry = tn;
    return tn <= tf;
}

/* The same test on both children of a node at once, two lanes: q holds their boxes as pairs
 * (lo x of both, lo y, lo z, hi x, hi y, hi z). Written with vector types so the two run side by
 * side; the box test decides only what is visited, never a result bit, and either form is
 * conservative. */
typedef double rc_v2d __attribute__((vector_size(16)));
typedef float rc_v2f __attribute__((vector_size(8)));
typedef long long rc_v2l __attribute__((vector_size(16)));

static inline rc_v2d rc_load(const float *q)
{
    rc_v2f f;
    memcpy(&f, q, sizeof f);
    return __builtin_convertvector(f, rc_v2d);
}

/* x where keep, else y (lane by lane) */
static inline rc_v2d rc_pick(rc_v2l keep, rc_v2d x, rc_v2d y)
{
    return (rc_v2d)((keep & (rc_v2l)x) | (~keep & (rc_v2l)y));
}

/* Two lanes of a box test whose bounds are `stride` floats apart (the pair layout has 2, the
 * quad layout 4): the entries into e, the mask of the boxes entered returned. With SSE2 (every
 * x86-64) maxpd and minpd keep their second operand where the first is NaN, which is the rule. */
#if defined(__SSE2__)
static inline __m128d rc_load2(const float *q)
{
    return _mm_cvtps_pd(_mm_castpd_ps(_mm_load_sd((const double *)(const void *)q)));
}

static inline int rc_lanes(const float *q, int stride, const Ray *r, double limit, double *e)
{
    __m128d tn = _mm_setzero_pd(), tf = _mm_set1_pd(limit);
    for (int a = 0; a < 3; a++) {
        __m128d t0 = _mm_mul_pd(_mm_sub_pd(rc_load2(q + stride * r->near[a]), r->vnear[a]), r->vinv[a]);
        __m128d t1 = _mm_mul_pd(_mm_sub_pd(rc_load2(q + stride * r->far[a]), r->vfar[a]), r->vinv[a]);
        tn = _mm_max_pd(t0, tn);
        tf = _mm_min_pd(t1, tf);
    }
    _mm_storeu_pd(e, tn);
    return _mm_movemask_pd(_mm_cmple_pd(tn, tf));
}
#else
static inline int rc_lanes(const float *q, int stride, const Ray *r, double limit, double *e)
{
    rc_v2d tn = {0.0, 0.0}, tf = {limit, limit};
    for (int a = 0; a < 3; a++) {
        rc_v2d t0 = (rc_load(q + stride * r->near[a]) - r->onear[a]) * r->inv[a];
        rc_v2d t1 = (rc_load(q + stride * r->far[a]) - r->ofar[a]) * r->inv[a];
        tn = rc_pick(t0 > tn, t0, tn);
        tf = rc_pick(t1 < tf, t1, tf);
    }
    rc_v2l in = tn <= tf;
    e[0] = tn[0];
    e[1] = tn[1];
    return (in[0] ? 1 : 0) | (in[1] ? 2 : 0);
}
#endif

/* The test on the four grandchildren of a node (q: their boxes by bound, four lanes each): the
 * entries into e, the mask of those entered returned. */
static inline int rc_quad(const float *q, const Ray *r, double limit, double *e)
{
    return rc_lanes(q, 4, r, limit, e) | rc_lanes(q + 2, 4, r, limit, e + 2) << 2;
}

/* On x86-64 with GCC or clang the traversal is compiled a second time for AVX2 (chosen at run
 * time where the CPU has it), where the grandchildren's test runs its four lanes in one register:
 * the same operations on the same values (vmaxpd and vminpd keep their second operand where the
 * first is NaN, as maxpd and minpd do), so the same nodes are visited and no bit of a result
 * depends on which version runs. */
#if defined(__x86_64__) && defined(__GNUC__) && !defined(TANGENTBAKE_NO_AVX2)
#define RC_WIDE 1
#include <immintrin.h>

__attribute__((target("avx2"))) static inline int rc_quad_wide(const float *q, const Ray *r, double limit, double *e)
{
    __m256d tn = _mm256_setzero_pd(), tf = _mm256_set1_pd(limit);
    for (int a = 0; a < 3; a++) {
        __m256d inv = _mm256_set1_pd(r->inv[a]);
        __m256d t0 = _mm256_mul_pd(_mm256_sub_pd(_mm256_cvtps_pd(_mm_loadu_ps(q + 4 * r->near[a])), _mm256_set1_pd(r->onear[a])), inv);
        __m256d t1 = _mm256_mul_pd(_mm256_sub_pd(_mm256_cvtps_pd(_mm_loadu_ps(q + 4 * r->far[a])), _mm256_set1_pd(r->ofar[a])), inv);
        tn = _mm256_max_pd(t0, tn);
        tf = _mm256_min_pd(t1, tf);
    }
    _mm256_storeu_pd(e, tn);
    return _mm256_movemask_pd(_mm256_cmp_pd(tn, tf, _CMP_LE_OQ));
}
#endif

static inline int rc_pair(const float *q, const Ray *r, double limit, double *e)
{
    return rc_lanes(q, 2, r, limit, e);
}

int raycast_tree(RcTree *tree, const char *caller, const Py_buffer *bnodes, const Py_buffer *bpairs, const Py_buffer *bquads,
                 const Py_buffer *btri, const Py_buffer *bindex, Py_ssize_t leaves, double pad, int wide)
{
    Py_ssize_t count = bnodes->len / (6 * (Py_ssize_t)sizeof(float));
    Py_ssize_t kept = bindex->len / (Py_ssize_t)sizeof(int64_t);
    if (!check_length_of(caller, bnodes, 6 * count, sizeof(float), "nodes") ||
        !check_length_of(caller, bpairs, 6 * (count - 1), sizeof(float), "pairs") ||
        !check_length_of(caller, bquads, 24 * (leaves / 2 > 0 ? leaves / 2 - 1 : 0), sizeof(float), "quads") ||
        !check_length_of(caller, btri, 9 * kept, sizeof(double), "triangles") ||
        !check_length_of(caller, bindex, kept, sizeof(int64_t), "index"))
        return 0;
    /* the tree's shape: leaves a power of two, every node stored, at least one triangle a leaf
     * (or none at all) */
    if (leaves < 1 || leaves > ((Py_ssize_t)1 << 31) || (leaves & (leaves - 1)) != 0 || count != 2 * leaves - 1 ||
        kept > ((Py_ssize_t)1 << 31) || (kept < leaves && !(kept == 0 && leaves == 1))) {
        PyErr_Format(PyExc_ValueError, "%s: the tree's arrays do not fit its shape", caller);
        return 0;
    }
    tree->nodes = bnodes->buf;
    tree->pairs = bpairs->buf;
    tree->quads = bquads->buf;
    tree->triangles = btri->buf;
    tree->index = bindex->buf;
    tree->leaves = leaves;
    tree->kept = kept;
    tree->pad = pad;
#if defined(RC_WIDE)
    __builtin_cpu_init();
    tree->wide = wide && __builtin_cpu_supports("avx2");
#else
    (void)wide;
    tree->wide = 0;
#endif
    tree->depth_max = 0; /* of the leaves */
    while (((Py_ssize_t)1 << tree->depth_max) < leaves) tree->depth_max++;
    return 1;
}

typedef int (*rc_quad_test)(const float *q, const Ray *r, double limit, double *e);

/* A ray's set-up for the walk (its shear, reciprocal and padded origins): 0 for a ray no triangle
 * can be hit by (a non-finite origin or direction, a zero direction, a NaN t_max). */
static inline int rc_ray(const RcTree *tree, const double *o, const double *d, double t_max, Ray *r)
{
    if (!(isfinite(o[0]) && isfinite(o[1]) && isfinite(o[2]) && isfinite(d[0]) && isfinite(d[1]) && isfinite(d[2]) &&
          (d[0] != 0.0 || d[1] != 0.0 || d[2] != 0.0) && !isnan(t_max)))
        return 0;
    double ad[3] = {fabs(d[0]), fabs(d[1]), fabs(d[2])};
    int kz = 0;
    if (ad[1] > ad[kz]) kz = 1;
    if (ad[2] > ad[kz]) kz = 2;
    r->kz = kz;
    r->kx = (kz + 1) % 3;
    r->ky = (kz + 2) % 3;
    r->ox = o[r->kx];
    r->oy = o[r->ky];
    r->oz = o[r->kz];
    r->sx = d[r->kx] / d[kz];
    r->sy = d[r->ky] / d[kz];
    r->sz = 1.0 / d[kz];
    double reach = fabs(o[0]);
    if (fabs(o[1]) > reach) reach = fabs(o[1]);
    if (fabs(o[2]) > reach) reach = fabs(o[2]);
    reach = tree->pad * reach;
    for (int a = 0; a < 3; a++) {
        r->inv[a] = 1.0 / d[a];
        int negative = r->inv[a] < 0.0;
        r->near[a] = negative ? 3 + a : a;
        r->far[a] = negative ? a : 3 + a;
        double shift = negative ? -reach : reach;
        r->onear[a] = o[a] + shift;
        r->ofar[a] = o[a] - shift;
#if defined(__SSE2__)
        r->vinv[a] = _mm_set1_pd(r->inv[a]);
        r->vnear[a] = _mm_set1_pd(r->onear[a]);
        r->vfar[a] = _mm_set1_pd(r->ofar[a]);
#endif
    }
    return 1;
}

/* The best hit of the ray so far, and the reach the walk prunes against (t_max, then the best t). */
typedef struct {
    int64_t best;
    double t, b1, b2, limit;
} RcBest;

static inline void rc_best_init(RcBest *h, double t_max)
{
    h->best = -1;
    h->t = INFINITY;
    h->b1 = h->b2 = 0.0;
    h->limit = t_max;
}

/* The watertight test of the ray against the triangles of leaf n (the node's index), each
 * replacing the best only with a smaller t, or an equal t and a lower triangle index. */
static inline __attribute__((always_inline)) void rc_leaf(const RcTree *tree, const Ray *r, Py_ssize_t n, double t_max, RcBest *h)
{
    const double *tri = tree->triangles;
    const int64_t *index = tree->index;
    const Py_ssize_t leaf = n - (tree->leaves - 1), kept = tree->kept;
    /* [leaf·kept // leaves, (leaf + 1)·kept // leaves): leaves is 2^depth_max, so a shift (the
     * products stay below 2^62) */
    Py_ssize_t s0 = (Py_ssize_t)(((uint64_t)leaf * (uint64_t)kept) >> tree->depth_max);
    Py_ssize_t s1 = (Py_ssize_t)(((uint64_t)(leaf + 1) * (uint64_t)kept) >> tree->depth_max);
    for (Py_ssize_t s = s0; s < s1; s++) {
        const double *v = tri + 9 * s;
        double ax = v[r->kx] - r->ox, ay = v[r->ky] - r->oy, az = v[r->kz] - r->oz;
        double bx = v[3 + r->kx] - r->ox, by = v[3 + r->ky] - r->oy, bz = v[3 + r->kz] - r->oz;
        double cx = v[6 + r->kx] - r->ox, cy = v[6 + r->ky] - r->oy, cz = v[6 + r->kz] - r->oz;
        double Ax = ax - r->sx * az, Ay = ay - r->sy * az;
        double Bx = bx - r->sx * bz, By = by - r->sy * bz;
        double Cx = cx - r->sx * cz, Cy = cy - r->sy * cz;
        double u = Cx * By - Cy * Bx;
        double w_ = Bx * Ay - By * Ax;
        double v_ = Ax * Cy - Ay * Cx;
        if (!((u >= 0.0 && v_ >= 0.0 && w_ >= 0.0) || (u <= 0.0 && v_ <= 0.0 && w_ <= 0.0))) continue;
        double det = (u + v_) + w_;
        if (!(det != 0.0)) continue;
        double big_t = (u * (r->sz * az) + v_ * (r->sz * bz)) + w_ * (r->sz * cz);
        double t = big_t / det + 0.0;
        if (!(t >= 0.0 && t <= t_max && t < INFINITY)) continue;
        int64_t id = index[s];
        if (h->best >= 0 && !(t < h->t || (t == h->t && id < h->best))) continue;
        h->best = id;
        h->t = t;
        h->b1 = v_ / det + 0.0;
        h->b2 = w_ / det + 0.0;
        h->limit = t;
    }
}

/* One ray's traversal, with `quad` the grandchildren's test (inlined into each version below). */
static inline __attribute__((always_inline)) void rc_walk(const RcTree *tree, const Ray *rp, double t_max, RcBest *h,
                                                           rc_quad_test quad)
{
    const Ray r = *rp;
    const float *nodes = tree->nodes, *pairs = tree->pairs, *quads = tree->quads;
    const int depth_max = tree->depth_max;
    Py_ssize_t stack[STACK];
    double stack_t[STACK];
    int stack_depth[STACK];
    int top = 0;
    double entry;
    RcBest best = *h;
    /* The walk goes on into the nearest child it enters (in registers) and keeps the others on the
     * stack, farthest deepest; it pops when it reaches a leaf or enters no child. */
    Py_ssize_t n = 0;
    int depth = 0;
    int going = rc_box(nodes, &r, best.limit, &entry);
    while (going) {
        if (depth + 2 <= depth_max) { /* two levels at once: the four grandchildren */
            double e[4];
            int in = quad(quads + 24 * n, &r, best.limit, e);
            Py_ssize_t g[4];
            double ge[4];
            int found = 0;
            for (int j = 0; j < 4; j++) {
                if (!(in >> j & 1)) continue;
                /* insert by entry, farthest first */
                int at = found++;
                while (at > 0 && ge[at - 1] < e[j]) {
                    g[at] = g[at - 1];
                    ge[at] = ge[at - 1];
                    at--;
                }
                g[at] = 4 * n + 3 + j;
                ge[at] = e[j];
            }
            if (found) {
                for (int j = 0; j < found - 1; j++) {
                    stack[top] = g[j];
                    stack_t[top] = ge[j];
                    stack_depth[top] = depth + 2;
                    top++;
                }
                n = g[found - 1];
                depth += 2;
                continue;
            }
        } else if (depth == depth_max) {
            rc_leaf(tree, &r, n, t_max, &best);
        } else {
            Py_ssize_t c0 = 2 * n + 1, c1 = 2 * n + 2;
            double e2[2];
            int in = rc_pair(pairs + 12 * n, &r, best.limit, e2);
            if (in) {
                if (in == 3) { /* the farther kept, the left one nearer on equal entries */
                    int first = e2[1] < e2[0];
                    stack[top] = first ? c0 : c1;
                    stack_t[top] = first ? e2[0] : e2[1];
                    stack_depth[top] = depth + 1;
                    top++;
                    n = first ? c1 : c0;
                } else {
                    n = in == 1 ? c0 : c1;
                }
                depth++;
                continue;
            }
        }
        /* the next box on the stack that a hit since has not put beyond reach */
        going = 0;
        while (top > 0) {
            top--;
            if (stack_t[top] > best.limit) continue;
            n = stack[top];
            depth = stack_depth[top];
            going = 1;
            break;
        }
    }
    *h = best;
}

static void rc_walk_base(const RcTree *tree, const Ray *r, double t_max, RcBest *h)
{
    rc_walk(tree, r, t_max, h, rc_quad);
}

#if defined(RC_WIDE)
__attribute__((target("avx2"))) static void rc_walk_wide(const RcTree *tree, const Ray *r, double t_max, RcBest *h)
{
    rc_walk(tree, r, t_max, h, rc_quad_wide);
}

/* Four rays at once (a packet): where four neighbouring rays (texels side by side) share their
 * dominant axis and the signs of their direction, one walk visits every node any of them enters,
 * testing a box against the four in the lanes of one register, and each ray is tested against
 * the triangles of a leaf only where it entered the leaf's box within its own best t. Every
 * box on the way to a ray's answer contains that hit, so the ray enters it within its best t
 * whatever the others do: each ray gets the smallest (t, index) over the triangles it is tested
 * against, and every triangle it could be answered by is among them. So the answer is the one
 * ray's walk's, bit for bit (the triangle test is the same code); the packet only shares the
 * visit. */
typedef struct {
    __m256d inv[3], onear[3], ofar[3];
    int near[3], far[3]; /* the same in every lane */
} RcPacket;

/* Lanes of the four rays entering a box whose bounds are `stride` floats apart (a constant where
 * it is inlined). */
__attribute__((target("avx2"))) static inline __attribute__((always_inline)) int rc_packet_box(const float *q, const int stride,
                                                                                               const RcPacket *p, __m256d limit,
                                                                                               __m256d *entry)
{
    __m256d tn = _mm256_setzero_pd(), tf = limit;
    for (int a = 0; a < 3; a++) {
        __m256d t0 = _mm256_mul_pd(_mm256_sub_pd(_mm256_set1_pd((double)q[stride * p->near[a]]), p->onear[a]), p->inv[a]);
        __m256d t1 = _mm256_mul_pd(_mm256_sub_pd(_mm256_set1_pd((double)q[stride * p->far[a]]), p->ofar[a]), p->inv[a]);
        tn = _mm256_max_pd(t0, tn);
        tf = _mm256_min_pd(t1, tf);
    }
    *entry = tn;
    return _mm256_movemask_pd(_mm256_cmp_pd(tn, tf, _CMP_LE_OQ));
}

/* The smallest entry among the lanes of `mask`: the order the packet visits a node's children in. */
__attribute__((target("avx2"))) static inline double rc_packet_key(__m256d entry, int mask)
{
    const __m256i lanes = _mm256_set_epi64x(8, 4, 2, 1);
    __m256i on = _mm256_cmpeq_epi64(_mm256_and_si256(_mm256_set1_epi64x(mask), lanes), lanes);
    __m256d e = _mm256_blendv_pd(_mm256_set1_pd(INFINITY), entry, _mm256_castsi256_pd(on));
    __m128d m = _mm_min_pd(_mm256_castpd256_pd128(e), _mm256_extractf128_pd(e, 1));
    return _mm_cvtsd_f64(_mm_min_sd(m, _mm_unpackhi_pd(m, m)));
}

/* The four rays' shear, origin and t_max in lanes, for the triangle test (their axes are one). */
typedef struct {
    int kx, ky, kz;
    __m256d ox, oy, oz, sx, sy, sz, t_max;
} RcPacketRays;

/* rc_leaf for the four rays at once: the same test, operation for operation, in the lanes of
 * one register (every lane is the one ray's arithmetic, so the same bits); each triangle a lane
 * accepts is then weighed against that ray's best as rc_leaf does. A lane whose ray did not
 * enter the leaf is tested too: a triangle the test accepts is a candidate of that ray's answer
 * wherever the walk meets it, so the answer cannot change. */
__attribute__((target("avx2"))) static inline void rc_packet_leaf(const RcTree *tree, const RcPacketRays *q, Py_ssize_t n, RcBest *h)
{
    const double *tri = tree->triangles;
    const int64_t *index = tree->index;
    const Py_ssize_t leaf = n - (tree->leaves - 1), kept = tree->kept;
    Py_ssize_t s0 = (Py_ssize_t)(((uint64_t)leaf * (uint64_t)kept) >> tree->depth_max);
    Py_ssize_t s1 = (Py_ssize_t)(((uint64_t)(leaf + 1) * (uint64_t)kept) >> tree->depth_max);
    const __m256d zero = _mm256_setzero_pd(), infinity = _mm256_set1_pd(INFINITY);
    for (Py_ssize_t s = s0; s < s1; s++) {
        const double *v = tri + 9 * s;
        __m256d az = _mm256_sub_pd(_mm256_set1_pd(v[q->kz]), q->oz);
        __m256d bz = _mm256_sub_pd(_mm256_set1_pd(v[3 + q->kz]), q->oz);
        __m256d cz = _mm256_sub_pd(_mm256_set1_pd(v[6 + q->kz]), q->oz);
        __m256d Ax = _mm256_sub_pd(_mm256_sub_pd(_mm256_set1_pd(v[q->kx]), q->ox), _mm256_mul_pd(q->sx, az));
        __m256d Ay = _mm256_sub_pd(_mm256_sub_pd(_mm256_set1_pd(v[q->ky]), q->oy), _mm256_mul_pd(q->sy, az));
        __m256d Bx = _mm256_sub_pd(_mm256_sub_pd(_mm256_set1_pd(v[3 + q->kx]), q->ox), _mm256_mul_pd(q->sx, bz));
        __m256d By = _mm256_sub_pd(_mm256_sub_pd(_mm256_set1_pd(v[3 + q->ky]), q->oy), _mm256_mul_pd(q->sy, bz));
        __m256d Cx = _mm256_sub_pd(_mm256_sub_pd(_mm256_set1_pd(v[6 + q->kx]), q->ox), _mm256_mul_pd(q->sx, cz));
        __m256d Cy = _mm256_sub_pd(_mm256_sub_pd(_mm256_set1_pd(v[6 + q->ky]), q->oy), _mm256_mul_pd(q->sy, cz));
        __m256d u = _mm256_sub_pd(_mm256_mul_pd(Cx, By), _mm256_mul_pd(Cy, Bx));
        __m256d w_ = _mm256_sub_pd(_mm256_mul_pd(Bx, Ay), _mm256_mul_pd(By, Ax));
        __m256d v_ = _mm256_sub_pd(_mm256_mul_pd(Ax, Cy), _mm256_mul_pd(Ay, Cx));
        __m256d inside = _mm256_or_pd(
            _mm256_and_pd(_mm256_and_pd(_mm256_cmp_pd(u, zero, _CMP_GE_OQ), _mm256_cmp_pd(v_, zero, _CMP_GE_OQ)),
                          _mm256_cmp_pd(w_, zero, _CMP_GE_OQ)),
            _mm256_and_pd(_mm256_and_pd(_mm256_cmp_pd(u, zero, _CMP_LE_OQ), _mm256_cmp_pd(v_, zero, _CMP_LE_OQ)),
                          _mm256_cmp_pd(w_, zero, _CMP_LE_OQ)));
        if (!_mm256_movemask_pd(inside)) continue;
        __m256d det = _mm256_add_pd(_mm256_add_pd(u, v_), w_);
        __m256d big_t = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(u, _mm256_mul_pd(q->sz, az)), _mm256_mul_pd(v_, _mm256_mul_pd(q->sz, bz))),
                                      _mm256_mul_pd(w_, _mm256_mul_pd(q->sz, cz)));
        __m256d t = _mm256_add_pd(_mm256_div_pd(big_t, det), zero);
        __m256d ok = _mm256_and_pd(inside, _mm256_cmp_pd(det, zero, _CMP_NEQ_OQ));
        ok = _mm256_and_pd(ok, _mm256_and_pd(_mm256_cmp_pd(t, zero, _CMP_GE_OQ), _mm256_cmp_pd(t, q->t_max, _CMP_LE_OQ)));
        ok = _mm256_and_pd(ok, _mm256_cmp_pd(t, infinity, _CMP_LT_OQ));
        int accepted = _mm256_movemask_pd(ok);
        if (!accepted) continue;
        double lane_t[4], lane_b1[4], lane_b2[4];
        _mm256_storeu_pd(lane_t, t);
        _mm256_storeu_pd(lane_b1, _mm256_add_pd(_mm256_div_pd(v_, det), zero));
        _mm256_storeu_pd(lane_b2, _mm256_add_pd(_mm256_div_pd(w_, det), zero));
        const int64_t id = index[s];
        for (int j = 0; j < 4; j++) {
            if (!(accepted >> j & 1)) continue;
            RcBest *b = &h[j];
            if (b->best >= 0 && !(lane_t[j] < b->t || (lane_t[j] == b->t && id < b->best))) continue;
            b->best = id;
            b->t = lane_t[j];
            b->b1 = lane_b1[j];
            b->b2 = lane_b2[j];
            b->limit = lane_t[j];
        }
    }
}

#define RC_PACKET_STACK STACK /* up to 3 entries a quad step, 1 a pair step: one ray's walk's bound */

/* The packet of four rays (o and d: 3 × 4, lane j of axis a at [4a + j]), as rc_ray sets up each
 * ray, lane by lane the same operations: 1 where all four are rays (finite, a direction, a t_max)
 * that share their dominant axis and the signs of their direction, else 0. */
__attribute__((target("avx2"))) static int rc_packet_rays(const RcTree *tree, const double *o, const double *d, const double *t_max,
                                                          RcPacket *p, RcPacketRays *q)
{
    const __m256d zero = _mm256_setzero_pd(), sign = _mm256_set1_pd(-0.0), one = _mm256_set1_pd(1.0);
    __m256d O[3], D[3], ad[3];
    __m256d limit = _mm256_loadu_pd(t_max), ok = _mm256_cmp_pd(limit, limit, _CMP_ORD_Q), direction = _mm256_setzero_pd();
    for (int a = 0; a < 3; a++) {
        O[a] = _mm256_loadu_pd(o + 4 * a);
        D[a] = _mm256_loadu_pd(d + 4 * a);
        /* finite: x - x is 0 (inf - inf and NaN - NaN are NaN) */
        ok = _mm256_and_pd(ok, _mm256_cmp_pd(_mm256_sub_pd(O[a], O[a]), zero, _CMP_EQ_OQ));
        ok = _mm256_and_pd(ok, _mm256_cmp_pd(_mm256_sub_pd(D[a], D[a]), zero, _CMP_EQ_OQ));
        direction = _mm256_or_pd(direction, _mm256_cmp_pd(D[a], zero, _CMP_NEQ_UQ));
        ad[a] = _mm256_andnot_pd(sign, D[a]);
    }
    if (_mm256_movemask_pd(_mm256_and_pd(ok, direction)) != 15) return 0;
    __m256d over_x = _mm256_cmp_pd(ad[1], ad[0], _CMP_GT_OQ);
    int y = _mm256_movemask_pd(over_x);
    int z = _mm256_movemask_pd(_mm256_cmp_pd(ad[2], _mm256_blendv_pd(ad[0], ad[1], over_x), _CMP_GT_OQ));
    int kz;
    if (z == 15)
        kz = 2;
    else if (z == 0 && (y == 0 || y == 15))
        kz = y ? 1 : 0;
    else
        return 0;
    __m256d inv[3];
    int negative[3];
    for (int a = 0; a < 3; a++) {
        inv[a] = _mm256_div_pd(one, D[a]);
        int below = _mm256_movemask_pd(_mm256_cmp_pd(inv[a], zero, _CMP_LT_OQ));
        if (below != 0 && below != 15) return 0;
        negative[a] = below == 15;
    }
    q->kz = kz;
    q->kx = (kz + 1) % 3;
    q->ky = (kz + 2) % 3;
    q->ox = O[q->kx];
    q->oy = O[q->ky];
    q->oz = O[kz];
    q->sx = _mm256_div_pd(D[q->kx], D[kz]);
    q->sy = _mm256_div_pd(D[q->ky], D[kz]);
    q->sz = inv[kz]; /* 1 / d[kz], the same division */
    q->t_max = limit;
    __m256d reach = _mm256_andnot_pd(sign, O[0]);
    for (int a = 1; a < 3; a++) {
        __m256d f = _mm256_andnot_pd(sign, O[a]);
        reach = _mm256_blendv_pd(reach, f, _mm256_cmp_pd(f, reach, _CMP_GT_OQ));
    }
    reach = _mm256_mul_pd(_mm256_set1_pd(tree->pad), reach);
    for (int a = 0; a < 3; a++) {
        __m256d shift = negative[a] ? _mm256_xor_pd(reach, sign) : reach;
        p->inv[a] = inv[a];
        p->near[a] = negative[a] ? 3 + a : a;
        p->far[a] = negative[a] ? a : 3 + a;
        p->onear[a] = _mm256_add_pd(O[a], shift);
        p->ofar[a] = _mm256_sub_pd(O[a], shift);
    }
    return 1;
}

__attribute__((target("avx2"))) static void rc_walk_packet(const RcTree *tree, const RcPacket *packet, const RcPacketRays *rays,
                                                          RcBest *h)
{
    const float *nodes = tree->nodes, *pairs = tree->pairs, *quads = tree->quads;
    const int depth_max = tree->depth_max;
    const RcPacket p = *packet;
    const RcPacketRays q = *rays;
    double limit[4];
    for (int j = 0; j < 4; j++) limit[j] = h[j].limit;
    __m256d vlimit = _mm256_loadu_pd(limit);
    Py_ssize_t stack[RC_PACKET_STACK];
    __m256d stack_e[RC_PACKET_STACK];
    int stack_mask[RC_PACKET_STACK], stack_depth[RC_PACKET_STACK];
    int top = 0;
    Py_ssize_t n = 0;
    int depth = 0;
    __m256d entry;
    int mask = rc_packet_box(nodes, 1, &p, vlimit, &entry);
    while (mask) {
        int children = depth + 2 <= depth_max ? 4 : depth < depth_max ? 2 : 0;
        if (children) { /* the four grandchildren (two levels at once), or the two children */
            const float *q = children == 4 ? quads + 24 * n : pairs + 12 * n;
            Py_ssize_t first = children == 4 ? 4 * n + 3 : 2 * n + 1;
            Py_ssize_t g[4];
            double gk[4];
            int gm[4];
            __m256d ge[4];
            int found = 0;
            for (int j = 0; j < children; j++) {
                __m256d e;
                int in = (children == 4 ? rc_packet_box(q + j, 4, &p, vlimit, &e) : rc_packet_box(q + j, 2, &p, vlimit, &e)) & mask;
                if (!in) continue;
                double key = rc_packet_key(e, in);
                int at = found++; /* insert by entry, farthest first */
                while (at > 0 && gk[at - 1] < key) {
                    g[at] = g[at - 1];
                    gk[at] = gk[at - 1];
                    gm[at] = gm[at - 1];
                    ge[at] = ge[at - 1];
                    at--;
                }
                g[at] = first + j;
                gk[at] = key;
                gm[at] = in;
                ge[at] = e;
            }
            if (found) {
                for (int j = 0; j < found - 1; j++) {
                    stack[top] = g[j];
                    stack_e[top] = ge[j];
                    stack_mask[top] = gm[j];
                    stack_depth[top] = depth + children / 2;
                    top++;
                }
                n = g[found - 1];
                mask = gm[found - 1];
                depth += children / 2;
                continue;
            }
        } else {
            rc_packet_leaf(tree, &q, n, h);
            for (int j = 0; j < 4; j++) limit[j] = h[j].limit;
            vlimit = _mm256_loadu_pd(limit);
        }
        /* the next box on the stack that some ray of it still reaches */
        mask = 0;
        while (top > 0) {
            top--;
            int in = stack_mask[top] & _mm256_movemask_pd(_mm256_cmp_pd(stack_e[top], vlimit, _CMP_LE_OQ));
            if (!in) continue;
            n = stack[top];
            depth = stack_depth[top];
            mask = in;
            break;
        }
    }
}
#endif

static inline void rc_answer(const RcBest *h, double *t, double *b1, double *b2)
{
    *t = h->best >= 0 ? h->t : INFINITY;
    *b1 = h->b1;
    *b2 = h->b2;
}

int64_t raycast_one(const RcTree *tree, const double *o, const double *d, double t_max, double *t, double *b1, double *b2)
{
    RcBest h;
    Ray r;
    rc_best_init(&h, t_max);
    if (rc_ray(tree, o, d, t_max, &r)) {
#if defined(RC_WIDE)
        if (tree->wide)
            rc_walk_wide(tree, &r, t_max, &h);
        else
#endif
            rc_walk_base(tree, &r, t_max, &h);
    }
    rc_answer(&h, t, b1, b2);
    return h.best;
}

void raycast_four(const RcTree *tree, const double *o, const double *d, const double *t_max, int64_t *hit, double *t, double *b1,
                  double *b2)
{
#if defined(RC_WIDE)
    if (tree->wide) {
        RcPacket p;
        RcPacketRays q;
        if (rc_packet_rays(tree, o, d, t_max, &p, &q)) {
            RcBest h[4];
            for (int j = 0; j < 4; j++) rc_best_init(&h[j], t_max[j]);
            rc_walk_packet(tree, &p, &q, h);
            for (int j = 0; j < 4; j++) {
                rc_answer(&h[j], t + j, b1 + j, b2 + j);
                hit[j] = h[j].best;
            }
            return;
        }
    }
#endif
    for (int j = 0; j < 4; j++) {
        const double oj[3] = {o[j], o[4 + j], o[8 + j]}, dj[3] = {d[j], d[4 + j], d[8 + j]};
        hit[j] = raycast_one(tree, oj, dj, t_max[j], t + j, b1 + j, b2 + j);
    }
}

/* Rays [start, stop) of the arrays, four at a time where they can go together. */
static void rc_range(const RcTree *tree, const double *O, const double *D, const double *TM, int64_t *hit, double *t, double *b1,
                     double *b2, Py_ssize_t start, Py_ssize_t stop)
{
    Py_ssize_t i = start;
    for (; i + 4 <= stop; i += 4) {
        double o[12], d[12];
        for (int j = 0; j < 4; j++)
            for (int a = 0; a < 3; a++) {
                o[4 * a + j] = O[3 * (i + j) + a];
                d[4 * a + j] = D[3 * (i + j) + a];
            }
        raycast_four(tree, o, d, TM + i, hit + i, t + i, b1 + i, b2 + i);
    }
    for (; i < stop; i++) hit[i] = raycast_one(tree, O + 3 * i, D + 3 * i, TM[i], t + i, b1 + i, b2 + i);
}

PyObject *raycast(PyObject *self, PyObject *args)
{
    enum { NODES, PAIRS, QUADS, TRIANGLES, INDEX, ORIGINS, DIRECTIONS, T_MAX, HIT, HIT_T, HIT_B1, HIT_B2, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t leaves, start, stop;
    double pad;
    int wide = 1;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*ny*y*y*dw*w*w*w*nn|p", &view[NODES], &view[PAIRS], &view[QUADS], &view[TRIANGLES],
                          &view[INDEX], &leaves, &view[ORIGINS], &view[DIRECTIONS], &view[T_MAX], &pad, &view[HIT], &view[HIT_T],
                          &view[HIT_B1], &view[HIT_B2], &start, &stop, &wide))
        return NULL;
    PyObject *result = NULL;
    const char *caller = "_native.raycast";
    RcTree tree;
    Py_ssize_t k = view[T_MAX].len / (Py_ssize_t)sizeof(double);
    if (!raycast_tree(&tree, caller, &view[NODES], &view[PAIRS], &view[QUADS], &view[TRIANGLES], &view[INDEX], leaves, pad,
                      wide) ||
        !check_length_of(caller, &view[ORIGINS], 3 * k, sizeof(double), "origins") ||
        !check_length_of(caller, &view[DIRECTIONS], 3 * k, sizeof(double), "directions") ||
        !check_length_of(caller, &view[T_MAX], k, sizeof(double), "t_max") ||
        !check_length_of(caller, &view[HIT], k, sizeof(int64_t), "triangle") ||
        !check_length_of(caller, &view[HIT_T], k, sizeof(double), "t") ||
        !check_length_of(caller, &view[HIT_B1], k, sizeof(double), "b1") ||
        !check_length_of(caller, &view[HIT_B2], k, sizeof(double), "b2"))
        goto done;
    if (!check_range(caller, "ray", start, stop, k)) goto done;
    const double *O = view[ORIGINS].buf, *D = view[DIRECTIONS].buf, *TM = view[T_MAX].buf;
    int64_t *hit = view[HIT].buf;
    double *out_t = view[HIT_T].buf, *out_b1 = view[HIT_B1].buf, *out_b2 = view[HIT_B2].buf;

    Py_BEGIN_ALLOW_THREADS
    rc_range(&tree, O, D, TM, hit, out_t, out_b1, out_b2, start, stop);
    Py_END_ALLOW_THREADS

    result = Py_None;
    Py_INCREF(result);
done:
    release_views(view, VIEWS);
    return result;
}

/* The order of (value on the axis, triangle) pairs that decides every split: by the corner sum on
 * the axis, then by the triangle, so no two differ and the split is one set. */
static inline int rc_less(const double *sums, int axis, int64_t x, int64_t y)
{
    double a = sums[3 * x + axis], b = sums[3 * y + axis];
    return a < b || (a == b && x < y);
}

static inline void rc_swap(int64_t *p, Py_ssize_t i, Py_ssize_t j)
{
    int64_t t = p[i];
    p[i] = p[j];
    p[j] = t;
}

/* Rearrange p[lo, hi) so that p[lo, kth) holds its kth - lo smallest (quickselect, median of three). */
static void rc_select(const double *sums, int axis, int64_t *p, Py_ssize_t lo, Py_ssize_t hi, Py_ssize_t kth)
{
    while (lo < kth && kth < hi) {
        Py_ssize_t mid = lo + (hi - lo) / 2, last = hi - 1;
        if (rc_less(sums, axis, p[mid], p[lo])) rc_swap(p, mid, lo);
        if (rc_less(sums, axis, p[last], p[lo])) rc_swap(p, last, lo);
        if (rc_less(sums, axis, p[mid], p[last])) rc_swap(p, mid, last); /* the median of the three at last */
        int64_t pivot = p[last];
        Py_ssize_t store = lo;
        for (Py_ssize_t i = lo; i < last; i++)
            if (rc_less(sums, axis, p[i], pivot)) rc_swap(p, i, store++);
        rc_swap(p, store, last);
        if (store < kth)
            lo = store + 1;
        else
            hi = store;
    }
}

/* The node over leaves [first, first + count): the axis of the largest extent of its triangles'
 * corner sums (the first of equal ones), the left half of its leaves' triangles the smallest on
 * it; a leaf's triangles in ascending order. */
static void rc_split(const double *sums, int64_t *p, Py_ssize_t kept, Py_ssize_t leaves, Py_ssize_t first, Py_ssize_t count,
                     int whole)
{
    Py_ssize_t s = first * kept / leaves, e = (first + count) * kept / leaves;
    if (count == 1) {
        for (Py_ssize_t i = s + 1; i < e; i++)
            for (Py_ssize_t j = i; j > s && p[j] < p[j - 1]; j--) rc_swap(p, j, j - 1);
        return;
    }
    double lo[3], hi[3];
    for (int a = 0; a < 3; a++) lo[a] = hi[a] = sums[3 * p[s] + a];
    for (Py_ssize_t i = s + 1; i < e; i++)
        for (int a = 0; a < 3; a++) {
            double v = sums[3 * p[i] + a];
            if (v < lo[a]) lo[a] = v;
            if (v > hi[a]) hi[a] = v;
        }
    double extent[3] = {hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]};
    int axis = 0;
    if (extent[1] > extent[axis]) axis = 1;
    if (extent[2] > extent[axis]) axis = 2;
    Py_ssize_t half = count / 2;
    rc_select(sums, axis, p, s, e, (first + half) * kept / leaves);
    if (!whole) return;
    rc_split(sums, p, kept, leaves, first, half, 1);
    rc_split(sums, p, kept, leaves, first + half, half, 1);
}

PyObject *raycast_partition(PyObject *self, PyObject *args)
{
    enum { SUMS, PERM, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t leaves, first, count;
    int whole;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*nw*nnp", &view[SUMS], &leaves, &view[PERM], &first, &count, &whole)) return NULL;
    PyObject *result = NULL;
    const char *caller = "_native.raycast_partition";
    Py_ssize_t kept = view[SUMS].len / (3 * (Py_ssize_t)sizeof(double));
    if (!check_length_of(caller, &view[SUMS], 3 * kept, sizeof(double), "sums") ||
        !check_length_of(caller, &view[PERM], kept, sizeof(int64_t), "perm"))
        goto done;
    if (leaves < 1 || leaves > ((Py_ssize_t)1 << 31) || (leaves & (leaves - 1)) != 0 || kept > ((Py_ssize_t)1 << 31) ||
        (kept < leaves && !(kept == 0 && leaves == 1))) {
        PyErr_SetString(PyExc_ValueError, "_native.raycast_partition: leaves must be a power of two, at most the triangles");
        goto done;
    }
    /* a node: a run of leaves of a power-of-two length starting at a multiple of it */
    if (count < 1 || (count & (count - 1)) != 0 || first < 0 || first % count != 0 || first + count > leaves) {
        PyErr_SetString(PyExc_ValueError, "_native.raycast_partition: not a node of the tree");
        goto done;
    }
    const int64_t *check = view[PERM].buf;
    Py_ssize_t s = first * kept / leaves, e = (first + count) * kept / leaves;
    for (Py_ssize_t i = s; i < e; i++)
        if (check[i] < 0 || check[i] >= kept) {
            PyErr_SetString(PyExc_IndexError, "_native.raycast_partition: the order holds a triangle outside the sums");
            goto done;
        }
    const double *sums = view[SUMS].buf;
    int64_t *p = view[PERM].buf;
    Py_BEGIN_ALLOW_THREADS
    if (kept) rc_split(sums, p, kept, leaves, first, count, whole);
    Py_END_ALLOW_THREADS
    result = Py_None;
    Py_INCREF(result);
done:
    release_views(view, VIEWS);
    return result;
}
