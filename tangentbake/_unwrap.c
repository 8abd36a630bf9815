/*
 * The unwrap's partition, compiled: tangentbake/ingest/unwrap.py's partition (its numpy twin,
 * and the rules) calls unwrap_partition() below for a mesh of more than `limit` triangles.
 *
 * A part is a range [lo, hi) of four orders of its triangles: by centroid x, y and z (each the
 * stable sort of the whole column, restricted to the part) and by index. A part stops where it
 * holds at most `limit` triangles or, with `planar`, where it holds at most `planar_max` and its
 * projection onto the plane of its mean normal is a good chart (near_planar below); otherwise
 * it splits along the longest axis of its centroids' box (the first of equal ones) into the
 * size / 2 triangles first in that axis's order and the rest, every order split stably (each
 * half keeps the order it had), which is what the numpy version's regrouping gives. The numpy
 * version works depth by depth, this one part by part; the parts are the same, and both are
 * numbered by their first triangle afterwards (in Python), so the answer is the same.
 *
 * near_planar sums over the part's triangles in index order, the products and sums written as
 * numpy's (arrays.dot: (x x + y y) + z z; np.bincount: a running sum from 0 in index order;
 * np.maximum propagates NaN), and the module is compiled without floating-point contraction, so
 * every comparison sees the same bits. The bounds (PLANAR_COS, PLANAR_LOG_STRETCH) arrive from
 * Python.
 *
 * unwrap_orders() is the stable argsort of each centroid column (np.argsort(kind="stable")): a
 * least-significant-digit radix sort, stable by construction, of each value's bits mapped to an
 * unsigned key in the order of the values (-0.0 taken as 0.0 and every NaN as one NaN after
 * +inf, as numpy orders them; equal values keep their index order).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <stdlib.h>

#include "_native.h"

typedef struct {
    const double *column[3];
    int64_t *order[4]; /* x, y, z, index */
    const double *normals, *areas, *weighted;
    int64_t limit, planar_max, group_limit;
    int planar;
    double planar_cos, planar_log_stretch;
    int64_t *leaf, *group;
    uint8_t *flat;
    int64_t *scratch;
    uint8_t *upper;
    int64_t leaves, groups;
} Split;

/* unwrap._planarity's test of one part, its triangles `index` ascending. */
static int near_planar(const Split *s, const int64_t *index, int64_t count)
{
    double mx = 0.0, my = 0.0, mz = 0.0;
    for (int64_t i = 0; i < count; i++) {
        const double *w = s->weighted + 3 * index[i];
        mx += w[0];
        my += w[1];
        mz += w[2];
    }
    double length = sqrt(mx * mx + my * my + mz * mz);
    if (length > 0.0) {
        mx = mx / length;
        my = my / length;
        mz = mz / length;
    } else {
        mx = my = mz = 0.0;
    }
    double lowest = INFINITY, total = 0.0, projected = 0.0;
    int nan = 0;
    for (int64_t i = 0; i < count; i++) {
        const double *n = s->normals + 3 * index[i];
        double cosine = n[0] * mx + n[1] * my + n[2] * mz;
        double area = s->areas[index[i]];
        if (isnan(cosine)) nan = 1;
        else if (cosine < lowest) lowest = cosine;
        total += area;
        projected += area * cosine;
    }
    double share = total / projected, spread = 0.0;
    for (int64_t i = 0; i < count; i++) {
        const double *n = s->normals + 3 * index[i];
        double cosine = n[0] * mx + n[1] * my + n[2] * mz;
        double ratio = (cosine < s->planar_cos ? s->planar_cos : cosine) * share;
        spread += s->areas[index[i]] * fabs(ratio - 1.0 / ratio);
    }
    spread = spread / (2.0 * total);
    return !nan && lowest >= s->planar_cos && spread <= s->planar_log_stretch && total > 0.0;
}

/* Order `which` of [lo, hi) stably split: the triangles not marked upper, then the upper ones. */
static void split_order(Split *s, int which, int64_t lo, int64_t hi)
{
    int64_t *order = s->order[which], *scratch = s->scratch;
    int64_t low = lo, high = 0;
    for (int64_t i = lo; i < hi; i++) {
        int64_t t = order[i];
        if (s->upper[t]) scratch[high++] = t;
        else order[low++] = t;
    }
    memcpy(order + low, scratch, (size_t)high * sizeof(int64_t));
}

