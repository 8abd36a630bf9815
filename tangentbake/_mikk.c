/*
 * MikkTSpace's groups and their frames, fan by fan (tangents/mikktspace.py's fan_frames, its
 * numpy twin, compiled; tangents/native.py drives these functions).
 *
 * A group is a set of corners around one welded vertex joined across shared edges of triangles of
 * one orientation, so every group lies in the fan of one welded vertex: the corners whose welded
 * index is that vertex. Where no triangle "groups with anything" (no triangle takes its
 * orientation from the groups that reach it), a fan's groups depend on that fan alone, and fans
 * can be worked on in any order, in threads over ranges of welded vertices, with the same result
 * for any number of threads.
 *
 * mikk_fan_index: the corners sorted by welded index (a stable counting sort: each fan's corners
 *   in corner order, that is in triangle order, as every active triangle has at most one corner
 *   in a fan: two corners with one welded index have equal positions, a degenerate triangle).
 * mikk_fan_roots: in each fan, the edge pairing of mikktspace.adjacency seen from the fan's vertex
 *   v: the k-th corner whose edge leaves v toward a (in triangle order) is glued to the k-th
 *   corner whose edge comes from a into v (whichever of v and a is smaller: the k-th forward entry
 *   of an edge pairs with its k-th backward one); a glued pair of corners is linked when both
 *   triangles have the same orientation (+1 or -1; 0 is no active triangle). Union-find inside the
 *   fan, each set's root its smallest corner.
 * mikk_fan_labels: the sets numbered by their smallest corner, over every corner (what
 *   scipy.sparse.csgraph.connected_components and _tangents.c's components number).
 * mikk_corner_weights: each corner's weight, the angle between its edges projected on its
 *   normal's plane, over ranges of triangles (sixteen corners at a time with AVX2).
 * mikk_fan_frames: per group, the sum over its corners of the triangle's unit tangent direction
 *   projected on the corner's normal plane, times the corner's weight (found there, block of fans
 *   by block of fans, the same values as mikk_corner_weights'; mikktspace.group_sums: per
 *   corner slot, in triangle order, the three slot sums added in slot order), made unit,
 *   orthogonalized once against the normal of its last corner, and made unit again
 *   (mikktspace._group_frames), with the flag of a sum that vanished.
 * mikk_fan_vertex_frames: the usual mesh's roots and frames at once (no group numbers over the
 *   mesh: a set is known by its root), the frames finished four at a time with AVX2 across the
 *   fans of a block, each vertex taking its set's frame; where a vertex would need a split, a
 *   triangle has no orientation or a sum vanished, it says so and the passes above run.
 *
 * The arithmetic is the numpy version's, term by term, and the module is compiled without
 * floating-point contraction; the angles are det_acos (_native.h), fpmath.acos's twin. FLT_MIN,
 * the vanishing length and the atan table arrive as arguments. The GIL is released while a
 * function runs; every index read is checked.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "_native.h"

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#define MIKK_WIDE 1
#endif

#define SMALL_FAN 32 /* fans up to this many corners are paired by direct search, larger ones sorted */

/*
 * mikk_fan_index(faces, welded, start, order) -> the largest fan's size
 *
 * faces (3m,) i64 vertex indices in [0, n), welded (n,) i64 each vertex's welded index in
 * [0, n); start (n + 1,) i64 and order (3m,) i32 are filled: fan v's corners (those whose
 * vertex has welded index v) are order[start[v]:start[v + 1]], ascending. 3m < 2^31.
 */
PyObject *mikk_fan_index(PyObject *self, PyObject *args)
{
    enum { FACES, WELDED, START, ORDER, VIEWS };
    Py_buffer view[VIEWS];
    if (!PyArg_ParseTuple(args, "y*y*w*w*", &view[FACES], &view[WELDED], &view[START], &view[ORDER]))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t corners = view[FACES].len / (Py_ssize_t)sizeof(int64_t), n = view[WELDED].len / (Py_ssize_t)sizeof(int64_t);
    const char *name = "mikk_fan_index";
    if (!rc_length(name, &view[FACES], corners, sizeof(int64_t), "faces") ||
        !rc_length(name, &view[WELDED], n, sizeof(int64_t), "welded") ||
        !rc_length(name, &view[START], n + 1, sizeof(int64_t), "start") ||
        !rc_length(name, &view[ORDER], corners, sizeof(int32_t), "order"))
        goto done;
    if (corners > INT32_MAX) {
        PyErr_SetString(PyExc_ValueError, "mikk_fan_index: more corners than a 32-bit index holds");
        goto done;
    }
    const int64_t *F = view[FACES].buf, *welded = view[WELDED].buf;
    int64_t *start = view[START].buf;
    int32_t *order = view[ORDER].buf;
    Py_ssize_t bad = -1;
    int64_t largest = 0;

    Py_BEGIN_ALLOW_THREADS
    memset(start, 0, ((size_t)n + 1) * sizeof(int64_t));
    for (Py_ssize_t c = 0; c < corners; c++) {
        int64_t vertex = F[c], v = vertex >= 0 && vertex < n ? welded[vertex] : -1;
        if (v < 0 || v >= n) {
            bad = c;
            break;
        }
        start[v + 1]++;
    }
    if (bad < 0) {
        for (Py_ssize_t v = 0; v < n; v++) {
            if (start[v + 1] > largest) largest = start[v + 1];
            start[v + 1] += start[v];
        }
        /* start[v] is the next free slot of fan v, then the end of fan v: shift back after (the
         * first pass checked every index read here) */
        for (Py_ssize_t c = 0; c < corners; c++) order[start[welded[F[c]]]++] = (int32_t)c;
        for (Py_ssize_t v = n; v > 0; v--) start[v] = start[v - 1];
        start[0] = 0;
    }
    Py_END_ALLOW_THREADS

    if (bad >= 0) {
        PyErr_Format(PyExc_IndexError, "mikk_fan_index: triangle %zd has a vertex or welded index outside [0, %zd)", bad / 3, n);
        goto done;
    }
    result = PyLong_FromLongLong(largest);
done:
    release_views(view, VIEWS);
    return result;
}

/* A fan corner as the pairing of a large fan sorts it: the other end of its edge, whether the
 * edge leaves the fan's vertex (0) or comes into it (1), and its place in the fan. */
typedef struct {
    int64_t other;
    int64_t incoming;
    int64_t place;
} FanEdge;

static int fan_edge_compare(const void *x, const void *y)
{
    const FanEdge *a = x, *b = y;
    if (a->other != b->other) return a->other < b->other ? -1 : 1;
    if (a->incoming != b->incoming) return a->incoming < b->incoming ? -1 : 1;
    return (a->place > b->place) - (a->place < b->place);
}

