/*
 * The plain OBJ reader's text pass, compiled: tangentbake/ingest/obj_plain.py's scan_indexed
 * (its numpy twin, which says what the subset is) calls these on byte ranges of the file that
 * start at a line, in threads; the GIL is released while obj_count and obj_fill run and each
 * range writes only its own rows, so the result does not depend on the thread count.
 *
 * - obj_count: the v, vt, vn, f and comment lines of a range, and the form of its first face;
 * - obj_fill: every number of the range's lines, into rows numbered from the counts before it;
 * - obj_slow: the numbers obj_fill left to Python's own parser.
 *
 * The grammar read here is strict: lines "v x y z", "vt u v", "vn x y z" and "f c c c ...", a
 * number [+-]digits[.digits][(e|E)[+-]digits] (digits on at least one side of the point), a
 * corner index -?digits of at most 18 digits in one of the forms a, a/b, a//c, a/b/c, blanks
 * (space, tab) between tokens, LF or CRLF line ends, '#' comment lines of ASCII. Anything else
 * makes the range undecided (the call returns 0) and the caller runs the numpy twin, whose
 * verdict on such text is the reader's.
 *
 * Numbers are correctly rounded, as numpy.fromstring and float() parse them: a mantissa of at
 * most 2^53 with a decimal exponent of at most 22 either way is one exact integer times or
 * divided by one exact power of ten, a single rounding (the exact case of correctly rounded
 * parsing); every other number is left to obj_slow, which hands it to PyOS_string_to_double
 * (the parser numpy and float() call; it does not depend on the locale).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <float.h>
#include <stdint.h>
#include <string.h>

#include "_native.h"

/* The exact case needs each operation rounded once, to double (SSE2, not x87's extended
 * precision): elsewhere every number goes to obj_slow. */
#if defined(FLT_EVAL_METHOD) && FLT_EVAL_METHOD == 0
#define OP_EXACT_CASE 1
#else
#define OP_EXACT_CASE 0
#endif

/* 10^0 .. 10^22, each exact in a double: built by multiplying by ten, exact at every step. */
static double op_tens[23];
static int op_tens_ready = 0;

static void op_make_tens(void)
{
    if (op_tens_ready) return;
    double p = 1.0;
    for (int i = 0; i < 23; i++) {
        op_tens[i] = p;
        p *= 10.0;
    }
    op_tens_ready = 1;
}

/* Digits read eight bytes at a time where the compiler has the builtins and the bytes load
 * little-endian; elsewhere one at a time (the same values). */
#if defined(__GNUC__) && defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
#define OP_EIGHT 1
#else
#define OP_EIGHT 0
#endif
/* 10^n for n = 0..8, as integers */
static const uint64_t op_powers[9] = {1, 10, 100, 1000, 10000, 100000, 1000000, 10000000, 100000000};

static inline int op_digit(char c) { return c >= '0' && c <= '9'; }
static inline int op_blank(char c) { return c == ' ' || c == '\t'; }

/* The token ends here: a blank, the end of the range or of the line (LF, or CR before LF). 1 if
 * so, 0 if the byte is anything else (a bare CR among them). */
static inline int op_token_end(const char *p, const char *stop)
{
    if (p == stop) return 1;
    char c = *p;
    if (c == ' ' || c == '\t' || c == '\n') return 1;
    return c == '\r' && p + 1 < stop && p[1] == '\n';
}

/* Skip blanks; 1 if the line ends there (LF, CRLF or the end of the range), with *p at its end
 * (the LF, or stop), 0 if a token starts at *p, -1 for a bare CR. */
static inline int op_skip(const char **p, const char *stop)
{
    const char *q = *p;
    while (q < stop && op_blank(*q)) q++;
    *p = q;
    if (q == stop || *q == '\n') return 1;
    if (*q == '\r') {
        if (q + 1 < stop && q[1] == '\n') {
            *p = q + 1;
            return 1;
        }
        return -1;
    }
    return 0;
}

#if OP_EIGHT
/* The value of the first n (1 to 8) digits of the eight bytes at p, all of them digits, and n the
 * number of digits the eight bytes start with (0 to 8): eight bytes at a time, a field of a face
 * line being mostly shorter than eight digits. */