static void split(Split *s, int64_t lo, int64_t hi, int grouped)
{
    int64_t size = hi - lo;
    int small = size <= s->limit, flat = 0;
    if (s->planar && size <= s->planar_max) {
        flat = near_planar(s, s->order[3] + lo, size);
        small |= flat;
    }
    if (s->group_limit >= 0 && !grouped && (small || size <= s->group_limit)) {
        for (int64_t i = lo; i < hi; i++) s->group[s->order[3][i]] = s->groups;
        s->groups++;
        grouped = 1;
    }
    if (small) {
        for (int64_t i = lo; i < hi; i++) s->leaf[s->order[3][i]] = s->leaves;
        s->flat[s->leaves++] = (uint8_t)flat;
        return;
    }
    int axis = 0;
    double extent[3];
    for (int a = 0; a < 3; a++) extent[a] = s->column[a][s->order[a][hi - 1]] - s->column[a][s->order[a][lo]];
    if (extent[1] > extent[axis]) axis = 1;
    if (extent[2] > extent[axis]) axis = 2;
    int64_t half = size / 2;
    for (int64_t i = lo; i < hi; i++) s->upper[s->order[axis][i]] = i - lo >= half;
    for (int which = 0; which < 4; which++)
        if (which != axis) split_order(s, which, lo, hi);
    split(s, lo, lo + half, grouped);
    split(s, lo + half, hi, grouped);
}

/* unwrap_partition(columns (3, m) float64, orders (4, m) int64 (written), normals (m, 3),
 * areas (m,), weighted (m, 3), limit, planar, planar_max, group_limit (-1: none), planar_cos,
 * planar_log_stretch, leaf (m,) int64 out, flat (m,) uint8 out, group (m,) int64 out) ->
 * (leaves, groups): each triangle's part and group, numbered in the order they were made. */
PyObject *unwrap_partition(PyObject *self, PyObject *args)
{
    enum { COLUMNS, ORDERS, NORMALS, AREAS, WEIGHTED, LEAF, FLAT, GROUP, VIEWS };
    Py_buffer view[VIEWS];
    long long limit, planar_max, group_limit;
    int planar;
    double planar_cos, planar_log_stretch;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*w*y*y*y*LpLLddw*w*w*", &view[COLUMNS], &view[ORDERS], &view[NORMALS], &view[AREAS], &view[WEIGHTED],
                          &limit, &planar, &planar_max, &group_limit, &planar_cos, &planar_log_stretch, &view[LEAF], &view[FLAT],
                          &view[GROUP]))
        return NULL;
    PyObject *result = NULL;
    const char *caller = "_native.unwrap_partition";
    Py_ssize_t m = view[AREAS].len / (Py_ssize_t)sizeof(double);
    if (!check_length_of(caller, &view[COLUMNS], 3 * m, sizeof(double), "columns") ||
        !check_length_of(caller, &view[ORDERS], 4 * m, sizeof(int64_t), "orders") ||
        !check_length_of(caller, &view[NORMALS], 3 * m, sizeof(double), "normals") ||
        !check_length_of(caller, &view[AREAS], m, sizeof(double), "areas") ||
        !check_length_of(caller, &view[WEIGHTED], 3 * m, sizeof(double), "weighted") ||
        !check_length_of(caller, &view[LEAF], m, sizeof(int64_t), "leaf") ||
        !check_length_of(caller, &view[FLAT], m, sizeof(uint8_t), "flat") ||
        !check_length_of(caller, &view[GROUP], m, sizeof(int64_t), "group"))
        goto done;
    if (limit < 1 || m < 1) {
        PyErr_Format(PyExc_ValueError, "%s: limit %lld for %zd triangles", caller, limit, m);
        goto done;
    }
    int64_t *orders = view[ORDERS].buf;
    for (Py_ssize_t i = 0; i < 4 * m; i++) {
        if (orders[i] < 0 || orders[i] >= m) {
            PyErr_Format(PyExc_ValueError, "%s: an order holds %lld, outside 0..%zd", caller, (long long)orders[i], m - 1);
            goto done;
        }
    }
    Split s;
    const double *columns = view[COLUMNS].buf;
    for (int a = 0; a < 3; a++) s.column[a] = columns + a * m;
    for (int a = 0; a < 4; a++) s.order[a] = orders + a * m;
    s.normals = view[NORMALS].buf;
    s.areas = view[AREAS].buf;
    s.weighted = view[WEIGHTED].buf;
    s.limit = limit;
    s.planar_max = planar_max;
    s.group_limit = group_limit;
    s.planar = planar;
    s.planar_cos = planar_cos;
    s.planar_log_stretch = planar_log_stretch;
    s.leaf = view[LEAF].buf;
    s.flat = view[FLAT].buf;
    s.group = view[GROUP].buf;
    s.leaves = s.groups = 0;
    s.scratch = malloc((size_t)m * sizeof(int64_t));
    s.upper = malloc((size_t)m);
    if (s.scratch == NULL || s.upper == NULL) {
        free(s.scratch);
        free(s.upper);
        PyErr_NoMemory();
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS
    split(&s, 0, m, 0);
    Py_END_ALLOW_THREADS
    free(s.scratch);
    free(s.upper);
    result = Py_BuildValue("LL", (long long)s.leaves, (long long)s.groups);
done:
    release_views(view, VIEWS);
    return result;
}