static int64_t fan_find(int64_t *parent, int64_t x)
{
    while (parent[x] != x) {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    return x;
}

static void fan_union(int64_t *parent, int64_t a, int64_t b)
{
    a = fan_find(parent, a);
    b = fan_find(parent, b);
    if (a < b) parent[b] = a;
    else if (b < a) parent[a] = b;
}

/* A fan's edge pairing (mikk_fan_roots): partner[j] (prefilled with -1) gets the fan place of the
 * corner glued to corner j's outgoing edge, from out[j] / in[j], the other ends of the edges
 * leaving and entering the fan's vertex (-1 for an inactive corner); edges holds 2 size entries. */
static void fan_pair(int64_t size, const int64_t *out, const int64_t *in, int64_t *partner, FanEdge *edges)
{
    if (size <= SMALL_FAN) {
        for (int64_t j = 0; j < size; j++) {
            if (out[j] < 0) continue;
            int64_t rank = 0;
            for (int64_t e = 0; e < j; e++) rank += out[e] == out[j];
            for (int64_t e = 0; e < size; e++)
                if (in[e] == out[j] && rank-- == 0) {
                    partner[j] = e;
                    break;
                }
        }
        return;
    }
    /* both ends of every active corner's edges, sorted by (other end, incoming, place): in each run
     * of one other end, the outgoing corners come first, then the incoming ones, each in place
     * order, and the k-th of the first pairs with the k-th of the second */
    int64_t count = 0;
    for (int64_t j = 0; j < size; j++) {
        if (out[j] < 0) continue;
        edges[count++] = (FanEdge){out[j], 0, j};
        edges[count++] = (FanEdge){in[j], 1, j};
    }
    qsort(edges, (size_t)count, sizeof(FanEdge), fan_edge_compare);
    for (int64_t a = 0; a < count;) {
        int64_t run = a, leaving = 0;
        while (run < count && edges[run].other == edges[a].other) leaving += !edges[run++].incoming;
        for (int64_t r = 0; r < leaving && leaving + r < run - a; r++) partner[edges[a + r].place] = edges[a + leaving + r].place;
        a = run;
    }
}

/* The vertices of corner c (of triangle c / 3): its own, then those of the corners after and
 * before it in the triangle. */
static inline void corner_vertices(const int64_t *F, int64_t c, int64_t v[3])
{
    int64_t f = c / 3, k = c % 3;
    v[0] = F[c];
    v[1] = F[3 * f + (k + 1) % 3];
    v[2] = F[3 * f + (k + 2) % 3];
}

/* Whether the count indices at v all lie in [0, n). */
static inline int all_below(const int64_t *v, int count, Py_ssize_t n)
{
    for (int i = 0; i < count; i++)
        if (v[i] < 0 || v[i] >= n) return 0;
    return 1;
}

/* 1, or 0 with a ValueError naming `caller`, unless the fans [v_lo, v_hi) are among n_keys and
 * the largest fan has at most every corner. */
static int fan_range_fits(const char *caller, Py_ssize_t n_keys, Py_ssize_t v_lo, Py_ssize_t v_hi, Py_ssize_t largest,
                          Py_ssize_t corners)
{
    if (n_keys < 0 || v_lo < 0 || v_hi > n_keys || v_lo > v_hi || largest < 0 || largest > corners) {
        PyErr_Format(PyExc_ValueError, "%s: fan range out of bounds", caller);
        return 0;
    }
    return 1;
}

/* Fan v's corners (mikk_fan_index's order from start[v], *size of them), or NULL if start does
 * not fit fans of at most largest of the corners. */
static inline const int32_t *fan_corners(const int64_t *start, const int32_t *order, Py_ssize_t v, Py_ssize_t largest,
                                         Py_ssize_t corners, int64_t *begin, int64_t *size)
{
    *begin = start[v];
    *size = start[v + 1] - *begin;
    if (*begin < 0 || *size < 0 || *size > largest || *begin + *size > corners) return NULL;
    return order + *begin;
}

/*
 * mikk_fan_roots(faces, welded, orient, start, order, v_lo, v_hi, largest, root)
 *
 * For the fans of welded vertices [v_lo, v_hi): root (3m,) i32 gets each corner's set's smallest
 * corner. faces, welded,
 * start and order as mikk_fan_index has them; orient (m,) i8:
 * +1 / -1 the orientation of an active triangle, 0 for a triangle without edges (degenerate);
 * largest the largest fan (mikk_fan_index's result).
 */
PyObject *mikk_fan_roots(PyObject *self, PyObject *args)
{
    enum { FACES, WELDED, ORIENT, START, ORDER, ROOT, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t v_lo, v_hi, largest;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*nnnw*", &view[FACES], &view[WELDED], &view[ORIENT], &view[START], &view[ORDER],
                          &v_lo, &v_hi, &largest, &view[ROOT]))
        return NULL;
    PyObject *result = NULL;
    int64_t *scratch = NULL;
    FanEdge *edges = NULL;
    Py_ssize_t m = view[FACES].len / (3 * (Py_ssize_t)sizeof(int64_t)), corners = 3 * m;
    Py_ssize_t n = view[WELDED].len / (Py_ssize_t)sizeof(int64_t), n_keys = n;
    const char *name = "mikk_fan_roots";
    if (!rc_length(name, &view[FACES], corners, sizeof(int64_t), "faces") ||
        !rc_length(name, &view[WELDED], n, sizeof(int64_t), "welded") ||
        !rc_length(name, &view[START], n + 1, sizeof(int64_t), "start") || !rc_length(name, &view[ORIENT], m, 1, "orient") ||
        !rc_length(name, &view[ORDER], corners, sizeof(int32_t), "order") ||
        !rc_length(name, &view[ROOT], corners, sizeof(int32_t), "root"))
        goto done;
    if (!fan_range_fits(name, n_keys, v_lo, v_hi, largest, corners)) goto done;
    size_t d = (size_t)(largest > 0 ? largest : 1);
    scratch = PyMem_RawMalloc(4 * d * sizeof(int64_t));
    edges = PyMem_RawMalloc(2 * d * sizeof(FanEdge));
    if (scratch == NULL || edges == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    const int64_t *F = view[FACES].buf, *welded = view[WELDED].buf, *start = view[START].buf;
    const int32_t *order = view[ORDER].buf;
    const int8_t *orient = view[ORIENT].buf;
    int32_t *root = view[ROOT].buf;
    int64_t *parent = scratch, *out = scratch + d, *in = scratch + 2 * d, *partner = scratch + 3 * d;
    int bad = 0;

    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t v = v_lo; v < v_hi && !bad; v++) {
        int64_t begin, size;
        const int32_t *fan = fan_corners(start, order, v, largest, corners, &begin, &size);
        if (fan == NULL) {
            bad = 1;
            break;
        }
        for (int64_t j = 0; j < size; j++) {
            int64_t c = fan[j];
            if (c < 0 || c >= corners) {
                bad = 1;
                break;
            }
            int64_t f = c / 3, vertex[3];
            corner_vertices(F, c, vertex);
            if (!all_below(vertex + 1, 2, n)) { /* the next and the previous corner's */
                bad = 2;
                break;
            }
            parent[j] = j;
            partner[j] = -1;
            /* an inactive corner leaves no edge and takes none: other ends of -1 match nothing */
            out[j] = orient[f] ? welded[vertex[1]] : -1;
            in[j] = orient[f] ? welded[vertex[2]] : -1;
        }
        if (bad) break;
        fan_pair(size, out, in, partner, edges);
        for (int64_t j = 0; j < size; j++) {
            int64_t e = partner[j];
            if (e >= 0 && orient[fan[j] / 3] == orient[fan[e] / 3]) fan_union(parent, j, e);
        }
        for (int64_t j = 0; j < size; j++) {
            int64_t r = fan_find(parent, j);
            root[fan[j]] = fan[r];
        }
    }
    Py_END_ALLOW_THREADS

    if (bad) {
        PyErr_SetString(bad == 2 ? PyExc_IndexError : PyExc_ValueError,
                        bad == 2 ? "mikk_fan_roots: a triangle has a vertex index outside the welded indices"
                                 : "mikk_fan_roots: the fan index does not fit the corners");
        goto done;
    }
    result = Py_None;
    Py_INCREF(result);
done:
    PyMem_RawFree(scratch);
    PyMem_RawFree(edges);
    release_views(view, VIEWS);
    return result;
}