static inline int op_eight(const char *p, uint64_t *value)
{
    uint64_t bytes;
    memcpy(&bytes, p, 8);
    const uint64_t ones = 0x0101010101010101ULL;
    /* little-endian order: the first byte is the lowest. A digit's byte ^ '0' is 0..9, every
     * other byte's is 10 or more, and 10 or more plus 6 reaches 16 (a high nibble); a carry out
     * of a byte only moves into later bytes, after the first non-digit. */
    uint64_t x = bytes ^ (ones * '0');
    uint64_t not_digit = ((x + ones * 6) | x) & (ones * 0xF0);
    int n = not_digit ? __builtin_ctzll(not_digit) / 8 : 8;
    if (n == 0) return 0;
    /* the n digits moved to the top bytes (zeros before them), then pairs, quads and the eight
     * joined: a byte pair (a, b) as 10 a + b, a pair of pairs as 100 ab + cd, then 10^4 */
    x <<= 8 * (8 - n);
    x = (x * (10 * 256 + 1)) >> 8 & 0x00FF00FF00FF00FFULL;
    x = (x * (100 * 65536 + 1)) >> 16 & 0x0000FFFF0000FFFFULL;
    x = (x * (10000 * 4294967296ULL + 1)) >> 32;
    *value = x;
    return n;
}
#endif

/* The digits at *p (moved past them) appended to *w, their count returned; *overflow set where *w
 * would pass 2^64 - 1 (it is then no longer the digits' value). */
static inline Py_ssize_t op_digits(const char **p, const char *stop, uint64_t *w, int *overflow)
{
    const char *q = *p;
    uint64_t v = *w;
#if OP_EIGHT
    while (stop - q >= 8) {
        uint64_t chunk;
        int n = op_eight(q, &chunk);
        if (!n) break;
        uint64_t scaled;
        if (__builtin_mul_overflow(v, op_powers[n], &scaled) || __builtin_add_overflow(scaled, chunk, &v)) *overflow = 1;
        q += n;
        if (n < 8) break;
    }
#endif
    for (; q < stop && op_digit(*q); q++) {
        uint64_t d = (uint64_t)(*q - '0');
        if (v > (UINT64_MAX - d) / 10) *overflow = 1;
        v = v * 10 + d;
    }
    Py_ssize_t count = q - *p;
    *p = q;
    *w = v;
    return count;
}

/* One number at p: the position after it, or NULL if it is not one. *value is its double and
 * *slow 0, or *slow 1 where it is not the exact case (obj_slow parses it). */
static const char *op_number(const char *p, const char *stop, double *value, int *slow)
{
    int negative = 0;
    if (p < stop && (*p == '+' || *p == '-')) {
        negative = *p == '-';
        p++;
    }
    uint64_t w = 0;
    int too_many = 0;
    Py_ssize_t digits = op_digits(&p, stop, &w, &too_many);
    long scale = 0;
    if (p < stop && *p == '.') {
        p++;
        Py_ssize_t fraction = op_digits(&p, stop, &w, &too_many);
        digits += fraction;
        if (fraction >= 100000)
            too_many = 1; /* obj_slow's */
        else
            scale = -(long)fraction;
    }
    if (!digits) return NULL;
    long exponent = 0;
    int exponent_large = 0;
    if (p < stop && (*p == 'e' || *p == 'E')) {
        p++;
        int exponent_negative = 0;
        if (p < stop && (*p == '+' || *p == '-')) {
            exponent_negative = *p == '-';
            p++;
        }
        if (!(p < stop && op_digit(*p))) return NULL;
        while (p < stop && op_digit(*p)) {
            if (exponent < 100000)
                exponent = exponent * 10 + (*p - '0');
            else
                exponent_large = 1;
            p++;
        }
        if (exponent_negative) exponent = -exponent;
    }
    if (!op_token_end(p, stop)) return NULL;
    long q = exponent + scale;
    double v;
    if (!OP_EXACT_CASE || too_many || exponent_large) {
        *slow = 1;
        return p;
    }
    if (w == 0)
        v = 0.0;
    else if (w > ((uint64_t)1 << 53) || q < -22 || q > 22) {
        *slow = 1;
        return p;
    } else if (q >= 0)
        v = (double)w * op_tens[q];
    else
        v = (double)w / op_tens[-q];
    *value = negative ? -v : v;
    *slow = 0;
    return p;
}