/* The unsigned key of a double in the order numpy sorts doubles. */
static inline uint64_t order_key(double value)
{
    uint64_t bits;
    if (value == 0.0) value = 0.0;
    if (isnan(value)) bits = UINT64_C(0x7ff8000000000000);
    else memcpy(&bits, &value, sizeof bits);
    return (bits >> 63) ? ~bits : bits | (UINT64_C(1) << 63);
}

/* unwrap_orders(columns (k, m) float64, orders (k, m) int64 out): the stable argsort of each row. */
PyObject *unwrap_orders(PyObject *self, PyObject *args)
{
    enum { COLUMNS, ORDERS, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t rows;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*nw*", &view[COLUMNS], &rows, &view[ORDERS])) return NULL;
    PyObject *result = NULL;
    const char *caller = "_native.unwrap_orders";
    if (rows < 1) {
        PyErr_Format(PyExc_ValueError, "%s: %zd rows", caller, rows);
        goto done;
    }
    Py_ssize_t m = view[COLUMNS].len / (Py_ssize_t)sizeof(double) / rows;
    if (!check_length_of(caller, &view[COLUMNS], rows * m, sizeof(double), "columns") ||
        !check_length_of(caller, &view[ORDERS], rows * m, sizeof(int64_t), "orders"))
        goto done;
    if ((uint64_t)m >= UINT32_MAX) {
        PyErr_Format(PyExc_ValueError, "%s: %zd values, more than the counts hold", caller, m);
        goto done;
    }
    uint64_t *keys = malloc((size_t)(2 * m + 1) * sizeof(uint64_t));
    int64_t *spare = malloc((size_t)(m + 1) * sizeof(int64_t));
    uint32_t *count = malloc((size_t)65536 * sizeof(uint32_t));
    if (keys == NULL || spare == NULL || count == NULL) {
        free(keys);
        free(spare);
        free(count);
        PyErr_NoMemory();
        goto done;
    }
    const double *columns = view[COLUMNS].buf;
    int64_t *orders = view[ORDERS].buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t r = 0; r < rows; r++) {
        const double *column = columns + r * m;
        uint64_t *key = keys, *key_to = keys + m;
        int64_t *index = orders + r * m, *index_to = spare;
        for (Py_ssize_t i = 0; i < m; i++) {
            key[i] = order_key(column[i]);
            index[i] = i;
        }
        for (int shift = 0; shift < 64; shift += 16) {
            memset(count, 0, 65536 * sizeof(uint32_t));
            for (Py_ssize_t i = 0; i < m; i++) count[(key[i] >> shift) & 0xffff]++;
            if (m && count[(key[0] >> shift) & 0xffff] == (uint32_t)m) continue; /* one digit: the order stays */
            uint32_t total = 0;
            for (int d = 0; d < 65536; d++) {
                uint32_t c = count[d];
                count[d] = total;
                total += c;
            }
            for (Py_ssize_t i = 0; i < m; i++) {
                uint32_t at = count[(key[i] >> shift) & 0xffff]++;
                key_to[at] = key[i];
                index_to[at] = index[i];
            }
            uint64_t *k = key;
            key = key_to;
            key_to = k;
            int64_t *x = index;
            index = index_to;
            index_to = x;
        }
        if (index != orders + r * m) memcpy(orders + r * m, index, (size_t)m * sizeof(int64_t));
    }
    Py_END_ALLOW_THREADS
    free(keys);
    free(spare);
    free(count);
    result = Py_None;
    Py_INCREF(result);
done:
    release_views(view, VIEWS);
    return result;
}

/* unwrap_unions(normals (m, 3), areas (m,), weighted (m, 3), piece (m,) int64, pieces, a (k,), b (k,),
 * order (m,), start (pieces,), count (pieces,), planar_cos, bound, passed (k,) uint8 out): unwrap.py's
 * _union_planarity. Each piece's sums run over its triangles in index order (np.bincount), each
 * union's over a's triangles then b's in `order` (its repeat and bincount), in the same
 * operations as the numpy expressions. */