/*
 * mikk_fan_labels(root) -> the number of sets
 *
 * root (3m,) i32 (fewer than 2^31 corners), each corner's set's smallest corner (mikk_fan_roots), becomes in place each
 * corner's set number, the sets numbered in the order of their smallest corners.
 */
PyObject *mikk_fan_labels(PyObject *self, PyObject *args)
{
    enum { ROOT, VIEWS };
    Py_buffer view[VIEWS];
    if (!PyArg_ParseTuple(args, "w*", &view[ROOT]))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t corners = view[ROOT].len / (Py_ssize_t)sizeof(int32_t);
    if (!rc_length("mikk_fan_labels", &view[ROOT], corners, sizeof(int32_t), "root"))
        goto done;
    if (corners > INT32_MAX) {
        PyErr_SetString(PyExc_ValueError, "mikk_fan_labels: more corners than a 32-bit index holds");
        goto done;
    }
    int32_t *label = view[ROOT].buf;
    Py_ssize_t bad = -1, count = 0;

    Py_BEGIN_ALLOW_THREADS
    /* a root is its own set's smallest corner, so every other corner's root comes before it and
     * is already numbered */
    for (Py_ssize_t c = 0; c < corners; c++) {
        int32_t r = label[c];
        if (r < 0 || r > c) {
            bad = c;
            break;
        }
        label[c] = r == c ? (int32_t)count++ : label[r];
    }
    Py_END_ALLOW_THREADS

    if (bad >= 0) {
        PyErr_Format(PyExc_ValueError, "mikk_fan_labels: corner %zd has a root after it", bad);
        goto done;
    }
    result = PyLong_FromSsize_t(count);
done:
    release_views(view, VIEWS);
    return result;
}

/* mikktspace._unit_if_nonzero on one vector: divided by its length where that is above flt_min. */
static void unit_if_nonzero(double *v, double flt_min)
{
    double length = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    double by = length > flt_min ? length : 1.0;
    v[0] /= by;
    v[1] /= by;
    v[2] /= by;
}

/* mikktspace._group_frames for one group: its sum s made unit, orthogonalized once against the
 * group's normal nv, then the flag of a vanished sum and the frame made unit. */
static uint8_t finish_group(double *s, const double *nv, double flt_min, double vanished)
{
    unit_if_nonzero(s, flt_min);
    double along = nv[0] * s[0] + nv[1] * s[1] + nv[2] * s[2];
    s[0] -= nv[0] * along;
    s[1] -= nv[1] * along;
    s[2] -= nv[2] * along;
    uint8_t zero = !(sqrt(s[0] * s[0] + s[1] * s[1] + s[2] * s[2]) > vanished);
    unit_if_nonzero(s, flt_min);
    return zero;
}

/* The weight of a corner of vertices v (corner_vertices): the angle between the edges to the
 * previous and the next corner, each projected on the corner's normal plane and made unit
 * (mikktspace.group_sums). */
static double corner_weight(const double *P, const double *N, const int64_t v[3], double flt_min, const AtanTable *atan_table)
{
    const double *ph = P + 3 * v[0], *pn = P + 3 * v[1], *pp = P + 3 * v[2], *nv = N + 3 * v[0];
    double e_previous[3] = {pp[0] - ph[0], pp[1] - ph[1], pp[2] - ph[2]};
    double e_next[3] = {pn[0] - ph[0], pn[1] - ph[1], pn[2] - ph[2]};
    double v1[3], v2[3];
    project_unit(e_previous, nv, flt_min, v1);
    project_unit(e_next, nv, flt_min, v2);
    double c = v1[0] * v2[0] + v1[1] * v2[1] + v1[2] * v2[2];
    /* NaN stays NaN, as np.clip */
    return det_acos(atan_table, c < -1.0 ? -1.0 : (c > 1.0 ? 1.0 : c));
}

#ifdef MIKK_WIDE
/* Four corner weights at once: corner_weight's operations lane by lane (IEEE additions,
 * multiplications, divisions and square roots round each lane exactly as the scalar ones, and
 * no lane's result depends on another's), so the same bits. */
__attribute__((target("avx2"), always_inline)) static inline __m256d wide_project_dot(const __m256d e1[3], const __m256d e2[3], const __m256d n[3],
                                                                 __m256d flt_min)
{
    __m256d one = _mm256_set1_pd(1.0), out1[3], out2[3];
    const __m256d *e[2] = {e1, e2};
    __m256d *o[2] = {out1, out2};
    for (int s = 0; s < 2; s++) {
        const __m256d *v = e[s];
        __m256d along = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(v[0], n[0]), _mm256_mul_pd(v[1], n[1])), _mm256_mul_pd(v[2], n[2]));
        __m256d x = _mm256_sub_pd(v[0], _mm256_mul_pd(n[0], along));
        __m256d y = _mm256_sub_pd(v[1], _mm256_mul_pd(n[1], along));
        __m256d z = _mm256_sub_pd(v[2], _mm256_mul_pd(n[2], along));
        __m256d length = _mm256_sqrt_pd(_mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(x, x), _mm256_mul_pd(y, y)), _mm256_mul_pd(z, z)));
        __m256d by = _mm256_blendv_pd(one, length, _mm256_cmp_pd(length, flt_min, _CMP_GT_OQ));
        __m256d scale = _mm256_div_pd(one, by);
        o[s][0] = _mm256_mul_pd(x, scale);
        o[s][1] = _mm256_mul_pd(y, scale);
        o[s][2] = _mm256_mul_pd(z, scale);
    }
    return _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(out1[0], out2[0]), _mm256_mul_pd(out1[1], out2[1])),
                         _mm256_mul_pd(out1[2], out2[2]));
}

