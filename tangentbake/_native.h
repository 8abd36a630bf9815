/*
 * What the files of the _native extension share (include after Python.h): the kernels each one
 * defines, for the method table in _native.c, and the helpers they have in common.
 *
 * The files (in tangentbake/), and the Python modules that call their kernels; every kernel has a
 * numpy twin with the same bits, registered with tangentbake.kernels.twin and held to them by
 * tests/test_native.py. setup.py compiles every file with the same flags (no contraction into
 * fused multiply-adds).
 *   _native.c    the module itself: its method table
 *   _tangents.c  tangents/native.py: the exact method's per-triangle frames and per-vertex sums
 *                (twins triangle.exact_triangles, vertex.accumulate_and_project) and MikkTSpace's
 *                whole-mesh passes (twins mikktspace.weld, adjacency, triangle_terms, components,
 *                group_sums), the output contract's tests (twin contract.contract_terms) and the
 *                writer's unit-length and w checks (twin gltf.repair.vector_checks)
 *   _mikk.c      tangents/native.py: MikkTSpace fan by fan (twins mikktspace.fan_frames, fan_vertex_frames; its corner
 *                weights serve mikktspace.group_sums too)
 *   _validate.c  validate/native.py: the green check (twins green.block_terms, box_down,
 *                code_blocks, kth_magnitude, clip_limits, clipped_sums) and the normal-map codes (twins
 *                normalmap.decode_planes, pack_codes, code_histogram, unit_sums,
 *                texel_codes, hypothesis_counts)
 *   _fpmath.c    fpmath.py: atan2 and acos over large arrays (twins fpmath.atan2, acos)
 *   _raycast.c   bakemap/raycast.py: a BVH's leaf order and its rays' first hits (twins
 *                raycast.partition, cast)
 *   _bakemap.c   bakemap/shade.py: the stored vectors of bake-map samples (twins shade.shade,
 *                shade.shade_into)
 *   _uvraster.c  uvraster.py: the texels of the UV rasterizer's spans, claimed and interpolated
 *                (twin uvraster._texels)
 *   _objparse.c  ingest/obj_plain.py: the numbers of a plain OBJ file's v, vt, vn and f lines
 *                (twin obj_plain.scan_indexed)
 *   _unwrap.c    ingest/unwrap.py: the partition's axis orders, median splits and near-planar
 *                tests, the merge's union tests, the projected pieces' components, each
 *                piece's and chart's vertex numbers, the overlap screen's opposite
 *                half-edges and the quality report's areas (twins unwrap._axis_orders,
 *                _split_parts, _union_planarity, _edge_components, _vertex_keys,
 *                _chart_vertices, _has_opposite, _triangle_areas)
 */
#ifndef TANGENTBAKE_NATIVE_H
#define TANGENTBAKE_NATIVE_H

#include <stdint.h>

/* tangentbake/_raycast.c: the first hit of each ray of a range in a bake-map BVH
 * (tangentbake/bakemap/raycast.py's cast, compiled). */
PyObject *raycast(PyObject *self, PyObject *args);
/* ... and the order of its triangles in the leaves (raycast.py's partition, compiled). */
PyObject *raycast_partition(PyObject *self, PyObject *args);

/* tangentbake/_bakemap.c: the stored vectors of a range of bake-map samples
 * (tangentbake/bakemap/shade.py's shade, compiled). */
PyObject *bakemap_shade(PyObject *self, PyObject *args);
/* ... the same, each sample's vector written into its texel of the map's sums (once each). */
PyObject *bakemap_shade_into(PyObject *self, PyObject *args);

/* tangentbake/_uvraster.c: the texels of a chunk of the UV rasterizer's spans (tangentbake/uvraster.py's
 * _texels, compiled). */
PyObject *uvraster_texels(PyObject *self, PyObject *args);

