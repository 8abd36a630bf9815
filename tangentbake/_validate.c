/*
 * The validator's fused passes over normal-map texels (validate/native.py wraps them; _native.h
 * names their numpy twins):
 * - the green-convention check (validate/green.py): green_blocks, the cross derivatives of the
 *   slopes per 2x2 block; green_down, one renormalized mip; kth_magnitude, the clip limits; and
 *   green_sums, the exact sums of the clipped block products; green_codes, green_blocks and
 *   green_down straight from 8- or 16-bit codes;
 * - step 3's texel statistics (validate/normalmap.py): unit_sums, the exact sums of the unit
 *   components of a band; texel_codes, all of step 3 of a band of 16-bit codes;
 * - the normal-map codes (validate/normalmap.py): decode_codes, the normal planes of 8-bit codes;
 *   pack_codes and code_histogram, the codes' integer keys and their texel counts.
 *
 * Same expressions in the same order as the numpy twins, so the same bits. The GIL is released
 * while a kernel runs, so the row bands of validate/bands.py run on every core.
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
#define VALIDATE_WIDE 1
#endif

/* The green-convention check. */

/* The bits of |v|: non-negative doubles order like their bit patterns. */
static uint64_t magnitude_bits(double v)
{
    uint64_t bits;
    double m = fabs(v);
    memcpy(&bits, &m, sizeof bits);
    return bits;
}

/* One row of blocks from the slope rows above (x0, y0, k0) and below (x1, y1, k1): each block's
 * terms a, b and whether all four corners were usable; with top_a (and top_b) the top 16 bits of
 * every usable block's |a| and |b| counted too. */
static void block_row(const double *x0, const double *x1, const double *y0, const double *y1, const uint8_t *k0,
                      const uint8_t *k1, Py_ssize_t bw, double *a, double *b, uint8_t *o, int64_t *top_a, int64_t *top_b)
{
    for (Py_ssize_t c = 0; c < bw; c++) {
        a[c] = 0.5 * ((x1[c] - x0[c]) + (x1[c + 1] - x0[c + 1]));
        b[c] = 0.5 * ((y0[c + 1] - y0[c]) + (y1[c + 1] - y1[c]));
        o[c] = (uint8_t)(k1[c + 1] & k0[c] & k1[c] & k0[c + 1]);
    }
    if (top_a)
        for (Py_ssize_t c = 0; c < bw; c++)
            if (o[c]) top_a[magnitude_bits(a[c]) >> 48]++, top_b[magnitude_bits(b[c]) >> 48]++;
}

/*
 * green_blocks(nx, ny, nz, valid, rows, width, min_z, a, b, block_ok): texel planes (rows, width)
 * f64 and valid (rows, width) u8; per texel gx = -nx/nz, gr = ny/nz where usable (valid and
 * nz > min_z |n|, else 0 times the component), then per 2x2 block (rows - 1, width - 1):
 * a = (d gx / d row), b = (d gr / d column), block_ok = all four texels usable. With top_a and
 * top_b (65536 i64 each), the counts of the top 16 bits of |a| and |b| of the usable blocks are
 * added into them (bands.top_counts), as green_codes does.
 */
static int slope_row(const double *x, const double *y, const double *z, const uint8_t *v, Py_ssize_t width, double min_z,
                     double *gx, double *gr, uint8_t *ok)
{
    for (Py_ssize_t c = 0; c < width; c++) {
        double length = x[c] * x[c] + y[c] * y[c];
        length += z[c] * z[c];
        length = sqrt(length);
        int usable = v[c] && z[c] > min_z * length;
        double inverse = usable ? 1.0 / z[c] : 0.0;
        gx[c] = -(x[c] * inverse);
        gr[c] = y[c] * inverse;
        ok[c] = (uint8_t)usable;
    }
    return 0;
}