/* det_acos (_native.h) on WIDE_GROUPS groups of four lanes, x[g] clipped to [-1, 1] or NaN:
 * wide_atan2 of sqrt((1 - x)(1 + x)) and x, into out[g]. */
__attribute__((target("avx2"), always_inline)) static inline void wide_acos(const AtanTable *a, const __m256d *x, __m256d *out)
{
    __m256d one = _mm256_set1_pd(1.0), y[WIDE_GROUPS];
    for (int g = 0; g < WIDE_GROUPS; g++) y[g] = _mm256_sqrt_pd(_mm256_mul_pd(_mm256_sub_pd(one, x[g]), _mm256_add_pd(one, x[g])));
    wide_atan2(a, y, x, out);
}

/* The corners cs[0 .. 4 * WIDE_GROUPS): their weights into W, or 0 if an index is outside [0, n).
 * With T (tangent_dir, (m, 3)), W gets each corner's term of its group's sum instead (corner_term):
 * its three components at W[i], W[stride + i] and W[2 stride + i]. */
__attribute__((target("avx2"))) static int wide_weights(const double *P, const double *N, const int64_t *F, Py_ssize_t n,
                                                      const int64_t *cs, double flt_min, const AtanTable *atan_table, double *W,
                                                      const double *T, int64_t stride)
{
    __m256d cosine[WIDE_GROUPS], normal[WIDE_GROUPS][3];
    const double *th[WIDE_GROUPS][4];
    for (int g = 0; g < WIDE_GROUPS; g++) {
        const double *ph[4], *pn[4], *pp[4], *nh[4];
        for (int lane = 0; lane < 4; lane++) {
            int64_t vertex[3], c = cs[4 * g + lane];
            corner_vertices(F, c, vertex);
            if (!all_below(vertex, 3, n)) return 0;
            ph[lane] = P + 3 * vertex[0];
            pn[lane] = P + 3 * vertex[1];
            pp[lane] = P + 3 * vertex[2];
            nh[lane] = N + 3 * vertex[0];
            th[g][lane] = T ? T + 3 * (c / 3) : NULL;
        }
        __m256d v1[3], v2[3], *n3 = normal[g];
        for (int axis = 0; axis < 3; axis++) {
            __m256d h = _mm256_set_pd(ph[3][axis], ph[2][axis], ph[1][axis], ph[0][axis]);
            v1[axis] = _mm256_sub_pd(_mm256_set_pd(pp[3][axis], pp[2][axis], pp[1][axis], pp[0][axis]), h);
            v2[axis] = _mm256_sub_pd(_mm256_set_pd(pn[3][axis], pn[2][axis], pn[1][axis], pn[0][axis]), h);
            n3[axis] = _mm256_set_pd(nh[3][axis], nh[2][axis], nh[1][axis], nh[0][axis]);
        }
        cosine[g] = wide_project_dot(v1, v2, n3, _mm256_set1_pd(flt_min));
    }
    /* clip to [-1, 1], NaN staying NaN */
    __m256d minus = _mm256_set1_pd(-1.0), plus = _mm256_set1_pd(1.0);
    for (int g = 0; g < WIDE_GROUPS; g++) {
        __m256d c = _mm256_blendv_pd(cosine[g], minus, _mm256_cmp_pd(cosine[g], minus, _CMP_LT_OQ));
        cosine[g] = _mm256_blendv_pd(c, plus, _mm256_cmp_pd(c, plus, _CMP_GT_OQ));
    }
    __m256d angle[WIDE_GROUPS];
    wide_acos(atan_table, cosine, angle);
    if (T == NULL) {
        for (int g = 0; g < WIDE_GROUPS; g++) _mm256_storeu_pd(W + 4 * g, angle[g]);
        return 1;
    }
    /* project_unit of the triangle's tangent direction on the corner's normal plane, times the
     * weight: add_corner_term's product, lane by lane */
    __m256d one = _mm256_set1_pd(1.0), tiny = _mm256_set1_pd(flt_min);
    for (int g = 0; g < WIDE_GROUPS; g++) {
        const __m256d *nv = normal[g];
        __m256d v[3];
        for (int axis = 0; axis < 3; axis++)
            v[axis] = _mm256_set_pd(th[g][3][axis], th[g][2][axis], th[g][1][axis], th[g][0][axis]);
        __m256d along = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(v[0], nv[0]), _mm256_mul_pd(v[1], nv[1])), _mm256_mul_pd(v[2], nv[2]));
        __m256d x = _mm256_sub_pd(v[0], _mm256_mul_pd(nv[0], along));
        __m256d y = _mm256_sub_pd(v[1], _mm256_mul_pd(nv[1], along));
        __m256d z = _mm256_sub_pd(v[2], _mm256_mul_pd(nv[2], along));
        __m256d length = _mm256_sqrt_pd(_mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(x, x), _mm256_mul_pd(y, y)), _mm256_mul_pd(z, z)));
        __m256d scale = _mm256_div_pd(one, _mm256_blendv_pd(one, length, _mm256_cmp_pd(length, tiny, _CMP_GT_OQ)));
        _mm256_storeu_pd(W + 4 * g, _mm256_mul_pd(angle[g], _mm256_mul_pd(x, scale)));
        _mm256_storeu_pd(W + stride + 4 * g, _mm256_mul_pd(angle[g], _mm256_mul_pd(y, scale)));
        _mm256_storeu_pd(W + 2 * stride + 4 * g, _mm256_mul_pd(angle[g], _mm256_mul_pd(z, scale)));
    }
    return 1;
}
#endif

/*
 * mikk_corner_weights(positions, normals, faces, start, stop, weights, flt_min, wide, atan_table)
 *
 * weights (3m,) f64 gets the weight of every corner 3f + k of the triangles [start, stop)
 * (corner_weight); wide: sixteen corners at a time where the CPU has AVX2 (wide_weights, the same bits).
 */