PyObject *unwrap_unions(PyObject *self, PyObject *args)
{
    enum { NORMALS, AREAS, WEIGHTED, PIECE, A, B, ORDER, START, COUNT, PASSED, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t pieces;
    double planar_cos, bound;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*y*y*ny*y*y*y*y*ddw*", &view[NORMALS], &view[AREAS], &view[WEIGHTED], &view[PIECE], &pieces, &view[A],
                          &view[B], &view[ORDER], &view[START], &view[COUNT], &planar_cos, &bound, &view[PASSED]))
        return NULL;
    PyObject *result = NULL;
    const char *caller = "_native.unwrap_unions";
    Py_ssize_t m = view[AREAS].len / (Py_ssize_t)sizeof(double);
    Py_ssize_t k = view[A].len / (Py_ssize_t)sizeof(int64_t);
    if (pieces < 0) {
        PyErr_Format(PyExc_ValueError, "%s: %zd pieces", caller, pieces);
        goto done;
    }
    if (!check_length_of(caller, &view[NORMALS], 3 * m, sizeof(double), "normals") ||
        !check_length_of(caller, &view[WEIGHTED], 3 * m, sizeof(double), "weighted") ||
        !check_length_of(caller, &view[PIECE], m, sizeof(int64_t), "piece") ||
        !check_length_of(caller, &view[B], k, sizeof(int64_t), "b") ||
        !check_length_of(caller, &view[ORDER], m, sizeof(int64_t), "order") ||
        !check_length_of(caller, &view[START], pieces, sizeof(int64_t), "start") ||
        !check_length_of(caller, &view[COUNT], pieces, sizeof(int64_t), "count") ||
        !check_length_of(caller, &view[PASSED], k, sizeof(uint8_t), "passed"))
        goto done;
    const double *normals = view[NORMALS].buf, *areas = view[AREAS].buf, *weighted = view[WEIGHTED].buf;
    const int64_t *piece = view[PIECE].buf, *a = view[A].buf, *b = view[B].buf, *order = view[ORDER].buf;
    const int64_t *start = view[START].buf, *count = view[COUNT].buf;
    uint8_t *passed = view[PASSED].buf;
    for (Py_ssize_t t = 0; t < m; t++) {
        if (piece[t] < 0 || piece[t] >= pieces || order[t] < 0 || order[t] >= m) {
            PyErr_Format(PyExc_ValueError, "%s: a piece or an order entry out of range", caller);
            goto done;
        }
    }
    for (Py_ssize_t p = 0; p < pieces; p++) {
        if (start[p] < 0 || count[p] < 0 || start[p] > m - count[p]) {
            PyErr_Format(PyExc_ValueError, "%s: piece %zd's run out of range", caller, p);
            goto done;
        }
    }
    for (Py_ssize_t i = 0; i < k; i++) {
        if (a[i] < 0 || a[i] >= pieces || b[i] < 0 || b[i] >= pieces) {
            PyErr_Format(PyExc_ValueError, "%s: a pair's piece out of range", caller);
            goto done;
        }
    }
    double *sums = calloc((size_t)(4 * pieces + 1), sizeof(double));
    if (sums == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS
    double *total = sums + 3 * pieces;
    for (int axis = 0; axis < 3; axis++) /* np.bincount, one column at a time */
        for (Py_ssize_t t = 0; t < m; t++) sums[3 * piece[t] + axis] += weighted[3 * t + axis];
    for (Py_ssize_t t = 0; t < m; t++) total[piece[t]] += areas[t];
    for (Py_ssize_t i = 0; i < k; i++) {
        const double *sa = sums + 3 * a[i], *sb = sums + 3 * b[i];
        double ux = sa[0] + sb[0], uy = sa[1] + sb[1], uz = sa[2] + sb[2];
        double length = sqrt(ux * ux + uy * uy + uz * uz);
        double mx = 0.0, my = 0.0, mz = 0.0;
        if (length > 0.0) {
            mx = ux / length;
            my = uy / length;
            mz = uz / length;
        }
        double whole = total[a[i]] + total[b[i]];
        double projected = 0.5 * length;
        double share = whole / projected;
        double lowest = INFINITY, spread = 0.0;
        int nan = 0;
        const int64_t side[2] = {a[i], b[i]};
        for (int s = 0; s < 2; s++) {
            const int64_t *run = order + start[side[s]];
            for (int64_t j = 0; j < count[side[s]]; j++) {
                int64_t t = run[j];
                const double *n = normals + 3 * t;
                double cosine = n[0] * mx + n[1] * my + n[2] * mz;
                if (isnan(cosine)) nan = 1;
                else if (cosine < lowest) lowest = cosine;
                double ratio = (cosine < planar_cos ? planar_cos : cosine) * share;
                spread += areas[t] * fabs(ratio - 1.0 / ratio);
            }
        }
        spread = spread / (2.0 * whole);
        passed[i] = !nan && lowest >= planar_cos && spread <= bound && whole > 0.0 && projected > 0.0;
    }
    Py_END_ALLOW_THREADS
    free(sums);
    result = Py_None;
    Py_INCREF(result);
done:
    release_views(view, VIEWS);
    return result;
}