PyObject *green_blocks(PyObject *self, PyObject *args)
{
    enum { NX, NY, NZ, VALID, TERM_A, TERM_B, BLOCK_OK, TOP_A, TOP_B, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t rows, width;
    double min_z;
    view[TOP_A].obj = view[TOP_B].obj = NULL;
    view[TOP_A].len = view[TOP_B].len = 0;
    if (!PyArg_ParseTuple(args, "y*y*y*y*nndw*w*w*|w*w*", &view[NX], &view[NY], &view[NZ], &view[VALID], &rows, &width, &min_z,
                          &view[TERM_A], &view[TERM_B], &view[BLOCK_OK], &view[TOP_A], &view[TOP_B]))
        return NULL;
    int counted = view[TOP_A].obj != NULL;
    PyObject *result = NULL;
    double *scratch = NULL;
    Py_ssize_t br = rows > 1 ? rows - 1 : 0, bw = width > 1 ? width - 1 : 0;
    if (rows < 0 || width < 0 || !check_length(&view[NX], rows * width, sizeof(double), "nx") ||
        !check_length(&view[NY], rows * width, sizeof(double), "ny") ||
        !check_length(&view[NZ], rows * width, sizeof(double), "nz") || !check_length(&view[VALID], rows * width, 1, "valid") ||
        !check_length(&view[TERM_A], br * bw, sizeof(double), "a") ||
        !check_length(&view[TERM_B], br * bw, sizeof(double), "b") || !check_length(&view[BLOCK_OK], br * bw, 1, "block_ok") ||
        (counted && (!check_length(&view[TOP_A], 65536, sizeof(int64_t), "top_a") ||
                     !check_length(&view[TOP_B], 65536, sizeof(int64_t), "top_b"))))
        goto done;
    scratch = malloc((size_t)(width > 0 ? width : 1) * (4 * sizeof(double) + 2));
    if (!scratch) {
        PyErr_NoMemory();
        goto done;
    }
    int64_t *top_a = counted ? view[TOP_A].buf : NULL, *top_b = counted ? view[TOP_B].buf : NULL;
    const double *X = view[NX].buf, *Y = view[NY].buf, *Z = view[NZ].buf;
    const uint8_t *V = view[VALID].buf;
    double *A = view[TERM_A].buf, *B = view[TERM_B].buf;
    uint8_t *O = view[BLOCK_OK].buf;

    Py_BEGIN_ALLOW_THREADS
    double *gx[2] = {scratch, scratch + width}, *gr[2] = {scratch + 2 * width, scratch + 3 * width};
    uint8_t *ok[2] = {(uint8_t *)(scratch + 4 * width), (uint8_t *)(scratch + 4 * width) + width};
    if (rows > 0) slope_row(X, Y, Z, V, width, min_z, gx[0], gr[0], ok[0]);
    for (Py_ssize_t r = 0; r + 1 < rows; r++) {
        int up = r & 1, down = up ^ 1;
        Py_ssize_t next = (r + 1) * width;
        slope_row(X + next, Y + next, Z + next, V + next, width, min_z, gx[down], gr[down], ok[down]);
        block_row(gx[up], gx[down], gr[up], gr[down], ok[up], ok[down], bw, A + r * bw, B + r * bw, O + r * bw, top_a, top_b);
    }
    Py_END_ALLOW_THREADS

    result = Py_None;
    Py_INCREF(result);
done:
    free(scratch);
    release_views(view, VIEWS);
    return result;
}

/*
 * green_codes(raw, bits, rows, width, stride, tables, valid, min_z, a, b, block_ok, down_rows,
 *             out_x, out_y, out_z, out_ok, top_a, top_b): green_blocks and green_down of the
 * planes of 8- or 16-bit codes (bits) without the planes (green.code_blocks, the twin of
 * decode_planes then block_terms then box_down): texel (i, j) is x = tables[raw[i, j, 0], 0],
 * y = tables[raw[i, j, 1], 1], z = tables[raw[i, j, 2], 2], from raw (rows, width, stride) u8 or
 * u16 and tables (2^bits, 3) f64; it is valid where valid (rows, width) u8 is set (every texel
 * when valid is empty) and z != 0. The blocks go into a, b, block_ok (rows - 1, width - 1); the
 * first down_rows rows (even) are box filtered into out_* (down_rows / 2, width / 2), none when
 * down_rows is 0. Unless top_a and top_b are empty, the counts of the top 16 bits of |a| and |b|
 * of the usable blocks are added into them (65536 i64 each: bands.top_counts).
 *
 * The per-code values (x * x, 1 / z) are the ones the planes' expressions compute texel by
 * texel, looked up instead: the same bits.
 */
PyObject *green_codes(PyObject *self, PyObject *args)
{
    enum { RAW, TABLES, VALID, TERM_A, TERM_B, BLOCK_OK, OUT_X, OUT_Y, OUT_Z, OUT_OK, TOP_A, TOP_B, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t rows, width, stride, down_rows;
    int bits;
    double min_z;
    if (!PyArg_ParseTuple(args, "y*innny*y*dw*w*w*nw*w*w*w*w*w*", &view[RAW], &bits, &rows, &width, &stride, &view[TABLES],
                          &view[VALID], &min_z, &view[TERM_A], &view[TERM_B], &view[BLOCK_OK], &down_rows, &view[OUT_X],
                          &view[OUT_Y], &view[OUT_Z], &view[OUT_OK], &view[TOP_A], &view[TOP_B]))
        return NULL;
    PyObject *result = NULL;
    double *scratch = NULL, *per_code = NULL;
    Py_ssize_t br = rows > 1 ? rows - 1 : 0, bw = width > 1 ? width - 1 : 0;
    Py_ssize_t nh = down_rows / 2, nw = width / 2;
    int counted = view[TOP_A].len > 0 || view[TOP_B].len > 0, wide = bits == 16;
    Py_ssize_t codes = wide ? 65536 : 256, item = wide ? 2 : 1;
    if (rows < 0 || width < 0 || stride < 3 || down_rows < 0 || down_rows % 2 || down_rows > rows || (bits != 8 && bits != 16)) {
        PyErr_SetString(PyExc_ValueError, "_native: green_codes needs 8- or 16-bit codes, 3 <= stride and an even down_rows <= rows");
        goto done;
    }
    if (!check_length(&view[RAW], rows * width * stride, item, "raw") ||
        !check_length(&view[TABLES], codes * 3, sizeof(double), "tables") ||
        (view[VALID].len && !check_length(&view[VALID], rows * width, 1, "valid")) ||
        !check_length(&view[TERM_A], br * bw, sizeof(double), "a") || !check_length(&view[TERM_B], br * bw, sizeof(double), "b") ||
        !check_length(&view[BLOCK_OK], br * bw, 1, "block_ok") || !check_length(&view[OUT_X], nh * nw, sizeof(double), "out_x") ||
        !check_length(&view[OUT_Y], nh * nw, sizeof(double), "out_y") ||
        !check_length(&view[OUT_Z], nh * nw, sizeof(double), "out_z") || !check_length(&view[OUT_OK], nh * nw, 1, "out_ok") ||
        (counted && (!check_length(&view[TOP_A], 65536, sizeof(int64_t), "top_a") ||
                     !check_length(&view[TOP_B], 65536, sizeof(int64_t), "top_b"))))
        goto done;
    scratch = malloc((size_t)(width > 0 ? width : 1) * (4 * sizeof(double) + 2));
    per_code = malloc((size_t)codes * (7 * sizeof(double) + 1));
    if (!scratch || !per_code) {
        PyErr_NoMemory();
        goto done;
    }
    const uint8_t *raw8 = view[RAW].buf, *V = view[VALID].len ? view[VALID].buf : NULL;
    const uint16_t *raw16 = view[RAW].buf;
    const double *tables = view[TABLES].buf;
    double *A = view[TERM_A].buf, *B = view[TERM_B].buf;
    uint8_t *O = view[BLOCK_OK].buf;
    double *out[3] = {view[OUT_X].buf, view[OUT_Y].buf, view[OUT_Z].buf};
    uint8_t *out_ok = view[OUT_OK].buf;
    int64_t *top_a = counted ? view[TOP_A].buf : NULL, *top_b = counted ? view[TOP_B].buf : NULL;

    Py_BEGIN_ALLOW_THREADS
    /* per code: the component (t), its square (sq), 1 / z (inv) and whether z != 0 (nonzero) */
    double *t[3] = {per_code, per_code + codes, per_code + 2 * codes};
    double *sq[3] = {per_code + 3 * codes, per_code + 4 * codes, per_code + 5 * codes}, *inv = per_code + 6 * codes;
    uint8_t *nonzero = (uint8_t *)(per_code + 7 * codes);
    for (Py_ssize_t code = 0; code < codes; code++) {
        for (int k = 0; k < 3; k++) {
            t[k][code] = tables[3 * code + k];
            sq[k][code] = t[k][code] * t[k][code];
        }
        inv[code] = 1.0 / t[2][code];
        nonzero[code] = t[2][code] != 0.0;
    }
#define CODE_AT(i) (wide ? (Py_ssize_t)raw16[i] : (Py_ssize_t)raw8[i])
    double *gx[2] = {scratch, scratch + width}, *gr[2] = {scratch + 2 * width, scratch + 3 * width};
    uint8_t *ok[2] = {(uint8_t *)(scratch + 4 * width), (uint8_t *)(scratch + 4 * width) + width};
    for (Py_ssize_t r = 0; r < rows; r++) {
        /* slope_row on the looked-up planes: gx = -(x (1 / z)), gr = y (1 / z) where usable */
        int now = r & 1;
        Py_ssize_t texel = r * width * stride;
        const uint8_t *v = V ? V + r * width : NULL;
        double *sx = gx[now], *sr = gr[now];
        uint8_t *so = ok[now];
        for (Py_ssize_t c = 0; c < width; c++, texel += stride) {
            Py_ssize_t cx = CODE_AT(texel), cy = CODE_AT(texel + 1), cz = CODE_AT(texel + 2);
            double length = sq[0][cx] + sq[1][cy];
            length += sq[2][cz];
            length = sqrt(length);
            int usable = (!v || v[c]) && nonzero[cz] && t[2][cz] > min_z * length;
            double inverse = usable ? inv[cz] : 0.0;
            sx[c] = -(t[0][cx] * inverse);
            sr[c] = t[1][cy] * inverse;
            so[c] = (uint8_t)usable;
        }
        if (r == 0) continue;
        int up = now ^ 1;
        block_row(gx[up], gx[now], gr[up], gr[now], ok[up], ok[now], bw, A + (r - 1) * bw, B + (r - 1) * bw, O + (r - 1) * bw,
                  top_a, top_b);
    }
    /* green_down on the looked-up planes */
    for (Py_ssize_t i = 0; i < nh; i++) {
        Py_ssize_t top = 2 * i * width * stride, bottom = top + width * stride;
        const uint8_t *vt = V ? V + 2 * i * width : NULL, *vb = V ? vt + width : NULL;
        for (Py_ssize_t j = 0; j < nw; j++) {
            Py_ssize_t p[4] = {top + 2 * j * stride, bottom + 2 * j * stride, top + (2 * j + 1) * stride,
                               bottom + (2 * j + 1) * stride}; /* the order green_down adds them in */
            uint8_t use[4] = {!vt || vt[2 * j], !vb || vb[2 * j], !vt || vt[2 * j + 1], !vb || vb[2 * j + 1]};
            for (int q = 0; q < 4; q++) use[q] = use[q] && nonzero[CODE_AT(p[q] + 2)];
            double s[3];
            for (int k = 0; k < 3; k++) {
                const double *c = t[k];
                s[k] = (((use[0] ? c[CODE_AT(p[0] + k)] : 0.0) + (use[1] ? c[CODE_AT(p[1] + k)] : 0.0)) +
                        (use[2] ? c[CODE_AT(p[2] + k)] : 0.0)) +
                       (use[3] ? c[CODE_AT(p[3] + k)] : 0.0);
            }
            double length = s[0] * s[0] + s[1] * s[1];
            length += s[2] * s[2];
            length = sqrt(length);
            int good = use[0] && use[1] && use[2] && use[3] && length > 0.0;
            double divisor = good ? length : 1.0;
            Py_ssize_t o = i * nw + j;
            for (int k = 0; k < 3; k++) out[k][o] = s[k] / divisor;
            out_ok[o] = (uint8_t)good;
        }
    }
#undef CODE_AT
    Py_END_ALLOW_THREADS

    result = Py_None;
    Py_INCREF(result);
done:
    free(scratch);
    free(per_code);
    release_views(view, VIEWS);
    return result;
}

/*
 * green_down(nx, ny, nz, valid, rows, width, out_x, out_y, out_z, out_ok): one mip down, the box
 * filter of the valid texels of (rows, width) planes (rows even; an odd last column is left out)
 * renormalized, into (rows / 2, width / 2) planes; out_ok where all four sources are valid and
 * the sum is not zero (elsewhere the sum as it is).
 */
PyObject *green_down(PyObject *self, PyObject *args)
{
    enum { NX, NY, NZ, VALID, OUT_X, OUT_Y, OUT_Z, OUT_OK, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t rows, width;
    if (!PyArg_ParseTuple(args, "y*y*y*y*nnw*w*w*w*", &view[NX], &view[NY], &view[NZ], &view[VALID], &rows, &width, &view[OUT_X],
                          &view[OUT_Y], &view[OUT_Z], &view[OUT_OK]))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t nh = rows / 2, nw = width / 2;
    if (rows < 0 || width < 0 || !check_length(&view[NX], rows * width, sizeof(double), "nx") ||
        !check_length(&view[NY], rows * width, sizeof(double), "ny") ||
        !check_length(&view[NZ], rows * width, sizeof(double), "nz") || !check_length(&view[VALID], rows * width, 1, "valid") ||
        !check_length(&view[OUT_X], nh * nw, sizeof(double), "out_x") ||
        !check_length(&view[OUT_Y], nh * nw, sizeof(double), "out_y") ||
        !check_length(&view[OUT_Z], nh * nw, sizeof(double), "out_z") || !check_length(&view[OUT_OK], nh * nw, 1, "out_ok"))
        goto done;
    const double *in[3] = {view[NX].buf, view[NY].buf, view[NZ].buf};
    double *out[3] = {view[OUT_X].buf, view[OUT_Y].buf, view[OUT_Z].buf};
    const uint8_t *V = view[VALID].buf;
    uint8_t *O = view[OUT_OK].buf;

    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < nh; i++) {
        Py_ssize_t top = 2 * i * width, bottom = top + width;
        for (Py_ssize_t j = 0; j < nw; j++) {
            Py_ssize_t t0 = top + 2 * j, t1 = t0 + 1, u0 = bottom + 2 * j, u1 = u0 + 1;
            uint8_t v00 = V[t0], v10 = V[u0], v01 = V[t1], v11 = V[u1];
            double s[3];
            for (int k = 0; k < 3; k++) {
                const double *c = in[k];
                s[k] = (((v00 ? c[t0] : 0.0) + (v10 ? c[u0] : 0.0)) + (v01 ? c[t1] : 0.0)) + (v11 ? c[u1] : 0.0);
            }
            double length = s[0] * s[0] + s[1] * s[1];
            length += s[2] * s[2];
            length = sqrt(length);
            int ok = v00 && v10 && v01 && v11 && length > 0.0;
            double divisor = ok ? length : 1.0;
            Py_ssize_t o = i * nw + j;
            for (int k = 0; k < 3; k++) out[k][o] = s[k] / divisor;
            O[o] = (uint8_t)ok;
        }
    }
    Py_END_ALLOW_THREADS

    result = Py_None;
    Py_INCREF(result);
done:
    release_views(view, VIEWS);
    return result;
}

/*
 * kth_magnitude(values, ok, k) -> the k-th smallest (0-based) |v| over the values (n,) f64 where
 * ok (n,) u8 is set (green.py's clip limits, the twin of gathering and np.partition). The bit
 * patterns of non-negative doubles order like the numbers, so the k-th is found by radix
 * selection: counts of the top 16 bits, then of the next 16 within the bin holding k, then the
 * few values left are sorted. Three passes, no copy of the values. Raises unless 0 <= k < the
 * number of ok values.
 *
 * kth_magnitude(values, ok, k, top): the same, given top (65536 i64), the counts of the top 16
 * bits that a pass computing the values made (green_codes): the first pass is skipped, and the
 * values of k's bin are copied in one pass and narrowed in the copy (at most 2^23 of them; more
 * are narrowed over the values, as without top). Raises when k's bin does not hold the number
 * of values its count says.
 */

static int bits_order(const void *x, const void *y)
{
    uint64_t a = *(const uint64_t *)x, b = *(const uint64_t *)y;
    return (a > b) - (a < b);
}

/* The bin of `counts` (65536) holding the k-th, with k made relative to that bin. */
static Py_ssize_t bin_of(const int64_t *counts, int64_t *k)
{
    Py_ssize_t bin = 0;
    while (*k >= counts[bin]) *k -= counts[bin++];
    return bin;
}

PyObject *kth_magnitude(PyObject *self, PyObject *args)
{
    enum { VALUES, VALUE_OK, TOP, VIEWS };
    Py_buffer view[VIEWS];
    long long k_in;
    view[TOP].buf = NULL, view[TOP].obj = NULL, view[TOP].len = 0;
    if (!PyArg_ParseTuple(args, "y*y*L|y*", &view[VALUES], &view[VALUE_OK], &k_in, &view[TOP]))
        return NULL;
    PyObject *result = NULL;
    int64_t *counts = NULL;
    uint64_t *rest = NULL, *copied = NULL;
    Py_ssize_t n = view[VALUES].len / (Py_ssize_t)sizeof(double);
    int given = view[TOP].obj != NULL;
    if (!check_length(&view[VALUES], n, sizeof(double), "values") || !check_length(&view[VALUE_OK], n, 1, "ok") ||
        (given && !check_length(&view[TOP], 65536, sizeof(int64_t), "top")))
        goto done;
    counts = calloc(65536, sizeof(int64_t));
    if (!counts) {
        PyErr_NoMemory();
        goto done;
    }
    const double *V = view[VALUES].buf;
    const uint8_t *OK = view[VALUE_OK].buf;
    int64_t total = 0, k = (int64_t)k_in, kept = 0;
    uint64_t top = 0, middle = 0, found = 0;
    int failed = 0;

    Py_BEGIN_ALLOW_THREADS
    if (given) {
        memcpy(counts, view[TOP].buf, 65536 * sizeof(int64_t));
        for (int bin = 0; bin < 65536; bin++) total += counts[bin];
    } else
        for (Py_ssize_t i = 0; i < n; i++)
            if (OK[i]) counts[magnitude_bits(V[i]) >> 48]++, total++;
    if (k < 0 || k >= total)
        failed = 1;
    else if (given && counts[top = (uint64_t)bin_of(counts, &k)] <= ((int64_t)1 << 23)) {
        /* one pass copies k's bin; the next 16 bits and the rest are narrowed in the copy */
        int64_t size = counts[top], got = 0;
        copied = malloc((size_t)(size ? size : 1) * sizeof(uint64_t));
        if (!copied)
            failed = 2;
        else {
            for (Py_ssize_t i = 0; i < n && got <= size; i++) {
                if (!OK[i]) continue;
                uint64_t bits = magnitude_bits(V[i]);
                if (bits >> 48 == top) {
                    if (got == size) {
                        got++;
                        break;
                    }
                    copied[got++] = bits;
                }
            }
            if (got != size)
                failed = 3;
            else {
                memset(counts, 0, 65536 * sizeof(int64_t));
                for (int64_t i = 0; i < size; i++) counts[(copied[i] >> 32) & 0xffff]++;
                middle = (uint64_t)bin_of(counts, &k);
                uint64_t prefix = (top << 16) | middle;
                for (int64_t i = 0; i < size; i++)
                    if (copied[i] >> 32 == prefix) copied[kept++] = copied[i];
                qsort(copied, (size_t)kept, sizeof(uint64_t), bits_order);
                found = copied[k];
            }
        }
    } else {
        if (!given) top = (uint64_t)bin_of(counts, &k);
        memset(counts, 0, 65536 * sizeof(int64_t));
        for (Py_ssize_t i = 0; i < n; i++) {
            if (!OK[i]) continue;
            uint64_t bits = magnitude_bits(V[i]);
            if (bits >> 48 == top) counts[(bits >> 32) & 0xffff]++;
        }
        middle = (uint64_t)bin_of(counts, &k);
        int64_t size = counts[middle];
        rest = malloc((size_t)size * sizeof(uint64_t));
        if (!rest)
            failed = 2;
        else {
            uint64_t prefix = (top << 16) | middle;
            for (Py_ssize_t i = 0; i < n; i++) {
                if (!OK[i]) continue;
                uint64_t bits = magnitude_bits(V[i]);
                if (bits >> 32 == prefix) rest[kept++] = bits;
            }
            qsort(rest, (size_t)kept, sizeof(uint64_t), bits_order);
            found = rest[k];
        }
    }
    Py_END_ALLOW_THREADS

    if (failed == 1)
        PyErr_Format(PyExc_IndexError, "_native: k = %lld outside [0, %lld)", k_in, (long long)total);
    else if (failed == 2)
        PyErr_NoMemory();
    else if (failed == 3)
        PyErr_SetString(PyExc_ValueError, "_native: kth_magnitude's top counts are not those of the values");
    else {
        double value;
        memcpy(&value, &found, sizeof value);
        result = PyFloat_FromDouble(value);
    }
done:
    free(counts);
    free(rest);
    free(copied);
    release_views(view, given ? VIEWS : VIEWS - 1);
    return result;
}

/*
 * green_sums(a, b, block_ok, rows, width, limit_a, limit_b, scale, part, tile, y0, labels, keys,
 *            tiles, islands) -> None
 *
 * The exact sums of the clipped products over a band of blocks (rows, width) starting at block
 * row y0: with ca, cb = a, b clipped to +-limit, each of ca cb, ca^2, cb^2 is split as in
 * validate/bands.py (x = v * scale, p0 = floor(x), p1 = rint((x - p0) * part)) and the integer
 * parts are added, with a count of usable blocks: 7 int64 per tile of tile x tile blocks into
 * tiles (tile rows from y0's, width in tiles; one cell when tile is 0) and, unless keys is -1 (no
 * labels), per label of labels (rows, width) i64 in [0, keys) into islands (keys, 7); negative
 * labels are skipped. Raises on a label >= keys.
 */
/* floor and round-half-to-even (np.floor, np.rint) of |x| < 2^52 with basic operations only:
 * the libm calls are not inlined on baseline x86-64 and cost more than the rest of the pass.
 * Truncation toward zero is exact below 2^63; adding and taking off 2^52 rounds a non-negative
 * x < 2^52 to the nearest integer, ties to even, in the default rounding mode (x - p0 is in
 * [0, 1), so the second part is never negative). */
static inline int64_t floor_small(double x)
{
    int64_t t = (int64_t)x;
    return t - ((double)t > x); /* branch-free: the sign of x is anyone's guess */
}

static inline int64_t rint_nonnegative(double x)
{
    const double big = (double)((int64_t)1 << 52);
    return (int64_t)((x + big) - big);
}

/* The two parts of one value (bands.parts): p0 = floor(v scale), p1 = rint((v scale - p0) part). */
static inline void add_parts(double v, double scale, double part, int64_t *sums)
{
    double x = v * scale;
    int64_t p0 = floor_small(x);
    sums[0] += p0;
    sums[1] += rint_nonnegative((x - (double)p0) * part);
}

PyObject *green_sums(PyObject *self, PyObject *args)
{
    enum { TERM_A, TERM_B, BLOCK_OK, LABELS, TILES, ISLANDS, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t rows, width, tile, y0, keys;
    double limit_a, limit_b, scale, part;
    if (!PyArg_ParseTuple(args, "y*y*y*nnddddnny*nw*w*", &view[TERM_A], &view[TERM_B], &view[BLOCK_OK], &rows, &width, &limit_a,
                          &limit_b, &scale, &part, &tile, &y0, &view[LABELS], &keys, &view[TILES], &view[ISLANDS]))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t n = rows * width;
    int labelled = keys >= 0;
    Py_ssize_t tw = tile > 0 ? (width + tile - 1) / tile : 1;
    Py_ssize_t first = tile > 0 ? y0 / tile : 0;
    Py_ssize_t th = tile > 0 && rows > 0 ? (y0 + rows - 1) / tile - first + 1 : 1;
    if (rows < 0 || width < 0 || tile < 0 || y0 < 0 || !check_length(&view[TERM_A], n, sizeof(double), "a") ||
        !check_length(&view[TERM_B], n, sizeof(double), "b") || !check_length(&view[BLOCK_OK], n, 1, "block_ok") ||
        (labelled && !check_length(&view[LABELS], n, sizeof(int64_t), "labels")) ||
        !check_length(&view[TILES], th * tw * 7, sizeof(int64_t), "tiles") ||
        !check_length(&view[ISLANDS], (labelled ? keys : 0) * 7, sizeof(int64_t), "islands"))
        goto done;
    const double *A = view[TERM_A].buf, *B = view[TERM_B].buf;
    const uint8_t *OK = view[BLOCK_OK].buf;
    const int64_t *L = view[LABELS].buf;
    int64_t *T = view[TILES].buf, *I = view[ISLANDS].buf;
    Py_ssize_t bad = -1;

    Py_BEGIN_ALLOW_THREADS
    Py_ssize_t step = tile > 0 ? tile : (width > 0 ? width : 1);
    for (Py_ssize_t r = 0; r < rows && bad < 0; r++) {
        int64_t *cell = T + (tile > 0 ? (y0 + r) / tile - first : 0) * tw * 7;
        for (Py_ssize_t c0 = 0; c0 < width && bad < 0; c0 += step, cell += 7) {
            /* one tile's segment of the row: summed locally, then added to its cell */
            Py_ssize_t c1 = c0 + step < width ? c0 + step : width;
            int64_t sums[7] = {0, 0, 0, 0, 0, 0, 0};
            for (Py_ssize_t i = r * width + c0; i < r * width + c1; i++) {
                if (!OK[i]) continue;
                double ca = A[i] < -limit_a ? -limit_a : (A[i] > limit_a ? limit_a : A[i]);
                double cb = B[i] < -limit_b ? -limit_b : (B[i] > limit_b ? limit_b : B[i]);
                if (!labelled) {
                    add_parts(ca * cb, scale, part, sums);
                    add_parts(ca * ca, scale, part, sums + 2);
                    add_parts(cb * cb, scale, part, sums + 4);
                    sums[6]++;
                    continue;
                }
                int64_t parts[7] = {0, 0, 0, 0, 0, 0, 1};
                add_parts(ca * cb, scale, part, parts);
                add_parts(ca * ca, scale, part, parts + 2);
                add_parts(cb * cb, scale, part, parts + 4);
                for (int k = 0; k < 7; k++) sums[k] += parts[k];
                int64_t key = L[i];
                if (key < 0) continue;
                if (key >= keys) {
                    bad = i;
                    break;
                }
                for (int k = 0; k < 7; k++) I[key * 7 + k] += parts[k];
            }
            for (int k = 0; k < 7; k++) cell[k] += sums[k];
        }
    }
    Py_END_ALLOW_THREADS

    if (bad >= 0)
        PyErr_Format(PyExc_IndexError, "_native: block %zd has a label outside [0, %zd)", bad, keys);
    else {
        result = Py_None;
        Py_INCREF(result);
    }
done:
    release_views(view, VIEWS);
    return result;
}

/*
 * unit_sums(n, safe, mask, plausible, count, scale, part, out) -> bool
 *
 * Step 3's exact sums of the unit components of a band (normalmap.unit_sums): for count texels
 * of n (count, 3) f64 and their lengths safe (count,) f64, the integer part sums (as add_parts
 * makes them: x = v scale, p0 = floor(x), p1 = rint((x - p0) part)) of n_z / safe over mask
 * into out[0..1] and, when plausible (count,) u8 is given (else of length 0), of n_k / safe
 * over plausible into out[2 + 2 k .. 3 + 2 k]; out (8,) i64 is overwritten. Returns False,
 * leaving out unspecified, when a value is not finite or |x| >= 2^26 (outside the parts'
 * bound: the numpy twin decides what such a band gives) or count > 2^27.
 */
PyObject *unit_sums(PyObject *self, PyObject *args)
{
    enum { N, SAFE, MASK, PLAUSIBLE, OUT, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t count;
    double scale, part;
    if (!PyArg_ParseTuple(args, "y*y*y*y*nddw*", &view[N], &view[SAFE], &view[MASK], &view[PLAUSIBLE], &count, &scale, &part,
                          &view[OUT]))
        return NULL;
    PyObject *result = NULL;
    int spaced = view[PLAUSIBLE].len > 0;
    if (count < 0 || !check_length(&view[N], count * 3, sizeof(double), "n") ||
        !check_length(&view[SAFE], count, sizeof(double), "safe") || !check_length(&view[MASK], count, 1, "mask") ||
        (spaced && !check_length(&view[PLAUSIBLE], count, 1, "plausible")) || !check_length(&view[OUT], 8, sizeof(int64_t), "out"))
        goto done;
    const double *n = view[N].buf, *safe = view[SAFE].buf;
    const uint8_t *mask = view[MASK].buf, *plausible = view[PLAUSIBLE].buf;
    int64_t *out = view[OUT].buf;
    int ok = count <= ((Py_ssize_t)1 << 27);
    const double bound = (double)((int64_t)1 << 26);

    Py_BEGIN_ALLOW_THREADS
    int64_t sums[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    for (Py_ssize_t i = 0; i < count && ok; i++) {
        int in_mask = mask[i] != 0, in_space = spaced && plausible[i];
        if (!in_mask && !in_space) continue;
        for (int k = in_space ? 0 : 2; k < 3; k++) {
            double x = (n[3 * i + k] / safe[i]) * scale;
            if (!(fabs(x) < bound)) { /* also NaN */
                ok = 0;
                break;
            }
            int64_t p0 = floor_small(x);
            int64_t p1 = rint_nonnegative((x - (double)p0) * part);
            if (k == 2 && in_mask) sums[0] += p0, sums[1] += p1;
            if (in_space) sums[2 + 2 * k] += p0, sums[3 + 2 * k] += p1;
        }
    }
    for (int k = 0; k < 8; k++) out[k] = sums[k];
    Py_END_ALLOW_THREADS

    result = PyBool_FromLong(ok);
done:
    release_views(view, VIEWS);
    return result;
}

/*
 * texel_codes(raw, rows, width, stride, table, clip, mask, tol, plausible_length, into_z, away_z,
 *             scale, part, deviation, tilt, rows_hit, columns_hit, counts, sums, wide) -> bool
 *
 * Step 3 of one band of 16-bit codes (normalmap.texel_codes): raw (rows, width, stride) u16 with
 * stride >= 3; each texel's normal is (table[r], table[g], table[b]) from table (65536,) f64.
 * Per texel, as the numpy twin: xy = x x + y y, length = sqrt(xy + z z), deviation =
 * |length - 1|, safe = length where it is > 0 else 1. Over the texels of mask (rows * width u8,
 * or empty: every texel), in row-major order: deviation and tilt = sqrt(xy) / safe gathered into
 * deviation and tilt (f64, room for every masked texel); counts[0] the texels with deviation <=
 * tol, [1] those with z <= 0, [2] those whose clip[r] or clip[g] is set (clip (65536,) u8, or
 * empty: no clipping test); with plausible_length >= 0, the plausible texels (deviation <=
 * plausible_length) counted in [3], those with z / safe < into_z in [4] and with z / safe <
 * away_z in [5]; [6] the texels gathered. Boxes: rows_hit (4, rows) and columns_hit (4, width)
 * u8 mark the rows and columns holding a texel that is not unit length (0), has z <= 0 (1), is
 * clipped (2), points into the surface (3). sums (8,) i64 as unit_sums makes them (n_z / safe
 * over the mask, n_k / safe over the plausible texels). Every output is overwritten. Returns
 * False, the outputs then unspecified, when a masked texel's component falls outside the parts'
 * bound (unit_sums; the numpy twin then decides what the band gives). wide: each row's arithmetic
 * four texels at a time where the CPU has AVX2 (texel_row_wide, the same bits).
 */
/* texel_codes' per-texel arithmetic for the texels [c, c + 1) of a row: deviation, tilt and the
 * unit vector (3 per texel). */
static inline void texel_row_scalar(const uint16_t *line, Py_ssize_t c, Py_ssize_t stride, const double *table, double *dev_row,
                                    double *tilt_row, double *unit_row)
{
    const uint16_t *code = line + c * stride;
    double x = table[code[0]], y = table[code[1]], z = table[code[2]];
    double xy = x * x;
    xy += y * y;
    double length = sqrt(xy + z * z);
    double safe = length > 0 ? length : 1.0;
    dev_row[c] = fabs(length - 1.0);
    tilt_row[c] = sqrt(xy) / safe;
    unit_row[3 * c] = x / safe;
    unit_row[3 * c + 1] = y / safe;
    unit_row[3 * c + 2] = z / safe;
}

#ifdef VALIDATE_WIDE
/* texel_row_scalar on the texels [0, width - width % 4) of a row, four at a time: the same
 * operations lane by lane (IEEE additions, multiplications, divisions and square roots round each
 * lane exactly as the scalar ones, no lane depends on another, and no FMA is enabled), so the same
 * bits; the clearing of the sign bit is fabs's. Returns the texels done. */
__attribute__((target("avx2"))) static Py_ssize_t texel_row_wide(const uint16_t *line, Py_ssize_t width, Py_ssize_t stride,
                                                                const double *table, double *dev_row, double *tilt_row,
                                                                double *unit_row)
{
    const __m256d one = _mm256_set1_pd(1.0), zero = _mm256_setzero_pd(), sign = _mm256_set1_pd(-0.0);
    Py_ssize_t c = 0;
    for (; c + 4 <= width; c += 4) {
        const uint16_t *t0 = line + c * stride, *t1 = t0 + stride, *t2 = t1 + stride, *t3 = t2 + stride;
        __m256d x = _mm256_set_pd(table[t3[0]], table[t2[0]], table[t1[0]], table[t0[0]]);
        __m256d y = _mm256_set_pd(table[t3[1]], table[t2[1]], table[t1[1]], table[t0[1]]);
        __m256d z = _mm256_set_pd(table[t3[2]], table[t2[2]], table[t1[2]], table[t0[2]]);
        __m256d xy = _mm256_add_pd(_mm256_mul_pd(x, x), _mm256_mul_pd(y, y));
        __m256d length = _mm256_sqrt_pd(_mm256_add_pd(xy, _mm256_mul_pd(z, z)));
        __m256d safe = _mm256_blendv_pd(one, length, _mm256_cmp_pd(length, zero, _CMP_GT_OQ)); /* NaN: 1 */
        _mm256_storeu_pd(dev_row + c, _mm256_andnot_pd(sign, _mm256_sub_pd(length, one)));
        _mm256_storeu_pd(tilt_row + c, _mm256_div_pd(_mm256_sqrt_pd(xy), safe));
        double ux[4], uy[4], uz[4];
        _mm256_storeu_pd(ux, _mm256_div_pd(x, safe));
        _mm256_storeu_pd(uy, _mm256_div_pd(y, safe));
        _mm256_storeu_pd(uz, _mm256_div_pd(z, safe));
        double *unit = unit_row + 3 * c;
        for (int lane = 0; lane < 4; lane++) {
            unit[3 * lane] = ux[lane];
            unit[3 * lane + 1] = uy[lane];
            unit[3 * lane + 2] = uz[lane];
        }
    }
    return c;
}
#endif

PyObject *texel_codes(PyObject *self, PyObject *args)
{
    enum { RAW, TABLE, CLIP, MASK, DEVIATION, TILT, ROWS_HIT, COLUMNS_HIT, COUNTS, SUMS, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t rows, width, stride;
    double tol, plausible_length, into_z, away_z, scale, part;
    int wide;
    if (!PyArg_ParseTuple(args, "y*nnny*y*y*ddddddw*w*w*w*w*w*p", &view[RAW], &rows, &width, &stride, &view[TABLE], &view[CLIP],
                          &view[MASK], &tol, &plausible_length, &into_z, &away_z, &scale, &part, &view[DEVIATION], &view[TILT],
                          &view[ROWS_HIT], &view[COLUMNS_HIT], &view[COUNTS], &view[SUMS], &wide))
        return NULL;
#ifdef VALIDATE_WIDE
    wide = wide && __builtin_cpu_supports("avx2");
#else
    wide = 0;
#endif
    PyObject *result = NULL;
    Py_ssize_t texels = rows * width;
    int masked = view[MASK].len > 0, clipping = view[CLIP].len > 0, spaced = plausible_length >= 0.0;
    if (rows < 0 || width < 0 || stride < 3 || !check_length(&view[RAW], texels * stride, 2, "raw") ||
        !check_length(&view[TABLE], 65536, sizeof(double), "table") || (clipping && !check_length(&view[CLIP], 65536, 1, "clip")) ||
        (masked && !check_length(&view[MASK], texels, 1, "mask")) || !check_length(&view[ROWS_HIT], 4 * rows, 1, "rows_hit") ||
        !check_length(&view[COLUMNS_HIT], 4 * width, 1, "columns_hit") || !check_length(&view[COUNTS], 7, sizeof(int64_t), "counts") ||
        !check_length(&view[SUMS], 8, sizeof(int64_t), "sums"))
        goto done;
    Py_ssize_t room = view[DEVIATION].len / (Py_ssize_t)sizeof(double);
    if (view[TILT].len / (Py_ssize_t)sizeof(double) < room) room = view[TILT].len / (Py_ssize_t)sizeof(double);
    const uint16_t *raw = view[RAW].buf;
    const double *table = view[TABLE].buf;
    const uint8_t *clip = view[CLIP].buf, *mask = view[MASK].buf;
    double *deviation = view[DEVIATION].buf, *tilt = view[TILT].buf;
    uint8_t *rows_hit = view[ROWS_HIT].buf, *columns_hit = view[COLUMNS_HIT].buf;
    int64_t *counts_out = view[COUNTS].buf, *sums_out = view[SUMS].buf;
    int ok = texels <= ((Py_ssize_t)1 << 27), full = 0;
    const double bound = (double)((int64_t)1 << 26);

    /* per row: the arithmetic first, in a loop without branches the divider can pipeline, then
     * the masks, counts, boxes and parts */
    double *scratch = malloc((size_t)(width > 0 ? width : 1) * 5 * sizeof(double));
    if (!scratch) {
        PyErr_NoMemory();
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS
    int64_t counts[7] = {0, 0, 0, 0, 0, 0, 0}, sums[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    memset(rows_hit, 0, (size_t)(4 * rows));
    memset(columns_hit, 0, (size_t)(4 * width));
    double *dev_row = scratch, *tilt_row = scratch + width, *unit_row = scratch + 2 * width; /* unit: 3 per texel */
    Py_ssize_t gathered = 0;
    for (Py_ssize_t row = 0; row < rows && ok && !full; row++) {
        const uint16_t *line = raw + row * width * stride;
        const uint8_t *line_mask = masked ? mask + row * width : NULL;
        Py_ssize_t c0 = 0;
#ifdef VALIDATE_WIDE
        if (wide) c0 = texel_row_wide(line, width, stride, table, dev_row, tilt_row, unit_row);
#endif
        for (Py_ssize_t c = c0; c < width; c++) texel_row_scalar(line, c, stride, table, dev_row, tilt_row, unit_row);
        /* written out with scalars (no loops over k, no arrays on the stack): the compiler keeps
         * the counts and sums in registers */
        uint8_t hit0 = 0, hit1 = 0, hit2 = 0, hit3 = 0;
        uint8_t *column0 = columns_hit, *column1 = columns_hit + width, *column2 = columns_hit + 2 * width,
                *column3 = columns_hit + 3 * width;
        int64_t unit_count = 0, nonpositive = 0, clipped = 0, plausible_count = 0, into = 0, away = 0;
        int64_t s0 = 0, s1 = 0, s2 = 0, s3 = 0, s4 = 0, s5 = 0, s6 = 0, s7 = 0;
        for (Py_ssize_t c = 0; c < width; c++) {
            if (masked && !line_mask[c]) continue;
            if (gathered >= room) {
                full = 1;
                break;
            }
            const uint16_t *code = line + c * stride;
            double dev = dev_row[c];
            deviation[gathered] = dev;
            tilt[gathered] = tilt_row[c];
            gathered++;
            uint8_t not_unit = !(dev <= tol), down = table[code[2]] <= 0.0;
            uint8_t cut = clipping ? (uint8_t)(clip[code[0]] | clip[code[1]]) : 0;
            unit_count += !not_unit;
            nonpositive += down;
            clipped += cut;
            /* the parts of all three components (the x and y ones kept where plausible) */
            const double *unit = unit_row + 3 * c;
            double x0 = unit[0] * scale, x1 = unit[1] * scale, x2 = unit[2] * scale;
            int fine = (fabs(x0) < bound) & (fabs(x1) < bound) & (fabs(x2) < bound); /* also NaN */
            ok &= fine;
            if (!fine) break;
            int64_t a0 = floor_small(x0), a1 = floor_small(x1), a2 = floor_small(x2);
            int64_t b0 = rint_nonnegative((x0 - (double)a0) * part), b1 = rint_nonnegative((x1 - (double)a1) * part),
                    b2 = rint_nonnegative((x2 - (double)a2) * part);
            int plausible = spaced && dev <= plausible_length;
            int64_t keep = -(int64_t)plausible;
            s0 += a2, s1 += b2;
            s2 += a0 & keep, s3 += b0 & keep, s4 += a1 & keep, s5 += b1 & keep, s6 += a2 & keep, s7 += b2 & keep;
            uint8_t inward = (uint8_t)(plausible & (unit[2] < into_z));
            plausible_count += plausible;
            into += inward;
            away += plausible & (unit[2] < away_z);
            hit0 |= not_unit, hit1 |= down, hit2 |= cut, hit3 |= inward; /* no branch to mispredict */
            column0[c] |= not_unit, column1[c] |= down, column2[c] |= cut, column3[c] |= inward;
        }
        counts[0] += unit_count, counts[1] += nonpositive, counts[2] += clipped;
        counts[3] += plausible_count, counts[4] += into, counts[5] += away;
        sums[0] += s0, sums[1] += s1, sums[2] += s2, sums[3] += s3, sums[4] += s4, sums[5] += s5, sums[6] += s6, sums[7] += s7;
        rows_hit[row] = hit0, rows_hit[rows + row] = hit1, rows_hit[2 * rows + row] = hit2, rows_hit[3 * rows + row] = hit3;
    }
    counts[6] = gathered;
    for (int k = 0; k < 7; k++) counts_out[k] = counts[k];
    for (int k = 0; k < 8; k++) sums_out[k] = sums[k];
    Py_END_ALLOW_THREADS
    free(scratch);

    if (full)
        PyErr_SetString(PyExc_ValueError, "_native: texel_codes has no room for every masked texel's values");
    else
        result = PyBool_FromLong(ok);
done:
    release_views(view, VIEWS);
    return result;
}

/* The normal-map codes. */

/*
 * decode_codes(raw, rows, width, stride, channels, tables, x, y, z): planes of the decoded normal
 * of each texel's 8-bit codes, through tables (256, 3) f64 (the decoding of every code, per
 * channel): out_k[i] = tables[raw[i, k], k] for k < channels, from raw (rows, width, stride) u8
 * into planes (rows, width) f64 (x, y and, for channels = 3, z).
 */
PyObject *decode_codes(PyObject *self, PyObject *args)
{
    enum { RAW, TABLES, OUT_X, OUT_Y, OUT_Z, VIEWS }; /* OUT_X + k: channel k's plane */
    Py_buffer view[VIEWS];
    Py_ssize_t rows, width, stride, channels;
    if (!PyArg_ParseTuple(args, "y*nnnny*w*w*w*", &view[RAW], &rows, &width, &stride, &channels, &view[TABLES], &view[OUT_X],
                          &view[OUT_Y], &view[OUT_Z]))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t n = rows * width;
    if (rows < 0 || width < 0 || channels < 1 || channels > 3 || stride < channels) {
        PyErr_SetString(PyExc_ValueError, "_native: decode_codes needs 1 <= channels <= 3 <= stride");
        goto done;
    }
    if (!check_length(&view[RAW], n * stride, 1, "raw") || !check_length(&view[TABLES], 256 * 3, sizeof(double), "tables") ||
        !check_length(&view[OUT_X], channels > 0 ? n : 0, sizeof(double), "x") ||
        !check_length(&view[OUT_Y], channels > 1 ? n : 0, sizeof(double), "y") ||
        !check_length(&view[OUT_Z], channels > 2 ? n : 0, sizeof(double), "z"))
        goto done;
    const uint8_t *raw = view[RAW].buf;
    const double *tables = view[TABLES].buf;

    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t k = 0; k < channels; k++) {
        double *out = view[OUT_X + k].buf, table[256];
        for (int code = 0; code < 256; code++) table[code] = tables[3 * code + k];
        for (Py_ssize_t i = 0; i < n; i++) out[i] = table[raw[i * stride + k]];
    }
    Py_END_ALLOW_THREADS

    result = Py_None;
    Py_INCREF(result);
done:
    release_views(view, VIEWS);
    return result;
}

/*
 * pack_codes(raw, rows, width, stride, channels, keys): the integer key of each texel's 8-bit code
 * values, keys[i] = (c0 << 16) | (c1 << 8) | c2 for channels = 3 (c0 << 8 | c1 for 2), from raw
 * (rows, width, stride) u8 into keys (rows, width) i32 (validate/normalmap.py's pack_codes).
 *
 * code_histogram(keys, mask, limit) -> bytes: the distinct keys of keys (n,) i32 (each in [0,
 * limit), limit <= 2^24), where mask (n,) u8 is set (every texel when mask is empty), in ascending order, each
 * with its number of texels: (key, count) pairs of i64. Raises on a key outside.
 */
PyObject *pack_codes(PyObject *self, PyObject *args)
{
    enum { RAW, KEYS, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t rows, width, stride, channels;
    if (!PyArg_ParseTuple(args, "y*nnnnw*", &view[RAW], &rows, &width, &stride, &channels, &view[KEYS]))
        return NULL;
    PyObject *result = NULL;
    if (rows < 0 || width < 0 || channels < 1 || channels > 3 || stride < channels) {
        PyErr_SetString(PyExc_ValueError, "_native: pack_codes needs 1 <= channels <= 3 <= stride");
        goto done;
    }
    if (!check_length(&view[RAW], rows * width * stride, 1, "raw") ||
        !check_length(&view[KEYS], rows * width, sizeof(int32_t), "keys"))
        goto done;
    const uint8_t *raw = view[RAW].buf;
    int32_t *keys = view[KEYS].buf;

    Py_BEGIN_ALLOW_THREADS
    Py_ssize_t n = rows * width;
    for (Py_ssize_t i = 0; i < n; i++) {
        const uint8_t *texel = raw + i * stride;
        int32_t key = 0;
        for (Py_ssize_t k = 0; k < channels; k++) key = (key << 8) | texel[k];
        keys[i] = key;
    }
    Py_END_ALLOW_THREADS

    result = Py_None;
    Py_INCREF(result);
done:
    release_views(view, VIEWS);
    return result;
}

static int key_order(const void *x, const void *y)
{
    int32_t a = *(const int32_t *)x, b = *(const int32_t *)y;
    return (a > b) - (a < b);
}

#define CODE_SPACE ((Py_ssize_t)1 << 24) /* three 8-bit channels */
#define CODE_PAGE 512               /* counts per page: an 8 x 8 x 8 block of codes */

PyObject *code_histogram(PyObject *self, PyObject *args)
{
    enum { KEYS, MASK, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t limit;
    if (!PyArg_ParseTuple(args, "y*y*n", &view[KEYS], &view[MASK], &limit))
        return NULL;
    PyObject *result = NULL;
    int64_t **pages = NULL, *pairs = NULL;
    int32_t *distinct = NULL;
    Py_ssize_t n = view[KEYS].len / (Py_ssize_t)sizeof(int32_t);
    if (!check_length(&view[KEYS], n, sizeof(int32_t), "keys") || (view[MASK].len && !check_length(&view[MASK], n, 1, "mask")))
        goto done;
    if (limit < 1 || limit > CODE_SPACE) {
        PyErr_SetString(PyExc_ValueError, "_native: code_histogram's limit is outside [1, 2^24]");
        goto done;
    }
    /* Counted at the Morton index of the key's three bytes, so that near codes (neighbouring
     * texels) share cache lines and pages, in pages of CODE_PAGE counts made when a code of
     * theirs first appears: memory follows the codes present (a map has thousands, not 2^24). */
    uint32_t spread[256];
    for (uint32_t v = 0; v < 256; v++) {
        uint32_t bits = 0;
        for (int b = 0; b < 8; b++) bits |= ((v >> b) & 1u) << (3 * b);
        spread[v] = bits;
    }
    pages = calloc((size_t)(CODE_SPACE / CODE_PAGE), sizeof(int64_t *));
    Py_ssize_t capacity = 4096, found = 0, bad = -1;
    distinct = malloc((size_t)capacity * sizeof(int32_t));
    if (!pages || !distinct) {
        PyErr_NoMemory();
        goto done;
    }
    const int32_t *keys = view[KEYS].buf;
    const uint8_t *mask = view[MASK].len ? view[MASK].buf : NULL;
    int failed = 0;

    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < n; i++) {
        if (mask && !mask[i]) continue;
        int32_t key = keys[i];
        if (key < 0 || key >= limit) {
            bad = i;
            break;
        }
        uint32_t at = spread[(key >> 16) & 255] << 2 | spread[(key >> 8) & 255] << 1 | spread[key & 255];
        int64_t *page = pages[at / CODE_PAGE];
        if (!page) {
            page = pages[at / CODE_PAGE] = calloc(CODE_PAGE, sizeof(int64_t));
            if (!page) {
                failed = 1;
                break;
            }
        }
        if (page[at % CODE_PAGE]++) continue;
        if (found == capacity) {
            int32_t *grown = realloc(distinct, (size_t)(2 * capacity) * sizeof(int32_t));
            if (!grown) {
                failed = 1;
                break;
            }
            distinct = grown;
            capacity *= 2;
        }
        distinct[found++] = key;
    }
    if (!failed && bad < 0) {
        qsort(distinct, (size_t)found, sizeof(int32_t), key_order);
        pairs = malloc((size_t)(found ? found : 1) * 2 * sizeof(int64_t));
        if (!pairs)
            failed = 1;
        else
            for (Py_ssize_t j = 0; j < found; j++) {
                int32_t key = distinct[j];
                uint32_t at = spread[(key >> 16) & 255] << 2 | spread[(key >> 8) & 255] << 1 | spread[key & 255];
                pairs[2 * j] = key;
                pairs[2 * j + 1] = pages[at / CODE_PAGE][at % CODE_PAGE];
            }
    }
    Py_END_ALLOW_THREADS

    if (failed)
        PyErr_NoMemory();
    else if (bad >= 0)
        PyErr_Format(PyExc_IndexError, "_native: texel %zd has a code key outside [0, %zd)", bad, limit);
    else
        result = PyBytes_FromStringAndSize((const char *)pairs, found * 2 * (Py_ssize_t)sizeof(int64_t));
done:
    if (pages)
        for (Py_ssize_t k = 0; k < CODE_SPACE / CODE_PAGE; k++) free(pages[k]);
    free(pages);
    free(distinct);
    free(pairs);
    release_views(view, VIEWS);
    return result;
}

/*
 * hypothesis_counts(codes, count, weights, tables, entries, tol, spread, lengths, counts)
 *
 * Step 2 of the validator (normalmap.hypothesis_counts' twin): for each of COUNT sampled texels,
 * integer codes (r, g, b) in codes (count * 3) i32, each below ENTRIES, the length of its normal
 * under each decoding hypothesis from tables (4 * entries) f64 of squared components (standard
 * 2c - 1, c itself as z_zero's blue, the sRGB-encoded and -decoded 2c - 1): the standard one's
 * square root into lengths (count) f64, and the texel (weights[i] times when weights (count) i64
 * is given, else once) counted in counts (5) i64: [0] when informative (the deviations
 * | |n| - 1 | of the four hypotheses spread by more than SPREAD), [1 + h] when informative and
 * hypothesis h's deviation is at most TOL. The sums in the numpy twin's order, (x^2 + y^2) + z^2.
 * IndexError for a code out of range.
 */
PyObject *hypothesis_counts(PyObject *self, PyObject *args)
{
    enum { CODES, WEIGHTS, TABLES, LENGTHS, COUNTS, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t count, entries;
    double tol, spread;
    if (!PyArg_ParseTuple(args, "y*ny*y*nddw*w*", &view[CODES], &count, &view[WEIGHTS], &view[TABLES], &entries, &tol, &spread,
                          &view[LENGTHS], &view[COUNTS]))
        return NULL;
    PyObject *result = NULL;
    int weighted = view[WEIGHTS].len > 0;
    if (count < 0 || entries < 1 || !check_length(&view[CODES], count * 3, sizeof(int32_t), "codes") ||
        (weighted && !check_length(&view[WEIGHTS], count, sizeof(int64_t), "weights")) ||
        !check_length(&view[TABLES], 4 * entries, sizeof(double), "tables") ||
        !check_length(&view[LENGTHS], count, sizeof(double), "lengths") || !check_length(&view[COUNTS], 5, sizeof(int64_t), "counts"))
        goto done;
    const int32_t *codes = view[CODES].buf;
    const int64_t *weights = view[WEIGHTS].buf;
    const double *standard = view[TABLES].buf, *unit = standard + entries, *encoded = unit + entries, *decoded = encoded + entries;
    double *lengths = view[LENGTHS].buf;
    int64_t *out = view[COUNTS].buf;
    Py_ssize_t bad = -1;

    Py_BEGIN_ALLOW_THREADS
    int64_t sums[5] = {0, 0, 0, 0, 0};
    for (Py_ssize_t i = 0; i < count; i++) {
        int32_t r = codes[3 * i], g = codes[3 * i + 1], b = codes[3 * i + 2];
        if (r < 0 || g < 0 || b < 0 || r >= entries || g >= entries || b >= entries) {
            bad = i;
            break;
        }
        double rg = standard[r] + standard[g];
        double length = sqrt(rg + standard[b]);
        double dev[4] = {fabs(length - 1.0), fabs(sqrt(rg + unit[b]) - 1.0),
                         fabs(sqrt((encoded[r] + encoded[g]) + encoded[b]) - 1.0),
                         fabs(sqrt((decoded[r] + decoded[g]) + decoded[b]) - 1.0)};
        lengths[i] = length;
        double high = dev[0], low = dev[0];
        for (int h = 1; h < 4; h++) {
            if (dev[h] > high) high = dev[h];
            if (dev[h] < low) low = dev[h];
        }
        if (!(high - low > spread)) continue;
        int64_t w = weighted ? weights[i] : 1;
        sums[0] += w;
        for (int h = 0; h < 4; h++)
            if (dev[h] <= tol) sums[1 + h] += w;
    }
    for (int k = 0; k < 5; k++) out[k] = sums[k];
    Py_END_ALLOW_THREADS

    if (bad >= 0) {
        PyErr_Format(PyExc_IndexError, "_native: hypothesis_counts: texel %zd has a code outside [0, %zd)", bad, entries);
        goto done;
    }
    result = Py_None;
    Py_INCREF(result);
done:
    release_views(view, VIEWS);
    return result;
}