PyObject *mikk_corner_weights(PyObject *self, PyObject *args)
{
    enum { POSITIONS, NORMALS, FACES, WEIGHTS, ATAN_TABLE, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t start, stop;
    double flt_min;
    int wide;
    AtanTable atan_table;
    if (!PyArg_ParseTuple(args, "y*y*y*nnw*dpy*", &view[POSITIONS], &view[NORMALS], &view[FACES], &start, &stop, &view[WEIGHTS],
                          &flt_min, &wide, &view[ATAN_TABLE]))
        return NULL;
    PyObject *result = NULL;
    if (!read_atan_table(&view[ATAN_TABLE], &atan_table)) goto done;
    Py_ssize_t n = view[POSITIONS].len / (3 * (Py_ssize_t)sizeof(double));
    Py_ssize_t m = view[FACES].len / (3 * (Py_ssize_t)sizeof(int64_t));
    const char *name = "mikk_corner_weights";
    if (!rc_length(name, &view[POSITIONS], 3 * n, sizeof(double), "positions") ||
        !rc_length(name, &view[NORMALS], 3 * n, sizeof(double), "normals") ||
        !rc_length(name, &view[FACES], 3 * m, sizeof(int64_t), "faces") ||
        !rc_length(name, &view[WEIGHTS], 3 * m, sizeof(double), "weights"))
        goto done;
    if (!check_range(name, "triangle", start, stop, m)) goto done;
    const double *P = view[POSITIONS].buf, *N = view[NORMALS].buf;
    const int64_t *F = view[FACES].buf;
    double *W = view[WEIGHTS].buf;
    Py_ssize_t bad = -1;
#ifdef MIKK_WIDE
    wide = wide && __builtin_cpu_supports("avx2");
#else
    wide = 0;
#endif

    Py_BEGIN_ALLOW_THREADS
    int64_t c = 3 * (int64_t)start, end = 3 * (int64_t)stop;
#ifdef MIKK_WIDE
    if (wide)
        for (; c + 4 * WIDE_GROUPS <= end; c += 4 * WIDE_GROUPS) {
            int64_t cs[4 * WIDE_GROUPS];
            for (int i = 0; i < 4 * WIDE_GROUPS; i++) cs[i] = c + i;
            if (!wide_weights(P, N, F, n, cs, flt_min, &atan_table, W + c, NULL, 0)) break; /* the scalar loop names it */
        }
#endif
    for (; c < end; c++) {
        int64_t vertex[3];
        corner_vertices(F, c, vertex);
        if (!all_below(vertex, 3, n)) {
            bad = c / 3;
            break;
        }
        W[c] = corner_weight(P, N, vertex, flt_min, &atan_table);
    }
    Py_END_ALLOW_THREADS

    if (bad >= 0) {
        PyErr_Format(PyExc_IndexError, "mikk_corner_weights: triangle %zd has a vertex index outside [0, %zd)", bad, n);
        goto done;
    }
    result = Py_None;
    Py_INCREF(result);
done:
    release_views(view, VIEWS);
    return result;
}

/* Corners a block of fans takes its weights for at once (at least its largest fan's). */
#define WEIGHT_BLOCK 2048

/* The terms of the corners cs[0 .. count) (add_corner_term's product of the corner's weight and
 * its triangle's projected tangent direction T) into W, component a at W[a * stride + i]
 * (sixteen corners at a time with wide, the same bits), or 0 if a corner or one of its vertices
 * is out of range. */
static int listed_terms(const double *P, const double *N, const double *T, const int64_t *F, Py_ssize_t n, Py_ssize_t corners,
                        const int32_t *cs, int64_t count, double flt_min, int wide, const AtanTable *atan_table, double *W,
                        int64_t stride)
{
    int64_t i = 0;
#ifdef MIKK_WIDE
    if (wide)
        for (; i + 4 * WIDE_GROUPS <= count; i += 4 * WIDE_GROUPS) {
            int64_t at[4 * WIDE_GROUPS];
            for (int l = 0; l < 4 * WIDE_GROUPS; l++) {
                at[l] = cs[i + l];
                if (at[l] < 0 || at[l] >= corners) return 0;
            }
            if (!wide_weights(P, N, F, n, at, flt_min, atan_table, W + i, T, stride)) return 0;
        }
#else
    (void)wide;
#endif
    for (; i < count; i++) {
        int64_t c = cs[i], vertex[3];
        if (c < 0 || c >= corners) return 0;
        corner_vertices(F, c, vertex);
        if (!all_below(vertex, 3, n)) return 0;
        double w = corner_weight(P, N, vertex, flt_min, atan_table), vos[3];
        project_unit(T + 3 * (c / 3), N + 3 * vertex[0], flt_min, vos);
        W[i] = w * vos[0];
        W[stride + i] = w * vos[1];
        W[2 * stride + i] = w * vos[2];
    }
    return 1;
}

/* The block of fans that starts at fan b: fans [b, *b_end) (b_end <= v_hi), as many whole fans as
 * BLOCK corners hold (one at least), their corners order[*b_begin .. *b_begin + *b_count), and
 * those corners' terms into W (listed_terms, stride BLOCK). 0 when done, 1 if the fan index does
 * not fit the corners, 2 if a corner's vertex is out of range. */
static int block_terms(const int64_t *start, const int32_t *order, Py_ssize_t b, Py_ssize_t v_hi, size_t block,
                       Py_ssize_t corners, const double *P, const double *N, const double *T, const int64_t *F, Py_ssize_t n,
                       double flt_min, int wide, const AtanTable *atan_table, double *W, Py_ssize_t *b_end, int64_t *b_begin,
                       int64_t *b_count)
{
    int64_t begin = start[b];
    Py_ssize_t end = b + 1;
    while (end < v_hi && start[end + 1] - begin <= (int64_t)block) end++;
    int64_t count = start[end] - begin;
    *b_end = end;
    *b_begin = begin;
    *b_count = count;
    if (begin < 0 || count < 0 || count > (int64_t)block || begin + count > corners) return 1;
    if (!listed_terms(P, N, T, F, n, corners, order + begin, count, flt_min, wide, atan_table, W, (int64_t)block)) return 2;
    return 0;
}

/*
 * mikk_fan_frames(positions, normals, faces, tangent_dir, orient, start, order, v_lo, v_hi,
 *                 largest, group, frames, zero, vertex_group, flt_min, vanished, wide, atan_table)
 *     -> uniform
 *
 * For the fans of welded vertices [v_lo, v_hi): group (3m,) i32 holds every corner's set number
 * (mikk_fan_labels); frames (groups, 4) f64 and zero (groups,) u8 get the frame of each set of
 * active corners and its orientation as w, and for each corner of a triangle without orientation,
 * whose group becomes -1, the frame of an empty sum (with the normal of the first corner, as the
 * numpy version's representative 0) and w = 0. vertex_group (n,) i64, prefilled with -2 by the
 * caller, gets the group of each vertex's last corner; the result is whether every vertex of these
 * fans has all its corners in one group (a vertex's corners are all in the fan of its welded
 * index). positions and normals (n, 3) f64, faces (m, 3) i64, tangent_dir (m, 3) f64. Each
 * corner's term (its weight, corner_weight, mikk_corner_weights' value, times its triangle's
 * projected tangent direction) is found here, for blocks of consecutive fans at a time (wide:
 * sixteen corners at once where the CPU has AVX2, the same bits), so no corner-sized array of
 * weights is ever written; the fans then only add the terms, in their order.
 */
PyObject *mikk_fan_frames(PyObject *self, PyObject *args)
{
    enum { POSITIONS, NORMALS, FACES, TANGENT_DIR, ORIENT, START, ORDER, GROUP, FRAMES, ZERO, VERTEX_GROUP, ATAN_TABLE, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t v_lo, v_hi, largest;
    double flt_min, vanished;
    int wide;
    AtanTable atan_table;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*y*y*nnnw*w*w*w*ddpy*", &view[POSITIONS], &view[NORMALS], &view[FACES],
                          &view[TANGENT_DIR], &view[ORIENT], &view[START], &view[ORDER], &v_lo, &v_hi, &largest,
                          &view[GROUP], &view[FRAMES], &view[ZERO], &view[VERTEX_GROUP], &flt_min, &vanished, &wide,
                          &view[ATAN_TABLE]))
        return NULL;
    PyObject *result = NULL;
    double *sums = NULL, *block_weight = NULL;
    int64_t *last = NULL;
    if (!read_atan_table(&view[ATAN_TABLE], &atan_table)) goto done;
    Py_ssize_t n = view[NORMALS].len / (3 * (Py_ssize_t)sizeof(double));
    Py_ssize_t m = view[FACES].len / (3 * (Py_ssize_t)sizeof(int64_t));
    Py_ssize_t corners = 3 * m, n_keys = view[START].len / (Py_ssize_t)sizeof(int64_t) - 1;
    Py_ssize_t groups = view[ZERO].len;
    const char *name = "mikk_fan_frames";
    if (!rc_length(name, &view[POSITIONS], 3 * n, sizeof(double), "positions") ||
        !rc_length(name, &view[NORMALS], 3 * n, sizeof(double), "normals") ||
        !rc_length(name, &view[FACES], 3 * m, sizeof(int64_t), "faces") ||
        !rc_length(name, &view[TANGENT_DIR], 3 * m, sizeof(double), "tangent_dir") ||
        !rc_length(name, &view[ORIENT], m, 1, "orient") || !rc_length(name, &view[ORDER], corners, sizeof(int32_t), "order") ||
        !rc_length(name, &view[GROUP], corners, sizeof(int32_t), "group") ||
        !rc_length(name, &view[FRAMES], 4 * groups, sizeof(double), "frames") ||
        !rc_length(name, &view[VERTEX_GROUP], n, sizeof(int64_t), "vertex_group"))
        goto done;
    if (!fan_range_fits(name, n_keys, v_lo, v_hi, largest, corners)) goto done;
    size_t d = (size_t)(largest > 0 ? largest : 1), block = d > WEIGHT_BLOCK ? d : WEIGHT_BLOCK;
    sums = PyMem_RawMalloc(9 * d * sizeof(double));
    last = PyMem_RawMalloc(4 * d * sizeof(int64_t));
    block_weight = PyMem_RawMalloc(3 * block * sizeof(double));
    if (sums == NULL || last == NULL || block_weight == NULL) {
        PyErr_NoMemory();
        goto done;
    }
#ifdef MIKK_WIDE
    wide = wide && __builtin_cpu_supports("avx2");
#else
    wide = 0;
#endif
    const double *P = view[POSITIONS].buf, *N = view[NORMALS].buf, *tangent = view[TANGENT_DIR].buf;
    const int64_t *F = view[FACES].buf, *start = view[START].buf;
    const int32_t *order = view[ORDER].buf;
    /* per fan: each corner's set's root's place, and the (group, place) of the roots met so far */
    int64_t *place = last + d, *seen = last + 2 * d, *seen_at = last + 3 * d;
    const int8_t *orient = view[ORIENT].buf;
    int32_t *group = view[GROUP].buf;
    double *frames = view[FRAMES].buf;
    uint8_t *zero = view[ZERO].buf;
    int64_t *vertex_group = view[VERTEX_GROUP].buf;
    int bad = 0, uniform = 1;

    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t b = v_lo; b < v_hi && !bad;) {
        Py_ssize_t b_end;
        int64_t b_begin, b_count;
        bad = block_terms(start, order, b, v_hi, block, corners, P, N, tangent, F, n, flt_min, wide, &atan_table, block_weight,
                          &b_end, &b_begin, &b_count);
        if (bad) break;
        for (Py_ssize_t v = b; v < b_end && !bad; v++) {
            int64_t begin, size;
            const int32_t *fan = fan_corners(start, order, v, largest, corners, &begin, &size);
            if (fan == NULL || begin < b_begin || begin + size > b_begin + b_count) { /* in the block's terms */
                bad = 1;
                break;
            }
            const double *term = block_weight + (begin - b_begin); /* x, y, z at 0, block, 2 block */
            /* sums[9 j + 3 k + axis]: the slot-k sum of the set whose root is the fan's j-th corner.
             * A set's root is its smallest corner, so its first in the fan (ascending), and sets
             * are numbered in the order of their roots: a corner whose group is above every group
             * met before in the fan is a root, the others' root is the one met with their group. */
            int64_t roots_met = 0;
            for (int64_t j = 0; j < size; j++) {
                int64_t c = fan[j], g = group[c], r = -1; /* c was checked by listed_terms */
                if (g < 0 || g >= groups) {
                    bad = 3;
                    break;
                }
                if (roots_met == 0 || g > seen[roots_met - 1]) {
                    seen[roots_met] = g;
                    seen_at[roots_met++] = r = j;
                } else {
                    int64_t lo = 0, hi = roots_met - 1;
                    while (lo < hi) {
                        int64_t mid = lo + (hi - lo) / 2;
                        if (seen[mid] < g) lo = mid + 1;
                        else hi = mid;
                    }
                    if (seen[lo] == g) r = seen_at[lo];
                }
                if (r < 0) {
                    bad = 1;
                    break;
                }
                place[j] = r;
                int64_t f = c / 3, k = c % 3;
                if (r == j) {
                    memset(sums + 9 * j, 0, 9 * sizeof(double));
                    last[j] = c;
                }
                if (!orient[f]) continue;
                last[r] = c;
                double *sum = sums + 9 * r + 3 * k;
                sum[0] += term[j];
                sum[1] += term[block + j];
                sum[2] += term[2 * block + j];
            }
            if (bad) break;
            for (int64_t j = 0; j < size; j++) {
                if (place[j] != j) continue;
                int64_t c = fan[j], g = group[c]; /* checked above; -1 is written at roots only, after */
                const double *p = sums + 9 * j;
                double s[3];
                const double *nv;
                if (orient[c / 3]) {
                    for (int a = 0; a < 3; a++) s[a] = ((0.0 + p[a]) + p[3 + a]) + p[6 + a];
                    nv = N + 3 * F[last[j]];
                } else {
                    s[0] = s[1] = s[2] = 0.0;
                    nv = N + 3 * F[0];
                    group[c] = -1;
                }
                zero[g] = finish_group(s, nv, flt_min, vanished);
                frames[4 * g] = s[0];
                frames[4 * g + 1] = s[1];
                frames[4 * g + 2] = s[2];
                frames[4 * g + 3] = (double)orient[c / 3];
            }
            if (bad) break;
            for (int64_t j = 0; j < size; j++) {
                int64_t c = fan[j], u = F[c], g = group[c]; /* F[c] checked by listed_terms */
                if (vertex_group[u] != -2 && vertex_group[u] != g) uniform = 0;
                vertex_group[u] = g;
            }
        }
        b = b_end;
    }
    Py_END_ALLOW_THREADS

    if (bad) {
        PyErr_SetString(bad == 2 ? PyExc_IndexError : PyExc_ValueError,
                        bad == 2 ? "mikk_fan_frames: a triangle has a vertex index outside the positions"
                                 : "mikk_fan_frames: the fan index or the groups do not fit the corners");
        goto done;
    }
    result = PyBool_FromLong(uniform);
