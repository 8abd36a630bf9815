/*
 * The tangent methods' fused passes (tangents/native.py wraps them; _native.h names their numpy
 * twins):
 * - the exact method (tangents/triangle.py, tangents/vertex.py): exact_triangles, the frame,
 *   corner angles, area and conditioning of each triangle of a range, then accumulate and project,
 *   the per-vertex sums of the corners and their projection on the normal planes;
 * - MikkTSpace on a whole mesh (tangents/mikktspace.py, where triangles group with anything; fan
 *   by fan it runs in _mikk.c): mikk_weld, mikk_adjacency, mikk_triangles, components (its
 *   corner groups) and mikk_sums (their weighted sums);
 * - the output contract (tangents/contract.py): tangent_contract, its tests of every tangent
 *   and every triangle's w in one pass over each; and the writer's check of the float32 NORMAL
 *   and TANGENT values it stores (gltf/repair.py): vector_checks.
 *
 * Each function is one pass over its triangles or vertices doing what its numpy twin does in
 * about a hundred whole-array passes; the corner angles are det_atan2 and det_acos (_native.h),
 * sixteen at once where the CPU has AVX2 (wide_atan2, the same bits).
 * The GIL is released while a kernel runs, so the triangle kernels can run on disjoint ranges in
 * several threads.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "_native.h"

static double sign_of(double x)
{
    /* np.sign: -1, +0 or +1 (np.sign(-0.0) is +0.0), and NaN for NaN */
    if (x > 0.0) return 1.0;
    if (x < 0.0) return -1.0;
    return x == 0.0 ? 0.0 : x;
}

/* The result of a kernel that checked vertex indices: None, or the IndexError naming the first
 * triangle with an index outside [0, limit). */
static PyObject *none_unless_bad_index(Py_ssize_t bad, Py_ssize_t limit)
{
    if (bad >= 0)
        return PyErr_Format(PyExc_IndexError, "_native: triangle %zd has a vertex index outside [0, %zd)", bad, limit);
    Py_RETURN_NONE;
}

/*
 * exact_triangles(positions, uvs, normals, faces, start, stop,
 *                 tangent, handedness, uv_degenerate, position_degenerate, angle, area,
 *                 conditioning, full_weight_ratio, uv_epsilon, position_epsilon, atan_table)
 *
 * positions (n, 3) f64, uvs (n, 2) f64, normals (n, 3) f64, faces (m, 3) i64; outputs for the
 * triangles [start, stop): tangent (m, 3) f64, handedness (m,) f64, the two degeneracy flags
 * (m,) u8, the corner angles angle (m, 3) f64 and the triangle area area (m,) f64 (both 0 where
 * the triangle is not finite), and conditioning (m,) f64: min(1, q / full_weight_ratio), q the
 * ratio of the smaller to the larger singular value of the triangle's UV-to-3D map (0 where the
 * triangle is degenerate or not finite; triangle.py documents the formula). uv_epsilon and
 * position_epsilon are triangle.py's degeneracy tests, atan_table fpmath.ATAN_TABLE.
 * Returns None; raises on a bad index.
 */
#define EXACT_BLOCK 64 /* triangles whose corner angles are found together */

#ifdef NATIVE_WIDE
/* Sixteen corners' angles at once: x at ang (overwritten by the angle), y at y; a corner of a
 * triangle whose angled flag is 0 keeps its 0 (the first corner is corner `first` of its triangle,
 * whose flag is angled[0]). */
__attribute__((target("avx2"))) static void exact_wide_angles(const AtanTable *a, const double *y, double *ang, const uint8_t *angled,
                                                             int64_t first)
{
    __m256d x4[WIDE_GROUPS], y4[WIDE_GROUPS], out[WIDE_GROUPS];
    for (int g = 0; g < WIDE_GROUPS; g++) {
        x4[g] = _mm256_loadu_pd(ang + 4 * g);
        y4[g] = _mm256_loadu_pd(y + 4 * g);
    }
    wide_atan2(a, y4, x4, out);
    double r[4 * WIDE_GROUPS];
    for (int g = 0; g < WIDE_GROUPS; g++) _mm256_storeu_pd(r + 4 * g, out[g]);
    for (int k = 0; k < 4 * WIDE_GROUPS; k++)
        if (angled[(first + k) / 3]) ang[k] = r[k];
}
#endif

