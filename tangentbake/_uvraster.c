/*
 * The UV rasterizer's per-texel step, compiled: tangentbake/uvraster.py's _texels (its numpy
 * twin, and the rules) calls uvraster_texels() below on one chunk of (triangle, row) spans at a
 * time, the same chunks in both versions.
 *
 * For each span in order, each texel in order: its flat index (the span's row base plus its
 * column, wrapped into the tile), the claim (the owner array holds `unclaimed` where no triangle
 * has claimed the texel yet, int32: at most 2^31 - 2 triangles; a claimed texel is contested and
 * skipped), and the corner attributes at the texel, first + step · offset. The spans arrive in triangle order and a
 * triangle claims a texel at most once, so the first claim is the lowest triangle's: the owner
 * and the texels kept are what numpy's minimum.at and its two comparisons give, in the same
 * order. The attribute is rounded as numpy rounds it (the product, then the sum; the module is
 * compiled without floating-point contraction), so the values are the same bits.
 *
 * No tuned number lives here.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>

#include "_native.h"

PyObject *uvraster_texels(PyObject *self, PyObject *args)
{
    enum { LO, COUNT, ROW_BASE, TRIANGLE, FIRST, STEP, OWNER, FLAT, OUT_TRIANGLE, VALUES, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t unclaimed, width, start, stop;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*y*y*y*y*y*w*nnnnw*w*w*", &view[LO], &view[COUNT], &view[ROW_BASE], &view[TRIANGLE], &view[FIRST],
                          &view[STEP], &view[OWNER], &unclaimed, &width, &start, &stop, &view[FLAT], &view[OUT_TRIANGLE],
                          &view[VALUES]))
        return NULL;
    PyObject *result = NULL;
    const char *caller = "_native.uvraster_texels";
    Py_ssize_t pairs = view[LO].len / (Py_ssize_t)sizeof(int64_t);
    Py_ssize_t texels = view[OWNER].len / (Py_ssize_t)sizeof(int32_t);
    Py_ssize_t room = view[FLAT].len / (Py_ssize_t)sizeof(int64_t);
    Py_ssize_t j = pairs ? view[FIRST].len / ((Py_ssize_t)sizeof(double) * pairs) : 0;
    if (!check_length_of(caller, &view[LO], pairs, sizeof(int64_t), "lo") ||
        !check_length_of(caller, &view[COUNT], pairs, sizeof(int64_t), "count") ||
        !check_length_of(caller, &view[ROW_BASE], pairs, sizeof(int64_t), "row_base") ||
        !check_length_of(caller, &view[TRIANGLE], pairs, sizeof(int64_t), "triangle") ||
        !check_length_of(caller, &view[FIRST], j * pairs, sizeof(double), "first") ||
        !check_length_of(caller, &view[STEP], j * pairs, sizeof(double), "step") ||
        !check_length_of(caller, &view[OWNER], texels, sizeof(int32_t), "owner") ||
        !check_length_of(caller, &view[FLAT], room, sizeof(int64_t), "flat") ||
        !check_length_of(caller, &view[OUT_TRIANGLE], room, sizeof(int64_t), "triangles") ||
        !check_length_of(caller, &view[VALUES], j * room, sizeof(double), "values"))
        goto done;
    if (!check_range(caller, "span", start, stop, pairs)) goto done;
    if (unclaimed < 0 || unclaimed > INT32_MAX) {
        PyErr_Format(PyExc_ValueError, "%s: %zd triangles, more than the int32 owner array numbers", caller, unclaimed);
        goto done;
    }
    if (width < 1) {
        PyErr_Format(PyExc_ValueError, "%s: width %zd", caller, width);
        goto done;
    }
    const int64_t *lo = view[LO].buf, *count = view[COUNT].buf, *row_base = view[ROW_BASE].buf, *triangle = view[TRIANGLE].buf;
    const double *first = view[FIRST].buf, *step = view[STEP].buf;
    int32_t *owner = view[OWNER].buf;
    int64_t *flat = view[FLAT].buf, *out_triangle = view[OUT_TRIANGLE].buf;
    double *values = view[VALUES].buf;
    /* the room the spans need, and every texel inside the owner array, before anything is written */
    Py_ssize_t need = 0;
    int bad = 0;
    for (Py_ssize_t p = start; p < stop && !bad; p++) {
        if (count[p] < 0 || count[p] > width || row_base[p] < 0 || row_base[p] > texels - width || triangle[p] < 0 ||
            triangle[p] >= unclaimed)
            bad = 1;
        need += count[p];
    }
    if (bad || need > room) {
        PyErr_Format(PyExc_ValueError, "%s: the spans do not fit the map or the output", caller);
        goto done;
    }
    Py_ssize_t written = 0, contested = 0;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t p = start; p < stop; p++) {
        const int64_t c = count[p], base = row_base[p], tri = triangle[p];
        int64_t column = lo[p] % width;
        if (column < 0) column += width;
        for (int64_t offset = 0; offset < c; offset++) {
            const int64_t texel = base + column;
            if (++column == width) column = 0;
            if (owner[texel] != unclaimed) {
                contested++;
                continue;
            }
            owner[texel] = (int32_t)tri;
            flat[written] = texel;
            out_triangle[written] = tri;
            const double x = (double)offset;
            for (Py_ssize_t a = 0; a < j; a++) {
                double v = step[a * pairs + p] * x;
                values[a * room + written] = v + first[a * pairs + p];
            }
            written++;
        }
    }
    Py_END_ALLOW_THREADS
    result = Py_BuildValue("nn", written, contested);
done:
    release_views(view, VIEWS);
    return result;
}