/* tangentbake/_unwrap.c: the unwrap's partition (tangentbake/ingest/unwrap.py's _split_parts, compiled). */
PyObject *unwrap_partition(PyObject *self, PyObject *args);
/* ... and the stable argsort of its centroid columns (unwrap.py's _axis_orders, compiled). */
PyObject *unwrap_orders(PyObject *self, PyObject *args);
/* ... and the test of the unions of near-planar pieces (unwrap.py's _union_planarity, compiled). */
PyObject *unwrap_unions(PyObject *self, PyObject *args);
/* ... and the edge-connected components of projected pieces (unwrap.py's _edge_components, compiled). */
PyObject *unwrap_components(PyObject *self, PyObject *args);
/* ... and each piece's vertices numbered (unwrap.py's _vertex_keys, compiled). */
PyObject *unwrap_local(PyObject *self, PyObject *args);
/* ... and whether each half-edge has an opposite one (unwrap.py's _has_opposite, compiled). */
PyObject *unwrap_opposite(PyObject *self, PyObject *args);
/* ... and the corners of each chart's vertices (unwrap.py's _chart_vertices, compiled). */
PyObject *unwrap_classes(PyObject *self, PyObject *args);
/* ... and each triangle's 3D and UV areas (unwrap.py's _triangle_areas, compiled). */
PyObject *unwrap_areas(PyObject *self, PyObject *args);

/* Shared by _raycast.c and _bakemap.c: a bake-map BVH as the traversal reads it (raycast.py's
 * Bvh arrays, checked against the tree's shape by raycast_tree), and one ray's traversal. */
typedef struct {
    const float *nodes, *pairs, *quads;
    const double *triangles;
    const int64_t *index;
    Py_ssize_t leaves, kept;
    int depth_max;
    int wide; /* the CPU runs the traversal's AVX2 version */
    double pad;
} RcTree;

/* Fill *tree from the Bvh's buffers: 1, or 0 with a ValueError naming `caller` if they do not fit.
 * wide: run the traversal's AVX2 version where the CPU has it (the same bits either way). */
int raycast_tree(RcTree *tree, const char *caller, const Py_buffer *nodes, const Py_buffer *pairs, const Py_buffer *quads,
                 const Py_buffer *triangles, const Py_buffer *index, Py_ssize_t leaves, double pad, int wide);
/* The first hit of one ray (origin o, direction d, 0 <= t <= t_max): the triangle's index in the
 * input faces, or -1 for a miss, its t (inf for a miss) and barycentrics b1, b2 (0 for a miss).
 * Needs no GIL. */
int64_t raycast_one(const RcTree *tree, const double *o, const double *d, double t_max, double *t, double *b1, double *b2);
/* Four rays' first hits (origins o and directions d, 3 × 4 each: ray j's axis a at [4a + j]), into hit, t, b1 and b2 (4 each),
 * the same as four raycast_one calls give; where the four share their dominant axis and the signs
 * of their direction, one walk visits the tree for all of them. Needs no GIL. */
void raycast_four(const RcTree *tree, const double *o, const double *d, const double *t_max, int64_t *hit, double *t, double *b1,
                  double *b2);

#include <math.h>
#include <string.h>

/* The kernels of _tangents.c, _validate.c and _fpmath.c: seen by _native.c's method table, not
 * exported from the module, so that no name of theirs (project, components) meets another's. */
#if defined(__GNUC__)
#define NATIVE_INTERNAL __attribute__((visibility("hidden")))
#else
#define NATIVE_INTERNAL
#endif

/* The one length check: 1, or 0 with a ValueError "caller: name has N bytes, expected M", when a
 * buffer's length is not items * itemsize bytes. */
static inline int check_length_of(const char *caller, const Py_buffer *b, Py_ssize_t items, Py_ssize_t itemsize, const char *name)
{
    if (b->len != items * itemsize) {
        PyErr_Format(PyExc_ValueError, "%s: %s has %zd bytes, expected %zd", caller, name, b->len, items * itemsize);
        return 0;
    }
    return 1;
}