PyObject *exact_triangles(PyObject *self, PyObject *args)
{
    enum { POSITIONS, UVS, NORMALS, FACES, TANGENT, HANDEDNESS, UV_DEGENERATE, POSITION_DEGENERATE, ANGLE, AREA, CONDITIONING,
           ATAN_TABLE, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t start, stop;
    double full_weight_ratio, uv_epsilon, position_epsilon;
    AtanTable atan_table;
    if (!PyArg_ParseTuple(args, "y*y*y*y*nnw*w*w*w*w*w*w*dddy*", &view[POSITIONS], &view[UVS], &view[NORMALS], &view[FACES],
                          &start, &stop, &view[TANGENT], &view[HANDEDNESS], &view[UV_DEGENERATE], &view[POSITION_DEGENERATE],
                          &view[ANGLE], &view[AREA], &view[CONDITIONING], &full_weight_ratio, &uv_epsilon, &position_epsilon,
                          &view[ATAN_TABLE]))
        return NULL;
    PyObject *result = NULL;
    if (!read_atan_table(&view[ATAN_TABLE], &atan_table)) goto done;
    Py_ssize_t n = view[POSITIONS].len / (3 * (Py_ssize_t)sizeof(double));
    Py_ssize_t m = view[FACES].len / (3 * (Py_ssize_t)sizeof(int64_t));
    if (!check_length(&view[POSITIONS], 3 * n, sizeof(double), "positions") ||
        !check_length(&view[UVS], 2 * n, sizeof(double), "uvs") ||
        !check_length(&view[NORMALS], 3 * n, sizeof(double), "normals") ||
        !check_length(&view[FACES], 3 * m, sizeof(int64_t), "faces") ||
        !check_length(&view[TANGENT], 3 * m, sizeof(double), "tangent") ||
        !check_length(&view[HANDEDNESS], m, sizeof(double), "handedness") ||
        !check_length(&view[UV_DEGENERATE], m, 1, "uv_degenerate") ||
        !check_length(&view[POSITION_DEGENERATE], m, 1, "position_degenerate") ||
        !check_length(&view[ANGLE], 3 * m, sizeof(double), "angle") || !check_length(&view[AREA], m, sizeof(double), "area") ||
        !check_length(&view[CONDITIONING], m, sizeof(double), "conditioning"))
        goto done;
    if (start < 0 || stop > m || start > stop) {
        PyErr_SetString(PyExc_ValueError, "_native: triangle range out of bounds");
        goto done;
    }
    const double *P = view[POSITIONS].buf, *T = view[UVS].buf, *N = view[NORMALS].buf;
    const int64_t *F = view[FACES].buf;
    double *tan = view[TANGENT].buf, *hand = view[HANDEDNESS].buf, *ang = view[ANGLE].buf;
    double *area = view[AREA].buf, *cond = view[CONDITIONING].buf;
    uint8_t *uvdeg = view[UV_DEGENERATE].buf, *posdeg = view[POSITION_DEGENERATE].buf;
    Py_ssize_t bad = -1;

#ifdef NATIVE_WIDE
    int wide = __builtin_cpu_supports("avx2");
#else
    int wide = 0;
#endif

    Py_BEGIN_ALLOW_THREADS
    /* A block of triangles at a time: the triangles' terms, each finite triangle's corner angles'
     * atan2 arguments kept (x in ang, y = twice its area beside), then the angles of the block's
     * corners, sixteen at once where the CPU has AVX2 (wide_atan2, the same bits as det_atan2). */
    double twice[3 * EXACT_BLOCK];
    uint8_t angled[EXACT_BLOCK];
    for (Py_ssize_t block = start; block < stop && bad < 0; block += EXACT_BLOCK) {
        Py_ssize_t block_end = stop - block < EXACT_BLOCK ? stop : block + EXACT_BLOCK;
        for (Py_ssize_t i = block; i < block_end; i++) {
            int64_t i0 = F[3 * i], i1 = F[3 * i + 1], i2 = F[3 * i + 2];
            if (i0 < 0 || i0 >= n || i1 < 0 || i1 >= n || i2 < 0 || i2 >= n) {
                bad = i;
                break;
            }
            const double *p0 = P + 3 * i0, *p1 = P + 3 * i1, *p2 = P + 3 * i2;
            const double *t0 = T + 2 * i0, *t1 = T + 2 * i1, *t2 = T + 2 * i2;
            double e1x = p1[0] - p0[0], e1y = p1[1] - p0[1], e1z = p1[2] - p0[2];
            double e2x = p2[0] - p0[0], e2y = p2[1] - p0[1], e2z = p2[2] - p0[2];
            double d1u = t1[0] - t0[0], d1v = t1[1] - t0[1];
            double d2u = t2[0] - t0[0], d2v = t2[1] - t0[1];

            double nx = e1y * e2z - e1z * e2y, ny = e1z * e2x - e1x * e2z, nz = e1x * e2y - e1y * e2x;
            double nl2 = nx * nx + ny * ny + nz * nz;
            double e1l2 = e1x * e1x + e1y * e1y + e1z * e1z;
            double e2l2 = e2x * e2x + e2y * e2y + e2z * e2z;
            double det = d1u * d2v - d2u * d1v;
            int finite = isfinite(nl2) && isfinite(det);
            int pdeg = !(nl2 > position_epsilon * position_epsilon * e1l2 * e2l2);

            double twice_area = sqrt(nl2);
            double e1de2 = e1x * e2x + e1y * e2y + e1z * e2z;
            /* the corner angles are atan2(twice_area, x) for these three x */
            double a0 = e1de2, a1 = e1l2 - e1de2, a2 = e2l2 - e1de2;

            double uvl2 = (d1u * d1u + d1v * d1v) * (d2u * d2u + d2v * d2v);
            int udeg = !(det * det > uv_epsilon * uv_epsilon * uvl2);
            udeg |= !finite;
            pdeg |= !finite;

            double s = sign_of(det);
            double a = d2v * s, b = d1v * s;
            double tx = e1x * a - e2x * b, ty = e1y * a - e2y * b, tz = e1z * a - e2z * b;
            double tl2 = tx * tx + ty * ty + tz * tz;
            double length = sqrt(tl2);
            /* dP/dv times |det|, for the conditioning of the UV map */
            double bx = (d1u * e2x - d2u * e1x) * s, by = (d1u * e2y - d2u * e1y) * s, bz = (d1u * e2z - d2u * e1z) * s;
            double b2 = bx * bx + by * by + bz * bz;
            double denominator = tl2 + b2;
            double ratio = denominator > 0.0 ? fabs(det) * twice_area / denominator : 0.0;
            double q = 2.0 * ratio / (1.0 + sqrt(fmax(0.0, 1.0 - 4.0 * ratio * ratio)));
            double conditioning = q / full_weight_ratio < 1.0 ? q / full_weight_ratio : 1.0;
            double divisor = length > 0.0 ? length : 1.0;
            tx /= divisor;
            ty /= divisor;
            tz /= divisor;
            if (udeg || pdeg) {
                tx = ty = tz = 0.0;
                conditioning = 0.0;
            }

            const double *n0 = N + 3 * i0, *n1 = N + 3 * i1, *n2 = N + 3 * i2;
            double fx = n0[0] + n1[0] + n2[0], fy = n0[1] + n1[1] + n2[1], fz = n0[2] + n1[2] + n2[2];
            double w = -s * sign_of(fx * nx + fy * ny + fz * nz);
            if (!(fabs(w) > 0.0)) w = 1.0; /* undecidable (0) or not finite (NaN): +1 */

            tan[3 * i] = tx;
            tan[3 * i + 1] = ty;
            tan[3 * i + 2] = tz;
            hand[i] = w;
            cond[i] = conditioning;
            uvdeg[i] = (uint8_t)udeg;
            posdeg[i] = (uint8_t)pdeg;
            angled[i - block] = (uint8_t)finite;
            if (finite) { /* the corner angles atan2(twice_area, a_k), below */
                ang[3 * i] = a0;
                ang[3 * i + 1] = a1;
                ang[3 * i + 2] = a2;
                twice[3 * (i - block)] = twice[3 * (i - block) + 1] = twice[3 * (i - block) + 2] = twice_area;
                area[i] = 0.5 * twice_area;
            } else { /* no angle, no area */
                ang[3 * i] = ang[3 * i + 1] = ang[3 * i + 2] = 0.0;
                twice[3 * (i - block)] = twice[3 * (i - block) + 1] = twice[3 * (i - block) + 2] = 0.0;
                area[i] = 0.0;
            }
        }
        if (bad >= 0) break;
        int64_t c = 3 * (int64_t)block, end = 3 * (int64_t)block_end;
#ifdef NATIVE_WIDE
        if (wide)
            for (; c + 4 * WIDE_GROUPS <= end; c += 4 * WIDE_GROUPS)
                exact_wide_angles(&atan_table, twice + (c - 3 * block), ang + c, angled + (c / 3 - block), c % 3);
#endif
        for (; c < end; c++)
            if (angled[c / 3 - block]) ang[c] = det_atan2(&atan_table, twice[c - 3 * block], ang[c]);
    }
    Py_END_ALLOW_THREADS

    result = none_unless_bad_index(bad, n);
done:
    release_views(view, VIEWS);
    return result;
}

/*
 * accumulate(faces, tangent, weight, degenerate, summed)
 *
 * faces (m, 3) i64 into k vertices, tangent (m, 3) f64 unit directions, weight (m, 3) f64 corner
 * weights, degenerate (m,) u8 (weight 0 where set), summed (k, 4) f64 zeroed by the caller:
 * summed[v, :3] += tangent * weight and summed[v, 3] += weight over every corner of v, corners
 * in face order (the order np.bincount adds them in).
 */
PyObject *accumulate(PyObject *self, PyObject *args)
{
    enum { FACES, TANGENT, WEIGHT, DEGENERATE, SUMMED, VIEWS };
    Py_buffer view[VIEWS];
    if (!PyArg_ParseTuple(args, "y*y*y*y*w*", &view[FACES], &view[TANGENT], &view[WEIGHT], &view[DEGENERATE], &view[SUMMED]))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t m = view[FACES].len / (3 * (Py_ssize_t)sizeof(int64_t));
    Py_ssize_t k = view[SUMMED].len / (4 * (Py_ssize_t)sizeof(double));
    if (!check_length(&view[FACES], 3 * m, sizeof(int64_t), "faces") ||
        !check_length(&view[TANGENT], 3 * m, sizeof(double), "tangent") ||
        !check_length(&view[WEIGHT], 3 * m, sizeof(double), "weight") || !check_length(&view[DEGENERATE], m, 1, "degenerate") ||
        !check_length(&view[SUMMED], 4 * k, sizeof(double), "summed"))
        goto done;
    const int64_t *F = view[FACES].buf;
    const double *tan = view[TANGENT].buf, *W = view[WEIGHT].buf;
    const uint8_t *deg = view[DEGENERATE].buf;
    double *S = view[SUMMED].buf;
    Py_ssize_t bad = -1;

    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < m && bad < 0; i++) {
        double tx = tan[3 * i], ty = tan[3 * i + 1], tz = tan[3 * i + 2];
        for (int c = 0; c < 3; c++) {
            int64_t v = F[3 * i + c];
            if (v < 0 || v >= k) {
                bad = i;
                break;
            }
            double w = deg[i] ? 0.0 : W[3 * i + c];
            double *s = S + 4 * v;
            s[0] += tx * w;
            s[1] += ty * w;
            s[2] += tz * w;
            s[3] += w;
        }
    }
    Py_END_ALLOW_THREADS

    result = none_unless_bad_index(bad, k);
done:
    release_views(view, VIEWS);
    return result;
}