/* One corner index field -?digits (1 to 18 digits) at p: the position after it, or NULL. */
static inline const char *op_index(const char *p, const char *stop, int64_t *value)
{
    int negative = 0;
    if (p < stop && *p == '-') {
        negative = 1;
        p++;
    }
    int64_t v = 0;
    int digits = 0;
#if OP_EIGHT
    if (stop - p >= 8) {
        uint64_t head;
        digits = op_eight(p, &head);
        v = (int64_t)head;
        p += digits;
        if (digits < 8) {
            if (!digits) return NULL;
            *value = negative ? -v : v;
            return p;
        }
    }
#endif
    while (p < stop && op_digit(*p)) {
        if (++digits > 18) return NULL;
        v = v * 10 + (*p - '0');
        p++;
    }
    if (!digits) return NULL;
    *value = negative ? -v : v;
    return p;
}

/* The fields of each corner form: a, a/b, a//c, a/b/c. */
static const int op_fields[4] = {1, 2, 2, 3};

/* One corner at p: its fields into out (up to 3), its form into *form; the position after it
 * (at a blank or the line's end), or NULL. */
static inline const char *op_corner(const char *p, const char *stop, int64_t *out, int *form)
{
    p = op_index(p, stop, &out[0]);
    if (!p) return NULL;
    *form = 0;
    if (p < stop && *p == '/') {
        p++;
        if (p < stop && *p == '/') {
            p = op_index(p + 1, stop, &out[1]);
            *form = 2;
        } else {
            p = op_index(p, stop, &out[1]);
            *form = 1;
            if (p && p < stop && *p == '/') {
                p = op_index(p + 1, stop, &out[2]);
                *form = 3;
            }
        }
        if (!p) return NULL;
    }
    return op_token_end(p, stop) ? p : NULL;
}

/* The face line whose corners start at p: its corner count and form (every corner one form,
 * `expect` unless it is -1), each corner's fields written to out (NULL: not written; at most
 * `most` corners then). The position of its end (the LF or stop), or NULL if it is not a face
 * line of the grammar. */
static const char *op_face(const char *p, const char *stop, int64_t *out, Py_ssize_t most, int expect, Py_ssize_t *k, int *form)
{
    Py_ssize_t corners = 0;
    int first = expect;
    for (;;) {
        int end = op_skip(&p, stop);
        if (end < 0) return NULL;
        if (end) break;
        int64_t fields[3];
        int f;
        p = op_corner(p, stop, fields, &f);
        if (!p || (first >= 0 && f != first)) return NULL;
        first = f;
        if (out) {
            if (corners >= most) return NULL;
            for (int i = 0; i < op_fields[f]; i++) *out++ = fields[i];
        }
        corners++;
    }
    if (corners < 3) return NULL;
    *k = corners;
    *form = first;
    return p;
}

/* The kind of the line at p: 0 v, 1 vt, 2 vn, 3 f, with *p past its letters and their blank;
 * -1 for anything else. */
static inline int op_kind(const char **p, const char *stop)
{
    const char *q = *p;
    if (q + 1 < stop && q[0] == 'f' && q[1] == ' ') {
        *p = q + 2;
        return 3;
    }
    if (q + 1 < stop && q[0] == 'v') {
        if (q[1] == ' ') {
            *p = q + 2;
            return 0;
        }
        if (q + 2 < stop && (q[1] == 't' || q[1] == 'n') && q[2] == ' ') {
            *p = q + 3;
            return q[1] == 't' ? 1 : 2;
        }
    }
    return -1;
}

/* Past the comment line at p (its '#'): at its LF or stop; NULL if a byte of it is not ASCII, is
 * a backslash or starts "usemtl" (the reader leaves those files to trimesh, comments and all). */