/* The root of t's set, halving the path on the way (every parent is a smaller or equal triangle). */
static inline int64_t find_root(int64_t *parent, int64_t t)
{
    while (parent[t] != t) {
        parent[t] = parent[parent[t]];
        t = parent[t];
    }
    return t;
}

/* unwrap_components(faces (f, 3) int64, n, component (f,) int64 out) -> components: unwrap.py's
 * _edge_components: triangles joined where they share an edge (the same two corner vertices,
 * either way round: the pairs _triangle_pairs sorts out), each set's root its smallest triangle
 * (a union links the larger root to the smaller), the sets numbered by that first triangle, which
 * is the one answer whatever the order of the unions. The edges are grouped by their lower vertex
 * with a counting sort; in a group, each edge is joined to the last one before it with the same
 * upper vertex (marked per vertex), which joins every triangle of an edge in linear time. */
PyObject *unwrap_components(PyObject *self, PyObject *args)
{
    enum { FACES, COMPONENT, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t n;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*nw*", &view[FACES], &n, &view[COMPONENT])) return NULL;
    PyObject *result = NULL;
    const char *caller = "_native.unwrap_components";
    Py_ssize_t f = view[COMPONENT].len / (Py_ssize_t)sizeof(int64_t);
    if (!check_length_of(caller, &view[FACES], 3 * f, sizeof(int64_t), "faces")) goto done;
    if (n < 1) {
        PyErr_Format(PyExc_ValueError, "%s: %zd vertices", caller, n);
        goto done;
    }
    const int64_t *faces = view[FACES].buf;
    for (Py_ssize_t i = 0; i < 3 * f; i++) {
        if (faces[i] < 0 || faces[i] >= n) {
            PyErr_Format(PyExc_ValueError, "%s: a corner's vertex out of range", caller);
            goto done;
        }
    }
    int64_t *component = view[COMPONENT].buf, count = 0;
    int64_t *parent = malloc((size_t)(f + 1) * sizeof(int64_t)), *start = calloc((size_t)n + 1, sizeof(int64_t));
    int64_t *edge = malloc((3 * (size_t)f + 1) * sizeof(int64_t)), *mark = malloc((size_t)n * sizeof(int64_t));
    int64_t *owner = malloc((size_t)n * sizeof(int64_t));
    if (parent == NULL || start == NULL || edge == NULL || mark == NULL || owner == NULL) {
        free(parent);
        free(start);
        free(edge);
        free(mark);
        free(owner);
        PyErr_NoMemory();
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t h = 0; h < 3 * f; h++) {
        int64_t a = faces[h], b = faces[h % 3 == 2 ? h - 2 : h + 1];
        start[(a < b ? a : b) + 1]++;
    }
    for (Py_ssize_t v = 0; v < n; v++) start[v + 1] += start[v];
    for (Py_ssize_t h = 0; h < 3 * f; h++) {
        int64_t a = faces[h], b = faces[h % 3 == 2 ? h - 2 : h + 1];
        edge[start[a < b ? a : b]++] = h;
    }
    for (Py_ssize_t v = n; v > 0; v--) start[v] = start[v - 1];
    start[0] = 0;
    for (Py_ssize_t t = 0; t < f; t++) parent[t] = t;
    for (Py_ssize_t v = 0; v < n; v++) mark[v] = -1;
    for (Py_ssize_t low = 0; low < n; low++) {
        for (int64_t e = start[low]; e < start[low + 1]; e++) {
            int64_t h = edge[e], a = faces[h], b = faces[h % 3 == 2 ? h - 2 : h + 1];
            int64_t high = a < b ? b : a, t = h / 3;
            if (mark[high] != low) {
                mark[high] = low;
                owner[high] = t;
                continue;
            }
            int64_t x = find_root(parent, owner[high]), y = find_root(parent, t);
            if (x < y) parent[y] = x;
            else if (y < x) parent[x] = y;
            owner[high] = t;
        }
    }
    /* Every parent is a smaller triangle or the triangle itself (a root), so in ascending order a
     * root is met before the rest of its set: roots numbered as met, every other triangle taking
     * its parent's number, given already. */
    for (Py_ssize_t t = 0; t < f; t++) component[t] = parent[t] == t ? count++ : component[parent[t]];
    Py_END_ALLOW_THREADS
    free(parent);
    free(start);
    free(edge);
    free(mark);
    free(owner);
    result = Py_BuildValue("L", (long long)count);
done:
    release_views(view, VIEWS);
    return result;
}

static int compare_int64(const void *x, const void *y)
{
    int64_t a = *(const int64_t *)x, b = *(const int64_t *)y;
    return (a > b) - (a < b);
}

/* unwrap_local(piece (f,) int64 non-decreasing, faces (f, 3) int64 below n, n, keys (3 f,) int64
 * out, local (f, 3) int64 out) -> vertices: unwrap.py's _local_vertices, each piece's vertices
 * numbered in ascending order: keys[0..vertices) the distinct piece * n + vertex ascending, local
 * each corner's place among them (np.unique's answer, one piece at a time). */
PyObject *unwrap_local(PyObject *self, PyObject *args)
{
    enum { PIECE, FACES, KEYS, LOCAL, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t n;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*nw*w*", &view[PIECE], &view[FACES], &n, &view[KEYS], &view[LOCAL])) return NULL;
    PyObject *result = NULL;
    const char *caller = "_native.unwrap_local";
    Py_ssize_t f = view[PIECE].len / (Py_ssize_t)sizeof(int64_t);
    if (!check_length_of(caller, &view[FACES], 3 * f, sizeof(int64_t), "faces") ||
        !check_length_of(caller, &view[KEYS], 3 * f, sizeof(int64_t), "keys") ||
        !check_length_of(caller, &view[LOCAL], 3 * f, sizeof(int64_t), "local"))
        goto done;
    const int64_t *piece = view[PIECE].buf, *faces = view[FACES].buf;
    if (n < 1) {
        PyErr_Format(PyExc_ValueError, "%s: %zd vertices", caller, n);
        goto done;
    }
    for (Py_ssize_t i = 0; i < f; i++) {
        if (piece[i] < 0 || (i && piece[i] < piece[i - 1]) || piece[i] > INT64_MAX / n - 1) {
            PyErr_Format(PyExc_ValueError, "%s: the pieces are not grouped in ascending order", caller);
            goto done;
        }
    }
    for (Py_ssize_t i = 0; i < 3 * f; i++) {
        if (faces[i] < 0 || faces[i] >= n) {
            PyErr_Format(PyExc_ValueError, "%s: a corner's vertex out of range", caller);
            goto done;
        }
    }
    int64_t *keys = view[KEYS].buf, *local = view[LOCAL].buf, count = 0;
    int64_t *stamp = malloc((size_t)n * sizeof(int64_t)), *slot = malloc((size_t)n * sizeof(int64_t));
    if (stamp == NULL || slot == NULL) {
        free(stamp);
        free(slot);
        PyErr_NoMemory();
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t v = 0; v < n; v++) stamp[v] = -1;
    for (Py_ssize_t lo = 0, run = 0; lo < f; run++) {
        Py_ssize_t hi = lo;
        while (hi < f && piece[hi] == piece[lo]) hi++;
        int64_t start = count;
        for (Py_ssize_t c = 3 * lo; c < 3 * hi; c++) {
            int64_t v = faces[c];
            if (stamp[v] != run) {
                stamp[v] = run;
                keys[count++] = v;
            }
        }
        qsort(keys + start, (size_t)(count - start), sizeof(int64_t), compare_int64);
        for (int64_t i = start; i < count; i++) slot[keys[i]] = i;
        for (Py_ssize_t c = 3 * lo; c < 3 * hi; c++) local[c] = slot[faces[c]];
        for (int64_t i = start; i < count; i++) keys[i] += piece[lo] * n;
        lo = hi;
    }
    Py_END_ALLOW_THREADS
    free(stamp);
    free(slot);
    result = Py_BuildValue("L", (long long)count);
done:
    release_views(view, VIEWS);
    return result;
}

/*
 * unwrap_opposite(a, b, k, inner): inner[h] = 1 where some half-edge runs b[h] -> a[h] (or where
 * a[h] == b[h]), else 0: unwrap.py's _has_opposite, compiled. The half-edges are grouped by their
 * first vertex (a counting sort over the k vertices); each half-edge looks for its own start
 * among the ends of the half-edges leaving its end. Integers only: the same flags as the sort.
 */
PyObject *unwrap_opposite(PyObject *self, PyObject *args)
{
    enum { A, B, INNER, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t k;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*nw*", &view[A], &view[B], &k, &view[INNER])) return NULL;
    PyObject *result = NULL;
    const char *caller = "_native.unwrap_opposite";
    Py_ssize_t h = view[A].len / (Py_ssize_t)sizeof(int64_t);
    if (!check_length_of(caller, &view[B], h, sizeof(int64_t), "b") || !check_length_of(caller, &view[INNER], h, 1, "inner"))
        goto done;
    const int64_t *a = view[A].buf, *b = view[B].buf;
    if (k < 1) {
        PyErr_Format(PyExc_ValueError, "%s: %zd vertices", caller, k);
        goto done;
    }
    for (Py_ssize_t i = 0; i < h; i++) {
        if (a[i] < 0 || a[i] >= k || b[i] < 0 || b[i] >= k) {
            PyErr_Format(PyExc_ValueError, "%s: a half-edge's vertex out of range", caller);
            goto done;
        }
    }
    uint8_t *inner = view[INNER].buf;
    int64_t *start = calloc((size_t)k + 1, sizeof(int64_t)), *ends = malloc(((size_t)h + 1) * sizeof(int64_t));
    if (start == NULL || ends == NULL) {
        free(start);
        free(ends);
        PyErr_NoMemory();
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < h; i++) start[a[i] + 1]++;
    for (Py_ssize_t v = 0; v < k; v++) start[v + 1] += start[v];
    for (Py_ssize_t i = 0; i < h; i++) ends[start[a[i]]++] = b[i];
    for (Py_ssize_t v = k; v > 0; v--) start[v] = start[v - 1];
    start[0] = 0;
    for (Py_ssize_t i = 0; i < h; i++) {
        int64_t from = a[i], to = b[i];
        uint8_t found = from == to;
        for (int64_t e = start[to]; !found && e < start[to + 1]; e++) found = ends[e] == from;
        inner[i] = found;
    }
    Py_END_ALLOW_THREADS
    free(start);
    free(ends);
    Py_INCREF(Py_None);
    result = Py_None;
done:
    release_views(view, VIEWS);
    return result;
}

/*
 * unwrap_classes(chart, faces, n, first, inverse): the classes of the corners' keys
 * chart[t] * n + faces[t, c] in ascending key order, as arrays.classes gives them for
 * unwrap.py's _chart_vertices: first[k] the smallest corner (3 t + c) of class k, inverse[3 t + c]
 * its class; returns the number of classes. The triangles are grouped by chart with a stable
 * counting sort, and each chart's vertices marked, collected and sorted as unwrap_local does:
 * corners are visited in ascending position inside a chart, so a vertex's first visit is its
 * class's smallest corner.
 */
PyObject *unwrap_classes(PyObject *self, PyObject *args)
{
    enum { CHART, FACES, FIRST, INVERSE, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t n;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*nw*w*", &view[CHART], &view[FACES], &n, &view[FIRST], &view[INVERSE])) return NULL;
    PyObject *result = NULL;
    const char *caller = "_native.unwrap_classes";
    Py_ssize_t f = view[CHART].len / (Py_ssize_t)sizeof(int64_t);
    if (!check_length_of(caller, &view[FACES], 3 * f, sizeof(int64_t), "faces") ||
        !check_length_of(caller, &view[FIRST], 3 * f, sizeof(int64_t), "first") ||
        !check_length_of(caller, &view[INVERSE], 3 * f, sizeof(int64_t), "inverse"))
        goto done;
    const int64_t *chart = view[CHART].buf, *faces = view[FACES].buf;
    if (n < 1 || f < 1) {
        PyErr_Format(PyExc_ValueError, "%s: %zd vertices, %zd triangles", caller, n, f);
        goto done;
    }
    for (Py_ssize_t i = 0; i < f; i++) {
        if (chart[i] < 0 || chart[i] >= f) {
            PyErr_Format(PyExc_ValueError, "%s: a chart number out of range", caller);
            goto done;
        }
    }
    for (Py_ssize_t i = 0; i < 3 * f; i++) {
        if (faces[i] < 0 || faces[i] >= n) {
            PyErr_Format(PyExc_ValueError, "%s: a corner's vertex out of range", caller);
            goto done;
        }
    }
    int64_t *first = view[FIRST].buf, *inverse = view[INVERSE].buf, count = 0;
    int64_t *start = calloc((size_t)f + 1, sizeof(int64_t)), *order = malloc((size_t)f * sizeof(int64_t));
    int64_t *stamp = malloc((size_t)n * sizeof(int64_t)), *slot = malloc((size_t)n * sizeof(int64_t));
    int64_t *vertices = malloc(3 * (size_t)f * sizeof(int64_t));
    if (start == NULL || order == NULL || stamp == NULL || slot == NULL || vertices == NULL) {
        free(start);
        free(order);
        free(stamp);
        free(slot);
        free(vertices);
        PyErr_NoMemory();
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < f; i++) start[chart[i] + 1]++;
    for (Py_ssize_t c = 0; c < f; c++) start[c + 1] += start[c];
    for (Py_ssize_t i = 0; i < f; i++) order[start[chart[i]]++] = i;
    for (Py_ssize_t c = f; c > 0; c--) start[c] = start[c - 1];
    start[0] = 0;
    for (Py_ssize_t v = 0; v < n; v++) stamp[v] = -1;
    for (Py_ssize_t c = 0; c < f; c++) {
        if (start[c] == start[c + 1]) continue;
        int64_t begin = count;
        for (int64_t k = start[c]; k < start[c + 1]; k++) {
            for (int corner = 0; corner < 3; corner++) {
                int64_t v = faces[3 * order[k] + corner];
                if (stamp[v] != c) {
                    stamp[v] = c;
                    slot[v] = 3 * order[k] + corner; /* the smallest corner of v in this chart */
                    vertices[count++] = v;
                }
            }
        }
        qsort(vertices + begin, (size_t)(count - begin), sizeof(int64_t), compare_int64);
        for (int64_t k = begin; k < count; k++) {
            int64_t v = vertices[k];
            first[k] = slot[v];
            slot[v] = k;
        }
        for (int64_t k = start[c]; k < start[c + 1]; k++)
            for (int corner = 0; corner < 3; corner++) inverse[3 * order[k] + corner] = slot[faces[3 * order[k] + corner]];
    }
    Py_END_ALLOW_THREADS
    free(start);
    free(order);
    free(stamp);
    free(slot);
    free(vertices);
    result = Py_BuildValue("L", (long long)count);
done:
    release_views(view, VIEWS);
    return result;
}

/*
 * unwrap_areas(points (k, 3) double, uvs (k, 2) double, faces (m, 3) int64, world (m,) out,
 * texture (m,) out): each triangle's 3D area and UV area, unwrap.py's _triangle_areas (the
 * quality report's), compiled: the expressions of arrays.cross and arrays.dot ((x x + y y) + z z)
 * in their order, sqrt correctly rounded, no contraction, so the same bits.
 */
PyObject *unwrap_areas(PyObject *self, PyObject *args)
{
    enum { POINTS, UVS, FACES, WORLD, TEXTURE, VIEWS };
    Py_buffer view[VIEWS];
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*y*w*w*", &view[POINTS], &view[UVS], &view[FACES], &view[WORLD], &view[TEXTURE])) return NULL;
    PyObject *result = NULL;
    const char *caller = "_native.unwrap_areas";
    Py_ssize_t k = view[POINTS].len / (Py_ssize_t)(3 * sizeof(double)), m = view[WORLD].len / (Py_ssize_t)sizeof(double);
    if (!check_length_of(caller, &view[POINTS], 3 * k, sizeof(double), "points") ||
        !check_length_of(caller, &view[UVS], 2 * k, sizeof(double), "uvs") ||
        !check_length_of(caller, &view[FACES], 3 * m, sizeof(int64_t), "faces") ||
        !check_length_of(caller, &view[TEXTURE], m, sizeof(double), "texture"))
        goto done;
    const double *p = view[POINTS].buf, *u = view[UVS].buf;
    const int64_t *faces = view[FACES].buf;
    for (Py_ssize_t i = 0; i < 3 * m; i++) {
        if (faces[i] < 0 || faces[i] >= k) {
            PyErr_Format(PyExc_ValueError, "%s: a corner's vertex out of range", caller);
            goto done;
        }
    }
    double *world = view[WORLD].buf, *texture = view[TEXTURE].buf;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t t = 0; t < m; t++) {
        const double *p0 = p + 3 * faces[3 * t], *p1 = p + 3 * faces[3 * t + 1], *p2 = p + 3 * faces[3 * t + 2];
        double ax = p1[0] - p0[0], ay = p1[1] - p0[1], az = p1[2] - p0[2];
        double bx = p2[0] - p0[0], by = p2[1] - p0[1], bz = p2[2] - p0[2];
        double nx = ay * bz - az * by, ny = az * bx - ax * bz, nz = ax * by - ay * bx;
        world[t] = 0.5 * sqrt((nx * nx + ny * ny) + nz * nz);
        const double *u0 = u + 2 * faces[3 * t], *u1 = u + 2 * faces[3 * t + 1], *u2 = u + 2 * faces[3 * t + 2];
        double d1x = u1[0] - u0[0], d1y = u1[1] - u0[1], d2x = u2[0] - u0[0], d2y = u2[1] - u0[1];
        texture[t] = 0.5 * fabs(d1x * d2y - d1y * d2x);
    }
    Py_END_ALLOW_THREADS
    Py_INCREF(Py_None);
    result = Py_None;
done:
    release_views(view, VIEWS);
    return result;
}