/*
 * project(summed, normals, cancel_epsilon, tangents, valid) -> number of invalid vertices
 *
 * summed (k, 4) f64 from accumulate, normals (k, 3) f64 unit; writes tangents (k, 4) f64:
 * xyz = the sum made orthogonal to N (Gram-Schmidt) and unit, w = 1; valid (k,) u8 where the
 * summed weight is positive and the projected length exceeds cancel_epsilon times it.
 * tangents may be summed itself: each row is read whole before it is written.
 */
PyObject *project(PyObject *self, PyObject *args)
{
    enum { SUMMED, NORMALS, TANGENTS, VALID, VIEWS };
    Py_buffer view[VIEWS];
    double cancel;
    if (!PyArg_ParseTuple(args, "y*y*dw*w*", &view[SUMMED], &view[NORMALS], &cancel, &view[TANGENTS], &view[VALID]))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t k = view[SUMMED].len / (4 * (Py_ssize_t)sizeof(double));
    if (!check_length(&view[SUMMED], 4 * k, sizeof(double), "summed") ||
        !check_length(&view[NORMALS], 3 * k, sizeof(double), "normals") ||
        !check_length(&view[TANGENTS], 4 * k, sizeof(double), "tangents") || !check_length(&view[VALID], k, 1, "valid"))
        goto done;
    const double *S = view[SUMMED].buf, *N = view[NORMALS].buf;
    double *out = view[TANGENTS].buf;
    uint8_t *valid = view[VALID].buf;
    Py_ssize_t invalid = 0;

    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t j = 0; j < k; j++) {
        const double *s = S + 4 * j, *nv = N + 3 * j;
        double weight = s[3];
        double d = s[0] * nv[0] + s[1] * nv[1] + s[2] * nv[2];
        double px = s[0] - nv[0] * d, py = s[1] - nv[1] * d, pz = s[2] - nv[2] * d;
        double length = sqrt(px * px + py * py + pz * pz);
        double divisor = length > 0.0 ? length : 1.0;
        out[4 * j] = px / divisor;
        out[4 * j + 1] = py / divisor;
        out[4 * j + 2] = pz / divisor;
        out[4 * j + 3] = 1.0;
        int ok = weight > 0.0 && length > cancel * weight;
        valid[j] = (uint8_t)ok;
        invalid += !ok;
    }
    Py_END_ALLOW_THREADS

    result = PyLong_FromSsize_t(invalid);