done:
    PyMem_RawFree(sums);
    PyMem_RawFree(last);
    PyMem_RawFree(block_weight);
    release_views(view, VIEWS);
    return result;
}

#ifdef MIKK_WIDE
/* finish_group on the frames (frame + 4 q, the sum in its first three) of four roots q = qs[0 .. 4),
 * each with the normal of the vertex of last[q]: finish_group's operations lane by lane (the same
 * bits); whether a sum vanished in any lane. */
__attribute__((target("avx2"))) static int wide_finish(double *frame, const int64_t *qs, const double *N, const int64_t *F,
                                                     const int64_t *last, double flt_min, double vanished)
{
    __m256d s[3], nv[3], one = _mm256_set1_pd(1.0), tiny = _mm256_set1_pd(flt_min);
    const double *nq[4];
    double *fq[4];
    for (int lane = 0; lane < 4; lane++) {
        fq[lane] = frame + 4 * qs[lane];
        nq[lane] = N + 3 * F[last[qs[lane]]];
    }
    for (int a = 0; a < 3; a++) {
        s[a] = _mm256_set_pd(fq[3][a], fq[2][a], fq[1][a], fq[0][a]);
        nv[a] = _mm256_set_pd(nq[3][a], nq[2][a], nq[1][a], nq[0][a]);
    }
    /* unit_if_nonzero */
    __m256d length = _mm256_sqrt_pd(_mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(s[0], s[0]), _mm256_mul_pd(s[1], s[1])), _mm256_mul_pd(s[2], s[2])));
    __m256d by = _mm256_blendv_pd(one, length, _mm256_cmp_pd(length, tiny, _CMP_GT_OQ));
    for (int a = 0; a < 3; a++) s[a] = _mm256_div_pd(s[a], by);
    __m256d along = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(nv[0], s[0]), _mm256_mul_pd(nv[1], s[1])), _mm256_mul_pd(nv[2], s[2]));
    for (int a = 0; a < 3; a++) s[a] = _mm256_sub_pd(s[a], _mm256_mul_pd(nv[a], along));
    length = _mm256_sqrt_pd(_mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(s[0], s[0]), _mm256_mul_pd(s[1], s[1])), _mm256_mul_pd(s[2], s[2])));
    int kept = _mm256_movemask_pd(_mm256_cmp_pd(length, _mm256_set1_pd(vanished), _CMP_GT_OQ));
    /* unit_if_nonzero again: its length is the one just taken (the same operations on the same values) */
    by = _mm256_blendv_pd(one, length, _mm256_cmp_pd(length, tiny, _CMP_GT_OQ));
    double out[3][4];
    for (int a = 0; a < 3; a++) _mm256_storeu_pd(out[a], _mm256_div_pd(s[a], by));
    for (int lane = 0; lane < 4; lane++)
        for (int a = 0; a < 3; a++) fq[lane][a] = out[a][lane];
    return kept != 0xF;
}
#endif