static inline const char *op_comment(const char *p, const char *stop)
{
    const char *end = memchr(p, '\n', (size_t)(stop - p));
    if (!end) end = stop;
    for (const char *q = p; q < end; q++) {
        if ((unsigned char)*q >= 0x80 || *q == '\\') return NULL;
        if (*q == 'u' && end - q >= 6 && memcmp(q, "usemtl", 6) == 0) return NULL;
    }
    return end;
}

/* The range [start, stop) of the buffer, checked to lie inside it; NULL with a ValueError. */
static const char *op_range(const char *caller, const Py_buffer *data, Py_ssize_t start, Py_ssize_t stop)
{
    if (!check_range(caller, "byte", start, stop, data->len)) return NULL;
    return (const char *)data->buf;
}

/*
 * obj_count(data, start, stop, counts): over the lines of data[start:stop) (start at a line),
 * counts (7,) i64 = the v, vt, vn and f lines, the comment lines, and the first face line's
 * corner count and form (0 a, 1 a/b, 2 a//c, 3 a/b/c; -1 -1 without a face). Returns 1, or 0
 * where a line is of no kind (or the first face line outside the grammar): undecided.
 */
PyObject *obj_count(PyObject *self, PyObject *args)
{
    enum { DATA, COUNTS, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t start, stop;
    if (!PyArg_ParseTuple(args, "y*nnw*", &view[DATA], &start, &stop, &view[COUNTS])) return NULL;
    PyObject *result = NULL;
    const char *base = op_range("obj_count", &view[DATA], start, stop);
    if (!base || !check_length_of("obj_count", &view[COUNTS], 7, sizeof(int64_t), "counts")) goto done;
    int64_t *counts = view[COUNTS].buf;
    int decided = 1;
    Py_BEGIN_ALLOW_THREADS
    int64_t n[5] = {0, 0, 0, 0, 0};
    Py_ssize_t k = -1;
    int form = -1;
    const char *p = base + start, *end = base + stop;
    while (p < end) {
        const char *line = p;
        if (*p == '#')
            n[4]++;
        else if (*p != '\n' && !(*p == '\r' && p + 1 < end && p[1] == '\n')) {
            int kind = op_kind(&p, end);
            if (kind < 0) {
                decided = 0;
                break;
            }
            n[kind]++;
            if (kind == 3 && k < 0 && !op_face(p, end, NULL, 0, -1, &k, &form)) {
                decided = 0;
                break;
            }
        }
        const char *next = memchr(line, '\n', (size_t)(end - line));
        p = next ? next + 1 : end;
    }
    for (int i = 0; i < 5; i++) counts[i] = n[i];
    counts[5] = k;
    counts[6] = form;
    Py_END_ALLOW_THREADS
    result = PyLong_FromLong(decided);
done:
    release_views(view, VIEWS);
    return result;
}

/*
 * obj_fill(data, start, stop, k, form, totals, before, floats, indices, slow, runs, done):
 * every number of the lines of data[start:stop). totals (4,) i64: the file's v, vt, vn, f lines;
 * before (4,) i64: those before the range. floats (3 v + 2 vt + 3 vn,) f64: positions, then uv,
 * then normals, row by row; indices (f, k * fields of form) i64. slow (floats of the range, 2)
 * i64: (byte offset, float number) of each number left to obj_slow; runs (r, 4) i64: for each
 * run of face lines (no v, vt or vn line between them; the range's first face starts one) its
 * first face and the v, vt and vn lines before it. done (13,) i64: the range's v, vt, vn and f
 * lines, its slow numbers, its runs, its zero indices, then each field's least and greatest
 * index (INT64_MAX and INT64_MIN where the range has no face or the form fewer fields). Returns
 * 1; 0 where a line is outside the grammar, a face is not k corners of the form, or a kind has
 * more lines than totals says: undecided; 2 where slow or runs has too few rows (at most the
 * range's numbers and faces + 1 are needed: the caller gives them and calls again).
 */
PyObject *obj_fill(PyObject *self, PyObject *args)
{
    enum { DATA, TOTALS, BEFORE, FLOATS, INDICES, SLOW, RUNS, DONE, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t start, stop, k;
    int form;
    if (!PyArg_ParseTuple(args, "y*nnniy*y*w*w*w*w*w*", &view[DATA], &start, &stop, &k, &form, &view[TOTALS], &view[BEFORE],
                          &view[FLOATS], &view[INDICES], &view[SLOW], &view[RUNS], &view[DONE]))
        return NULL;
    PyObject *result = NULL;
    const char *base = op_range("obj_fill", &view[DATA], start, stop);
    if (!base || !check_length_of("obj_fill", &view[TOTALS], 4, sizeof(int64_t), "totals") ||
        !check_length_of("obj_fill", &view[BEFORE], 4, sizeof(int64_t), "before") ||
        !check_length_of("obj_fill", &view[DONE], 13, sizeof(int64_t), "done"))
        goto done;
    if (form < 0 || form > 3 || k < 3) {
        PyErr_SetString(PyExc_ValueError, "obj_fill: corner form out of range");
        goto done;
    }
    const int64_t *total = view[TOTALS].buf, *prior = view[BEFORE].buf;
    for (int i = 0; i < 4; i++)
        if (total[i] < 0 || prior[i] < 0 || prior[i] > total[i]) {
            PyErr_SetString(PyExc_ValueError, "obj_fill: before range out of bounds");
            goto done;
        }
    Py_ssize_t fields = op_fields[form], row = k * fields;
    Py_ssize_t n_floats = (Py_ssize_t)(3 * total[0] + 2 * total[1] + 3 * total[2]);
    if (!check_length_of("obj_fill", &view[FLOATS], n_floats, sizeof(double), "floats") ||
        !check_length_of("obj_fill", &view[INDICES], (Py_ssize_t)total[3] * row, sizeof(int64_t), "indices"))
        goto done;
    if (view[SLOW].len % (2 * (Py_ssize_t)sizeof(int64_t)) || view[RUNS].len % (4 * (Py_ssize_t)sizeof(int64_t))) {
        PyErr_SetString(PyExc_ValueError, "obj_fill: slow or runs is not whole rows");
        goto done;
    }
    op_make_tens();
    Py_ssize_t slow_rows = view[SLOW].len / (2 * (Py_ssize_t)sizeof(int64_t));
    Py_ssize_t run_rows = view[RUNS].len / (4 * (Py_ssize_t)sizeof(int64_t));
    double *floats = view[FLOATS].buf;
    int64_t *indices = view[INDICES].buf, *slow = view[SLOW].buf, *runs = view[RUNS].buf, *out = view[DONE].buf;
    static const int width[3] = {3, 2, 3};
    int decided = 1;
    Py_BEGIN_ALLOW_THREADS
    int64_t seen[4] = {prior[0], prior[1], prior[2], prior[3]};
    int64_t first_float[3] = {0, 3 * total[0], 3 * total[0] + 2 * total[1]};
    Py_ssize_t n_slow = 0, n_runs = 0;
    int after_face = 0;
    const char *p = base + start, *end = base + stop;
    while (p < end && decided == 1) {
        char c = *p;
        if (c == '\n') {
            p++;
            continue;
        }
        if (c == '\r') {
            if (p + 1 < end && p[1] == '\n') {
                p += 2;
                continue;
            }
            decided = 0;
            break;
        }
        if (c == '#') {
            p = op_comment(p, end);
            if (!p) {
                decided = 0;
                break;
            }
            continue;
        }
        int kind = op_kind(&p, end);
        if (kind < 0 || seen[kind] >= total[kind]) {
            decided = 0;
            break;
        }
        if (kind == 3) {
            if (!after_face) {
                if (n_runs >= run_rows) {
                    decided = 2;
                    break;
                }
                int64_t *r = runs + 4 * n_runs++;
                r[0] = seen[3];
                r[1] = seen[0];
                r[2] = seen[1];
                r[3] = seen[2];
            }
            after_face = 1;
            Py_ssize_t corners;
            int f;
            p = op_face(p, end, indices + seen[3] * row, k, form, &corners, &f);
            if (!p || corners != k || f != form) {
                decided = 0;
                break;
            }
            seen[3]++;
        } else {
            after_face = 0;
            int64_t at = first_float[kind] + width[kind] * seen[kind];
            int i = 0;
            for (;;) {
                int line_end = op_skip(&p, end);
                if (line_end < 0 || (line_end && i != width[kind]) || (!line_end && i == width[kind])) {
                    decided = 0;
                    break;
                }
                if (line_end) break;
                int is_slow;
                const char *token = p;
                p = op_number(p, end, &floats[at + i], &is_slow);
                if (!p) {
                    decided = 0;
                    break;
                }
                if (is_slow) {
                    if (n_slow >= slow_rows) {
                        decided = 2;
                        break;
                    }
                    slow[2 * n_slow] = token - base;
                    slow[2 * n_slow + 1] = at + i;
                    n_slow++;
                }
                i++;
            }
            if (decided != 1) break;
            seen[kind]++;
        }
        if (p < end) p++; /* past the LF */
    }
    for (int i = 0; i < 4; i++) out[i] = seen[i] - prior[i];
    out[4] = n_slow;
    out[5] = n_runs;
    /* the zero indices and each field's least and greatest index, over the range's faces */
    int64_t zeros = 0, low[3] = {INT64_MAX, INT64_MAX, INT64_MAX}, high[3] = {INT64_MIN, INT64_MIN, INT64_MIN};
    const int64_t *written = indices + prior[3] * row, *written_end = indices + seen[3] * row;
    for (const int64_t *x = written; x < written_end; x += fields)
        for (Py_ssize_t j = 0; j < fields; j++) {
            zeros += x[j] == 0;
            if (x[j] < low[j]) low[j] = x[j];
            if (x[j] > high[j]) high[j] = x[j];
        }
    out[6] = zeros;
    for (int j = 0; j < 3; j++) {
        out[7 + j] = low[j];
        out[10 + j] = high[j];
    }
    Py_END_ALLOW_THREADS
    result = PyLong_FromLong(decided);
done:
    release_views(view, VIEWS);
    return result;
}

/*
 * obj_slow(data, slow, count, floats): the first `count` numbers of slow ((byte offset, float
 * number) rows from obj_fill) parsed by PyOS_string_to_double into floats. Holds the GIL.
 */
PyObject *obj_slow(PyObject *self, PyObject *args)
{
    enum { DATA, SLOW, FLOATS, VIEWS };
    Py_buffer view[VIEWS];
    Py_ssize_t count;
    if (!PyArg_ParseTuple(args, "y*y*nw*", &view[DATA], &view[SLOW], &count, &view[FLOATS])) return NULL;
    PyObject *result = NULL;
    char small[128];
    char *token = NULL;
    if (count < 0 || view[SLOW].len < count * 2 * (Py_ssize_t)sizeof(int64_t)) {
        PyErr_SetString(PyExc_ValueError, "obj_slow: count out of bounds");
        goto done;
    }
    const char *base = view[DATA].buf;
    const int64_t *slow = view[SLOW].buf;
    double *floats = view[FLOATS].buf;
    Py_ssize_t n_floats = view[FLOATS].len / (Py_ssize_t)sizeof(double);
    for (Py_ssize_t i = 0; i < count; i++) {
        int64_t at = slow[2 * i], to = slow[2 * i + 1];
        if (at < 0 || at >= view[DATA].len || to < 0 || to >= n_floats) {
            PyErr_SetString(PyExc_ValueError, "obj_slow: offset out of bounds");
            goto done;
        }
        Py_ssize_t length = 0;
        while (at + length < view[DATA].len && !op_token_end(base + at + length, base + view[DATA].len)) length++;
        char *copy = small;
        if (length >= (Py_ssize_t)sizeof(small)) {
            PyMem_Free(token);
            token = PyMem_Malloc((size_t)length + 1);
            if (!token) {
                PyErr_NoMemory();
                goto done;
            }
            copy = token;
        }
        memcpy(copy, base + at, (size_t)length);
        copy[length] = '\0';
        char *after;
        double value = PyOS_string_to_double(copy, &after, NULL);
        if (value == -1.0 && PyErr_Occurred()) goto done;
        if (after != copy + length) {
            PyErr_SetString(PyExc_ValueError, "obj_slow: a number the parser does not read whole");
            goto done;
        }
        floats[to] = value;
    }
    result = Py_None;
    Py_INCREF(result);
done:
    PyMem_Free(token);
    release_views(view, VIEWS);
    return result;
}