done:
    release_views(view, VIEWS);
    return result;
}

/*
 * mikk_weld(positions, normals, uvs, welded): welded (n,) i64 gets, for each vertex, the lowest
 * index of the vertices whose position, normal and UV are bitwise equal to its own after
 * -0 is folded into +0; a vertex with a non-finite value is its own class.
 *
 * Each vertex's 8 values are hashed; the vertices are bucketed by the hash's top bits (a stable
 * counting sort, so each bucket in vertex order) and each bucket gets its own open-addressing
 * table, small enough to stay in cache, probed in vertex order, so a class's first member is its
 * lowest. A slot holds the hash beside the vertex, and only equal hashes compare the values.
 */
static uint64_t mix64(uint64_t x)
{
    x ^= x >> 33;
    x *= 0xff51afd7ed558ccdULL;
    x ^= x >> 33;
    x *= 0xc4ceb9fe1a85ec53ULL;
    x ^= x >> 33;
    return x;
}

static void weld_row(const double *P, const double *N, const double *T, int64_t i, double *row)
{
    for (int k = 0; k < 3; k++) {
        row[k] = P[3 * i + k] + 0.0; /* -0.0 + 0.0 == +0.0 */
        row[3 + k] = N[3 * i + k] + 0.0;
    }
    row[6] = T[2 * i] + 0.0;
    row[7] = T[2 * i + 1] + 0.0;
}

#define WELD_BUCKET_BITS 8 /* 256 buckets; a 1M-vertex mesh's tables are then 64 KiB each */

typedef struct {
    uint64_t hash;
    int64_t vertex;
} WeldSlot;