/*
 * mikk_fan_vertex_frames(positions, normals, faces, welded, tangent_dir, orient, start, order, v_lo,
 *                        v_hi, largest, tangents, vertex_root, flt_min, vanished, wide, atan_table)
 *     -> (simple, vertices met)
 *
 * mikk_fan_roots and mikk_fan_frames in one pass over each fan of welded vertices [v_lo, v_hi),
 * for the usual mesh: each fan's pairing and union-find, then its sets' sums and frames as
 * mikk_fan_frames makes them (the same terms added in the same order, the same finish_group),
 * and each vertex takes its set's frame and w into tangents (n, 4) f64. Only the sets' roots
 * (places in their fan) are needed for that, not their numbers over the whole mesh, so no
 * corner-sized array is written. vertex_root (n,) i32, prefilled with -1, gets the root corner of
 * each vertex met. simple is 0 (and the pass stops) where the numpy version (mikktspace.
 * fan_vertex_frames) answers None: a triangle without orientation, a vertex with corners in two
 * sets, a set whose sum vanished. The frames of a block's sets are finished after its fans' sums,
 * four at a time where the CPU has AVX2 (wide_finish, the same bits). Arguments as mikk_fan_frames
 * has them.
 */
PyObject *mikk_fan_vertex_frames(PyObject *self, PyObject *args)
{
    enum { POSITIONS, NORMALS, FACES, WELDED, TANGENT_DIR, ORIENT, START, ORDER, TANGENTS, VERTEX_ROOT, ATAN_TABLE, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t v_lo, v_hi, largest;
    double flt_min, vanished;
    int wide;
    AtanTable atan_table;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*y*y*y*nnnw*w*ddpy*", &view[POSITIONS], &view[NORMALS], &view[FACES], &view[WELDED],
                          &view[TANGENT_DIR], &view[ORIENT], &view[START], &view[ORDER], &v_lo, &v_hi, &largest,
                          &view[TANGENTS], &view[VERTEX_ROOT], &flt_min, &vanished, &wide, &view[ATAN_TABLE]))
        return NULL;
    PyObject *result = NULL;
    double *sums = NULL, *block_weight = NULL;
    int64_t *scratch = NULL;
    FanEdge *edges = NULL;
    if (!read_atan_table(&view[ATAN_TABLE], &atan_table)) goto done;
    Py_ssize_t n = view[NORMALS].len / (3 * (Py_ssize_t)sizeof(double));
    Py_ssize_t m = view[FACES].len / (3 * (Py_ssize_t)sizeof(int64_t));
    Py_ssize_t corners = 3 * m, n_keys = view[START].len / (Py_ssize_t)sizeof(int64_t) - 1;
    const char *name = "mikk_fan_vertex_frames";
    if (!rc_length(name, &view[POSITIONS], 3 * n, sizeof(double), "positions") ||
        !rc_length(name, &view[NORMALS], 3 * n, sizeof(double), "normals") ||
        !rc_length(name, &view[FACES], 3 * m, sizeof(int64_t), "faces") ||
        !rc_length(name, &view[WELDED], n, sizeof(int64_t), "welded") ||
        !rc_length(name, &view[TANGENT_DIR], 3 * m, sizeof(double), "tangent_dir") ||
        !rc_length(name, &view[ORIENT], m, 1, "orient") || !rc_length(name, &view[ORDER], corners, sizeof(int32_t), "order") ||
        !rc_length(name, &view[TANGENTS], 4 * n, sizeof(double), "tangents") ||
        !rc_length(name, &view[VERTEX_ROOT], n, sizeof(int32_t), "vertex_root"))
        goto done;
    if (n_keys != n) {
        PyErr_SetString(PyExc_ValueError, "mikk_fan_vertex_frames: start does not fit the welded indices");
        goto done;
    }
    if (!fan_range_fits(name, n_keys, v_lo, v_hi, largest, corners)) goto done;
    size_t d = (size_t)(largest > 0 ? largest : 1), block = d > WEIGHT_BLOCK ? d : WEIGHT_BLOCK;
    /* per block corner q: the 9 slot sums and then the frame of the set whose root is q */
    sums = PyMem_RawMalloc(13 * block * sizeof(double));
    scratch = PyMem_RawMalloc((4 * d + 3 * block) * sizeof(int64_t));
    edges = PyMem_RawMalloc(2 * d * sizeof(FanEdge));
    block_weight = PyMem_RawMalloc(3 * block * sizeof(double));
    if (sums == NULL || scratch == NULL || edges == NULL || block_weight == NULL) {
        PyErr_NoMemory();
        goto done;
    }