/* The same check for the kernels whose messages name the module ("_native: ...": _tangents.c,
 * _validate.c, _fpmath.c). */
static inline int check_length(const Py_buffer *b, Py_ssize_t items, Py_ssize_t itemsize, const char *name)
{
    return check_length_of("_native", b, items, itemsize, name);
}

/* The name _mikk.c's kernels call it by: check_length_of itself. */
static inline int rc_length(const char *caller, const Py_buffer *b, Py_ssize_t count, Py_ssize_t item, const char *name)
{
    return check_length_of(caller, b, count, item, name);
}

/* 1, or 0 with a ValueError "caller: what range out of bounds", unless 0 <= start <= stop <= count
 * (the range of triangles, samples or rays a call works on). */
static inline int check_range(const char *caller, const char *what, Py_ssize_t start, Py_ssize_t stop, Py_ssize_t count)
{
    if (start < 0 || stop > count || start > stop) {
        PyErr_Format(PyExc_ValueError, "%s: %s range out of bounds", caller, what);
        return 0;
    }
    return 1;
}

/* The buffers a kernel holds are one array, Py_buffer view[VIEWS], indexed by an enum of their
 * names ending in VIEWS. PyArg_ParseTuple fills them (and releases what it took if it fails);
 * from then on the kernel leaves through its one exit, which releases them all here. */
static inline void release_views(Py_buffer *view, int count)
{
    for (int i = 0; i < count; i++) PyBuffer_Release(&view[i]);
}

/* tangentbake/_tangents.c: the exact method (tangents/triangle.py, vertex.py) and MikkTSpace's
 * whole-mesh passes (tangents/mikktspace.py), compiled. */