PyObject *mikk_weld(PyObject *self, PyObject *args)
{
    enum { POSITIONS, NORMALS, UVS, WELDED, VIEWS };
    Py_buffer view[VIEWS];
    if (!PyArg_ParseTuple(args, "y*y*y*w*", &view[POSITIONS], &view[NORMALS], &view[UVS], &view[WELDED]))
        return NULL;
    PyObject *result = NULL;
    uint64_t *hashes = NULL;
    int64_t *sorted = NULL;
    WeldSlot *table = NULL;
    Py_ssize_t n = view[POSITIONS].len / (3 * (Py_ssize_t)sizeof(double));
    if (!check_length(&view[POSITIONS], 3 * n, sizeof(double), "positions") ||
        !check_length(&view[NORMALS], 3 * n, sizeof(double), "normals") ||
        !check_length(&view[UVS], 2 * n, sizeof(double), "uvs") || !check_length(&view[WELDED], n, sizeof(int64_t), "welded"))
        goto done;
    const int buckets = 1 << WELD_BUCKET_BITS;
    size_t capacity = 16; /* per bucket: at least twice its share of the vertices */
    while (capacity * (size_t)buckets < 2 * (size_t)n) capacity <<= 1;
    hashes = PyMem_RawMalloc(((size_t)n + 1) * sizeof(uint64_t));
    sorted = PyMem_RawMalloc(((size_t)n + 1) * sizeof(int64_t));
    table = PyMem_RawMalloc(capacity * sizeof(WeldSlot));
    if (hashes == NULL || sorted == NULL || table == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    const double *P = view[POSITIONS].buf, *N = view[NORMALS].buf, *T = view[UVS].buf;
    int64_t *welded = view[WELDED].buf;
    int no_memory = 0;

    Py_BEGIN_ALLOW_THREADS
    int64_t start[(1 << WELD_BUCKET_BITS) + 1];
    memset(start, 0, sizeof start);
    for (Py_ssize_t i = 0; i < n; i++) {
        double row[8];
        weld_row(P, N, T, i, row);
        int finite = 1;
        uint64_t hash = 0x9e3779b97f4a7c15ULL;
        for (int k = 0; k < 8; k++) {
            finite &= isfinite(row[k]) != 0;
            uint64_t bits;
            memcpy(&bits, &row[k], sizeof bits);
            hash = mix64(hash ^ (bits + 0x9e3779b97f4a7c15ULL * (uint64_t)(k + 1)));
        }
        hashes[i] = hash;
        /* welded[i] < 0 marks a vertex with a non-finite value, in no bucket, until the end */
        welded[i] = finite ? i : -1;
        if (finite) start[(hash >> (64 - WELD_BUCKET_BITS)) + 1]++;
    }
    for (int b = 0; b < buckets; b++) start[b + 1] += start[b];
    {
        int64_t next[1 << WELD_BUCKET_BITS];
        memcpy(next, start, sizeof next);
        for (Py_ssize_t i = 0; i < n; i++)
            if (welded[i] >= 0) sorted[next[hashes[i] >> (64 - WELD_BUCKET_BITS)]++] = i;
    }
    for (Py_ssize_t i = 0; i < n; i++)
        if (welded[i] < 0) welded[i] = i;
    for (int b = 0; b < buckets && !no_memory; b++) {
        int64_t size = start[b + 1] - start[b];
        size_t cap = capacity;
        while (cap < 2 * (size_t)size) cap <<= 1;
        if (cap > capacity) { /* an unlucky bucket: a larger table */
            WeldSlot *larger = PyMem_RawRealloc(table, cap * sizeof(WeldSlot));
            if (larger == NULL) {
                no_memory = 1;
                break;
            }
            table = larger;
            capacity = cap;
        }
        for (size_t slot = 0; slot < cap; slot++) table[slot].vertex = -1;
        for (int64_t j = start[b]; j < start[b + 1]; j++) {
            int64_t i = sorted[j];
            uint64_t hash = hashes[i];
            size_t slot = (size_t)hash & (cap - 1);
            while (table[slot].vertex >= 0) {
                if (table[slot].hash == hash) {
                    double row[8], other[8];
                    weld_row(P, N, T, i, row);
                    weld_row(P, N, T, table[slot].vertex, other);
                    if (memcmp(row, other, sizeof row) == 0) {
                        welded[i] = table[slot].vertex;
                        break;
                    }
                }
                slot = (slot + 1) & (cap - 1);
            }
            if (table[slot].vertex < 0) {
                table[slot].vertex = i;
                table[slot].hash = hash;
            }
        }
    }
    Py_END_ALLOW_THREADS

    if (no_memory) {
        PyErr_NoMemory();
        goto done;
    }
    result = Py_None;
    Py_INCREF(result);
done:
    PyMem_RawFree(hashes);
    PyMem_RawFree(sorted);
    PyMem_RawFree(table);
    release_views(view, VIEWS);
    return result;
}

/*
 * mikk_adjacency(wv, active, n_keys, partner_of): the partner of every directed edge, as
 * mikktspace._adjacency defines it. wv (m, 3) i64 welded corner indices in [0, n_keys), active
 * (m,) u8, partner_of (3m,) i64 prefilled with -1 by the caller. Entry 3f + i is the edge from
 * corner i to corner i + 1 of an active triangle f; it is "forward" when its start index is not
 * above its end. Of one undirected edge, the k-th forward entry (in entry order) is glued to the
 * k-th backward one. Entries are bucketed by their smaller index (a counting sort, stable), and
 * each bucket is sorted by (larger index, direction, entry).
 */
typedef struct {
    int64_t hi;
    int64_t backward;
    int64_t entry;
} EdgeEntry;

static int edge_less(const EdgeEntry *a, const EdgeEntry *b)
{
    if (a->hi != b->hi) return a->hi < b->hi;
    if (a->backward != b->backward) return a->backward < b->backward;
    return a->entry < b->entry;
}

static int edge_compare(const void *x, const void *y)
{
    const EdgeEntry *a = x, *b = y;
    return edge_less(a, b) ? -1 : (edge_less(b, a) ? 1 : 0);
}

PyObject *mikk_adjacency(PyObject *self, PyObject *args)
{
    enum { WV, ACTIVE, PARTNER_OF, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t n_keys;
    if (!PyArg_ParseTuple(args, "y*y*nw*", &view[WV], &view[ACTIVE], &n_keys, &view[PARTNER_OF]))
        return NULL;
    PyObject *result = NULL;
    int64_t *start = NULL, *order = NULL;
    EdgeEntry *bucket = NULL;
    Py_ssize_t m = view[WV].len / (3 * (Py_ssize_t)sizeof(int64_t));
    if (!check_length(&view[WV], 3 * m, sizeof(int64_t), "wv") || !check_length(&view[ACTIVE], m, 1, "active") ||
        !check_length(&view[PARTNER_OF], 3 * m, sizeof(int64_t), "partner_of"))
        goto done;
    start = PyMem_RawCalloc((size_t)n_keys + 1, sizeof(int64_t));
    order = PyMem_RawMalloc((3 * (size_t)m + 1) * sizeof(int64_t));
    if (start == NULL || order == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    const int64_t *W = view[WV].buf;
    const uint8_t *active = view[ACTIVE].buf;
    int64_t *partner = view[PARTNER_OF].buf;
    Py_ssize_t bad = -1, largest = 0;
    int no_memory = 0;

    Py_BEGIN_ALLOW_THREADS
    /* count entries per smaller index, then lay the buckets out in entry order */
    for (Py_ssize_t f = 0; f < m && bad < 0; f++) {
        if (!active[f]) continue;
        for (int i = 0; i < 3; i++) {
            int64_t a = W[3 * f + i], b = W[3 * f + (i + 1) % 3];
            if (a < 0 || a >= n_keys || b < 0 || b >= n_keys) {
                bad = f;
                break;
            }
            start[(a < b ? a : b) + 1]++;
        }
    }
    if (bad < 0) {
        for (Py_ssize_t k = 0; k < n_keys; k++) {
            if (start[k + 1] > largest) largest = start[k + 1];
            start[k + 1] += start[k];
        }
        for (Py_ssize_t f = 0; f < m; f++) {
            if (!active[f]) continue;
            for (int i = 0; i < 3; i++) {
                int64_t a = W[3 * f + i], b = W[3 * f + (i + 1) % 3];
                order[start[a < b ? a : b]++] = 3 * f + i; /* start[k] now ends bucket k */
            }
        }
        bucket = malloc((size_t)(largest > 0 ? largest : 1) * sizeof(EdgeEntry));
        no_memory = bucket == NULL;
    }
    if (bad < 0 && !no_memory) {
        int64_t begin = 0;
        for (Py_ssize_t k = 0; k < n_keys; k++) {
            int64_t end = start[k], size = end - begin;
            for (int64_t j = 0; j < size; j++) {
                int64_t e = order[begin + j];
                int64_t a = W[e], b = W[3 * (e / 3) + (e % 3 + 1) % 3];
                EdgeEntry item = {a < b ? b : a, a > b, e};
                /* insertion sort for the usual few entries, qsort below for large buckets */
                int64_t slot = j;
                if (size <= 32)
                    while (slot > 0 && edge_less(&item, &bucket[slot - 1])) {
                        bucket[slot] = bucket[slot - 1];
                        slot--;
                    }
                bucket[slot] = item;
            }
            if (size > 32) qsort(bucket, (size_t)size, sizeof(EdgeEntry), edge_compare);
            /* runs of one larger index: forward entries, then backward ones, each in entry order */
            for (int64_t j = 0; j < size;) {
                int64_t run_end = j, forward = 0;
                while (run_end < size && bucket[run_end].hi == bucket[j].hi) {
                    forward += !bucket[run_end].backward;
                    run_end++;
                }
                int64_t backward = run_end - j - forward;
                for (int64_t r = 0; r < forward && r < backward; r++) {
                    int64_t x = bucket[j + r].entry, y = bucket[j + forward + r].entry;
                    partner[x] = y;
                    partner[y] = x;
                }
                j = run_end;
            }
            begin = end;
        }
    }
    Py_END_ALLOW_THREADS

    if (bad >= 0) {
        PyErr_Format(PyExc_IndexError, "_native: triangle %zd has a welded index outside [0, %zd)", bad, n_keys);
        goto done;
    }
    if (no_memory) {
        PyErr_NoMemory();
        goto done;
    }
    result = Py_None;
    Py_INCREF(result);
done:
    free(bucket);
    PyMem_RawFree(start);
    PyMem_RawFree(order);
    release_views(view, VIEWS);
    return result;
}

/*
 * mikk_triangles(positions, uvs, faces, start, stop, tangent_dir, flags, flt_min): the per-triangle terms
 * of tangents/mikktspace.py for triangles [start, stop), on MikkTSpace's v-up UVs: the unit
 * tangent direction (m, 3) f64 (0 where not finite) and flags (m,) u8 with bit 1 degenerate
 * (two equal positions or a non-finite one), 2 orientation-preserving (UV determinant > 0),
 * 4 nonzero UV area (> flt_min), 8 "groups with anything".
 */
PyObject *mikk_triangles(PyObject *self, PyObject *args)
{
    enum { POSITIONS, UVS, FACES, TANGENT_DIR, FLAGS, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t start, stop;
    double flt_min;
    if (!PyArg_ParseTuple(args, "y*y*y*nnw*w*d", &view[POSITIONS], &view[UVS], &view[FACES], &start, &stop, &view[TANGENT_DIR],
                          &view[FLAGS], &flt_min))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t n = view[POSITIONS].len / (3 * (Py_ssize_t)sizeof(double));
    Py_ssize_t m = view[FACES].len / (3 * (Py_ssize_t)sizeof(int64_t));
    if (!check_length(&view[POSITIONS], 3 * n, sizeof(double), "positions") ||
        !check_length(&view[UVS], 2 * n, sizeof(double), "uvs") || !check_length(&view[FACES], 3 * m, sizeof(int64_t), "faces") ||
        !check_length(&view[TANGENT_DIR], 3 * m, sizeof(double), "tangent_dir") || !check_length(&view[FLAGS], m, 1, "flags"))
        goto done;
    if (start < 0 || stop > m || start > stop) {
        PyErr_SetString(PyExc_ValueError, "_native: triangle range out of bounds");
        goto done;
    }
    const double *P = view[POSITIONS].buf, *T = view[UVS].buf;
    const int64_t *F = view[FACES].buf;
    double *tan = view[TANGENT_DIR].buf;
    uint8_t *flags = view[FLAGS].buf;
    Py_ssize_t bad = -1;

    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t f = start; f < stop; f++) {
        int64_t i0 = F[3 * f], i1 = F[3 * f + 1], i2 = F[3 * f + 2];
        if (i0 < 0 || i0 >= n || i1 < 0 || i1 >= n || i2 < 0 || i2 >= n) {
            bad = f;
            break;
        }
        const double *p0 = P + 3 * i0, *p1 = P + 3 * i1, *p2 = P + 3 * i2;
        int same01 = p0[0] == p1[0] && p0[1] == p1[1] && p0[2] == p1[2];
        int same02 = p0[0] == p2[0] && p0[1] == p2[1] && p0[2] == p2[2];
        int same12 = p1[0] == p2[0] && p1[1] == p2[1] && p1[2] == p2[2];
        /* the numpy version's test: the sum of the nine coordinates, left to right */
        double total = p0[0] + p0[1] + p0[2] + p1[0] + p1[1] + p1[2] + p2[0] + p2[1] + p2[2];
        int degenerate = same01 || same02 || same12 || !isfinite(total);

        double d1[3] = {p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]};
        double d2[3] = {p2[0] - p0[0], p2[1] - p0[1], p2[2] - p0[2]};
        const double *t0 = T + 2 * i0, *t1 = T + 2 * i1, *t2 = T + 2 * i2;
        double t21u = t1[0] - t0[0], t21v = t1[1] - t0[1];
        double t31u = t2[0] - t0[0], t31v = t2[1] - t0[1];
        double det = t21u * t31v - t21v * t31u;
        double os[3], ot[3];
        for (int k = 0; k < 3; k++) {
            os[k] = t31v * d1[k] - t21v * d2[k];
            ot[k] = -t31u * d1[k] + t21u * d2[k];
        }
        int preserving = det > 0.0;
        double area = fabs(det);
        int nonzero_area = area > flt_min;
        double len_os = sqrt(os[0] * os[0] + os[1] * os[1] + os[2] * os[2]);
        double len_ot = sqrt(ot[0] * ot[0] + ot[1] * ot[1] + ot[2] * ot[2]);
        double scale = len_os > flt_min ? (preserving ? 1.0 : -1.0) / (len_os > 0.0 ? len_os : 1.0) : 1.0;
        double td[3] = {os[0] * scale, os[1] * scale, os[2] * scale};
        double safe_area = nonzero_area ? area : 1.0;
        double mag_s = nonzero_area ? len_os / safe_area : 0.0;
        double mag_t = nonzero_area ? len_ot / safe_area : 0.0;
        int finite_t = isfinite(td[0] + td[1] + td[2]);
        int with_any = !(nonzero_area && mag_s > flt_min && mag_t > flt_min) || !finite_t;
        if (!finite_t) td[0] = td[1] = td[2] = 0.0;
        tan[3 * f] = td[0];
        tan[3 * f + 1] = td[1];
        tan[3 * f + 2] = td[2];
        flags[f] = (uint8_t)(degenerate | (preserving << 1) | (nonzero_area << 2) | (with_any << 3));
    }
    Py_END_ALLOW_THREADS

    result = none_unless_bad_index(bad, n);
done:
    release_views(view, VIEWS);
    return result;
}

/*
 * components(nodes, rows, cols, labels) -> number of components
 *
 * Connected components of the undirected graph on `nodes` nodes with edges rows[e] - cols[e]
 * (i64 each): labels (nodes,) i64 gets each node's component, numbered in the order of the
 * components' smallest nodes, which is scipy.sparse.csgraph.connected_components' numbering.
 * Union-find: every root is the smallest node of its set (the larger root is attached to the
 * smaller), with path halving.
 */
static int64_t find_root(int64_t *parent, int64_t x)
{
    while (parent[x] != x) {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    return x;
}

PyObject *components(PyObject *self, PyObject *args)
{
    enum { ROWS, COLS, LABELS, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t nodes;
    if (!PyArg_ParseTuple(args, "ny*y*w*", &nodes, &view[ROWS], &view[COLS], &view[LABELS]))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t edges = view[ROWS].len / (Py_ssize_t)sizeof(int64_t);
    if (nodes < 0 || nodes > PY_SSIZE_T_MAX / (Py_ssize_t)sizeof(int64_t)) {
        PyErr_SetString(PyExc_ValueError, "_native: node count out of range");
        goto done;
    }
    if (!check_length(&view[ROWS], edges, sizeof(int64_t), "rows") ||
        !check_length(&view[COLS], edges, sizeof(int64_t), "cols") ||
        !check_length(&view[LABELS], nodes, sizeof(int64_t), "labels"))
        goto done;
    const int64_t *R = view[ROWS].buf, *C = view[COLS].buf;
    int64_t *label = view[LABELS].buf; /* used as the parent array first */
    Py_ssize_t bad = -1, count = 0;

    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < nodes; i++) label[i] = i;
    for (Py_ssize_t e = 0; e < edges; e++) {
        int64_t a = R[e], b = C[e];
        if (a < 0 || a >= nodes || b < 0 || b >= nodes) {
            bad = e;
            break;
        }
        a = find_root(label, a);
        b = find_root(label, b);
        if (a < b) label[b] = a;
        else if (b < a) label[a] = b;
    }
    if (bad < 0) {
        /* Every parent is smaller than its child (roots are their set's minimum, and halving
         * only moves a node to an ancestor), so in increasing order a node's parent already
         * holds its component number: a root takes the next number, any other node its
         * parent's. */
        for (Py_ssize_t i = 0; i < nodes; i++)
            label[i] = label[i] == i ? count++ : label[label[i]];
    }
    Py_END_ALLOW_THREADS

    if (bad >= 0) {
        PyErr_Format(PyExc_IndexError, "_native: edge %zd joins a node outside [0, %zd)", bad, nodes);
        goto done;
    }
    result = PyLong_FromSsize_t(count);
done:
    release_views(view, VIEWS);
    return result;
}

/*
 * The MikkTSpace evaluation where triangles group with anything (tangents/mikktspace.py's
 * group_sums; the corner weights are _mikk.c's mikk_corner_weights):
 *
 * mikk_sums(normals, faces, tangent_dir, weights, group, use, summed, flt_min): per corner slot k, the
 * triangle's unit tangent direction projected on the corner's normal plane (made unit if longer
 * than flt_min), times the corner's weight (weights (3m,), corner 3f + k), summed into its group
 * in triangle order (what np.bincount does), and the three slot sums added to summed ((groups, 3)
 * f64, zeroed by the caller) in slot order. Corners of triangles without use or without a group
 * (< 0) add nothing.
 */
PyObject *mikk_sums(PyObject *self, PyObject *args)
{
    enum { NORMALS, FACES, TANGENT_DIR, WEIGHTS, GROUP, USE_FACE, SUMMED, VIEWS };
    Py_buffer view[VIEWS];
    double flt_min;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*y*w*d", &view[NORMALS], &view[FACES], &view[TANGENT_DIR], &view[WEIGHTS], &view[GROUP],
                          &view[USE_FACE], &view[SUMMED], &flt_min))
        return NULL;
    PyObject *result = NULL;
    double *partial = NULL;
    Py_ssize_t n = view[NORMALS].len / (3 * (Py_ssize_t)sizeof(double));
    Py_ssize_t m = view[FACES].len / (3 * (Py_ssize_t)sizeof(int64_t));
    Py_ssize_t groups = view[SUMMED].len / (3 * (Py_ssize_t)sizeof(double));
    if (!check_length(&view[NORMALS], 3 * n, sizeof(double), "normals") ||
        !check_length(&view[FACES], 3 * m, sizeof(int64_t), "faces") ||
        !check_length(&view[TANGENT_DIR], 3 * m, sizeof(double), "tangent_dir") ||
        !check_length(&view[WEIGHTS], 3 * m, sizeof(double), "weights") ||
        !check_length(&view[GROUP], 3 * m, sizeof(int64_t), "group") || !check_length(&view[USE_FACE], m, 1, "use") ||
        !check_length(&view[SUMMED], 3 * groups, sizeof(double), "summed"))
        goto done;
    partial = PyMem_RawCalloc(groups > 0 ? 3 * (size_t)groups : 1, sizeof(double));
    if (partial == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    const double *N = view[NORMALS].buf, *tangent = view[TANGENT_DIR].buf, *W = view[WEIGHTS].buf;
    const int64_t *F = view[FACES].buf, *G = view[GROUP].buf;
    const uint8_t *use = view[USE_FACE].buf;
    double *summed = view[SUMMED].buf;
    Py_ssize_t bad = -1;

    Py_BEGIN_ALLOW_THREADS
    for (int k = 0; k < 3 && bad < 0; k++) {
        for (Py_ssize_t f = 0; f < m; f++) {
            int64_t g = G[3 * f + k];
            if (!use[f] || g < 0) continue;
            int64_t vertex = F[3 * f + k];
            if (g >= groups || vertex < 0 || vertex >= n) {
                bad = f;
                break;
            }
            double vos[3];
            project_unit(tangent + 3 * f, N + 3 * vertex, flt_min, vos);
            double w = W[3 * f + k];
            double *s = partial + 3 * g;
            s[0] += w * vos[0];
            s[1] += w * vos[1];
            s[2] += w * vos[2];
        }
        for (Py_ssize_t i = 0; i < 3 * groups; i++) {
            summed[i] += partial[i];
            partial[i] = 0.0;
        }
    }
    Py_END_ALLOW_THREADS

    if (bad >= 0) {
        PyErr_Format(PyExc_IndexError, "_native: triangle %zd has a vertex or group index out of range", bad);
        goto done;
    }
    result = Py_None;
    Py_INCREF(result);
done:
    PyMem_RawFree(partial);
    release_views(view, VIEWS);
    return result;
}

/*
 * tangent_contract(tangents, faces, unit_tolerance) -> (non_finite, off_unit, w_not_unit, w_differs)
 *
 * contract.contract_terms compiled: tangents (k, 4) f64, faces (3m,) i64 indices into them (a
 * negative one counts from the end, as numpy's take; outside [-k, k) an IndexError). non_finite:
 * some value is not finite; off_unit: how many rows have a non-finite xyz or
 * |sqrt(x x + y y + z z) - 1| >= unit_tolerance (the numpy order of operations); w_not_unit: some
 * w is neither 1 nor -1; w_differs: some triangle's three corners do not have the same w.
 */
PyObject *tangent_contract(PyObject *self, PyObject *args)
{
    enum { TANGENTS, FACES, VIEWS };
    Py_buffer view[VIEWS];
    double tolerance;
    if (!PyArg_ParseTuple(args, "y*y*d", &view[TANGENTS], &view[FACES], &tolerance)) return NULL;
    PyObject *result = NULL;
    Py_ssize_t k = view[TANGENTS].len / (4 * (Py_ssize_t)sizeof(double));
    Py_ssize_t corners = view[FACES].len / (Py_ssize_t)sizeof(int64_t), m = corners / 3;
    if (!check_length(&view[TANGENTS], 4 * k, sizeof(double), "tangents") || !check_length(&view[FACES], 3 * m, sizeof(int64_t), "faces"))
        goto done;
    const double *T = view[TANGENTS].buf;
    const int64_t *F = view[FACES].buf;
    int non_finite = 0, w_not_unit = 0, w_differs = 0;
    Py_ssize_t off_unit = 0, bad = -1;

    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t j = 0; j < k; j++) {
        const double *t = T + 4 * j;
        int row_finite = isfinite(t[0]) && isfinite(t[1]) && isfinite(t[2]);
        non_finite |= !row_finite || !isfinite(t[3]);
        double squared = t[0] * t[0] + t[1] * t[1];
        squared += t[2] * t[2];
        off_unit += !row_finite || fabs(sqrt(squared) - 1.0) >= tolerance;
        w_not_unit |= !(t[3] == 1.0 || t[3] == -1.0);
    }
    for (Py_ssize_t f = 0; f < m && bad < 0; f++) {
        double w[3];
        for (int i = 0; i < 3; i++) {
            int64_t v = F[3 * f + i];
            if (v < 0) v += k;
            if (v < 0 || v >= k) {
                bad = 3 * f + i;
                break;
            }
            w[i] = T[4 * v + 3];
        }
        if (bad < 0) w_differs |= !(w[0] == w[1] && w[0] == w[2]);
    }
    Py_END_ALLOW_THREADS

    if (bad >= 0) {
        PyErr_Format(PyExc_IndexError, "tangent_contract: index %lld is out of bounds for %zd tangents", (long long)F[bad], k);
        goto done;
    }
    result = Py_BuildValue("(OnOO)", non_finite ? Py_True : Py_False, off_unit, w_not_unit ? Py_True : Py_False,
                           w_differs ? Py_True : Py_False);
done:
    release_views(view, VIEWS);
    return result;
}

/*
 * vector_checks(values, width, threshold) -> (non_unit, bad_w)
 *
 * repair.vector_checks compiled, on float32 values (k, width), width 3 or 4 (a NORMAL or a
 * TANGENT as written): non_unit counts the rows whose xyz, in float64, has
 * |sqrt((x x + y y) + z z) - 1| > threshold (NaN is not counted: it compares false, as numpy's);
 * bad_w, with width 4, the rows whose w is neither 1 nor -1 (NaN included).
 */
PyObject *vector_checks(PyObject *self, PyObject *args)
{
    enum { VALUES, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t width;
    double threshold;
    if (!PyArg_ParseTuple(args, "y*nd", &view[VALUES], &width, &threshold)) return NULL;
    PyObject *result = NULL;
    if (width != 3 && width != 4) {
        PyErr_SetString(PyExc_ValueError, "vector_checks: width must be 3 or 4");
        goto done;
    }
    Py_ssize_t k = view[VALUES].len / (width * (Py_ssize_t)sizeof(float));
    if (!check_length(&view[VALUES], width * k, sizeof(float), "values")) goto done;
    const float *V = view[VALUES].buf;
    Py_ssize_t non_unit = 0, bad_w = 0;

    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t j = 0; j < k; j++) {
        const float *v = V + width * j;
        double x = v[0], y = v[1], z = v[2];
        double length = sqrt(x * x + y * y + z * z);
        non_unit += fabs(length - 1.0) > threshold;
        if (width == 4) {
            double w = v[3];
            bad_w += !(w == 1.0 || w == -1.0);
        }
    }
    Py_END_ALLOW_THREADS

    result = Py_BuildValue("(nn)", non_unit, bad_w);
done:
    release_views(view, VIEWS);
    return result;
}
