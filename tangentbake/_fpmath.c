/*
 * fpmath.atan2 and fpmath.acos on large arrays (fpmath.py calls these; its numpy versions are their
 * twins): det_atan2 and det_acos of _native.h, element by element, on the table fpmath hands over.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include "_native.h"

/* atan2_array(y, x, out, atan_table) and acos_array(c, out, atan_table): det_atan2 and det_acos
 * over f64 arrays of one length (fpmath.atan2 and fpmath.acos on large arrays). */
PyObject *atan2_array(PyObject *self, PyObject *args)
{
    enum { Y, X, OUT, ATAN_TABLE, VIEWS };
    Py_buffer view[VIEWS];
    AtanTable atan_table;
    if (!PyArg_ParseTuple(args, "y*y*w*y*", &view[Y], &view[X], &view[OUT], &view[ATAN_TABLE]))
        return NULL;
    PyObject *result = NULL;
    if (!read_atan_table(&view[ATAN_TABLE], &atan_table)) goto done;
    Py_ssize_t n = view[OUT].len / (Py_ssize_t)sizeof(double);
    if (!check_length(&view[Y], n, sizeof(double), "y") || !check_length(&view[X], n, sizeof(double), "x") ||
        !check_length(&view[OUT], n, sizeof(double), "out"))
        goto done;
    const double *y = view[Y].buf, *x = view[X].buf;
    double *out = view[OUT].buf;
    for (Py_ssize_t i = 0; i < n; i++) out[i] = det_atan2(&atan_table, y[i], x[i]);
    result = Py_None;
    Py_INCREF(result);
done:
    release_views(view, VIEWS);
    return result;
}

PyObject *acos_array(PyObject *self, PyObject *args)
{
    enum { C, OUT, ATAN_TABLE, VIEWS };
    Py_buffer view[VIEWS];
    AtanTable atan_table;
    if (!PyArg_ParseTuple(args, "y*w*y*", &view[C], &view[OUT], &view[ATAN_TABLE]))
        return NULL;
    PyObject *result = NULL;
    if (!read_atan_table(&view[ATAN_TABLE], &atan_table)) goto done;
    Py_ssize_t n = view[OUT].len / (Py_ssize_t)sizeof(double);
    if (!check_length(&view[C], n, sizeof(double), "c") || !check_length(&view[OUT], n, sizeof(double), "out"))
        goto done;
    const double *c = view[C].buf;
    double *out = view[OUT].buf;
    for (Py_ssize_t i = 0; i < n; i++) out[i] = det_acos(&atan_table, c[i]);
    result = Py_None;
    Py_INCREF(result);
done:
    release_views(view, VIEWS);
    return result;
}