NATIVE_INTERNAL PyObject *exact_triangles(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *accumulate(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *project(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *mikk_weld(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *mikk_adjacency(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *mikk_triangles(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *components(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *mikk_sums(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *tangent_contract(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *vector_checks(PyObject *self, PyObject *args);

/* tangentbake/_validate.c: the green check (validate/green.py) and the normal-map codes
 * (validate/normalmap.py), compiled. */
NATIVE_INTERNAL PyObject *green_blocks(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *green_down(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *green_codes(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *kth_magnitude(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *green_sums(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *unit_sums(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *texel_codes(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *decode_codes(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *pack_codes(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *code_histogram(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *hypothesis_counts(PyObject *self, PyObject *args);

/* tangentbake/_objparse.c: the text pass of the plain OBJ reader (ingest/obj_plain.py). */
NATIVE_INTERNAL PyObject *obj_count(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *obj_fill(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *obj_slow(PyObject *self, PyObject *args);

/* tangentbake/_fpmath.c: det_atan2 and det_acos below over arrays (fpmath.py). */
NATIVE_INTERNAL PyObject *atan2_array(PyObject *self, PyObject *args);
NATIVE_INTERNAL PyObject *acos_array(PyObject *self, PyObject *args);

/* The deterministic angles, shared by _tangents.c, _fpmath.c and _mikk.c.
 *
 * fpmath.ATAN_TABLE, as every kernel that takes angles receives it: atan(k / 4) for k = 0..4, pi,
 * pi / 2, then the Taylor coefficients of (atan(u) - u) / u^3 in u^2, highest first. */
#define ATAN_MAX_TERMS 32
typedef struct {
    double quarters[5];
    double pi, half_pi;
    int terms;
    double poly[ATAN_MAX_TERMS];
} AtanTable;

/* Copy the table out of its buffer (before the GIL is released); 0 with a ValueError if its
 * length is not 7 + 1..ATAN_MAX_TERMS doubles. */
static inline int read_atan_table(Py_buffer *b, AtanTable *table)
{
    Py_ssize_t count = b->len / (Py_ssize_t)sizeof(double);
    if (b->len % (Py_ssize_t)sizeof(double) != 0 || count < 8 || count > 7 + ATAN_MAX_TERMS) {
        PyErr_Format(PyExc_ValueError, "_native: the atan table has %zd bytes, expected 7 + 1..%d doubles", b->len,
                     ATAN_MAX_TERMS);
        return 0;
    }
    const double *values = b->buf;
    memcpy(table->quarters, values, 5 * sizeof(double));
    table->pi = values[5];
    table->half_pi = values[6];
    table->terms = (int)(count - 7);
    memcpy(table->poly, values + 7, (size_t)table->terms * sizeof(double));
    return 1;
}

/* fpmath.atan2: reduce to t = min/max in [0, 1], subtract the nearest k/4 through the addition
 * formula (|u| <= 1/8), the Taylor terms, then undo the swap and the quadrant. */
static inline double det_atan2(const AtanTable *a, double y, double x)
{
    if (isnan(x) || isnan(y)) return NAN;
    double ax = fabs(x), ay = fabs(y);
    int swap = ay > ax;
    double hi = swap ? ay : ax, lo = swap ? ax : ay;
    double t = hi == 0.0 ? 0.0 : (isinf(lo) ? 1.0 : lo / hi);
    int k = (t >= 0.125) + (t >= 0.375) + (t >= 0.625) + (t >= 0.875);
    double c = k * 0.25;
    double u = (t - c) / (1.0 + t * c);
    double z = u * u;
    double p = a->poly[0];
    for (int i = 1; i < a->terms; i++) p = p * z + a->poly[i];
    double r = a->quarters[k] + (u + u * (z * p));
    if (swap) r = a->half_pi - r;
    if (signbit(x)) r = a->pi - r;
    if (signbit(y)) r = -r;
    return r;
}

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#define NATIVE_WIDE 1

/* Groups of four lanes worked on at once: each is a long chain of dependent divisions and the
 * polynomial, and the processor overlaps independent chains. */
#define WIDE_GROUPS 4

/* det_atan2 on WIDE_GROUPS groups of four lanes (y[g], x[g]), step by step over the groups, into
 * out[g]: the scalar operations lane by lane (IEEE operations round each lane as the scalar ones
 * do, and no lane's result depends on another's), so the same bits. Shared by _mikk.c's corner
 * weights (through det_acos) and _tangents.c's corner angles. */
__attribute__((target("avx2"), always_inline)) static inline void wide_atan2(const AtanTable *a, const __m256d *y, const __m256d *x,
                                                                           __m256d *out)
{
    __m256d one = _mm256_set1_pd(1.0), zero = _mm256_setzero_pd();
    __m256d sign = _mm256_set1_pd(-0.0), quarter = _mm256_set1_pd(0.25);
    static const double bounds[4] = {0.125, 0.375, 0.625, 0.875};
    enum { G = WIDE_GROUPS };
    __m256d swap[G], t[G], c[G], q[G], u[G], z[G], p[G];
    for (int g = 0; g < G; g++) {
        __m256d ax = _mm256_andnot_pd(sign, x[g]), ay = _mm256_andnot_pd(sign, y[g]);
        swap[g] = _mm256_cmp_pd(ay, ax, _CMP_GT_OQ);
        __m256d hi = _mm256_blendv_pd(ax, ay, swap[g]), lo = _mm256_blendv_pd(ay, ax, swap[g]);
        __m256d infinite = _mm256_cmp_pd(lo, _mm256_set1_pd(INFINITY), _CMP_EQ_OQ);
        t[g] = _mm256_blendv_pd(_mm256_div_pd(lo, hi), one, infinite);
        t[g] = _mm256_blendv_pd(t[g], zero, _mm256_cmp_pd(hi, zero, _CMP_EQ_OQ));
        c[g] = zero;
        q[g] = _mm256_set1_pd(a->quarters[0]);
        for (int i = 0; i < 4; i++) {
            __m256d above = _mm256_cmp_pd(t[g], _mm256_set1_pd(bounds[i]), _CMP_GE_OQ);
            c[g] = _mm256_add_pd(c[g], _mm256_and_pd(above, quarter));
            q[g] = _mm256_blendv_pd(q[g], _mm256_set1_pd(a->quarters[i + 1]), above);
        }
        u[g] = _mm256_div_pd(_mm256_sub_pd(t[g], c[g]), _mm256_add_pd(one, _mm256_mul_pd(t[g], c[g])));
        z[g] = _mm256_mul_pd(u[g], u[g]);
        p[g] = _mm256_set1_pd(a->poly[0]);
    }
    for (int i = 1; i < a->terms; i++) {
        __m256d coefficient = _mm256_set1_pd(a->poly[i]);
        for (int g = 0; g < G; g++) p[g] = _mm256_add_pd(_mm256_mul_pd(p[g], z[g]), coefficient);
    }
    for (int g = 0; g < G; g++) {
        __m256d r = _mm256_add_pd(q[g], _mm256_add_pd(u[g], _mm256_mul_pd(u[g], _mm256_mul_pd(z[g], p[g]))));
        r = _mm256_blendv_pd(r, _mm256_sub_pd(_mm256_set1_pd(a->half_pi), r), swap[g]);
        r = _mm256_blendv_pd(r, _mm256_sub_pd(_mm256_set1_pd(a->pi), r), x[g]); /* signbit(x) */
        r = _mm256_blendv_pd(r, _mm256_xor_pd(r, sign), y[g]);                  /* signbit(y) */
        out[g] = _mm256_blendv_pd(r, _mm256_set1_pd(NAN), _mm256_cmp_pd(x[g], y[g], _CMP_UNORD_Q));
    }
}
#endif

/* fpmath.acos: atan2(sqrt((1 - c)(1 + c)), c). */
static inline double det_acos(const AtanTable *a, double c)
{
    return det_atan2(a, sqrt((1.0 - c) * (1.0 + c)), c);
}

/* Shared by _tangents.c and _mikk.c: MikkTSpace's projection (tangents/mikktspace.py,
 * _project_unit_columns), v without its component along the unit normal nv, made unit if longer
 * than flt_min. */
static inline void project_unit(const double *v, const double *nv, double flt_min, double *out)
{
    double along = v[0] * nv[0] + v[1] * nv[1] + v[2] * nv[2];
    double x = v[0] - nv[0] * along, y = v[1] - nv[1] * along, z = v[2] - nv[2] * along;
    double length = sqrt(x * x + y * y + z * z);
    double scale = 1.0 / (length > flt_min ? length : 1.0);
    out[0] = x * scale;
    out[1] = y * scale;
    out[2] = z * scale;
}

/* One corner's term of mikktspace.group_sums, added to the sum s: the triangle's unit tangent
 * direction projected on the corner's normal plane (project_unit), times the corner's weight w.
 * _mikk.c's fans add it; _tangents.c's mikk_sums writes the same term out. */
static inline void add_corner_term(double *s, const double *tangent_dir, const double *nv, double w, double flt_min)
{
    double vos[3];
    project_unit(tangent_dir, nv, flt_min, vos);
    s[0] += w * vos[0];
    s[1] += w * vos[1];
    s[2] += w * vos[2];
}

/* tangentbake/_mikk.c: MikkTSpace's fans (tangents/mikktspace.py, fan_frames compiled). */
PyObject *mikk_fan_index(PyObject *self, PyObject *args);
PyObject *mikk_fan_roots(PyObject *self, PyObject *args);
PyObject *mikk_fan_labels(PyObject *self, PyObject *args);
PyObject *mikk_fan_frames(PyObject *self, PyObject *args);
PyObject *mikk_fan_vertex_frames(PyObject *self, PyObject *args);
PyObject *mikk_corner_weights(PyObject *self, PyObject *args);

#endif