#ifdef MIKK_WIDE
    wide = wide && __builtin_cpu_supports("avx2");
#else
    wide = 0;
#endif
    const double *P = view[POSITIONS].buf, *N = view[NORMALS].buf, *tangent = view[TANGENT_DIR].buf;
    const int64_t *F = view[FACES].buf, *welded = view[WELDED].buf, *start = view[START].buf;
    const int32_t *order = view[ORDER].buf;
    const int8_t *orient = view[ORIENT].buf;
    double *tangents = view[TANGENTS].buf, *frame = sums + 9 * block;
    int32_t *vertex_root = view[VERTEX_ROOT].buf;
    int64_t *parent = scratch, *out = scratch + d, *in = scratch + 2 * d, *partner = scratch + 3 * d;
    /* per block corner: its set's root (a block corner), the last corner of the set it roots, and the block's roots */
    int64_t *root = scratch + 4 * d, *last = root + block, *roots = last + block;
    int bad = 0, simple = 1;
    Py_ssize_t met = 0;

    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t b = v_lo; b < v_hi && !bad && simple;) {
        Py_ssize_t b_end;
        int64_t b_begin, b_count;
        bad = block_terms(start, order, b, v_hi, block, corners, P, N, tangent, F, n, flt_min, wide, &atan_table, block_weight,
                          &b_end, &b_begin, &b_count);
        if (bad) break;
        const int32_t *fans = order + b_begin; /* the block's corners, fan after fan */
        const double *term = block_weight; /* x, y, z of block corner q at q, block + q, 2 block + q */
        int64_t root_count = 0;
        for (Py_ssize_t v = b; v < b_end; v++) {
            int64_t begin, size;
            const int32_t *fan = fan_corners(start, order, v, largest, corners, &begin, &size);
            if (fan == NULL || begin < b_begin || begin + size > b_begin + b_count) { /* in the block's terms */
                bad = 1;
                break;
            }
            int64_t at = begin - b_begin; /* the fan's first block corner */
            for (int64_t j = 0; j < size; j++) {
                int64_t c = fan[j], vertex[3]; /* c and its vertices were checked by listed_terms */
                if (!orient[c / 3]) {
                    simple = 0;
                    break;
                }
                corner_vertices(F, c, vertex);
                parent[j] = j;
                partner[j] = -1;
                out[j] = welded[vertex[1]];
                in[j] = welded[vertex[2]];
            }
            if (!simple) break;
            fan_pair(size, out, in, partner, edges);
            for (int64_t j = 0; j < size; j++) {
                int64_t e = partner[j];
                if (e >= 0 && orient[fan[j] / 3] == orient[fan[e] / 3]) fan_union(parent, j, e);
            }
            /* a set's root is its smallest corner, its first in the fan: the sums as mikk_fan_frames adds them */
            for (int64_t j = 0; j < size; j++) {
                int64_t c = fan[j], r = at + fan_find(parent, j), k = c % 3, q = at + j;
                root[q] = r;
                if (r == q) {
                    memset(sums + 9 * q, 0, 9 * sizeof(double));
                    roots[root_count++] = q;
                }
                last[r] = c;
                double *sum = sums + 9 * r + 3 * k;
                sum[0] += term[q];
                sum[1] += term[block + q];
                sum[2] += term[2 * block + q];
            }
        }
        if (bad || !simple) break;
        /* every root's frame: finish_group, four roots at a time where the CPU has AVX2 (the same bits) */
        int64_t i = 0;
        for (int64_t t = 0; t < root_count; t++) {
            const double *p = sums + 9 * roots[t];
            double *f = frame + 4 * roots[t];
            for (int a = 0; a < 3; a++) f[a] = ((0.0 + p[a]) + p[3 + a]) + p[6 + a];
            f[3] = (double)orient[fans[roots[t]] / 3];
        }
#ifdef MIKK_WIDE
        if (wide)
            for (; i + 4 <= root_count; i += 4)
                if (wide_finish(frame, roots + i, N, F, last, flt_min, vanished)) simple = 0;
#endif
        for (; i < root_count; i++)
            if (finish_group(frame + 4 * roots[i], N + 3 * F[last[roots[i]]], flt_min, vanished)) simple = 0;
        if (!simple) break;
        for (int64_t q = 0; q < b_count; q++) {
            int64_t u = F[fans[q]];
            int32_t r = fans[root[q]];
            if (vertex_root[u] < 0) {
                vertex_root[u] = r;
                memcpy(tangents + 4 * u, frame + 4 * root[q], 4 * sizeof(double));
                met++;
            } else if (vertex_root[u] != r) {
                simple = 0;
                break;
            }
        }
        b = b_end;
    }
    Py_END_ALLOW_THREADS

    if (bad) {
        PyErr_SetString(bad == 2 ? PyExc_IndexError : PyExc_ValueError,
                        bad == 2 ? "mikk_fan_vertex_frames: a triangle has a vertex index outside the positions"
                                 : "mikk_fan_vertex_frames: the fan index does not fit the corners");
        goto done;
    }
    result = Py_BuildValue("(Nn)", PyBool_FromLong(simple), met);
done:
    PyMem_RawFree(sums);
    PyMem_RawFree(scratch);
    PyMem_RawFree(edges);
    PyMem_RawFree(block_weight);
    release_views(view, VIEWS);
    return result;
}
